"""The oriented contour point cloud of a mask: the CDT branch's first step (eq. 1-4 of the paper).

Every axial slice of the mask is traced (any image direction), plus end-cap points where
a neighbour slice is empty; each point gets the outward normal of the lightly smoothed
mask. The points are in patient mm (LPS), the normals unit vectors.
"""
from __future__ import annotations

import numpy as np
from skimage import measure   # a lazy loader: its submodules load on first use

from vertebraflow.geometry.image import grid, index_to_physical

#: Target contour-sample spacing (mm): a one-voxel process tip survives Poisson.
POINT_SPACING_MM = 0.5


def contour_point_cloud(mask_image, normal_sigma_mm=None, subdivide=None, point_spacing_mm=POINT_SPACING_MM):
    """Contour points of every axial slice plus end-cap points, with outward normals.

    Parameters
    ----------
    mask_image : SimpleITK.Image
        Binary mask (non-zero = inside), any origin/spacing/direction.
    normal_sigma_mm : float or None
        Gaussian sigma (mm, same on every axis) of the smoothed mask whose gradient
        gives the normals; None = the largest voxel spacing (removes the staircase, keeps
        walls apart; physical, so unbiased on anisotropic grids: docs/tuning.md).
    subdivide : int or None
        Samples per voxel edge: 1 keeps the contour vertices and one cap point per
        exposed pixel face; n > 1 adds n-1 points per contour segment and n x n per cap
        face. None: the smallest n with in-plane samples <= ``point_spacing_mm`` apart.
    point_spacing_mm : float
        Target sample spacing for ``subdivide=None`` (:data:`POINT_SPACING_MM`).

    Returns
    -------
    points, normals : (N, 3) float64
        Points in patient mm and unit outward normals.

    Notes
    -----
    ``skimage.measure.find_contours`` at level 0.5 on each zero-padded slice (padding
    closes contours at the image border): points half way between inside and outside
    pixel centres. Caps at slice index k +- 0.5 where a pixel is inside on slice k but not
    on k+-1: without them the top, bottom and overhangs could not close.
    """
    arr, offset = _mask_box(mask_image)
    _, spacing, direction = grid(mask_image)
    if subdivide is None:
        subdivide = int(np.ceil(spacing[:2].max() / float(point_spacing_mm) - 1e-9))
    sub = max(1, int(subdivide))
    contour_idx = _contour_indices(arr, sub)
    caps, cap_sign = _cap_indices(arr, sub)
    index = np.concatenate([contour_idx, *caps])
    sign = np.concatenate([np.zeros(len(contour_idx)), *cap_sign])
    keep, normals = _outward_normals(arr, index, sign, spacing, direction, normal_sigma_mm)
    points = index_to_physical(mask_image, index[keep] + offset)
    return points, normals


def _mask_box(mask_image):
    """The mask's bounding box as a bool (slice, row, col) array and its (col, row, slice) offset.

    Everything outside the box is background, so the contours, caps and (zero-padded)
    smoothing are identical on it, and faster (docs/tuning.md).
    """
    # lazy (SimpleITK 0.14 s, scipy.ndimage 0.66 s): the cohort tables import meshing.cdt for its columns
    import SimpleITK as sitk
    from scipy import ndimage

    arr = sitk.GetArrayFromImage(mask_image) != 0  # (slices, rows, cols)
    if not arr.any():
        raise ValueError("empty mask: no contour points")
    box = ndimage.find_objects(arr.astype(np.uint8))[0]
    offset = np.array([box[2].start, box[1].start, box[0].start], dtype=np.float64)  # (col, row, slice)
    return arr[box], offset


def _contour_indices(arr, sub):
    """Unique (col, row, slice) index points of every slice's contours, ``sub`` per segment."""
    t = np.arange(sub) / sub  # positions along each contour segment
    idx = []
    for k in np.flatnonzero(arr.any(axis=(1, 2))):
        padded = np.pad(arr[k], 1).astype(np.float32)
        for c in measure.find_contours(padded, 0.5):
            rc = c - 1.0  # undo the padding
            # Closed contours repeat their first point last; the segments
            # rc[i] -> rc[i+1] (start included, end excluded) cover each point once.
            seg = (rc[:-1, None, :] + t[None, :, None] * (rc[1:] - rc[:-1])[:, None, :]).reshape(-1, 2)
            if not np.array_equal(rc[0], rc[-1]):  # open contour: cannot happen when padded
                seg = np.concatenate([seg, rc[-1:]])
            idx.append(np.column_stack([seg[:, 1], seg[:, 0], np.full(len(seg), float(k))]))
    return np.unique(np.concatenate(idx), axis=0)


def _cap_indices(arr, sub):
    """End caps: index points on the faces between a slice's region and the next (previous)
    slice's absence, ``sub x sub`` per face, and the sign of their slice-axis side."""
    above = np.zeros_like(arr)
    above[:-1] = arr[1:]
    below = np.zeros_like(arr)
    below[1:] = arr[:-1]
    off = (np.arange(sub) + 0.5) / sub - 0.5
    oc, orow = (g.ravel() for g in np.meshgrid(off, off))
    caps, cap_sign = [], []
    for exposed, dz in ((arr & ~above, 0.5), (arr & ~below, -0.5)):
        k, r, c = np.nonzero(exposed)
        pts = np.column_stack([(c[:, None] + oc).ravel(), (r[:, None] + orow).ravel(),
                               np.repeat(k + dz, len(oc))])
        caps.append(pts)
        cap_sign.append(np.full(len(pts), np.sign(dz)))
    return caps, cap_sign


def _outward_normals(arr, index, sign, spacing, direction, normal_sigma_mm):
    """``(keep, normals)``: unit outward normals in patient space of the index points, from
    the gradient of the lightly smoothed mask sampled trilinearly; ``keep`` drops the rare
    contour point with no direction."""
    from scipy import ndimage   # lazy, as in _mask_box

    sigma_mm = spacing.max() if normal_sigma_mm is None else float(normal_sigma_mm)
    sigma = sigma_mm / spacing[::-1]  # per array axis (slice, row, col), in voxels
    pad = int(np.ceil(4 * sigma.max())) + 1
    smooth = ndimage.gaussian_filter(np.pad(arr, pad).astype(np.float32), sigma)
    coords = index[:, ::-1].T + pad  # (slice, row, col) order for the array
    grad_idx = np.column_stack([
        ndimage.map_coordinates(np.gradient(smooth, axis=ax), coords, order=1)
        for ax in (2, 1, 0)  # d/dcol, d/drow, d/dslice
    ])
    # Where walls cancel (saddles) a cap still knows its normal: along the slice axis.
    weak = np.linalg.norm(grad_idx, axis=1) < 1e-4
    grad_idx[weak & (sign != 0), 2] = -sign[weak & (sign != 0)]
    # f(x) = g(S^-1 D^T (x - o))  =>  grad_x f = D S^-1 grad_idx g; inside is 1, so negate.
    n = -(grad_idx / spacing) @ direction.T
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    keep = norm[:, 0] > 1e-4 / spacing.max()
    return keep, n[keep] / norm[keep]
