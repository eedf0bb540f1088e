"""Depth of one closed surface inside another, for adjacent vertebrae of a stacked spine.

A vertex of one vertebra counts when it lies inside the other: its signed distance to
the other's surface (:meth:`~.surface_distance.TriangleSurface.signed_depth`, the side
from interpolated vertex normals) is negative and VTK's ray-parity test
(``vtkSelectEnclosedPoints``) confirms it.  The signed distance costs ~7 us per point
and thousands of a neighbour's vertices lie in a vertebra's bounding box, so the
vertices are first sorted out on a voxel grid: a voxel that no triangle (enlarged by
:data:`CLEARANCE_MM`) touches and that connects to the grid's border through such voxels
is outside the surface, by at least that clearance, and its points are dropped.  Only
points that cannot be inside are dropped, so the depth is that of the full test
(``tests/test_guards.py`` compares them).  The inside points are then confirmed
deepest first with VTK's own verdicts (:class:`~vertebraflow.geometry.parity.ParityTest`),
stopping at the first confirmed one.  A :class:`ClosedSurface` is prepared once per
vertebra and serves both of its neighbours.
"""
from __future__ import annotations

import numpy as np
from scipy import ndimage

from vertebraflow.geometry.mesh import vertex_normals
from vertebraflow.geometry.parity import ParityTest
from .surface_distance import TriangleSurface

#: Smallest edge (mm) of the voxels that sort points out (at least the longest triangle edge).
VOXEL_MM = 1.0
#: Triangle boxes are enlarged by this (mm): a point kept out is at least this far from the surface.
CLEARANCE_MM = 0.05


class ClosedSurface:
    """A closed, outward surface prepared for inside tests (distance tree, normals, outside voxels)."""

    def __init__(self, vertices, faces):
        self.vertices = np.asarray(vertices, dtype=np.float64)
        self.faces = np.asarray(faces, dtype=np.int64)
        self.lo, self.hi = self.vertices.min(axis=0), self.vertices.max(axis=0)
        self._distance = self._normals = self._outside = self._parity = None

    def in_box(self, points):
        """Mask of the points inside the surface's bounding box."""
        return np.all((points >= self.lo) & (points <= self.hi), axis=1)

    def outside(self, points):
        """Mask of points (inside the bounding box) certainly outside the surface."""
        if self._outside is None:
            self._outside = self._outside_voxels()
        idx = np.floor((points - self.origin) / self.voxel).astype(np.int64)
        return self._outside[idx[:, 0], idx[:, 1], idx[:, 2]]

    def _outside_voxels(self):
        # Along each axis a triangle's points lie within its box's extent of each of its
        # vertices, so with voxels at least the largest extent plus the clearance wide, the
        # 3x3x3 voxels around the vertices' voxels hold every triangle enlarged by the clearance.
        a, b, c = (self.vertices[self.faces[:, k]] for k in range(3))
        extent = np.maximum(np.maximum(a, b), c) - np.minimum(np.minimum(a, b), c)
        self.voxel = max(VOXEL_MM, float(extent.max()) + CLEARANCE_MM)
        self.origin = self.lo - 2 * self.voxel               # free voxel layers all round
        shape = np.floor((self.hi - self.origin) / self.voxel).astype(np.int64) + 3
        idx = np.floor((self.vertices - self.origin) / self.voxel).astype(np.int64)
        touched = np.zeros(shape, dtype=bool)
        touched[idx[:, 0], idx[:, 1], idx[:, 2]] = True
        touched = dilate_cube(touched)
        free, _ = ndimage.label(~touched)                    # face-connected free voxels
        return free == free[0, 0, 0]

    def signed_depth(self, points):
        """Signed distance (mm, negative inside) of points to the surface (k-nearest candidates)."""
        if self._distance is None:
            self._distance = TriangleSurface(self.vertices, self.faces, exact=False)
            self._normals = vertex_normals(self.vertices, self.faces)
        return self._distance.signed_depth(points, self._normals)

    @property
    def parity(self) -> ParityTest:
        """VTK's ray-parity inside test against this surface (built on first use)."""
        if self._parity is None:
            self._parity = ParityTest(self.vertices, self.faces)
        return self._parity


def dilate_cube(mask):
    """Binary dilation by the 3x3x3 cube (as ``ndimage.binary_dilation``, outside False), one axis at a time."""
    out = mask.copy()
    for axis in range(mask.ndim):
        grown = out.copy()
        lo = [slice(None)] * mask.ndim
        hi = [slice(None)] * mask.ndim
        lo[axis], hi[axis] = slice(None, -1), slice(1, None)
        grown[tuple(lo)] |= out[tuple(hi)]
        grown[tuple(hi)] |= out[tuple(lo)]
        out = grown
    return out


def depth_inside(points, surface: ClosedSurface):
    """Deepest of ``points`` (mm) inside ``surface`` (0 when none is)."""
    points = np.asarray(points, dtype=np.float64)
    cand = points[surface.in_box(points)]
    cand = cand[~surface.outside(cand)]
    if not len(cand):
        return 0.0
    signed = surface.signed_depth(cand)
    inside = signed < 0
    if not inside.any():
        return 0.0
    depths = -signed[inside]
    first = surface.parity.first_inside(cand[inside], np.argsort(-depths, kind="stable"))
    return 0.0 if first is None else float(depths[first])


def interpenetration(a: ClosedSurface, b: ClosedSurface):
    """Deepest point (mm) of either closed surface inside the other (0 when they do not overlap)."""
    return max(depth_inside(a.vertices, b), depth_inside(b.vertices, a))
