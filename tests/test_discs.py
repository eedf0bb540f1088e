"""Intervertebral discs between two synthetic ellipsoidal bodies (fast), on the real stacked
spine of the bundled CT (the workflow's L1-L5 standard models, where they lie in the scan) and
on the scoliosis demo: closed, quality tets, clear of both bones, hugging their end plates,
soft tissue in the CT; the degenerate pairs warned about; the option through the workflow and
the FE files read back.

"Clear of the bone" is checked with NumPy ray parity (``oracles.inside_by_ray_parity``), not
with the VTK filter the disc code uses, and on the synthetic bodies also with their equation."""
from __future__ import annotations

import logging
import re
import shutil

import meshio
import numpy as np
import pandas as pd
import pytest
import SimpleITK as sitk
from scipy import ndimage

from vertebraflow import io

from vertebraflow.geometry import mesh
from vertebraflow.geometry.tets import boundary_surface, tet_quality
from vertebraflow.spine.discs import DiscError, adjacent_pairs, build_disc, build_discs
from vertebraflow.io.control_points import read_points

from conftest import make_workdir, schema_default, snakemake
from oracles import inside_by_ray_parity, point_to_surface_distance
from test_fe_export import read_feb, sorted_rows
from test_spine_model import body_mesh, synthetic_spine

LUMBAR = ["L1", "L2", "L3", "L4", "L5"]
#: The config's disc values (spine.disc): gap, edge length, inset.
DISC = {k: schema_default("spine", "disc", k) for k in ("gap_mm", "edge_length_mm", "inset_mm")}


def standard_spine(wd, levels=LUMBAR):
    """The standard models where they are in the CT: a real stacked spine."""
    out = {}
    for lv in levels:
        d = wd / "results" / "standard" / lv
        out[lv] = {"points": read_points(d / "landmarks.csv"),
                   "surfaces": [io.read_ply(d / "mc.ply"), boundary_surface(*io.read_vtu(d / "cdt.vtu"))]}
    return out


def sample_hu(image, points):
    """Trilinear HU at patient points (the image's own direction, spacing and origin)."""
    arr = sitk.GetArrayFromImage(image).astype(np.float64)
    D = np.array(image.GetDirection()).reshape(3, 3)
    idx = np.linalg.solve(D * np.array(image.GetSpacing()), (points - np.array(image.GetOrigin())).T).T
    return ndimage.map_coordinates(arr, idx[:, ::-1].T, order=1, mode="nearest")


def facing_plates(nodes, tets, axis):
    """Vertices of the disc's boundary faces whose outward normal is within 45 deg of
    +axis (the top plate) and of -axis (the bottom plate)."""
    v, f = boundary_surface(nodes, tets)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    c = n @ axis
    return v[np.unique(f[c > np.cos(np.radians(45))])], v[np.unique(f[c < -np.cos(np.radians(45))])]


def check_disc(disc, upper, lower):
    """Everything a disc must be, measured independently of how it was built."""
    nodes, tets = disc["nodes"], disc["tets"]
    q = tet_quality(nodes, tets)
    assert q["inverted"] == 0 and q["min_dihedral_deg"] > 1.0 and q["p1_tet_min_dihedral_deg"] > 10.0, q
    bv, bf = boundary_surface(nodes, tets)
    assert mesh.is_closed_manifold(bv, bf)
    topo = mesh.topology(bv, bf)
    assert topo["components"] == 1 and topo["genus"] == 0, topo
    np.testing.assert_allclose(mesh.signed_volume(bv, bf), q["volume_mm3"], rtol=1e-9)
    # touching neither vertebra's interior: no node inside any of their closed surfaces
    for bone in (upper, lower):
        for v, f in bone["surfaces"]:
            assert not inside_by_ray_parity(nodes, v, f).any()
    # hugging both end plates where they face each other: within ~1 mm
    axis = upper["points"]["endplate_inferior_center"] - lower["points"]["endplate_superior_center"]
    axis /= np.linalg.norm(axis)
    top, bottom = facing_plates(nodes, tets, axis)
    for plate, bone in ((top, upper), (bottom, lower)):
        assert len(plate) > 300
        d = np.min([point_to_surface_distance(plate, v, f) for v, f in bone["surfaces"]], axis=0)
        assert np.percentile(d, 95) <= 1.0 and d.max() <= 1.6, (np.percentile(d, [50, 95, 100]))
    # between the two end plate centres, along the spine
    centre = nodes[tets].mean(axis=1).mean(axis=0)
    lo, hi = lower["points"]["endplate_superior_center"], upper["points"]["endplate_inferior_center"]
    s = (centre - lo) @ (hi - lo) / np.linalg.norm(hi - lo) ** 2
    assert 0.2 < s < 0.8, s


# ------------------------------------------------------------------ two synthetic bodies (fast)
BODY_RADII = np.array([20.0, 15.0, 12.0])       # tests/test_spine_model.body_mesh's ellipsoid


@pytest.fixture(scope="module")
def synthetic_pair():
    """L1 over L2 of the synthetic lumbar spine: ellipsoidal bodies, each in its level's pose."""
    points, poses = synthetic_spine(levels=("L1", "L2"))
    bones = {lv: {"level": lv, "points": points[lv], "surfaces": [body_mesh(*poses[lv], res=60)]} for lv in points}
    return bones, poses, build_disc(bones["L1"], bones["L2"], **DISC)


def ellipsoid_value(points, pose):
    """|R^T (p - c) / radii|^2: < 1 inside the body's ellipsoid, > 1 outside."""
    R, c = pose
    return (((points - c) @ R / BODY_RADII) ** 2).sum(axis=1)


def test_ray_parity_oracle_matches_the_ellipsoid(synthetic_pair):
    bones, poses, _ = synthetic_pair
    v, f = bones["L1"]["surfaces"][0]
    p = np.random.default_rng(0).uniform(-25, 25, size=(20_000, 3)) + poses["L1"][1]
    value = ellipsoid_value(p, poses["L1"])
    clear = np.abs(np.sqrt(value) - 1.0) > 0.02      # the facets lie within 0.02 of the equation's surface
    inside = inside_by_ray_parity(p, v, f)
    assert 1000 < inside.sum() < 19_000
    np.testing.assert_array_equal(inside[clear], value[clear] < 1.0)


def test_disc_between_two_synthetic_bodies(synthetic_pair):
    bones, poses, disc = synthetic_pair
    assert disc["stats"]["nodes_inside_bone"] == 0
    check_disc(disc, bones["L1"], bones["L2"])
    for lv in bones:                                  # outside each body by its equation, by the gap
        assert ellipsoid_value(disc["nodes"], poses[lv]).min() > 1.0, lv
    # the reference sees a disc moved 1 mm into either body
    axis = bones["L1"]["points"]["endplate_inferior_center"] - bones["L2"]["points"]["endplate_superior_center"]
    axis /= np.linalg.norm(axis)
    for lv, shift in (("L1", axis), ("L2", -axis)):
        v, f = bones[lv]["surfaces"][0]
        assert inside_by_ray_parity(disc["nodes"] + shift, v, f).any(), lv


@pytest.fixture(scope="module")
def standard(workflow_run):
    spine = standard_spine(workflow_run)
    discs, rows = build_discs(spine, **DISC)
    return spine, discs, rows


@pytest.mark.slow
def test_discs_of_the_bundled_spine_are_closed_clear_of_bone_and_on_the_end_plates(standard):
    spine, discs, rows = standard
    assert [r["disc"] for r in rows] == ["L1_L2", "L2_L3", "L3_L4", "L4_L5"]
    assert all(r["status"] == "ok" for r in rows), rows
    for (upper, lower), disc in discs.items():
        check_disc(disc, spine[upper], spine[lower])
    # lumbar discs: ~8-12 mm high (a 3 mm CT whose masks fill a little beyond the cortex:
    # somewhat lower), end plate area ~11-16 cm^2
    for r in rows:
        assert 5.0 <= r["mean_height_mm"] <= 13.0 and 5.0 <= r["centre_height_mm"] <= 15.0, r
        assert 800.0 <= r["outline_area_mm2"] <= 2000.0, r
        assert r["nodes_inside_bone"] == 0 and r["inverted"] == 0


@pytest.mark.slow
def test_discs_are_soft_tissue_in_the_ct(standard, workflow_run):
    """Against the image: the disc volume holds disc HU, well below the bodies' bone."""
    spine, discs, _ = standard
    image = io.read_image(workflow_run / "results/standard/L1/volume.nii.gz")   # the whole lumbar series
    for (upper, lower), disc in discs.items():
        hu = sample_hu(image, disc["nodes"][disc["tets"]].mean(axis=1))
        bone_nodes, bone_tets = io.read_vtu(workflow_run / "results/standard" / upper / "cdt.vtu")
        bone = sample_hu(image, bone_nodes[bone_tets].mean(axis=1))
        assert np.median(hu) < 130.0 and np.median(hu) < np.median(bone) - 50.0, (upper, np.median(hu),
                                                                                   np.median(bone))


@pytest.mark.slow
def test_scoliosis_demo_discs_stay_out_of_interpenetrating_vertebrae(workflow_run):
    """The demo's personalised vertebrae overlap at the facets; the discs still keep clear."""
    base = workflow_run / "results/subjects/scoliosis_demo"
    deformation = pd.read_csv(base / "deformation.tsv", sep="\t")
    assert deformation["interpenetration_mm"].max() > 1.0   # the case is exercised
    spine = {lv: {"points": read_points(workflow_run / f"data/subjects/scoliosis_demo/{lv}.csv"),
                  "surfaces": [io.read_ply(base / "vertebrae" / f"{lv}.ply"),
                               boundary_surface(*io.read_vtu(base / "vertebrae" / f"{lv}.vtu"))]}
             for lv in LUMBAR}
    discs, rows = build_discs(spine, **DISC)
    assert [r["status"] for r in rows] == ["ok"] * 4, rows
    for (upper, lower), disc in discs.items():
        check_disc(disc, spine[upper], spine[lower])


@pytest.mark.slow
def test_degenerate_pairs_warn_and_give_no_disc(standard, caplog):
    spine, _, _ = standard
    # a level missing between two vertebrae
    assert adjacent_pairs(["L3", "L1", "L2"]) == [("L1", "L2", None), ("L2", "L3", None)]
    with caplog.at_level(logging.WARNING, logger="vertebraflow"):
        discs, rows = build_discs({lv: spine[lv] for lv in ("L1", "L3")}, **DISC)
    assert discs == {} and rows[0]["status"] == "skipped" and "L2 missing" in rows[0]["reason"]
    assert "no disc between L1 and L3" in caplog.text
    # the lower vertebra moved up onto the upper one: end plates overlapping, then too close
    axis = spine["L1"]["points"]["endplate_inferior_center"] - spine["L2"]["points"]["endplate_superior_center"]
    gap = np.linalg.norm(axis)
    for shift, expected in ((gap + 3.0, "overlapping"), (gap - 0.6, "too close")):  # (either message says both)
        moved = {"points": {k: p + axis / gap * shift for k, p in spine["L2"]["points"].items()},
                 "surfaces": [(v + axis / gap * shift, f) for v, f in spine["L2"]["surfaces"]]}
        with pytest.raises(DiscError, match=r"disc L1_L2: .*" + expected):
            build_disc({"level": "L1", **spine["L1"]}, {"level": "L2", **moved}, **DISC)
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="vertebraflow"):
            discs, rows = build_discs({"L1": spine["L1"], "L2": moved}, **DISC)
        assert discs == {} and rows[0]["status"] == "skipped" and expected in rows[0]["reason"]
        assert "no disc between L1 and L2" in caplog.text


@pytest.mark.slow
def test_default_run_has_no_discs(workflow_run):
    base = workflow_run / "results/subjects/scoliosis_demo"
    assert not (base / "discs").exists() and not (base / "discs.tsv").exists()
    assert "disc" not in pd.read_csv(base / "fe/materials.tsv", sep="\t")["material"].tolist()


@pytest.mark.slow
def test_disc_option_through_the_workflow_and_fe_files(workflow_run, tmp_path):
    """spine.discs on for a two-level subject, with its own disc material: the discs rule,
    the FE files with a disc part and its material, the viewer; the standard models reused."""
    wd = make_workdir(tmp_path / "discs")
    shutil.copytree(workflow_run / "results" / "standard", wd / "results" / "standard", symlinks=True)
    (wd / "config" / "subjects.tsv").write_text(
        "subject\tlevel\tcontrol_points\n"
        "demo\tL2\tdata/subjects/scoliosis_demo/L2.csv\n"
        "demo\tL3\tdata/subjects/scoliosis_demo/L3.csv\n")
    (wd / "discs.yaml").write_text("spine:\n  discs: true\n  disc:\n    material:\n      name: annulus\n"
                                   "      modulus_mpa: 5.5\n      poisson_ratio: 0.42\n")
    targets = [f"results/subjects/demo/{name}" for name in
               ("fe/demo.inp", "fe/demo.msh", "fe/demo.feb", "fe/materials.tsv", "discs.tsv", "discs.png",
                "viewer.html")]
    # the copied standard models are up to date by their times (no metadata was copied)
    res = snakemake(wd, *targets, "--configfile", "discs.yaml", "--rerun-triggers", "mtime")
    ran = dict(re.findall(r"^(\w+)\s+(\d+)$", res.stdout + res.stderr, flags=re.M))
    assert {k for k in ran if k != "total"} == {"personalise", "discs", "fe_subject", "viewer_subject"}, ran
    base = wd / "results/subjects/demo"
    table = pd.read_csv(base / "discs.tsv", sep="\t")
    assert table["disc"].tolist() == ["L2_L3"] and table["status"].tolist() == ["ok"]
    dnodes, dtets = io.read_vtu(base / "discs" / "L2_L3.vtu")
    assert len(dtets) == table["tetrahedra"][0]
    vert = [io.read_vtu(base / "vertebrae" / f"{lv}.vtu") for lv in ("L2", "L3")]
    offset = sum(len(n) for n, _ in vert)
    # Abaqus: the disc's element set, its nodes after the vertebrae's, its material
    inp = meshio.read(base / "fe/demo.inp")
    np.testing.assert_allclose(inp.points[offset:], dnodes, rtol=0, atol=1e-9)
    ids = inp.cell_sets_dict["disc_L2_L3"]["tetra"]
    assert len(ids) == len(dtets)
    np.testing.assert_array_equal(sorted_rows(inp.cells_dict["tetra"][ids]), sorted_rows(dtets + offset))
    np.testing.assert_array_equal(np.sort(inp.cell_sets_dict["annulus"]["tetra"]), np.sort(ids))
    text = (base / "fe/demo.inp").read_text()
    assert "*MATERIAL, NAME=annulus\n*ELASTIC\n5.5, 0.42\n*DENSITY\n1e-09" in text
    assert "*SOLID SECTION, ELSET=annulus, MATERIAL=annulus" in text
    # Gmsh: a physical group per part, the disc's elements with its modulus
    msh = meshio.read(base / "fe/demo.msh")
    assert msh.field_data["disc_L2_L3"][0] == 3
    phys = msh.cell_data_dict["gmsh:physical"]["tetra"]
    assert (phys == 3).sum() == len(dtets)
    np.testing.assert_allclose(msh.cell_data_dict["modulus_mpa"]["tetra"][phys == 3], 5.5)
    # FEBio: the material, the element set and its domain
    fnodes, materials, blocks, sets, domains = read_feb(base / "fe/demo.feb")
    assert materials["annulus"]["E"] == 5.5 and materials["annulus"]["v"] == 0.42
    assert len(sets["disc_L2_L3"]) == len(dtets) and domains["disc_L2_L3_annulus"] == "annulus"
    np.testing.assert_allclose(fnodes[offset:], dnodes, rtol=0, atol=1e-9)
    mats = pd.read_csv(base / "fe/materials.tsv", sep="\t").set_index("material")
    assert mats.loc["annulus", "elements"] == len(dtets) and mats.loc["annulus", "modulus_mpa"] == 5.5
    assert "disc L2/L3" in (base / "viewer.html").read_text()
    assert (base / "discs.png").stat().st_size > 10_000
