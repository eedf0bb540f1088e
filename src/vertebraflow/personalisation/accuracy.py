"""How close does a personalised vertebra come to a real one? Adjacent levels of one scan.

For an ordered pair of levels (source -> target) of the same scan, the source's
``mc.ply`` is deformed from its control points onto the target's (Gaussian noise of
sigma ``accuracy.noise_mm`` per axis on the target's points, ``accuracy.trials`` seeded trials), by

* ``rigid`` / ``similarity`` / ``affine``: the least-squares fit of the points
  (:mod:`.fits`), applied to every vertex;
* ``kriging``: the dual kriging field through the points (the workflow's
  personalisation, :class:`~vertebraflow.personalisation.kriging.KrigingDeformation`);

with the ``six`` stereo-radiographic points or the ``extended`` set (every name both
levels have).  The deformed source is compared with the target's ``mc.ply`` by the
symmetric surface distance: point-to-surface distances of points sampled on each
surface to the other, pooled (``mean_mm``, ``rms_mm``, ``p95_mm``, ``max_mm``, averaged
over the trials; ``mean_mm_sd`` is their spread).

Cost (2,624 symmetric distances for 8 pairs): each surface is sampled once,
deterministically (``accuracy.samples`` area-weighted points per surface, seeded by the
level), and its triangles are indexed once.  Distances are point-to-triangle distances
to the nearest of the 8 triangles with the nearest centroids
(:class:`~.surface_distance.TriangleSurface` with ``exact=False``: on these fine,
even surfaces the same as VTK's exact distances to < 0.03 mm for 1 point in 1,000,
``tests/test_accuracy.py``).  The target -> deformed source direction needs no new
index for the rigid and similarity maps (the distance to ``s R S + t`` is ``s`` times
the distance of the pulled-back point to ``S``); for the affine map and kriging the
deformed source's triangles are indexed afresh (~5 ms of CPU).
"""
from __future__ import annotations

import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from .fits import FITS
from .surface_distance import TriangleSurface
from vertebraflow.anatomy import ALL_NAMES, CONTROL_POINTS, level_order, sorted_levels
from vertebraflow.geometry.mesh import random_surface_points
from vertebraflow.personalisation.kriging import KrigingDeformation

METHODS = ("rigid", "similarity", "affine", "kriging")
POINT_SETS = ("six", "extended")

COLUMNS = ["source", "target", "method", "point_set", "points", "noise_mm", "trials", "mean_mm", "rms_mm",
           "p95_mm", "max_mm", "mean_mm_sd"]


def pairs_of_levels(levels_by_scan, *, all_pairs):
    """Ordered (source, target) pairs of levels of the same scan.

    ``levels_by_scan``: ``{scan key: [levels]}``.  Adjacent levels only (anatomical
    neighbours, both directions: L1->L2, L2->L1, ...), or every ordered pair of
    different levels of a scan with ``all_pairs``.
    """
    out = []
    for levels in levels_by_scan.values():
        order = sorted_levels(levels)
        for a in order:
            for b in order:
                if a != b and (all_pairs or abs(level_order(a) - level_order(b)) == 1):
                    out.append((a, b))
    return sorted(out, key=lambda p: (level_order(p[0]), level_order(p[1])))


def point_names(source_points, target_points, point_set):
    """The names a point set uses for a pair: the six, or every name both levels have."""
    if point_set == "six":
        names = list(CONTROL_POINTS)
    elif point_set == "extended":
        names = [n for n in source_points if n in target_points]
    else:
        raise ValueError(f"point set {point_set!r}: expected one of {POINT_SETS}")
    missing = [n for n in names if n not in source_points or n not in target_points]
    if missing:
        raise ValueError(f"point set {point_set!r}: levels lack {missing}")
    return names


class Deformation:
    """``method`` fitted from ``src`` (N, 3) onto ``dst``: ``apply`` moves points; the rigid
    and similarity maps also have ``inverse`` and ``scale`` (distances scale with it)."""

    def __init__(self, method, src, dst, *, drift, kernel, nugget, prealign):
        self.method = method
        if method == "kriging":
            self.apply = KrigingDeformation(src, dst, drift=drift, kernel=kernel, nugget=nugget,
                                            prealign=prealign, landmarks=None).apply
            self.scale = None
            return
        elif method in FITS:
            self.A, self.t = FITS[method](src, dst)
            self.apply = lambda p: np.asarray(p, dtype=np.float64) @ self.A.T + self.t
            self.scale = float(np.cbrt(np.linalg.det(self.A))) if method in ("rigid", "similarity") else None
        else:
            raise ValueError(f"method {method!r}: expected one of {METHODS}")
        self._inv = np.linalg.inv(self.A)

    def inverse(self, q):
        """Points mapped back (the fits only)."""
        return (np.asarray(q, dtype=np.float64) - self.t) @ self._inv.T


class Level:
    """One level prepared for the table: its surface indexed, points sampled on it."""

    def __init__(self, name, surface, points, *, samples, seed):
        self.vertices, self.faces = (np.asarray(a) for a in surface)
        self.name, self.points = name, points
        self.samples, _, _ = random_surface_points(self.vertices, self.faces, samples,
                                            seed=seed * 1000 + level_order(name))
        self.surface = TriangleSurface(self.vertices, self.faces, exact=False)


def symmetric_distances(deform, source, target):
    """Pooled distances (mm): moved source samples -> target surface, target samples -> moved source."""
    there = target.surface.distance(deform.apply(source.samples))
    if deform.scale is not None:     # rigid, similarity: |q - (sRS + t)| = s |R^T (q - t) / s - S|
        back = deform.scale * source.surface.distance(deform.inverse(target.samples))
    else:
        back = TriangleSurface(deform.apply(source.vertices), source.faces, exact=False).distance(target.samples)
    return np.concatenate([there, back])


def summary(d):
    return {"mean_mm": float(d.mean()), "rms_mm": float(np.sqrt((d ** 2).mean())),
            "p95_mm": float(np.percentile(d, 95)), "max_mm": float(d.max())}


def noise(names, sigma, trial, pair_index, seed):
    """Gaussian noise (N, 3) on the target's points, the same for every method and point set."""
    order = sorted(set(ALL_NAMES) | set(names), key=lambda n: (n not in ALL_NAMES, n))
    rng = np.random.default_rng([seed, pair_index, int(round(sigma * 1000)), trial])
    table = dict(zip(order, rng.normal(0.0, sigma, size=(len(order), 3))))
    return np.array([table[n] for n in names])


def pair_rows(source, target, pair_index, *, noise_mm, trials, seed, methods=METHODS, point_sets=POINT_SETS,
              **kriging):
    """Table rows of one ordered pair (source, target: :class:`Level`); ``noise_mm``, ``trials``, ``seed``
    are config ``accuracy.*``, ``kriging`` config ``kriging.*`` (:class:`Deformation`)."""
    rows = []
    for point_set in point_sets:
        names = point_names(source.points, target.points, point_set)
        src = np.array([source.points[n] for n in names])
        dst = np.array([target.points[n] for n in names])
        for sigma in noise_mm:
            n_trials = 1 if sigma == 0 else int(trials)
            offsets = [noise(names, sigma, k, pair_index, seed) if sigma else 0.0 for k in range(n_trials)]
            for method in methods:
                stats = [summary(symmetric_distances(Deformation(method, src, dst + off, **kriging), source, target))
                         for off in offsets]
                row = {"source": source.name, "target": target.name, "method": method, "point_set": point_set,
                       "points": len(names), "noise_mm": float(sigma), "trials": n_trials}
                for key in ("mean_mm", "rms_mm", "p95_mm", "max_mm"):
                    row[key] = float(np.mean([s[key] for s in stats]))
                row["mean_mm_sd"] = float(np.std([s["mean_mm"] for s in stats]))
                rows.append(row)
    return rows


def accuracy_table(levels, pairs, *, samples, seed, threads=1, **kw):
    """Rows of the accuracy table.

    ``levels``: ``{level: (surface (vertices, faces), points {name: (3,)})}``;
    ``pairs``: ordered (source, target) level pairs (:func:`pairs_of_levels`).
    Keyword arguments go to :func:`pair_rows` (methods, point_sets, noise_mm, trials,
    drift, kernel, nugget, prealign).  ``threads`` > 1 computes pairs in that many processes.
    Returns ``(rows, seconds)``.
    """
    t0 = time.perf_counter()
    used = sorted({lv for p in pairs for lv in p})
    prepared = {lv: Level(lv, levels[lv][0], levels[lv][1], samples=samples, seed=seed) for lv in used}
    jobs = [(prepared[a], prepared[b], i) for i, (a, b) in enumerate(pairs)]
    if threads > 1 and len(jobs) > 1:
        with ProcessPoolExecutor(max_workers=int(threads)) as pool:
            parts = list(pool.map(_pair_job, [(s, t, i, seed, kw) for s, t, i in jobs]))
    else:
        parts = [pair_rows(s, t, i, seed=seed, **kw) for s, t, i in jobs]
    return [r for part in parts for r in part], time.perf_counter() - t0


def _pair_job(args):
    source, target, i, seed, kw = args
    return pair_rows(source, target, i, seed=seed, **kw)
