"""Array helpers of triangle and tet meshes that need NumPy alone (no VTK).

Here rather than in :mod:`vertebraflow.geometry.mesh` so that the file checks of
:mod:`vertebraflow.io.promises`, which every reader runs, do not load VTK.
"""
from __future__ import annotations

import numpy as np


def compact(vertices, faces):
    """Only the vertices the faces use, faces re-indexed: ``(vertices, faces)``."""
    used, inv = np.unique(np.asarray(faces).ravel(), return_inverse=True)
    return np.asarray(vertices)[used], inv.reshape(-1, 3).astype(np.int64)


def edge_face_counts(faces):
    """Unique undirected edges (E, 2) and how many faces share each."""
    f = np.asarray(faces, dtype=np.int64)
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    base = int(f.max()) + 1 if f.size else 1
    # one int64 key per edge: np.unique on a 1-D array is ~10x faster than on rows, same order
    keys, counts = np.unique(edges[:, 0] * base + edges[:, 1], return_counts=True)
    return np.column_stack([keys // base, keys % base]).astype(np.int64), counts


def cross_rows(a, b):
    """Row-wise cross product of two (N, 3) arrays: ``np.cross``'s arithmetic (bitwise equal), in
    less than half its time on 40k rows."""
    return np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1], a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                     a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], axis=1)
