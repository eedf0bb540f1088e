"""The geometry core against SimpleITK's own index <-> physical map (vertebraflow.geometry)."""
from __future__ import annotations

import numpy as np
import pytest
import SimpleITK as sitk

from vertebraflow.geometry import image as G


def _image(direction, spacing=(0.7, 0.9, 2.5), origin=(-120.5, 33.0, 410.25), size=(40, 30, 20)):
    img = sitk.Image(list(size), sitk.sitkUInt8)
    img.SetSpacing(spacing)
    img.SetOrigin(origin)
    img.SetDirection(np.asarray(direction, dtype=float).ravel().tolist())
    return img


def _rotation(deg_z=25.0, deg_x=-40.0):
    a, b = np.radians(deg_z), np.radians(deg_x)
    rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    return rz @ rx


GRIDS = {"axial": np.eye(3), "flipped": np.diag([1.0, -1.0, 1.0]),
         "sagittal": np.array([[0, 0, -1.0], [1, 0, 0], [0, -1, 0]]), "oblique": _rotation(),
         "reflected oblique": _rotation() @ np.diag([1.0, 1.0, -1.0])}


@pytest.mark.parametrize("name", GRIDS)
def test_index_to_physical_is_simpleitk(name):
    img = _image(GRIDS[name])
    idx = np.random.default_rng(0).uniform(-2, 50, size=(50, 3))
    ref = np.array([img.TransformContinuousIndexToPhysicalPoint(q.tolist()) for q in idx])
    np.testing.assert_allclose(G.index_to_physical(img, idx), ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(G.physical_to_index(img, ref), idx, rtol=0, atol=1e-9)
    for q in (idx.astype(np.float32), np.rint(idx).astype(np.int64)):  # other index dtypes
        ref = np.array([img.TransformContinuousIndexToPhysicalPoint(r.astype(float).tolist()) for r in q])
        out = G.index_to_physical(img, q)
        assert out.dtype == np.float64
        np.testing.assert_allclose(out, ref, rtol=0, atol=1e-9)


@pytest.mark.parametrize("name", GRIDS)
def test_boxes_hold_exactly_the_voxel_centres_inside(name):
    img = _image(GRIDS[name])
    ext = G.physical_extent(img)
    size = np.array(img.GetSize())
    every = np.stack(np.meshgrid(*[np.arange(s) for s in size], indexing="ij"), -1).reshape(-1, 3)
    centres = G.index_to_physical(img, every)
    np.testing.assert_allclose(ext[0::2], centres.min(0), atol=1e-9)
    np.testing.assert_allclose(ext[1::2], centres.max(0), atol=1e-9)
    mid = 0.5 * (ext[0::2] + ext[1::2])
    box = np.ravel(np.column_stack([mid - 7.0, mid + 5.0]))
    lo, hi = G.index_range_of_box(img, box)
    inside = np.all((centres >= box[0::2] - 1e-6) & (centres <= box[1::2] + 1e-6), axis=1)
    # every centre inside the box is in the index range (the range is their footprint)
    assert inside.any() and np.all((every[inside] >= lo) & (every[inside] <= hi))
    if name in ("axial", "flipped", "sagittal"):  # axis-aligned: the range holds nothing else
        in_range = np.all((every >= lo) & (every <= hi), axis=1)
        assert np.array_equal(in_range, inside)
        back = G.box_of_index_range(img, lo, hi)  # and its centres' box lies in the box
        assert np.all(back[0::2] >= box[0::2] - 1e-6) and np.all(back[1::2] <= box[1::2] + 1e-6)


def test_box_outside_the_image_gives_an_empty_range():
    img = _image(np.eye(3))
    lo, hi = G.index_range_of_box(img, (1000, 1010, 0, 10, 0, 10))
    assert np.any(hi < lo)


# ----------------------------------------------------------------------------- components
def _two_blobs_and_a_corner():
    x = np.zeros((6, 8, 8), dtype=bool)
    x[1:3, 1:3, 1:3] = True      # 8 voxels
    x[1:4, 5:8, 5:8] = True      # 27 voxels, the largest
    x[3, 3, 3] = True            # touches the first blob only at a corner
    return x


def test_connectivity_full_joins_corners_face_does_not():
    from vertebraflow.geometry import components as C

    x = _two_blobs_and_a_corner()
    assert C.label(x, "full")[1] == 2 and C.label(x, "face")[1] == 3
    labels, n, sizes = C.label(x)
    assert sizes[0] == 0 and sorted(sizes[1:]) == [9, 27]
    with pytest.raises(ValueError, match="connectivity"):
        C.label(x, "edge")


def test_largest_touching_containing_nearest_and_small():
    from vertebraflow.geometry import components as C

    x = _two_blobs_and_a_corner()
    assert C.largest(x).sum() == 27 and not C.largest(np.zeros_like(x)).any()
    seed = np.zeros_like(x)
    seed[1, 1, 1] = True
    assert C.touching(x, seed).sum() == 9 and C.touching(x, seed, "face").sum() == 8
    assert C.containing(x, (3, 3, 3)).sum() == 1 and not C.containing(x, (0, 0, 0)).any()
    labels, k = C.nearest_to(x, np.array([2, 7, 7]), (1.0, 1.0, 1.0))
    assert (labels == k).sum() == 27
    labels, k = C.nearest_to(x, np.array([0, 0, 0]), (1.0, 1.0, 1.0))
    assert (labels == k).sum() == 9
    assert C.remove_small(x, 10).sum() == 27 and C.remove_small(x, 10, "face").sum() == 27
    assert C.remove_small(x, 2, "face").sum() == 35  # the corner voxel is its own 1-voxel piece
    # 2-D arrays too (the frame and disc code label pixels)
    assert C.largest(x[1], "face").sum() == 9
