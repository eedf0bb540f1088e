"""Gantry tilt: refused first (before uneven gaps), or corrected on request as dcm2niix does.

The tilted series is the bundled lumbar CT re-labelled (``dicom_variants.write_tilted_series``):
slice k's ImagePositionPatient moves along the column direction by k * gap * tan(tilt)
and its pixels move back by the same distance, so the anatomy stays where it was in
patient space. The corrected volume is compared with the untilted original *in patient
space* (SimpleITK resamples it onto the original's grid through both images' own
origin/spacing/direction).
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import SimpleITK as sitk

from vertebraflow import io

from vertebraflow.stages.ingest import ingest
from vertebraflow.workflow.config import schema_defaults
from vertebraflow.io.dicom import DicomError, read_series

from conftest import INGEST, LUMBAR_DICOM, copy_slices, edit_dicom as edit, ingest_options
from dicom_variants import write_tilted_series

NAMES = [f"IM{i:04d}.dcm" for i in range(40, 70)]  # 30 slices (87 mm) through L2-L4, 3 mm apart
TILT = math.degrees(math.atan(1 / 3))             # 18.43 deg (GE's 18.5): 1/3 pixel per 3 mm slice


@pytest.fixture(scope="module")
def original(tmp_path_factory):
    return read_series(copy_slices(LUMBAR_DICOM, tmp_path_factory.mktemp("orig"), NAMES), **INGEST)


def tilted(folder, tilt=TILT, names=NAMES):
    shift = write_tilted_series(LUMBAR_DICOM, folder, tilt, names)
    return folder, shift


def in_patient_space(image, reference):
    """``image`` resampled onto ``reference``'s grid (nearest voxel: the grids coincide here)."""
    return sitk.GetArrayFromImage(sitk.Resample(image, reference, sitk.Transform(), sitk.sitkNearestNeighbor,
                                                -30000.0, sitk.sitkFloat64))


@pytest.mark.parametrize("sign", [1, -1])
def test_corrected_volume_matches_the_original_in_patient_space(tmp_path, original, sign):
    folder, shift = tilted(tmp_path / "tilted", sign * TILT)
    assert shift == pytest.approx(sign / 3)
    image, geometry = read_series(folder, **ingest_options(correct_tilt=True))
    ref_image, ref_geometry = original
    ref = sitk.GetArrayFromImage(ref_image).astype(np.float64)
    got = in_patient_space(image, ref_image)
    n, rows, _ = ref.shape
    for k in range(n):
        s = k * shift                                   # this slice's shift in rows
        t = s - math.floor(s)
        w = t * (1 - t)  # shifting there and back linearly = a [w, 1-2w, w] filter along the column
        j = np.arange(rows)
        valid = (j >= max(1, s + 1)) & (j <= min(rows - 2, rows - 2 + s))
        want = w * np.roll(ref[k], 1, axis=0) + (1 - 2 * w) * ref[k] + w * np.roll(ref[k], -1, axis=0)
        assert valid.sum() >= rows - 13
        diff = np.abs(got[k][valid] - want[valid])
        assert diff.max() <= 1.0, (k, diff.max())       # two roundings to whole HU
        if t == 0:                                       # a whole-pixel shift: exactly the original
            np.testing.assert_array_equal(got[k][valid], ref[k][valid])
    # the grid: the slice plane's axes, the original gap, widened by the largest shift
    assert image.GetDirection() == pytest.approx(ref_image.GetDirection())
    assert image.GetSpacing() == pytest.approx(ref_image.GetSpacing())
    assert image.GetSize()[1] == rows + math.ceil(abs(shift) * (n - 1))
    assert geometry["gantry_tilt_corrected"] is True and geometry["gantry_tilt_deg"] == pytest.approx(TILT, abs=1e-3)
    record = geometry["gantry_tilt_correction"]
    assert "dcm2niix" in record["method"] and record["tilt_deg"] == pytest.approx(TILT, abs=1e-3)
    assert record["max_shift_mm"] == pytest.approx(3 * (n - 1) * math.tan(math.radians(TILT)), abs=1e-3)
    assert record["fill_hu"] == float(sitk.GetArrayViewFromImage(image).min())
    # the added rows carry the fill value: nothing invented
    arr = sitk.GetArrayFromImage(image)
    corner = arr[-1, :1] if sign > 0 else arr[-1, -1:]
    assert np.all(corner == record["fill_hu"])


def test_tilt_refused_naming_the_repair(tmp_path, original):
    folder, _ = tilted(tmp_path / "tilted")
    with pytest.raises(DicomError, match=r"gantry tilt / sheared stack, 18.43 deg .*set ingest: "
                                         r"\{correct_gantry_tilt: true\}.* as dcm2niix does") as err:
        read_series(folder, **INGEST)
    assert "geometry problems" not in str(err.value)  # the only problem


def test_tilt_reported_before_uneven_gaps_and_both_repaired(tmp_path, original):
    """A tilted stack with a missing slice: one message, tilt first; both repairs together."""
    folder, _ = tilted(tmp_path / "tilted")
    (folder / "IM0055.dcm").unlink()
    with pytest.raises(DicomError) as err:
        read_series(folder, **INGEST)
    msg = str(err.value)
    assert "2 geometry problems, most basic first: (1) gantry tilt / sheared stack, 18.43 deg" in msg, msg
    assert "(2) non-uniform slice gaps" in msg and msg.index("gantry tilt") < msg.index("non-uniform")
    with pytest.raises(DicomError, match=r"^\S+: gantry tilt") as err:  # gaps repaired: only the tilt is left
        read_series(folder, **ingest_options(resample_uneven=True))
    with pytest.raises(DicomError, match=r"^\S+: non-uniform slice gaps"):
        read_series(folder, **ingest_options(correct_tilt=True))
    image, geometry = read_series(folder, **ingest_options(correct_tilt=True, resample_uneven=True))
    assert geometry["gantry_tilt_corrected"] and geometry["resampled_uneven_slices"]
    assert geometry["slice_count"] == 30 and geometry["source_slice_count"] == 29
    ref_image = original[0]
    got = in_patient_space(image, ref_image)
    ref = sitk.GetArrayFromImage(ref_image).astype(float)
    inside = slice(12, 88)  # rows every slice's shift keeps in view
    for k in (3, 27):  # untouched slices (whole-pixel shifts, far from the hole) equal the original
        np.testing.assert_array_equal(got[k, inside], ref[k, inside])


def test_stack_not_on_one_line_is_refused_even_with_correction(tmp_path):
    folder = copy_slices(LUMBAR_DICOM, tmp_path / "zigzag", NAMES[:6])
    for k, name in enumerate(NAMES[:6]):
        z = 94.3018 + 3 * (39 + k)
        edit(folder / name, ImagePositionPatient=[-185.0437, -311.319 + (2.0 if k % 2 else 0.0), z])
    with pytest.raises(DicomError, match=r"do not lie on one line.*cannot be corrected"):
        read_series(folder, **ingest_options(correct_tilt=True))


def test_correction_recorded_in_geometry_json(tmp_path):
    folder, _ = tilted(tmp_path / "tilted", names=NAMES[:8])
    ingest(folder, tmp_path / "volume.nii.gz", tmp_path / "geometry.json",
           **(schema_defaults()["ingest"] | {"correct_gantry_tilt": True}))
    geometry = io.read_json(tmp_path / "geometry.json")
    assert geometry["gantry_tilt_corrected"] is True
    assert geometry["gantry_tilt_correction"]["tilt_deg"] == pytest.approx(TILT, abs=1e-3)
    volume = io.read_image(tmp_path / "volume.nii.gz")
    assert list(volume.GetSize()) == geometry["size"] and geometry["size"][1] == 101 + math.ceil(7 / 3)
    plain = tmp_path / "plain"
    ingest(copy_slices(LUMBAR_DICOM, tmp_path / "flat", NAMES[:8]), plain / "v.nii.gz", plain / "g.json",
           **schema_defaults()["ingest"])
    flat = io.read_json(plain / "g.json")
    assert flat["gantry_tilt_corrected"] is False and flat["gantry_tilt_deg"] == 0.0
    assert "gantry_tilt_correction" not in flat
