"""VTK XML unstructured grids read with their errors kept and their counts checked.

VTK's reader reports a truncated or corrupt file only on the console and returns an
empty or partial grid; here its errors are collected and the grid is compared with
the piece's declared ``NumberOfPoints``/``NumberOfCells`` and its arrays' lengths.
"""
from __future__ import annotations

import re
import struct
from pathlib import Path

from vertebraflow.io.ply import MeshFileError

PIECE = re.compile(rb'<Piece\s+NumberOfPoints="\s*(\d+)\s*"\s+NumberOfCells="\s*(\d+)\s*"')
TAG = re.compile(rb"<(VTKFile|PointData|CellData|Points|Cells|DataArray)\b([^>]*)>")
ATTR = re.compile(rb'(\w+)="([^"]*)"')
BYTES = {b"Int8": 1, b"UInt8": 1, b"Int16": 2, b"UInt16": 2, b"Int32": 4, b"UInt32": 4, b"Int64": 8, b"UInt64": 8,
         b"Float32": 4, b"Float64": 8}


def _appended_arrays(raw, start):
    """``(file attributes, [(offset, name, type, components, section)])`` of the arrays before ``start``."""
    attrs, arrays, section = {}, [], None
    for m in TAG.finditer(raw, 0, start):
        tag, a = m.group(1), dict(ATTR.findall(m.group(2)))
        if tag == b"VTKFile":
            attrs = a
        elif tag != b"DataArray":
            section = tag
        elif a.get(b"format") == b"appended":
            arrays.append((int(a[b"offset"]), a.get(b"Name", b"?").decode(), a.get(b"type"),
                           int(a.get(b"NumberOfComponents", b"1")), section))
    return attrs, sorted(arrays)


def check_appended(path, raw, points, cells):
    """Each appended raw array's stored size against the piece's counts, and the data's end against
    ``</AppendedData>`` (VTK reads what it needs and ignores the rest). Inline or base64 data and
    other compressors are left to VTK's own checks."""
    start = raw.find(b'<AppendedData encoding="raw">')
    if start < 0:
        return
    attrs, arrays = _appended_arrays(raw, start)
    compressor = attrs.get(b"compressor")
    if compressor not in (None, b"vtkZLibDataCompressor") or not arrays:
        return
    order = "<" if attrs.get(b"byte_order", b"LittleEndian") == b"LittleEndian" else ">"
    word = "Q" if attrs.get(b"header_type") == b"UInt64" else "I"
    size = struct.calcsize(word)
    new_offsets = not attrs.get(b"version", b"0.1").startswith(b"0.")
    data0, stop = raw.index(b"_", start) + 1, raw.rfind(b"</AppendedData>")
    count = {b"Points": points, b"PointData": points, b"CellData": cells}
    end = data0
    try:
        for offset, name, kind, components, section in arrays:
            at = data0 + offset
            if compressor:
                blocks, block, last = struct.unpack_from(order + 3 * word, raw, at)
                stored = struct.unpack_from(order + blocks * word, raw, at + 3 * size)
                nbytes, end = (block * (blocks - 1) + (last or block)) if blocks else 0, at + (3 + blocks) * size + sum(stored)
            else:
                (nbytes,) = struct.unpack_from(order + word, raw, at)
                end = at + size + nbytes
            tuples = {"types": cells, "offsets": cells + new_offsets}.get(name) if section == b"Cells" \
                else count.get(section)
            if tuples is not None and kind in BYTES and nbytes != tuples * components * BYTES[kind]:
                raise MeshFileError(path, f"array {name!r} holds {nbytes} bytes; the piece's {points} points and "
                                          f"{cells} cells make {tuples * components * BYTES[kind]}")
    except struct.error:
        raise MeshFileError(path, "truncated inside its appended data") from None
    if end > stop or raw[end:stop].strip():
        raise MeshFileError(path, f"its appended data ends at byte {end}, </AppendedData> is at {stop}: "
                                  "truncated, longer than it declares, or corrupt")


def _declared(path):
    """``(points, cells)`` the file's first piece declares, and whether it ends where XML ends."""
    with open(path, "rb") as fh:
        head = fh.read(1 << 16)
        fh.seek(0, 2)
        size = fh.tell()
        fh.seek(max(0, size - 64))
        tail = fh.read()
    m = PIECE.search(head)
    if not head.startswith(b"<") or m is None:
        raise MeshFileError(path, "not a VTK XML unstructured grid (no <Piece NumberOfPoints NumberOfCells>)")
    if not tail.rstrip().endswith(b"</VTKFile>"):
        raise MeshFileError(path, "does not end with </VTKFile>: the file is truncated, or longer than it declares")
    return int(m.group(1)), int(m.group(2))


def read_grid(path):
    """The ``vtkUnstructuredGrid`` of a ``.vtu``, refused (naming the file) when VTK reports an error
    or the grid or any of its arrays does not have the points and cells the file declares."""
    from vtkmodules.util.misc import calldata_type
    from vtkmodules.vtkCommonCore import VTK_STRING, vtkCommand
    from vtkmodules.vtkIOXML import vtkXMLUnstructuredGridReader

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    points, cells = _declared(path)
    check_appended(path, path.read_bytes(), points, cells)
    errors = []

    @calldata_type(VTK_STRING)
    def on_error(obj, event, message):
        errors.append(str(message).strip().splitlines()[-1])

    reader = vtkXMLUnstructuredGridReader()
    reader.AddObserver(vtkCommand.ErrorEvent, on_error)
    reader.SetFileName(str(path))
    reader.Update()
    grid = reader.GetOutput()
    if errors or reader.GetErrorCode() or grid is None:
        raise MeshFileError(path, f"VTK could not read it (truncated or corrupt): {'; '.join(errors) or 'no grid'}")
    got = (grid.GetNumberOfPoints(), grid.GetNumberOfCells())
    if got != (points, cells):
        raise MeshFileError(path, f"declares {points} points and {cells} cells; VTK read {got[0]} and {got[1]}")
    for data, n, kind in ((grid.GetPointData(), points, "point"), (grid.GetCellData(), cells, "cell")):
        for i in range(data.GetNumberOfArrays()):
            arr = data.GetArray(i)
            if arr is not None and arr.GetNumberOfTuples() != n:
                raise MeshFileError(path, f"{kind} array {arr.GetName()!r} has {arr.GetNumberOfTuples()} "
                                          f"values for {n} {kind}s")
    return grid
