"""The geometry of a disc: height fields cast between two bones, the outline of the
region where both end plates face each other, and the closed surface over it.

Used by :mod:`vertebraflow.spine.discs` (which says how a disc is built). All lengths mm; a
*column* is a line along the disc axis through a point ``(x, y)`` of the mid-plane, in
the disc's frame (``e1`` lateral, ``e2`` posterior, ``a`` the axis, towards the upper
vertebra). Hand-written where no installed library does it: VTK casts one ray at a
time (its closest-hit query, ~15 us), so the columns are looped here; Triangle meshes
the outline; the rest is NumPy/SciPy/scikit-image on the column grid.
"""
from __future__ import annotations

import numpy as np
import triangle
from skimage import measure
from vtkmodules.vtkCommonCore import reference
from vtkmodules.vtkCommonDataModel import vtkGenericCell
from vtkmodules.vtkFiltersFlowPaths import vtkModifiedBSPTree

from vertebraflow.geometry import components
from vertebraflow.geometry.mesh import face_normals, to_polydata

#: The disc's region: where both bone hits face the disc within this angle (deg) of its axis
#: (an end plate, not the body's wall; smaller angles cut a region in two at the step a
#: nearly axial end plate makes between 3 mm slices: docs/tuning.md) ...
FACING_DEG = 60.0
#: ... lie no farther than this (mm) from the mid-plane ...
MAX_HALF_HEIGHT_MM = 15.0
#: ... and no more than this (mm) farther from it than at the centre (a pedicle's underside
#: is, the far side of a wedge-shaped disc of 20 deg at 20 mm is ~3.5 mm) ...
MAX_RISE_MM = 5.0
#: ... and change by less than this (mm) from one 0.5 mm column to the next (a step from
#: one bone surface to another, e.g. from the body's rim to a pedicle, not a slice's step
#: on a smoothed end plate: docs/tuning.md).
MAX_JUMP_MM = 2.5
#: Grid step (mm) of the columns that find the disc's outline, and of a first, coarse
#: pass that finds the end plates' box (half the rays of the fine grid everywhere).
GRID_MM = 0.5
COARSE_GRID_MM = 1.5
#: Nowhere thinner than this (mm), gaps excluded.
MIN_THICKNESS_MM = 0.5


class DiscError(ValueError):
    """No disc can be built between two vertebrae (the message says which and why)."""


# ------------------------------------------------------------------ columns
class BoneSurface:
    """One closed outward surface with a ray locator and face normals."""

    def __init__(self, vertices, faces, name):
        self.name = name
        self.vertices = np.asarray(vertices, dtype=np.float64)
        self.faces = np.asarray(faces, dtype=np.int64)
        self.normals = face_normals(self.vertices, self.faces, unit=True)
        self.pd = to_polydata(self.vertices, self.faces)
        self.locator = vtkModifiedBSPTree()
        self.locator.SetDataSet(self.pd)
        self.locator.BuildLocator()

    def cast(self, origins, axis, length):
        """Nearest hit above and below each origin along ``axis``: ``(t_up, cos_up, t_dn, cos_dn)``.

        ``t`` is the signed distance along ``axis`` (inf / -inf for no hit within
        ``length``), ``cos`` the hit face's normal dotted with ``axis``. One VTK call per
        ray and direction (its closest-hit query, ~15 us).
        """
        t, x, pc, sub, cid, cell = reference(0.0), [0.0] * 3, [0.0] * 3, reference(0), reference(0), vtkGenericCell()
        a = np.asarray(axis, dtype=np.float64)
        o = np.asarray(origins, dtype=np.float64)
        out = []
        for sign in (1.0, -1.0):
            ends = (o + sign * length * a).tolist()
            dist, cells = np.full(len(o), np.inf), np.zeros(len(o), dtype=np.int64)
            for i, (p0, p1) in enumerate(zip(o.tolist(), ends)):
                if self.locator.IntersectWithLine(p0, p1, 1e-9, t, x, pc, sub, cid, cell):
                    dist[i], cells[i] = float(t) * length, int(cid)
            cos = np.where(np.isfinite(dist), self.normals[cells] @ a, 0.0)
            out += [sign * dist, cos]
        return tuple(out)


def cast_columns(origins, axis, upper, lower, max_half=MAX_HALF_HEIGHT_MM):
    """Per column: ``(top, bottom, ok, facing)``: distances (mm, along ``axis``) from the
    mid-plane to the upper and lower bone; ``ok`` where the mid-plane point is outside
    every surface, the first surface above is the upper vertebra's, the first below the
    lower one's, both within ``max_half`` and facing the disc; ``facing`` the smaller of
    the two hit faces' cosines with the axis (1 = facing the disc straight)."""
    length = 3.0 * max_half
    n = len(origins)
    top, bottom = np.full(n, np.inf), np.full(n, -np.inf)
    top_upper, bottom_lower = np.zeros(n, bool), np.zeros(n, bool)
    top_cos, bottom_cos = np.zeros(n), np.zeros(n)
    inside = np.zeros(n, bool)
    for surfaces, is_upper in ((upper, True), (lower, False)):
        for s in surfaces:
            t_up, c_up, t_dn, c_dn = s.cast(origins, axis, length)
            inside |= (np.isfinite(t_up) & (c_up > 0)) | (np.isfinite(t_dn) & (c_dn < 0))
            closer = t_up < top
            top = np.where(closer, t_up, top)
            top_upper = np.where(closer, is_upper, top_upper)
            top_cos = np.where(closer, c_up, top_cos)
            closer = t_dn > bottom
            bottom = np.where(closer, t_dn, bottom)
            bottom_lower = np.where(closer, not is_upper, bottom_lower)
            bottom_cos = np.where(closer, c_dn, bottom_cos)
    facing = np.minimum(-top_cos, bottom_cos)
    ok = ~inside & top_upper & bottom_lower & (facing > 0) & (top <= max_half) & (bottom >= -max_half)
    return top, bottom, ok, facing


class ColumnGrid:
    """The columns of a disc's frame on a grid over the end plates, and the disc's region.

    ``origin``, ``R`` (columns ``e1, e2, a``): the frame; ``upper`` / ``lower``: lists of
    :class:`BoneSurface`. A coarse pass over the bones' extent near the mid-plane finds
    the box of the end plates around the centre column, a :data:`GRID_MM` grid in it
    gives ``top``, ``bottom``, ``ok`` (see :func:`cast_columns`) and ``region``: the
    columns where both end plates face the disc (:data:`FACING_DEG`, :data:`MAX_RISE_MM`,
    :data:`MAX_JUMP_MM`) with room for the disc's plates (``2 gap_mm`` +
    :data:`MIN_THICKNESS_MM` with the heights :meth:`heights` will give them).
    """

    def __init__(self, origin, R, upper, lower, gap_mm, edge_mm):
        # lazy (scipy 0.7 s, skimage.morphology 0.9 s): the FE export imports the discs for their files
        from scipy import ndimage
        from scipy.spatial import cKDTree
        from skimage.morphology import disk

        self.origin, self.R, self.upper, self.lower = origin, R, upper, lower
        axis = R[:, 2]
        near = [s.vertices[np.abs((s.vertices - origin) @ axis) < MAX_HALF_HEIGHT_MM] for s in upper + lower]
        rel = (np.concatenate(near) - origin) @ R[:, :2]
        self._cast(np.maximum(rel.min(axis=0), -60.0), np.minimum(rel.max(axis=0), 60.0), COARSE_GRID_MM)
        i, j = np.nonzero(self._component(self.plates))
        if len(i) == 0:
            raise DiscError("the end plates do not face each other at the column through their centres")
        margin = 3.0 * COARSE_GRID_MM
        self._cast(np.array([self.xs[i].min(), self.ys[j].min()]) - margin,
                   np.array([self.xs[i].max(), self.ys[j].max()]) + margin, GRID_MM)
        top = np.where(self.ok, self.top, -np.inf)
        bottom = np.where(self.ok, self.bottom, np.inf)
        foot = disk(max(1, int(np.ceil(1.5 * edge_mm / GRID_MM))))  # ~ the plates' longest edges
        room = (ndimage.minimum_filter(top, footprint=foot, mode="constant", cval=-np.inf)
                - ndimage.maximum_filter(bottom, footprint=foot, mode="constant", cval=np.inf))
        self.region = self.plates & (room >= 2 * gap_mm + MIN_THICKNESS_MM) & ~_jumps(self.top, self.bottom,
                                                                                     MAX_JUMP_MM)
        self._tree, self._top, self._bottom = cKDTree(self.points), top.ravel(), bottom.ravel()

    def world(self, xy, h=0.0):
        """Frame coordinates (x, y) and heights -> patient mm."""
        return self.origin + xy @ self.R[:, :2].T + np.outer(np.broadcast_to(h, len(xy)), self.R[:, 2])

    def _cast(self, lo, hi, step):
        i0, i1 = np.floor(lo / step).astype(int), np.ceil(hi / step).astype(int)
        self.xs, self.ys = np.arange(i0[0], i1[0] + 1) * step, np.arange(i0[1], i1[1] + 1) * step
        gx, gy = np.meshgrid(self.xs, self.ys, indexing="ij")
        self.points = np.column_stack([gx.ravel(), gy.ravel()])
        top, bottom, ok, facing = (a.reshape(gx.shape) for a in cast_columns(self.world(self.points), self.R[:, 2],
                                                                             self.upper, self.lower))
        self.top, self.bottom, self.ok = top, bottom, ok
        self.centre = (int(np.argmin(np.abs(self.xs))), int(np.argmin(np.abs(self.ys))))
        if not ok[self.centre]:
            raise DiscError("the column through the end plate centres does not run from the lower vertebra's "
                            "superior to the upper one's inferior end plate (end plates overlapping or too close)")
        c = self.centre
        self.plates = (ok & (facing >= np.cos(np.radians(FACING_DEG))) & (top <= top[c] + MAX_RISE_MM)
                       & (bottom >= bottom[c] - MAX_RISE_MM))

    def _component(self, mask):
        return components.containing(mask, self.centre)

    def heights(self, xy, radii):
        """``(top, bottom)`` of the bone for plate vertices ``xy`` (N, 2): the nearest bone
        over the disc of each one's radius (its longest edge) -- the grid's columns in it
        and its own, cast exactly. Every point of a vertex's triangles lies within its
        radius, so a triangle (a mean of its vertices' heights) keeps clear of the bone at
        every column, not only at its vertices (the grid's 0.5 mm sampling aside).
        -inf / inf where a column is not ``ok``."""
        t, b, good, _ = cast_columns(self.world(xy), self.R[:, 2], self.upper, self.lower)
        t, b = np.where(good, t, -np.inf), np.where(good, b, np.inf)
        for i, near in enumerate(self._tree.query_ball_point(xy, np.asarray(radii) + 1e-9)):
            if near:
                t[i] = min(t[i], self._top[near].min())
                b[i] = max(b[i], self._bottom[near].max())
        return t, b


# ------------------------------------------------------------------ outline
def _jumps(top, bottom, limit):
    """Columns where either height field steps by more than ``limit`` to a 4-neighbour."""
    out = np.zeros(top.shape, dtype=bool)
    for h in (top, bottom):
        h = np.where(np.isfinite(h), h, 1e6)
        for ax in (0, 1):
            step = np.abs(np.diff(h, axis=ax)) > limit
            lo = [slice(None)] * 2
            hi = [slice(None)] * 2
            lo[ax], hi[ax] = slice(0, -1), slice(1, None)
            out[tuple(lo)] |= step
            out[tuple(hi)] |= step
    return out


def outline(ok, xs, ys, centre_ij, inset_mm, edge_mm):
    """Closed counter-clockwise outline (K, 2) mm of the disc's region on the column grid.

    ``ok`` (len(xs), len(ys)): the region's columns; the connected part around the
    centre column, opened by a 2 mm disc (thin bridges to a neighbouring surface cut),
    holes filled (a bump of an end plate is a height, not a hole), eroded by
    ``inset_mm``, traced at half height of the mask smoothed by a 1 mm Gaussian
    (scikit-image) and resampled to ``edge_mm`` steps.
    """
    from matplotlib.path import Path as MplPath   # lazy (0.43 s), as in ColumnGrid
    from scipy import ndimage
    from skimage import morphology

    region = components.containing(ok, centre_ij)
    if not region.any():
        raise DiscError("no room for a disc at the centre between the end plates (they are too close, overlap or "
                        "do not face each other there)")
    r_open = max(1, int(round(2.0 / GRID_MM)))
    region = ndimage.binary_opening(np.pad(region, r_open + 1), morphology.disk(r_open))[r_open + 1:-r_open - 1,
                                                                                   r_open + 1:-r_open - 1]
    region = ndimage.binary_fill_holes(region)
    region = components.containing(region, centre_ij)
    if not region.any():
        raise DiscError("the region between the end plates is too thin around the centre")
    r_in = int(round(inset_mm / GRID_MM))
    if r_in > 0:
        region = ndimage.binary_erosion(np.pad(region, r_in + 1), morphology.disk(r_in))[r_in + 1:-r_in - 1,
                                                                                         r_in + 1:-r_in - 1]
    if not region[centre_ij]:
        raise DiscError(f"nothing left of the region between the end plates {inset_mm:g} mm off the rim")
    smooth = ndimage.gaussian_filter(np.pad(region, 8).astype(np.float64), 1.0 / GRID_MM)
    contours = [c - 8 for c in measure.find_contours(smooth, 0.5) if np.array_equal(c[0], c[-1])]
    ci = np.array(centre_ij, dtype=np.float64)
    enclosing = [c for c in contours if MplPath(c).contains_point(ci)]
    if not enclosing:
        raise DiscError("no closed outline around the disc's centre")
    c = max(enclosing, key=lambda c: abs(polygon_area(c)))
    xy = np.column_stack([np.interp(c[:, 0], np.arange(len(xs)), xs), np.interp(c[:, 1], np.arange(len(ys)), ys)])
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    s = np.r_[0.0, np.cumsum(seg)]
    n = max(12, int(round(s[-1] / edge_mm)))
    u = np.linspace(0.0, s[-1], n, endpoint=False)
    out = np.column_stack([np.interp(u, s, xy[:, 0]), np.interp(u, s, xy[:, 1])])
    return out if polygon_area(out) > 0 else out[::-1].copy()


def polygon_area(poly):
    """Signed area (mm^2) of a closed polygon (K, 2); positive counter-clockwise."""
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


# ------------------------------------------------------------------ surface
def _zip(a_ids, b_ids):
    """Triangles between two vertical columns of point ids (bottom -> top), outward when
    column ``b`` follows ``a`` counter-clockwise around the outline."""
    m, n = len(a_ids) - 1, len(b_ids) - 1
    i = k = 0
    out = []
    while i < m or k < n:
        if k < n and (i == m or (k + 1) / n <= (i + 1) / m):
            out.append((a_ids[i], b_ids[k], b_ids[k + 1]))
            k += 1
        else:
            out.append((a_ids[i], b_ids[k], a_ids[i + 1]))
            i += 1
    return out


def disc_surface(polygon, top_fn, bottom_fn, edge_mm):
    """Closed surface between two height fields over a 2-D outline.

    ``polygon`` (K, 2) counter-clockwise; its inside is triangulated by Triangle
    (``pq30``, triangles of about ``edge_mm``, ``Y``: no point added on the outline, so
    the wall meets the plates at the outline's own vertices). ``top_fn`` / ``bottom_fn``
    map (N, 2) points and radii (N,) to their heights (mm along the axis): a vertex's
    radius is its longest edge, so every point of its triangles lies within it
    (:meth:`ColumnGrid.heights`). The wall is a column of points per outline vertex,
    about ``edge_mm`` apart, neighbouring columns zipped into vertical facets. Two height
    fields over one triangulation and a vertical wall between their common boundary: a
    closed 2-manifold wherever the top is above the bottom. Returns ``(xyz (N, 3) in the
    disc frame, faces, n_plate)``: the first ``n_plate`` vertices are the top plate, the
    next ``n_plate`` the bottom one (the same points), then the wall's. Raises
    :class:`DiscError` where a vertex is off the end plates or thinner than
    :data:`MIN_THICKNESS_MM`.
    """
    k = len(polygon)
    segments = np.column_stack([np.arange(k), (np.arange(k) + 1) % k])
    area = np.sqrt(3.0) / 4.0 * edge_mm ** 2
    tri = triangle.triangulate({"vertices": polygon, "segments": segments}, f"pq30a{area:.6g}YQ")
    xy, faces = np.asarray(tri["vertices"], dtype=np.float64), np.asarray(tri["triangles"], dtype=np.int64)
    if len(xy) < k or not np.allclose(xy[:k], polygon):
        raise DiscError("the outline's triangulation moved its boundary")
    p = xy[faces]
    ccw = (p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0])
    faces = np.where((ccw < 0)[:, None], faces[:, ::-1], faces)
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    length = np.linalg.norm(xy[edges[:, 0]] - xy[edges[:, 1]], axis=1)
    radii = np.zeros(len(xy))
    np.maximum.at(radii, edges[:, 0], length)
    np.maximum.at(radii, edges[:, 1], length)
    top, bottom = top_fn(xy, radii), bottom_fn(xy, radii)
    thick = top - bottom
    off = ~np.isfinite(thick)
    if off.any():
        raise DiscError(f"{int(off.sum())} of its {len(xy)} plate vertices fall off the end plates")
    if thick.min() < MIN_THICKNESS_MM:
        i = int(np.argmin(thick))
        raise DiscError(f"the disc would be {thick[i]:.2f} mm thin at ({xy[i, 0]:.1f}, {xy[i, 1]:.1f}) mm "
                        f"(lateral, posterior) from its centre (at least {MIN_THICKNESS_MM:g} mm needed)")
    n = len(xy)
    verts = [np.column_stack([xy, top]), np.column_stack([xy, bottom])]
    faces_out = [faces, faces[:, ::-1] + n]
    # the wall: per outline vertex a column bottom -> top with about edge_mm steps
    columns, next_id = [], 2 * n
    for j in range(k):
        steps = max(1, int(np.ceil(thick[j] / edge_mm)))
        inner = bottom[j] + thick[j] * np.arange(1, steps) / steps
        verts.append(np.column_stack([np.repeat(xy[j:j + 1], len(inner), axis=0), inner]))
        columns.append([n + j, *range(next_id, next_id + len(inner)), j])
        next_id += len(inner)
    wall = [t for j in range(k) for t in _zip(columns[j], columns[(j + 1) % k])]
    return np.concatenate(verts), np.concatenate([*faces_out, np.array(wall, dtype=np.int64)]), n
