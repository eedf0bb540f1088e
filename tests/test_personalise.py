"""The per-subject personalisation stage: every level kriged, written, stacked; bad input loses nothing."""
from __future__ import annotations

import types

import numpy as np
import pandas as pd
import pytest
from scipy.spatial import Delaunay

from vertebraflow import io, stages
from vertebraflow.kriging import ControlPointError
from vertebraflow.landmarks_io import read_points, write_csv
from vertebraflow.spine import read_multiblock

# a 40 mm box standing in for a standard vertebra; LPS: +x left, -y anterior, +z superior
CORNERS = np.array([[x, y, z] for x in (-20.0, 20.0) for y in (-20.0, 20.0) for z in (-20.0, 20.0)])
LANDMARKS = {
    "endplate_center_front": (0.0, -15.0, 20.0), "endplate_center_back": (0.0, 5.0, 20.0),
    "left_pedicle_front": (12.0, 8.0, 10.0), "left_pedicle_back": (12.0, 14.0, 10.0),
    "right_pedicle_front": (-12.0, 8.0, 10.0), "right_pedicle_back": (-12.0, 14.0, 10.0),
}


def kuhn_tets():
    """The cube's six tets around its main diagonal (corner index = 4x + 2y + z bits)."""
    from itertools import permutations

    tets = []
    for order in permutations((4, 2, 1)):
        path = [0]
        for step in order:
            path.append(path[-1] + step)
        tets.append(path)
    return np.array(tets, dtype=np.int64)


def box_model(folder, dz):
    """Surface (hull triangles, outward), decimated (the same) and tets of a box shifted by dz."""
    v = CORNERS + [0.0, 0.0, dz]
    nodes = v
    tets = kuhn_tets()
    p = nodes[tets]
    neg = np.einsum("ij,ij->i", p[:, 1] - p[:, 0], np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0])) < 0
    tets[neg] = tets[neg][:, [0, 2, 1, 3]]
    hull = Delaunay(v).convex_hull
    centre = v.mean(axis=0)
    n = np.cross(v[hull[:, 1]] - v[hull[:, 0]], v[hull[:, 2]] - v[hull[:, 0]])
    inward = np.einsum("ij,ij->i", n, v[hull[:, 0]] - centre) < 0
    hull[inward] = hull[inward][:, [0, 2, 1]]
    folder.mkdir(parents=True, exist_ok=True)
    io.write_ply(folder / "mc.ply", v, hull)
    io.write_ply(folder / "decimated.ply", v, hull)
    io.write_vtu(folder / "cdt.vtu", nodes, tets)
    write_csv(folder / "landmarks.csv", {k: np.add(p, [0, 0, dz]) for k, p in LANDMARKS.items()})
    return {"initial": folder / "landmarks.csv", "surface": folder / "mc.ply",
            "decimated": folder / "decimated.ply", "tets": folder / "cdt.vtu"}


def affine(theta_deg, shift):
    t = np.radians(theta_deg)  # rotation about the AP (y) axis, a frontal tilt
    A = 1.05 * np.array([[np.cos(t), 0, np.sin(t)], [0, 1, 0], [-np.sin(t), 0, np.cos(t)]])
    return lambda p: np.asarray(p, dtype=np.float64) @ A.T + shift


def outputs(folder):
    names = {"vertebrae": "vertebrae", "deformation": "deformation.tsv", "vtm": "spine.vtm",
             "ply": "spine.ply", "png": "spine.png", "indices": "indices.json"}
    return types.SimpleNamespace(**{k: folder / v for k, v in names.items()})


@pytest.fixture
def subject(tmp_path):
    levels = {"L1": 45.0, "L2": 0.0}  # dz of each box (L1 above L2)
    standard = {lv: box_model(tmp_path / "standard" / lv, dz) for lv, dz in levels.items()}
    maps = {"L1": affine(8.0, [3.0, 0.0, 1.0]), "L2": affine(-4.0, [-1.0, 2.0, 0.0])}
    final = {}
    for lv in levels:
        final[lv] = tmp_path / "subject" / f"{lv}.csv"
        write_csv(final[lv], {k: maps[lv](p) for k, p in read_points(standard[lv]["initial"]).items()})
    return standard, final, maps, tmp_path


def test_every_level_moves_by_the_field_and_the_spine_is_stacked(subject):
    standard, final, maps, tmp = subject
    out = outputs(tmp / "results" / "s1")
    stages.personalise_subject("s1", ["L2", "L1"], standard, final, out)
    for lv in ("L1", "L2"):
        v0, f0 = io.read_ply(standard[lv]["surface"])
        v1, f1 = io.read_ply(out.vertebrae / f"{lv}.ply")
        np.testing.assert_array_equal(f1, f0)
        # linear drift + linear kernel reproduce an affine map of the control points exactly
        np.testing.assert_allclose(v1, maps[lv](v0), atol=1e-9)
        n0, t0 = io.read_vtu(standard[lv]["tets"])
        n1, t1 = io.read_vtu(out.vertebrae / f"{lv}.vtu")
        np.testing.assert_array_equal(t1, t0)
        np.testing.assert_allclose(n1, maps[lv](n0), atol=1e-9)
        assert (out.vertebrae / f"{lv}_decimated.ply").is_file()
    table = pd.read_csv(out.deformation, sep="\t")
    assert table["level"].tolist() == ["L1", "L2"]  # anatomical order, cranial first
    assert (table["max_control_point_residual_mm"] < 1e-9).all() and (table["inverted_tets"] == 0).all()
    np.testing.assert_allclose(table["volume_ratio"], 1.05 ** 3, rtol=1e-5)  # TSV keeps 6 digits
    assert sorted(read_multiblock(out.vtm)) == ["L1", "L2"]
    idx = io.read_json(out.indices)
    assert idx["subject"] == "s1" and out.png.stat().st_size > 5000 and out.ply.stat().st_size > 0


def test_a_bad_level_fails_the_subject_naming_the_file_and_leaves_nothing(subject):
    standard, final, _, tmp = subject
    rows = final["L2"].read_text().splitlines()
    rows[2] = rows[2].rsplit(",", 1)[0] + ",nan"
    final["L2"].write_text("\n".join(rows) + "\n")
    out = outputs(tmp / "results" / "s1")
    with pytest.raises(ControlPointError, match="L2.csv"):
        stages.personalise_subject("s1", ["L1", "L2"], standard, final, out)
    assert not (tmp / "results" / "s1").exists() or not any((tmp / "results" / "s1").iterdir())


def test_rerun_replaces_the_vertebrae_folder_whole(subject):
    standard, final, _, tmp = subject
    out = outputs(tmp / "results" / "s1")
    stages.personalise_subject("s1", ["L1", "L2"], standard, final, out)
    (out.vertebrae / "stale.ply").write_text("left over")
    stages.personalise_subject("s1", ["L1"], {"L1": standard["L1"]}, {"L1": final["L1"]}, out)
    assert sorted(p.name for p in out.vertebrae.iterdir()) == ["L1.ply", "L1.vtu", "L1_decimated.ply"]
    assert not list(out.vertebrae.parent.glob(".vertebrae.*"))  # no temporary folder left


def test_vtu_round_trip_is_exact_and_readable_by_meshio(tmp_path):
    import meshio

    rng = np.random.default_rng(1)
    nodes = rng.normal(size=(50, 3)) * 10
    tets = Delaunay(nodes).simplices
    io.write_vtu(tmp_path / "t.vtu", nodes, tets, cell_data={"volume_mm3": np.arange(len(tets), dtype=float)})
    n, t = io.read_vtu(tmp_path / "t.vtu")
    np.testing.assert_array_equal(n, nodes)
    np.testing.assert_array_equal(t, tets)
    m = meshio.read(tmp_path / "t.vtu")
    np.testing.assert_array_equal(m.cell_data_dict["volume_mm3"]["tetra"], np.arange(len(tets)))


def test_read_vtu_refuses_a_missing_or_foreign_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.vtu"):
        io.read_vtu(tmp_path / "nope.vtu")
    (tmp_path / "bad.vtu").write_text("not xml")
    with pytest.raises(ValueError, match="bad.vtu"):
        io.read_vtu(tmp_path / "bad.vtu")
