"""Read one CT DICOM series into a HU volume with exact patient geometry.

Everything downstream (thresholds in HU, meshes in mm) trusts this stage, so it
refuses anything it cannot represent exactly -- mixed series, missing or uneven
slices, gantry tilt, multi-frame objects, non-CT objects, numbers that are not
finite or impossible (``vertebraflow.io.dicom_checks``), files that declare more
pixels than the job may hold (``vertebraflow.io.dicom_header``: checked before any
pixel data or deflated dataset is inflated) -- instead of guessing.
Geometry is taken from Image Position/Orientation (Patient) only, in LPS
millimetres, the frame SimpleITK uses; slice order comes from the positions,
never from file names or InstanceNumber. Patient-identifying attributes are
never copied out (nor logged: messages name files, UIDs and technical fields
only). Free-text SeriesDescription is left out too (DICOM's de-identification
profile removes it) unless ``keep_description=True`` (``ingest.keep_series_description``).

Skipped with a warning (never part of a volume): non-DICOM files, DICOMDIR,
objects without pixels and localiser / scout images (ImageType contains
LOCALIZER). An image of another orientation that is *not* flagged as a
localiser is refused, since it cannot be told apart from a broken series.

All geometry problems of a stack are reported together, most basic first
(``vertebraflow.io.dicom_stack``): slices at the same position, gantry tilt, uneven
gaps. Two of them can be repaired on request:

- gantry tilt with ``correct_tilt=True`` (``ingest.correct_gantry_tilt``): each
  slice shifted in-plane by its drift, as dcm2niix does; geometry.json records
  ``gantry_tilt_deg``, ``gantry_tilt_corrected`` and ``gantry_tilt_correction``;
- uneven slice gaps (a missing slice, or a stack mixing gaps) with
  ``resample_uneven=True`` (``ingest.resample_uneven_slices``): the stack is
  resampled along the slice normal to a uniform grid from the first to the last
  slice whose step is the *median* gap (rounded so that the first and last slices
  lie on the grid; a single missing slice therefore keeps every original slice
  unchanged and fills the hole). Each new slice is the linear interpolation of its
  two neighbouring original slices (rounded to the nearest HU when the scan is
  integral); geometry.json then lists the original positions
  (``source_slice_positions``) and ``resampled_uneven_slices: true``. The median
  rather than the smallest gap keeps the scan's own resolution and does not
  multiply the volume because of one close pair of slices.
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import NamedTuple

import numpy as np
from pydicom.errors import InvalidDicomError
from pydicom.uid import UID

from vertebraflow.io import dicom_checks as checks
from vertebraflow.io.dicom_header import DicomError, read_header
from vertebraflow.io.dicom_pixels import read_pixels
from vertebraflow.io.dicom_stack import MAX_TILT_DEG, TILT_METHOD, check_stack, correct_tilt as shear_correct, resample_uniform

__all__ = ["DicomError", "read_series", "resample_uniform", "MAX_TILT_DEG"]

logger = logging.getLogger("vertebraflow.io.dicom")

DICOMDIR_SOP_CLASS = "1.2.840.10008.1.3.10"  # Media Storage Directory Storage
CT_IMAGE_SOP_CLASS = "1.2.840.10008.5.1.4.1.1.2"  # CT Image Storage (one slice per file)
PLANE_ATOL = 1e-4                             # pixel spacing (mm) / direction cosines
#: The ingest stage's columns of the cohort table ``mesh_comparison.tsv``: (column, key of ``geometry.json``).
TABLE_FIELDS = (("slices", "slice_count"),)


def read_series(folder, series_uid=None, *, resample_uneven, correct_tilt, max_slice_mb, max_series_mb,
                keep_description, workers=1):
    """Read one CT series from ``folder`` as a HU volume with patient geometry.

    Parameters
    ----------
    folder : path
        Directory holding the slices (file names and order are irrelevant;
        non-DICOM files, DICOMDIR and objects without pixels are skipped).
    series_uid : str, optional
        SeriesInstanceUID to read when the folder holds several series.
    resample_uneven : bool
        Resample a stack with uneven gaps (e.g. a missing slice) onto a uniform
        grid along the slice normal instead of refusing it (module docstring; config
        ``ingest.resample_uneven_slices``).
    correct_tilt : bool
        Resample a gantry-tilted (sheared) stack onto an orthogonal grid instead of
        refusing it (``vertebraflow.io.dicom_stack.correct_tilt``; config ``ingest.correct_gantry_tilt``).
    max_slice_mb, max_series_mb : float
        Limits on one file's declared decoded pixels and on the series' HU volume
        (MB), checked before anything is decoded (``vertebraflow.io.dicom_checks``; config
        ``ingest.max_slice_mb`` and ``ingest.max_series_mb``, the latter resolved to a number
        by the ingest stage).
    keep_description : bool
        Copy the free-text SeriesDescription into the geometry (off: de-identification;
        config ``ingest.keep_series_description``).
    workers : int
        Processes decoding compressed slices (JPEG 2000 decoding holds the GIL, so
        threads would not help); 1 decodes in this process.

    Returns
    -------
    image : SimpleITK.Image
        HU values (int16 when the rescale is integral and fits, else float32),
        spacing (dx, dy, slice gap), origin = first slice's position and
        direction = [row cosines, column cosines, slice normal] as columns.
    geometry : dict
        JSON-serialisable description of the grid and series (no patient data).

    Raises
    ------
    DicomError
        For every series that would need guessing (see module docstring).
    """
    import SimpleITK as sitk   # lazy (0.14 s): the cohort tables import this module for its columns

    folder = Path(folder)
    headers = _scan(folder, max_slice_mb)
    uid, files = _select_series(folder, headers, series_uid, keep_description)
    plane, stack, slopes, intercepts = _checked_stack(folder, files, resample_uneven, correct_tilt, max_series_mb)
    volume = read_pixels(stack.files, plane.rows, plane.cols, slopes, intercepts, workers=workers)
    volume, origin, tilt = _tilt_corrected(folder, volume, stack, plane)
    source_proj = proj = stack.proj
    if stack.uneven:
        volume, proj = resample_uniform(volume, proj)
        logger.warning("%s: resampled %d unevenly spaced slices onto %d slices %.4f mm apart along the slice "
                       "normal (linear interpolation; ingest.resample_uneven_slices is true)",
                       folder, len(source_proj), len(proj), (proj[-1] - proj[0]) / (len(proj) - 1))
    gap = float((proj[-1] - proj[0]) / (len(proj) - 1))

    image = sitk.GetImageFromArray(volume)
    image.SetSpacing((plane.dx, plane.dy, gap))
    image.SetOrigin(tuple(float(v) for v in origin))
    direction = np.column_stack([plane.row_cos, plane.col_cos, plane.normal])
    image.SetDirection(tuple(float(v) for v in direction.ravel()))
    geometry = _geometry(uid, stack.files, plane, volume, origin, direction, gap, proj, stack, slopes, intercepts,
                         keep_description)
    if tilt is not None:
        geometry["gantry_tilt_correction"] = tilt
    if stack.uneven:
        geometry["source_slice_count"] = len(source_proj)
        geometry["source_slice_positions"] = [float(v) for v in source_proj]
    return image, geometry


class _Plane(NamedTuple):
    """The slice plane every file of the series shares."""
    rows: int
    cols: int
    dy: float
    dx: float
    row_cos: np.ndarray
    col_cos: np.ndarray
    normal: np.ndarray


def _checked_stack(folder, files, resample_uneven, correct_tilt, max_series_mb):
    """``(plane, stack, slopes, intercepts)`` of one series' headers, every number and the
    stack's geometry checked, and its HU volume within ``max_series_mb``, before any pixel
    is decoded (``stack.files`` in slice order; the rescale per file of that order)."""
    for path, ds in files:
        _check_single_ct_frame(path, ds)
    rows, cols, (dy, dx), iop = _common_plane(files)
    row_cos, col_cos = iop[:3], iop[3:]
    plane = _Plane(rows, cols, dy, dx, row_cos, col_cos, np.cross(row_cos, col_cos))
    rescale = {path: checks.rescale(path, ds) for path, ds in files}
    positions = [checks.position(path, ds) for path, ds in files]
    stack = check_stack(folder, files, positions, plane.normal, row_cos, col_cos, (dy, dx),
                        resample_uneven=resample_uneven, correct_tilt=correct_tilt)
    for message in stack.warnings:
        logger.warning("%s: %s", folder, message)
    slopes = [rescale[p][0] for p, _ in stack.files]
    intercepts = [rescale[p][1] for p, _ in stack.files]
    integral = all(float(v).is_integer() for v in slopes + intercepts)
    checks.check_series_size(folder, len(stack.files), rows, cols, _peak_voxels(stack, rows, cols),
                             2 if integral else 4, max_series_mb)
    return plane, stack, slopes, intercepts


def _tilt_corrected(folder, volume, stack, plane):
    """``(volume, origin, tilt)``: a tilted stack's slices shifted onto an orthogonal grid and
    the record of it (None, and the volume as it is, for an untilted stack)."""
    origin = stack.ipp[0].copy()
    if stack.drift_px is None:
        return volume, origin, None
    n = len(stack.files)
    tilt = {"method": TILT_METHOD, "tilt_deg": stack.tilt_deg, "source_size": [plane.cols, plane.rows, n],
            "source_origin": [float(v) for v in origin],
            "max_shift_mm": float(np.linalg.norm(stack.drift_px * [plane.dy, plane.dx], axis=1).max())}
    volume, (row0, col0) = shear_correct(volume, stack.drift_px)
    origin = origin + col0 * plane.dx * plane.row_cos + row0 * plane.dy * plane.col_cos
    tilt["fill_hu"] = float(volume.min())
    logger.warning("%s: gantry tilt %.2f deg corrected: %d slices shifted in-plane by up to %.2f mm onto an "
                   "orthogonal %dx%d grid (ingest.correct_gantry_tilt is true)", folder, stack.tilt_deg,
                   n, tilt["max_shift_mm"], volume.shape[2], volume.shape[1])
    return volume, origin, tilt


def _geometry(uid, files, plane, volume, origin, direction, gap, proj, stack, slopes, intercepts, keep_description):
    """``geometry.json``: the grid and technical fields of the series, no patient data."""
    first = files[0][1]
    syntaxes = sorted({str(ds.file_meta.get("TransferSyntaxUID", "")) for _, ds in files})
    geometry = {
        "pixel_spacing": [plane.dx, plane.dy],
        "slice_gap": gap,
        "spacing": [plane.dx, plane.dy, gap],
        "origin": [float(v) for v in origin],
        "direction": [float(v) for v in direction.ravel()],
        "size": [int(volume.shape[2]), int(volume.shape[1]), len(proj)],
        "slice_count": len(proj),
        "slice_positions": [float(v) for v in proj],
        "resampled_uneven_slices": bool(stack.uneven),
        "gantry_tilt_deg": float(stack.tilt_deg),
        "gantry_tilt_corrected": stack.drift_px is not None,
        "series_instance_uid": uid,
        "transfer_syntax_uid": ",".join(syntaxes),
        "modality": "CT",
        "manufacturer": str(first.get("Manufacturer", "") or ""),
        "rescale_slope": _uniform(slopes),
        "rescale_intercept": _uniform(intercepts),
        "bits_stored": int(first.get("BitsStored", 0) or 0),
        "dtype": str(volume.dtype),
        "frame": "LPS",
        "units": "mm",
    }
    if keep_description:
        geometry["series_description"] = str(first.get("SeriesDescription", "") or "")
    return geometry


def _peak_voxels(stack, rows, cols):
    """Voxels held at once by the decoded volume and the repairs' results (for the size check)."""
    n = len(stack.files)
    source = current = total = n * rows * cols
    if stack.drift_px is not None:
        span = np.maximum(stack.drift_px.max(axis=0), 0) - np.minimum(stack.drift_px.min(axis=0), 0)
        current = n * (rows + int(np.ceil(span[0])) + 1) * (cols + int(np.ceil(span[1])) + 1)
        total = source + current
    if stack.uneven:
        steps = round(float(stack.proj[-1] - stack.proj[0]) / float(np.median(np.diff(stack.proj)))) + 1
        total = max(total, current + current // n * steps)
    return total


# --- helpers -----------------------------------------------------------------


def _scan(folder, max_slice_mb):
    """Headers (no pixels) of every DICOM image object directly in ``folder``, each within the size limit."""
    if not folder.is_dir():
        raise DicomError(f"{folder}: DICOM folder does not exist (expected a directory of CT slices)")
    entries = sorted(p for p in folder.iterdir() if p.is_file())
    if not entries:
        raise DicomError(f"{folder}: folder is empty (expected CT DICOM slices)")
    headers = []
    for path in entries:
        try:
            ds = read_header(path)
        except DicomError:
            raise
        except InvalidDicomError:
            logger.warning("%s: skipped, not a DICOM file", path)
            continue
        except Exception as exc:  # truncated / malformed header
            raise DicomError(f"{path}: corrupt DICOM header ({type(exc).__name__}: {exc})") from exc
        if str(ds.file_meta.get("MediaStorageSOPClassUID", "")) == DICOMDIR_SOP_CLASS or "DirectoryRecordSequence" in ds:
            logger.warning("%s: skipped, DICOMDIR (index file, no image)", path)
        elif "Rows" not in ds or "Columns" not in ds:
            sop = UID(str(ds.file_meta.get("MediaStorageSOPClassUID", "") or ds.get("SOPClassUID", "") or ""))
            if not sop or "Image Storage" in sop.name:  # an image cut short before its pixel module
                raise DicomError(f"{path}: corrupt or truncated DICOM ({sop.name or 'no SOP class'} without "
                                 "Rows/Columns); expected a complete image or a non-image object")
            logger.warning("%s: skipped, DICOM object without pixel data (%s)", path, sop.name)
        elif "LOCALIZER" in [str(v).upper() for v in _multi(ds.get("ImageType"))]:
            logger.warning("%s: skipped, localiser / scout image (ImageType %s)", path, "\\".join(_multi(ds.ImageType)))
        else:
            checks.check_slice_size(path, ds, max_slice_mb)
            headers.append((path, ds))
    if not headers:
        raise DicomError(f"{folder}: no DICOM image found among {len(entries)} file(s)")
    return headers


def _select_series(folder, headers, series_uid, keep_description):
    """The files of one SeriesInstanceUID; refuses to pick among several itself."""
    series = {}
    for path, ds in headers:
        series.setdefault(str(ds.get("SeriesInstanceUID", "") or ""), []).append((path, ds))
    if series_uid is None and len(series) > 1:
        raise DicomError(f"{folder}: {len(series)} series found, pass series_uid (the vertebrae sheet's series_uid "
                         "column) to choose one:\n" + _describe(series, keep_description))
    uid = next(iter(series)) if series_uid is None else str(series_uid)
    if uid not in series:
        raise DicomError(f"{folder}: series_uid {uid!r} not found; available:\n" + _describe(series, keep_description))
    if uid == "":
        logger.warning("%s: SeriesInstanceUID is empty; reading the %d slices without one as one series", folder, len(series[uid]))
    return uid, series[uid]


def _describe(series, keep_description):
    """One line per series: technical fields only, the free-text description only if asked for."""
    lines = []
    for uid, files in series.items():
        ds = files[0][1]
        fields = [f"SeriesInstanceUID={uid!r}", f"SeriesNumber={str(ds.get('SeriesNumber', '') or '')!r}",
                  f"Modality={str(ds.get('Modality', '') or '')!r}", f"slices={len(files)}",
                  f"size={ds.get('Columns', '?')}x{ds.get('Rows', '?')}"]
        spacing = ds.get("PixelSpacing")
        if spacing:
            fields.append("PixelSpacing=" + "\\".join(str(v) for v in _multi(spacing)))
        if keep_description:
            fields.append(f"SeriesDescription={str(ds.get('SeriesDescription', '') or '')!r}")
        lines.append("  " + " ".join(fields))
    return "\n".join(lines)


def _multi(value):
    if value is None:
        return []
    return [value] if isinstance(value, (str, bytes)) else list(value)


def _check_single_ct_frame(path, ds):
    modality = str(ds.get("Modality", "") or "")
    if modality != "CT":
        raise DicomError(f"{path}: Modality is {modality!r}, expected 'CT' (HU thresholds need CT)")
    sop = str(ds.get("SOPClassUID", "") or ds.file_meta.get("MediaStorageSOPClassUID", "") or "")
    frames = int(ds.get("NumberOfFrames", 1) or 1)
    if sop and sop != CT_IMAGE_SOP_CLASS and frames == 1:
        raise DicomError(f"{path}: SOP class {sop} ({UID(sop).name}), expected {CT_IMAGE_SOP_CLASS} (CT Image "
                         "Storage); a secondary capture or other object has no trustworthy HU or geometry")
    frames = int(ds.get("NumberOfFrames", 1) or 1)
    if frames > 1:
        raise DicomError(f"{path}: multi-frame object (NumberOfFrames={frames}); expected one slice per file")
    samples = int(ds.get("SamplesPerPixel", 1) or 1)
    if samples != 1:
        raise DicomError(f"{path}: SamplesPerPixel={samples}, expected 1 (greyscale CT)")


def _common_plane(files):
    """Rows, Columns, PixelSpacing [dy, dx] and IOP, which must agree on every slice."""
    p0, ds0 = files[0]
    rows, cols = int(ds0.Rows), int(ds0.Columns)
    spacing = checks.pixel_spacing(p0, ds0)
    iop = checks.orientation(p0, ds0)
    for path, ds in files[1:]:
        if (int(ds.Rows), int(ds.Columns)) != (rows, cols):
            raise DicomError(f"{path}: Rows x Columns {ds.Rows}x{ds.Columns}, expected {rows}x{cols} as in {p0.name}")
        for name, ref, read in (("PixelSpacing", spacing, checks.pixel_spacing),
                                ("ImageOrientationPatient", iop, checks.orientation)):
            value = read(path, ds)
            if not np.allclose(value, ref, rtol=0, atol=PLANE_ATOL):
                raise DicomError(f"{path}: {name} {value.tolist()}, expected {ref.tolist()} as in {p0.name}")
    return rows, cols, (float(spacing[0]), float(spacing[1])), iop


def _uniform(values):
    return values[0] if len(set(values)) == 1 else values
