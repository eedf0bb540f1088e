"""Reading DICOM files with bounded memory: headers, sizes and codestreams checked before decoding.

A DICOM file states its own size: Rows x Columns x frames x bits. A hostile (or broken)
file can state far more than it holds -- a deflate-compressed dataset (transfer syntax
1.2.840.10008.1.2.1.99) of 3 MB declaring 40000 x 40000 pixels inflates to 3.2 GB --
and pydicom inflates a deflated dataset whole even to read its header
(``dcmread(stop_before_pixels=True)`` cost 6.4 GB peak RSS on that file). So:

- :func:`read_header` never inflates more than :data:`HEADER_MAX_BYTES` of a deflated
  dataset (the header ends where Pixel Data starts; real CT headers are < 1 MB), and
  defers large values of other files (read only if asked for);
- :func:`read_dataset_bounded` inflates a deflated dataset only up to the size its
  header declares (checked against the limits first), refusing a stream that is longer;
- :func:`check_codestream_size` compares the image size a JPEG / JPEG 2000 codestream
  declares with Rows x Columns before the decoder allocates it.

Why hand-written: pydicom has no bounded inflate (``filereader.read_partial`` calls
``zlib.decompress`` on the whole rest of the file); this module feeds pydicom's own
``read_dataset`` from a bounded buffer, so parsing stays pydicom's.
"""
from __future__ import annotations

import struct
import zlib

import pydicom
from pydicom.dataset import FileDataset
from pydicom.filebase import DicomBytesIO
from pydicom.filereader import _read_file_meta_info, read_dataset, read_preamble
from pydicom.uid import DeflatedExplicitVRLittleEndian

HEADER_MAX_BYTES = 16 * 2**20        # inflated bytes read to find a deflated file's header
DEFER_BYTES = 1 * 2**20              # header values larger than this are read only on access
PIXEL_TAGS = {0x7FE00010, 0x7FE00009, 0x7FE00008}  # Pixel Data, Float and Double Float Pixel Data
J2K_SYNTAXES = {"1.2.840.10008.1.2.4.90", "1.2.840.10008.1.2.4.91", "1.2.840.10008.1.2.4.201",
                "1.2.840.10008.1.2.4.202", "1.2.840.10008.1.2.4.203"}
# JPEG start-of-frame markers (baseline, extended, progressive, lossless, JPEG-LS)
SOF_MARKERS = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF, 0xF7}


class DicomError(ValueError):
    """A series that cannot be turned into a regular HU volume without guessing."""


def mb(nbytes):
    return nbytes / 1e6


def read_header(path):
    """Every element before Pixel Data, without inflating or reading the pixels.

    Raises ``InvalidDicomError`` for a non-DICOM file (as ``pydicom.dcmread``) and
    :class:`DicomError` for a deflated header longer than :data:`HEADER_MAX_BYTES`.
    """
    with open(path, "rb") as fp:
        preamble = read_preamble(fp, False)
        meta = _read_file_meta_info(fp)
        if meta.get("TransferSyntaxUID") != DeflatedExplicitVRLittleEndian:
            fp.seek(0)
            return pydicom.dcmread(fp, stop_before_pixels=True, defer_size=DEFER_BYTES)
        data, complete = _inflate(fp, HEADER_MAX_BYTES)
    seen = []

    def at_pixels(tag, vr, length):
        if tag in PIXEL_TAGS:
            seen.append(tag)
            return True
        return False

    ds = _dataset(path, data, preamble, meta, stop_when=at_pixels)
    if not seen and not complete:
        raise DicomError(f"{path}: deflated DICOM header longer than {mb(HEADER_MAX_BYTES):.0f} MB inflated "
                         "(no Pixel Data found in it); expected a header of a few kB")
    return ds


def read_dataset_bounded(path, max_bytes):
    """The whole dataset, pixels included; a deflated one inflated to at most ``max_bytes``.

    ``max_bytes`` is what the header declares (pixels plus header allowance); a deflated
    stream that inflates beyond it is refused before it can fill the memory.
    """
    with open(path, "rb") as fp:
        preamble = read_preamble(fp, False)
        meta = _read_file_meta_info(fp)
        if meta.get("TransferSyntaxUID") != DeflatedExplicitVRLittleEndian:
            fp.seek(0)
            return pydicom.dcmread(fp)
        data, complete = _inflate(fp, max_bytes)
    if not complete:
        raise DicomError(f"{path}: deflated dataset inflates to more than {mb(max_bytes):.1f} MB, more than its "
                         "header declares (Rows x Columns x frames x bits plus the header); refused before "
                         "inflating it further")
    return _dataset(path, data, preamble, meta)


def _inflate(fp, max_bytes):
    """Inflate the raw deflate stream from ``fp`` to at most ``max_bytes``; returns (bytes, complete)."""
    inflater = zlib.decompressobj(-zlib.MAX_WBITS)
    out = bytearray()
    try:
        while len(out) <= max_bytes and not inflater.eof:
            chunk = inflater.unconsumed_tail or fp.read(1 << 16)
            if not chunk:
                break
            out += inflater.decompress(chunk, max_bytes + 1 - len(out))
    except zlib.error as exc:
        raise DicomError(f"{getattr(fp, 'name', fp)}: corrupt deflated dataset ({exc})") from None
    if len(out) > max_bytes:
        return bytes(out[:max_bytes]), False
    return bytes(out), True


def _dataset(path, data, preamble, meta, stop_when=None):
    buffer = DicomBytesIO(data)
    buffer.name = str(path)
    ds = read_dataset(buffer, is_implicit_VR=False, is_little_endian=True, stop_when=stop_when)
    out = FileDataset(str(path), ds, preamble, meta, is_implicit_VR=False, is_little_endian=True)
    out.set_original_encoding(False, True, ds._character_set)
    return out


def declared_pixel_bytes(path, ds):
    """Bytes the header says one file's decoded pixels take: Rows x Columns x frames x samples x bytes."""
    values = {}
    for name, default in (("Rows", None), ("Columns", None), ("NumberOfFrames", 1), ("SamplesPerPixel", 1),
                          ("BitsAllocated", 16)):
        raw = ds.get(name, default)
        raw = default if raw in (None, "") else raw
        try:
            value = int(raw)
        except (TypeError, ValueError):
            raise DicomError(f"{path}: {name} {raw!r} is not an integer") from None
        if value < 1:
            raise DicomError(f"{path}: {name} {value}, expected a positive integer")
        values[name] = value
    return (values["Rows"] * values["Columns"] * values["NumberOfFrames"] * values["SamplesPerPixel"]
            * -(-values["BitsAllocated"] // 8))


def check_codestream_size(path, ds):
    """Refuse a JPEG / JPEG 2000 frame whose codestream declares another size than Rows x Columns.

    Decoders allocate what the codestream says, so a 512x512 header over a 40000x40000
    codestream would allocate 3.2 GB; checked on the first frame.
    """
    syntax = str(ds.file_meta.get("TransferSyntaxUID", ""))
    if "PixelData" not in ds or not pydicom.uid.UID(syntax).is_compressed:
        return
    try:
        frames = int(ds.get("NumberOfFrames", 1) or 1)
        fragment = next(pydicom.encaps.generate_frames(ds.PixelData, number_of_frames=frames))
    except Exception:  # noqa: BLE001 - an unreadable encapsulation is the decoder's to report
        return
    size = _j2k_size(fragment) if syntax in J2K_SYNTAXES else _jpeg_size(fragment)
    if size is not None and size != (int(ds.Columns), int(ds.Rows)):
        raise DicomError(f"{path}: compressed frame declares {size[0]}x{size[1]} pixels, the header "
                         f"{int(ds.Columns)}x{int(ds.Rows)} (Columns x Rows); refused before decoding")


def _j2k_size(data):
    """(width, height) from a JPEG 2000 SIZ marker segment, or None if there is none."""
    at = data.find(b"\xff\x4f\xff\x51", 0, 1 << 16)  # SOC followed by SIZ
    if at < 0 or len(data) < at + 24:
        return None
    xsiz, ysiz, xo, yo = struct.unpack(">IIII", data[at + 8:at + 24])
    return xsiz - xo, ysiz - yo


def _jpeg_size(data):
    """(width, height) from a JPEG / JPEG-LS start-of-frame segment, or None if there is none."""
    i = 2 if data[:2] == b"\xff\xd8" else None
    while i is not None and i + 9 <= min(len(data), 1 << 16):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        length = struct.unpack(">H", data[i + 2:i + 4])[0]
        if marker in SOF_MARKERS:
            height, width = struct.unpack(">HH", data[i + 5:i + 9])
            return width, height
        i += 2 + length
    return None
