import pytest

from vertebraflow.workflow.sheets import SheetError, load_vertebrae

from conftest import REPO, make_workdir, no_subjects, snakemake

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


def test_row_without_label_or_box_takes_the_whole_scan(tmp_path, monkeypatch):
    """One vertebra alone in the scan (the paper's cadaveric case): neither label_map nor crop_mm."""
    monkeypatch.chdir(REPO)
    rows = load_vertebrae(write(tmp_path, "T1\tdata/ct/thoracic_ct_dicom\t\t\t\n"), SCHEMA)
    assert "label_map" not in rows["T1"] and "crop_mm" not in rows["T1"]


def test_seed_point_is_three_finite_numbers(tmp_path, monkeypatch):
    monkeypatch.chdir(REPO)
    sheet = tmp_path / "seed.tsv"
    sheet.write_text("level\tdicom\tcrop_mm\tseed_mm\n"
                     "T1\tdata/ct/thoracic_ct_dicom\t-55,45,-160,-45,-801.5,-775.5\t-5, -110.5,-790\n")
    assert load_vertebrae(sheet, SCHEMA)["T1"]["seed_mm"] == [-5.0, -110.5, -790.0]
    for bad in ("1,2", "1,2,nan", "a,b,c"):
        sheet.write_text("level\tdicom\tcrop_mm\tseed_mm\n"
                         f"T1\tdata/ct/thoracic_ct_dicom\t-55,45,-160,-45,-801.5,-775.5\t{bad}\n")
        with pytest.raises(SheetError, match=r"row 2 \(T1\), column 'seed_mm': .* three finite numbers"):
            load_vertebrae(sheet, SCHEMA)


def test_inverted_crop_box_is_refused(tmp_path, monkeypatch):
    monkeypatch.chdir(REPO)
    with pytest.raises(SheetError, match="xmin<xmax"):
        load_vertebrae(write(tmp_path, "T1\tdata/ct/thoracic_ct_dicom\t\t\t10,0,0,1,0,1\n"), SCHEMA)


# --- crop boxes: six finite numbers, min < max, reported with row and column (issue 12) ----------


@pytest.mark.parametrize("box,problem", [
    ("...,45,-160,-45,-801.5,-775.5", "xmin '...' in '...,45,-160,-45,-801.5,-775.5' is not a number"),
    ("-55,45,...,-45,-801.5,-775.5", "ymin '...' in"),
    ("-55,4.5.1,-160,-45,-801.5,-775.5", "xmax '4.5.1' in"),
    ("-55,45,-160,-45,-801.5", "has 5 value(s); expected six numbers"),
    ("-55,45,-160,-45,-801.5,inf", "zmax 'inf' in '-55,45,-160,-45,-801.5,inf' is not a finite number"),
    ("nan,45,-160,-45,-801.5,-775.5", "xmin 'nan' in"),
    ("-55,45,-45,-160,-801.5,-775.5", "must be xmin<xmax, ymin<ymax, zmin<zmax (mm, LPS); not so for y"),
    ("1e-3,2e1,-1.6E2,-45,-801.5,-775.5", None),  # exponent form is a number
])
def test_crop_box_values_checked_with_row_and_column(tmp_path, monkeypatch, box, problem):
    monkeypatch.chdir(REPO)
    body = ("L1\tdata/ct/lumbar_ct_dicom\tdata/ct/lumbar_ct_labels.nii.gz\t31\t\n"
            f"T12\tdata/ct/thoracic_ct_dicom\t\t\t{box}\n")
    if problem is None:
        rows = load_vertebrae(write(tmp_path, body), SCHEMA)
        assert rows["T12"]["crop_mm"] == [1e-3, 20.0, -160.0, -45.0, -801.5, -775.5]
        return
    with pytest.raises(SheetError) as err:
        load_vertebrae(write(tmp_path, body), SCHEMA)
    msg = str(err.value)
    assert "has 1 problem(s)" in msg and "row 3 (T12), column 'crop_mm': " in msg and problem in msg, msg


# --- labels present: read from a real copy of the image, not a view of a freed one (issue 10) -----


def test_labels_present_on_a_map_holding_few_labels(tmp_path, monkeypatch):
    """Only 0/21/22/23 in the map: 22 passes, 24 is refused listing exactly [21, 22, 23]."""
    import numpy as np
    import SimpleITK as sitk

    monkeypatch.chdir(REPO)
    labels = np.zeros((40, 48, 56), dtype=np.uint8)
    labels[5:15, 10:30, 10:40], labels[15:25, 10:30, 10:40], labels[25:35, 10:30, 10:40] = 21, 22, 23
    image = sitk.GetImageFromArray(labels)
    image.SetSpacing((3.0, 3.0, 3.0))
    sitk.WriteImage(image, str(tmp_path / "few.nii.gz"))
    lm = tmp_path / "few.nii.gz"
    for attempt in range(20):  # the view of a freed image gave different garbage from run to run
        body = (f"L1\tdata/ct/lumbar_ct_dicom\t{lm}\t22\t\n"
                f"L2\tdata/ct/lumbar_ct_dicom\t{lm}\t24\t\n")
        with pytest.raises(SheetError) as err:
            load_vertebrae(write(tmp_path, body), SCHEMA)
        msg = str(err.value)
        assert "has 1 problem(s)" in msg, msg
        assert f"row 3 (L2), column 'label': label 24 is not in '{lm}' (it holds [21, 22, 23])" in msg, msg


# --- through the workflow: every problem listed by a dry run, before any job ----------------


def write_sheet(path, rows, header="level\tdicom\tseries_uid\tlabel_map\tlabel\tcrop_mm"):
    path.write_text(header + "\n" + "".join("\t".join(r) + "\n" for r in rows))


def no_job_ran(wd, res):
    assert res.returncode != 0
    assert not (wd / "results").exists()
    assert "Job stats" not in res.stdout + res.stderr and "rule ingest" not in res.stdout + res.stderr


@pytest.mark.slow
def test_subject_sheet_problems_listed_before_any_job(tmp_path):
    wd = make_workdir(tmp_path)
    write_sheet(wd / "config" / "subjects.tsv", [
        ("good", "L3", "data/subjects/scoliosis_demo/L3.csv"),
        ("alice", "L9", "data/subjects/scoliosis_demo/L1.csv"),             # unknown level
        ("bad id", "L2", "data/subjects/scoliosis_demo/L2.csv"),            # space in id
        ("carol", "L4", "data/subjects/carol/L4.csv"),                      # missing file
    ], header="subject\tlevel\tcontrol_points")
    res = snakemake(wd, "-n", check=False)
    no_job_ran(wd, res)
    out = res.stdout + res.stderr
    assert out.count("sheet config/subjects.tsv has 3 problem(s)") == 1, out[-3000:]
    # each row named by its subject and level (a level alone is ambiguous in a cohort sheet)
    assert "row 3 (alice, L9), column 'level': unknown level 'L9'" in out
    assert "row 4 (bad id, L2), column 'subject': 'bad id' does not match" in out
    assert "row 5 (carol, L4), column 'control_points': file 'data/subjects/carol/L4.csv' not found" in out


@pytest.mark.slow
def test_vertebra_sheet_problems_listed_before_any_job(tmp_path):
    wd = make_workdir(tmp_path)
    write_sheet(wd / "config" / "vertebrae.tsv", [
        ("L 3", "data/ct/lumbar_ct_dicom", "", "data/ct/lumbar_ct_labels.nii.gz", "29", ""),  # space in id
        ("L4", "data/ct/nowhere", "", "data/ct/lumbar_ct_labels.nii.gz", "28", ""),         # missing folder
        ("L5", "data/ct/lumbar_ct_dicom", "1.2.x", "data/ct/lumbar_ct_labels.nii.gz", "27", ""),  # bad UID
    ])
    no_subjects(wd)
    res = snakemake(wd, "-n", check=False)
    no_job_ran(wd, res)
    out = res.stdout + res.stderr
    assert "sheet config/vertebrae.tsv has 3 problem(s)" in out, out[-3000:]
    assert "row 2 (level='L 3'), column 'level': 'L 3' does not match" in out
    assert "row 3 (L4), column 'dicom': folder 'data/ct/nowhere' not found" in out
    assert "row 4 (level='L5'), column 'series_uid'" in out
