"""End to end: the whole workflow on the bundled real CT, checked against the images' geometry."""
from __future__ import annotations

import re

import numpy as np
import pandas as pd
import pytest
import SimpleITK as sitk

from vertebraflow import io

from vertebraflow.geometry import mesh

from conftest import LUMBAR_DICOM, LUMBAR_LABEL, THORACIC_DICOM, make_workdir, snakemake, no_subjects
from oracles import point_to_surface_distance

LEVELS = ["L1", "L2", "L3", "L4", "L5", "T12"]
pytestmark = pytest.mark.slow


def std(wd, level, name):
    return wd / "results" / "standard" / level / name


def boundary_voxel_centres(mask_img):
    """Physical centres of mask voxels with a 6-neighbour outside the mask (image's own transform)."""
    a = sitk.GetArrayFromImage(mask_img).astype(bool)  # z, y, x
    p = np.pad(a, 1)
    inner = p[1:-1, 1:-1, 1:-1]
    interior = inner.copy()
    for ax in range(3):
        for s in (1, -1):
            interior &= np.roll(p, s, axis=ax)[1:-1, 1:-1, 1:-1]
    zyx = np.argwhere(inner & ~interior)
    return np.array([mask_img.TransformIndexToPhysicalPoint([int(i) for i in idx[::-1]]) for idx in zyx])


def test_all_outputs_exist(workflow_run):
    for level in LEVELS:
        for name in ["volume.nii.gz", "geometry.json", "mask_binary.nii.gz", "mask_multilevel.nii.gz",
                     "mask.nii.gz", "segmentation.tsv", "mc.ply", "cdt.vtu", "cdt_surface.ply", "decimated.ply",
                     "landmarks.csv", "landmarks.mrk.json", "models.png"]:
            assert std(workflow_run, level, name).stat().st_size > 0, (level, name)


def test_tables_have_one_row_per_model(workflow_run):
    t1 = pd.read_csv(workflow_run / "results/tables/mesh_comparison.tsv", sep="\t")
    assert list(t1.columns[:9]) == ["level", "slices", "mc_faces", "mc_vertices", "mc_seconds",
                                    "cdt_faces", "cdt_vertices", "cdt_tetrahedra", "cdt_seconds"]
    assert sorted(t1["level"]) == sorted(LEVELS)
    assert (t1["cdt_inverted_tets"] == 0).all()
    assert (t1["mc_vs_cdt_hausdorff_mm"] <= 1.0).all(), t1[["level", "mc_vs_cdt_hausdorff_mm"]]
    seg = pd.read_csv(workflow_run / "results/tables/segmentation.tsv", sep="\t")
    assert sorted(seg["level"]) == sorted(LEVELS)
    # quality: the lumbar models are sound; the thoracic crop box cuts the body (by design, see docs/segmentation.md)
    quality = dict(zip(t1["level"], t1["quality"]))
    assert all(quality[lv] == "ok" for lv in LUMBAR_LABEL), quality
    # with the shape prior (segmentation.prior, L1 of the bundled reference) the box cuts it above and below
    assert "superior face(s) of the region" in quality["T12"], quality
    assert dict(zip(seg["level"], seg["mode"])) == {**{lv: "label" for lv in LUMBAR_LABEL}, "T12": "box"}


@pytest.mark.parametrize("level,folder", [("L3", LUMBAR_DICOM), ("T12", THORACIC_DICOM)])
def test_ingest_equals_simpleitk_series_read(workflow_run, level, folder):
    reader = sitk.ImageSeriesReader()
    reader.SetFileNames(reader.GetGDCMSeriesFileNames(str(folder)))
    ref = reader.Execute()
    ours = io.read_image(std(workflow_run, level, "volume.nii.gz"))
    np.testing.assert_array_equal(sitk.GetArrayFromImage(ours), sitk.GetArrayFromImage(ref).astype(np.float64))
    np.testing.assert_allclose(ours.GetOrigin(), ref.GetOrigin(), atol=1e-4)
    np.testing.assert_allclose(ours.GetSpacing(), ref.GetSpacing(), atol=1e-4)
    np.testing.assert_allclose(ours.GetDirection(), ref.GetDirection(), atol=1e-6)


def test_no_patient_identifiers_in_outputs(workflow_run):
    for path in (workflow_run / "results").rglob("*"):
        if path.is_file() and path.suffix in {".json", ".tsv", ".log"}:
            text = path.read_text(errors="ignore")
            assert "ANON^LUMBAR" not in text and "EX0001" not in text, path


@pytest.mark.parametrize("level", LEVELS)
def test_mc_mesh_lies_on_mask_boundary_and_keeps_volume(workflow_run, level):
    mask = io.read_image(std(workflow_run, level, "mask.nii.gz"))
    v, f = io.read_ply(std(workflow_run, level, "mc.ply"))
    centres = boundary_voxel_centres(mask)
    from scipy.spatial import cKDTree

    d, _ = cKDTree(centres).query(v)
    diagonal = float(np.linalg.norm(mask.GetSpacing()))
    assert d.max() <= diagonal, (d.max(), diagonal)
    voxel_volume = np.prod(mask.GetSpacing()) * np.count_nonzero(sitk.GetArrayViewFromImage(mask))
    assert abs(mesh.signed_volume(v, f) - voxel_volume) <= 0.05 * voxel_volume
    assert mesh.is_closed_manifold(v, f)


@pytest.mark.parametrize("level", LEVELS)
def test_cdt_has_no_inverted_tets_and_matches_mc(workflow_run, level):
    nodes, tets = io.read_vtu(std(workflow_run, level, "cdt.vtu"))
    p = nodes[tets]
    vol = np.einsum("ij,ij->i", p[:, 1] - p[:, 0], np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0])) / 6
    assert (vol > 0).all()
    sv, sf = io.read_ply(std(workflow_run, level, "cdt_surface.ply"))
    assert mesh.is_closed_manifold(sv, sf)
    assert abs(vol.sum() - mesh.signed_volume(sv, sf)) < 1e-6 * vol.sum()
    d = mesh.hausdorff(io.read_ply(std(workflow_run, level, "mc.ply")), (sv, sf))
    assert d["max"] <= 1.0, d


@pytest.mark.parametrize("level", LEVELS)
def test_decimated_is_a_few_hundred_vertices_and_closed(workflow_run, level):
    v, f = io.read_ply(std(workflow_run, level, "decimated.ply"))
    assert 200 <= len(v) <= 1000
    assert mesh.is_closed_manifold(v, f)
    full = io.read_ply(std(workflow_run, level, "mc.ply"))
    assert mesh.topology(*full)["genus"] == mesh.topology(v, f)["genus"]


@pytest.mark.parametrize("level", list(LUMBAR_LABEL))
def test_lumbar_mask_agrees_with_reference_label(workflow_run, level):
    s = io.read_json(std(workflow_run, level, "segmentation.json"))
    assert s["dice_vs_reference"] >= 0.85, s["dice_vs_reference"]
    assert len(s["multilevel_thresholds_hu"]) == 5


def test_strict_refuses_flagged_models_and_keeps_going(tmp_path):
    """segmentation.strict: a flagged vertebra fails its job, the others finish, failed.tsv says why."""
    wd = make_workdir(tmp_path / "strict")
    rows = (wd / "config" / "vertebrae.tsv").read_text().splitlines()
    (wd / "config" / "vertebrae.tsv").write_text("\n".join(r for r in rows if r.split("\t")[0] in ("level", "L3", "T12"))
                                                 + "\n")
    no_subjects(wd)
    (wd / "strict.yaml").write_text("segmentation:\n  strict: true\n")
    res = snakemake(wd, "--configfile", "strict.yaml", "--keep-going", "results/standard/L3/mask.nii.gz",
                    "results/standard/T12/mask.nii.gz", check=False)
    assert res.returncode != 0
    assert (wd / "results/standard/L3/mask.nii.gz").is_file()
    assert not (wd / "results/standard/T12/mask.nii.gz").exists()
    log = (wd / "results/logs/segment/T12.log").read_text()
    assert "segmentation.strict is true" in log and "superior face(s) of the region" in log
    failed = pd.read_csv(wd / "results/failed.tsv", sep="\t")
    assert list(zip(failed["rule"], failed["item"])) == [("segment", "T12")]


def test_rerun_with_nothing_changed_does_nothing(workflow_run):
    res = snakemake(workflow_run, "-n")
    assert "Nothing to be done" in res.stdout + res.stderr


def test_changing_levels_reruns_segmentation_and_downstream_only(workflow_run, tmp_path):
    override = tmp_path / "levels4.yaml"
    override.write_text("segmentation:\n  levels: 4\n")
    res = snakemake(workflow_run, "-n", "--configfile", str(override))
    out = res.stdout + res.stderr
    stats = dict(re.findall(r"^(\w+)\s+(\d+)$", out, flags=re.M))
    assert "ingest" not in stats and "roi" not in stats, stats
    for rule in ("segment", "marching_cubes", "cdt", "decimate", "tables"):
        assert rule in stats, (rule, stats)
    assert int(stats["segment"]) == len(LEVELS)


def test_changing_kriging_reruns_personalisation_only(workflow_run, tmp_path):
    override = tmp_path / "cubic.yaml"
    override.write_text("kriging:\n  kernel: cubic\n  drift: linear\n")
    res = snakemake(workflow_run, "-n", "--configfile", str(override))
    stats = dict(re.findall(r"^(\w+)\s+(\d+)$", res.stdout + res.stderr, flags=re.M))
    assert stats.pop("personalise") == str(len(SUBJECTS)), stats  # one job per subject
    assert stats.pop("personalise_batch") == "1", stats  # the bundled subjects: one batch
    assert set(stats) <= {"cohort_tables", "cohort_report", "personalisation_accuracy", "fe_subject",
                          "viewer_subject", "radiograph_overlay", "all", "total"}, stats


# ------------------------------------------------------------------ personalisation
SUBJECTS = {"paper_subject1": ["L2"], "paper_subject2": ["L1"], "scoliosis_demo": ["L1", "L2", "L3", "L4", "L5"],
            "radiograph_demo": ["L1", "L2", "L3", "L4", "L5"]}  # the last from config/radiographs.tsv


@pytest.mark.parametrize("level", ["L1", "L2", "L3", "L4", "L5"])
def test_landmarks_on_surface_left_is_left_superior_is_up(workflow_run, level):
    from vertebraflow.anatomy import EXTENDED, CONTROL_POINTS
    from vertebraflow.io.control_points import read_points

    pts = read_points(std(workflow_run, level, "landmarks.csv"))
    assert list(pts) == list(CONTROL_POINTS) + list(EXTENDED)
    assert read_points(std(workflow_run, level, "landmarks.mrk.json")).keys() == pts.keys()
    v, f = io.read_ply(std(workflow_run, level, "mc.ply"))
    d = point_to_surface_distance(np.array(list(pts.values())), v, f)
    assert d.max() <= 2.0, d
    for end in ("superior", "inferior"):  # LPS: +x is patient left, +z superior
        assert pts[f"left_pedicle_{end}"][0] > pts[f"right_pedicle_{end}"][0] + 20
    for side in ("left", "right"):
        assert pts[f"{side}_pedicle_superior"][2] > pts[f"{side}_pedicle_inferior"][2] + 8
    assert pts["endplate_superior_center"][2] > pts["endplate_inferior_center"][2] + 15


def test_deformation_table_interpolates_and_keeps_tets(workflow_run):
    t = pd.read_csv(workflow_run / "results/tables/deformation.tsv", sep="\t")
    assert sorted(zip(t["subject"], t["level"])) == sorted((s, lv) for s, lvs in SUBJECTS.items() for lv in lvs)
    assert (t["max_control_point_residual_mm"] < 1e-6).all()
    assert (t["inverted_tets"] == 0).all()


def test_personalised_vertebra_hits_the_subject_points(workflow_run):
    """The kriged standard landmarks land on the subject's final points (independent re-read)."""
    from vertebraflow.personalisation.kriging import KrigingDeformation
    from vertebraflow.io.control_points import read_points

    initial = read_points(std(workflow_run, "L2", "landmarks.csv"))
    final = read_points(workflow_run / "data/subjects/paper_subject1/L2.csv")
    v0, _ = io.read_ply(std(workflow_run, "L2", "mc.ply"))
    v1, _ = io.read_ply(workflow_run / "results/subjects/paper_subject1/vertebrae/L2.ply")
    field = KrigingDeformation(initial, final, drift="constant", prealign="rigid")   # config/config.yaml
    np.testing.assert_allclose(field.apply(v0), v1, atol=1e-6)


def test_scoliosis_demo_cobb_matches_imposed(workflow_run):
    truth = io.read_json(workflow_run / "data/subjects/scoliosis_demo/truth.json")
    idx = io.read_json(workflow_run / "results/subjects/scoliosis_demo/indices.json")
    assert abs(idx["cobb"]["angle_deg"] - truth["cobb_deg"]) <= 0.5
    assert {idx["cobb"]["upper_level"], idx["cobb"]["lower_level"]} == {truth["upper_level"], truth["lower_level"]}
    assert idx["lordosis"]["angle_deg"] is not None
    for level, values in truth["per_level"].items():   # the apex rotates axially too
        assert abs(idx["axial_rotation_deg"][level] - values["axial_rotation_deg"]) <= 0.5
    assert truth["per_level"]["L3"]["imposed_axial_rotation_deg"] == 15.0


def test_stacked_spine_files_open(workflow_run):
    import meshio

    from vertebraflow.spine.model import read_multiblock

    base = workflow_run / "results/subjects/scoliosis_demo"
    blocks = read_multiblock(base / "spine.vtm")
    assert sorted(blocks) == SUBJECTS["scoliosis_demo"]
    m = meshio.read(base / "spine.ply")
    labels = np.asarray(m.point_data["level"])
    assert len(np.unique(labels)) == 5 and len(labels) == sum(len(v) for v, _ in blocks.values())
    assert (base / "spine.png").stat().st_size > 10_000


def test_report_builds(workflow_run):
    snakemake(workflow_run, "--report", "results/report.html")
    html = (workflow_run / "results/report.html").read_text(errors="ignore")
    assert "mesh_comparison.tsv" in html and "spine.png" in html
