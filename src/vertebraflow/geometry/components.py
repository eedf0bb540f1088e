"""Connected components of boolean voxel (or pixel) arrays.

``connectivity="full"`` joins voxels that share a face, edge or corner (26 in 3-D,
8 in 2-D), the connectivity of a solid bone mask; ``"face"`` joins face neighbours
only (6 / 4), for pieces that must not be glued by a corner.
"""
from __future__ import annotations

import numpy as np
from scipy import ndimage as ndi

_RANK = {"full": None, "face": 1}


def label(x, connectivity="full"):
    """(labels, count, sizes) with ``sizes[0] = 0`` (the background)."""
    x = np.asarray(x)
    if connectivity not in _RANK:
        raise ValueError(f"connectivity {connectivity!r}: expected one of {list(_RANK)}")
    structure = ndi.generate_binary_structure(x.ndim, _RANK[connectivity] or x.ndim)
    labels, n = ndi.label(x, structure=structure)
    sizes = np.bincount(labels.ravel(), minlength=n + 1)
    sizes[0] = 0
    return labels, n, sizes


def largest(x, connectivity="full"):
    """The largest component of ``x`` (the first of equals; empty stays empty)."""
    labels, n, sizes = label(x, connectivity)
    return np.asarray(x, dtype=bool).copy() if n <= 1 else labels == int(np.argmax(sizes))


def touching(x, seeds, connectivity="full"):
    """The components of ``x`` that contain a voxel of ``seeds``."""
    labels, _, _ = label(x, connectivity)
    hit = np.unique(labels[np.asarray(seeds, dtype=bool) & x])
    return np.isin(labels, hit[hit > 0])


def nearest_to(x, seed_index, spacing, connectivity="full"):
    """(labels, k): the components of ``x`` and the label of the one with a voxel nearest ``seed_index`` (mm)."""
    labels, n, _ = label(x, connectivity)
    zyx = np.argwhere(x)
    d = np.sqrt((((zyx - seed_index) * np.asarray(spacing)) ** 2).sum(axis=1))
    nearest = np.full(n + 1, np.inf)
    np.minimum.at(nearest, labels[tuple(zyx.T)], d)
    return labels, int(np.argmin(nearest))


def containing(x, index, connectivity="face"):
    """The component of ``x`` that holds the voxel ``index`` (empty if it is background)."""
    labels, _, _ = label(x, connectivity)
    k = labels[tuple(index)]
    return labels == k if k else np.zeros(labels.shape, dtype=bool)


def remove_small(x, min_voxels, connectivity="full"):
    """Drop components smaller than ``min_voxels``."""
    if min_voxels <= 1 or not x.any():
        return x
    labels, _, sizes = label(x, connectivity)
    return (sizes >= min_voxels)[labels]
