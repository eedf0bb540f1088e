"""Untrusted values, second pass: sheet cells of any kind reported with the sheet's other
problems, physically absurd material values refused naming the key, and a warning when a
mapped model's moduli are unlike bone's."""
from __future__ import annotations

import logging

import numpy as np
import pytest
import SimpleITK as sitk
import yaml
from snakemake.exceptions import WorkflowError
from snakemake.utils import validate

from vertebraflow import io
from vertebraflow.fe.material import MaterialLaw, implausible_material, map_material
from vertebraflow.workflow.config import coerce_config
from vertebraflow.workflow.sheets import SheetError, load_subjects, load_vertebrae

from conftest import REPO, schema_default, schema_material
from test_material import ball_tets

SUBJECTS = REPO / "workflow" / "schemas" / "subjects.schema.yaml"
VERTEBRAE = REPO / "workflow" / "schemas" / "vertebrae.schema.yaml"
CONFIG = REPO / "workflow" / "schemas" / "config.schema.yaml"
POINTS = "data/subjects/scoliosis_demo/L2.csv"


# --- sheet cells ---------------------------------------------------------------------------


def sheet_problems(tmp_path, text, loader=load_subjects):
    path = tmp_path / "s.tsv"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    with pytest.raises(SheetError) as err:
        loader(path, SUBJECTS, {"L1", "L2"}) if loader is load_subjects else loader(path, VERTEBRAE)
    return str(err.value)


def test_a_blank_control_points_cell_is_one_problem_among_the_others(tmp_path, monkeypatch):
    """It used to end the check with a bare KeyError: 'control_points'."""
    monkeypatch.chdir(REPO)
    msg = sheet_problems(tmp_path, "subject\tlevel\tcontrol_points\n"
                                   f"S1\tL2\t\nS2\tL9\t{POINTS}\nS3\tL1\t   \nS4\tL1\n")
    assert "has 4 problem(s)" in msg, msg
    assert "row 2 (S1, L2), column 'control_points': 'control_points' is a required property" in msg
    assert "row 3 (S2, L9), column 'level': unknown level 'L9'" in msg
    assert "row 4 (S3, L1), column 'control_points'" in msg
    assert "row 5 (S4, L1), column 'control_points'" in msg  # a short row


def test_malformed_rows_are_reported_with_their_row(tmp_path, monkeypatch):
    monkeypatch.chdir(REPO)
    msg = sheet_problems(tmp_path, f"subject\tlevel\tcontrol_points\nS1\tL2\t{POINTS}\textra\n"
                                   f"S2\tL1\tdata/x\0y.csv\n\tL1\t{POINTS}\n")
    assert "row 2 (S1, L2): 4 cells but the header has 3 columns" in msg and "extra cells ['extra']" in msg
    assert "row 3 (S2, L1), column 'control_points': the cell holds a NUL or line break" in msg
    assert "row 4 (L1), column 'subject'" in msg


@pytest.mark.parametrize("text,problem", [
    (b"subject\tlevel\tcontrol_points\nS\xe91\tL2\tx.csv\n", "row 2: not UTF-8 text"),
    ('subject\tlevel\tcontrol_points\nS1\tL2\t"x.csv\nS2\tL1\ty.csv\n', "unexpected end of data (an unclosed quote?)"),
    ("", "the sheet is empty"),
    ("subject\tlevel\tlevel\nS1\tL2\tL2\n", "header repeats column(s) ['level']"),
])
def test_sheets_that_pandas_could_not_parse_are_sheet_problems(tmp_path, text, problem):
    assert problem in sheet_problems(tmp_path, text)


def test_a_blank_level_in_the_vertebrae_sheet_is_a_problem_not_a_crash(tmp_path, monkeypatch):
    monkeypatch.chdir(REPO)
    msg = sheet_problems(tmp_path, "level\tdicom\tcrop_mm\tseed_mm\n"
                                   "\tdata/ct/thoracic_ct_dicom\t-55,45,-160,-45,-801.5,-775.5\t1,2\n",
                         loader=load_vertebrae)
    assert "row 2, column 'level': 'level' is a required property" in msg
    assert "row 2, column 'seed_mm': '1,2' must be three finite numbers" in msg


# --- material values -----------------------------------------------------------------------


def checked(text):
    config = yaml.safe_load(text)
    coerce_config(config, CONFIG)
    validate(config, schema=str(CONFIG))
    return config


@pytest.mark.parametrize("text,key,pattern", [
    ("material: {law: {exponent: 100}}", "['law']['properties']['exponent']", "100 is greater than the maximum of 3"),
    ("material: {law: {exponent: 1000}}", "['law']['properties']['exponent']", "greater than the maximum of 3"),
    ("material: {law: {exponent: 0.2}}", "['law']['properties']['exponent']", "less than the minimum of 1"),
    ("material: {calibration: {intercept_g_cm3: -100}}", "['intercept_g_cm3']", "less than the minimum of -0.1"),
    ("material: {calibration: {slope_g_cm3_per_hu: 1}}", "['slope_g_cm3_per_hu']", "greater than the maximum"),
    ("material: {law: {coefficient_mpa: 1e300}}", "['coefficient_mpa']", "greater than the maximum of 50000"),
    ("material: {max_modulus_mpa: 1e-300}", "['max_modulus_mpa']", "less than the minimum of 1000"),
    ("material: {min_density_g_cm3: 1e-300}", "['min_density_g_cm3']", "less than the minimum of 0.001"),
    ("material: {ash_to_apparent: 0.01}", "['ash_to_apparent']", "less than the minimum of 0.3"),
    ("material: {bins: 1}", "['bins']", "1 is less than the minimum of 10"),
    ("material: {cortical: {threshold_g_cm3: 50, exponent: 9}}", "['cortical']", "greater than the maximum"),
])
def test_absurd_material_values_are_refused_up_front_naming_the_key(text, key, pattern):
    with pytest.raises(WorkflowError) as err:
        checked(text)
    msg = str(err.value)
    assert pattern in msg and key in msg and "['material']" in msg, msg


def test_the_default_and_published_laws_are_accepted():
    checked("material: {}")
    # Morgan et al. 2003 pooled, trochanter; Kopperdahl and Keaveny 1998 (linear); Carter and Hayes 1977 (cubic)
    for a, b in ((8920, 1.83), (15010, 2.18), (2100, 1.0), (3790, 3.0)):
        checked(f"material: {{law: {{coefficient_mpa: {a}, exponent: {b}}}}}")


@pytest.fixture(scope="module")
def ball_in_bone():
    """TetGen tets of a ball in a CT-like image of trabecular bone (200 HU) in fat (-100 HU)."""
    nodes, tets = ball_tets((0.0, 0.0, 0.0), radius=10.0)
    arr = np.full((40, 40, 40), -100.0, dtype=np.float32)
    zz, yy, xx = np.mgrid[:40, :40, :40]
    arr[(xx - 20) ** 2 + (yy - 20) ** 2 + (zz - 20) ** 2 <= 15 ** 2] = 200.0
    img = sitk.GetImageFromArray(arr)
    img.SetOrigin((-20.0, -20.0, -20.0))
    return nodes, tets, img


@pytest.mark.parametrize("cfg,warning", [
    ({}, None),
    ({"calibration": {"slope_g_cm3_per_hu": 0.0001, "intercept_g_cm3": -0.1}}, "at the density floor"),
    ({"law": {"coefficient_mpa": 50000, "exponent": 1.0}, "max_modulus_mpa": 1000}, "at the modulus cap"),
    ({"law": {"coefficient_mpa": 500, "exponent": 3.0}}, "median element modulus"),
])
def test_a_mapped_model_unlike_bone_is_warned_about_naming_the_level(ball_in_bone, cfg, warning):
    nodes, tets, img = ball_in_bone
    checked(yaml.safe_dump({"material": cfg}))  # each value within its bounds
    law = MaterialLaw.from_config(schema_material(cfg))
    mapped = map_material(nodes, tets, img, law, points_per_edge=schema_default("material", "points_per_edge"))
    warnings = implausible_material(mapped, law, "L3")
    if warning is None:
        assert warnings == []
    else:
        assert any(w.startswith("L3: ") and warning in w for w in warnings), warnings


def test_the_fe_stage_logs_the_warning(tmp_path, ball_in_bone, caplog):
    from vertebraflow.stages.export import fe_standard

    nodes, tets, img = ball_in_bone
    io.write_vtu(tmp_path / "cdt.vtu", nodes, tets)
    io.write_image(img, tmp_path / "volume.nii.gz")
    with caplog.at_level(logging.WARNING, logger="vertebraflow"):
        fe_standard("L3", tmp_path / "cdt.vtu", tmp_path / "volume.nii.gz", tmp_path / "material.vtu",
                    inp=tmp_path / "L3.inp", msh=tmp_path / "L3.msh", feb=tmp_path / "L3.feb",
                    materials=tmp_path / "materials.tsv",
                    material=schema_material({"calibration": {"slope_g_cm3_per_hu": 0.0001, "intercept_g_cm3": -0.1}}),
                    displacement_mm=schema_default("virtual_test", "displacement_mm"))
    assert "material: L3: 100.0% of the elements are at the density floor" in caplog.text
