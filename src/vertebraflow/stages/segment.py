"""The segment stages (rule group segment): the vertebra's region, then its masks and their tables."""
from __future__ import annotations

import logging
import time

import SimpleITK as sitk

from vertebraflow import io
from vertebraflow.segmentation import SegmentationError, region, segment_vertebra, segmentation_table, table_totals
from vertebraflow.segmentation.reference import shape_prior_for
from vertebraflow.stages.ingest import read_options

log = logging.getLogger("vertebraflow")


def make_roi(volume_path, roi_path, *, margin_mm, label_map=None, label=None, crop_mm=None):
    """Crop the HU volume to one vertebra's region: label box + ``margin_mm`` (config ``roi.margin_mm``),
    the sheet's box, or the whole scan."""
    image = io.read_image(volume_path)
    if label_map is not None:
        roi = region.crop_to_label(image, io.read_image(label_map), int(label), margin_mm)
    elif crop_mm is not None:
        roi = region.crop_to_box(image, crop_mm)
    else:
        roi = image
    io.write_image(roi, roi_path)
    log.info("roi %s voxels at %s mm", roi.GetSize(), roi.GetSpacing())


def segment(roi_path, binary_path, multilevel_path, mask_path, table_path, summary_path, level, *, resample_mm,
            levels, bone_classes, label_dilation_mm, strict, label_map=None, label=None, crop_mm=None, seed_mm=None,
            volume_path=None, prior=None, ingest=None, threads=1):
    """ROI -> binary and multilevel Otsu masks, the isolated vertebra, per-slice areas, summary with quality flags.

    The keyword values are config ``resample_mm`` and ``segmentation.*``. ``strict`` refuses
    a vertebra with quality flags instead of warning; either way the flags are in the summary
    and the job log. ``prior`` (config ``segmentation.prior``, crop-box and whole-scan rows)
    names the reference whose vertebra is registered onto the region; ``volume_path`` (the
    row's HU volume) tells whether the row is the reference scan itself (:func:`_shape_prior`);
    ``ingest`` (config ``ingest``, given with ``prior``) is how a DICOM reference CT is read.
    """
    sitk.ProcessObject.SetGlobalDefaultNumberOfThreads(max(1, int(threads)))
    shape, prior_info = _shape_prior(level, volume_path, prior, ingest) if prior else (None, None)
    result = segment_vertebra(
        io.read_image(roi_path), label_map=io.read_image(label_map) if label_map is not None else None,
        label=label, box_mm=crop_mm, seed_mm=seed_mm, spacing_mm=resample_mm, levels=levels,
        bone_classes=bone_classes, label_dilation_mm=label_dilation_mm, prior=shape)
    summary = {"level": level, **result.summary}
    if prior_info is not None:
        summary["prior"] = {"used": shape is not None, **prior_info, **summary.get("prior", {})}
    for flag in result.flags:
        log.warning("quality: %s %s", level, flag)
    if strict and result.flags:
        raise SegmentationError(f"{level}: segmentation.strict is true and the vertebra is flagged: "
                                + "; ".join(result.flags))
    table = segmentation_table(result.binary, result.multilevel, result.mask)
    summary |= table_totals(table)
    io.write_image(result.binary, binary_path)
    io.write_image(result.multilevel, multilevel_path)
    io.write_image(result.mask, mask_path)
    io.write_tsv(table, table_path)
    io.write_json(summary, summary_path)
    log.info("segmentation %s", {k: v for k, v in summary.items() if not isinstance(v, (list, dict))})


def _shape_prior(level, volume_path, prior, ingest):
    """(ShapePrior or None, what was chosen and why) for a crop-box or whole-scan row.

    ``prior["use"]`` ``always`` refuses a row without a reference level (a name that is no
    anatomical level, or none near it); ``auto`` then segments from the HU alone and says why.
    """
    t0 = time.perf_counter()
    shape, info = shape_prior_for(level, io.read_image(volume_path), prior["ct"], prior["label_map"],
                                  prior["labels"], max_apart=prior["max_levels_apart"],
                                  series_options=read_options(**ingest))
    if shape is None and prior["use"] == "always":
        raise SegmentationError(f"{level}: segmentation.prior.use is 'always' but {info['reason']}")
    info["reference_seconds"] = time.perf_counter() - t0
    if shape is None:
        log.warning("shape prior: %s segmented from its HU alone: %s", level, info["reason"])
    else:
        log.info("shape prior: %s from reference level %s (label %d) of %s", level, info["reference_level"],
                 info["reference_label"], info["reference_ct"])
    return shape, info
