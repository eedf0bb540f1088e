"""Dual kriging personalisation: exactness, affine reproduction, independent solve, input checks."""
from __future__ import annotations


import numpy as np
import pytest

from vertebraflow.personalisation.kriging import (
    CONTROL_POINTS, ControlPointError, KrigingDeformation, drift_basis,
)
from vertebraflow.geometry.mesh import self_intersections
from vertebraflow.geometry.tets import tet_inversions
from vertebraflow.io.control_points import read_point_pairs, read_points
from vertebraflow.geometry.mesh import from_polydata, is_closed_manifold, signed_volume

from conftest import DATA
from oracles import direct_kriging_evaluate, direct_kriging_solve

PAPER = [DATA / "control_points" / f"paper_subject{i}.csv" for i in (1, 2)]
COMBOS = [("linear", "constant"), ("linear", "linear"), ("cubic", "linear"),
          ("thin_plate_spline", "linear")]


def _sphere(center, radius, res=60):
    from vtkmodules.vtkFiltersSources import vtkSphereSource

    src = vtkSphereSource()
    src.SetCenter(*map(float, center))
    src.SetRadius(float(radius))
    src.SetThetaResolution(res)
    src.SetPhiResolution(res)
    src.Update()
    return from_polydata(src.GetOutput())


def _random_affine(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    rot = q * np.sign(np.diag(r))
    if np.linalg.det(rot) < 0:
        rot[:, 0] *= -1
    scale = np.diag(rng.uniform(0.8, 1.25, size=3))
    shear = np.eye(3) + np.triu(rng.uniform(-0.2, 0.2, size=(3, 3)), k=1)
    return rot @ scale @ shear, rng.uniform(-30, 30, size=3)


@pytest.fixture(scope="module")
def paper1():
    return read_point_pairs(PAPER[0])


# ------------------------------------------------------------------ exactness
@pytest.mark.parametrize("path", PAPER, ids=["table2_subject1", "table3_subject2"])
@pytest.mark.parametrize("kernel,drift", COMBOS)
def test_paper_points_interpolate_exactly(path, kernel, drift):
    initial, final = read_point_pairs(path)
    k = KrigingDeformation(initial, final, drift=drift, kernel=kernel)
    moved = k.apply(np.array([initial[n] for n in CONTROL_POINTS]))
    assert np.abs(moved - np.array([final[n] for n in CONTROL_POINTS])).max() < 1e-6
    assert np.abs(k.residuals()).max() < 1e-6
    assert k.names == list(CONTROL_POINTS)


def test_paper_table2_moves_the_model(paper1):
    initial, final = paper1
    k = KrigingDeformation(initial, final)
    centre = k.initial.mean(axis=0)
    v, f = _sphere(centre, 40.0, res=40)
    moved = k.apply(v)
    shift = np.linalg.norm(moved - v, axis=1)
    # the field is not the identity and not wild: displacements of the order of the landmarks'
    assert 1.0 < shift.mean() < 3 * np.linalg.norm(k.displacements, axis=1).max()
    assert is_closed_manifold(moved, f) and signed_volume(moved, f) > 0
    assert self_intersections(moved, f) == 0
    assert k.summary()["max_residual_mm"] < 1e-6


# ------------------------------------------------------------------ affine reproduction
@pytest.mark.parametrize("kernel", ["linear", "cubic", "thin_plate_spline"])
def test_affine_map_of_landmarks_is_affine_on_every_vertex(paper1, kernel):
    rng = np.random.default_rng(7)
    A, t = _random_affine(rng)
    initial = paper1[0]
    final = {n: A @ p + t for n, p in initial.items()}
    v, _ = _sphere(np.mean(list(initial.values()), axis=0), 60.0)
    moved = KrigingDeformation(initial, final, drift="linear", kernel=kernel).apply(v)
    assert np.abs(moved - (v @ A.T + t)).max() < 1e-6


def test_constant_drift_does_not_reproduce_affine(paper1):
    # the check above can fail: with only a constant drift an affine map is not reproduced
    rng = np.random.default_rng(7)
    A, t = _random_affine(rng)
    initial = paper1[0]
    final = {n: A @ p + t for n, p in initial.items()}
    v, _ = _sphere(np.mean(list(initial.values()), axis=0), 60.0)
    moved = KrigingDeformation(initial, final, drift="constant").apply(v)
    assert np.abs(moved - (v @ A.T + t)).max() > 1.0


# ------------------------------------------------------------------ independent solve
@pytest.mark.parametrize("kernel,drift", COMBOS)
def test_matches_direct_solve(paper1, kernel, drift):
    k = KrigingDeformation(*paper1, drift=drift, kernel=kernel)
    d, c = direct_kriging_solve(k.initial, k.displacements, kernel, drift)
    pts = np.random.default_rng(1).uniform(k.initial.min(0) - 50, k.initial.max(0) + 50, size=(2000, 3))
    ref = direct_kriging_evaluate(pts, k.initial, d, c, kernel, drift)
    assert np.abs(k.displacement(pts) - ref).max() < 1e-8
    # the direct solution really solves eq. 14: interpolates, and P^T d = 0
    assert np.abs(direct_kriging_evaluate(k.initial, k.initial, d, c, kernel, drift)
                  - k.displacements).max() < 1e-9
    assert np.abs(drift_basis(k.initial, drift).T @ d).max() < 1e-9


def test_scipy_linear_kernel_sign_is_minus_h(paper1):
    # SciPy's 'linear' kernel is -r: its weights are the paper's d with the sign flipped
    k = KrigingDeformation(*paper1)
    d, _ = direct_kriging_solve(k.initial, k.displacements, "linear", "linear")
    np.testing.assert_allclose(k._rbf._coeffs[:6], -d, atol=1e-10)


def test_quadratic_drift_with_more_points():
    rng = np.random.default_rng(3)
    x = rng.uniform(0, 100, size=(15, 3))
    y = x + rng.normal(scale=3.0, size=x.shape)
    k = KrigingDeformation(x, y, drift="quadratic", landmarks=None)
    d, c = direct_kriging_solve(x, y - x, "linear", "quadratic")
    pts = rng.uniform(-20, 120, size=(500, 3))
    assert np.abs(k.displacement(pts) - direct_kriging_evaluate(pts, x, d, c, "linear", "quadratic")).max() < 1e-8
    assert np.abs(k.residuals()).max() < 1e-6


# ------------------------------------------------------------------ nugget = smoothing
def test_nugget_smooths(paper1):
    exact = KrigingDeformation(*paper1)
    res = [np.abs(KrigingDeformation(*paper1, nugget=g).residuals()).max() for g in (1.0, 10.0, 100.0)]
    assert np.abs(exact.residuals()).max() < 1e-9
    assert 1e-3 < res[0] < res[1] < res[2]
    k = KrigingDeformation(*paper1, nugget=10.0)
    d, c = direct_kriging_solve(k.initial, k.displacements, "linear", "linear", nugget=10.0)
    pts = np.random.default_rng(2).uniform(0, 200, size=(300, 3))
    assert np.abs(k.displacement(pts) - direct_kriging_evaluate(pts, k.initial, d, c)).max() < 1e-8


# ------------------------------------------------------------------ bad input -> file and row named
def _paired(tmp_path, edit=None, name="points.csv"):
    """paper_subject1.csv, optionally edited: ``edit(rows)`` gets the data rows as lists of str."""
    lines = PAPER[0].read_text().splitlines()
    rows = [line.split(",") for line in lines[1:]]
    if edit:
        edit(rows)
    path = tmp_path / name
    path.write_text("\n".join([lines[0]] + [",".join(r) for r in rows]) + "\n")
    return path


def _fit(path, **kw):
    return KrigingDeformation(*read_point_pairs(path), **kw)


def _copy(src_row, dst_row, cols):
    def edit(rows):  # rows[i] is file row i + 2 (header is row 1)
        for c in cols:
            rows[dst_row - 2][c] = rows[src_row - 2][c]
    return edit


INITIAL, FINAL = [1, 2, 3], [4, 5, 6]


def _set(row, col, value):
    def edit(rows):
        rows[row - 2][col] = value
    return edit


BAD = {
    "duplicate_initial": (_copy(3, 5, INITIAL), {}, ["initial", "row 5", "row 3", "left_pedicle_back",
                                                    "endplate_center_back", "right_pedicle_inferior",
                                                    "endplate_inferior_center", "coincides"]),
    "near_duplicate_initial": (lambda r: (_copy(3, 5, INITIAL)(r), r[3].__setitem__(1, "124.5000004")),
                               {}, ["row 5", "row 3", "coincides"]),
    "duplicate_final": (_copy(6, 7, FINAL), {}, ["final", "row 7", "row 6", "coincides"]),
    "misspelt_name": (_set(4, 0, "left_pedicle_frnt"), {}, ["row 4", "left_pedicle_frnt", "do not know",
                                                           "missing landmark(s) ['right_pedicle_superior']"]),
    "missing_row": (lambda r: r.pop(4), {}, ["missing landmark(s) ['left_pedicle_superior']"]),
    "nan": (_set(3, 3, "nan"), {}, ["row 3", "initial_z", "'nan'", "not finite"]),
    "inf_final": (_set(6, 5, "-inf"), {}, ["row 6", "final_y", "'-inf'"]),
    "not_a_number": (_set(7, 2, "1O0.3"), {}, ["row 7", "initial_y", "'1O0.3'"]),
    "coplanar": (lambda r: [row.__setitem__(3, "10.0") for row in r], {}, ["initial points", "coplanar",
                                                                          "rank 3 < 4"]),
    "collinear": (lambda r: [row.__setitem__(slice(1, 4), [str(i), str(2 * i), str(3 * i)])
                             for i, row in enumerate(r)], {}, ["initial points", "collinear"]),
    "quadratic_needs_10": (None, {"drift": "quadratic"}, ["needs at least 10", "6 control point(s)"]),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_control_points_name_file_and_row(tmp_path, case):
    edit, kw, needles = BAD[case]
    path = _paired(tmp_path, edit)
    with pytest.raises(ControlPointError) as err:
        _fit(path, **kw)
    msg = str(err.value)
    assert str(path) in msg, msg
    for needle in needles:
        assert needle in msg, (needle, msg)


def test_coplanar_is_fine_for_constant_drift(tmp_path):
    path = _paired(tmp_path, lambda r: [row.__setitem__(3, "10.0") for row in r])
    k = _fit(path, drift="constant")
    assert np.abs(k.residuals()).max() < 1e-6


def test_final_file_named_when_final_is_bad(tmp_path):
    initial = read_points(_paired(tmp_path, name="standard.csv"), prefix="initial_")
    final_path = tmp_path / "subject.csv"
    final_path.write_text("landmark,x,y,z\n" + "".join(
        f"{n},{i},{i * i},{3 * i + 1}\n" for i, n in enumerate(CONTROL_POINTS[:5])) + f"{CONTROL_POINTS[5]},1,1,4\n")
    with pytest.raises(ControlPointError) as err:
        KrigingDeformation(initial, read_points(final_path))
    msg = str(err.value)
    assert str(final_path) in msg and "row 7" in msg and "row 3" in msg and "final" in msg


def test_markups_point_is_named(tmp_path):
    from vertebraflow.io.markups import write_markups_json

    initial, final = read_point_pairs(PAPER[0])
    final = dict(final)
    final["right_pedicle_inferior"] = final["endplate_superior_center"].copy()
    write_markups_json(tmp_path / "s.mrk.json", final)
    with pytest.raises(ControlPointError) as err:
        KrigingDeformation(initial, read_points(tmp_path / "s.mrk.json"))
    assert "s.mrk.json, markups[0].controlPoints[3]" in str(err.value)
    assert "markups[0].controlPoints[0]" in str(err.value)


def test_singular_system_from_scipy_is_reraised(tmp_path, monkeypatch):
    import vertebraflow.personalisation.kriging as kr

    class Singular:
        def __init__(self, *a, **k):
            raise np.linalg.LinAlgError("Singular matrix.")

    monkeypatch.setattr(kr, "RBFInterpolator", Singular)
    path = _paired(tmp_path)
    with pytest.raises(ControlPointError, match="singular") as err:
        _fit(path)
    assert str(path) in str(err.value) and "Singular matrix" in str(err.value)


def test_array_inputs_are_checked():
    x = np.random.default_rng(0).uniform(0, 50, size=(6, 3))
    with pytest.raises(ControlPointError, match=r"5 given, expected 6"):
        KrigingDeformation(x[:5], x[:5])
    bad = x.copy()
    bad[2, 1] = np.nan
    with pytest.raises(ControlPointError, match=r"final point.*not finite") as err:
        KrigingDeformation(x, bad)
    assert err.value.landmark == CONTROL_POINTS[2]
    with pytest.raises(ControlPointError, match=r"point 2.*not finite"):
        KrigingDeformation(x, bad, landmarks=None)
    with pytest.raises(ControlPointError, match="shape"):
        KrigingDeformation(x[:, :2], x[:, :2])
    with pytest.raises(ControlPointError, match="7 initial but 6 final|7 given"):
        KrigingDeformation(np.vstack([x, [[9, 9, 9]]]), x, landmarks=None)


def test_points_on_a_quadric_are_refused_for_quadratic_drift():
    rng = np.random.default_rng(5)
    u = rng.normal(size=(12, 3))
    on_sphere = 30 * u / np.linalg.norm(u, axis=1, keepdims=True) + 50
    with pytest.raises(ControlPointError, match="quadric"):
        KrigingDeformation(on_sphere, on_sphere + 1, drift="quadratic", landmarks=None)
    KrigingDeformation(on_sphere, on_sphere + 1, drift="linear", landmarks=None)  # fine


def test_bad_settings_are_value_errors(paper1):
    with pytest.raises(ValueError, match="drift"):
        KrigingDeformation(*paper1, drift="cubic")
    with pytest.raises(ValueError, match="kernel"):
        KrigingDeformation(*paper1, kernel="gaussian")
    with pytest.raises(ValueError, match="nugget"):
        KrigingDeformation(*paper1, nugget=-1)
    with pytest.raises(ValueError, match="not well posed"):
        KrigingDeformation(*paper1, kernel="cubic", drift="constant")
    assert KrigingDeformation(*paper1, kernel="thin_plate", drift=1).kernel == "thin_plate_spline"


# ------------------------------------------------------------------ mesh checks
def test_tet_inversions():
    nodes = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]], dtype=float)
    tets = np.array([[0, 1, 2, 3], [1, 2, 3, 4]])
    assert tet_inversions(nodes, tets[:1]) == 0
    assert tet_inversions(nodes, tets[:, [0, 2, 1, 3]]) == 2 - tet_inversions(nodes, tets)
    assert tet_inversions(nodes * [-1, 1, 1], tets[:1]) == 1  # mirrored
    flat = nodes.copy()
    flat[3] = [0.5, 0.5, 0]
    assert tet_inversions(flat, tets[:1]) == 1  # zero volume counts
    assert tet_inversions(nodes, np.zeros((0, 4), int)) == 0


def _tet_grid(lo, hi, n):
    """Regular grid of n^3 nodes, each cell cut into the 6 Kuhn tets, positively oriented."""
    from itertools import permutations

    axes = [np.linspace(a, b, n) for a, b in zip(lo, hi)]
    nodes = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    idx = np.arange(n ** 3).reshape(n, n, n)
    corner = np.stack(np.meshgrid(*[np.arange(n - 1)] * 3, indexing="ij"), -1).reshape(-1, 3)
    tets = []
    for perm in permutations(range(3)):
        step, path = np.zeros(3, int), [corner.copy()]
        for axis in perm:
            step[axis] = 1
            path.append(corner + step)
        tets.append(np.stack([idx[c[:, 0], c[:, 1], c[:, 2]] for c in path], axis=1))
    tets = np.concatenate(tets)
    p = nodes[tets]
    det = np.einsum("ij,ij->i", p[:, 1] - p[:, 0], np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]))
    tets[det < 0] = tets[det < 0][:, [0, 2, 1, 3]]
    return nodes, tets


def test_deformed_tet_grid_has_no_inversions(paper1):
    initial = np.array([paper1[0][n] for n in CONTROL_POINTS])
    g, tets = _tet_grid(initial.min(0) - 10, initial.max(0) + 10, 10)
    assert tet_inversions(g, tets) == 0
    assert tet_inversions(KrigingDeformation(*paper1).apply(g), tets) == 0
    # a folding deformation is detected: swap two landmarks' targets
    fin = dict(paper1[1])
    fin["left_pedicle_superior"], fin["right_pedicle_superior"] = fin["right_pedicle_superior"], fin["left_pedicle_superior"]
    assert tet_inversions(KrigingDeformation(paper1[0], fin).apply(g), tets) > 0


def test_self_intersections():
    v, f = _sphere([0, 0, 0], 10, res=30)
    assert self_intersections(v, f) == 0
    two = np.vstack([v, v + [5, 0, 0]]), np.vstack([f, f + len(v)])
    n = self_intersections(*two)
    assert 0 < n < len(two[1])


# ------------------------------------------------------------------ chunks (speed: benchmarks/bench_personalisation.py)
def test_apply_350k_vertices_in_chunks(paper1):
    k = KrigingDeformation(*paper1)
    pts = np.random.default_rng(0).uniform(k.initial.min(0) - 20, k.initial.max(0) + 20, size=(350_000, 3))
    moved = k.apply(pts)
    np.testing.assert_array_equal(k.apply(pts, chunk_size=50_000), moved)
    assert moved.shape == pts.shape
    np.testing.assert_array_equal(k.apply(pts[5]), moved[5])


# ------------------------------------------------------------------ the subject's points (issue 11/12)
def _subject(tmp_path, rows, name="subject.csv"):
    path = tmp_path / name
    path.write_text("landmark,x,y,z\n" + "".join(f"{n},{float(x)!r},{float(y)!r},{float(z)!r}\n"
                                                 for n, (x, y, z) in rows.items()))
    return path


@pytest.mark.parametrize("case", ["coplanar", "collinear"])
def test_flat_final_points_are_refused_naming_the_subject_file(tmp_path, paper1, case):
    """Before: coplanar final points were accepted (volume ratio 2e-14, 80k inverted tets)."""
    initial = paper1[0]
    if case == "coplanar":
        final = {n: np.array([p[0], p[1], 7.0]) for n, p in initial.items()}
    else:
        final = {n: np.array([i, 2.0 * i, 3.0 * i]) for i, n in enumerate(initial)}
    path = _subject(tmp_path, final)
    with pytest.raises(ControlPointError) as err:
        KrigingDeformation(initial, read_points(path))
    msg = str(err.value)
    assert str(path) in msg and f"final points: all 6 points (rows 2-7) are {case}" in msg, msg


def test_a_huge_final_coordinate_blames_the_subject_file(tmp_path, paper1):
    """Before: one final coordinate 1e300 gave an error naming the standard model's file."""
    initial = read_points(_paired(tmp_path, name="landmarks.csv"), prefix="initial_")
    final = {n: np.asarray(p) for n, p in paper1[1].items()}
    final["left_pedicle_superior"] = np.array([1e300, 0.0, 0.0])
    path = _subject(tmp_path, final)
    with pytest.raises(ControlPointError) as err:
        KrigingDeformation(initial, read_points(path))
    msg = str(err.value)
    assert str(path) in msg and "landmarks.csv" not in msg and "row 6" in msg and "out of range" in msg, msg


def test_an_ill_conditioned_residual_blames_the_final_points_when_the_matrix_is_fine(tmp_path, paper1, monkeypatch):
    import vertebraflow.personalisation.kriging as kr

    initial = read_points(_paired(tmp_path, name="landmarks.csv"), prefix="initial_")
    path = _subject(tmp_path, {n: np.asarray(p) for n, p in paper1[1].items()})
    monkeypatch.setattr(kr.KrigingDeformation, "residuals", lambda self: np.full((6, 3), 1e3))
    with pytest.raises(ControlPointError, match="check the final points") as err:
        KrigingDeformation(initial, read_points(path))
    assert str(path) in str(err.value) and "condition number" in str(err.value)
    monkeypatch.setattr(kr, "_system_condition", lambda *a: 1e20)
    with pytest.raises(ControlPointError, match="check the initial points") as err:
        KrigingDeformation(initial, read_points(path))
    assert "landmarks.csv" in str(err.value)


def test_a_final_name_the_standard_lacks_is_refused_with_its_row(tmp_path, paper1):
    final = {n: np.asarray(p) for n, p in paper1[1].items()} | {"spinous_process_tipp": np.array([1.0, 2, 3])}
    path = _subject(tmp_path, final)
    with pytest.raises(ControlPointError) as err:
        KrigingDeformation(paper1[0], read_points(path))
    msg = str(err.value)
    assert str(path) in msg and "row 8" in msg and "spinous_process_tipp" in msg and "unknown landmark" in msg


def test_the_names_both_give_are_used_at_least_the_six():
    """A standard with the extended set, a subject with the six and two more: eight points, exact there."""
    from vertebraflow.anatomy import EXTENDED

    rng = np.random.default_rng(4)
    names = list(CONTROL_POINTS) + list(EXTENDED)
    initial = {n: rng.uniform(-40, 40, 3) for n in names}
    subset = list(CONTROL_POINTS) + [EXTENDED[3], EXTENDED[0]]
    final = {n: initial[n] + rng.normal(0, 2.0, 3) for n in reversed(subset)}
    k = KrigingDeformation(initial, final)
    assert k.names == list(CONTROL_POINTS) + [EXTENDED[0], EXTENDED[3]]      # the six first, then the standard's order
    assert np.abs(k.residuals()).max() < 1e-9
    with pytest.raises(ControlPointError, match=r"final points: missing landmark\(s\) \['left_pedicle_inferior'\]"):
        KrigingDeformation(initial, {n: p for n, p in final.items() if n != "left_pedicle_inferior"})


def test_rigid_prealignment_moves_far_parts_rigidly(paper1):
    """prealign='rigid' + constant drift reproduces any rigid map exactly; with a linear drift
    prealignment changes nothing (the drift reproduces affine maps)."""
    rng = np.random.default_rng(11)
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    R = q * np.sign(np.diag(r))
    R = R if np.linalg.det(R) > 0 else -R
    t = rng.uniform(-30, 30, 3)
    initial = paper1[0]
    final = {n: R @ p + t for n, p in initial.items()}
    far = np.random.default_rng(0).uniform(-300, 300, size=(500, 3))
    k = KrigingDeformation(initial, final, drift="constant", prealign="rigid")
    assert np.abs(k.apply(far) - (far @ R.T + t)).max() < 1e-8
    assert np.abs(KrigingDeformation(initial, final, drift="constant").apply(far) - (far @ R.T + t)).max() > 10.0
    a = KrigingDeformation(*paper1, drift="linear", prealign="rigid").apply(far)
    b = KrigingDeformation(*paper1, drift="linear").apply(far)
    assert np.abs(a - b).max() < 1e-6
    assert np.abs(KrigingDeformation(*paper1, drift="constant", prealign="similarity").residuals()).max() < 1e-9
    with pytest.raises(ValueError, match="prealign"):
        KrigingDeformation(*paper1, prealign="affine")


def test_rigid_prealignment_is_steadier_under_noise(paper1):
    """1 mm noise on the six points: the farthest vertex of a model around them moves less with
    prealign='rigid' + constant drift than with the paper's linear drift (the arch, ~30 mm from
    the points, follows the rigid map instead of an extrapolated affine one)."""
    initial, final = paper1
    centre = np.mean(list(initial.values()), axis=0)
    v, _ = _sphere(centre, 80.0, res=30)
    rng = np.random.default_rng(5)
    moved = {}
    for kind, kw in (("linear", {"drift": "linear"}), ("rigid", {"drift": "constant", "prealign": "rigid"})):
        base = KrigingDeformation(initial, final, **kw).apply(v)
        moves = []
        for _ in range(20):
            noisy = {n: p + rng.normal(0.0, 1.0, 3) for n, p in final.items()}
            moves.append(np.linalg.norm(KrigingDeformation(initial, noisy, **kw).apply(v) - base, axis=1).max())
        moved[kind] = float(np.mean(moves))
    assert moved["rigid"] < 0.8 * moved["linear"], moved
