"""Point-to-triangle-surface distances, vectorised, for many surfaces in a loop.

VTK's exact distance (``vtkImplicitPolyDataDistance``, the tests' reference) costs
~70 us per point: 0.2 s for 3,000 points.  The accuracy table needs ~2,600 symmetric
distances, so here the candidate triangles of each point are the ``k`` with the nearest
centroids (SciPy's cKDTree) and the closest point on each candidate is computed with
Ericson's region test (*Real-Time Collision Detection*, 5.1.5) in NumPy: ~3 ms of CPU
for 500 points against a 40k-face surface, plus ~5 ms to index a surface.

``exact=True`` makes the result exact: the closest candidate bounds the distance, and
every triangle whose centroid lies within that bound plus the largest triangle radius
is then checked (the few triangles much larger than the typical one are checked for
every point, so that the radius stays small); equal to VTK's distances to 1e-12 mm.
``exact=False`` (the accuracy table) stops after the ``k`` candidates: on the
workflow's fine, even surfaces the same as VTK's for all but ~1 point in 1,000, which
is < 0.03 mm too far (``tests/test_accuracy.py``).  Hand-written because no installed
library offers a vectorised point-to-mesh distance cheaper than VTK's per-point loop.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

#: Candidate triangles per point.
K_NEAREST = 8


def point_triangle_distance(p, a, b, c, closest=False):
    """Distance from points ``p`` (..., 3) to triangles ``(a, b, c)`` (..., 3), broadcast
    (and the closest points, with ``closest=True``)."""
    ab, ac = b - a, c - a
    ap, bp, cp = p - a, p - b, p - c
    d1, d2 = np.einsum("...i,...i", ab, ap), np.einsum("...i,...i", ac, ap)
    d3, d4 = np.einsum("...i,...i", ab, bp), np.einsum("...i,...i", ac, bp)
    d5, d6 = np.einsum("...i,...i", ab, cp), np.einsum("...i,...i", ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        q = a + ab * (vb / denom)[..., None] + ac * (vc / denom)[..., None]          # inside the face
        m = (vc <= 0) & (d1 >= 0) & (d3 <= 0)                                           # edge AB
        q = np.where(m[..., None], a + ab * (d1 / (d1 - d3))[..., None], q)
        m = (vb <= 0) & (d2 >= 0) & (d6 <= 0)                                           # edge AC
        q = np.where(m[..., None], a + ac * (d2 / (d2 - d6))[..., None], q)
        m = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)                                 # edge BC
        q = np.where(m[..., None], b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)))[..., None], q)
    q = np.where(((d1 <= 0) & (d2 <= 0))[..., None], a, q)                               # vertex A
    q = np.where(((d3 >= 0) & (d4 <= d3))[..., None], b, q)                              # vertex B
    q = np.where(((d6 >= 0) & (d5 <= d6))[..., None], c, q)                              # vertex C
    d = np.linalg.norm(p - q, axis=-1)
    return (d, q) if closest else d


class TriangleSurface:
    """A triangle surface ready for distance queries (centroid tree built once)."""

    def __init__(self, vertices, faces, k=K_NEAREST, exact=True):
        v = np.asarray(vertices, dtype=np.float64)
        f = np.asarray(faces, dtype=np.int64)
        if len(f) == 0:
            raise ValueError("a surface without faces")
        centroids = (v[f[:, 0]] + v[f[:, 1]] + v[f[:, 2]]) / 3.0
        self.exact = bool(exact)
        self.big = np.zeros((0, 3, 3))
        self.radius = np.inf
        if self.exact:
            tri = v[f]
            radius = np.sqrt(((tri - centroids[:, None, :]) ** 2).sum(axis=2).max(axis=1))
            # The few triangles much larger than the typical one are checked for every
            # point, so that the bound of the others stays tight.
            big = radius > max(3.0 * float(np.median(radius)), float(np.percentile(radius, 99)))
            self.big, f, centroids = tri[big], f[~big], centroids[~big]
            self.radius = float(radius[~big].max())
        self.vertices, self.faces = v, f
        self.k = int(min(k, len(f)))
        self.tree = cKDTree(centroids, leafsize=64, balanced_tree=False, compact_nodes=False)

    def distance(self, points):
        """Unsigned distance (mm) of each point (N, 3) to the surface (exact)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if len(p) == 0:
            return np.zeros(0)
        # 1. an upper bound: the closest of the k triangles with the nearest centroids
        _, idx = self.tree.query(p, k=self.k)
        t = self.vertices[self.faces[idx.reshape(len(p), -1)]]
        bound = point_triangle_distance(p[:, None, :], t[..., 0, :], t[..., 1, :], t[..., 2, :]).min(axis=1)
        if not self.exact:
            return self._big(p, bound)
        # 2. exact: every triangle that could be closer has its centroid within bound + radius
        near = self.tree.query_ball_point(p, bound + self.radius, return_sorted=False)
        counts = np.fromiter((len(n) for n in near), dtype=np.int64, count=len(p))
        cand = np.fromiter((i for n in near for i in n), dtype=np.int64, count=int(counts.sum()))
        owner = np.repeat(np.arange(len(p)), counts)
        t = self.vertices[self.faces[cand]]
        d = point_triangle_distance(p[owner], t[:, 0], t[:, 1], t[:, 2])
        out = bound.copy()
        has = counts > 0                         # (always: the bound's own triangle is within it)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])[has]
        out[has] = np.minimum(out[has], np.minimum.reduceat(d, starts))
        return self._big(p, out)

    def signed_depth(self, points, vertex_normals):
        """Distance (mm) of each point to the surface, negative inside (k nearest-centroid candidates).

        The side is that of the vertex normals interpolated at the closest point (right
        on a smooth closed surface except at sharp creases; confirm with a parity test
        where it matters).
        """
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if len(p) == 0:
            return np.zeros(0)
        _, idx = self.tree.query(p, k=self.k)
        idx = idx.reshape(len(p), -1)
        f = self.faces[idx]
        t = self.vertices[f]
        d, q = point_triangle_distance(p[:, None, :], t[..., 0, :], t[..., 1, :], t[..., 2, :], closest=True)
        best = d.argmin(axis=1)
        rows = np.arange(len(p))
        tri, c = t[rows, best], q[rows, best]
        # barycentric coordinates of the closest point -> interpolated normal
        v0, v1, v2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], c - tri[:, 0]
        d00, d01, d11 = (v0 * v0).sum(1), (v0 * v1).sum(1), (v1 * v1).sum(1)
        d20, d21 = (v2 * v0).sum(1), (v2 * v1).sum(1)
        den = np.where(np.abs(d00 * d11 - d01 * d01) > 0, d00 * d11 - d01 * d01, 1.0)
        w1, w2 = (d11 * d20 - d01 * d21) / den, (d00 * d21 - d01 * d20) / den
        fn = f[rows, best]
        n = (np.asarray(vertex_normals)[fn[:, 0]] * (1 - w1 - w2)[:, None]
             + np.asarray(vertex_normals)[fn[:, 1]] * w1[:, None] + np.asarray(vertex_normals)[fn[:, 2]] * w2[:, None])
        side = np.sign(((p - c) * n).sum(axis=1))
        return np.where(side < 0, -d[rows, best], d[rows, best])

    def _big(self, p, out):
        if len(self.big):
            b = self.big[None]
            for start in range(0, len(p), 4096):
                q = p[start:start + 4096, None, :]
                d = point_triangle_distance(q, b[..., 0, :], b[..., 1, :], b[..., 2, :]).min(axis=1)
                out[start:start + 4096] = np.minimum(out[start:start + 4096], d)
        return out
