"""An image grid in patient space: index <-> physical mm (LPS), and boxes.

SimpleITK's map is ``physical = origin + D @ (spacing * index)`` with (i, j, k) =
(column, row, slice); the paper's eq. 1-4 are its axis-aligned case. Every stage that
turns voxels into millimetres (meshes, control points, crops, material sampling) goes
through this module, vectorised over many points.
"""
from __future__ import annotations

import numpy as np


def grid(image):
    """(origin (3,), spacing (3,), direction (3, 3)) of an image, float64."""
    origin = np.asarray(image.GetOrigin(), dtype=np.float64)
    spacing = np.asarray(image.GetSpacing(), dtype=np.float64)
    direction = np.asarray(image.GetDirection(), dtype=np.float64).reshape(3, 3)
    return origin, spacing, direction


def index_to_physical_matrix(image):
    """(origin (3,), A (3,3)) with ``physical = origin + A @ index``, ``A = D @ diag(spacing)``."""
    origin, spacing, direction = grid(image)
    return origin, direction * spacing[None, :]


def index_to_physical(image, index):
    """Vectorised ``TransformContinuousIndexToPhysicalPoint``: (N,3) (i,j,k) index -> (N,3) mm."""
    origin, a = index_to_physical_matrix(image)
    index = np.asarray(index)
    if np.count_nonzero(a - np.diag(np.diagonal(a))) == 0:
        # axis-aligned (the usual CT case): one multiply, float32 input promoted exactly
        out = np.multiply(index, np.diagonal(a), dtype=np.float64)
    else:
        # einsum, not ``@``: the (N,3)x(3,3) BLAS call took 0.3-0.6 s for 0.7 M points on
        # a loaded machine (BLAS threads), einsum 0.02 s
        out = np.einsum("nj,ij->ni", index.astype(np.float64), a)
    out += origin
    return out


def physical_to_index(image, points):
    """Inverse of :func:`index_to_physical`: (N,3) mm -> (N,3) continuous (i,j,k) index."""
    origin, a = index_to_physical_matrix(image)
    return np.linalg.solve(a, (np.asarray(points, dtype=np.float64) - origin).T).T


def box_of_index_range(image, lo, hi):
    """Patient box ``(xmin, xmax, ymin, ymax, zmin, zmax)`` of the voxel centres ``lo..hi`` (x, y, z index)."""
    corners = np.array([image.TransformIndexToPhysicalPoint([int(x), int(y), int(z)])
                        for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    return np.ravel(np.column_stack([corners.min(axis=0), corners.max(axis=0)]))


def physical_extent(image):
    """(xmin, xmax, ymin, ymax, zmin, zmax) of the voxel centres, in mm."""
    return box_of_index_range(image, (0, 0, 0), np.array(image.GetSize()) - 1)


def index_range_of_box(image, box_lps_mm):
    """Index range [lo, hi] (inclusive, x, y, z) of the voxels whose centres lie in a patient box.

    The box is axis-aligned in patient space; with an oblique direction matrix its
    image-index footprint is the bounding range of its 8 corners. ``hi < lo`` on an
    axis means the box misses the image.
    """
    box = np.asarray(box_lps_mm, dtype=np.float64).ravel()
    lo_mm, hi_mm = box[0::2], box[1::2]
    corners = np.array([[x, y, z] for x in (lo_mm[0], hi_mm[0])
                        for y in (lo_mm[1], hi_mm[1]) for z in (lo_mm[2], hi_mm[2])])
    cidx = physical_to_index(image, corners)
    eps = 1e-6
    lo = np.ceil(cidx.min(axis=0) - eps).astype(int)
    hi = np.floor(cidx.max(axis=0) + eps).astype(int)
    size = np.array(image.GetSize())
    return np.maximum(lo, 0), np.minimum(hi, size - 1)
