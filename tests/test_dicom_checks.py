"""Every number of a DICOM header checked before use, and file sizes bounded before decoding.

Each bad value is put into an edited copy of the bundled real lumbar series; each
refusal must name the file, the tag and the value (issue 12's table, DICOM rows).
"""
from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np
import pydicom
import pytest

from vertebraflow.io import dicom_checks
from vertebraflow.io.dicom import DicomError, read_series

from conftest import INGEST, LUMBAR_DICOM, REPO, THORACIC_DICOM, copy_slices, edit_dicom as edit, ingest_options
from dicom_variants import write_header_bomb, write_lying_header

NAMES = [f"IM{i:04d}.dcm" for i in range(48, 54)]   # six slices through L3's body


def series(tmp_path, names=NAMES):
    return copy_slices(LUMBAR_DICOM, tmp_path / "s", names)


@pytest.mark.parametrize("attrs,pattern", [
    ({"RescaleSlope": 0}, r"IM0050.dcm: RescaleSlope 0, expected a finite positive number"),
    ({"RescaleSlope": -1}, r"IM0050.dcm: RescaleSlope -1, expected a finite positive number"),
    ({"RescaleSlope": "nan"}, r"IM0050.dcm: RescaleSlope \[nan\] is not finite"),
    ({"RescaleIntercept": "inf"}, r"IM0050.dcm: RescaleIntercept \[inf\] is not finite"),
    ({"RescaleSlope": "1e300"}, r"IM0050.dcm: RescaleSlope 1e\+300 and RescaleIntercept -1024 map the stored range "
                                r"\[-32768, 32767\] \(BitsStored 16\) to \[-3.2768e\+304, 3.2767e\+304\] HU; "
                                r"expected HU within"),
    ({"ImagePositionPatient": ["-185.0437", "nan", "241.3"]},
     r"IM0050.dcm: ImagePositionPatient \[-185.044, nan, 241.3\] is not finite"),
    ({"ImagePositionPatient": ["-185.0437", "-311.319", "1e9"]},
     r"IM0050.dcm: ImagePositionPatient \[-185.044, -311.319, 1e\+09\] mm, expected coordinates within"),
])
def test_bad_number_on_one_slice_refused_naming_file_tag_value(tmp_path, attrs, pattern):
    folder = series(tmp_path)
    edit(folder / "IM0050.dcm", **attrs)
    with pytest.raises(DicomError, match=pattern):
        read_series(folder, **INGEST)


@pytest.mark.parametrize("attrs,pattern", [
    ({"PixelSpacing": ["inf", "inf"]}, r"IM0048.dcm: PixelSpacing \[inf, inf\] is not finite"),
    ({"PixelSpacing": [0, 0]}, r"IM0048.dcm: PixelSpacing \[0, 0\] mm, expected two finite values between 0.001"),
    ({"PixelSpacing": ["nan", 3]}, r"IM0048.dcm: PixelSpacing \[nan, 3\] is not finite"),
    ({"ImageOrientationPatient": [1, 0, 0, 0, "nan", 0]}, r"IM0048.dcm: ImageOrientationPatient \[1, 0, 0, 0, nan, 0\]"),
    ({"ImageOrientationPatient": [2, 0, 0, 0, 1, 0]},
     r"IM0048.dcm: ImageOrientationPatient \[2, 0, 0, 0, 1, 0\] is not two orthogonal unit vectors \(\|row\| 2"),
    ({"ImageOrientationPatient": [1, 0, 0, 0.6, 0.8, 0]}, r"row.column 0.600000"),
])
def test_bad_plane_on_every_slice_refused(tmp_path, attrs, pattern):
    folder = series(tmp_path)
    for name in NAMES:
        edit(folder / name, **attrs)
    with pytest.raises(DicomError, match=pattern):
        read_series(folder, **INGEST)


def test_good_series_unchanged_by_the_checks(tmp_path):
    """The checks refuse nothing real: both bundled series read as before (equal to SimpleITK in test_dicom)."""
    image, geometry = read_series(LUMBAR_DICOM, **INGEST)
    assert geometry["size"] == [122, 101, 112] and geometry["rescale_slope"] == 1
    _, thoracic = read_series(THORACIC_DICOM, **INGEST)
    assert thoracic["size"] == [512, 512, 20]


# --- sizes bounded before decoding -----------------------------------------------------------


def test_slice_size_limit_checked_on_the_header(tmp_path):
    folder = series(tmp_path)
    edit(folder / "IM0051.dcm", Rows=20000, Columns=20000)  # the pixels are still 101x122: never decoded
    with pytest.raises(DicomError, match=r"IM0051.dcm: Rows x Columns x frames x bits = 20000 x 20000 x 1 x 16 "
                                         r"declares 800.0 MB of pixels, more than the per-file limit of 64 MB"):
        read_series(folder, **INGEST)
    with pytest.raises(DicomError, match=r"IM0051.dcm: Rows x Columns 20000x20000, expected 101x122"):
        read_series(folder, **ingest_options(max_slice_mb=1000))  # a larger limit lets the header through to the next check


def test_series_size_limit(tmp_path):
    folder = series(tmp_path)
    with pytest.raises(DicomError, match=r"6 slices of 122x101 make 0.1 MB of HU volume \(2 bytes per voxel\), "
                                         r"more than the 0 MB this job may hold"):
        read_series(folder, **ingest_options(max_series_mb=0.1))
    edit(folder / "IM0049.dcm", RescaleSlope=0.5)  # float32 volume: twice the bytes
    with pytest.raises(DicomError, match=r"0.3 MB of HU volume \(4 bytes per voxel\)"):
        read_series(folder, **ingest_options(max_series_mb=0.2))
    assert read_series(folder, **ingest_options(max_series_mb=0.3))[1]["dtype"] == "float32"


def test_memory_model_scales_with_the_series():
    # the rule declares memory from its files; the limit is what that memory holds
    assert dicom_checks.ingest_memory_mb(3) == 2000                      # a small series: the floor
    assert 2000 < dicom_checks.ingest_memory_mb(200) < dicom_checks.ingest_memory_mb(300)  # then grows with it
    for files_mb in (3, 150, 300, 1000):
        mem = dicom_checks.ingest_memory_mb(files_mb)
        # an uncompressed series (HU volume = its files) and a 3.3x-compressed one both fit
        assert dicom_checks.series_limit_mb(mem) >= 3.3 * files_mb
    # measured (benchmarks/bench_slices.py): 600 x 512x512 JPEG 2000 slices, 300 MB volume, 1196 MiB peak
    assert dicom_checks.series_limit_mb(dicom_checks.ingest_memory_mb(90)) >= 300
    assert dicom_checks.ingest_memory_mb(90) * 1e6 >= 1196 * 2**20


def test_codestream_larger_than_header_refused_before_decoding(tmp_path):
    folder = copy_slices(THORACIC_DICOM, tmp_path / "j2k")
    victim = sorted(folder.iterdir())[3]
    ds = pydicom.dcmread(victim)
    ds.Rows, ds.Columns = 256, 256  # the JPEG 2000 codestream still says 512x512
    ds.save_as(victim)
    others = [p for p in folder.iterdir() if p != victim]
    for p in others:
        p.unlink()
    for k in range(2):  # a 3-slice series of 256x256 headers
        ds.ImagePositionPatient = [float(ds.ImagePositionPatient[0]), float(ds.ImagePositionPatient[1]),
                                   float(ds.ImagePositionPatient[2]) + 2.0]
        ds.SOPInstanceUID = f"{ds.SOPInstanceUID}.{k}"
        ds.save_as(folder / f"copy{k}")
    with pytest.raises(DicomError, match=r"compressed frame declares 512x512 pixels, the header 256x256"):
        read_series(folder, **INGEST)


@pytest.fixture(scope="module")
def header_bomb(tmp_path_factory):
    folder = tmp_path_factory.mktemp("bomb")
    copy_slices(LUMBAR_DICOM, folder, ["IM0001.dcm", "IM0002.dcm", "IM0003.dcm"])
    write_header_bomb(LUMBAR_DICOM / "IM0002.dcm", folder / "IM0002.dcm")
    return folder


def test_header_bomb_is_small_on_disk_and_huge_inflated(header_bomb):
    bomb = header_bomb / "IM0002.dcm"
    assert bomb.stat().st_size < 4e6
    meta = pydicom.filereader.read_file_meta_info(bomb)
    assert meta.TransferSyntaxUID == "1.2.840.10008.1.2.1.99"


# VmHWM, not ru_maxrss: the latter also counts the forking parent's pages before exec
PEAK = textwrap.dedent("""
    import json, re, sys
    from vertebraflow.io.dicom import DicomError, read_series
    try:
        read_series(sys.argv[1], **json.loads(sys.argv[2]))
    except DicomError as exc:
        print("REFUSED", exc)
    hwm = re.search(r"VmHWM:\\s+(\\d+) kB", open("/proc/self/status").read()).group(1)
    print("PEAK_MIB", int(hwm) / 1024)
""")


def test_header_bomb_refused_with_bounded_memory(header_bomb):
    """40000x40000 declared in a 3 MB deflated file: refused naming the file, < 400 MiB peak (was 6.4 GB)."""
    res = subprocess.run([sys.executable, "-c", PEAK, str(header_bomb), json.dumps(INGEST)], capture_output=True, text=True,
                         cwd=REPO, timeout=300)
    out = res.stdout
    assert "REFUSED" in out and "IM0002.dcm: Rows x Columns x frames x bits = 40000 x 40000 x 1 x 16" in out, (
        out, res.stderr[-2000:])
    peak = float(out.split("PEAK_MIB")[1])
    assert peak < 400, peak


def test_deflated_stream_longer_than_its_header_refused(tmp_path):
    """A deflated file whose header says 101x122 but whose stream inflates to 200 MB: refused while inflating."""
    folder = series(tmp_path, NAMES[:3])
    write_lying_header(LUMBAR_DICOM / NAMES[1], folder / NAMES[1], real_bytes=10000 * 10000 * 2)
    with pytest.raises(DicomError, match=r"IM0049.dcm: deflated dataset inflates to more than 16.8 MB, more than "
                                         r"its header declares"):
        read_series(folder, **INGEST)


def test_deflated_series_reads_like_the_original(tmp_path):
    """A genuine deflated copy is read (bounded inflate), equal to the uncompressed original."""
    import SimpleITK as sitk

    folder = series(tmp_path)
    for name in NAMES:
        ds = pydicom.dcmread(folder / name)
        ds.file_meta.TransferSyntaxUID = "1.2.840.10008.1.2.1.99"
        ds.save_as(folder / name, enforce_file_format=True)
    assert pydicom.filereader.read_file_meta_info(folder / NAMES[0]).TransferSyntaxUID.endswith(".99")
    got, geometry = read_series(folder, **INGEST)
    want, _ = read_series(series(tmp_path / "plain"), **INGEST)
    np.testing.assert_array_equal(sitk.GetArrayFromImage(got), sitk.GetArrayFromImage(want))
    assert geometry["transfer_syntax_uid"] == "1.2.840.10008.1.2.1.99"
