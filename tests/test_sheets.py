import pytest

from vertebraflow.sheets import SheetError, load_vertebrae

from conftest import REPO

SCHEMA = REPO / "workflow" / "schemas" / "vertebrae.schema.yaml"
HEADER = "level\tdicom\tlabel_map\tlabel\tcrop_mm\n"


def write(tmp_path, body, header=HEADER):
    p = tmp_path / "v.tsv"
    p.write_text(header + body)
    return p


def test_bundled_sheet_is_valid(monkeypatch):
    monkeypatch.chdir(REPO)
    rows = load_vertebrae(REPO / "config" / "vertebrae.tsv", SCHEMA)
    assert set(rows) == {"L1", "L2", "L3", "L4", "L5", "T12"}
    assert rows["L3"]["label"] == 29
    assert len(rows["T12"]["crop_mm"]) == 6


def test_every_problem_is_listed_with_row_and_column(tmp_path, monkeypatch):
    monkeypatch.chdir(REPO)
    body = (
        "L1\tdata/ct/lumbar_ct_dicom\tdata/ct/lumbar_ct_labels.nii.gz\t31\t\n"
        "L1\tdata/ct/lumbar_ct_dicom\tdata/ct/lumbar_ct_labels.nii.gz\t30\t\n"   # duplicate id
        "../x\tdata/ct/lumbar_ct_dicom\t\t\t0,1,0,1,0,1\n"                        # path separator
        "L4\tno/such/folder\tdata/ct/lumbar_ct_labels.nii.gz\t28\t\n"            # missing folder
        "L5\tdata/ct/lumbar_ct_dicom\tdata/ct/lumbar_ct_labels.nii.gz\t99\t\n"   # label absent
        "L6\tdata/ct/lumbar_ct_dicom\tdata/ct/lumbar_ct_labels.nii.gz\tabc\t\n"  # not an integer
    )
    with pytest.raises(SheetError) as err:
        load_vertebrae(write(tmp_path, body), SCHEMA)
    msg = str(err.value)
    assert "duplicate level 'L1'" in msg and "row 3" in msg
    assert "row 4" in msg and "'level'" in msg
    assert "no/such/folder" in msg and "row 5" in msg
    assert "label 99 is not in" in msg and "row 6" in msg
    assert "row 7" in msg and "'label'" in msg


def test_row_without_isolation_is_refused(tmp_path, monkeypatch):
    monkeypatch.chdir(REPO)
    with pytest.raises(SheetError, match="label_map\\+label or crop_mm"):
        load_vertebrae(write(tmp_path, "T1\tdata/ct/thoracic_ct_dicom\t\t\t\n"), SCHEMA)


def test_inverted_crop_box_is_refused(tmp_path, monkeypatch):
    monkeypatch.chdir(REPO)
    with pytest.raises(SheetError, match="xmin<xmax"):
        load_vertebrae(write(tmp_path, "T1\tdata/ct/thoracic_ct_dicom\t\t\t10,0,0,1,0,1\n"), SCHEMA)
