"""What a stage promised about the mesh it wrote, checked before a later stage uses it.

A stage that writes a mesh ``X.ply`` or ``X.vtu`` writes its summary ``X.json`` beside it
(``mc.json``, ``decimated.json``, ``cdt.json``): counts, and for a surface whether it is
closed and manifold. A later stage reading ``X`` refuses it, naming both files, when the
mesh no longer is what its sidecar says: a file cut, replaced or edited since.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from vertebraflow.geometry.tets import tet_inversions
from vertebraflow.geometry.topology import edge_face_counts
from vertebraflow.io.ply import MeshFileError

#: keys of a sidecar that describe the mesh beside it: surface (PLY) and tetrahedral (VTU)
SURFACE_KEYS = ("vertices", "faces")
TET_KEYS = ("nodes", "tetrahedra")


def sidecar(path):
    """``(sidecar path, its dict)`` of the mesh ``path``, or ``(None, None)`` if it has none."""
    path = Path(path)
    side = path.with_suffix(".json")
    keys = TET_KEYS if path.suffix.lower() == ".vtu" else SURFACE_KEYS
    if not side.is_file():
        return None, None
    try:
        promised = json.loads(side.read_text())
    except (ValueError, UnicodeDecodeError) as exc:
        raise MeshFileError(path, f"its sidecar {side} is not valid JSON ({exc})") from None
    if not isinstance(promised, dict) or not all(isinstance(promised.get(k), int) for k in keys):
        return None, None  # a JSON of another kind that happens to share the name
    return side, promised


def check_promise(path, vertices, cells):
    """Refuse the mesh read from ``path`` if it is not what its sidecar promised (nothing to check without one)."""
    side, promised = sidecar(path)
    if side is None:
        return
    cells = np.asarray(cells)
    if cells.ndim == 2 and cells.shape[1] == 4:
        problems = _counts(promised, {"nodes": len(vertices), "tetrahedra": len(cells)})
        if promised.get("inverted") == 0 and len(cells):
            problems += _inverted(vertices, cells)
    else:
        problems = _counts(promised, {"vertices": len(vertices), "faces": len(cells)})
        problems += _surface(promised, cells)
    if problems:
        raise MeshFileError(path, f"not the mesh its stage wrote ({side.name} beside it): " + "; ".join(problems)
                            + ". Delete it to have it made again")


def _counts(promised, got):
    return [f"{n} {key}, {side_n} promised" for key, n in got.items()
            if (side_n := promised.get(key)) is not None and side_n != n]


def _surface(promised, faces):
    if not len(faces):
        return ["no faces"]
    _, counts = edge_face_counts(faces)
    boundary, non_manifold = int((counts == 1).sum()), int((counts > 2).sum())
    problems = []
    if promised.get("watertight") is True and (boundary or non_manifold):
        problems.append(f"not closed ({boundary} boundary and {non_manifold} non-manifold edges), "
                        "watertight promised")
    elif promised.get("non_manifold_edges") == 0 and non_manifold:
        problems.append(f"{non_manifold} non-manifold edges, none promised")
    return problems


def _inverted(nodes, tets):
    bad = tet_inversions(nodes, tets)
    return [f"{bad} inverted or flat tetrahedra, none promised"] if bad else []
