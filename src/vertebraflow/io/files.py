"""File I/O shared by every stage.

Every writer goes through :func:`atomic_output`: the file is written beside its
target under a temporary name and renamed into place only once complete, so an
interrupted job never leaves a half-written file that looks finished.

No temporary outlives its job either: a job stopped with SIGTERM (what Slurm sends at
a time limit or ``scancel``) removes its temporaries on the way out, and the
temporaries a killed job (SIGKILL, a lost node) could not remove are removed by the
next job writing the same output (:mod:`vertebraflow.io.temporaries`).
"""
from __future__ import annotations

import contextlib
import csv
import errno
import io as _stdio
import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from vertebraflow.io.nifti import check_nifti, is_nifti
from vertebraflow.io.ply import read_ply_checked
from vertebraflow.io.promises import check_promise
from vertebraflow.io.temporaries import clean_exit_on_sigterm, remove_stale_temporaries
from vertebraflow.io.vtu import read_grid


@contextlib.contextmanager
def atomic_output(path, suffix=None):
    """Yield a temporary path beside ``path``; rename it onto ``path`` on success.

    The temporary name keeps the target's suffix (e.g. ``.nii.gz``) so writers that
    pick the format from the extension still work. A failing write (disk full,
    read-only folder) raises ``OSError`` naming ``path`` and leaves nothing behind.
    """
    path = Path(path)
    if suffix is None:
        suffix = "".join(path.suffixes) or ".tmp"
    clean_exit_on_sigterm()
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        remove_stale_temporaries(path, suffix)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
        os.close(fd)
        yield Path(tmp)
        _publish(tmp, path, 0o666)  # mkstemp makes 0600; outputs should be readable like any file
    except BaseException as exc:
        if tmp is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
        _raise_naming(path, exc)


@contextlib.contextmanager
def atomic_directory(path):
    """Yield a temporary folder beside ``path``; swap it in for ``path`` on success.

    For outputs that are a folder of files (a subject's personalised vertebrae): a
    failure removes the temporary folder, so no half-filled folder takes the name.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    clean_exit_on_sigterm()
    remove_stale_temporaries(path, "")
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    try:
        yield tmp
        os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes 0700
        replace_directory(tmp, path)
    except BaseException as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        _raise_naming(path, exc)


@contextlib.contextmanager
def all_or_none(*paths):
    """Outputs written together (each atomically): if the block fails, none of ``paths`` is left."""
    try:
        yield
    except BaseException:
        for p in paths:
            with contextlib.suppress(OSError):  # absent, or the folder is read-only: keep the first error
                os.unlink(p)
        raise


def replace_directory(tmp, path):
    """Move the folder ``tmp`` onto ``path``, the old folder out of the way first and removed last."""
    path = Path(path)
    trash = None
    if path.exists():
        trash = Path(tempfile.mkdtemp(prefix=f".{path.name}.old.", dir=path.parent))
        os.replace(path, trash / path.name)
    os.replace(tmp, path)
    if trash is not None:
        shutil.rmtree(trash, ignore_errors=True)


def _umask():
    umask = os.umask(0)
    os.umask(umask)
    return umask


def _publish(tmp, path, mode):
    """Give ``tmp`` the permissions the umask allows for ``mode`` and rename it onto ``path``."""
    os.chmod(tmp, mode & ~_umask())
    os.replace(tmp, path)


def _raise_naming(path, exc):
    """Re-raise ``exc``; an ``OSError`` that does not yet name the output gets ``path`` in it."""
    if isinstance(exc, OSError) and not str(exc).startswith("cannot write"):
        raise OSError(exc.errno, f"cannot write {path}: {exc.strerror or exc}") from exc
    raise exc


def write_image(image, path):
    """Write a SimpleITK image atomically (format from the extension, compressed).

    The file is read back before it is renamed into place: ITK's NIfTI writer can
    leave a truncated file on a full disk without reporting an error.
    """
    import SimpleITK as sitk

    with atomic_output(path) as tmp:
        sitk.WriteImage(image, str(tmp), useCompression=True)
        try:
            back = sitk.ReadImage(str(tmp))
            ok = back.GetSize() == image.GetSize() and np.array_equal(
                sitk.GetArrayViewFromImage(back), sitk.GetArrayViewFromImage(image))
        except RuntimeError:
            ok = False
        if not ok:
            raise OSError(errno.EIO, f"cannot write {path}: written file is incomplete (disk full?)")


def read_image(path):
    """Read an image with SimpleITK; a NIfTI file is first checked against its header
    (:func:`vertebraflow.io.nifti.check_nifti`): ITK reads a truncated one without an error."""
    import SimpleITK as sitk

    if not Path(path).is_file():
        raise FileNotFoundError(f"{path}: no such file")
    if is_nifti(path):
        check_nifti(path)
    return sitk.ReadImage(str(path))


def write_json(obj, path):
    with atomic_output(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=2, sort_keys=False, default=_json_default) + "\n")


def read_json(path):
    """A JSON file; a truncated or malformed one is refused naming the file and the place."""
    try:
        return json.loads(Path(path).read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON (truncated or corrupt?): {exc}") from None
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def write_tsv(df, path):
    """Write a pandas DataFrame as TSV atomically (no index)."""
    with atomic_output(path) as tmp:
        df.to_csv(tmp, sep="\t", index=False, float_format="%.6g")


def read_tsv(path, columns=(), **options):
    """A TSV table an earlier stage wrote, as a pandas DataFrame, checked first: its header
    has ``columns`` and every row as many cells as the header (a cut file ends mid-row).
    ``options`` go to :func:`pandas.read_csv`."""
    import pandas as pd

    with open(path, newline="") as fh:
        rows = list(csv.reader(fh, delimiter="\t"))
    if not rows:
        raise ValueError(f"{path}: empty table; expected a header with {list(columns)}")
    missing = [c for c in columns if c not in rows[0]]
    if missing:
        raise ValueError(f"{path}: the header lacks column(s) {missing}")
    for number, row in enumerate(rows[1:], start=2):
        if len(row) != len(rows[0]):
            raise ValueError(f"{path}: row {number} has {len(row)} cells, the header {len(rows[0])} "
                             "(a truncated or edited table)")
    return pd.read_csv(path, sep="\t", **options)


def write_rows_tsv(rows, columns, path):
    """Write dict rows as TSV, formatted like :func:`write_tsv` (floats ``%.6g``).

    The csv module instead of pandas: a per-subject job should not pay pandas' import.
    """
    def cell(v):
        if isinstance(v, (float, np.floating)):
            return "%.6g" % v
        return "" if v is None else str(v)

    buf = _stdio.StringIO()
    writer = csv.writer(buf, delimiter="\t", lineterminator="\n")
    writer.writerow(columns)
    writer.writerows([cell(r.get(c)) for c in columns] for r in rows)
    with atomic_output(path) as tmp:
        Path(tmp).write_text(buf.getvalue())


def write_ply(path, vertices, faces, normals=None, point_data=None):
    """Write a triangle mesh as binary PLY (opens in 3D Slicer, ParaView, MeshLab).

    ``vertices`` are patient coordinates in mm (LPS); ``normals`` (N, 3) are written
    as the standard ``nx, ny, nz`` vertex properties; ``point_data`` maps extra
    per-vertex property names to (N,) arrays (e.g. an integer ``level`` label).
    """
    import meshio

    data = {}
    if normals is not None:
        normals = np.asarray(normals, dtype=np.float32)
        data.update(nx=normals[:, 0], ny=normals[:, 1], nz=normals[:, 2])
    for name, values in (point_data or {}).items():
        values = np.asarray(values)
        # PLY has no 64-bit integers; VTK's reader crashes on 'int64' properties.
        if values.dtype.kind == "i":
            values = values.astype(np.int32)
        elif values.dtype.kind == "u":
            values = values.astype(np.uint32)
        elif values.dtype.kind == "f":
            values = values.astype(np.float64)
        data[name] = values
    mesh = meshio.Mesh(
        np.asarray(vertices, dtype=np.float64),
        [("triangle", np.asarray(faces, dtype=np.int32))],
        point_data=data,
    )
    with atomic_output(path) as tmp:
        meshio.write(tmp, mesh, file_format="ply", binary=True)
        _strip_ply_timestamp(tmp)


def _strip_ply_timestamp(path):
    # meshio stamps the write time into the header; drop it so reruns are bitwise equal.
    raw = Path(path).read_bytes()
    end = raw.index(b"end_header")
    header = b"\n".join(line for line in raw[:end].split(b"\n") if not line.startswith(b"comment Created by meshio"))
    Path(path).write_bytes(header + raw[end:])


def read_ply(path):
    """Read a triangle mesh; returns (vertices (N,3) float64, faces (M,3) int64).

    The file is checked against its header (:func:`vertebraflow.io.ply.read_ply_checked`)
    and against its stage's sidecar (:mod:`vertebraflow.io.promises`).
    """
    vertices, faces = read_ply_checked(path)
    check_promise(path, vertices, faces)
    return vertices, faces


def write_vtu(path, nodes, tets, cell_data=None):
    """Write a tetrahedral mesh as VTK XML unstructured grid (ParaView, 3D Slicer, meshio).

    VTK's own writer, appended raw binary, zlib level 1: several times faster than
    meshio's base64 zlib-6 and smaller (docs/tuning.md), which matters when a cohort
    writes one per vertebra.
    """
    from vtkmodules.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray
    from vtkmodules.vtkCommonCore import vtkPoints
    from vtkmodules.vtkCommonDataModel import VTK_TETRA, vtkCellArray, vtkUnstructuredGrid
    from vtkmodules.vtkIOXML import vtkXMLUnstructuredGridWriter

    nodes = np.ascontiguousarray(nodes, dtype=np.float64).reshape(-1, 3)
    tets = np.ascontiguousarray(tets, dtype=np.int64).reshape(-1, 4)
    grid = vtkUnstructuredGrid()
    points = vtkPoints()
    points.SetData(numpy_to_vtk(nodes, deep=True))
    grid.SetPoints(points)
    cells = vtkCellArray()
    cells.SetData(numpy_to_vtkIdTypeArray(np.arange(0, 4 * len(tets) + 1, 4, dtype=np.int64), deep=True),
                  numpy_to_vtkIdTypeArray(tets.ravel().copy(), deep=True))
    grid.SetCells(VTK_TETRA, cells)
    for name, values in (cell_data or {}).items():
        arr = numpy_to_vtk(np.ascontiguousarray(values), deep=True)
        arr.SetName(name)
        grid.GetCellData().AddArray(arr)
    with atomic_output(path) as tmp:
        writer = vtkXMLUnstructuredGridWriter()
        writer.SetFileName(str(tmp))
        writer.SetInputData(grid)
        writer.SetDataModeToAppended()
        writer.EncodeAppendedDataOff()
        writer.SetCompressorTypeToZLib()
        writer.SetCompressionLevel(1)
        if writer.Write() != 1:
            raise OSError(f"vtkXMLUnstructuredGridWriter could not write {path}")


def read_vtu(path):
    """Read a tetrahedral mesh; returns (nodes (N,3) float64, tets (M,4) int64).

    The file is checked against what it declares (:func:`vertebraflow.io.vtu.read_grid`), its
    tets against its nodes, and against its stage's sidecar (:mod:`vertebraflow.io.promises`).
    """
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkCommonDataModel import VTK_TETRA

    grid = read_grid(path)
    if grid.GetNumberOfPoints() == 0:
        raise ValueError(f"{path}: not a readable VTK unstructured grid (no points)")
    types = vtk_to_numpy(grid.GetCellTypes()) if grid.GetNumberOfCells() else np.zeros(0)
    if np.any(types != VTK_TETRA):
        raise ValueError(f"{path}: expected only tetrahedra, found cell types {sorted(set(types.tolist()))}")
    nodes = vtk_to_numpy(grid.GetPoints().GetData()).astype(np.float64)
    conn = vtk_to_numpy(grid.GetCells().GetConnectivityArray()).astype(np.int64)
    if len(conn) != 4 * grid.GetNumberOfCells():
        raise ValueError(f"{path}: {len(conn)} connectivity entries for {grid.GetNumberOfCells()} tetrahedra "
                         "(inconsistent or corrupt file)")
    tets = conn.reshape(-1, 4)
    if tets.size and (tets.min() < 0 or tets.max() >= len(nodes)):
        raise ValueError(f"{path}: tet node indices span {tets.min()}..{tets.max()}; the file has {len(nodes)} nodes")
    if not np.all(np.isfinite(nodes)):
        raise ValueError(f"{path}: non-finite node coordinates")
    check_promise(path, nodes, tets)
    return nodes, tets
