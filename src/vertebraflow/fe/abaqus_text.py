"""The mesh part of an Abaqus input (nodes, elements, sets) as meshio writes it, but fast.

meshio formats one line per node and per element in a Python loop (2.6 s for a 5-vertebra
spine of 360k tets, most of a subject's FE export). Here each block is one %-format of
NumPy-fed values, done in C: the same text, byte for byte (tests/test_fe_export.py
compares it with meshio's), in a tenth of the time.
"""
from __future__ import annotations

import numpy as np

#: meshio's cell type -> the Abaqus element (tetra10: C3D10, not meshio's hybrid C3D10MH)
ABAQUS_TYPE = {"tetra": "C3D4", "tetra10": "C3D10"}
PER_LINE = 8  # set ids per line, as meshio writes them


def rows_text(fmt, values):
    """``fmt`` (one line, with its newline) applied to every row of the 2-D ``values`` (also the
    FEBio writer's nodes and elements)."""
    rows = len(values)
    return (fmt * rows) % tuple(values.ravel().tolist()) if rows else ""


def _ids(ids):
    ids = [str(i + 1) for i in np.asarray(ids).tolist()]
    return ",\n".join(",".join(ids[i:i + PER_LINE]) for i in range(0, len(ids), PER_LINE)) + "\n"


def mesh_text(nodes, cells, cell_type, cell_sets=None, point_sets=None, float_fmt=".12g"):
    """``*HEADING`` ... ``*NODE``, ``*ELEMENT``, ``*ELSET`` and ``*NSET`` text of one cell block,
    as ``meshio.write(..., file_format="abaqus", float_fmt=float_fmt)`` writes it (0-based
    ids in; sets are ``{name: ids}``, empty element sets left out as meshio does)."""
    import meshio  # lazily, for its version: ~0.1 s of start-up for every job that loads fe.export

    nodes = np.asarray(nodes, dtype=np.float64)
    cells = np.asarray(cells, dtype=np.int64)
    numbered = np.column_stack([np.arange(1, len(nodes) + 1), nodes]).astype(object)
    numbered[:, 0] = numbered[:, 0].astype(int)
    parts = ["*HEADING\n", "Abaqus DataFile Version 6.14\n", f"written by meshio v{meshio.__version__}\n",
             "*NODE\n", rows_text("%d" + f", %{float_fmt}" * nodes.shape[1] + "\n", numbered),
             f"*ELEMENT, TYPE={ABAQUS_TYPE[cell_type]}\n",
             rows_text(",".join(["%d"] * (cells.shape[1] + 1)) + "\n",
                    np.column_stack([np.arange(1, len(cells) + 1), cells + 1]))]
    for name, ids in (cell_sets or {}).items():
        if len(ids):
            parts += [f"*ELSET, ELSET={name}\n", _ids(ids)]
    for name, ids in (point_sets or {}).items():
        parts += [f"*NSET, NSET={name}\n", _ids(ids)]
    return "".join(parts)
