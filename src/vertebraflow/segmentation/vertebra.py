"""The segmentation stage's algorithm: one region of CT in, the paper's masks and one vertebra out."""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import SimpleITK as sitk

from . import isolation, metrics, morphology, quality, region, thresholds
from . import prior as shape_prior
from .errors import SegmentationError

#: The cohort table ``segmentation.tsv``: (column, key of ``segmentation.json``[, default where absent]).
TABLE_FIELDS = (
    ("binary_threshold_hu", "binary_threshold_hu"), ("multilevel_thresholds_hu", "multilevel_thresholds_hu"),
    ("dice_binary_vs_multilevel", "dice_binary_vs_multilevel"),
    ("binary_area_px", "binary_px_total"), ("binary_area_mm2", "binary_mm2_total"),
    ("multilevel_area_px", "multilevel_px_total"), ("multilevel_area_mm2", "multilevel_mm2_total"),
    ("mask_area_px", "mask_px_total"), ("mask_area_mm2", "mask_mm2_total"), ("mask_volume_mm3", "mask_volume_mm3"),
    ("dice_vs_reference", "dice_vs_reference", float("nan")), ("mode", "mode", ""),
    ("body_solidity", "body_solidity", float("nan")),
)

#: A mask touches a region face when at least this area (mm^2) of it lies on the face.
FACE_CONTACT_MM2 = 10.0
#: With a shape prior: the registered reference's interior deeper than this (mm) is bone whatever its HU
#: (the prior is placed to ~1.5-2 mm; a thinner core would also keep its errors).
PRIOR_CORE_MM = 3.0
#: With a shape prior: how far (mm) beyond the registered reference the scan's cortex is followed
#: (the reference is another vertebra: its processes may be shorter than the scan's).
PRIOR_DILATION_MM = 10.0
#: With a shape prior, the local edge fraction (:data:`.isolation.LOCAL_EDGE_FRACTION`, label mode 0.3):
#: the prior's band is wider than a label's, so soft tissue next to dense cortex must be cut harder.
PRIOR_EDGE_FRACTION = 0.45
#: With a shape prior, every voxel below this (fat, HU) is set to it before the region is resampled onto the
#: working grid: no tissue is darker, and interpolation from air would pull a bone edge voxel 3-4 x farther down
#: than from water (bath L3 in air: Dice 0.884 unfloored, 0.912 floored; water 0.912).
PRIOR_FLOOR_HU = -100.0
#: The registered reference's canal, eroded by this (mm), is never bone.
PRIOR_CANAL_MARGIN_MM = 2.0


@dataclass
class SegmentedVertebra:
    """The binary and multilevel Otsu masks, the isolated vertebra (all on the working grid)."""

    binary: sitk.Image
    multilevel: sitk.Image
    mask: sitk.Image
    summary: dict = field(default_factory=dict)

    @property
    def flags(self):
        return self.summary["quality_flags"]


def mode_of(label_map=None, box_mm=None):
    """'label', 'box' or 'whole' (one vertebra alone in the scan: neither given)."""
    if label_map is not None:
        return "label"
    return "box" if box_mm is not None else "whole"


def segment_vertebra(native, *, spacing_mm, levels, bone_classes, label_dilation_mm, label_map=None, label=None,
                     box_mm=None, seed_mm=None, prior=None):
    """Threshold a region (binary and multilevel Otsu) and isolate one solid vertebra in it.

    ``native`` is the region cropped from the CT on its own grid (the ``roi`` stage);
    thresholds come from its voxels (interpolation invents in-between HU values), the
    masks are made on the patient-aligned working grid of ``spacing_mm`` (config
    ``resample_mm``; ``levels``, ``bone_classes``, ``label_dilation_mm``: config
    ``segmentation.*``).  The mode
    follows the inputs (:func:`mode_of`); ``seed_mm`` (box mode) is an LPS point in or
    near the wanted vertebra's body, default the box centre.  ``prior`` (a
    :class:`.prior.ShapePrior`, box and whole modes) is a reference vertebra registered
    onto the region to say where the interior is (:func:`_prior_mode`).
    """
    t0 = time.perf_counter()
    mode = mode_of(label_map, box_mm)
    grid = region.working_grid(native, spacing_mm)
    where = region.region_text(grid)
    # with a prior the binary cut only places the registration's start: a specimen in fat (-100 HU) puts it
    # at ~50 HU, which the no-bone check would refuse
    th = thresholds.threshold_masks(grid, n_levels=levels, bone_classes=bone_classes, threshold_image=native,
                                    min_bone_hu=None if prior is not None else thresholds.MIN_BONE_HU)
    hu = sitk.GetArrayFromImage(grid)
    spacing = region.zyx_spacing(grid)
    fill_min_hu = float(th["multilevel_thresholds"][1]) if levels >= 2 else None
    summary = {"mode": mode}
    label_volume = None
    if mode == "label":
        m, within, cut, label_volume = _label_mode(native, grid, hu, spacing, label_map, int(label),
                                                   label_dilation_mm, where)
        summary["boundary_threshold_hu"] = cut
    elif prior is not None:
        m, within, info = _prior_mode(native, grid, spacing, th, prior, mode, seed_mm, where)
        summary["prior"] = info
    elif mode == "box":
        bone = sitk.GetArrayFromImage(th["multilevel_mask"]).astype(bool)
        seed = _seed_index(grid, seed_mm)
        m, info = isolation.isolate_in_box(hu, bone, spacing, seed, fill_min_hu, where)
        within = None
        summary["separation"] = info
    else:
        # a specimen in air or water has two classes, bone and background: the binary Otsu
        # cut lies between them, where the multilevel classes would split the bone itself
        bone = sitk.GetArrayFromImage(th["binary_mask"]).astype(bool)
        m = isolation.isolate_largest(hu, bone, spacing, fill_min_hu, where)
        within = None
    m = isolation.finish(m, within, where)
    mask = region.mask_image(m, grid)
    seconds = time.perf_counter() - t0

    solidity = quality.body_solidity(m, spacing)
    min_face = max(1, int(np.ceil(FACE_CONTACT_MM2 / (spacing[1] * spacing[2]))))
    faces = region.faces_touched(m, min_voxels=min_face)
    prior_volume = summary.get("prior", {}).get("prior_volume_mm3")
    left_out = summary.get("prior", {}).get("bone_left_out_pct")
    flags = quality.segmentation_flags(m, spacing, faces, solidity, label_volume or prior_volume,
                                       "the label's" if label_volume else "the registered reference's",
                                       None if left_out is None else left_out / 100)
    summary.update({
        "grid_spacing_mm": list(grid.GetSpacing()),
        "binary_threshold_hu": float(th["binary_threshold"]),
        "multilevel_thresholds_hu": [float(t) for t in th["multilevel_thresholds"]],
        "bone_cut_hu": float(th["multilevel_threshold"]),
        "levels": int(levels),
        "bone_classes": int(bone_classes),
        "dice_binary_vs_multilevel": metrics.dice(th["binary_mask"], th["multilevel_mask"]),
        "mask_volume_mm3": float(m.sum()) * float(np.prod(spacing)),
        "body_solidity": solidity,
        "faces_touched": faces,
        "quality_flags": flags,
        "seconds": seconds,
    })
    if label_volume is not None:
        summary["label_volume_mm3"] = label_volume
        summary["dice_vs_reference"] = metrics.dice_against_label(mask, label_map, int(label))
    return SegmentedVertebra(th["binary_mask"], th["multilevel_mask"], mask, summary)


def _label_mode(native, grid, hu, spacing, label_map, label, dilation_mm, where):
    """Label mode's mask, its domain, the boundary cut and the label's volume (mm^3)."""
    core_mm = max(max(label_map.GetSpacing()), max(spacing))
    native_label = region.label_on_grid(label_map, native) == label
    if not native_label.any():
        raise SegmentationError(f"label {label} is absent from the label map inside region {where}")
    interior = morphology.depth(native_label, region.zyx_spacing(native)) > core_mm
    cut = thresholds.boundary_threshold(native, exclude=interior)
    target = region.smooth_label_on_grid(label_map, label, grid)
    lab = region.label_on_grid(label_map, grid)
    others = (lab != 0) & (lab != label)
    domain = isolation.label_domain(target, others, spacing, dilation_mm)
    m = isolation.isolate_with_label(hu, target, domain, spacing, cut, core_mm, where)
    label_volume = float((lab == label).sum()) * float(np.prod(spacing))
    return m, domain, cut, label_volume


def _prior_mode(native, grid, spacing, th, prior, mode, seed_mm, where):
    """Box or whole mode with a shape prior: the registered reference vertebra used as a label.

    The registration starts from the seed (box mode; default the box centre) or from the
    centre of the largest bone object's box (whole mode).  Its neighbours' labels, where
    the reference has them, bound the vertebra as in label mode.
    """
    if mode == "box":
        centre = np.array(grid.TransformContinuousIndexToPhysicalPoint(_seed_index(grid, seed_mm)[::-1].tolist()))
    else:
        bone = sitk.GetArrayFromImage(th["binary_mask"]).astype(bool)
        bone = isolation.largest_object(bone, spacing, where)
        zyx = np.argwhere(bone)
        centre = np.array(grid.TransformContinuousIndexToPhysicalPoint(
            (0.5 * (zyx.min(axis=0) + zyx.max(axis=0)))[::-1].tolist()))
    transform, metric = shape_prior.register(prior, native, centre)
    target, others = shape_prior.labels_on_grid(prior, transform, grid)
    if not target.any():
        raise SegmentationError(f"shape prior: the registered reference vertebra misses region {where}")
    native_target, _ = shape_prior.labels_on_grid(prior, transform, native)
    cut = thresholds.contact_threshold(sitk.GetArrayFromImage(native), native_target, PRIOR_CORE_MM,
                                       region.zyx_spacing(native))
    # the working grid from a region floored at fat: interpolated from air, a bone edge voxel drops 3-4 x
    # farther than from water, so the edge would shrink in air
    floored = sitk.Maximum(sitk.Cast(native, sitk.sitkFloat32), PRIOR_FLOOR_HU)
    hu = sitk.GetArrayFromImage(sitk.Resample(floored, grid, sitk.Transform(), sitk.sitkLinear, PRIOR_FLOOR_HU,
                                              sitk.sitkFloat32))
    bright = hu > cut
    vessels = isolation.vessels(bright, target, spacing, reach=mode == "box")
    domain = isolation.label_domain(target, others, spacing, PRIOR_DILATION_MM) & ~_canal(target, spacing)
    domain &= ~vessels
    m = isolation.isolate_with_label(hu, target, domain, spacing, cut, PRIOR_CORE_MM, where, PRIOR_EDGE_FRACTION,
                                     keep_canal_open=True)
    if float(m.sum()) * float(np.prod(spacing)) < isolation.MIN_OBJECT_MM3:
        raise SegmentationError(f"shape prior: the reference vertebra (label {prior.label}) registered onto region "
                                f"{where} holds no bone (a wrong reference, or placed off the vertebra?)")
    cell = isolation.label_domain(target, others, spacing, np.inf) & ~vessels
    info = {"reference_label": int(prior.label), "boundary_threshold_hu": cut,
            "bone_left_out_pct": 100 * quality.bone_left_out(m, bright & cell, spacing),
            "prior_volume_mm3": float(target.sum()) * float(np.prod(spacing)),
            "registration_metric": metric,
            "affine_matrix": [float(v) for v in transform.GetMatrix()],
            "translation_mm": [float(v) for v in transform.GetTranslation()]}
    return m, domain, info


def _canal(target, spacing):
    """The registered reference's spinal canal (its axial holes) less a margin for the registration's error.

    Why: label mode fills holes slice by slice inside its domain; a domain wider than a
    label reaches across the canal, which must stay open.
    """
    holes = morphology.fill_planes(target, axes=(0,)) & ~target
    return morphology.erode(holes, PRIOR_CANAL_MARGIN_MM, spacing)


def _seed_index(grid, seed_mm):
    """(z, y, x) continuous index of the seed on the working grid; the grid centre by default."""
    if seed_mm is None:
        return (np.array(grid.GetSize()[::-1]) - 1) / 2.0
    return np.array(grid.TransformPhysicalPointToContinuousIndex([float(v) for v in seed_mm]))[::-1]
