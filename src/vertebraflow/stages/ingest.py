"""The ingest stage (rule group ingest): one DICOM series -> HU volume and its geometry."""
from __future__ import annotations

import logging
import time

from vertebraflow import io
from vertebraflow.io import dicom_checks
from vertebraflow.io.dicom import read_series

log = logging.getLogger("vertebraflow")


def ingest(folder, volume_path, geometry_path, *, resample_uneven_slices, correct_gantry_tilt, keep_series_description,
           max_slice_mb, max_series_mb, series_uid=None, threads=1, memory_mb=None):
    """DICOM series -> ``volume.nii.gz`` (HU) + ``geometry.json`` (no patient identifiers).

    The keyword values are config ``ingest.*``: ``resample_uneven_slices`` /
    ``correct_gantry_tilt`` repair a stack with uneven gaps / a gantry tilt instead of
    refusing it (see ``vertebraflow.io.dicom``); ``threads`` processes decode compressed
    slices. ``max_series_mb`` (None) bounds the HU volume by what ``memory_mb`` (the job's
    declared memory) holds.
    """
    t0 = time.perf_counter()
    image, geometry = read_series(folder, series_uid=series_uid, workers=int(threads), **read_options(
        resample_uneven_slices=resample_uneven_slices, correct_gantry_tilt=correct_gantry_tilt,
        keep_series_description=keep_series_description, max_slice_mb=max_slice_mb, max_series_mb=max_series_mb,
        memory_mb=memory_mb))
    geometry["seconds"] = time.perf_counter() - t0
    try:
        with io.all_or_none(volume_path, geometry_path):
            io.write_image(image, volume_path)
            io.write_json(geometry, geometry_path)
    except OSError as exc:
        raise OSError(exc.errno, f"ingest: {exc.strerror}") from exc
    log.info("ingested %d slices %s from %s", geometry["slice_count"], geometry["size"], folder)


def read_options(*, resample_uneven_slices, correct_gantry_tilt, keep_series_description, max_slice_mb,
                 max_series_mb, memory_mb=None):
    """:func:`~vertebraflow.io.dicom.read_series`' keywords from config ``ingest.*``, so every DICOM series
    the workflow reads (a row's scan, the shape prior's reference) is read alike. ``max_series_mb`` None is
    what ``memory_mb`` (a job's declared memory) holds, or the ingest rule's least memory when unknown."""
    if max_series_mb is None:
        max_series_mb = dicom_checks.series_limit_mb(memory_mb) if memory_mb else dicom_checks.DEFAULT_MAX_SERIES_MB
    return {"resample_uneven": bool(resample_uneven_slices), "correct_tilt": bool(correct_gantry_tilt),
            "max_slice_mb": float(max_slice_mb), "max_series_mb": float(max_series_mb),
            "keep_description": bool(keep_series_description)}
