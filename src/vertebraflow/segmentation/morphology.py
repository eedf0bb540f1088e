"""Binary morphology in mm on (z, y, x) boolean arrays with anisotropic spacing.

Euclidean balls come from SimpleITK's exact, multithreaded Maurer distance map
(~3x faster than scipy's EDT; a 4 mm ball at 0.5 mm would be a 17^3 structuring
element for scipy's morphology, seconds per call).
"""
from __future__ import annotations

import numpy as np
import SimpleITK as sitk
from scipy import ndimage as ndi

from vertebraflow.geometry import components

def sq_distance_to(x, spacing):
    """Squared Euclidean distance (mm^2) from every voxel to the nearest voxel of ``x``."""
    img = sitk.GetImageFromArray(np.asarray(x).astype(np.uint8))
    img.SetSpacing(tuple(float(v) for v in spacing[::-1]))
    d = sitk.SignedMaurerDistanceMap(img, insideIsPositive=False, squaredDistance=True,
                                     useImageSpacing=True, backgroundValue=0)
    return np.maximum(sitk.GetArrayFromImage(d), 0.0)


def distance_to(x, spacing):
    """Euclidean distance (mm) from every voxel to the nearest voxel of ``x`` (0 on ``x``)."""
    return np.sqrt(sq_distance_to(x, spacing))


def depth(x, spacing):
    """Distance (mm) from every voxel of ``x`` to the nearest voxel outside it (0 outside)."""
    return distance_to(~np.asarray(x, dtype=bool), spacing)


def _r2(radius_mm):
    # closed ball; the distance map is float32, so allow for its rounding at ties
    return float(radius_mm) ** 2 * (1 + 1e-5)


def dilate(x, radius_mm, spacing):
    """Binary dilation by a Euclidean ball of ``radius_mm``."""
    if radius_mm <= 0 or not x.any():
        return x.copy()
    return sq_distance_to(x, spacing) <= _r2(radius_mm)


def erode(x, radius_mm, spacing):
    """Binary erosion by a Euclidean ball; the array border counts as background."""
    if radius_mm <= 0 or not x.any():  # an empty x: the distance map of an all-background image is not 0
        return x.copy()
    background = ~np.pad(x, 1)
    return (sq_distance_to(background, spacing) > _r2(radius_mm))[1:-1, 1:-1, 1:-1]


def close(x, radius_mm, spacing):
    """Binary closing, padded so objects touching the region border are closed too."""
    if radius_mm <= 0 or not x.any():
        return x.copy()
    pad = int(np.ceil(radius_mm / min(spacing))) + 1
    xp = dilate(np.pad(x, pad), radius_mm, spacing)
    xp = sq_distance_to(~xp, spacing) > _r2(radius_mm)
    return xp[pad:-pad, pad:-pad, pad:-pad] | x


def fill_planes(x, axes=(0, 1, 2), hu=None, min_hu=None):
    """2D hole filling slice by slice along each axis (0 = axial, 1 = coronal, 2 = sagittal).

    Why several orientations: the cancellous interior is only enclosed where the
    cortical shell is closed in that plane (axial rings are often open at the
    posterior wall; coronal and sagittal planes are closed by the end plates).  With
    ``hu`` and ``min_hu`` a hole is filled only if its median HU reaches ``min_hu``:
    the spinal canal (CSF ~0-30 HU) is a hole in every axial slice where the arch is
    closed, and a calcified aortic wall can ring the lumen (blood ~40 HU).
    """
    out = x.copy()
    gate = hu is not None and min_hu is not None
    for axis in axes:
        view = np.moveaxis(out, axis, 0)
        hview = np.moveaxis(hu, axis, 0) if gate else None
        for i in range(view.shape[0]):
            if not view[i].any():
                continue
            filled = ndi.binary_fill_holes(view[i])
            if gate:
                holes = filled & ~view[i]
                if holes.any():
                    hl, n = ndi.label(holes)
                    med = np.asarray(ndi.median(hview[i], hl, np.arange(1, n + 1)))
                    ok = np.concatenate([[False], med >= min_hu])
                    filled = view[i] | ok[hl]
            view[i] = filled
    return out


def solidify(x, closing_mm, spacing, hu=None, min_hu=None):
    """Closing (adding only voxels >= ``min_hu``), 3D hole filling, then 2D filling in three planes."""
    closed = close(x, closing_mm, spacing)
    if hu is not None and min_hu is not None:
        closed = x | (closed & (hu >= min_hu))
    closed = ndi.binary_fill_holes(closed)
    return fill_planes(closed, hu=hu, min_hu=min_hu)


def smooth_one_voxel(x, within=None):
    """One-voxel opening then closing (face-connected), kept inside ``within``.

    Removes one-voxel spicules and pits: noise a surface cannot follow and no anatomy
    has at this grid size.
    """
    cross = ndi.generate_binary_structure(3, 1)
    m = ndi.binary_opening(x, structure=cross)
    m = ndi.binary_closing(np.pad(m, 1), structure=cross)[1:-1, 1:-1, 1:-1]
    return m if within is None else m & within


def one_solid(x, within=None):
    """The largest face-connected piece of ``x`` with its enclosed cavities filled.

    A vertebra model is one closed surface: pieces touching only at an edge or corner
    or a sealed pocket below the HU gate would give a surface of several components.
    """
    x = components.largest(x, connectivity="face")
    x = ndi.binary_fill_holes(x)
    return x if within is None else x & within
