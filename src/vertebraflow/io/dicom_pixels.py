"""Decode a checked CT series' pixels into one HU volume (bounded memory, optional worker processes).

The headers were checked first (``vertebraflow.io.dicom_header``, ``vertebraflow.io.dicom_checks``):
a slice is inflated or decoded only up to the size its header declared.
"""
from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import numpy as np
from pydicom.uid import UID

from vertebraflow.io import dicom_checks as checks
from vertebraflow.io.dicom_header import HEADER_MAX_BYTES, DicomError, check_codestream_size, read_dataset_bounded


def _decode(job):
    """Stored pixel values of one slice; a DicomError naming the file if it cannot be decoded.

    ``job`` is ``(path, max_bytes)``: a deflated dataset is inflated to at most what its
    header declared; a compressed frame is decoded only if its codestream's size is the header's.
    """
    path, max_bytes = job
    try:
        ds = read_dataset_bounded(path, max_bytes)
        if "PixelData" not in ds:
            raise ValueError("no Pixel Data element")
        check_codestream_size(path, ds)
        return ds.pixel_array
    except DicomError:
        raise
    except Exception as exc:
        raise DicomError(f"{path}: cannot decode pixel data ({type(exc).__name__}: {exc})") from None


def _decoded_slices(files, workers):
    """Yield each file's stored pixels in order, decoded by ``workers`` processes if worth it.

    Only compressed series go to the pool: JPEG 2000 decoding is slow (docs/tuning.md)
    and Pillow's decoder holds the GIL, whereas an uncompressed slice is a copy.
    """
    paths = [(path, checks.declared_pixel_bytes(path, ds) + HEADER_MAX_BYTES) for path, ds in files]
    compressed = any(UID(str(ds.file_meta.get("TransferSyntaxUID", ""))).is_compressed for _, ds in files)
    if workers <= 1 or len(paths) < 8 or not compressed:
        yield from map(_decode, paths)
        return
    with ProcessPoolExecutor(int(workers), mp_context=multiprocessing.get_context("fork")) as pool:
        yield from pool.map(_decode, paths, chunksize=max(1, len(paths) // (4 * int(workers))))


def read_pixels(files, rows, cols, slopes, intercepts, workers=1):
    """Decode every slice and apply its own rescale; int16 when exact, else float32.

    Why preallocated int16: decoding into an int32 buffer and converting at the end
    held three times the int16 volume at once (docs/tuning.md, "Ingest").
    Each slice is rescaled exactly (int64, one slice at a time) and stored as int16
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
            hu = stored.astype(np.int64) * int(slopes[z]) + int(intercepts[z])
            if volume.dtype == np.int16 and not (small.min <= hu.min() and hu.max() <= small.max):
                volume = volume.astype(np.float32)
            volume[z] = hu
        else:
            volume[z] = stored * slopes[z] + intercepts[z]
    return volume
