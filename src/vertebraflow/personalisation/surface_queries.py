"""Queries of a vertebra's surface in its own frame (mm): where a line crosses it, the extreme
vertex along a direction. Used by the control-point detection."""
from __future__ import annotations

import numpy as np

#: Corners: vertices this close (mm) to the extreme along the diagonal are averaged.
CORNER_TOLERANCE_MM = 0.5


def ray_hits(origin, direction, length, tri):
    """Distances t (sorted) at which origin + t * direction (0 <= t <= length) crosses triangles (M, 3, 3).

    Moeller-Trumbore, vectorised over the triangles near the segment.
    """
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    mid = tri.mean(axis=1)
    rel = mid - origin
    along = rel @ d
    radius = np.linalg.norm(tri - mid[:, None, :], axis=2).max(axis=1)
    near = (along >= -radius) & (along <= length + radius)
    near &= np.linalg.norm(rel - along[:, None] * d, axis=1) <= radius + 1e-9
    t3 = tri[near]
    if len(t3) == 0:
        return np.zeros(0)
    v0, e1, e2 = t3[:, 0], t3[:, 1] - t3[:, 0], t3[:, 2] - t3[:, 0]
    pvec = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, pvec)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    tvec = origin - v0
    u = np.einsum("ij,ij->i", tvec, pvec) * inv
    qvec = np.cross(tvec, e1)
    v = (qvec @ d) * inv
    t = np.einsum("ij,ij->i", e2, qvec) * inv
    ok &= (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= 0) & (t <= length)
    return np.sort(t[ok])


def corner(verts_u, candidates, score):
    """Index of the candidate vertex at the extreme of ``score`` (mean of the near-extreme ones)."""
    cand = np.flatnonzero(candidates)
    if len(cand) == 0:
        return None
    s = score[cand]
    top = cand[s >= s.max() - CORNER_TOLERANCE_MM * np.sqrt(2.0)]
    m = verts_u[top].mean(axis=0)
    return int(top[np.argmin(np.linalg.norm(verts_u[top] - m, axis=1))])
