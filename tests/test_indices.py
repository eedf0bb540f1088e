"""Spinal indices by their clinical definitions, measured on the geometry.

1. Conventions and signs on synthetic vertebrae (ellipsoidal bodies, known poses).
2. The non-circular test: a synthetic spine made by rotating whole *real* standard
   vertebrae (L1-L5 of the bundled CT) by known angles about known axes, personalised by
   the workflow's kriging from the rotated control points; the truth is computed here,
   by this file's own implementation of the definitions, on the rotated meshes (and is
   itself checked against the imposed angles); the indices must read back within 1 deg,
   and within the stated tolerances with 1 mm noise on the points.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from vertebraflow.personalisation.kriging import KrigingDeformation
from vertebraflow.anatomy import CONTROL_POINTS
from vertebraflow.personalisation.indices import level_measures, spine_indices

from test_control_points import LEVELS, label_levels
from test_spine_model import LOCAL, LUMBAR, body_mesh, mirror, place, pose, synthetic_spine


def spine_with_meshes(**kw):
    lms, poses = synthetic_spine(**kw)
    return lms, {lv: body_mesh(*poses[lv], res=40) for lv in lms}


# ------------------------------------------------------------------ 1. conventions, synthetic
@pytest.mark.parametrize("angle", [-20.0, -5.0, 7.0, 30.0])
def test_signs_of_single_rotations(angle):
    for kind in ("frontal", "sagittal", "axial"):
        R = pose(**{kind: angle})
        pts = place(R, np.zeros(3))
        m = level_measures(pts, body_mesh(R, np.zeros(3), res=40))
        e = m["endplates"]
        want = {"frontal": (angle, 0.0, 0.0), "sagittal": (0.0, angle, 0.0), "axial": (0.0, 0.0, angle)}[kind]
        for plate in ("superior", "inferior"):
            assert e[plate]["coronal_deg"] == pytest.approx(want[0], abs=1e-6), (kind, plate)
            if kind != "axial":   # an axial turn keeps the plates where they are (seen along y/x they turn)
                assert e[plate]["sagittal_deg"] == pytest.approx(want[1], abs=1e-6), (kind, plate)
            assert e[plate]["source"] == "surface"
        assert m["frontal_tilt_deg"] == pytest.approx(want[0], abs=1e-9)
        assert m["axial_rotation_deg"] == pytest.approx(want[2], abs=1e-9)
    # positive frontal = the patient's left side higher; positive axial = left pedicle posterior
    lm = place(pose(frontal=angle), np.zeros(3))
    assert np.sign(lm["left_pedicle_superior"][2] - lm["right_pedicle_superior"][2]) == np.sign(angle)
    lm = place(pose(axial=angle), np.zeros(3))
    assert np.sign(lm["left_pedicle_superior"][1] - lm["right_pedicle_superior"][1]) == np.sign(angle)


def test_cobb_takes_the_most_tilted_end_plates():
    tilts = [6.0, 2.0, -1.0, -9.0, -3.0]
    lms, meshes = spine_with_meshes(frontal=tilts, axial=[0.0] * 5)
    shuffled = {lv: lms[lv] for lv in ("L4", "L1", "L5", "L3", "L2")}
    ind = spine_indices(shuffled, meshes)
    assert ind["levels"] == list(LUMBAR)
    assert ind["cobb"]["angle_deg"] == pytest.approx(15.0, abs=1e-6)      # L1 superior (+6) .. L4 inferior (-9)
    assert (ind["cobb"]["upper_level"], ind["cobb"]["lower_level"]) == ("L1", "L4")
    assert ind["cobb"]["convex_side"] == "left"
    mirrored = spine_indices(mirror(lms), {lv: (v * [-1, 1, 1], f[:, ::-1]) for lv, (v, f) in meshes.items()})
    assert mirrored["cobb"]["angle_deg"] == pytest.approx(15.0, abs=1e-6)
    assert mirrored["cobb"]["convex_side"] == "right"
    straight, sm = spine_with_meshes(frontal=[0.0] * 5, axial=[0.0] * 5)
    s = spine_indices(straight, sm)
    assert s["cobb"]["angle_deg"] == pytest.approx(0.0, abs=1e-6) and s["cobb"]["convex_side"] is None
    json.dumps(ind)


def test_lordosis_uses_s1_when_present_and_says_so():
    sag = [-8.0, 0.0, 5.0, 12.0, 25.0]
    lms, meshes = spine_with_meshes(frontal=[0.0] * 5, axial=[0.0] * 5, sagittal=sag)
    ind = spine_indices(lms, meshes)
    lo = ind["lordosis"]
    assert lo["angle_deg"] == pytest.approx(25.0 - (-8.0), abs=1e-6)     # L5 inferior - L1 superior
    assert (lo["upper"], lo["lower"]) == ("L1 superior", "L5 inferior") and "S1 not present" in lo["note"]
    levels = ("L1", "L2", "L3", "L4", "S1")
    lms, poses = synthetic_spine(levels=levels, frontal=[0.0] * 5, axial=[0.0] * 5, sagittal=sag)
    ind = spine_indices(lms, {lv: body_mesh(*poses[lv], res=40) for lv in levels})
    assert ind["lordosis"]["angle_deg"] == pytest.approx(33.0, abs=1e-6)
    assert ind["lordosis"]["lower"] == "S1 superior" and ind["lordosis"]["note"] == "L1 superior to S1 superior"


def test_kyphosis_is_t4_to_t12():
    levels = tuple(f"T{i}" for i in range(4, 13))
    sag = list(np.linspace(20.0, -15.0, len(levels)))
    lms, poses = synthetic_spine(levels=levels, frontal=[0.0] * 9, axial=[0.0] * 9, sagittal=sag)
    ind = spine_indices(lms, {lv: body_mesh(*poses[lv], res=40) for lv in levels})
    assert ind["kyphosis"]["angle_deg"] == pytest.approx(35.0, abs=1e-6)
    assert (ind["kyphosis"]["upper"], ind["kyphosis"]["lower"]) == ("T4 superior", "T12 inferior")
    assert ind["lordosis"]["angle_deg"] is None and "not present" in ind["lordosis"]["reason"]
    part = spine_indices({lv: lms[lv] for lv in levels[2:]},
                         {lv: body_mesh(*poses[lv], res=40) for lv in levels[2:]})
    assert part["kyphosis"]["angle_deg"] is None and "T4 is not present" in part["kyphosis"]["reason"]
    one = spine_indices({"L3": lms["T8"]})
    assert one["cobb"]["angle_deg"] is None and "reason" in one["cobb"]


def test_rim_points_stand_in_for_the_surface():
    R = pose(frontal=8.0, sagittal=-5.0)
    local = dict(LOCAL)
    for plate, z in (("superior", 12.0), ("inferior", -12.0)):
        local |= {f"endplate_{plate}_anterior": np.array([0.0, -14.0, z]),
                  f"endplate_{plate}_posterior": np.array([0.0, 14.0, z]),
                  f"endplate_{plate}_left": np.array([18.0, 0.0, z]),
                  f"endplate_{plate}_right": np.array([-18.0, 0.0, z])}
    pts = {n: R @ p for n, p in local.items()}
    e = level_measures(pts)["endplates"]
    assert e["superior"]["source"] == "rim points"
    assert e["superior"]["coronal_deg"] == pytest.approx(8.0, abs=1e-9)
    # the plate's normal turned by -5 deg about x, then by 8 deg about y: seen from the side
    # its plate slopes by atan(tan(-5 deg) / cos(8 deg))
    expected = np.degrees(np.arctan(np.tan(np.radians(-5.0)) / np.cos(np.radians(8.0))))
    assert e["inferior"]["sagittal_deg"] == pytest.approx(expected, abs=1e-9)
    assert level_measures({n: pts[n] for n in CONTROL_POINTS})["endplates"] is None   # neither surface nor rims


# ------------------------------------------------------------------ 2. real vertebrae, known rotations
def _rot(axis, deg):
    k = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    a = np.radians(deg)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K


def _truth_plane(v, f, centre, axis, sign):
    """This test's own end plate: the definition (module docstring) re-implemented."""
    tri = v[f]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    rel = v - centre
    h = rel @ axis
    r = np.linalg.norm(rel - h[:, None] * axis, axis=1)
    sel = (r <= 12.0) & (sign * h >= -5.0) & (sign * h <= 3.0) & (sign * (n @ axis) >= np.cos(np.radians(45.0)))
    p = v[sel]
    normal = np.linalg.svd(p - p.mean(0))[2][2]
    return normal if normal @ axis > 0 else -normal


def _coronal(nrm):
    d = np.cross([0.0, 1.0, 0.0], nrm)
    return np.degrees(np.arctan2(d[2], d[0]))


def _sagittal(nrm):
    d = np.cross(nrm, [1.0, 0.0, 0.0])
    return np.degrees(np.arctan2(d[2], d[1]))


def _truth(points, meshes):
    """Indices by their definitions, computed here on the rotated vertebrae."""
    out = {}
    for lv, pts in points.items():
        v, f = meshes[lv]
        s = pts["endplate_superior_center"] - pts["endplate_inferior_center"]
        s /= np.linalg.norm(s)
        lat = (0.5 * (pts["left_pedicle_superior"] + pts["left_pedicle_inferior"])
               - 0.5 * (pts["right_pedicle_superior"] + pts["right_pedicle_inferior"]))
        lat = lat - (lat @ s) * s
        lat /= np.linalg.norm(lat)
        x = np.array([1.0, 0, 0]) - s[0] * s
        x /= np.linalg.norm(x)
        sup = _truth_plane(v, f, pts["endplate_superior_center"], s, 1.0)
        inf = _truth_plane(v, f, pts["endplate_inferior_center"], s, -1.0)
        out[lv] = {"sup_cor": _coronal(sup), "inf_cor": _coronal(inf), "sup_sag": _sagittal(sup),
                   "inf_sag": _sagittal(inf), "axial": np.degrees(np.arctan2(np.cross(x, lat) @ s, x @ lat))}
    levels = sorted(out, key=lambda lv: int(lv[1:]))
    pairs = [(a, b) for i, a in enumerate(levels) for b in levels[i + 1:]]
    up, lo = max(pairs, key=lambda p: abs(out[p[0]]["sup_cor"] - out[p[1]]["inf_cor"]))
    return out, {"cobb": abs(out[up]["sup_cor"] - out[lo]["inf_cor"]), "cobb_levels": (up, lo),
                 "lordosis": out["L5"]["inf_sag"] - out["L1"]["sup_sag"]}


@pytest.fixture(scope="module")
def standard():
    """L1-L5 standard models from the bundled CT (reference label, 1 mm): surface + control points."""
    return {lv: label_levels(1.0)[lv][1:] for lv in LEVELS}      # shared with tests/test_control_points.py


#: imposed rotations per level: frontal (about the patient's AP axis), axial (about the
#: level's own superior axis), sagittal (about the patient's lateral axis), degrees
IMPOSED = {"L1": (14.0, 4.0, -6.0), "L2": (6.0, 11.0, -2.0), "L3": (-1.0, 18.0, 1.0), "L4": (-8.0, 9.0, 4.0),
           "L5": (-13.0, 2.0, 9.0)}


def rotated_spine(standard, noise_mm=0.0, seed=0, names=None):
    """Each standard vertebra turned whole by IMPOSED (about its end plates' midpoint) and moved;
    the points (+ noise) -> the workflow's kriging -> personalised meshes."""
    rng = np.random.default_rng(seed)
    final, rotated_meshes, personalised, truth_points = {}, {}, {}, {}
    for i, (lv, ((v, f), pts)) in enumerate(standard.items()):
        fr, ax, sg = IMPOSED[lv]
        o = 0.5 * (pts["endplate_superior_center"] + pts["endplate_inferior_center"])
        s = pts["endplate_superior_center"] - pts["endplate_inferior_center"]
        R = _rot([1.0, 0, 0], sg) @ _rot([0, -1.0, 0], fr) @ _rot(s, ax)
        t = o - R @ o + np.array([3.0 * i, -2.0, 5.0])
        use = names or list(pts)
        truth_points[lv] = {n: R @ pts[n] + t for n in use}
        final[lv] = {n: p + rng.normal(0.0, noise_mm, 3) for n, p in truth_points[lv].items()}
        rotated_meshes[lv] = (v @ R.T + t, f)
        k = KrigingDeformation({n: pts[n] for n in use}, final[lv], drift="constant", prealign="rigid")
        personalised[lv] = (k.apply(v), f)
    return final, personalised, truth_points, rotated_meshes


def test_truth_follows_the_imposed_angles(standard):
    """The test's truth is not the module's: it moves with the imposed rotations as the definitions say.

    A rotation about the patient's AP axis changes every coronal angle by exactly its
    angle; a rotation about a level's own superior axis changes its axial rotation by
    exactly its angle.
    """
    points = {lv: p for lv, (_, p) in standard.items()}
    meshes = {lv: s for lv, (s, _) in standard.items()}
    base, _ = _truth(points, meshes)
    for kind in ("frontal", "axial"):
        pts, ms = {}, {}
        for lv, ((v, f), p) in standard.items():
            fr, ax, _ = IMPOSED[lv]
            o = 0.5 * (p["endplate_superior_center"] + p["endplate_inferior_center"])
            R = (_rot([0, -1.0, 0], fr) if kind == "frontal"
                 else _rot(p["endplate_superior_center"] - p["endplate_inferior_center"], ax))
            pts[lv] = {n: R @ (q - o) + o for n, q in p.items()}
            ms[lv] = ((v - o) @ R.T + o, f)
        turned, _ = _truth(pts, ms)
        for lv in standard:
            fr, ax, _ = IMPOSED[lv]
            if kind == "frontal":
                for key in ("sup_cor", "inf_cor"):
                    assert turned[lv][key] - base[lv][key] == pytest.approx(fr, abs=1e-6), (lv, key)
            else:
                assert turned[lv]["axial"] - base[lv]["axial"] == pytest.approx(ax, abs=1e-6), lv


def test_rotated_real_vertebrae_read_back_within_one_degree(standard):
    final, personalised, truth_points, rotated_meshes = rotated_spine(standard)
    per, spinal = _truth(truth_points, rotated_meshes)
    ind = spine_indices(final, personalised)
    for lv in standard:
        got, want = ind["per_level"][lv], per[lv]
        e = got["endplates"]
        for key, value in (("sup_cor", e["superior"]["coronal_deg"]), ("inf_cor", e["inferior"]["coronal_deg"]),
                           ("sup_sag", e["superior"]["sagittal_deg"]), ("inf_sag", e["inferior"]["sagittal_deg"]),
                           ("axial", got["axial_rotation_deg"])):
            assert abs(value - want[key]) < 1.0, (lv, key, value, want[key])
    assert abs(ind["cobb"]["angle_deg"] - spinal["cobb"]) < 1.0
    assert (ind["cobb"]["upper_level"], ind["cobb"]["lower_level"]) == spinal["cobb_levels"]
    assert abs(ind["lordosis"]["angle_deg"] - spinal["lordosis"]) < 1.0
    assert spinal["cobb"] > 20.0 and ind["cobb"]["convex_side"] == "left"      # a real curve was imposed
    # the personalised meshes are the rotated ones (kriging reproduces a rigid map)
    for lv in standard:
        assert np.abs(personalised[lv][0] - rotated_meshes[lv][0]).max() < 1e-6


#: With 1 mm Gaussian noise (per axis) on the subject's control points, the indices read
#: back within these tolerances (degrees, the worst of 20 seeded trials; the worst level
#: for the axial rotation).  Measured (mean / max |error|): six points Cobb 1.6 / 4.8,
#: lordosis 1.8 / 4.9, axial 2.7 / 6.4; six + extended Cobb 1.6 / 3.4, lordosis 2.3 / 6.9
#: (noisy rim points tilt the end plates they sit on), axial 2.8 / 6.4 (docs/validation.md, "Spinal indices").
NOISE_TOLERANCE_DEG = {"six": {"cobb": 6.0, "lordosis": 6.0, "axial": 8.0},
                       "extended": {"cobb": 5.0, "lordosis": 8.0, "axial": 8.0}}


@pytest.mark.slow
@pytest.mark.parametrize("point_set", ["six", "extended"])
def test_rotated_real_vertebrae_with_1mm_noise(standard, point_set):
    names = list(CONTROL_POINTS) if point_set == "six" else None
    _, _, truth_points, rotated_meshes = rotated_spine(standard, names=names)
    _, spinal = _truth(truth_points, rotated_meshes)
    per_truth, _ = _truth(truth_points, rotated_meshes)
    errors = {"cobb": [], "lordosis": [], "axial": []}
    for seed in range(20):
        final, personalised, _, _ = rotated_spine(standard, noise_mm=1.0, seed=seed + 1, names=names)
        ind = spine_indices(final, personalised)
        errors["cobb"].append(abs(ind["cobb"]["angle_deg"] - spinal["cobb"]))
        errors["lordosis"].append(abs(ind["lordosis"]["angle_deg"] - spinal["lordosis"]))
        errors["axial"].append(max(abs(ind["axial_rotation_deg"][lv] - per_truth[lv]["axial"]) for lv in standard))
    summary = {k: (round(float(np.mean(v)), 2), round(float(np.max(v)), 2)) for k, v in errors.items()}
    print(f"\n1 mm noise, {point_set} points: |error| mean, max over 20 trials (deg): {summary}")
    for key, tol in NOISE_TOLERANCE_DEG[point_set].items():
        assert max(errors[key]) < tol, (key, summary)
