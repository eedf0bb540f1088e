"""Tests of vertebraflow.io.dicom on the bundled real CT series.

References are independent of the module: SimpleITK/GDCM's own series reader
(its own sorting, decoding and rescale), hand-computed slice positions, and
edited copies of the real slices for every refusal.
"""
from __future__ import annotations

import json
import logging
import random
import shutil
from pathlib import Path

import numpy as np
import pydicom
import pytest
import SimpleITK as sitk

from vertebraflow.io.dicom import DicomError, read_series

from oracles import paper_point_cloud_coordinates

DATA = Path(__file__).resolve().parents[1] / "data" / "ct"
LUMBAR = DATA / "lumbar_ct_dicom"
THORACIC = DATA / "thoracic_ct_dicom"
LUMBAR_UID = "1.2.826.0.1.3680043.8.498.136277145527.1"


@pytest.fixture(scope="module")
def lumbar():
    return read_series(LUMBAR, **INGEST)


@pytest.fixture(scope="module")
def thoracic():
    return read_series(THORACIC, **INGEST)


def sitk_series(folder):
    reader = sitk.ImageSeriesReader()
    reader.SetFileNames(sitk.ImageSeriesReader.GetGDCMSeriesFileNames(str(folder)))
    return reader.Execute()


def assert_same_grid(image, ref, atol=1e-4):
    assert image.GetSize() == ref.GetSize()
    np.testing.assert_allclose(image.GetSpacing(), ref.GetSpacing(), rtol=0, atol=atol)
    np.testing.assert_allclose(image.GetOrigin(), ref.GetOrigin(), rtol=0, atol=atol)
    np.testing.assert_allclose(image.GetDirection(), ref.GetDirection(), rtol=0, atol=1e-6)


from conftest import INGEST, copy_slices, edit_dicom as edit, ingest_options  # noqa: E402


# --- agreement with SimpleITK / GDCM ------------------------------------------


def test_lumbar_equals_simpleitk(lumbar):
    image, geometry = lumbar
    ref = sitk_series(LUMBAR)
    assert_same_grid(image, ref)
    np.testing.assert_array_equal(sitk.GetArrayFromImage(image), sitk.GetArrayFromImage(ref))
    assert image.GetPixelID() == sitk.sitkInt16
    assert geometry["size"] == [122, 101, 112]
    assert geometry["spacing"] == pytest.approx([3.0, 3.0, 3.0])
    assert geometry["series_instance_uid"] == LUMBAR_UID
    assert geometry["transfer_syntax_uid"] == "1.2.840.10008.1.2"
    assert geometry["rescale_intercept"] == -1024 and geometry["bits_stored"] == 16
    json.dumps(geometry)  # serialisable


def test_thoracic_j2k_equals_reference(thoracic):
    image, geometry = thoracic
    assert geometry["transfer_syntax_uid"] == "1.2.840.10008.1.2.4.90"
    assert geometry["size"] == [512, 512, 20]
    assert geometry["pixel_spacing"] == pytest.approx([0.9765625, 0.9765625])
    assert geometry["slice_gap"] == pytest.approx(2.0)
    # Files are named in descending z; the volume must start at the lowest slice.
    assert geometry["origin"][2] == pytest.approx(-804.5)
    np.testing.assert_allclose(np.diff(geometry["slice_positions"]), 2.0, atol=1e-6)
    try:
        ref = sitk_series(THORACIC)
    except RuntimeError:  # GDCM built without JPEG 2000: compare per slice with pydicom
        ref = None
    volume = sitk.GetArrayFromImage(image)
    if ref is not None:
        assert_same_grid(image, ref)
        np.testing.assert_array_equal(volume, sitk.GetArrayFromImage(ref))
    else:
        for path in THORACIC.iterdir():
            ds = pydicom.dcmread(path)
            z = float(ds.ImagePositionPatient[2])
            k = int(np.argmin(np.abs(np.array(geometry["slice_positions"]) - z)))
            assert geometry["slice_positions"][k] == pytest.approx(z, abs=1e-4)
            hu = ds.pixel_array.astype(np.int32) * int(ds.RescaleSlope) + int(ds.RescaleIntercept)
            np.testing.assert_array_equal(volume[k], hu)


def test_hu_values(lumbar, thoracic):
    lum = sitk.GetArrayViewFromImage(lumbar[0])
    air = (lum >= -1024) & (lum <= -950)
    assert air.mean() > 0.05, "expected a sizeable air region around the body"
    assert (lum > 300).sum() > 500, "expected bone (> 300 HU)"
    assert np.median(lum[air]) < -990
    assert sitk.GetArrayViewFromImage(thoracic[0]).min() == -1024


@pytest.mark.parametrize("case", ["int16", "beyond_int16_late", "beyond_int16_first", "fractional"])
def test_per_slice_rescale_and_dtype(tmp_path, case):
    """Each slice keeps its own rescale; int16 only while every value fits, else float32, exact."""
    names = [f"IM{i:04d}.dcm" for i in range(1, 6)]
    copy_slices(LUMBAR, tmp_path, names)
    victim = {"int16": None, "beyond_int16_late": 3, "beyond_int16_first": 0, "fractional": 2}[case]
    if case.startswith("beyond"):  # integral, but HU up to ~40000: no longer fits int16
        edit(tmp_path / names[victim], RescaleIntercept=36000)
    elif case == "fractional":
        edit(tmp_path / names[victim], RescaleSlope=0.37, RescaleIntercept=-1000.25)
    image, geometry = read_series(tmp_path, **INGEST)
    assert image.GetPixelID() == (sitk.sitkInt16 if case == "int16" else sitk.sitkFloat32)
    assert geometry["dtype"] == ("int16" if case == "int16" else "float32")
    volume = sitk.GetArrayViewFromImage(image)
    for k, name in enumerate(names):  # IM0001.. are in increasing z
        ds = pydicom.dcmread(tmp_path / name)
        assert geometry["slice_positions"][k] == pytest.approx(float(ds.ImagePositionPatient[2]), abs=1e-4)
        hu = ds.pixel_array * float(ds.RescaleSlope) + float(ds.RescaleIntercept)  # float64 reference
        np.testing.assert_array_equal(volume[k], hu.astype(np.float32))
    if case.startswith("beyond"):
        assert volume[victim].max() > np.iinfo(np.int16).max


# --- robustness: naming, stray files, geometry from positions ------------------


def test_shuffled_names_and_stray_files(tmp_path, lumbar, caplog):
    rng = random.Random(7)
    files = sorted(LUMBAR.iterdir())
    names = [f"{rng.getrandbits(64):016x}" for _ in files]
    for src, name in zip(files, rng.sample(names, len(names))):
        shutil.copy(src, tmp_path / name)
    (tmp_path / "README.txt").write_text("exported by a PACS, not an image\n")
    sitk.WriteImage(sitk.Image(8, 8, sitk.sitkUInt8), str(tmp_path / "thumbnail.png"))
    with caplog.at_level(logging.WARNING, logger="vertebraflow.io.dicom"):
        image, geometry = read_series(tmp_path, **INGEST)
    skipped = " ".join(r.getMessage() for r in caplog.records if r.name == "vertebraflow.io.dicom")
    assert "README.txt" in skipped and "thumbnail.png" in skipped
    assert_same_grid(image, lumbar[0], atol=1e-9)
    np.testing.assert_array_equal(sitk.GetArrayFromImage(image), sitk.GetArrayFromImage(lumbar[0]))
    assert geometry["slice_positions"] == lumbar[1]["slice_positions"]


def _rotation():
    a, b = np.radians(30), np.radians(20)
    rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    return rz @ rx


def _oblique_copy(dst, step, n=6, shuffle=True):
    """n lumbar slices re-labelled as an oblique stack; IPP_i = p0 + step(i)."""
    r = _rotation()
    iop = [float(v) for v in np.concatenate([r[:, 0], r[:, 1]])]
    p0 = np.array([-100.0, -50.0, 20.0])
    copy_slices(LUMBAR, dst, [f"IM{i + 1:04d}.dcm" for i in range(n)])
    order = list(range(n))
    if shuffle:
        random.Random(3).shuffle(order)  # InstanceNumber / file name no longer follow position
    for i, path in enumerate(sorted(dst.iterdir())):
        ipp = p0 + step(order[i], r)
        edit(path, ImageOrientationPatient=iop, ImagePositionPatient=[round(float(v), 6) for v in ipp],
             PixelSpacing=[2.5, 3.0])  # [row spacing dy, column spacing dx]
    return dst, r, p0


def test_oblique_geometry_matches_simpleitk(tmp_path):
    folder, r, p0 = _oblique_copy(tmp_path, lambda i, r: 3.0 * i * r[:, 2])
    image, geometry = read_series(folder, **INGEST)
    ref = sitk_series(folder)
    assert_same_grid(image, ref)
    np.testing.assert_array_equal(sitk.GetArrayFromImage(image), sitk.GetArrayFromImage(ref))
    np.testing.assert_allclose(geometry["origin"], p0, atol=1e-5)
    np.testing.assert_allclose(np.array(geometry["direction"]).reshape(3, 3), r, atol=1e-6)
    assert geometry["slice_gap"] == pytest.approx(3.0, abs=1e-5)
    assert geometry["pixel_spacing"] == [3.0, 2.5] and image.GetSpacing() == pytest.approx((3.0, 2.5, 3.0))


@pytest.mark.parametrize("which", ["lumbar", "thoracic", "oblique"])
def test_paper_equations_match_simpleitk(which, lumbar, thoracic, tmp_path):
    if which == "oblique":
        image, geometry = read_series(_oblique_copy(tmp_path, lambda i, r: 3.0 * i * r[:, 2])[0], **INGEST)
    else:
        image, geometry = {"lumbar": lumbar, "thoracic": thoracic}[which]
    rng = np.random.default_rng(0)
    size = np.array(image.GetSize())
    idx = rng.uniform(0, size - 1, size=(50, 3))
    idx[:8] = [[i * (size[0] - 1), j * (size[1] - 1), s * (size[2] - 1)] for i in (0, 1) for j in (0, 1) for s in (0, 1)]
    got = paper_point_cloud_coordinates(geometry, idx[:, 0], idx[:, 1], idx[:, 2])
    want = np.array([image.TransformContinuousIndexToPhysicalPoint(tuple(map(float, p))) for p in idx])
    assert got.shape == (50, 3)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)
    # integer slice index lands on the recorded slice position along the normal
    normal = np.array(geometry["direction"]).reshape(3, 3)[:, 2]
    z = paper_point_cloud_coordinates(geometry, 0, 0, np.arange(size[2])) @ normal
    np.testing.assert_allclose(z, geometry["slice_positions"], atol=1e-6)


# --- refusals -------------------------------------------------------------------


def test_missing_slice_refused(tmp_path):
    copy_slices(LUMBAR, tmp_path)
    (tmp_path / "IM0050.dcm").unlink()  # z = 94.3018 + 49 * 3 = 241.3018
    with pytest.raises(DicomError, match="non-uniform slice gaps") as err:
        read_series(tmp_path, **INGEST)
    msg = str(err.value)
    assert "238.3018" in msg and "244.3018" in msg and "6.0000 mm" in msg and str(tmp_path) in msg


def test_uneven_spacing_and_duplicates_refused(tmp_path):
    uneven, _, _ = _oblique_copy(tmp_path / "uneven", lambda i, r: (3.0 * i + (0.5 if i == 4 else 0)) * r[:, 2])
    with pytest.raises(DicomError, match="non-uniform slice gaps"):
        read_series(uneven, **INGEST)
    dup, _, _ = _oblique_copy(tmp_path / "dup", lambda i, r: 3.0 * min(i, 4) * r[:, 2])
    with pytest.raises(DicomError, match="same position"):
        read_series(dup, **INGEST)


def test_gantry_tilt_refused(tmp_path):
    # positions advance 3 mm along the normal and 0.15 mm along the rows: ~2.9 deg tilt
    folder, _, _ = _oblique_copy(tmp_path, lambda i, r: i * (3.0 * r[:, 2] + 0.15 * r[:, 0]))
    with pytest.raises(DicomError, match="gantry tilt"):
        read_series(folder, **INGEST)
    # 0.01 mm drift per 3 mm (0.19 deg) is within tolerance
    ok, _, _ = _oblique_copy(tmp_path / "ok", lambda i, r: i * (3.0 * r[:, 2] + 0.01 * r[:, 0]))
    assert read_series(ok, **INGEST)[1]["slice_count"] == 6


def test_two_series_refused_then_selected(tmp_path):
    copy_slices(LUMBAR, tmp_path)
    copy_slices(THORACIC, tmp_path)
    with pytest.raises(DicomError, match="2 series") as err:
        read_series(tmp_path, **INGEST)
    msg = str(err.value)
    # the thoracic export has an empty SeriesInstanceUID
    assert LUMBAR_UID in msg and "SeriesInstanceUID=''" in msg
    assert "slices=112" in msg and "slices=20" in msg and "size=122x101" in msg and "size=512x512" in msg
    # free-text descriptions stay out of messages (they land in logs and failed.tsv) unless asked for
    assert "CT abdomen 3mm" not in msg and "CT Body 3.0" not in msg
    with pytest.raises(DicomError, match="2 series") as err:
        read_series(tmp_path, **ingest_options(keep_description=True))
    assert "SeriesDescription='CT abdomen 3mm'" in str(err.value) and "CT Body 3.0" in str(err.value)
    image, geometry = read_series(tmp_path, series_uid=LUMBAR_UID, **INGEST)
    assert geometry["slice_count"] == 112 and image.GetSize() == (122, 101, 112)
    assert read_series(tmp_path, series_uid="", **INGEST)[1]["slice_count"] == 20
    with pytest.raises(DicomError, match="not found"):
        read_series(tmp_path, series_uid="1.2.3", **INGEST)


def test_non_ct_refused(tmp_path):
    copy_slices(LUMBAR, tmp_path, ["IM0001.dcm", "IM0002.dcm", "IM0003.dcm"])
    edit(tmp_path / "IM0002.dcm", Modality="MR")
    with pytest.raises(DicomError, match="Modality is 'MR', expected 'CT'") as err:
        read_series(tmp_path, **INGEST)
    assert "IM0002.dcm" in str(err.value)


def test_inconsistent_plane_and_multiframe_refused(tmp_path):
    names = ["IM0001.dcm", "IM0002.dcm", "IM0003.dcm"]
    for case, attrs, pattern in [
        ("spacing", {"PixelSpacing": [3.0, 2.5]}, "PixelSpacing"),
        ("iop", {"ImageOrientationPatient": [1, 0, 0, 0, 0.8, 0.6]}, "ImageOrientationPatient"),
        ("frames", {"NumberOfFrames": 2}, "multi-frame"),
    ]:
        folder = copy_slices(LUMBAR, tmp_path / case, names)
        edit(folder / "IM0003.dcm", **attrs)
        with pytest.raises(DicomError, match=pattern) as err:
            read_series(folder, **INGEST)
        assert "IM0003.dcm" in str(err.value)


def test_corrupt_and_empty_refused(tmp_path):
    folder = copy_slices(LUMBAR, tmp_path / "trunc", ["IM0001.dcm", "IM0002.dcm", "IM0003.dcm"])
    raw = (folder / "IM0002.dcm").read_bytes()
    (folder / "IM0002.dcm").write_bytes(raw[: len(raw) - 5000])  # cut into the pixel data
    with pytest.raises(DicomError, match="IM0002.dcm.*cannot decode pixel data"):
        read_series(folder, **INGEST)
    for cut in (300, 500):  # inside the file meta / the header: pydicom itself reads these silently
        (folder / "IM0002.dcm").write_bytes(raw[:cut])
        with pytest.raises(DicomError, match="IM0002.dcm.*truncated"):
            read_series(folder, **INGEST)
    with pytest.raises(DicomError, match="does not exist"):
        read_series(tmp_path / "nope", **INGEST)
    (tmp_path / "empty").mkdir()
    with pytest.raises(DicomError, match="empty"):
        read_series(tmp_path / "empty", **INGEST)
    (tmp_path / "text").mkdir()
    (tmp_path / "text" / "notes.txt").write_text("no images here")
    with pytest.raises(DicomError, match="no DICOM image"):
        read_series(tmp_path / "text", **INGEST)


def test_object_without_pixels_skipped(tmp_path, caplog):
    folder = copy_slices(LUMBAR, tmp_path, ["IM0001.dcm", "IM0002.dcm", "IM0003.dcm"])
    ds = pydicom.dcmread(folder / "IM0001.dcm")
    for name in ("PixelData", "Rows", "Columns"):
        delattr(ds, name)
    ds.SOPClassUID = ds.file_meta.MediaStorageSOPClassUID = "1.2.840.10008.5.1.4.1.1.88.11"  # Basic Text SR
    ds.save_as(folder / "report")
    with caplog.at_level(logging.WARNING, logger="vertebraflow.io.dicom"):
        assert read_series(folder, **INGEST)[1]["slice_count"] == 3
    assert any("report" in r.getMessage() and "without pixel data" in r.getMessage() for r in caplog.records)


# --- privacy ----------------------------------------------------------------------


def test_no_patient_identifiers(tmp_path, caplog):
    ds = pydicom.dcmread(LUMBAR / "IM0001.dcm", stop_before_pixels=True)
    assert str(ds.PatientName) == "ANON^LUMBAR" and ds.PatientID == "EX0001"  # the test can fail
    copy_slices(LUMBAR, tmp_path)
    (tmp_path / "README").write_text("x")
    with caplog.at_level(logging.DEBUG, logger="vertebraflow.io.dicom"):
        _, geometry = read_series(tmp_path, **INGEST)
    text = json.dumps(geometry) + caplog.text
    for value in ("ANON^LUMBAR", "ANON", "EX0001"):
        assert value not in text
    # only technical series fields: the free-text description is opt-in
    assert ds.SeriesDescription == "CT abdomen 3mm" and "CT abdomen" not in text
    assert "series_description" not in geometry
    assert read_series(tmp_path, **ingest_options(keep_description=True))[1]["series_description"] == "CT abdomen 3mm"
