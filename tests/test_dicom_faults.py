"""Bad DICOM series refused (or repaired on request) with clear messages.

Every bad input is built here from the bundled real series (edited copies in tmp_path);
tests/test_dicom.py already covers shuffled names + README/thumbnail, missing slice,
uneven gap, duplicates, gantry tilt, two series, MR, inconsistent spacing/orientation,
multi-frame, truncated files, empty / missing folders and objects without pixels.
A bad series through the workflow (two series in one folder, failed.tsv): tests/test_failures.py.
"""
from __future__ import annotations

import logging
import random
import shutil

import numpy as np
import pydicom
import pytest
import SimpleITK as sitk

from vertebraflow.io.dicom import DicomError, read_series

from conftest import INGEST, LUMBAR_DICOM, REPO, THORACIC_DICOM, ingest_options
from conftest import copy_slices as copy_series, edit_dicom as edit

LUMBAR_UID = "1.2.826.0.1.3680043.8.498.136277145527.1"
NAMES5 = [f"IM{i:04d}.dcm" for i in range(1, 6)]


@pytest.fixture(scope="module")
def lumbar():
    return read_series(LUMBAR_DICOM, **INGEST)


def copy_slices(dst, names=None, src=LUMBAR_DICOM):
    return copy_series(src, dst, names)


def hu(path):
    ds = pydicom.dcmread(path)
    return ds.pixel_array.astype(np.int32) * int(ds.RescaleSlope) + int(ds.RescaleIntercept)


# --- stray files: DICOMDIR ------------------------------------------------------------


def test_random_names_with_dicomdir_readme_thumbnail(tmp_path, lumbar, caplog):
    from pydicom.fileset import FileSet

    folder = tmp_path / "export"
    folder.mkdir()
    rng = random.Random(11)
    files = sorted(LUMBAR_DICOM.iterdir())
    for src, name in zip(files, rng.sample(range(10**6), len(files))):
        shutil.copy(src, folder / f"{name:06d}")  # no .dcm, order unrelated to position
    fs = FileSet()  # a real DICOMDIR (written elsewhere, only the index file is copied in)
    for src in files[:3]:
        ds = pydicom.dcmread(src)
        ds.StudyID = ds.get("StudyID") or "1"  # required by the DICOMDIR's study record
        fs.add(ds)
    fs.write(tmp_path / "fs")
    shutil.copy(tmp_path / "fs" / "DICOMDIR", folder / "DICOMDIR")
    (folder / "README").write_text("exported by a PACS\n")
    sitk.WriteImage(sitk.Image(8, 8, sitk.sitkUInt8), str(folder / "thumbnail.jpg"))
    with caplog.at_level(logging.WARNING, logger="vertebraflow.io.dicom"):
        image, geometry = read_series(folder, **INGEST)
    warned = caplog.text
    assert "DICOMDIR" in warned and "README" in warned and "thumbnail.jpg" in warned
    np.testing.assert_array_equal(sitk.GetArrayFromImage(image), sitk.GetArrayFromImage(lumbar[0]))
    assert image.GetOrigin() == lumbar[0].GetOrigin() and image.GetSpacing() == lumbar[0].GetSpacing()


# --- uneven gaps: refused by default, resampled on request -------------------------------


POSITIONS = [0.0, 3.0, 6.0, 12.0, 13.1, 15.0, 18.0, 25.0, 27.0]  # gaps 3 3 6 1.1 1.9 3 3 7 2


def _uneven_stack(folder, positions=POSITIONS):
    names = [f"IM{i + 1:04d}.dcm" for i in range(len(positions))]
    copy_slices(folder, names)
    order = list(range(len(positions)))
    random.Random(5).shuffle(order)
    for name, k in zip(names, order):
        edit(folder / name, ImagePositionPatient=[-185.0437, -311.319, 100.0 + positions[k]])
    return {100.0 + positions[k]: hu(folder / name) for name, k in zip(names, order)}


def test_uneven_gaps_1_1_to_7_mm_refused_naming_positions(tmp_path):
    _uneven_stack(tmp_path)
    with pytest.raises(DicomError, match="non-uniform slice gaps") as err:
        read_series(tmp_path, **INGEST)
    msg = str(err.value)
    for text in ("6.0000 mm between 106.0000 and 112.0000 mm", "1.1000 mm between 112.0000 and 113.1000 mm",
                 "7.0000 mm between 118.0000 and 125.0000 mm", "expected 3.0000 mm", "resample_uneven_slices"):
        assert text in msg, (text, msg)


def test_uneven_gaps_resampled_on_request(tmp_path, caplog):
    originals = _uneven_stack(tmp_path)
    with caplog.at_level(logging.WARNING, logger="vertebraflow.io.dicom"):
        image, geometry = read_series(tmp_path, **ingest_options(resample_uneven=True))
    assert "resampled 9 unevenly spaced slices onto 10 slices 3.0000 mm apart" in caplog.text
    grid = 100.0 + 3.0 * np.arange(10)  # median gap 3 mm, 27 mm extent -> 9 steps
    assert image.GetSize()[2] == 10 and image.GetSpacing()[2] == pytest.approx(3.0)
    assert geometry["resampled_uneven_slices"] is True
    assert geometry["source_slice_positions"] == pytest.approx(100.0 + np.array(POSITIONS))
    np.testing.assert_allclose(geometry["slice_positions"], grid, atol=1e-9)
    volume = sitk.GetArrayFromImage(image)
    src_z = np.array(sorted(originals))
    src = np.stack([originals[z] for z in src_z])
    for k, z in enumerate(grid):
        # a voxel's physical z is the grid slice's position (the image's own transform)
        for idx in [(0, 0, k), (37, 81, k)]:
            assert image.TransformIndexToPhysicalPoint(idx)[2] == pytest.approx(z, abs=1e-6)
        if np.any(np.isclose(src_z, z)):  # an original slice: unchanged
            np.testing.assert_array_equal(volume[k], originals[float(src_z[np.isclose(src_z, z)][0])])
        else:  # linear between the neighbouring originals (independent np.interp per pixel)
            want = np.apply_along_axis(lambda col: np.interp(z, src_z, col), 0, src.astype(float))
            np.testing.assert_array_equal(volume[k], np.rint(want).astype(volume.dtype))
    assert {k for k, z in enumerate(grid) if not np.any(np.isclose(src_z, z))} == {3, 7, 8}


def test_missing_slice_resampled_restores_grid(tmp_path, lumbar):
    copy_slices(tmp_path)
    (tmp_path / "IM0050.dcm").unlink()
    image, geometry = read_series(tmp_path, **ingest_options(resample_uneven=True))
    ref = sitk.GetArrayFromImage(lumbar[0])
    got = sitk.GetArrayFromImage(image)
    assert got.shape == ref.shape and image.GetPixelID() == lumbar[0].GetPixelID()
    assert image.GetOrigin() == pytest.approx(lumbar[0].GetOrigin()) and image.GetSpacing() == pytest.approx((3, 3, 3))
    np.testing.assert_allclose(geometry["slice_positions"], lumbar[1]["slice_positions"], atol=1e-9)
    keep = np.arange(112) != 49
    np.testing.assert_array_equal(got[keep], ref[keep])
    np.testing.assert_array_equal(got[49], np.rint((ref[48].astype(float) + ref[50]) / 2).astype(ref.dtype))
    assert geometry["source_slice_count"] == 111 and geometry["slice_count"] == 112


def test_resampling_is_opt_in_in_the_config_schema():
    from snakemake.utils import validate

    config = {}
    validate(config, schema=str(REPO / "workflow" / "schemas" / "config.schema.yaml"))
    assert config["ingest"]["resample_uneven_slices"] is False and config["ingest"]["correct_gantry_tilt"] is False
    import yaml

    assert yaml.safe_load((REPO / "config" / "config.yaml").read_text())["ingest"]["resample_uneven_slices"] is False


# --- localisers, non-CT objects, pixel data, matrix ----------------------------------------


def test_localisers_are_skipped_with_a_warning(tmp_path, caplog):
    folder = copy_slices(tmp_path / "s", NAMES5)
    want = read_series(folder, **INGEST)
    shutil.copy(LUMBAR_DICOM / "IM0060.dcm", folder / "scout_same_series")
    edit(folder / "scout_same_series", ImageType=["ORIGINAL", "PRIMARY", "LOCALIZER"],
         ImageOrientationPatient=[0, 1, 0, 0, 0, -1], ImagePositionPatient=[0, -300, 400])
    shutil.copy(LUMBAR_DICOM / "IM0061.dcm", folder / "scout_own_series")
    edit(folder / "scout_own_series", ImageType=["ORIGINAL", "PRIMARY", "LOCALIZER"], SeriesInstanceUID="1.2.3.4",
         ImageOrientationPatient=[1, 0, 0, 0, 0, -1], ImagePositionPatient=[-200, 0, 400])
    with caplog.at_level(logging.WARNING, logger="vertebraflow.io.dicom"):
        image, geometry = read_series(folder, **INGEST)
    assert "scout_same_series: skipped, localiser" in caplog.text and "scout_own_series: skipped" in caplog.text
    assert geometry == want[1]
    np.testing.assert_array_equal(sitk.GetArrayFromImage(image), sitk.GetArrayFromImage(want[0]))
    # the same image *not* flagged as a localiser is refused (cannot tell it from a broken series)
    edit(folder / "scout_same_series", ImageType=["ORIGINAL", "PRIMARY", "AXIAL"])
    with pytest.raises(DicomError, match="scout_same_series: ImageOrientationPatient"):
        read_series(folder, **INGEST)


@pytest.mark.parametrize("case,attrs,pattern", [
    ("CR", {"Modality": "CR", "SOPClassUID": "1.2.840.10008.5.1.4.1.1.1"}, "Modality is 'CR', expected 'CT'"),
    ("SC", {"Modality": "OT", "SOPClassUID": "1.2.840.10008.5.1.4.1.1.7"}, "Modality is 'OT'"),
    ("SC-CT", {"SOPClassUID": "1.2.840.10008.5.1.4.1.1.7"},
     r"SOP class 1.2.840.10008.5.1.4.1.1.7 \(Secondary Capture Image Storage\), expected"),
])
def test_not_ct_refused(tmp_path, case, attrs, pattern):
    folder = copy_slices(tmp_path, NAMES5)
    ds = pydicom.dcmread(folder / "IM0003.dcm")
    for name, value in attrs.items():
        setattr(ds, name, value)
    ds.file_meta.MediaStorageSOPClassUID = ds.SOPClassUID
    ds.save_as(folder / "IM0003.dcm")
    with pytest.raises(DicomError, match=pattern) as err:
        read_series(folder, **INGEST)
    assert "IM0003.dcm" in str(err.value)


def test_pixel_data_missing_refused(tmp_path):
    folder = copy_slices(tmp_path, NAMES5)
    ds = pydicom.dcmread(folder / "IM0004.dcm")
    del ds.PixelData  # Rows/Columns kept: an image whose pixels are gone
    ds.save_as(folder / "IM0004.dcm")
    with pytest.raises(DicomError, match="IM0004.dcm: cannot decode pixel data .*no Pixel Data"):
        read_series(folder, **INGEST)


def test_different_matrix_refused(tmp_path):
    folder = copy_slices(tmp_path, NAMES5)
    ds = pydicom.dcmread(folder / "IM0002.dcm")
    small = ds.pixel_array[:64, :96].copy()
    ds.Rows, ds.Columns, ds.PixelData = 64, 96, small.tobytes()
    ds.save_as(folder / "IM0002.dcm")
    with pytest.raises(DicomError, match=r"IM0002.dcm: Rows x Columns 64x96, expected 101x122"):
        read_series(folder, **INGEST)


@pytest.mark.parametrize("workers", [1, 2])
def test_corrupt_jpeg2000_slice_refused(tmp_path, workers):
    folder = copy_slices(tmp_path, src=THORACIC_DICOM)
    victim = sorted(folder.iterdir())[7]
    raw = victim.read_bytes()
    victim.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(DicomError, match=f"{victim.name}: cannot decode pixel data"):
        read_series(folder, workers=workers, **INGEST)


def test_parallel_decoding_gives_the_same_volume():
    import SimpleITK as sitk

    one, g1 = read_series(THORACIC_DICOM, **INGEST)
    two, g2 = read_series(THORACIC_DICOM, workers=2, **INGEST)
    np.testing.assert_array_equal(sitk.GetArrayViewFromImage(two), sitk.GetArrayViewFromImage(one))
    assert g1 == g2 and two.GetPixelID() == one.GetPixelID()
