"""Segmentation: Otsu thresholds (binary and the paper's multilevel), the working grid,
isolation of one vertebra (label, crop box or whole scan), overlap measures, quality flags.
"""
from .errors import SegmentationError
from .metrics import area_per_slice, compare_masks, dice, dice_against_label, segmentation_table, table_totals
from .region import crop_to_box, crop_to_label, label_box_mm, label_on_grid, resample, working_grid
from .thresholds import multilevel_otsu_thresholds, otsu_thresholds_from_histogram, threshold_masks
from .vertebra import SegmentedVertebra, mode_of, segment_vertebra

__all__ = [
    "SegmentationError", "area_per_slice", "compare_masks", "dice", "dice_against_label", "segmentation_table",
    "table_totals",
    "crop_to_box", "crop_to_label", "label_box_mm", "label_on_grid", "resample", "working_grid",
    "multilevel_otsu_thresholds", "otsu_thresholds_from_histogram", "threshold_masks",
    "SegmentedVertebra", "mode_of", "segment_vertebra",
]
