"""The stacked spine: one mesh, the multiblock (pictures: ``render``).

All coordinates are patient mm, LPS (+x patient Left, +y Posterior, +z Superior), as
everywhere in the workflow.  Levels are stacked in anatomical order (cranial first), see
:func:`vertebraflow.anatomy.level_order`.
The spinal indices (Cobb angle, lordosis, kyphosis, axial rotations) are measured by
:mod:`vertebraflow.personalisation.indices`.
"""
from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
from vtkmodules.util.numpy_support import numpy_to_vtk
from vtkmodules.vtkCommonDataModel import vtkCompositeDataSet, vtkMultiBlockDataSet
from vtkmodules.vtkIOXML import vtkXMLMultiBlockDataReader, vtkXMLMultiBlockDataWriter

from vertebraflow.anatomy import canonical_level, level_order, sorted_levels
from vertebraflow.geometry.mesh import from_polydata, to_polydata
from vertebraflow.io.files import clean_exit_on_sigterm, remove_stale_temporaries, replace_directory


# ------------------------------------------------------------------ one mesh, one multiblock
def _meshes(meshes_by_level):
    if not meshes_by_level:
        raise ValueError("no level meshes given")
    try:
        order = sorted_levels(meshes_by_level)
    except ValueError:  # not anatomical level names (e.g. "marching cubes"): keep the given order
        order = list(meshes_by_level)
    out = []
    for lv in order:
        v, f = meshes_by_level[lv]
        v = np.asarray(v, dtype=np.float64)
        f = np.asarray(f, dtype=np.int64)
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(f"level {lv}: vertices {v.shape} / faces {f.shape}, expected (N, 3) / (M, 3)")
        if len(f) and (f.min() < 0 or f.max() >= len(v)):
            raise ValueError(f"level {lv}: face index out of range [0, {len(v)})")
        out.append((lv, v, f))
    return out


def level_label_map(levels) -> dict:
    """``{level: label}`` (label = :func:`level_order`), JSON-serialisable, cranial first."""
    return {str(lv): level_order(lv) for lv in sorted_levels(levels)}


def stack(meshes_by_level):
    """Concatenate level meshes into one -> ``(vertices, faces, level_label)``.

    ``meshes_by_level``: ``{level: (vertices (N, 3), faces (M, 3))}``.  Levels are
    stacked in anatomical order; faces are re-indexed; ``level_label`` (N_total,) int32
    is each vertex's :func:`level_order` index (``L1`` = 19 ...), its mapping given by
    :func:`level_label_map` (write it beside the mesh as JSON).  Write with
    ``io.write_ply(path, vertices, faces, point_data={"level": level_label})``.
    """
    verts, faces, labels, offset = [], [], [], 0
    for lv, v, f in _meshes(meshes_by_level):
        verts.append(v)
        faces.append(f + offset)
        labels.append(np.full(len(v), level_order(lv), dtype=np.int32))
        offset += len(v)
    return np.concatenate(verts), np.concatenate(faces), np.concatenate(labels)


def _multiblock(meshes_by_level):
    items = _meshes(meshes_by_level)
    mb = vtkMultiBlockDataSet()
    mb.SetNumberOfBlocks(len(items))
    for i, (lv, v, f) in enumerate(items):
        pd = to_polydata(v, f)
        arr = numpy_to_vtk(np.full(len(v), level_order(lv), dtype=np.int32), deep=True)
        arr.SetName("level")
        pd.GetPointData().AddArray(arr)
        mb.SetBlock(i, pd)
        mb.GetMetaData(i).Set(vtkCompositeDataSet.NAME(), canonical_level(lv))
    return mb, items


def read_multiblock(path_vtm) -> dict:
    """``{block name: (vertices, faces)}`` of a .vtm written by :func:`write_multiblock`."""
    path_vtm = Path(path_vtm)
    if not path_vtm.is_file():
        raise FileNotFoundError(path_vtm)
    reader = vtkXMLMultiBlockDataReader()
    reader.SetFileName(str(path_vtm))
    reader.Update()
    mb = reader.GetOutput()
    out = {}
    for i in range(mb.GetNumberOfBlocks()):
        block = mb.GetBlock(i)
        meta = mb.GetMetaData(i) if mb.HasMetaData(i) else None
        name = meta.Get(vtkCompositeDataSet.NAME()) if meta is not None and meta.Has(vtkCompositeDataSet.NAME()) else str(i)
        if block is None:
            raise ValueError(f"{path_vtm}: block {i} ({name}) could not be read")
        out[name] = from_polydata(block)
    return out


def write_multiblock(path_vtm, meshes_by_level):
    """Write the level meshes as a ParaView multiblock: ``X.vtm`` plus folder ``X/`` of .vtp.

    One block per level (anatomical order), named by level, with an int point array
    ``level`` (:func:`level_order`).  Everything is written into a temporary folder
    beside the target and read back with ``vtkXMLMultiBlockDataReader`` (block count,
    names and point counts checked) before being moved into place: the piece folder
    first, the .vtm last, so an interrupted run never leaves a .vtm whose pieces are
    missing or half-written.  Returns the ``Path`` of the .vtm.

    The piece folder is a second output: a workflow rule declares it too
    (``directory("X")``), so that when the job fails *after* this call (the picture,
    the indices) Snakemake removes both, not only the .vtm (a failed subject used to
    leave ``spine/spine_0.vtp`` behind).
    """
    path_vtm = Path(path_vtm)
    if path_vtm.suffix != ".vtm":
        raise ValueError(f"{path_vtm}: expected a .vtm file name")
    mb, items = _multiblock(meshes_by_level)
    parent = path_vtm.parent
    parent.mkdir(parents=True, exist_ok=True)
    stem = path_vtm.stem
    pieces = parent / stem
    clean_exit_on_sigterm()
    remove_stale_temporaries(path_vtm, "")  # what a killed run left
    with tempfile.TemporaryDirectory(prefix=f".{path_vtm.name}.", dir=parent) as tmpdir:
        tmp_vtm = Path(tmpdir) / path_vtm.name
        writer = vtkXMLMultiBlockDataWriter()
        writer.SetFileName(str(tmp_vtm))
        writer.SetInputData(mb)
        writer.SetDataModeToBinary()
        writer.SetCompressorTypeToZLib()
        writer.SetCompressionLevel(1)  # faster than the default, barely larger (docs/tuning.md)
        if writer.Write() != 1 or not tmp_vtm.is_file():
            raise OSError(f"vtkXMLMultiBlockDataWriter failed to write {path_vtm}")
        back = read_multiblock(tmp_vtm)
        expected = [(canonical_level(lv), len(v), len(f)) for lv, v, f in items]
        got = [(name, len(v), len(f)) for name, (v, f) in back.items()]
        if got != expected:
            raise OSError(f"{path_vtm}: read-back mismatch, wrote {expected}, read {got}")
        # VTK created the files with the umask's permissions; the pieces go first, the .vtm last
        if (Path(tmpdir) / stem).exists():
            replace_directory(Path(tmpdir) / stem, pieces)
        elif pieces.exists():
            shutil.rmtree(pieces)
        os.replace(tmp_vtm, path_vtm)
    return path_vtm
