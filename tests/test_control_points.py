"""Control point detection on the real reference label map (L1-L5, and T12 cut by the scan).

The masks: one label of the 3 mm map, cropped, Gaussian-smoothed (sigma 1.5 mm) as a
float image, resampled linearly onto a 0.5 mm (and a 1 mm) grid and thresholded at 0.5;
and variants of them (rotated, mirrored, flipped index order).  The checks use only the
mask, its surface and patient axes (LPS: +x left, +y posterior, +z superior), and the
anatomy of lumbar vertebrae (measured-notes: body height ~22-30 mm, pedicle height
~12-18 mm, pedicle centres ~30 (L1) to ~45 mm (L5) apart), not the module's own frame.
The pipeline's own masks are checked in ``test_detector_on_the_pipeline_masks``.
"""
from __future__ import annotations

import functools

import numpy as np
import pytest
import SimpleITK as sitk
from scipy import ndimage
from scipy.spatial import cKDTree

from vertebraflow.anatomy import EXTENDED, CONTROL_POINTS
from vertebraflow.personalisation.control_points import DetectionError, detect_control_points

from conftest import LUMBAR_LABELS as LABELS, mc_surface
from oracles import point_to_surface_distance

LEVELS = {"L1": 31, "L2": 30, "L3": 29, "L4": 28, "L5": 27}
T12 = 32
SIDES = ("left", "right")


# ----------------------------------------------------------------------------- data
def smooth_mask(label, spacing=0.5, sigma=1.5, margin_mm=6.0):
    """One label of the 3 mm map as a smooth binary mask on a finer grid."""
    m = sitk.Cast(sitk.ReadImage(str(LABELS)) == label, sitk.sitkFloat32)
    z, y, x = np.nonzero(sitk.GetArrayFromImage(m))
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


def resampled(mask, spacing):
    """A binary mask on another isotropic grid (linear interpolation of 0/1, > 0.5)."""
    old = np.array(mask.GetSpacing())
    size = [int(round(n * s / spacing)) for n, s in zip(mask.GetSize(), old)]
    d = np.array(mask.GetDirection()).reshape(3, 3)
    origin = np.array(mask.GetOrigin()) + d @ ((spacing - old) / 2)
    f = sitk.Resample(sitk.Cast(mask, sitk.sitkFloat32), size, sitk.Transform(), sitk.sitkLinear, tuple(origin),
                      (spacing,) * 3, mask.GetDirection(), 0.0, sitk.sitkFloat32)
    return sitk.Cast(f > 0.5, sitk.sitkUInt8)


def inside_points(mask):
    """Physical (LPS mm) centres of the inside voxels, via SimpleITK's own geometry."""
    idx = np.argwhere(sitk.GetArrayFromImage(mask) != 0)[:, ::-1].astype(float)
    o, s = np.array(mask.GetOrigin()), np.array(mask.GetSpacing())
    d = np.array(mask.GetDirection()).reshape(3, 3)
    pts = o + idx @ (d * s).T
    k = len(pts) // 2
    assert np.allclose(pts[k], mask.TransformContinuousIndexToPhysicalPoint(idx[k].tolist()))
    return pts


def boundary_points(mask):
    a = sitk.GetArrayFromImage(mask) != 0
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


def pedicle_centre(pts, side):
    return 0.5 * (pts[f"{side}_pedicle_superior"] + pts[f"{side}_pedicle_inferior"])


def frontal_tilt_deg(pts):
    lat = pedicle_centre(pts, "left") - pedicle_centre(pts, "right")
    return float(np.degrees(np.arctan2(lat[2], lat[0])))


@functools.lru_cache(maxsize=None)
def label_levels(spacing):
    """level -> (mask, (vertices, faces), points) on the smoothed label map."""
    out = {}
    for level, label in LEVELS.items():
        mask = smooth_mask(label, spacing=spacing)
        surf = mc_surface(mask)
        out[level] = (mask, surf, detect_control_points(mask, surf))
    return out


@pytest.fixture(scope="module", params=[pytest.param(0.5, marks=pytest.mark.slow), 1.0],
                ids=["label_0.5mm", "label_1mm"])
def levels(request):
    """Both grids: the anatomy is checked on each (the 0.5 mm one, ~4x the voxels, in the slow lane)."""
    return label_levels(request.param)


@pytest.fixture(scope="module")
def fine_levels():
    """The 0.5 mm grid only: the variants (rotated, mirrored, ...) are checked against it."""
    return label_levels(0.5)


@pytest.fixture(scope="module")
def coarse_levels():
    """The 1 mm grid: for what does not depend on the grid (the options, the errors)."""
    return label_levels(1.0)


# ----------------------------------------------------------------------------- per level: the six
def check_anatomy(pts, level, pedicle_range=(10.0, 20.0)):
    """The issue's bounds: end plates 20-34 mm apart, each pedicle's pair 10-20, centres 26-50, tilt <= 4 deg."""
    plates = np.linalg.norm(pts["endplate_superior_center"] - pts["endplate_inferior_center"])
    assert 20.0 <= plates <= 34.0, (level, plates)
    for side in SIDES:
        h = np.linalg.norm(pts[f"{side}_pedicle_superior"] - pts[f"{side}_pedicle_inferior"])
        assert pedicle_range[0] <= h <= pedicle_range[1], (level, side, h)
        assert pts[f"{side}_pedicle_superior"][2] > pts[f"{side}_pedicle_inferior"][2] + 8.0   # superior is up
    width = np.linalg.norm(pedicle_centre(pts, "left") - pedicle_centre(pts, "right"))
    assert 26.0 <= width <= 50.0, (level, width)
    assert abs(frontal_tilt_deg(pts)) <= 4.0, (level, frontal_tilt_deg(pts))   # a supine CT
    assert pts["endplate_superior_center"][2] > pts["endplate_inferior_center"][2] + 15.0


@pytest.mark.parametrize("level", list(LEVELS))
def test_names_and_values(levels, level):
    pts = levels[level][2]
    assert list(pts) == list(CONTROL_POINTS) + list(EXTENDED)
    for name, p in pts.items():
        assert isinstance(p, np.ndarray) and p.shape == (3,) and np.all(np.isfinite(p)), name


@pytest.mark.parametrize("level", list(LEVELS))
def test_six_points_fit_lumbar_anatomy(levels, level):
    check_anatomy(levels[level][2], level)


def test_pedicles_widen_from_l1_to_l5(levels):
    """Interpedicular width grows caudally (about 30 mm at L1, 45 at L5)."""
    w = [np.linalg.norm(pedicle_centre(levels[lv][2], "left") - pedicle_centre(levels[lv][2], "right"))
         for lv in LEVELS]
    assert w[-1] - w[0] > 8.0, w
    assert 26.0 <= w[0] <= 36.0 and 40.0 <= w[-1] <= 50.0, w


@pytest.mark.parametrize("level", list(LEVELS))
def test_left_is_patient_left_and_pedicles_flank_the_canal(levels, level):
    mask, _, pts = levels[level]
    mid_x = 0.5 * (pts["endplate_superior_center"][0] + pts["endplate_inferior_center"][0])
    for end in ("superior", "inferior"):
        left, right = pts[f"left_pedicle_{end}"], pts[f"right_pedicle_{end}"]
        assert left[0] > mid_x + 10.0 and right[0] < mid_x - 10.0, (end, left, right)   # LPS: +x is left
    # the pedicles lie behind the body (its centres) and in front of the spinous process
    spinous_y = inside_points(mask)[:, 1].max()
    body_y = 0.5 * (pts["endplate_superior_center"][1] + pts["endplate_inferior_center"][1])
    for side in SIDES:
        c = pedicle_centre(pts, side)
        assert body_y + 8.0 < c[1] < spinous_y - 20.0, (side, c, body_y, spinous_y)
        # between the two end plates (the pedicles join the body's upper half)
        assert pts["endplate_inferior_center"][2] < c[2] < pts["endplate_superior_center"][2] + 2.0


@pytest.mark.parametrize("level", list(LEVELS))
def test_end_plate_centres_bound_the_body(levels, level):
    """Nothing of the body's central column lies above the superior centre or below the inferior one
    (beyond 2.5 mm: an end plate's centre is depressed by 1-3 mm below its rim)."""
    mask, _, pts = levels[level]
    sup, inf = pts["endplate_superior_center"], pts["endplate_inferior_center"]
    axis = (sup - inf) / np.linalg.norm(sup - inf)
    p = inside_points(mask)
    rel = p - inf
    across = np.linalg.norm(rel - np.outer(rel @ axis, axis), axis=1)
    column = p[across < 3.0]
    h = (column - inf) @ axis
    assert h.max() <= np.linalg.norm(sup - inf) + 2.5 and h.min() >= -2.5, (h.min(), h.max())
    assert np.percentile(h, 99) >= np.linalg.norm(sup - inf) - 3.0 and np.percentile(h, 1) <= 3.0  # and it is bone up to them


@pytest.mark.parametrize("level", list(LEVELS))
def test_points_on_the_surface(levels, level):
    mask, (v, f), pts = levels[level]
    p = np.array(list(pts.values()))
    d_mesh = point_to_surface_distance(p, v, f)
    assert d_mesh.max() < 2.0, dict(zip(pts, d_mesh.round(2)))
    d_vox, _ = cKDTree(boundary_points(mask)).query(p)       # independent of the mesh
    assert d_vox.max() < 2.0, dict(zip(pts, d_vox.round(2)))


# ----------------------------------------------------------------------------- per level: extended
@pytest.mark.parametrize("level", list(LEVELS))
def test_extended_points_are_the_extremes_they_name(levels, level):
    mask, _, pts = levels[level]
    p = inside_points(mask)
    e_s = pts["endplate_superior_center"] - pts["endplate_inferior_center"]
    e_s /= np.linalg.norm(e_s)
    e_p = np.cross(e_s, pedicle_centre(pts, "left") - pedicle_centre(pts, "right"))
    e_p /= np.linalg.norm(e_p)                                            # the vertebra's posterior axis
    assert p[:, 1].max() - pts["spinous_process_tip"][1] < 2.5           # the most posterior bone
    assert pts["left_transverse_process_tip"][0] > p[:, 0].max() - 2.5     # the most lateral bone
    assert pts["right_transverse_process_tip"][0] < p[:, 0].min() + 2.5
    for side in SIDES:
        sap, iap = pts[f"{side}_superior_articular_tip"], pts[f"{side}_inferior_articular_tip"]
        assert sap[2] > pedicle_centre(pts, side)[2] + 5.0 > iap[2] + 10.0, (side, sap, iap)
        assert (sap - pedicle_centre(pts, side)) @ e_p > 0 and (iap - pedicle_centre(pts, side)) @ e_p > 0  # behind
    for plate, sign in (("superior", 1.0), ("inferior", -1.0)):
        c = pts[f"endplate_{plate}_center"]
        a, b = pts[f"endplate_{plate}_anterior"], pts[f"endplate_{plate}_posterior"]
        lft, rgt = pts[f"endplate_{plate}_left"], pts[f"endplate_{plate}_right"]
        assert a[1] < c[1] - 8.0 and b[1] > c[1] + 8.0, plate                 # anterior / posterior rims
        assert lft[0] > c[0] + 10.0 and rgt[0] < c[0] - 10.0, plate           # left / right rims
        for q in (a, b, lft, rgt):                                 # on the plate's side (own axis)
            assert sign * ((q - c) @ e_s) > -6.0, (plate, q, c)


def test_six_only_when_asked(coarse_levels):
    mask, surf, pts = coarse_levels["L2"]
    six = detect_control_points(mask, surf, extended=False)
    assert list(six) == list(CONTROL_POINTS)
    for n in CONTROL_POINTS:
        np.testing.assert_array_equal(six[n], pts[n])


# ----------------------------------------------------------------------------- variants
SWAP = {n: n.replace("left", "@").replace("right", "left").replace("@", "right") for n in CONTROL_POINTS + EXTENDED}


@pytest.mark.slow
@pytest.mark.parametrize("level", ["L1", "L3", "L5"])
def test_mirrored_mask_swaps_left_and_right(fine_levels, level):
    mask, _, pts = fine_levels[level]
    mirrored = sitk.Flip(mask, [True, False, False])
    mirrored.CopyInformation(mask)                 # same grid: the content is mirrored in x
    cx = image_centre(mask)[0]
    got = detect_control_points(mirrored, mc_surface(mirrored))
    for n in pts:
        expected = pts[SWAP[n]] * np.array([-1.0, 1.0, 1.0]) + np.array([2 * cx, 0.0, 0.0])
        assert np.linalg.norm(got[n] - expected) < 2.0, (n, got[n], expected)
    check_anatomy(got, level)


@pytest.mark.slow
def test_same_shape_other_index_order_gives_same_points(fine_levels):
    """A flipped array with a flipped direction matrix is the same physical vertebra."""
    mask, _, pts = fine_levels["L2"]
    a = sitk.GetArrayFromImage(mask)[::-1, :, ::-1]            # reverse z and x indices
    other = sitk.GetImageFromArray(np.ascontiguousarray(a))
    other.SetSpacing(mask.GetSpacing())
    d = np.array(mask.GetDirection()).reshape(3, 3) @ np.diag([-1.0, 1.0, -1.0])
    other.SetDirection(d.ravel().tolist())
    last = [mask.GetSize()[0] - 1, 0, mask.GetSize()[2] - 1]
    other.SetOrigin(mask.TransformIndexToPhysicalPoint(last))
    assert np.allclose(other.TransformIndexToPhysicalPoint([0, 0, 0]), mask.TransformIndexToPhysicalPoint(last))
    got = detect_control_points(other, mc_surface(other))
    for n in pts:
        assert np.linalg.norm(got[n] - pts[n]) < 1.0, (n, got[n], pts[n])


@pytest.mark.parametrize("level,axis,degrees", [("L3", "y", 15.0), ("L5", "x", 15.0), ("L1", "z", 20.0),
                                                ("L4", "x", -20.0), ("L2", "y", -18.0)])
@pytest.mark.slow
def test_rotated_mask_gives_rotated_points(fine_levels, level, axis, degrees):
    """15-20 degrees about each patient axis (L5's lordotic tilt made 15 degrees worse, ...)."""
    mask, _, pts = fine_levels[level]
    rot = rotation(axis, degrees)
    turned, c = rotated(mask, rot)
    got = detect_control_points(turned, mc_surface(turned))
    for n in pts:
        expected = c + rot @ (pts[n] - c)
        assert np.linalg.norm(got[n] - expected) < 2.0, (n, got[n], expected)


@pytest.mark.slow
@pytest.mark.parametrize("level", list(LEVELS))
def test_grid_spacing_does_not_move_the_points(level):
    """The same label at 0.5 mm and resampled to 1 mm: the points agree within 1.5 mm."""
    fine = smooth_mask(LEVELS[level], spacing=0.5)
    coarse = resampled(fine, 1.0)
    a, b = detect_control_points(fine, mc_surface(fine)), detect_control_points(coarse, mc_surface(coarse))
    d = {n: float(np.linalg.norm(a[n] - b[n])) for n in a}
    assert max(d.values()) < 1.5, d


# ----------------------------------------------------------------------------- the pipeline's masks
@pytest.mark.slow
@pytest.mark.parametrize("level", list(LEVELS))
def test_detector_on_the_pipeline_masks(workflow_run, level):
    """The workflow's own masks (threshold + label guidance, 1 mm), and resampled to 0.5 mm.

    Pedicle pairs there are 18-25 mm apart, not 10-20: the pipeline's mask reaches
    1.5-3 mm beyond the reference label above and below the pedicles (HU profiles: the
    cortical peaks of L1's left pedicle lie 16 mm apart, the label 16 mm, the mask 19.5 mm).
    """
    from vertebraflow import io

    std = workflow_run / "results" / "standard" / level
    mask = io.read_image(std / "mask.nii.gz")
    pts = detect_control_points(mask, io.read_ply(std / "mc.ply"))
    check_anatomy(pts, level, pedicle_range=(10.0, 25.0))
    half = resampled(mask, 0.5)
    fine = detect_control_points(half, mc_surface(half))
    d = {n: float(np.linalg.norm(fine[n] - pts[n])) for n in pts}
    assert max(d.values()) < 2.5, d     # measured <= 2.1 mm (L4's hollow right pedicle)


# ----------------------------------------------------------------------------- T12, errors
def test_t12_cut_by_the_scan_is_flagged():
    mask = smooth_mask(T12)
    d = detect_control_points(mask, mc_surface(mask), return_details=True)
    assert any("cut" in w for w in d.warnings), d.warnings
    pts = d.points
    assert pts["left_pedicle_superior"][0] - pts["right_pedicle_superior"][0] > 10.0
    # The superior end plate centre is on the cut face at the top slice of the scan.
    top = inside_points(mask)[:, 2].max()
    assert top - pts["endplate_superior_center"][2] < 2.0


def test_no_canal_or_empty_mask_raise(coarse_levels):
    mask, _, pts = coarse_levels["L3"]
    a = sitk.GetArrayFromImage(mask)
    yy = inside_points(mask)[:, 1]
    # keep only the body: everything behind its centre + 10 mm removed (no arch, no canal)
    cut = int(np.floor((pts["endplate_superior_center"][1] + 10.0 - mask.GetOrigin()[1]) / mask.GetSpacing()[1]))
    a[:, cut:, :] = 0
    body_only = sitk.GetImageFromArray(a)
    body_only.CopyInformation(mask)
    assert yy.max() > pts["endplate_superior_center"][1] + 40.0
    with pytest.raises(DetectionError, match="canal"):
        detect_control_points(body_only, mc_surface(body_only))
    with pytest.raises(DetectionError, match="empty"):
        detect_control_points(sitk.Image(20, 20, 20, sitk.sitkUInt8), (np.zeros((0, 3)), np.zeros((0, 3), int)))
