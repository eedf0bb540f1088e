"""landmarks.detect_landmarks on the real reference label map (L1-L5, and T12 cut by the scan).

The masks are made as the pipeline makes them: one label of the 3 mm map, cropped,
Gaussian-smoothed (sigma 1.5 mm) as a float image, resampled linearly onto a 0.5 mm
grid and thresholded at 0.5.  The checks use only the mask, its surface and patient
axes (LPS: +x left, +y posterior, +z superior), not the module's own frame.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import SimpleITK as sitk
from scipy import ndimage
from scipy.spatial import cKDTree

from vertebraflow import mesh, surface
from vertebraflow.landmarks import LANDMARK_NAMES, LandmarkError, detect_landmarks

LABELS = Path(__file__).resolve().parents[1] / "data" / "ct" / "lumbar_ct_labels.nii.gz"
LEVELS = {"L1": 31, "L2": 30, "L3": 29, "L4": 28, "L5": 27}
T12 = 32
PAIRS = [("endplate_center_front", "endplate_center_back"),
         ("left_pedicle_front", "left_pedicle_back"),
         ("right_pedicle_front", "right_pedicle_back")]


# ----------------------------------------------------------------------------- data
def smooth_mask(label, spacing=0.5, sigma=1.5, margin_mm=6.0):
    """One label of the 3 mm map as a smooth binary mask on a finer grid."""
    m = sitk.Cast(sitk.ReadImage(str(LABELS)) == label, sitk.sitkFloat32)
    z, y, x = np.nonzero(sitk.GetArrayViewFromImage(m))
    mv = int(np.ceil(margin_mm / m.GetSpacing()[0]))
    lo = np.maximum(np.array([x.min(), y.min(), z.min()]) - mv, 0)
    hi = np.minimum(np.array([x.max(), y.max(), z.max()]) + 1 + mv, m.GetSize())
    m = sitk.RegionOfInterest(m, [int(s) for s in hi - lo], [int(i) for i in lo])
    m = sitk.SmoothingRecursiveGaussian(m, sigma)
    old = np.array(m.GetSpacing())
    size = [int(round(n * s / spacing)) for n, s in zip(m.GetSize(), old)]
    d = np.array(m.GetDirection()).reshape(3, 3)
    origin = np.array(m.GetOrigin()) + d @ ((spacing - old) / 2)
    f = sitk.Resample(m, size, sitk.Transform(), sitk.sitkLinear, tuple(origin), (spacing,) * 3,
                      m.GetDirection(), 0.0, sitk.sitkFloat32)
    return sitk.Cast(f > 0.5, sitk.sitkUInt8)


def inside_points(mask):
    """Physical (LPS mm) centres of the inside voxels, via SimpleITK's own geometry."""
    idx = np.argwhere(sitk.GetArrayViewFromImage(mask) != 0)[:, ::-1].astype(float)
    o, s = np.array(mask.GetOrigin()), np.array(mask.GetSpacing())
    d = np.array(mask.GetDirection()).reshape(3, 3)
    pts = o + idx @ (d * s).T
    k = len(pts) // 2
    assert np.allclose(pts[k], mask.TransformContinuousIndexToPhysicalPoint(idx[k].tolist()))
    return pts


def boundary_points(mask):
    a = sitk.GetArrayViewFromImage(mask) != 0
    edge = a & ~ndimage.binary_erosion(a)
    keep = sitk.GetImageFromArray(edge.astype(np.uint8))
    keep.CopyInformation(mask)
    return inside_points(keep)


def image_centre(img):
    return np.array(img.TransformContinuousIndexToPhysicalPoint([(n - 1) / 2 for n in img.GetSize()]))


def rotation(axis, degrees):
    a = np.radians(degrees)
    c, s = np.cos(a), np.sin(a)
    i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
    r = np.eye(3)
    r[i, i] = r[j, j] = c
    r[j, i], r[i, j] = s, -s
    return r


def rotated(mask, rot, pad_mm=10.0):
    """The mask's content rotated by ``rot`` about the image centre, resampled (linear, > 0.5)."""
    c = image_centre(mask)
    t = sitk.AffineTransform(3)             # maps output points to input points: rot^T (p - c) + c
    t.SetMatrix(rot.T.ravel().tolist())
    t.SetCenter(c.tolist())
    size = [n + 2 * int(pad_mm / s) for n, s in zip(mask.GetSize(), mask.GetSpacing())]
    origin = np.array(mask.GetOrigin()) - pad_mm
    out = sitk.Resample(sitk.Cast(mask, sitk.sitkFloat32), size, t, sitk.sitkLinear, origin.tolist(),
                        mask.GetSpacing(), mask.GetDirection(), 0.0)
    return sitk.Cast(out > 0.5, sitk.sitkUInt8), c


@pytest.fixture(scope="module")
def levels():
    """level -> (mask, (vertices, faces), landmarks, seconds)."""
    out = {}
    for level, label in LEVELS.items():
        mask = smooth_mask(label)
        surf = surface.marching_cubes(mask)
        t0 = time.perf_counter()
        pts = detect_landmarks(mask, surf)
        out[level] = (mask, surf, pts, time.perf_counter() - t0)
    return out


# ----------------------------------------------------------------------------- per level
@pytest.mark.parametrize("level", list(LEVELS))
def test_names_and_values(levels, level):
    pts = levels[level][2]
    assert list(pts) == list(LANDMARK_NAMES)
    for name, p in pts.items():
        assert isinstance(p, np.ndarray) and p.shape == (3,) and np.all(np.isfinite(p)), name


@pytest.mark.parametrize("level", list(LEVELS))
def test_left_is_patient_left(levels, level):
    pts = levels[level][2]
    mid_x = 0.5 * (pts["endplate_center_front"][0] + pts["endplate_center_back"][0])
    for end in ("front", "back"):
        left, right = pts[f"left_pedicle_{end}"], pts[f"right_pedicle_{end}"]
        assert left[0] - right[0] > 10.0, (end, left, right)       # LPS: +x is the patient's left
        assert left[0] > mid_x + 4.0 and right[0] < mid_x - 4.0   # each beside the midline
    # The end plate points are on the mid-sagittal plane.
    assert abs(pts["endplate_center_front"][0] - pts["endplate_center_back"][0]) < 6.0


@pytest.mark.parametrize("level", list(LEVELS))
def test_front_is_anterior(levels, level):
    pts = levels[level][2]
    for front, back in PAIRS:
        assert pts[front][1] < pts[back][1], (front, pts[front], pts[back])   # LPS: -y is anterior
    depth = np.linalg.norm(pts["endplate_center_back"] - pts["endplate_center_front"])
    assert 25.0 < depth < 50.0                                  # a lumbar body is 30-45 mm deep
    for side in ("left", "right"):
        assert np.linalg.norm(pts[f"{side}_pedicle_back"] - pts[f"{side}_pedicle_front"]) >= 1.5


@pytest.mark.parametrize("level", list(LEVELS))
def test_endplate_is_the_top_of_the_body(levels, level):
    """The line through the two rims bounds the body's mid-sagittal section from above."""
    mask, _, pts, _ = levels[level]
    f, b = pts["endplate_center_front"], pts["endplate_center_back"]
    p = inside_points(mask)
    section = p[(np.abs(p[:, 0] - 0.5 * (f[0] + b[0])) < 1.5) & (p[:, 1] > f[1] - 1.0) & (p[:, 1] < b[1] + 1.0)]
    t = np.array([0.0, b[1] - f[1], b[2] - f[2]])
    t /= np.linalg.norm(t)
    up = np.array([0.0, -t[2], t[1]])                           # normal to the rim line, superior
    assert up[2] > 0.7                                          # the end plate is roughly axial
    height = (section - f) @ up
    assert height.max() < 4.0, height.max()                    # (almost) nothing of the body above it
    assert height.min() < -20.0, height.min()                  # the body lies below it: superior plate
    assert np.percentile(height, 95) > -8.0                    # and the plate is not far above the bone


@pytest.mark.parametrize("level", list(LEVELS))
def test_pedicles_between_body_and_arch(levels, level):
    mask, _, pts, _ = levels[level]
    p = inside_points(mask)
    front, back = pts["endplate_center_front"], pts["endplate_center_back"]
    spinous_tip_y = p[:, 1].max()
    for side in ("left", "right"):
        for end in ("front", "back"):
            q = pts[f"{side}_pedicle_{end}"]
            assert q[1] > back[1] - 3.0, (side, end)           # behind the body's back wall
            assert q[1] < back[1] + 12.0, (side, end)          # and just behind it, not in the arch
            assert q[1] < spinous_tip_y - 20.0
            # at the height of the body (between its lower and upper end plate levels)
            assert front[2] - 35.0 < q[2] < max(front[2], back[2]), (side, end)
            # bone all around: the point's neighbourhood holds body-and-arch bone on both sides in y
            near = p[np.linalg.norm(p - q, axis=1) < 6.0]
            assert (near[:, 1] < q[1] - 2.0).any() and (near[:, 1] > q[1] + 2.0).any()


@pytest.mark.parametrize("level", list(LEVELS))
def test_points_on_the_surface(levels, level):
    mask, (v, f), pts, _ = levels[level]
    p = np.array([pts[n] for n in LANDMARK_NAMES])
    d_mesh = mesh.point_to_surface_distance(p, v, f)
    assert d_mesh.max() < 2.0, dict(zip(LANDMARK_NAMES, d_mesh.round(2)))
    d_vox, _ = cKDTree(boundary_points(mask)).query(p)       # independent of the mesh
    assert d_vox.max() < 2.0, dict(zip(LANDMARK_NAMES, d_vox.round(2)))


def test_runtime(levels):
    seconds = [levels[k][3] for k in LEVELS]
    assert max(seconds) < 10.0, seconds


def test_surface_computed_when_not_given(levels):
    mask, _, pts, _ = levels["L3"]
    again = detect_landmarks(mask)
    for n in LANDMARK_NAMES:
        assert np.linalg.norm(again[n] - pts[n]) < 1e-6


# ----------------------------------------------------------------------------- geometry
SWAP = {n: n.replace("left", "@").replace("right", "left").replace("@", "right") for n in LANDMARK_NAMES}


def test_mirrored_mask_swaps_left_and_right(levels):
    mask, _, pts, _ = levels["L3"]
    mirrored = sitk.Flip(mask, [True, False, False])
    mirrored.CopyInformation(mask)                 # same grid: the content is mirrored in x
    cx = image_centre(mask)[0]
    got = detect_landmarks(mirrored)
    for n in LANDMARK_NAMES:
        expected = pts[SWAP[n]] * np.array([-1.0, 1.0, 1.0]) + np.array([2 * cx, 0.0, 0.0])
        assert np.linalg.norm(got[n] - expected) < 2.0, (n, got[n], expected)
    assert got["left_pedicle_front"][0] > got["right_pedicle_front"][0] + 10.0


def test_same_shape_other_index_order_gives_same_points(levels):
    """A flipped array with a flipped direction matrix is the same physical vertebra."""
    mask, _, pts, _ = levels["L2"]
    a = sitk.GetArrayFromImage(mask)[::-1, :, ::-1]            # reverse z and x indices
    other = sitk.GetImageFromArray(np.ascontiguousarray(a))
    other.SetSpacing(mask.GetSpacing())
    d = np.array(mask.GetDirection()).reshape(3, 3) @ np.diag([-1.0, 1.0, -1.0])
    other.SetDirection(d.ravel().tolist())
    last = [mask.GetSize()[0] - 1, 0, mask.GetSize()[2] - 1]
    other.SetOrigin(mask.TransformIndexToPhysicalPoint(last))
    assert np.allclose(other.TransformIndexToPhysicalPoint([0, 0, 0]), mask.TransformIndexToPhysicalPoint(last))
    got = detect_landmarks(other)
    for n in LANDMARK_NAMES:
        assert np.linalg.norm(got[n] - pts[n]) < 1.0, (n, got[n], pts[n])


@pytest.mark.parametrize("level,axis,degrees", [("L3", "y", 15.0), ("L5", "x", 15.0)])
def test_rotated_mask_gives_rotated_points(levels, level, axis, degrees):
    """15 degrees about the antero-posterior axis (y), and L5's lordotic tilt made 15 degrees worse (x)."""
    mask, _, pts, _ = levels[level]
    rot = rotation(axis, degrees)
    turned, c = rotated(mask, rot)
    got = detect_landmarks(turned)
    for n in LANDMARK_NAMES:
        expected = c + rot @ (pts[n] - c)
        assert np.linalg.norm(got[n] - expected) < 2.0, (n, got[n], expected)


# ----------------------------------------------------------------------------- T12, errors
def test_t12_cut_by_the_scan_is_flagged():
    mask = smooth_mask(T12)
    d = detect_landmarks(mask, return_details=True)
    assert any("cut" in w for w in d.warnings), d.warnings
    pts = d.points
    assert pts["left_pedicle_front"][0] - pts["right_pedicle_front"][0] > 10.0
    for front, back in PAIRS:
        assert pts[front][1] < pts[back][1]
    # The "end plate" is the cut face at the top slice of the scan.
    top = inside_points(mask)[:, 2].max()
    assert top - pts["endplate_center_front"][2] < 2.0


def test_no_canal_or_empty_mask_raise(levels):
    mask, _, pts, _ = levels["L3"]
    a = sitk.GetArrayFromImage(mask)
    yy = inside_points(mask)[:, 1]
    # keep only the body: everything behind its back wall removed (no arch, no canal)
    cut = int(np.floor((pts["endplate_center_back"][1] - mask.GetOrigin()[1]) / mask.GetSpacing()[1]))
    a[:, cut:, :] = 0
    body_only = sitk.GetImageFromArray(a)
    body_only.CopyInformation(mask)
    assert yy.max() > pts["endplate_center_back"][1] + 20.0
    with pytest.raises(LandmarkError, match="canal"):
        detect_landmarks(body_only)
    with pytest.raises(LandmarkError, match="empty"):
        detect_landmarks(sitk.Image(20, 20, 20, sitk.sitkUInt8))
