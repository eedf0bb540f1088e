"""Overlap and area measures: the paper's binary-vs-multilevel comparison, Dice against a label."""
from __future__ import annotations

import numpy as np
import SimpleITK as sitk

from .errors import SegmentationError
from .region import label_on_grid


def as_mask_array(mask):
    """Boolean (z, y, x) array of a SimpleITK mask or array (non-zero = inside)."""
    if isinstance(mask, sitk.Image):
        return sitk.GetArrayViewFromImage(mask) != 0
    return np.asarray(mask) != 0


def dice(a, b):
    """Dice coefficient 2|A & B| / (|A| + |B|) of two masks on the same grid (1.0 if both empty)."""
    a, b = as_mask_array(a), as_mask_array(b)
    if a.shape != b.shape:
        raise SegmentationError(f"masks differ in shape: {a.shape} vs {b.shape}")
    total = int(a.sum()) + int(b.sum())
    if total == 0:
        return 1.0
    return 2.0 * int(np.logical_and(a, b).sum()) / total


def _per_slice(arr):
    return arr.reshape(arr.shape[0], -1).sum(axis=1).astype(np.int64)


def area_per_slice(mask_img):
    """Mask area in every axial slice (the image's 3rd axis), in pixels and mm^2.

    The paper compares the masks slice by slice in pixels; mm^2 makes slices of
    differently resampled volumes comparable.  Returns a DataFrame ``slice_index``,
    ``z_mm`` (patient z of the slice's first voxel), ``area_px``, ``area_mm2``.
    """
    import pandas as pd

    arr = as_mask_array(mask_img)
    dx, dy = mask_img.GetSpacing()[:2]
    px = _per_slice(arr)
    z = [mask_img.TransformIndexToPhysicalPoint([0, 0, int(k)])[2] for k in range(arr.shape[0])]
    return pd.DataFrame({
        "slice_index": np.arange(arr.shape[0], dtype=np.int64),
        "z_mm": np.asarray(z, dtype=np.float64),
        "area_px": px,
        "area_mm2": px * float(dx) * float(dy),
    })


def compare_masks(binary, multilevel):
    """Dice and per-slice areas of the binary vs the multilevel mask (paper, Results).

    Returns ``dice``, ``voxels_binary``, ``voxels_multilevel`` and ``areas`` (per slice:
    ``area_px_binary``, ``area_px_multilevel``, ``area_mm2_*``, ``area_px_diff``, ``dice``).
    """
    if binary.GetSize() != multilevel.GetSize():
        raise SegmentationError(f"masks differ in size: {binary.GetSize()} vs {multilevel.GetSize()}")
    a, b = area_per_slice(binary), area_per_slice(multilevel)
    ba, ma = as_mask_array(binary), as_mask_array(multilevel)
    inter = _per_slice(ba & ma)
    denom = a["area_px"].to_numpy() + b["area_px"].to_numpy()
    areas = a[["slice_index", "z_mm"]].copy()
    areas["area_px_binary"] = a["area_px"]
    areas["area_px_multilevel"] = b["area_px"]
    areas["area_mm2_binary"] = a["area_mm2"]
    areas["area_mm2_multilevel"] = b["area_mm2"]
    areas["area_px_diff"] = b["area_px"] - a["area_px"]
    areas["dice"] = np.where(denom > 0, 2 * inter / np.maximum(denom, 1), np.nan)
    return {
        "dice": dice(binary, multilevel),
        "voxels_binary": int(a["area_px"].sum()),
        "voxels_multilevel": int(b["area_px"].sum()),
        "areas": areas,
    }


def segmentation_table(binary, multilevel, mask):
    """Per axial slice: areas (px, mm^2) of the three masks and binary-vs-multilevel Dice; last row 'total'."""
    import pandas as pd

    cmp_ = compare_masks(binary, multilevel)
    areas = cmp_["areas"]
    iso = area_per_slice(mask)
    table = pd.DataFrame({
        "slice": areas["slice_index"].astype(str), "z_mm": areas["z_mm"],
        "binary_px": areas["area_px_binary"], "binary_mm2": areas["area_mm2_binary"],
        "multilevel_px": areas["area_px_multilevel"], "multilevel_mm2": areas["area_mm2_multilevel"],
        "mask_px": iso["area_px"], "mask_mm2": iso["area_mm2"],
        "dice_binary_vs_multilevel": areas["dice"],
    })
    total = {c: table[c].sum() for c in table.columns if c.endswith(("_px", "_mm2"))}
    total |= {"slice": "total", "z_mm": np.nan, "dice_binary_vs_multilevel": cmp_["dice"]}
    return pd.concat([table, pd.DataFrame([total])], ignore_index=True)


def table_totals(table):
    """``{binary_px_total: ..., mask_mm2_total: ...}``: the 'total' row of :func:`segmentation_table`."""
    totals = table.iloc[-1]
    return {f"{c}_total": float(totals[c]) for c in table.columns if c.endswith(("_px", "_mm2"))}


def dice_against_label(mask_img, label_map_img, label):
    """Dice of our mask against one reference label, on our mask's grid (label: nearest neighbour)."""
    lab = label_on_grid(label_map_img, mask_img)
    return dice(mask_img, lab == label)
