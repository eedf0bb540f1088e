"""Example subjects: similarity fit, the paper's subject in our frame, the synthetic scoliosis."""
from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.distance import pdist

from vertebraflow.kriging import KrigingDeformation
from vertebraflow.landmarks_io import LANDMARKS, read_point_pairs
from vertebraflow.spine import spine_indices, vertebra_frame
from vertebraflow.subjects import (
    synthetic_cohort,
    apply_similarity, paper_subject_final_points, paper_subject_fit, scoliosis_demo_final_points,
    similarity_transform,
)

from conftest import DATA
from test_spine import LUMBAR, body_mesh, mirror, rot_frontal, synthetic_spine

PAPER = [DATA / "control_points" / f"paper_subject{i}.csv" for i in (1, 2)]


def random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return q


def arr(points):
    return np.array([points[n] for n in LANDMARKS])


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
def test_paper_frame_is_right_handed_posterior_left_inferior():
    """The paper's own frame: x posterior, y patient left, z inferior (a proper rotation of LPS)."""
    initial, _ = read_point_pairs(PAPER[0])
    _, R = vertebra_frame(initial)
    expected = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # columns: L, P, S
    assert np.abs(R - expected).max() < 0.15                   # within ~8 degrees per axis
    assert np.linalg.det(expected) == 1.0


@pytest.mark.parametrize("path", PAPER, ids=["subject1", "subject2"])
def test_paper_subject_mapped_into_our_frame(path):
    initial, final = read_point_pairs(path)
    rng = np.random.default_rng(3)
    R, s, t = random_rotation(rng), 0.45, np.array([4.0, -120.0, 320.0])
    ours = {n: s * R @ initial[n] + t for n in LANDMARKS}      # our detector = the paper's, moved
    got, rms = paper_subject_final_points(path, ours)
    assert rms < 1e-9
    for n in LANDMARKS:
        np.testing.assert_allclose(got[n], s * R @ final[n] + t, atol=1e-9)
    fit = paper_subject_fit(path, ours)
    assert fit["left_is_left"] and fit["reflection_rms_mm"] < 1e-9
    # displacement transfer: only the subject's displacement, rotated and scaled
    noisy = {n: p + rng.normal(scale=2.0, size=3) for n, p in ours.items()}
    got, rms = paper_subject_final_points(path, noisy, transfer="displacement")
    assert rms > 0.5
    for n in LANDMARKS:
        fit = paper_subject_fit(path, noisy)
        np.testing.assert_allclose(got[n], noisy[n] + fit["s"] * fit["R"] @ (final[n] - initial[n]), atol=1e-9)
    with pytest.raises(ValueError, match="transfer"):
        paper_subject_final_points(path, ours, transfer="nope")


def test_paper_subject_reflected_frame_is_detected():
    """Landmarks of a mirror-image vertebra: only a reflection fits, and the check says so."""
    initial, _ = read_point_pairs(PAPER[0])
    M = np.diag([-1.0, 1.0, 1.0])
    ours = {n: M @ initial[n] for n in LANDMARKS}           # same names, mirrored geometry
    fit = paper_subject_fit(PAPER[0], ours)
    assert fit["reflection_rms_mm"] < 1e-9 < 1.0 < fit["rms_mm"]
    assert fit["reflection_det"] == pytest.approx(-1.0)


def test_paper_subject_on_anatomical_landmarks_reports_misfit():
    """Our synthetic anatomical L3 vs the paper's points: the proper fit is the best one."""
    lms, _ = synthetic_spine()
    fit = paper_subject_fit(PAPER[0], lms["L3"])
    assert fit["left_is_left"]
    # the best orthogonal fit is already a proper rotation: no handedness problem
    assert fit["reflection_det"] == pytest.approx(1.0)
    assert fit["reflection_rms_mm"] == pytest.approx(fit["rms_mm"], abs=1e-9)
    # ... but the paper's points are not placed like anatomical ones (pedicle points ~75 mm
    # apart, spanning the body): a similarity leaves ~12 mm RMS and shrinks by ~0.4
    assert 8.0 < fit["rms_mm"] < 16.0 and 0.3 < fit["s"] < 0.5


# ------------------------------------------------------------------ the synthetic scoliosis
@pytest.mark.parametrize("cobb", [10.0, 25.0, 40.0])
def test_scoliosis_demo_cobb_is_measured(cobb):
    lms, _ = synthetic_spine()
    natural = spine_indices(lms)
    assert natural["cobb"]["angle_deg"] > 3.0                     # the natural spine is not straight
    final, truth = scoliosis_demo_final_points(lms, cobb_deg=cobb)
    json.dumps(truth)
    ind = spine_indices(final)
    assert abs(ind["cobb"]["angle_deg"] - cobb) < 0.5
    assert abs(ind["cobb"]["angle_deg"] - truth["cobb_deg"]) < 1e-6   # exact by construction
    assert (ind["cobb"]["upper_level"], ind["cobb"]["lower_level"]) == ("L1", "L5")
    assert ind["cobb"]["convex_side"] == truth["convex_side"] == "left"
    for lv in LUMBAR:
        assert ind["per_level"][lv]["frontal_tilt_deg"] == pytest.approx(
            truth["per_level"][lv]["imposed_frontal_tilt_deg"], abs=1e-6)
    tilts = [truth["per_level"][lv]["imposed_frontal_tilt_deg"] for lv in LUMBAR]
    np.testing.assert_allclose(tilts, np.linspace(cobb / 2, -cobb / 2, 5), atol=1e-12)

    # without removing the natural tilt first the Cobb angle would be off (the test can fail)
    naive = {}
    for lv in LUMBAR:
        o, _ = vertebra_frame(lms[lv])
        Rf = rot_frontal(truth["per_level"][lv]["imposed_frontal_tilt_deg"])
        naive[lv] = {n: Rf @ (p - o) + o for n, p in lms[lv].items()}
    assert abs(spine_indices(naive)["cobb"]["angle_deg"] - cobb) > 0.5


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
        o0, _ = vertebra_frame(lms[lv])
        o1, _ = vertebra_frame(final[lv])
        np.testing.assert_allclose(o1 - o0, [truth["per_level"][lv]["lateral_shift_mm"], 0, 0], atol=1e-9)
    # a given apex shift rescales the curve; convex right mirrors the tilts
    _, t2 = scoliosis_demo_final_points(lms, cobb_deg=25.0, lateral_shift_mm=12.0)
    assert max(abs(p["lateral_shift_mm"]) for p in t2["per_level"].values()) == pytest.approx(12.0)
    fr, t3 = scoliosis_demo_final_points(lms, cobb_deg=25.0, convex="right")
    ind = spine_indices(fr)
    assert ind["cobb"]["convex_side"] == "right" and ind["cobb"]["angle_deg"] == pytest.approx(25.0, abs=1e-6)
    assert t3["per_level"]["L3"]["lateral_shift_mm"] < -3.0
    # the mirrored spine's demo measures the same Cobb angle
    fm, _ = scoliosis_demo_final_points(mirror(lms), cobb_deg=25.0)
    assert spine_indices(fm)["cobb"]["angle_deg"] == pytest.approx(25.0, abs=1e-6)
    # a straight demo (cobb 0) is straight
    f0, t0 = scoliosis_demo_final_points(lms, cobb_deg=0.0)
    assert spine_indices(f0)["cobb"]["angle_deg"] == pytest.approx(0.0, abs=1e-9)
    assert t0["convex_side"] is None
    with pytest.raises(ValueError):
        scoliosis_demo_final_points({"L1": lms["L1"]})


def test_kriging_with_demo_points_moves_mesh_rigidly():
    lms, poses = synthetic_spine()
    final, truth = scoliosis_demo_final_points(lms, cobb_deg=40.0)
    for lv in ("L1", "L3", "L5"):
        v, _ = body_mesh(*poses[lv], res=16)
        moved = KrigingDeformation(lms[lv], final[lv], drift="linear", kernel="linear").apply(v)
        sel = np.random.default_rng(0).choice(len(v), size=150, replace=False)
        np.testing.assert_allclose(pdist(moved[sel]), pdist(v[sel]), atol=1e-6)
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
        measured = spine_indices(final)["cobb"]["angle_deg"]
        assert measured == pytest.approx(truth["cobb_deg"], abs=0.5)
        cobbs.append(truth["cobb_deg"])
    assert 0.0 <= min(cobbs) and max(cobbs) <= 40.0 and np.std(cobbs) > 5.0  # subjects differ
    assert {t["convex_side"] for _, t in a.values()} == {"left", "right"}


def test_synthetic_cohort_noise_is_the_requested_size():
    lms, _ = synthetic_spine()
    clean = synthetic_cohort(lms, 30, seed=5, noise_mm=0.0)
    noisy = synthetic_cohort(lms, 30, seed=5, noise_mm=0.5)
    d = np.concatenate([arr(noisy[s][0][lv]) - arr(clean[s][0][lv]) for s in clean for lv in lms])
    assert 0.4 < d.std() < 0.6 and abs(d.mean()) < 0.1
