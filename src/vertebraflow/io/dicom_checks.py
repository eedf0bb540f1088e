"""Every number a DICOM header gives is checked before it is used.

HU thresholds and millimetre meshes trust the header's numbers, so a value that is not
finite, zero where it divides or scales, or geometrically impossible is refused here,
naming the file, the tag and the value -- instead of surfacing later as a NaN origin,
an empty mask, or an unrelated message in another stage:

- RescaleSlope finite and positive (a slope of 0 turns a slice into one HU value; CT
  stores HU increasing with the stored value, so a negative slope is refused too),
  RescaleIntercept finite, and the stored range (BitsStored) mapped within
  :data:`HU_LIMIT`;
- PixelSpacing two finite values within :data:`PIXEL_SPACING_MM`;
- ImagePositionPatient three finite values within :data:`POSITION_LIMIT_MM` of the
  scanner's origin;
- ImageOrientationPatient six finite values forming two orthogonal unit vectors;
- the decoded size (Rows x Columns x frames x bytes per pixel) against a per-file and
  a per-series limit, before any pixel data is decoded or inflated.

The series limit defaults to what the ingest job's declared memory holds
(:func:`series_limit_mb`); the workflow declares that memory from the size of the
series' files (:func:`ingest_memory_mb`), so it grows with the series while a small
file that declares a huge image (a "header bomb") still meets a small limit.
"""
from __future__ import annotations

import math

import numpy as np

from vertebraflow.io.dicom_header import DicomError, declared_pixel_bytes, mb

PIXEL_SPACING_MM = (1e-3, 100.0)   # micro-CT to the coarsest scout; outside: a broken header
POSITION_LIMIT_MM = 1e5            # 100 m from the scanner's origin
HU_LIMIT = 1e6                     # |HU| of the stored range (CT: -1024 .. ~30000 with extended scale)
UNIT_ATOL = 1e-3                   # direction cosines: |r| = |c| = 1 and r.c = 0 within this

# Ingest memory: a base plus ~3.2 x the HU volume (the volume, SimpleITK's copy and the
# NIfTI written and read back), with margins on both (docs/tuning.md, "Ingest").
INGEST_BASE_MB, INGEST_PER_VOLUME_MB = 300.0, 3.3
INGEST_MIN_MEMORY_MB = 2000
# Lossless JPEG 2000 / JPEG-LS CT slices are ~3x smaller than their pixels (docs/tuning.md):
# the decoded volume of a series is taken as up to 3.5 x its files.
MAX_COMPRESSION = 3.5


def ingest_memory_mb(files_mb):
    """Memory (MB) the ingest job declares for a series whose files take ``files_mb``."""
    volume = MAX_COMPRESSION * float(files_mb)
    return int(max(INGEST_MIN_MEMORY_MB, math.ceil(INGEST_BASE_MB + INGEST_PER_VOLUME_MB * volume)))


def series_limit_mb(memory_mb):
    """Largest HU volume (MB) that a job with ``memory_mb`` of memory can ingest."""
    return max(0.0, (float(memory_mb) - INGEST_BASE_MB) / INGEST_PER_VOLUME_MB)


#: What a job with the ingest rule's least memory holds: the series limit for config
#: ``ingest.max_series_mb: null`` when the job's memory is not known (derived, not a configured value).
DEFAULT_MAX_SERIES_MB = series_limit_mb(INGEST_MIN_MEMORY_MB)


def check_slice_size(path, ds, max_slice_mb):
    """Refuse one file whose declared decoded pixels exceed ``max_slice_mb``; returns its bytes."""
    nbytes = declared_pixel_bytes(path, ds)
    if mb(nbytes) > max_slice_mb:
        frames = int(ds.get("NumberOfFrames", 1) or 1)
        raise DicomError(
            f"{path}: Rows x Columns x frames x bits = {int(ds.Rows)} x {int(ds.Columns)} x {frames} x "
            f"{int(ds.get('BitsAllocated', 16) or 16)} declares {mb(nbytes):.1f} MB of pixels, more than the "
            f"per-file limit of {max_slice_mb:g} MB (ingest.max_slice_mb); refused before decoding")
    return nbytes


def check_series_size(folder, n_slices, rows, cols, voxels, bytes_per_voxel, max_series_mb):
    """Refuse a series whose HU volume (``voxels`` held at once, repairs included) exceeds the limit."""
    nbytes = voxels * bytes_per_voxel
    if mb(nbytes) > max_series_mb:
        repaired = " with its repairs (tilt correction, resampling)" if voxels > n_slices * rows * cols else ""
        raise DicomError(
            f"{folder}: {n_slices} slices of {cols}x{rows}{repaired} make {mb(nbytes):.1f} MB of HU volume "
            f"({bytes_per_voxel} bytes per voxel), more than the {max_series_mb:.0f} MB this job may hold "
            "(ingest.max_series_mb, by default what the ingest rule's mem_mb holds); refused before decoding. "
            "Raise the rule's memory (--set-resources ingest:mem_mb=N) or ingest.max_series_mb")
    return nbytes


def required(path, ds, name):
    value = ds.get(name)
    if value is None or value == "":
        raise DicomError(f"{path}: required attribute {name} is missing or empty")
    return value


def floats(path, ds, name, n):
    """``n`` finite floats from a multi-valued tag, or a DicomError naming file, tag and value."""
    value = required(path, ds, name)
    items = [value] if isinstance(value, (str, bytes, int, float)) else list(value)
    try:
        arr = np.array([float(v) for v in items], dtype=float)
    except (TypeError, ValueError) as exc:
        raise DicomError(f"{path}: {name} {value!r} is not numeric") from exc
    if arr.size != n:
        raise DicomError(f"{path}: {name} has {arr.size} values {arr.tolist()}, expected {n}")
    if not np.all(np.isfinite(arr)):
        raise DicomError(f"{path}: {name} {_show(arr)} is not finite, expected "
                         + ("a finite number" if n == 1 else f"{n} finite numbers"))
    return arr


def rescale(path, ds):
    """(slope, intercept): slope finite and > 0, intercept finite, the stored range within +-HU_LIMIT."""
    slope = floats(path, ds, "RescaleSlope", 1)[0]
    intercept = floats(path, ds, "RescaleIntercept", 1)[0]
    if slope <= 0:
        raise DicomError(f"{path}: RescaleSlope {slope:g}, expected a finite positive number (HU = stored x slope "
                         "+ intercept; 0 would make the whole slice one value)")
    bits = int(ds.get("BitsStored", 16) or 16)
    signed = int(ds.get("PixelRepresentation", 0) or 0) == 1
    stored = (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1) if signed else (0, 2 ** bits - 1)
    hu = [slope * v + intercept for v in stored]
    if max(abs(v) for v in hu) > HU_LIMIT:
        raise DicomError(f"{path}: RescaleSlope {slope:g} and RescaleIntercept {intercept:g} map the stored range "
                         f"[{stored[0]}, {stored[1]}] (BitsStored {bits}) to [{hu[0]:g}, {hu[1]:g}] HU; expected "
                         f"HU within +-{HU_LIMIT:g}")
    return float(slope), float(intercept)


def pixel_spacing(path, ds):
    """PixelSpacing [row spacing dy, column spacing dx], finite, within :data:`PIXEL_SPACING_MM`."""
    spacing = floats(path, ds, "PixelSpacing", 2)
    low, high = PIXEL_SPACING_MM
    if np.any(spacing < low) or np.any(spacing > high):
        raise DicomError(f"{path}: PixelSpacing {_show(spacing)} mm, expected two finite values between {low:g} "
                         f"and {high:g} mm")
    return spacing


def position(path, ds):
    """ImagePositionPatient, three finite values within :data:`POSITION_LIMIT_MM`."""
    ipp = floats(path, ds, "ImagePositionPatient", 3)
    if np.any(np.abs(ipp) > POSITION_LIMIT_MM):
        raise DicomError(f"{path}: ImagePositionPatient {_show(ipp)} mm, expected coordinates within "
                         f"+-{POSITION_LIMIT_MM:g} mm")
    return ipp


def orientation(path, ds):
    """ImageOrientationPatient: six finite values, two orthogonal unit vectors."""
    iop = floats(path, ds, "ImageOrientationPatient", 6)
    row, col = iop[:3], iop[3:]
    if not (abs(np.linalg.norm(row) - 1) < UNIT_ATOL and abs(np.linalg.norm(col) - 1) < UNIT_ATOL
            and abs(row @ col) < UNIT_ATOL):
        raise DicomError(f"{path}: ImageOrientationPatient {_show(iop)} is not two orthogonal unit vectors "
                         f"(|row| {np.linalg.norm(row):.6f}, |column| {np.linalg.norm(col):.6f}, "
                         f"row.column {row @ col:.6f})")
    return iop


def _show(arr):
    return "[" + ", ".join(f"{v:g}" for v in np.asarray(arr, dtype=float)) + "]"
