"""Automatic detection of the six initial control points of one segmented vertebra.

``detect_landmarks(mask_image, surface=None)`` takes a binary SimpleITK mask of one
vertebra (any spacing, origin, direction) and returns ``{name: np.array([x, y, z])}``
in patient mm, LPS, names as in :data:`LANDMARK_NAMES` (the paper's front/back of the
end plate centre and of each pedicle).  Every point is on the vertebra's surface (the
marching-cubes surface of the mask, or the ``surface`` given):

``endplate_center_front`` / ``endplate_center_back``
    the anterior and posterior rims of the *superior* end plate of the body, on the
    mid-sagittal plane through the body centroid (antero- and postero-superior
    corners of the body's mid-sagittal outline).
``left_pedicle_front`` / ``left_pedicle_back`` (and ``right_...``)
    the front (junction with the body) and back (junction with the arch: articular
    processes and lamina) ends of the pedicle, on its medial cortex (the canal's
    lateral wall) at the height of the pedicle's axis.  The pedicle axis itself runs
    4-8 mm inside the bone; it is returned with ``return_details=True``.  Left is the
    patient's left (+x in LPS), also for a mirrored mask.

Method
------
All measurements are made in the vertebra's own frame u = (left, posterior,
superior), origin at the body centroid, found from the mask alone:

1. **Canal** (vertebral foramen).  The vertebra is a ring (genus 1); looking down the
   canal, the mask's projection shows it as a hole.  The mask is resampled (linear
   interpolation of the 0/1 mask, threshold 0.5) on grids aligned with candidate
   superior axes up to 40 degrees from patient +z, refined in 10 and 5 degree
   steps, and the axis whose projection has the largest enclosed hole is kept.  If no
   projection has a hole (an arch broken by the segmentation) the projection is
   closed with 1..8 mm disks until one appears (reported in the warnings).
2. **Body**: the bone anterior to the canal whose axial footprint survives an opening
   with an 8 mm disk (this strips the transverse processes, thick and fused to the
   body's sides at L5); largest 3-D component.
3. **Frame** (repeated :data:`FRAME_ITERATIONS` times, 1 mm grid): superior = the
   body's shortest principal axis (PCA: it is a short cylinder), kept only if it is
   clearly the shortest and within 30 degrees of the current axis (else the canal
   direction stays; reported); anterior = canal centre -> body centroid,
   orthogonalised; left = posterior x superior.
4. **End plate**: surface vertices within 1 mm of the mid-sagittal plane that belong
   to the body's upper half; front = the extreme along (anterior + superior), back =
   the extreme along (posterior + superior), averaged over the vertices within 0.5 mm
   of the extreme (stable on a bevelled corner).
5. **Pedicles** (0.5 mm grid around the canal): on each side, coronal sections
   (normal to the antero-posterior axis) of the bone in a 10 mm window beside the
   canal, over the body's height.  The height of a section's largest component is the
   body's height in front, drops to the pedicle's height at the isthmus (smallest
   section near the canal front) and jumps where the articular processes and lamina
   join behind; the pedicle is the run of sections lower than half-way between body
   and isthmus heights.  The axis is a line through the sections' centroids (at their
   median height).  Rays from the middle of the canal towards the axis, at the axis
   height, give the canal wall: the front point is the first section behind the
   canal's front whose wall faces more medially than backwards (the corner between
   the body's back wall and the pedicle), the back point is the pedicle's back end
   (at least 2 mm behind the front).

On the bundled lumbar CT (label map smoothed onto 0.5 mm) this takes ~0.5 s per
vertebra; the points move < 1.2 mm when the mask is mirrored or rotated by 15-20
degrees (tests/test_landmarks.py).  The pedicle front/back pairs are only 2-8 mm
apart there: the medial wall of these pedicles is short (2 mm at L5, where the
transverse process and the superior articular process join right behind the body).

Limitations: superior must be within ~45 degrees of patient +z (head); a vertebra cut by
the scan (T12 at the top of the bundled lumbar CT) has no superior end plate, so its
"end plate" points are the corners of the cut face (a warning says so); a mask that
holds more than one vertebra or other bone (aorta, ribs fused to the body) gives an
ambiguous body axis (warning) or no canal (:class:`LandmarkError`).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import SimpleITK as sitk
from scipy import ndimage as ndi

from .landmarks_io import LANDMARKS as LANDMARK_NAMES  # one list of names, kept in landmarks_io
from .surface import index_to_physical as _index_to_physical

#: Grid spacing (mm) of the frame-aligned analysis volume.
WORK_SPACING_MM = 1.0
#: Grid spacing (mm) of the volume around the canal in which the pedicles are measured.
PEDICLE_SPACING_MM = 0.5
#: End plate rims: vertices this close (mm) to the extreme along the 45-degree diagonal are averaged.
ENDPLATE_CORNER_TOLERANCE_MM = 0.5
#: Frame refinement iterations (canal -> body -> PCA/canal axes).
FRAME_ITERATIONS = 4
#: The body's shortest principal axis is used as superior only if its SD is below this
#: fraction of the next one and it turns the axis by less than BODY_AXIS_MAX_TURN_DEG.
BODY_AXIS_MAX_RATIO = 0.9
BODY_AXIS_MAX_TURN_DEG = 30.0
#: Disk radius (mm) of the opening that separates the body footprint from the processes.
BODY_OPENING_MM = 8.0
#: The pedicle's front end is searched from this far (mm) behind the canal's front.
PEDICLE_FRONT_OFFSET_MM = 1.0
#: Canal-wall hits more than this (mm) medial of the canal hole's lateral edge are rejected.
PEDICLE_EDGE_MARGIN_MM = 2.5
#: Width (mm) of the window beside the canal in which pedicle sections are measured.
PEDICLE_WINDOW_MM = 10.0
#: The isthmus (narrowest section) is searched from this far (mm) anterior to the canal's front.
PEDICLE_MAX_INTO_BODY_MM = 3.0


class LandmarkError(ValueError):
    """The mask does not show the structures needed (canal, body, pedicles)."""


@dataclass
class LandmarkDetails:
    """Intermediate measurements of :func:`detect_landmarks` (patient mm, LPS)."""

    points: dict
    center: np.ndarray                 # body centroid
    axes: np.ndarray                   # 3x3, columns: left, posterior, superior unit vectors
    canal_center: np.ndarray           # canal centre at the body's mid-height
    canal_area_mm2: float              # hole area in the projection along the superior axis
    canal_closing_mm: float            # 0 if the canal was an enclosed hole as it is
    body_height_mm: float
    pedicle_axes: dict                 # side -> (front axis point, back axis point), inside bone
    pedicle_isthmus_mm2: dict          # side -> narrowest coronal section area
    warnings: list = field(default_factory=list)


# ------------------------------------------------------------------------ geometry
def _disk(radius_vox):
    r = int(np.ceil(radius_vox))
    y, x = np.mgrid[-r:r + 1, -r:r + 1]
    return x * x + y * y <= radius_vox * radius_vox


def _largest(a):
    lab, n = ndi.label(a)
    if n <= 1:
        return a.astype(bool)
    sizes = np.bincount(lab.ravel())
    sizes[0] = 0
    return lab == np.argmax(sizes)


class _FrameGrid:
    """The mask resampled on a grid aligned with a frame: physical = c + R @ u, u = lo + sp * (x, y, z)."""

    def __init__(self, mask_float, c, R, corners_phys, spacing, margin=3.0, box=None):
        self.c, self.R, self.sp = c, R, spacing
        if box is None:
            u = (corners_phys - c) @ R
            self.lo, hi = u.min(0) - margin, u.max(0) + margin
        else:
            self.lo, hi = np.asarray(box[0], dtype=np.float64), np.asarray(box[1], dtype=np.float64)
        size = [int(s) for s in np.ceil((hi - self.lo) / spacing).astype(int) + 1]
        origin = c + R @ self.lo
        out = sitk.Resample(mask_float, size, sitk.Transform(), sitk.sitkLinear, tuple(float(v) for v in origin),
                            (float(spacing),) * 3, tuple(float(v) for v in R.ravel()), 0.0, sitk.sitkFloat32)
        self.arr = sitk.GetArrayFromImage(out) > 0.5          # (z, y, x) in the frame

    def to_u(self, xyz_index):
        return self.lo + self.sp * np.asarray(xyz_index, dtype=np.float64)

    def to_index(self, u):
        return (np.asarray(u, dtype=np.float64) - self.lo) / self.sp


def _find_canal(grid):
    """Largest enclosed hole of the projection along the frame's superior axis."""
    proj = grid.arr.any(axis=0)
    for r_mm in (0, 1, 2, 3, 4, 6, 8):
        p = proj if r_mm == 0 else ndi.binary_closing(proj, structure=_disk(r_mm / grid.sp))
        holes = ndi.binary_fill_holes(p) & ~p
        if holes.any():
            return _largest(holes), float(r_mm)
    raise LandmarkError("no spinal canal: the mask's projection along the vertebra's axis has no hole "
                        "(not a whole vertebra, or the arch is missing)")


def _find_body(grid, canal):
    rows, _ = np.nonzero(canal)
    anterior = grid.arr.copy()
    anterior[:, rows.min():, :] = False
    foot = anterior.any(axis=0)
    opened = ndi.binary_opening(foot, structure=_disk(BODY_OPENING_MM / grid.sp))
    if not opened.any():
        raise LandmarkError("no vertebral body anterior to the canal")
    foot = _largest(opened)
    body = _largest(anterior & foot[None])
    if body.sum() * grid.sp ** 3 < 1000.0:
        raise LandmarkError(f"vertebral body too small ({body.sum() * grid.sp ** 3:.0f} mm^3)")
    return body, foot


def _analyse(mask_float, c, R, corners, spacing):
    grid = _FrameGrid(mask_float, c, R, corners, spacing)
    canal, closing = _find_canal(grid)
    body, foot = _find_body(grid, canal)
    zz, yy, xx = np.nonzero(body)
    body_u = grid.to_u(np.c_[xx, yy, zz])
    rows, cols = np.nonzero(canal)
    canal_u = grid.to_u([cols.mean(), rows.mean(), 0.0])
    canal_u[2] = body_u[:, 2].mean()
    return grid, canal, closing, body, foot, body_u, canal_u


def _axes_from_superior(sup, posterior_hint=(0.0, 1.0, 0.0)):
    sup = np.asarray(sup, dtype=np.float64) / np.linalg.norm(sup)
    post = np.asarray(posterior_hint, dtype=np.float64)
    post = post - sup * (post @ sup)
    post /= np.linalg.norm(post)
    return np.c_[np.cross(post, sup), post, sup]


def _initial_axes(mask_float, corners, c0, spacing=2.0):
    """Superior axis (within ~45 degrees of +z) along which the mask's projection has the largest hole.

    The canal is a tunnel through the vertebra: looking along it shows the widest
    hole.  This lets strongly tilted vertebrae (L5 with lordosis, a rotated scan) start
    from a direction in which the canal is open.
    """
    def hole_area(sup):
        R = _axes_from_superior(sup)
        proj = _FrameGrid(mask_float, c0, R, corners, spacing).arr.any(axis=0)
        holes = ndi.binary_fill_holes(proj) & ~proj
        return (float(_largest(holes).sum()) * spacing ** 2 if holes.any() else 0.0), R

    def direction(tilt, az):
        t, a = np.radians(tilt), np.radians(az)
        return np.array([np.sin(t) * np.cos(a), np.sin(t) * np.sin(a), np.cos(t)])

    best_area, best = hole_area(direction(0.0, 0.0))
    for tilt, az in [(t, a) for t in (20.0, 40.0) for a in range(0, 360, 45)]:
        area, R = hole_area(direction(tilt, az))
        if area > best_area * 1.05:       # prefer the smaller tilt on (near) ties
            best_area, best = area, R
    # Local refinement around the best direction (10 then 5 degrees).
    for step in (10.0, 5.0):
        centre = best
        for az in range(0, 360, 60):
            t, a = np.radians(step), np.radians(az)
            sup = centre @ np.array([np.sin(t) * np.cos(a), np.sin(t) * np.sin(a), np.cos(t)])
            area, R = hole_area(sup)
            if area > best_area * 1.02:
                best_area, best = area, R
    return best


def _vertebra_frame(mask_float, corners, c0, spacing=WORK_SPACING_MM, iterations=FRAME_ITERATIONS):
    c, R = c0.copy(), _initial_axes(mask_float, corners, c0)
    pca_used = True
    for _ in range(iterations):
        grid, canal, closing, body, foot, body_u, canal_u = _analyse(mask_float, c, R, corners, spacing)
        bc = body_u.mean(axis=0)
        vals, vecs = np.linalg.eigh(np.cov(body_u.T))
        sd = np.sqrt(np.maximum(vals, 0.0))
        sup = vecs[:, 0] * np.sign(vecs[2, 0])
        # Trust the body's short axis only if it is clearly the shortest and not far from
        # the current axis; a body cut by the scan or merged with its neighbours is not
        # a short cylinder.  Otherwise keep the current (canal-derived) superior axis.
        if not (sd[0] < BODY_AXIS_MAX_RATIO * sd[1] and sup[2] >= np.cos(np.radians(BODY_AXIS_MAX_TURN_DEG))):
            sup = np.array([0.0, 0.0, 1.0])
            pca_used = False
        ant = bc - canal_u
        ant = ant - sup * (ant @ sup)
        if np.linalg.norm(ant) < 1e-6:
            raise LandmarkError("canal centre and body centroid coincide: no antero-posterior axis")
        post = -ant / np.linalg.norm(ant)
        rn = np.c_[np.cross(post, sup), post, sup]
        c = c + R @ bc
        R = R @ rn
    return c, R, pca_used


# ------------------------------------------------------------------------ landmarks
def _endplate(verts_u, grid, body, body_u):
    """Antero- and postero-superior corners of the body's mid-sagittal outline (surface vertices)."""
    bc = body_u.mean(axis=0)
    zlo, zhi = body_u[:, 2].min(), body_u[:, 2].max()
    # Vertices of the body: within 1.5 mm of a body voxel (vertices sit on its boundary).
    near_body = ndi.binary_dilation(body, iterations=2)
    idx = np.round(grid.to_index(verts_u)).astype(int)
    ok = np.all((idx >= 0) & (idx < np.array(body.shape[::-1])), axis=1)
    inb = np.zeros(len(verts_u), dtype=bool)
    inb[ok] = near_body[idx[ok, 2], idx[ok, 1], idx[ok, 0]]
    sel = inb & (np.abs(verts_u[:, 0] - bc[0]) <= 1.0) & (verts_u[:, 2] > bc[2])
    sel &= verts_u[:, 1] <= body_u[:, 1].max() + 1.0
    if sel.sum() < 10:
        raise LandmarkError("no body surface on the mid-sagittal plane")
    cand = np.flatnonzero(sel)
    v = verts_u[cand] - bc

    def corner(score):
        # A bevelled corner has many near-extreme vertices: take the one closest to the
        # mean of those within ENDPLATE_CORNER_TOLERANCE_MM of the extreme.
        top = score >= score.max() - ENDPLATE_CORNER_TOLERANCE_MM * np.sqrt(2.0)
        m = v[top].mean(axis=0)
        return cand[np.flatnonzero(top)[np.argmin(np.linalg.norm(v[top] - m, axis=1))]]

    return corner(v[:, 2] - v[:, 1]), corner(v[:, 2] + v[:, 1]), float(zhi - zlo)


class _Canal:
    """The canal's projection hole (coarse frame grid) queried in frame mm."""

    def __init__(self, grid, canal):
        self.grid, self.canal = grid, canal
        rows, cols = np.nonzero(canal)
        self.front = grid.lo[1] + grid.sp * rows.min()            # y of the body's back wall
        self.back = grid.lo[1] + grid.sp * rows.max()
        self.x_min = grid.lo[0] + grid.sp * cols.min()
        self.x_max = grid.lo[0] + grid.sp * cols.max()
        self.x_mid = grid.lo[0] + grid.sp * cols.mean()

    def centre_x(self, y):
        """x (mm) of the middle of the hole at antero-posterior position y (its mean x off the hole)."""
        row = int(round((y - self.grid.lo[1]) / self.grid.sp))
        if 0 <= row < self.canal.shape[0]:
            cols = np.flatnonzero(self.canal[row])
            if len(cols):
                return self.grid.lo[0] + self.grid.sp * 0.5 * (cols.min() + cols.max())
        return self.x_mid


def _pedicle_axis(fine, canal, z_range, side):
    """Pedicle of one side, from coronal sections of a window beside the canal (frame mm).

    Returns (axis(y) -> point, y_front, y_back, isthmus area mm^2); the ends are the
    run of sections lower than half-way between the body's and the isthmus' heights.
    """
    sp = fine.sp
    if side == "left":                                        # +x of the frame
        xa, xb = canal.x_max - 2.0, canal.x_max + PEDICLE_WINDOW_MM
    else:
        xa, xb = canal.x_min - PEDICLE_WINDOW_MM, canal.x_min + 2.0
    x0 = max(int(np.floor((xa - fine.lo[0]) / sp)), 0)
    x1 = min(int(np.ceil((xb - fine.lo[0]) / sp)) + 1, fine.arr.shape[2])
    z0 = max(int(np.floor((z_range[0] - fine.lo[2]) / sp)), 0)
    z1 = min(int(np.ceil((z_range[1] - fine.lo[2]) / sp)) + 1, fine.arr.shape[0])
    win = fine.arr[z0:z1, :, x0:x1]
    ys = fine.lo[1] + sp * np.arange(win.shape[1])
    rows = np.flatnonzero((ys >= canal.front - 12.0) & (ys <= canal.back))
    area = win.sum(axis=(0, 2)) * sp * sp
    height = np.zeros(win.shape[1])
    cent = np.full((win.shape[1], 3), np.nan)
    for y in rows:
        sec = _largest(win[:, y, :])
        if sec.any():
            zs, xs = np.nonzero(sec)
            height[y] = (zs.max() - zs.min() + 1) * sp
            cent[y] = fine.to_u([x0 + xs.mean(), y, z0 + zs.mean()])
    search = rows[(ys[rows] >= canal.front - PEDICLE_MAX_INTO_BODY_MM)
                  & (ys[rows] <= 0.5 * (canal.front + canal.back)) & (area[rows] > 0)]
    if len(search) == 0:
        raise LandmarkError(f"no bone beside the canal on the {side} side")
    ymin = int(search[np.argmin(area[search])])
    body_rows = rows[ys[rows] <= ys[rows[0]] + 4.0]
    cut = 0.5 * (float(height[body_rows].max()) + float(height[ymin]))
    # Smoothed over 1.5 mm so that one ragged section does not move the ends.
    h = ndi.uniform_filter1d(height, 3, mode="nearest")
    h[height == 0] = 0.0
    yfront = ymin
    while yfront - 1 >= rows[0] and 0 < h[yfront - 1] < cut:
        yfront -= 1
    yback = ymin
    while yback + 1 <= rows[-1] and 0 < h[yback + 1] < cut:
        yback += 1
    pts = cent[yfront:yback + 1]
    pts = pts[~np.isnan(pts[:, 0])]
    # The axis: a line through the section centroids in the axial plane, at their median
    # height (a fitted slope is driven by the articular processes at the back end).
    fx = np.polyfit(pts[:, 1], pts[:, 0], 1) if len(pts) >= 2 else np.array([0.0, pts[0, 0]])
    zp = float(np.median(pts[:, 2]))

    def axis(y):
        return np.array([np.polyval(fx, y), y, zp])

    return axis, float(ys[yfront]), float(ys[yback]), float(area[ymin])


def _first_hit(origin, direction, length, tri):
    """First crossing of the segment origin + t * direction (0 <= t <= length) with triangles.

    ``tri`` is (M, 3, 3).  Moeller-Trumbore, vectorised over the triangles near the
    segment.  Returns (t, triangle index) or None.
    """
    d = direction / np.linalg.norm(direction)
    mid = tri.mean(axis=1)
    rel = mid - origin
    along = rel @ d
    radius = np.linalg.norm(tri - mid[:, None, :], axis=2).max(axis=1)
    near = (along >= -radius) & (along <= length + radius)
    near &= np.linalg.norm(rel - along[:, None] * d, axis=1) <= radius + 1e-9
    idx = np.flatnonzero(near)
    if len(idx) == 0:
        return None
    v0, e1, e2 = tri[idx, 0], tri[idx, 1] - tri[idx, 0], tri[idx, 2] - tri[idx, 0]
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
    if not ok.any():
        return None
    k = np.flatnonzero(ok)[np.argmin(t[ok])]
    return float(t[k]), int(idx[k])


def _pedicle_points(fine, canal, z_range, side, tri_u, face_normals_u):
    """Front and back pedicle points on the canal wall and the axis end points (frame mm).

    Front: the first section (going backwards from the pedicle's front) where the canal
    wall at the axis height faces more medially than backwards: the corner between the
    body's back wall and the pedicle's medial wall.  Back: the pedicle's back end (at
    least 2 mm behind the front), on the canal wall at the axis height.
    """
    axis, y_front, y_back, amin = _pedicle_axis(fine, canal, z_range, side)
    lateral = np.array([1.0 if side == "left" else -1.0, 0.0, 0.0])
    keep = np.flatnonzero((tri_u[:, :, 1].max(1) >= canal.front - 13.0) & (tri_u[:, :, 1].min(1) <= canal.back + 1.0)
                          & (tri_u[:, :, 2].max(1) >= z_range[0] - 2.0) & (tri_u[:, :, 2].min(1) <= z_range[1] + 2.0))
    near = tri_u[keep]

    def wall(y):
        """(point, face normal) where a ray from the canal at (y, axis height) meets bone laterally."""
        p = axis(y)
        start = np.array([canal.centre_x(y), y, p[2]])
        if _inside(fine, start):
            return None
        length = abs(p[0] - start[0]) + 10.0
        hit = _first_hit(start, lateral, length, near)
        if hit is None:
            return None
        return start + hit[0] * lateral, face_normals_u[keep[hit[1]]]

    medial, posterior = -lateral, np.array([0.0, 1.0, 0.0])
    # The pedicle's medial wall is at or beside the hole's lateral edge (the hole is the
    # narrowest passage over all heights): nearer hits are bumps of the body's back wall.
    edge = canal.x_max if side == "left" else canal.x_min
    step = fine.sp
    front_pt = None
    y = max(y_front, canal.front + PEDICLE_FRONT_OFFSET_MM)
    while y <= canal.back:
        w = wall(y)
        if (w is not None and (w[0][0] - edge) * lateral[0] >= -PEDICLE_EDGE_MARGIN_MM
                and w[1] @ medial >= w[1] @ posterior):
            front_pt = w[0]
            break
        y += step
    y_front = min(y, canal.back)
    y_back = min(max(y_back, y_front + 2.0), canal.back)
    back_pt = None
    y = y_back
    while y > y_front:
        w = wall(y)
        if w is not None:
            back_pt = w[0]
            break
        y -= step
    y_back = max(y, y_front)
    return (axis(y_front), front_pt), (axis(y_back), back_pt), amin


def _inside(grid, u):
    i = np.round(grid.to_index(u)).astype(int)
    if np.any(i < 0) or np.any(i >= np.array(grid.arr.shape[::-1])):
        return False
    return bool(grid.arr[i[2], i[1], i[0]])


def detect_landmarks(mask_image, surface=None, *, label=None, return_details=False):
    """The six control points of one segmented vertebra, patient mm (LPS), on its surface.

    Parameters
    ----------
    mask_image : SimpleITK.Image
        3-D mask of one vertebra (voxels != 0, or == ``label``, are bone); any spacing,
        origin and direction.  Superior must be within ~45 degrees of patient +z and
        the vertebra must contain its body and a closed (or nearly closed) arch.
    surface : (vertices, faces), optional
        The vertebra's surface in the same patient mm (e.g. from
        :func:`vertebraflow.surface.marching_cubes`); computed from the mask if omitted.
        The end plate points are vertices of this surface, the pedicle points lie on
        its triangles.
    label : int, optional
        Use ``mask == label`` instead of ``mask != 0``.
    return_details : bool
        Return a :class:`LandmarkDetails` (points + frame, canal, pedicle axes, warnings).

    Returns
    -------
    dict name -> np.ndarray(3), names :data:`LANDMARK_NAMES` (or LandmarkDetails).

    Raises
    ------
    LandmarkError
        If the mask is empty or has no canal, no body or no pedicle.
    """
    from . import mesh as _mesh

    if mask_image.GetDimension() != 3:
        raise LandmarkError(f"need a 3-D mask, got dimension {mask_image.GetDimension()}")
    arr = sitk.GetArrayViewFromImage(mask_image)
    inside = (arr == label) if label is not None else (arr != 0)
    if not inside.any():
        raise LandmarkError("mask is empty")
    zyx = np.argwhere(inside)
    lo, hi = zyx.min(0)[::-1] - 0.5, zyx.max(0)[::-1] + 0.5
    corners = _index_to_physical(mask_image, np.array([[a, b, c] for a in (lo[0], hi[0])
                                                       for b in (lo[1], hi[1]) for c in (lo[2], hi[2])]))
    c0 = _index_to_physical(mask_image, zyx[:, ::-1].mean(0)[None])[0]
    mask_float = sitk.GetImageFromArray(inside.astype(np.float32))
    mask_float.CopyInformation(mask_image)

    c, R, pca_used = _vertebra_frame(mask_float, corners, c0)
    grid, canal, closing, body, foot, body_u, canal_u = _analyse(mask_float, c, R, corners, WORK_SPACING_MM)

    if surface is None:
        from .surface import marching_cubes
        surface = marching_cubes(mask_image, label=label)
    verts = np.asarray(surface[0], dtype=np.float64)
    faces = _mesh.orient_outward(verts, np.asarray(surface[1], dtype=np.int64))
    verts_u = (verts - c) @ R
    tri_u = verts_u[faces]
    face_normals_u = np.cross(tri_u[:, 1] - tri_u[:, 0], tri_u[:, 2] - tri_u[:, 0])
    face_normals_u /= np.maximum(np.linalg.norm(face_normals_u, axis=1, keepdims=True), 1e-12)

    warnings = []
    i_front, i_back, height = _endplate(verts_u, grid, body, body_u)
    points = {"endplate_center_front": verts[i_front].copy(), "endplate_center_back": verts[i_back].copy()}
    # Pedicles: a 0.5 mm grid around the canal, over the body's height.
    can = _Canal(grid, canal)
    z_range = (float(body_u[:, 2].min()), float(body_u[:, 2].max()))
    margin = PEDICLE_WINDOW_MM + 4.0
    fine = _FrameGrid(mask_float, c, R, None, PEDICLE_SPACING_MM,
                      box=([can.x_min - margin, can.front - 16.0, z_range[0] - 2.0],
                           [can.x_max + margin, can.back + 3.0, z_range[1] + 2.0]))
    ped_axes, isthmus = {}, {}
    for side in ("left", "right"):
        (pf, qf), (pb, qb), amin = _pedicle_points(fine, can, z_range, side, tri_u, face_normals_u)
        ped_axes[side] = (c + R @ pf, c + R @ pb)
        isthmus[side] = amin
        for end, p, q in (("front", pf, qf), ("back", pb, qb)):
            if q is None:   # no canal wall found: closest surface vertex to the axis point
                warnings.append(f"{side} pedicle {end}: no canal wall beside the axis; used the closest vertex")
                q = verts_u[np.argmin(np.linalg.norm(verts_u - p, axis=1))]
            points[f"{side}_pedicle_{end}"] = c + R @ q
    points = {name: points[name] for name in LANDMARK_NAMES}

    # Top of the body on the border of the image: the scan (or crop) cut the vertebra.
    if _touches_border(inside, mask_image, R[:, 2]):
        warnings.append("the mask touches the image border on the superior side: the vertebra may be cut "
                        "by the scan, and the 'end plate' points then lie on the cut face")
    if not pca_used:
        warnings.append("the body's principal axes were ambiguous (not a short cylinder: cut by the scan or "
                        "merged with a neighbour?); the superior axis comes from the canal direction only")
    if closing > 0:
        warnings.append(f"the canal was not enclosed; closed with a {closing:g} mm disk to find it")
    if not return_details:
        return points
    return LandmarkDetails(points=points, center=c, axes=R, canal_center=c + R @ canal_u,
                           canal_area_mm2=float(canal.sum() * grid.sp ** 2), canal_closing_mm=closing,
                           body_height_mm=height, pedicle_axes=ped_axes, pedicle_isthmus_mm2=isthmus,
                           warnings=warnings)


def _touches_border(inside, image, sup_phys):
    """True if inside voxels lie on the image face whose outward direction is most superior."""
    d = np.asarray(image.GetDirection(), dtype=np.float64).reshape(3, 3)
    k = int(np.argmax(np.abs(sup_phys @ d)))                  # image axis (i, j, k) most along superior
    s = np.sign(sup_phys @ d[:, k])
    ax = 2 - k                                                # numpy axis of image axis k
    sl = [slice(None)] * 3
    sl[ax] = -1 if s > 0 else 0
    return bool(inside[tuple(sl)].any())
