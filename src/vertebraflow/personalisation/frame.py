"""A vertebra's own frame from its binary mask: canal, body and superior axis.

The frame is u = (left, posterior, superior), origin at the body centroid, found from
the mask alone (no patient axes assumed beyond "superior within ~45 degrees of +z"):

1. **Canal** (vertebral foramen).  The vertebra is a ring (genus 1); looking down the
   canal, the mask's projection shows it as a hole.  The mask is resampled (linear
   interpolation of the 0/1 mask, threshold 0.5) on grids aligned with candidate
   superior axes up to 40 degrees from patient +z, refined in 10 and 5 degree steps,
   and the axis whose projection has the largest enclosed hole is kept.  If no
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

Hand-written: no library finds a vertebra's canal and body; the building blocks
(resampling, morphology, labelling) are SimpleITK's and SciPy's.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import SimpleITK as sitk
from scipy import ndimage as ndi

from vertebraflow.geometry import components
from vertebraflow.geometry.image import grid, index_to_physical

#: Grid spacing (mm) of the frame-aligned analysis volume.
WORK_SPACING_MM = 1.0
#: Frame refinement iterations (canal -> body -> PCA/canal axes).
FRAME_ITERATIONS = 4
#: The body's shortest principal axis is used as superior only if its SD is below this
#: fraction of the next one and it turns the axis by less than BODY_AXIS_MAX_TURN_DEG.
BODY_AXIS_MAX_RATIO = 0.9
BODY_AXIS_MAX_TURN_DEG = 30.0
#: Disk radius (mm) of the opening that separates the body footprint from the processes.
BODY_OPENING_MM = 8.0


class DetectionError(ValueError):
    """The mask does not show the structures needed (canal, body, pedicles)."""


def disk(radius_vox):
    r = int(np.ceil(radius_vox))
    y, x = np.mgrid[-r:r + 1, -r:r + 1]
    return x * x + y * y <= radius_vox * radius_vox


def largest(a):
    """Largest face-connected component (the array itself if <= 1 component)."""
    return components.largest(a, connectivity="face")


class FrameGrid:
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


def find_canal(grid):
    """Largest enclosed hole of the projection along the frame's superior axis."""
    proj = grid.arr.any(axis=0)
    for r_mm in (0, 1, 2, 3, 4, 6, 8):
        p = proj if r_mm == 0 else ndi.binary_closing(proj, structure=disk(r_mm / grid.sp))
        holes = ndi.binary_fill_holes(p) & ~p
        if holes.any():
            return largest(holes), float(r_mm)
    raise DetectionError("no spinal canal: the mask's projection along the vertebra's axis has no hole "
                        "(not a whole vertebra, or the arch is missing)")


def find_body(grid, canal):
    rows, _ = np.nonzero(canal)
    anterior = grid.arr.copy()
    anterior[:, rows.min():, :] = False
    foot = anterior.any(axis=0)
    opened = ndi.binary_opening(foot, structure=disk(BODY_OPENING_MM / grid.sp))
    if not opened.any():
        raise DetectionError("no vertebral body anterior to the canal")
    foot = largest(opened)
    body = largest(anterior & foot[None])
    if body.sum() * grid.sp ** 3 < 1000.0:
        raise DetectionError(f"vertebral body too small ({body.sum() * grid.sp ** 3:.0f} mm^3)")
    return body, foot


@dataclass
class Analysis:
    """One frame-aligned look at the mask: grid, canal hole, body (frame mm where named _u)."""

    grid: FrameGrid
    canal: np.ndarray          # (y, x) hole of the projection along superior
    closing_mm: float
    body: np.ndarray           # (z, y, x) body voxels
    body_u: np.ndarray         # (N, 3) body voxel centres
    canal_u: np.ndarray        # canal centre at the body's mid-height


def analyse(mask_float, c, R, corners, spacing):
    grid = FrameGrid(mask_float, c, R, corners, spacing)
    canal, closing = find_canal(grid)
    body, _ = find_body(grid, canal)
    zz, yy, xx = np.nonzero(body)
    body_u = grid.to_u(np.c_[xx, yy, zz])
    rows, cols = np.nonzero(canal)
    canal_u = grid.to_u([cols.mean(), rows.mean(), 0.0])
    canal_u[2] = body_u[:, 2].mean()
    return Analysis(grid, canal, closing, body, body_u, canal_u)


def axes_from_superior(sup, posterior_hint=(0.0, 1.0, 0.0)):
    sup = np.asarray(sup, dtype=np.float64) / np.linalg.norm(sup)
    post = np.asarray(posterior_hint, dtype=np.float64)
    post = post - sup * (post @ sup)
    post /= np.linalg.norm(post)
    return np.c_[np.cross(post, sup), post, sup]


def initial_axes(mask_float, corners, c0, spacing=2.0):
    """Superior axis (within ~45 degrees of +z) along which the mask's projection has the largest hole.

    The canal is a tunnel through the vertebra: looking along it shows the widest
    hole.  This lets strongly tilted vertebrae (L5 with lordosis, a rotated scan) start
    from a direction in which the canal is open.
    """
    def hole_area(sup):
        R = axes_from_superior(sup)
        proj = FrameGrid(mask_float, c0, R, corners, spacing).arr.any(axis=0)
        holes = ndi.binary_fill_holes(proj) & ~proj
        return (float(largest(holes).sum()) * spacing ** 2 if holes.any() else 0.0), R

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


def mask_frame(mask_float, corners, c0, spacing=WORK_SPACING_MM, iterations=FRAME_ITERATIONS):
    """-> (centre (3,), R (3, 3) columns left/posterior/superior, PCA axis used?)."""
    c, R = c0.copy(), initial_axes(mask_float, corners, c0)
    pca_used = True
    for _ in range(iterations):
        a = analyse(mask_float, c, R, corners, spacing)
        bc = a.body_u.mean(axis=0)
        vals, vecs = np.linalg.eigh(np.cov(a.body_u.T))
        sd = np.sqrt(np.maximum(vals, 0.0))
        sup = vecs[:, 0] * np.sign(vecs[2, 0])
        # Trust the body's short axis only if it is clearly the shortest and not far from
        # the current axis; a body cut by the scan or merged with its neighbours is not
        # a short cylinder.  Otherwise keep the current (canal-derived) superior axis.
        if not (sd[0] < BODY_AXIS_MAX_RATIO * sd[1] and sup[2] >= np.cos(np.radians(BODY_AXIS_MAX_TURN_DEG))):
            sup = np.array([0.0, 0.0, 1.0])
            pca_used = False
        ant = bc - a.canal_u
        ant = ant - sup * (ant @ sup)
        if np.linalg.norm(ant) < 1e-6:
            raise DetectionError("canal centre and body centroid coincide: no antero-posterior axis")
        post = -ant / np.linalg.norm(ant)
        rn = np.c_[np.cross(post, sup), post, sup]
        c = c + R @ bc
        R = R @ rn
    return c, R, pca_used


def prepare_mask(mask_image, label=None):
    """-> (inside (z, y, x) bool, float image, corners (8, 3) mm, centroid (3,) mm) of a 3-D mask."""
    if mask_image.GetDimension() != 3:
        raise DetectionError(f"need a 3-D mask, got dimension {mask_image.GetDimension()}")
    arr = sitk.GetArrayFromImage(mask_image)
    inside = (arr == label) if label is not None else (arr != 0)
    if not inside.any():
        raise DetectionError("mask is empty")
    zyx = np.argwhere(inside)
    lo, hi = zyx.min(0)[::-1] - 0.5, zyx.max(0)[::-1] + 0.5
    corners = index_to_physical(mask_image, np.array([[a, b, c] for a in (lo[0], hi[0])
                                                      for b in (lo[1], hi[1]) for c in (lo[2], hi[2])]))
    c0 = index_to_physical(mask_image, zyx[:, ::-1].mean(0)[None])[0]
    mask_float = sitk.GetImageFromArray(inside.astype(np.float32))
    mask_float.CopyInformation(mask_image)
    return inside, mask_float, corners, c0


def touches_border(inside, image, sup_phys):
    """True if inside voxels lie on the image face whose outward direction is most superior."""
    d = grid(image)[2]
    k = int(np.argmax(np.abs(sup_phys @ d)))                  # image axis (i, j, k) most along superior
    s = np.sign(sup_phys @ d[:, k])
    ax = 2 - k                                                # numpy axis of image axis k
    sl = [slice(None)] * 3
    sl[ax] = -1 if s > 0 else 0
    return bool(inside[tuple(sl)].any())
