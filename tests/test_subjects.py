"""Example subjects: similarity fit, the paper's subject in our frame, the synthetic scoliosis."""
from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.distance import pdist

from vertebraflow.personalisation.kriging import KrigingDeformation
from vertebraflow.anatomy import CONTROL_POINTS
from vertebraflow.io.control_points import read_point_pairs
from vertebraflow.personalisation.fits import similarity_transform
from vertebraflow.personalisation.indices import spine_indices, vertebra_axes

from example_subjects import (  # tools/, on sys.path by conftest
    apply_similarity, paper_subject_final_points, paper_subject_fit, scoliosis_demo_final_points, synthetic_cohort,
)

from conftest import DATA
from test_control_points import label_levels
from test_spine_model import LUMBAR, body_mesh, synthetic_spine

PAPER = [DATA / "control_points" / f"paper_subject{i}.csv" for i in (1, 2)]


def random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return q


def arr(points):
    return np.array([points[n] for n in CONTROL_POINTS])


# ------------------------------------------------------------------ similarity
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_similarity_recovers_known_transform(seed):
    rng = np.random.default_rng(seed)
    src = rng.normal(scale=30.0, size=(6, 3))
    R, s, t = random_rotation(rng), rng.uniform(0.3, 3.0), rng.uniform(-100, 100, size=3)
    dst = s * src @ R.T + t
    s2, R2, t2 = similarity_transform(src, dst)
    assert abs(s2 - s) < 1e-9
    assert np.abs(R2 - R).max() < 1e-9
    assert np.abs(t2 - t).max() < 1e-9
    assert np.linalg.det(R2) == pytest.approx(1.0)
    # dicts are matched by name, whatever their order
    names = [f"p{i}" for i in range(6)]
    d_src = dict(zip(names, src))
    d_dst = dict(reversed(list(zip(names, dst))))
    s3, R3, t3 = similarity_transform(d_src, d_dst)
    assert abs(s3 - s) < 1e-9 and np.abs(R3 - R).max() < 1e-9 and np.abs(t3 - t).max() < 1e-9
    np.testing.assert_allclose(apply_similarity(src, s2, R2, t2), dst, atol=1e-9)


def test_similarity_never_reflects_unless_asked():
    rng = np.random.default_rng(5)
    src = rng.normal(scale=20.0, size=(6, 3))
    M = random_rotation(rng) @ np.diag([1.0, 1.0, -1.0])       # an improper rotation
    dst = 1.5 * src @ M.T + 3.0
    s, R, t = similarity_transform(src, dst)
    assert np.linalg.det(R) == pytest.approx(1.0)
    rms = np.sqrt(((apply_similarity(src, s, R, t) - dst) ** 2).sum(1).mean())
    assert rms > 1.0                                               # a rotation cannot do it
    s, R, t = similarity_transform(src, dst, allow_reflection=True)
    assert np.linalg.det(R) == pytest.approx(-1.0)
    assert abs(s - 1.5) < 1e-9 and np.abs(R - M).max() < 1e-9
    with pytest.raises(ValueError, match="collinear"):
        similarity_transform(np.outer(np.arange(4.0), [1, 2, 3]), rng.normal(size=(4, 3)))


# ------------------------------------------------------------------ the paper's subject
def test_paper_frame_read_through_the_mapping_is_a_rotation_of_ours():
    """With front = superior, back = inferior and left <-> right, the paper's frame is a proper
    rotation of LPS: our superior is its -x, our left its -y, our posterior its +z."""
    initial, _ = read_point_pairs(PAPER[0])
    _, R = vertebra_axes(initial)
    expected = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # columns: L, P, S
    assert np.abs(R - expected).max() < 0.3                    # within ~15 degrees per axis (13 measured)
    assert np.linalg.det(expected) == 1.0


@pytest.fixture(scope="module")
def detected():
    """Our detected six points of L1-L5 (the bundled CT's reference label, 1 mm)."""
    # the detector's six are the first six of its extended set (tests/test_control_points.py), shared with it
    return {lv: {n: label_levels(1.0)[lv][2][n] for n in CONTROL_POINTS} for lv in ("L1", "L2", "L3", "L4", "L5")}


@pytest.mark.parametrize("path", PAPER, ids=["subject1", "subject2"])
def test_the_mapping_is_the_one_a_similarity_fit_shows(path, detected):
    """Evidence for PAPER_NAMES: a proper similarity fits the paper's initial points onto ours
    (RMS 5-7 mm) only with the paper's left as the patient's right; keeping left = left, only a
    reflection fits (a rotation leaves >= 12 mm RMS)."""
    swap = {n: n.replace("left", "@").replace("right", "left").replace("@", "right") for n in CONTROL_POINTS}
    initial, _ = read_point_pairs(path)
    for lv, ours in detected.items():
        fit = paper_subject_fit(path, ours)
        assert fit["rms_mm"] < 7.0 and fit["left_is_left"], (lv, fit["rms_mm"])
        assert fit["reflection_det"] == pytest.approx(1.0)      # the best orthogonal fit is a rotation
        assert 0.4 < fit["s"] < 0.6
        unswapped = {swap[n]: p for n, p in initial.items()}
        s, R, t = similarity_transform(unswapped, ours)
        rms = np.sqrt(((apply_similarity(arr(unswapped), s, R, t) - arr(ours)) ** 2).sum(1).mean())
        s2, R2, t2 = similarity_transform(unswapped, ours, allow_reflection=True)
        rms2 = np.sqrt(((apply_similarity(arr(unswapped), s2, R2, t2) - arr(ours)) ** 2).sum(1).mean())
        assert rms > 12.0 and rms2 < 7.0 and np.linalg.det(R2) < 0, (lv, rms, rms2)


@pytest.mark.parametrize("path", PAPER, ids=["subject1", "subject2"])
def test_paper_subject_mapped_into_our_frame(path):
    initial, final = read_point_pairs(path)
    rng = np.random.default_rng(3)
    R, s, t = random_rotation(rng), 0.45, np.array([4.0, -120.0, 320.0])
    ours = {n: s * R @ initial[n] + t for n in CONTROL_POINTS}      # our detector = the paper's, moved
    got, rms = paper_subject_final_points(path, ours)
    assert rms < 1e-9
    for n in CONTROL_POINTS:
        np.testing.assert_allclose(got[n], s * R @ final[n] + t, atol=1e-9)
    fit = paper_subject_fit(path, ours)
    assert fit["left_is_left"] and fit["reflection_rms_mm"] < 1e-9
    # displacement transfer: only the subject's displacement, rotated and scaled
    noisy = {n: p + rng.normal(scale=2.0, size=3) for n, p in ours.items()}
    got, rms = paper_subject_final_points(path, noisy, transfer="displacement")
    assert rms > 0.5
    fit = paper_subject_fit(path, noisy)
    for n in CONTROL_POINTS:
        np.testing.assert_allclose(got[n], noisy[n] + fit["s"] * fit["R"] @ (final[n] - initial[n]), atol=1e-9)
    with pytest.raises(ValueError, match="transfer"):
        paper_subject_final_points(path, ours, transfer="nope")


def test_paper_subject_reflected_frame_is_detected():
    """ControlPoints of a mirror-image vertebra: only a reflection fits, and the check says so."""
    initial, _ = read_point_pairs(PAPER[0])
    M = np.diag([-1.0, 1.0, 1.0])
    ours = {n: M @ initial[n] for n in CONTROL_POINTS}           # same names, mirrored geometry
    fit = paper_subject_fit(PAPER[0], ours)
    assert fit["reflection_rms_mm"] < 1e-9 < 1.0 < fit["rms_mm"]
    assert fit["reflection_det"] == pytest.approx(-1.0)


# ------------------------------------------------------------------ the synthetic scoliosis
def spine_and_meshes():
    lms, poses = synthetic_spine()
    return lms, {lv: body_mesh(*poses[lv], res=40) for lv in lms}


@pytest.mark.parametrize("cobb", [10.0, 25.0, 40.0])
def test_scoliosis_demo_truth_is_read_back_through_kriging(cobb):
    """Whole levels rotated by known angles; the truth (definitions on the rotated geometry) is
    what the workflow's personalisation + measurement reads back."""
    lms, meshes = spine_and_meshes()
    final, truth = scoliosis_demo_final_points(lms, cobb_deg=cobb, apex_rotation_deg=15.0,
                                               standard_surfaces=meshes)
    json.dumps(truth)
    personalised = {lv: (KrigingDeformation(lms[lv], final[lv], drift="constant", prealign="rigid").apply(v), f)
                    for lv, (v, f) in meshes.items()}
    ind = spine_indices(final, personalised)
    assert abs(ind["cobb"]["angle_deg"] - truth["cobb_deg"]) < 1e-6
    assert (ind["cobb"]["upper_level"], ind["cobb"]["lower_level"]) == (truth["upper_level"], truth["lower_level"])
    assert ind["cobb"]["convex_side"] == truth["convex_side"] == "left"
    # the synthetic levels' plates are parallel to their frames: the Cobb angle is the imposed one
    # up to the natural tilts of the synthetic spine (+3 .. -4 deg)
    assert abs(truth["cobb_deg"] - cobb) < 8.0
    for lv in LUMBAR:
        assert ind["axial_rotation_deg"][lv] == pytest.approx(truth["per_level"][lv]["axial_rotation_deg"], abs=1e-6)
    imposed = [truth["per_level"][lv]["imposed_axial_rotation_deg"] for lv in LUMBAR]
    assert imposed == [0.0, 7.5, 15.0, 7.5, 0.0]                     # the apex rotates most
    tilts = [truth["per_level"][lv]["imposed_frontal_rotation_deg"] for lv in LUMBAR]
    np.testing.assert_allclose(tilts, np.linspace(cobb / 2, -cobb / 2, 5), atol=1e-12)


def test_scoliosis_demo_is_rigid_per_level_and_follows_the_curve():
    lms, _ = synthetic_spine()
    final, truth = scoliosis_demo_final_points(lms, cobb_deg=25.0)
    shifts = [truth["per_level"][lv]["lateral_shift_mm"] for lv in LUMBAR]
    assert shifts[0] == pytest.approx(0.0, abs=1e-9) and shifts[-1] == pytest.approx(0.0, abs=1e-9)
    assert shifts[2] > 3.0 and max(shifts) == shifts[2]            # apex to the convex (left) side
    for lv in LUMBAR:
        p0, p1 = arr(lms[lv]), arr(final[lv])
        np.testing.assert_allclose(pdist(p1), pdist(p0), atol=1e-9)      # rigid
        R = np.array(truth["per_level"][lv]["rotation"])
        t = np.array(truth["per_level"][lv]["translation"])
        np.testing.assert_allclose(p1, p0 @ R.T + t, atol=1e-9)
        o0, _ = vertebra_axes(lms[lv])
        o1, _ = vertebra_axes(final[lv])
        np.testing.assert_allclose(o1 - o0, [truth["per_level"][lv]["lateral_shift_mm"], 0, 0], atol=1e-9)
    _, t2 = scoliosis_demo_final_points(lms, cobb_deg=25.0, lateral_shift_mm=12.0)
    assert max(abs(p["lateral_shift_mm"]) for p in t2["per_level"].values()) == pytest.approx(12.0)
    _, t3 = scoliosis_demo_final_points(lms, cobb_deg=25.0, convex="right")
    assert t3["per_level"]["L3"]["lateral_shift_mm"] < -3.0
    assert t3["per_level"]["L3"]["imposed_axial_rotation_deg"] == -15.0    # towards the convexity
    with pytest.raises(ValueError):
        scoliosis_demo_final_points({"L1": lms["L1"]})


def test_kriging_with_demo_points_moves_mesh_rigidly():
    lms, poses = synthetic_spine()
    final, truth = scoliosis_demo_final_points(lms, cobb_deg=40.0)
    for lv in ("L1", "L3", "L5"):
        v, _ = body_mesh(*poses[lv], res=16)
        for kw in ({"drift": "linear"}, {"drift": "constant", "prealign": "rigid"}):
            moved = KrigingDeformation(lms[lv], final[lv], kernel="linear", **kw).apply(v)
            R = np.array(truth["per_level"][lv]["rotation"])
            t = np.array(truth["per_level"][lv]["translation"])
            np.testing.assert_allclose(moved, v @ R.T + t, atol=1e-6)
        assert np.abs(moved - v).max() > 5.0                          # it did move


# ------------------------------------------------------------------ the generated cohort
def test_synthetic_cohort_is_deterministic_and_each_spine_has_its_cobb_angle():
    lms, _ = synthetic_spine()
    a = synthetic_cohort(lms, 12, seed=3, noise_mm=0.0)
    b = synthetic_cohort(lms, 12, seed=3, noise_mm=0.0)
    assert list(a) == [f"cohort{i:04d}" for i in range(1, 13)]
    cobbs = []
    for sid, (final, truth) in a.items():
        assert sorted(final) == sorted(lms)
        for lv in lms:
            np.testing.assert_array_equal(arr(final[lv]), arr(b[sid][0][lv]))
        cobbs.append(truth["imposed_cobb_deg"])
    assert 0.0 <= min(cobbs) and max(cobbs) <= 40.0 and np.std(cobbs) > 5.0  # subjects differ
    assert {t["convex"] for _, t in a.values()} == {"left", "right"}


def test_synthetic_cohort_noise_is_the_requested_size():
    lms, _ = synthetic_spine()
    clean = synthetic_cohort(lms, 30, seed=5, noise_mm=0.0)
    noisy = synthetic_cohort(lms, 30, seed=5, noise_mm=0.5)
    d = np.concatenate([arr(noisy[s][0][lv]) - arr(clean[s][0][lv]) for s in clean for lv in lms])
    assert 0.4 < d.std() < 0.6 and abs(d.mean()) < 0.1
