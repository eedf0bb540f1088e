"""Personalisation against real shapes: surface distances, point fits, the accuracy table."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from vertebraflow.personalisation import accuracy as A
from vertebraflow.personalisation.fits import fit_affine, fit_rigid, fit_similarity, principal_stretches
from vertebraflow.geometry.mesh import random_surface_points
from vertebraflow.personalisation.surface_distance import TriangleSurface

from conftest import ACCURACY, KRIGING
from test_control_points import label_levels
from oracles import point_to_surface_distance


def random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


@pytest.fixture(scope="module")
def real():
    """L2, L3 and L4 of the bundled CT (reference label at 1 mm): surface and control points."""
    return {lv: label_levels(1.0)[lv][1:] for lv in ("L2", "L3", "L4")}   # shared with tests/test_control_points.py


# ------------------------------------------------------------------ distances
def test_surface_distance_equals_vtk(real):
    (v, f), _ = real["L3"]
    (v2, f2), _ = real["L4"]
    v2 = v2 - v2.mean(axis=0) + v.mean(axis=0)        # overlapping, 1-10 mm apart
    pts, _, _ = random_surface_points(v2, f2, 1500, seed=1)
    pts = np.vstack([pts, pts[:200] + 15.0])           # and some far away
    from vertebraflow.meshing.decimate import decimate

    for V, F in ((v, f), decimate(v, f, target_vertices=1500)):   # fine and uneven triangles
        ref = point_to_surface_distance(pts, V, F)
        exact = TriangleSurface(V, F, exact=True).distance(pts)
        np.testing.assert_allclose(exact, ref, atol=1e-9)
    quick = TriangleSurface(v, f, exact=False).distance(pts)
    ref = point_to_surface_distance(pts, v, f)
    err = quick - ref
    assert err.min() > -1e-9                            # never too close: a real triangle's distance
    assert (err > 1e-6).mean() < 0.005 and err.max() < 0.05, (err.max(), (err > 1e-6).sum())


def test_samples_are_on_the_surface_and_deterministic(real):
    (v, f), _ = real["L3"]
    a, idx, bary = random_surface_points(v, f, 400, seed=7)
    b, _, _ = random_surface_points(v, f, 400, seed=7)
    np.testing.assert_array_equal(a, b)
    assert point_to_surface_distance(a, v, f).max() < 1e-9
    np.testing.assert_allclose(bary.sum(axis=1), 1.0)
    # area-weighted: the samples' mean is the surface's area centroid
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    centroid = (tri.mean(axis=1) * area[:, None]).sum(0) / area.sum()
    many, _, _ = random_surface_points(v, f, 20000, seed=1)
    assert np.linalg.norm(many.mean(axis=0) - centroid) < 0.5


# ------------------------------------------------------------------ fits
def test_fits_recover_known_maps():
    rng = np.random.default_rng(3)
    x = rng.normal(scale=20.0, size=(21, 3))
    R, t = random_rotation(rng), rng.uniform(-50, 50, 3)
    for fit, A_true in ((fit_rigid, R), (fit_similarity, 1.3 * R)):
        A_fit, t_fit = fit(x, x @ A_true.T + t)
        np.testing.assert_allclose(A_fit, A_true, atol=1e-10)
        np.testing.assert_allclose(t_fit, t, atol=1e-9)
    M = R @ np.diag([1.2, 0.9, 1.05]) @ random_rotation(rng)
    A_fit, t_fit = fit_affine(x, x @ M.T + t)
    np.testing.assert_allclose(A_fit, M, atol=1e-10)
    np.testing.assert_allclose(principal_stretches(A_fit), [1.2, 1.05, 0.9], atol=1e-10)
    # a rigid fit of a scaled set is still a rotation
    A_fit, _ = fit_rigid(x, 2.0 * x)
    np.testing.assert_allclose(A_fit @ A_fit.T, np.eye(3), atol=1e-12)


def test_pairs_of_levels():
    by_scan = {"lumbar": ["L3", "L1", "L2", "L5", "L4"], "thoracic": ["T12"]}
    pairs = A.pairs_of_levels(by_scan, all_pairs=False)
    assert pairs == [("L1", "L2"), ("L2", "L1"), ("L2", "L3"), ("L3", "L2"), ("L3", "L4"), ("L4", "L3"),
                     ("L4", "L5"), ("L5", "L4")]
    assert ("T12", "L1") not in A.pairs_of_levels({"a": ["T12", "L2"], "b": ["L1"]}, all_pairs=False)   # another scan
    assert A.pairs_of_levels({"a": ["L1", "L3"]}, all_pairs=False) == []                                # not neighbours
    assert len(A.pairs_of_levels(by_scan, all_pairs=True)) == 5 * 4


# ------------------------------------------------------------------ the table
def test_identical_shapes_give_zero_distance(real):
    """Target = the source moved rigidly (points too): every method recovers it exactly."""
    (v, f), pts = real["L3"]
    rng = np.random.default_rng(1)
    R, t = random_rotation(rng), rng.uniform(-30, 30, 3)
    moved = {n: R @ p + t for n, p in pts.items()}
    src = A.Level("L3", (v, f), pts, samples=ACCURACY["samples"], seed=ACCURACY["seed"])
    dst = A.Level("L4", (v @ R.T + t, f), moved, samples=ACCURACY["samples"], seed=ACCURACY["seed"])
    rows = A.pair_rows(src, dst, 0, noise_mm=(0.0,), trials=1, seed=ACCURACY["seed"], **KRIGING)
    assert len(rows) == 4 * 2
    for r in rows:
        assert r["max_mm"] < 1e-6, r


def test_table_on_real_neighbours(real):
    levels = {lv: real[lv] for lv in ("L2", "L3")}
    pairs = A.pairs_of_levels({"ct": list(levels)}, all_pairs=ACCURACY["all_pairs"])
    kw = dict(trials=4, samples=300, seed=ACCURACY["seed"], noise_mm=tuple(ACCURACY["noise_mm"]), **KRIGING)
    rows, _ = A.accuracy_table(levels, pairs, **kw)
    again, _ = A.accuracy_table(levels, pairs, **kw)
    assert rows == again                                                   # seeded
    t = pd.DataFrame(rows)
    assert list(t.columns) == A.COLUMNS and len(t) == 2 * 4 * 2 * 3
    assert (t.loc[t.noise_mm == 0, "trials"] == 1).all() and (t.loc[t.noise_mm > 0, "trials"] == 4).all()
    assert (t[["mean_mm", "rms_mm", "p95_mm", "max_mm"]].diff(axis=1).iloc[:, 1:] >= 0).all().all()  # ordered
    k = t.set_index(["source", "target", "method", "point_set", "noise_mm"])
    for s, d in pairs:
        clean = k.xs((s, d), level=("source", "target"))["mean_mm"]
        assert clean[("kriging", "extended", 0.0)] < clean[("rigid", "extended", 0.0)]
        assert k.loc[(s, d, "kriging", "six", 2.0), "mean_mm"] > k.loc[(s, d, "kriging", "six", 0.0), "mean_mm"]
        assert 0.5 < k.loc[(s, d, "rigid", "six", 0.0), "mean_mm"] < 3.0
    assert (t.loc[t.point_set == "extended", "points"] == 21).all()
    assert (t.loc[t.point_set == "six", "points"] == 6).all()


@pytest.mark.slow
def test_the_workflow_writes_the_table_and_its_picture(workflow_run):
    t = pd.read_csv(workflow_run / "results/tables/personalisation_accuracy.tsv", sep="\t")
    assert len(t) == 8 * 4 * 2 * 3                       # L1..L5 neighbours both ways x methods x sets x noise
    assert set(zip(t.source, t.target)) == {("L1", "L2"), ("L2", "L1"), ("L2", "L3"), ("L3", "L2"),
                                            ("L3", "L4"), ("L4", "L3"), ("L4", "L5"), ("L5", "L4")}
    assert np.isfinite(t[["mean_mm", "rms_mm", "p95_mm", "max_mm", "mean_mm_sd"]].to_numpy()).all()
    clean = t[t.noise_mm == 0].set_index(["source", "target", "method", "point_set"])["mean_mm"]
    assert (clean.xs("six", level="point_set") < 2.5).all()
    # the extended set makes kriging better than a rigid fit of the same points on every pair
    ext = clean.xs("extended", level="point_set").unstack("method")
    assert (ext["kriging"] < ext["rigid"]).all(), ext
    assert (workflow_run / "results/tables/personalisation_accuracy.png").stat().st_size > 20_000
    bench = pd.read_csv(workflow_run / "results/benchmarks/personalisation_accuracy.tsv", sep="\t")
    print(f"\npersonalisation accuracy rule: {bench['s'].iloc[0]:.1f} s, {bench['max_rss'].iloc[0]:.0f} MB")
