"""Read one CT DICOM series into a HU volume with exact patient geometry.

Everything downstream (thresholds in HU, meshes in mm) trusts this stage, so it
refuses anything it cannot represent exactly -- mixed series, missing or uneven
slices, gantry tilt, multi-frame objects, non-CT objects -- instead of guessing.
Geometry is taken from Image Position/Orientation (Patient) only, in LPS
millimetres, the frame SimpleITK uses; slice order comes from the positions,
never from file names or InstanceNumber. Patient-identifying attributes are
never copied out (nor logged: messages name files, UIDs and descriptions only).

Skipped with a warning (never part of a volume): non-DICOM files, DICOMDIR,
objects without pixels and localiser / scout images (ImageType contains
LOCALIZER). An image of another orientation that is *not* flagged as a
localiser is refused, since it cannot be told apart from a broken series.

Uneven slice gaps (a missing slice, or a stack mixing gaps) are refused unless
``resample_uneven=True`` (config ``ingest: {resample_uneven_slices: true}``):
the stack is then resampled along the slice normal to a uniform grid from the
first to the last slice whose step is the *median* gap (rounded so that the
first and last slices lie on the grid; a single missing slice therefore keeps
every original slice unchanged and fills the hole). Each new slice is the
linear interpolation of its two neighbouring original slices (rounded to the
nearest HU when the scan is integral); geometry.json then lists the original
positions (``source_slice_positions``) and ``resampled_uneven_slices: true``.
The median rather than the smallest gap keeps the scan's own resolution and
does not multiply the volume because of one close pair of slices.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pydicom
from pydicom.errors import InvalidDicomError
from pydicom.uid import UID

logger = logging.getLogger("vertebraflow.dicom")

DICOMDIR_SOP_CLASS = "1.2.840.10008.1.3.10"  # Media Storage Directory Storage
CT_IMAGE_SOP_CLASS = "1.2.840.10008.5.1.4.1.1.2"  # CT Image Storage (one slice per file)
MAX_TILT_DEG = 0.5                            # stacking direction vs. slice normal
GAP_RTOL, GAP_ATOL_MM = 0.01, 0.01            # allowed deviation of a slice gap
PLANE_ATOL = 1e-4                             # pixel spacing (mm) / direction cosines


class DicomError(ValueError):
    """A series that cannot be turned into a regular HU volume without guessing."""


def read_series(folder, series_uid=None, resample_uneven=False, workers=1):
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
        grid along the slice normal instead of refusing it (module docstring).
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
    import SimpleITK as sitk

    folder = Path(folder)
    headers = _scan(folder)
    uid, files = _select_series(folder, headers, series_uid)
    for path, ds in files:
        _check_single_ct_frame(path, ds)
    rows, cols, (dy, dx), iop = _common_plane(files)
    row_cos, col_cos = iop[:3], iop[3:]
    normal = np.cross(row_cos, col_cos)
    files, ipp, proj, uneven = _order_and_check_stack(folder, files, normal, resample_uneven)

    slopes = [float(_required(p, ds, "RescaleSlope")) for p, ds in files]
    intercepts = [float(_required(p, ds, "RescaleIntercept")) for p, ds in files]
    volume = _read_pixels(files, rows, cols, slopes, intercepts, workers=workers)
    source_proj = proj
    if uneven:
        volume, proj = resample_uniform(volume, proj)
        logger.warning("%s: resampled %d unevenly spaced slices onto %d slices %.4f mm apart along the slice "
                       "normal (linear interpolation; ingest.resample_uneven_slices is true)",
                       folder, len(source_proj), len(proj), (proj[-1] - proj[0]) / (len(proj) - 1))
    gap = float((proj[-1] - proj[0]) / (len(proj) - 1))

    image = sitk.GetImageFromArray(volume)
    image.SetSpacing((dx, dy, gap))
    image.SetOrigin(tuple(float(v) for v in ipp[0]))
    direction = np.column_stack([row_cos, col_cos, normal])
    image.SetDirection(tuple(float(v) for v in direction.ravel()))

    first = files[0][1]
    syntaxes = sorted({str(ds.file_meta.get("TransferSyntaxUID", "")) for _, ds in files})
    geometry = {
        "pixel_spacing": [dx, dy],
        "slice_gap": gap,
        "spacing": [dx, dy, gap],
        "origin": [float(v) for v in ipp[0]],
        "direction": [float(v) for v in direction.ravel()],
        "size": [cols, rows, len(proj)],
        "slice_count": len(proj),
        "slice_positions": [float(v) for v in proj],
        "resampled_uneven_slices": bool(uneven),
        "series_instance_uid": uid,
        "transfer_syntax_uid": ",".join(syntaxes),
        "modality": "CT",
        "manufacturer": str(first.get("Manufacturer", "") or ""),
        "series_description": str(first.get("SeriesDescription", "") or ""),
        "rescale_slope": _uniform(slopes),
        "rescale_intercept": _uniform(intercepts),
        "bits_stored": int(first.get("BitsStored", 0) or 0),
        "dtype": str(volume.dtype),
        "frame": "LPS",
        "units": "mm",
    }
    if uneven:
        geometry["source_slice_count"] = len(source_proj)
        geometry["source_slice_positions"] = [float(v) for v in source_proj]
    return image, geometry


def resample_uniform(volume, positions):
    """Resample slices at increasing ``positions`` (mm) onto a uniform grid.

    The grid runs from the first to the last position with a step close to the
    median gap (``extent / round(extent / median)``, so both ends are on the
    grid). Each grid slice is the linear interpolation of the two original
    slices around it; a grid position within 1 um of an original slice takes
    that slice unchanged. Integer volumes are rounded to the nearest value and
    keep their dtype. Returns ``(new_volume, grid_positions)``.
    """
    positions = np.asarray(positions, dtype=float)
    extent = positions[-1] - positions[0]
    steps = max(1, int(round(extent / float(np.median(np.diff(positions))))))
    grid = positions[0] + extent * np.arange(steps + 1) / steps
    grid[-1] = positions[-1]
    out = np.empty((len(grid),) + volume.shape[1:], dtype=volume.dtype)
    for k, z in enumerate(grid):
        near = int(np.argmin(np.abs(positions - z)))
        if abs(positions[near] - z) < 1e-3:
            out[k] = volume[near]
            continue
        j = min(max(int(np.searchsorted(positions, z, side="right")) - 1, 0), len(positions) - 2)
        t = round(float((z - positions[j]) / (positions[j + 1] - positions[j])), 6)  # 1e-6: no float noise at .5
        value = (1.0 - t) * volume[j].astype(np.float64) + t * volume[j + 1].astype(np.float64)
        out[k] = np.rint(value) if np.issubdtype(volume.dtype, np.integer) else value
    return out, grid


def paper_point_cloud_coordinates(geometry, k, l, slice_index):
    """Patient coordinates (mm, LPS) of voxel indices, the paper's eq. 1-4.

    The paper writes X = ref_x + k * pixelspace_x, Y = ref_y + l * pixelspace_y
    and Z = Z_k (the slice position); for an oblique scan the same mapping is
    ``origin + D @ (spacing * [k, l, slice_index])`` with D the direction
    cosines, which this evaluates. Arguments broadcast against each other and
    may be fractional; the result has shape ``broadcast_shape + (3,)``.
    """
    index = np.stack(np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (k, l, slice_index))), axis=-1)
    d = np.asarray(geometry["direction"], dtype=float).reshape(3, 3)
    scaled = index * np.asarray(geometry["spacing"], dtype=float)
    return np.asarray(geometry["origin"], dtype=float) + scaled @ d.T


# --- helpers -----------------------------------------------------------------


def _scan(folder):
    """Headers (no pixels) of every DICOM image object directly in ``folder``."""
    if not folder.is_dir():
        raise DicomError(f"{folder}: DICOM folder does not exist (expected a directory of CT slices)")
    entries = sorted(p for p in folder.iterdir() if p.is_file())
    if not entries:
        raise DicomError(f"{folder}: folder is empty (expected CT DICOM slices)")
    headers = []
    for path in entries:
        try:
            ds = pydicom.dcmread(path, stop_before_pixels=True)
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
            headers.append((path, ds))
    if not headers:
        raise DicomError(f"{folder}: no DICOM image found among {len(entries)} file(s)")
    return headers


def _select_series(folder, headers, series_uid):
    """The files of one SeriesInstanceUID; refuses to pick among several itself."""
    series = {}
    for path, ds in headers:
        series.setdefault(str(ds.get("SeriesInstanceUID", "") or ""), []).append((path, ds))
    if series_uid is None and len(series) > 1:
        raise DicomError(f"{folder}: {len(series)} series found, pass series_uid (the vertebrae sheet's series_uid "
                         "column) to choose one:\n" + _describe(series))
    uid = next(iter(series)) if series_uid is None else str(series_uid)
    if uid not in series:
        raise DicomError(f"{folder}: series_uid {uid!r} not found; available:\n" + _describe(series))
    if uid == "":
        logger.warning("%s: SeriesInstanceUID is empty; reading the %d slices without one as one series", folder, len(series[uid]))
    return uid, series[uid]


def _describe(series):
    return "\n".join(
        f"  SeriesInstanceUID={uid!r} SeriesDescription={str(files[0][1].get('SeriesDescription', '') or '')!r} slices={len(files)}"
        for uid, files in series.items()
    )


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
    spacing = _floats(p0, ds0, "PixelSpacing", 2)
    iop = _floats(p0, ds0, "ImageOrientationPatient", 6)
    row_cos, col_cos = iop[:3], iop[3:]
    if not (np.isclose(np.linalg.norm(row_cos), 1, atol=1e-3) and np.isclose(np.linalg.norm(col_cos), 1, atol=1e-3)
            and abs(row_cos @ col_cos) < 1e-3):
        raise DicomError(f"{p0}: ImageOrientationPatient {iop.tolist()} is not two orthogonal unit vectors")
    if np.any(spacing <= 0):
        raise DicomError(f"{p0}: PixelSpacing {spacing.tolist()} must be positive")
    for path, ds in files[1:]:
        if (int(ds.Rows), int(ds.Columns)) != (rows, cols):
            raise DicomError(f"{path}: Rows x Columns {ds.Rows}x{ds.Columns}, expected {rows}x{cols} as in {p0.name}")
        for name, ref in (("PixelSpacing", spacing), ("ImageOrientationPatient", iop)):
            value = _floats(path, ds, name, ref.size)
            if not np.allclose(value, ref, rtol=0, atol=PLANE_ATOL):
                raise DicomError(f"{path}: {name} {value.tolist()}, expected {ref.tolist()} as in {p0.name}")
    return rows, cols, (float(spacing[0]), float(spacing[1])), iop


def _order_and_check_stack(folder, files, normal, resample_uneven=False):
    """Sort slices along the normal; refuse duplicates, tilt and (unless resampling) uneven gaps.

    Returns ``files, ipp, proj, uneven`` (``uneven`` only when ``resample_uneven``).
    """
    if len(files) < 2:
        raise DicomError(f"{folder}: series has {len(files)} slice, expected at least 2 for a volume")
    ipp = np.array([_floats(p, ds, "ImagePositionPatient", 3) for p, ds in files])
    proj = ipp @ normal
    order = np.argsort(proj, kind="stable")
    files, ipp, proj = [files[i] for i in order], ipp[order], proj[order]
    gaps = np.diff(proj)
    dup = np.flatnonzero(gaps < GAP_ATOL_MM)
    if dup.size:
        i = dup[0]
        raise DicomError(f"{folder}: two slices at the same position {proj[i]:.4f} mm along the normal "
                         f"({files[i][0].name}, {files[i + 1][0].name}); expected one slice per position")
    nominal = float(np.median(gaps))
    bad = np.flatnonzero(np.abs(gaps - nominal) > max(GAP_RTOL * nominal, GAP_ATOL_MM))
    uneven = bool(bad.size)
    if uneven:
        where = "; ".join(f"{gaps[i]:.4f} mm between {proj[i]:.4f} and {proj[i + 1]:.4f} mm" for i in bad[:8])
        more = f" (and {bad.size - 8} more)" if bad.size > 8 else ""
        if not resample_uneven:
            raise DicomError(f"{folder}: non-uniform slice gaps (missing slice or uneven spacing): {where}{more}; "
                             f"expected {nominal:.4f} mm everywhere (set ingest: {{resample_uneven_slices: true}} "
                             "to resample onto a uniform grid instead)")
        logger.warning("%s: non-uniform slice gaps: %s%s; resampling", folder, where, more)
    # Gantry tilt: positions drift in-plane as they advance along the normal.
    along = proj - proj[0]
    drift = np.linalg.norm(ipp - ipp[0] - along[:, None] * normal, axis=1)
    tilt = np.degrees(np.arctan2(drift[1:], along[1:]))
    if tilt.max() > MAX_TILT_DEG:
        i = int(np.argmax(tilt)) + 1
        raise DicomError(f"{folder}: gantry tilt / sheared stack, {tilt.max():.2f} deg between the slice normal and "
                         f"the stacking direction ({files[0][0].name} -> {files[i][0].name}); expected <= "
                         f"{MAX_TILT_DEG} deg (a sheared grid cannot be represented by origin/spacing/direction)")
    return files, ipp, proj, uneven


def _decode(path):
    """Stored pixel values of one slice; a DicomError naming the file if it cannot be decoded."""
    try:
        ds = pydicom.dcmread(path)
        if "PixelData" not in ds:
            raise ValueError("no Pixel Data element")
        return ds.pixel_array
    except Exception as exc:
        raise DicomError(f"{path}: cannot decode pixel data ({type(exc).__name__}: {exc})") from None


def _decoded_slices(files, workers):
    """Yield each file's stored pixels in order, decoded by ``workers`` processes if worth it.

    Only compressed series go to the pool: JPEG 2000 costs ~30 ms per 512x512 slice and
    Pillow's decoder holds the GIL, whereas an uncompressed slice is a copy.
    """
    paths = [path for path, _ in files]
    compressed = any(UID(str(ds.file_meta.get("TransferSyntaxUID", ""))).is_compressed for _, ds in files)
    if workers <= 1 or len(paths) < 8 or not compressed:
        yield from map(_decode, paths)
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(int(workers), mp_context=multiprocessing.get_context("fork")) as pool:
        yield from pool.map(_decode, paths, chunksize=max(1, len(paths) // (4 * int(workers))))


def _read_pixels(files, rows, cols, slopes, intercepts, workers=1):
    """Decode every slice and apply its own rescale; int16 when exact, else float32.

    Why preallocated int16: a whole-spine series (512x512x600) is 300 MB as int16;
    decoding into an int32 buffer and converting at the end held 900 MB at once.
    Each slice is rescaled exactly (int32, one slice at a time) and stored as int16
    while every value fits; the first slice that does not fit turns the buffer into
    float32 once (what an integral rescale beyond int16 gave before).
    """
    integral = all(float(v).is_integer() for v in slopes + intercepts)
    volume = np.empty((len(files), rows, cols), dtype=np.int16 if integral else np.float32)
    small = np.iinfo(np.int16)
    for z, ((path, _), stored) in enumerate(zip(files, _decoded_slices(files, workers))):
        if stored.shape != (rows, cols):
            raise DicomError(f"{path}: pixel array shape {stored.shape}, expected {(rows, cols)}")
        if integral:
            hu = stored.astype(np.int32) * int(slopes[z]) + int(intercepts[z])
            if volume.dtype == np.int16 and not (small.min <= hu.min() and hu.max() <= small.max):
                volume = volume.astype(np.float32)
            volume[z] = hu
        else:
            volume[z] = stored * slopes[z] + intercepts[z]
    return volume


def _required(path, ds, name):
    value = ds.get(name)
    if value is None or value == "":
        raise DicomError(f"{path}: required attribute {name} is missing or empty")
    return value


def _floats(path, ds, name, n):
    value = _required(path, ds, name)
    try:
        arr = np.array([float(v) for v in value], dtype=float)
    except (TypeError, ValueError) as exc:
        raise DicomError(f"{path}: {name} {value!r} is not numeric") from exc
    if arr.size != n:
        raise DicomError(f"{path}: {name} has {arr.size} values {arr.tolist()}, expected {n}")
    return arr


def _uniform(values):
    return values[0] if len(set(values)) == 1 else values
