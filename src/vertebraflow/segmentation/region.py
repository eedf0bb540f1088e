"""The region around one vertebra and the grid it is segmented on.

Coordinates in mm are LPS patient coordinates (DICOM, SimpleITK); numpy arrays taken
from an image are in SimpleITK's (z, y, x) order.  The working grid is always aligned
with the patient axes (array axis 0 = inferior -> superior, 1 = anterior -> posterior,
2 = right -> left), whatever the slice orientation of the scan, so that the same
voxels stored as axial, sagittal or coronal slices give the same mask.
"""
from __future__ import annotations

import numpy as np
import SimpleITK as sitk

from vertebraflow.geometry.image import box_of_index_range, index_range_of_box, physical_extent

from .errors import SegmentationError

#: Patient-axis names of the six faces of a working-grid region, (array axis, side) -> name.
FACE_NAMES = {(0, 0): "inferior", (0, 1): "superior", (1, 0): "anterior", (1, 1): "posterior",
              (2, 0): "right", (2, 1): "left"}


def mask_image(arr, reference):
    """uint8 SimpleITK image of a boolean (z, y, x) array on ``reference``'s grid."""
    img = sitk.GetImageFromArray(np.ascontiguousarray(arr, dtype=np.uint8))
    img.CopyInformation(reference)
    return img


def zyx_spacing(image):
    """Voxel size (mm) in numpy (z, y, x) order."""
    return tuple(float(s) for s in image.GetSpacing()[::-1])


def region_text(image):
    """'x a..b, y c..d, z e..f mm' of an image, for error messages."""
    return "x {:.1f}..{:.1f}, y {:.1f}..{:.1f}, z {:.1f}..{:.1f} mm".format(*physical_extent(image))


def _index_box_of_physical_box(image, box_lps_mm):
    """:func:`~vertebraflow.geometry.image.index_range_of_box` of a checked ``(xmin, xmax, ..., zmax)`` box."""
    box = np.asarray(box_lps_mm, dtype=np.float64).ravel()
    if box.shape != (6,):
        raise SegmentationError(f"box must be (xmin, xmax, ymin, ymax, zmin, zmax) in mm, got {box_lps_mm!r}")
    if np.any(box[1::2] < box[0::2]) or not np.all(np.isfinite(box)):
        raise SegmentationError(f"box has min > max or non-finite bounds: {box.tolist()}")
    return index_range_of_box(image, box)


def crop_to_box(image, box_lps_mm):
    """Crop to the voxels whose centres lie in a patient-space box (LPS mm, min/max per axis).

    ``sitk.RegionOfInterest`` keeps every voxel at its LPS position (meshes built later
    line up with the full CT).  Raises :class:`SegmentationError` if nothing overlaps.
    """
    lo, hi = _index_box_of_physical_box(image, box_lps_mm)
    if np.any(hi < lo):
        raise SegmentationError(
            f"crop box {np.round(np.asarray(box_lps_mm, float), 2).tolist()} mm does not overlap the image "
            f"(physical extent {np.round(physical_extent(image), 2).tolist()} mm)"
        )
    return sitk.RegionOfInterest(image, [int(v) for v in hi - lo + 1], [int(v) for v in lo])


def label_box_mm(label_map, label):
    """Patient-space box ``(xmin, xmax, ymin, ymax, zmin, zmax)`` of a label's voxel centres."""
    arr = sitk.GetArrayFromImage(label_map)
    zyx = np.argwhere(arr == label)
    if len(zyx) == 0:
        present = [int(v) for v in np.unique(arr) if v != 0]
        raise SegmentationError(f"label {label} is absent from the label map (labels present: {present})")
    return box_of_index_range(label_map, zyx.min(axis=0)[::-1], zyx.max(axis=0)[::-1])  # x, y, z index


def crop_to_label(image, label_map, label, margin_mm):
    """Crop ``image`` to the bounding box of one label plus ``margin_mm`` (config ``roi.margin_mm``; Otsu needs
    soft tissue too)."""
    if margin_mm < 0:
        raise SegmentationError(f"margin_mm must be >= 0, got {margin_mm}")
    box = label_box_mm(label_map, label) + np.array([-1, 1, -1, 1, -1, 1]) * float(margin_mm)
    return crop_to_box(image, box)


def resample(image, spacing_mm, interpolator="linear", default_value=None):
    """Resample to an isotropic spacing, keeping the first voxel centre and direction.

    The new grid has ``floor((n - 1) * s / s_new) + 1`` voxels per axis, so its centres
    never extrapolate beyond the last original centre.  ``spacing_mm`` None returns
    ``image``; 'linear' / 'bspline' output float32, 'nearest' keeps the pixel type.
    """
    if spacing_mm is None:
        return image
    s_new = float(spacing_mm)
    if not s_new > 0:
        raise SegmentationError(f"spacing_mm must be > 0, got {spacing_mm}")
    interps = {"linear": sitk.sitkLinear, "nearest": sitk.sitkNearestNeighbor, "bspline": sitk.sitkBSpline}
    if interpolator not in interps:
        raise SegmentationError(f"interpolator must be one of {sorted(interps)}, got {interpolator!r}")
    size = np.array(image.GetSize())
    spacing = np.array(image.GetSpacing())
    new_size = np.floor((size - 1) * spacing / s_new + 1e-6).astype(int) + 1
    out_type = image.GetPixelID() if interpolator == "nearest" else sitk.sitkFloat32
    if default_value is None:
        default_value = float(np.min(sitk.GetArrayViewFromImage(image)))
    return sitk.Resample(image, [int(v) for v in new_size], sitk.Transform(), interps[interpolator],
                         image.GetOrigin(), (s_new,) * 3, image.GetDirection(), float(default_value), out_type)


def patient_aligned(image):
    """The same voxels with array axes along patient L, P, S (``DICOMOrient`` to LPS).

    A lossless permutation/flip for any axis-aligned scan (axial, sagittal, coronal
    slices); an oblique scan keeps its nearest axis order.
    """
    return sitk.DICOMOrient(image, "LPS")


def working_grid(native, spacing_mm):
    """The grid a region is segmented on: patient-aligned, then resampled to ``spacing_mm``."""
    return resample(patient_aligned(native), spacing_mm)


def label_on_grid(label_map, reference):
    """Label map resampled (nearest neighbour) onto ``reference``'s grid, as a (z, y, x) array."""
    same = (label_map.GetSize() == reference.GetSize()
            and np.allclose(label_map.GetOrigin(), reference.GetOrigin(), atol=1e-4)
            and np.allclose(label_map.GetSpacing(), reference.GetSpacing(), atol=1e-6)
            and np.allclose(label_map.GetDirection(), reference.GetDirection(), atol=1e-6))
    if not same:
        label_map = sitk.Resample(label_map, reference, sitk.Transform(), sitk.sitkNearestNeighbor,
                                  0, label_map.GetPixelID())
    return sitk.GetArrayFromImage(label_map)


def smooth_label_on_grid(label_map, label, reference):
    """One label as a smooth boolean mask on ``reference``'s grid (z, y, x).

    Why not nearest neighbour: a 3 mm label resampled onto 1 mm is a staircase of
    3 mm steps.  The label's indicator is Gaussian-smoothed by half its own voxel size,
    linearly resampled and cut at 0.5, which keeps its volume and places its boundary
    half way between inside and outside voxel centres.
    """
    indicator = sitk.Cast(label_map == int(label), sitk.sitkFloat32)
    sigma = 0.5 * max(label_map.GetSpacing())
    smooth = sitk.SmoothingRecursiveGaussian(indicator, sigma)
    on_grid = sitk.Resample(smooth, reference, sitk.Transform(), sitk.sitkLinear, 0.0, sitk.sitkFloat32)
    return sitk.GetArrayFromImage(on_grid) > 0.5


def faces_touched(mask, min_voxels=1):
    """Names of the region faces (patient terms) that ``mask`` (z, y, x, patient-aligned) lies on."""
    m = np.asarray(mask, dtype=bool)
    touched = []
    for (axis, side), name in FACE_NAMES.items():
        plane = np.take(m, 0 if side == 0 else m.shape[axis] - 1, axis=axis)
        if int(plane.sum()) >= min_voxels:
            touched.append(name)
    return touched
