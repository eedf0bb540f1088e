"""The per-subject personalisation stage: every level kriged, written, stacked; bad input loses nothing."""
from __future__ import annotations

import types

import numpy as np
import pandas as pd
import pytest
from scipy.spatial import Delaunay

from vertebraflow import io

from vertebraflow.stages.personalise import personalise_subject
from vertebraflow.workflow.config import schema_defaults
from vertebraflow.personalisation.kriging import ControlPointError
from vertebraflow.io.control_points import read_points, write_csv
from vertebraflow.spine.model import read_multiblock

# a 40 mm box standing in for a standard vertebra; LPS: +x left, -y anterior, +z superior
CORNERS = np.array([[x, y, z] for x in (-20.0, 20.0) for y in (-20.0, 20.0) for z in (-20.0, 20.0)])
CONTROL_POINTS = {
    "endplate_superior_center": (0.0, -5.0, 20.0), "endplate_inferior_center": (0.0, -5.0, -20.0),
    "left_pedicle_superior": (12.0, 14.0, 12.0), "left_pedicle_inferior": (12.0, 14.0, -2.0),
    "right_pedicle_superior": (-12.0, 14.0, 12.0), "right_pedicle_inferior": (-12.0, 14.0, -2.0),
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


def grid_tets(lo, hi, n):
    """A regular n^3 grid of nodes over the box, each cell cut into the 6 Kuhn tets."""
    axes = [np.linspace(a, b, n) for a, b in zip(lo, hi)]
    nodes = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    idx = np.arange(n ** 3).reshape(n, n, n)
    corner = np.stack(np.meshgrid(*[np.arange(n - 1)] * 3, indexing="ij"), -1).reshape(-1, 3)
    offsets = [(c >> 2 & 1, c >> 1 & 1, c & 1) for c in range(8)]
    cells = np.stack([idx[corner[:, 0] + a, corner[:, 1] + b, corner[:, 2] + c] for a, b, c in offsets], axis=1)
    return nodes, np.concatenate([cells[:, t] for t in kuhn_tets()])


def box_model(folder, dz):
    """Surface (hull triangles, outward), decimated (the same) and tets (a 5^3 grid) of a box shifted by dz."""
    v = CORNERS + [0.0, 0.0, dz]
    nodes, tets = grid_tets(v.min(axis=0), v.max(axis=0), 5)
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
    write_csv(folder / "landmarks.csv", {k: np.add(p, [0, 0, dz]) for k, p in CONTROL_POINTS.items()})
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
    personalise_subject("s1", ["L2", "L1"], standard, final, **vars(out),
                        **(schema_defaults()["kriging"] | {"drift": "linear", "prealign": "none"}))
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
    np.testing.assert_allclose(table[["stretch_max", "stretch_mid", "stretch_min"]], 1.05, rtol=1e-5)
    assert table["warnings"].isna().all()          # nothing implausible: empty cells
    assert (table["control_points"] == 6).all() and (table["interpenetration_mm"] == 0).all()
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
        personalise_subject("s1", ["L1", "L2"], standard, final, **vars(out), **schema_defaults()["kriging"])
    assert not (tmp / "results" / "s1").exists() or not any((tmp / "results" / "s1").iterdir())


def test_rerun_replaces_the_vertebrae_folder_whole(subject):
    standard, final, _, tmp = subject
    out = outputs(tmp / "results" / "s1")
    personalise_subject("s1", ["L1", "L2"], standard, final, **vars(out), **schema_defaults()["kriging"])
    (out.vertebrae / "stale.ply").write_text("left over")
    personalise_subject("s1", ["L1"], {"L1": standard["L1"]}, {"L1": final["L1"]}, **vars(out), **schema_defaults()["kriging"])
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


# ------------------------------------------------------------------ plausibility: warnings, refusals
def _rewrite(path, move):
    pts = read_points(path)
    write_csv(path, {n: move(n, np.asarray(p)) for n, p in pts.items()})


def test_implausible_deformations_are_warned_about_not_refused(subject):
    standard, final, _, tmp = subject
    # L1 stretched 1.8x along x (beyond 1.25), L2 pushed 8 mm up into L1 (the boxes 5 mm apart)
    _rewrite(final["L1"], lambda n, p: p * [1.8, 1.0, 1.0])
    _rewrite(final["L2"], lambda n, p: p + [0.0, 0.0, 8.0])
    out = outputs(tmp / "results" / "s1")
    personalise_subject("s1", ["L1", "L2"], standard, final, **vars(out), **schema_defaults()["kriging"])
    t = pd.read_csv(out.deformation, sep="\t").set_index("level")
    assert t.loc["L1", "stretch_max"] > 1.25 and t.loc["L2", "stretch_max"] < 1.25
    assert "principal stretch" in t.loc["L1", "warnings"] and "volume ratio" in t.loc["L1", "warnings"]
    assert t.loc["L1", "interpenetration_with"] == "L2" and t.loc["L1", "interpenetration_mm"] > 1.0
    assert "interpenetrates L2 by" in t.loc["L1", "warnings"] and "interpenetrates L1 by" in t.loc["L2", "warnings"]
    plaus = io.read_json(out.indices)["plausibility"]
    assert plaus["L1"]["warnings"] == t.loc["L1", "warnings"]


def test_an_inverted_tet_is_warned_about(subject):
    standard, final, _, tmp = subject
    pts = read_points(final["L2"])
    a, b = pts["left_pedicle_superior"].copy(), pts["left_pedicle_inferior"].copy()
    _rewrite(final["L2"], lambda n, p: b if n == "left_pedicle_superior" else a if n == "left_pedicle_inferior" else p)
    out = outputs(tmp / "results" / "s1")
    personalise_subject("s1", ["L2"], {"L2": standard["L2"]}, {"L2": final["L2"]}, **vars(out), **schema_defaults()["kriging"])
    t = pd.read_csv(out.deformation, sep="\t")
    assert t["inverted_tets"][0] > 0 and "inverted tet" in t["warnings"][0]


@pytest.mark.parametrize("case", ["far", "mirrored", "metres", "coplanar"])
def test_degenerate_subject_points_are_refused_naming_file_and_row(subject, case):
    standard, final, _, tmp = subject
    path = final["L2"]
    if case == "far":
        _rewrite(path, lambda n, p: p + [0.0, 35.0, 0.0] if n == "right_pedicle_inferior" else p)
        needles = ["row 7", "right_pedicle_inferior", "similarity of the other five", "33.3 mm from the standard"]
    elif case == "mirrored":     # an asymmetric standard (one pedicle lower), then left and right swapped
        _rewrite(standard["L2"]["initial"], lambda n, p: p - [0, 0, 6.0] if n.startswith("left_pedicle") else p)
        pts = read_points(standard["L2"]["initial"])
        swap = {n: n.replace("left", "@").replace("right", "left").replace("@", "right") for n in pts}
        write_csv(path, {n: pts[swap[n]] + [0.0, 0.0, 1.0] for n in pts})
        needles = ["after the best similarity", "left and right swapped?"]
    elif case == "metres":
        _rewrite(path, lambda n, p: p / 1000.0)
        needles = ["span 0.001", "times the standard model's points", "are they in mm?"]
    else:
        _rewrite(path, lambda n, p: np.array([p[0], p[1], 3.0]))
        needles = ["final points: all 6 points (rows 2-7) are coplanar"]
    out = outputs(tmp / "results" / "s1")
    with pytest.raises(ControlPointError) as err:
        personalise_subject("s1", ["L1", "L2"], standard, final, **vars(out), **schema_defaults()["kriging"])
    msg = str(err.value)
    assert str(path) in msg, msg
    for needle in needles:
        assert needle in msg, (needle, msg)
    assert not (tmp / "results" / "s1").exists() or not any((tmp / "results" / "s1").iterdir())
