"""One whole, solid vertebra from a thresholded region, in three modes.

* **label** (a reference label map): the label says where the vertebra is and the
  threshold only refines its cortical boundary.  Everything deeper inside the label
  than the label's own voxel size is bone whatever its HU (osteoporotic or noisy
  cancellous bone cannot open the body); in the band around the label's boundary a
  voxel is bone where its HU exceeds both the boundary cut (binary Otsu of the region
  without the label's interior, :func:`..thresholds.boundary_threshold`) and a local
  edge level (:func:`local_edge_cut`); the result stays in the label's Voronoi cell, so
  it never reaches into a neighbour's label.
* **box** (a crop box): the vertebra whose body is nearest the seed is cut from its
  neighbours at the discs and facet joints (:mod:`.separation`), then ribs are cut at
  the costovertebral joints (thin contacts).
* **whole** (neither: one vertebra alone in the scan, the paper's cadaveric case): the
  largest bone object (above the binary Otsu cut: bone against air or water).

All arrays are patient-aligned (z, y, x) on the working grid.
"""
from __future__ import annotations

import numpy as np
from scipy import ndimage as ndi

from . import morphology as morph
from .errors import SegmentationError
from .separation import separate_neighbours
from vertebraflow.geometry import components

#: Components smaller than this (mm^3) are noise or small calcifications.
MIN_OBJECT_MM3 = 30.0
#: Closing radius (mm) that bridges gaps in a thresholded cortical shell before filling.
CLOSING_MM = 4.0
#: Closing radius (mm) in label mode, where the label's interior already fills the body.
LABEL_CLOSING_MM = 2.0
#: Label mode: a voxel near dense cortex must reach this fraction of the local edge's contrast
#: (soft tissue -> brightest bone within LOCAL_MAX_RADIUS_MM).  Why: the scan blurs a dense
#: cortex over a voxel or more, so one global cut puts its edge outside; 0.5 (the half
#: maximum of a blurred step) erodes thin walls, whose blurred peak is far below their
#: density (docs/tuning.md, "Segmentation").
LOCAL_EDGE_FRACTION = 0.3
LOCAL_MAX_RADIUS_MM = 3.0
#: A bright object outside the expected shape whose core is thicker than twice this (mm) is a vessel.
VESSEL_RADIUS_MM = 4.0
VESSEL_MARGIN_MM = 1.0
#: Box mode, ribs: contacts thinner than twice this (mm) are cut; regrowth limit beyond it.
RIB_CUT_MM = 1.5
RIB_REGROW_MM = 1.5


def label_domain(target, others, spacing, dilation_mm):
    """Where the vertebra may be: near its label and nearer to it than to any other label."""
    to_target = morph.distance_to(target, spacing)
    domain = to_target <= max(float(dilation_mm), max(spacing) + 1e-6)
    if others.any():
        domain &= to_target < morph.distance_to(others, spacing)
    return domain


def isolate_with_label(hu, target, domain, spacing, cut_hu, core_mm, where, edge_fraction=LOCAL_EDGE_FRACTION,
                       keep_canal_open=False):
    """Label mode: the label's interior, plus the thresholded bone around its boundary in ``domain``.

    ``keep_canal_open`` (a shape prior, whose domain is wider than a label's): axial holes
    lying mostly outside ``target`` are the canal and are not filled (:func:`canal_holes`).
    """
    if not target.any():
        raise SegmentationError(f"the label is absent from region {where}")
    d = morph.depth(target, spacing)
    core = d > core_mm
    if not core.any():  # a label thinner than twice its own voxel size: keep its medial part
        core = d >= d.max()
    bone = (hu > local_edge_cut(hu, cut_hu, domain, spacing, edge_fraction)) & domain
    m = components.touching(core | bone, core)
    m = morph.close(m, LABEL_CLOSING_MM, spacing) & domain
    m = ndi.binary_fill_holes(m)
    canal = canal_holes(m, target) if keep_canal_open else None
    m = morph.fill_planes(m) & domain
    return m if canal is None else m & ~canal


def canal_holes(m, target, outside_fraction=0.5):
    """Axial holes of ``m`` of which more than ``outside_fraction`` lies outside ``target``: the canal.

    Why: where the expected shape's arch is open in a slice and the scan's is closed,
    filling the slice would lay a membrane across the canal (surface genus 0).
    """
    out = np.zeros(m.shape, dtype=bool)
    for k in range(m.shape[0]):
        if not m[k].any():
            continue
        holes = ndi.binary_fill_holes(m[k]) & ~m[k]
        lab, n = ndi.label(holes)
        if n == 0:
            continue
        idx = np.arange(1, n + 1)
        outside = np.asarray(ndi.mean(~target[k], lab, idx))
        out[k] = np.concatenate([[False], outside > outside_fraction])[lab]
    return out


def vessels(bright, target, spacing, radius_mm=VESSEL_RADIUS_MM, margin_mm=VESSEL_MARGIN_MM, reach=True):
    """Bright objects outside ``target`` thicker than ``2 * radius_mm``: contrast-filled vessels, not bone.

    Why: an aorta full of contrast (250-350 HU) lies on the vertebral bodies; it is as
    bright as bone, but a tube of contrast has no cortical shell and lies outside the
    vertebra's expected shape, while the bone outside that shape (a process longer than
    the reference's) is a thin plate or rod.  The opening by a ball of ``radius_mm``
    keeps the thick objects; ``margin_mm`` more covers their blurred wall, and the bright
    voxels within ``radius_mm`` of them are theirs too: the crescent of the vessel left
    between its thick core and the expected shape, thinner than the ball (contrast box
    L3: 6 % of the model in the tube with the margin alone, 2 % with it).  ``reach`` False
    (a vertebra cut out alone: no vessel lies on it) keeps the margin only: there the thick
    bright voxels outside the reference are the vertebra's own body where another level's
    reference fits it less well (L4 in water with L5's reference: Dice 0.900, 0.892 with
    the reach).
    """
    # a vessel cut by the region's faces goes on beyond them: the faces must not erode it (edge padding)
    pad = [(int(np.ceil(radius_mm / s)) + 1,) * 2 for s in spacing]
    outside = np.pad(bright & ~target, pad, mode="edge")
    thick = morph.dilate(morph.erode(outside, radius_mm, spacing), radius_mm, spacing)
    thick = thick[tuple(slice(a, a + n) for (a, _), n in zip(pad, bright.shape))]
    out = morph.dilate(thick, margin_mm, spacing)
    if reach:
        out |= morph.dilate(thick, radius_mm, spacing) & bright
    return out & ~target


def local_edge_cut(hu, cut_hu, domain, spacing, fraction=LOCAL_EDGE_FRACTION):
    """Per-voxel cut: the global cut, or a fraction of the local soft-tissue -> bone contrast if higher.

    The soft-tissue level is the median of the domain's voxels at or below the cut; the
    bone level is the brightest voxel within :data:`LOCAL_MAX_RADIUS_MM`.
    """
    soft_voxels = hu[domain & (hu <= cut_hu) & (hu > -200.0)]
    soft = float(np.median(soft_voxels)) if soft_voxels.size else float(cut_hu)
    r = [int(round(LOCAL_MAX_RADIUS_MM / s)) for s in spacing]
    g = np.ogrid[-r[0]:r[0] + 1, -r[1]:r[1] + 1, -r[2]:r[2] + 1]
    ball = sum((gi * si) ** 2 for gi, si in zip(g, spacing)) <= LOCAL_MAX_RADIUS_MM ** 2 + 1e-9
    local_max = ndi.maximum_filter(hu, footprint=ball)
    return np.maximum(float(cut_hu), soft + fraction * (local_max - soft))


def isolate_in_box(hu, bone, spacing, seed_index, fill_min_hu, where):
    """Box mode: separate the seed's vertebra from its neighbours, then cut ribs."""
    min_voxels = MIN_OBJECT_MM3 / float(np.prod(spacing))
    bone = components.remove_small(bone, min_voxels)
    if not bone.any():
        raise SegmentationError(f"threshold found no bone in region {where}: only specks below "
                                f"{MIN_OBJECT_MM3} mm^3")
    solid = morph.solidify(bone, CLOSING_MM, spacing, hu, fill_min_hu)
    region, body_index, info = separate_neighbours(hu, solid, spacing, seed_index)
    m = morph.solidify(bone & region, CLOSING_MM, spacing, hu, fill_min_hu) & region
    m = _cut_at_thin_contacts(m, spacing, body_index, min_voxels)
    m = morph.solidify(m, CLOSING_MM, spacing, hu, fill_min_hu) & region
    return m, info


def largest_object(bone, spacing, where):
    """The largest bone object above :data:`MIN_OBJECT_MM3` (one vertebra alone in the scan)."""
    bone = components.remove_small(bone, MIN_OBJECT_MM3 / float(np.prod(spacing)))
    if not bone.any():
        raise SegmentationError(f"threshold found no bone in region {where}")
    return components.largest(bone)


def isolate_largest(hu, bone, spacing, fill_min_hu, where):
    """Whole-series mode: the largest solid bone object (one vertebra alone in the scan)."""
    solid = morph.solidify(largest_object(bone, spacing, where), CLOSING_MM, spacing, hu, fill_min_hu)
    return components.largest(solid)


def finish(m, within, where):
    """One-voxel smoothing, one face-connected solid, no cavities, inside ``within``."""
    m = morph.smooth_one_voxel(m, within)
    m = morph.one_solid(m, within)
    if not m.any():
        raise SegmentationError(f"threshold found no bone in region {where}: nothing thicker than one voxel")
    return m


def _cut_at_thin_contacts(solid, spacing, seed_index, min_voxels, cut_mm=RIB_CUT_MM, regrow_mm=RIB_REGROW_MM):
    """Keep the seed's object after splitting ``solid`` at contacts thinner than ``2 * cut_mm``.

    Rib necks are joined to the transverse processes and the body through partial-volume
    bridges: an erosion by ``cut_mm`` breaks bridges thinner than 3 mm while the body,
    pedicles and laminae keep one core; every solid voxel goes to its nearest core
    (Voronoi), and the kept core regrows no further than ``cut_mm + regrow_mm``, so a thin
    rib neck with no core of its own is cut there.
    """
    if not solid.any():
        return solid
    core = components.remove_small(morph.erode(solid, cut_mm, spacing), min_voxels)
    if not core.any():  # everything thinner than the cut: nothing to split
        core = solid
    labels, keep = components.nearest_to(core, seed_index, spacing)
    _, idx = ndi.distance_transform_edt(labels == 0, sampling=spacing, return_indices=True)
    piece = solid & (labels[tuple(idx)] == keep)
    piece &= morph.dilate(labels == keep, cut_mm + regrow_mm, spacing)
    return components.touching(piece, core & (labels == keep))
