"""The shape prior's reference for one sheet row (config ``segmentation.prior``): which vertebra, from what.

Why a choice at all: the reference (a CT, its label map and a TSV naming the labels) holds
a few levels, some cut by its scan's edge; a row may be any level, and may be the
reference scan itself.  A reference vertebra registered onto its own voxels would give a
perfect-looking model that says nothing about the method (circular), so the same scan's
same level is never its own prior.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import SimpleITK as sitk

from .errors import SegmentationError
from .prior import ShapePrior
from vertebraflow.anatomy import canonical_level, level_order
from vertebraflow.io.dicom import read_series

#: A row and the reference are the same scan when their grids agree to this (mm, and direction cosines).
SAME_GRID_TOLERANCE = 1e-3


def reference_labels(labels_tsv):
    """{level: label} from a TSV with columns ``label`` and ``name`` (``L3`` or ``vertebrae_L3``); other names are skipped."""
    path = Path(labels_tsv)
    try:
        table = pd.read_csv(path, sep="\t", dtype=str)
    except (OSError, ValueError) as exc:
        raise SegmentationError(f"shape prior: cannot read the labels table {path}: {exc}") from None
    if not {"label", "name"} <= set(table.columns):
        raise SegmentationError(f"shape prior: the labels table {path} has columns {list(table.columns)}; "
                                "expected 'label' and 'name'")
    out = {}
    for label, name in zip(table["label"], table["name"]):
        try:
            out[canonical_level(name)] = int(label)
        except (TypeError, ValueError):
            continue  # a structure that is not a vertebra level (sacrum, rib, ...)
    if not out:
        raise SegmentationError(f"shape prior: the labels table {path} names no vertebra level (C1..C7, T1..T12, "
                                "L1..L5, S1)")
    return out


def complete_levels(label_map, labels):
    """The levels of ``labels`` present in ``label_map`` and not cut by its edge (a cut vertebra is no shape)."""
    arr = sitk.GetArrayViewFromImage(label_map)
    faces = np.unique(np.concatenate([arr[0].ravel(), arr[-1].ravel(), arr[:, 0].ravel(), arr[:, -1].ravel(),
                                      arr[:, :, 0].ravel(), arr[:, :, -1].ravel()]))
    present = np.unique(arr)
    return {lv: lab for lv, lab in labels.items() if lab in present and lab not in faces}


def choose_level(level, available, exclude=None, *, max_apart):
    """The reference level for ``level``: itself, else the nearest in anatomical order (ties: the caudal one).

    ``exclude`` is a level never chosen (the row's own level when the row is the reference
    scan).  None when ``level`` is no anatomical name or nothing lies within ``max_apart``
    levels (config ``segmentation.prior.max_levels_apart``): a lumbar reference is no shape
    for a cervical vertebra.
    """
    try:
        here = level_order(level)
    except ValueError:
        return None
    candidates = [lv for lv in available if lv != (canonical_level(exclude) if exclude else None)]
    ranked = sorted(candidates, key=lambda lv: (abs(level_order(lv) - here), -level_order(lv)))
    if not ranked or abs(level_order(ranked[0]) - here) > max_apart:
        return None
    return ranked[0]


def same_scan(volume, reference_ct):
    """True when the row's HU volume lies on the reference CT's voxel lattice and overlaps it.

    That is the reference itself, a copy, a crop of it or a variant derived on its grid
    (a vertebra cut out into water, its bone made darker).  Deliberately wide: another scan
    that happens to share the lattice only loses its own level's reference for a neighbour's.
    """
    tol = SAME_GRID_TOLERANCE
    if not (np.allclose(volume.GetSpacing(), reference_ct.GetSpacing(), atol=tol)
            and np.allclose(volume.GetDirection(), reference_ct.GetDirection(), atol=tol)):
        return False
    offset = np.array(reference_ct.TransformPhysicalPointToContinuousIndex(volume.GetOrigin()))
    if not np.allclose(offset, np.rint(offset), atol=tol / min(volume.GetSpacing())):
        return False
    start, size = np.rint(offset), np.array(volume.GetSize())
    return bool(np.all(start < np.array(reference_ct.GetSize())) and np.all(start + size > 0))


def read_reference_ct(path, series_options):
    """The reference CT: a DICOM folder (read as ingest does: ``series_options`` are
    :func:`~vertebraflow.io.dicom.read_series`' keywords) or a volume file SimpleITK reads (NIfTI, NRRD)."""
    path = Path(path)
    if path.is_dir():
        return read_series(path, **series_options)[0]
    if not path.is_file():
        raise SegmentationError(f"shape prior: reference CT {path} not found (a DICOM folder or a volume file)")
    return sitk.ReadImage(str(path))


def shape_prior_for(level, volume, ct_path, label_map_path, labels_tsv, *, max_apart, series_options):
    """(ShapePrior or None, info): the reference vertebra for ``level`` of the row whose HU volume is ``volume``.

    ``max_apart`` as :func:`choose_level`; ``series_options`` as :func:`read_reference_ct`. ``info`` records the reference files, the chosen level and label, and why none was chosen.
    """
    ct = read_reference_ct(ct_path, series_options)
    label_map = sitk.ReadImage(str(label_map_path))
    usable = complete_levels(label_map, reference_labels(labels_tsv))
    circular = same_scan(volume, ct)
    chosen = choose_level(level, usable, exclude=level if circular else None, max_apart=max_apart)
    info = {"reference_ct": str(ct_path), "reference_label_map": str(label_map_path),
            "reference_levels": sorted(usable, key=level_order), "same_scan_as_reference": bool(circular)}
    if chosen is None:
        info["reason"] = (f"no reference level within {max_apart} of {level!r} among {info['reference_levels']}"
                          + (" (its own level excluded: the same scan)" if circular else ""))
        return None, info
    info |= {"reference_level": chosen, "reference_label": usable[chosen]}
    return ShapePrior(ct, label_map, usable[chosen]), info
