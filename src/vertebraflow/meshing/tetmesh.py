"""Tetrahedral meshes of a closed surface: TetGen's constrained Delaunay (fTetWild as fallback),
orientation, quality (dihedral angles, inverted tets) and the mesh's boundary.

Arrays follow :mod:`vertebraflow.geometry.mesh`: vertices (N, 3) float64 patient mm (LPS), faces
(M, 3) counter-clockwise seen from outside, tets (K, 4) with ``det[v1-v0, v2-v0, v3-v0] > 0``
(VTK's VTK_TETRA convention).
"""
from __future__ import annotations

import os
import tempfile

import numpy as np
import pytetwild
import tetgen

from vertebraflow.geometry.tets import orient_tets
from vertebraflow.meshing.errors import MeshingError

# Why TetGen, with fTetWild only as the fallback: TetGen is fast, leaves no sliver under
# ~4 deg with the switches below, keeps the surface as a PLC (tet volume = enclosed volume
# to round-off) and is repeatable; fTetWild is ~30x slower, moves the boundary within its
# envelope and is not repeatable. TetGen's weakness (raw marching-cubes surfaces) does not
# arise: its input is the remeshed Poisson surface. Measurements: docs/tuning.md, "TetGen".

#: TetGen radius-edge bound (``q``) and minimum dihedral target (deg, the second value of ``q``).
QUALITY = 1.5
MIN_DIHEDRAL_DEG = 15.0
#: Largest dihedral angle (deg) TetGen's optimiser accepts (``o/``): removes the near-180 deg slivers.
OPT_MAX_DIHEDRAL_DEG = 150.0
#: fTetWild's envelope as a fraction of the bounding-box diagonal (~0.1 mm for a vertebra), and
#: its stop energy.
TETWILD_EPSILON = 1e-3
TETWILD_STOP_ENERGY = 10.0


# ------------------------------------------------------------------ tetrahedra
def tetrahedralize(vertices, faces, quality=QUALITY, min_dihedral=MIN_DIHEDRAL_DEG,
                   opt_max_dihedral=OPT_MAX_DIHEDRAL_DEG, max_volume=None, preserve_boundary=False):
    """TetGen constrained quality Delaunay tetrahedralization of a closed surface.

    Parameters
    ----------
    vertices, faces
        Closed manifold surface (the PLC, kept by ``p``); preferably well shaped
        (remeshed): TetGen's refinement fails on raw marching-cubes slivers.
    quality : float or None
        Radius-edge ratio bound (``q``). None disables refinement (``p`` only: fast,
        but slivers with ~0 deg dihedral angles).
    min_dihedral : float
        Minimum dihedral target (degrees, the second value of ``q``).
    opt_max_dihedral : float or None
        Largest dihedral angle TetGen's optimiser accepts (``o/``); slivers have a
        near-180 deg angle too (TetGen's default 177 leaves many).
    max_volume : float or None
        Optional maximum tet volume in mm^3 (``a``).
    preserve_boundary : bool
        TetGen ``Y``: no Steiner points on the surface, so the boundary is exactly
        the input triangles. Off by default: splitting a few boundary faces gives
        slightly better tets and the boundary stays the same surface either way
        (split faces are coplanar with their originals).

    Returns
    -------
    nodes : (N, 3) float64
    tets : (K, 4) int64, positively oriented (``det[v1-v0, v2-v0, v3-v0] > 0``).
    """
    sw = "p"
    if quality is not None:
        sw += f"q{float(quality):g}" + (f"/{float(min_dihedral):g}" if min_dihedral else "")
        if opt_max_dihedral is not None:
            sw += f"o/{float(opt_max_dihedral):g}"
    if max_volume is not None:
        sw += f"a{float(max_volume):g}"
    if preserve_boundary:
        sw += "Y"
    sw += "Q"
    tg = tetgen.TetGen(np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int32))
    try:
        out = tg.tetrahedralize(switches=sw)
    except RuntimeError as exc:  # TetGen's own failures: self-intersections, "Internal TetGen error ..."
        raise MeshingError(f"TetGen failed on a surface of {len(faces)} faces: {exc}") from None
    nodes = np.asarray(out[0], dtype=np.float64)
    tets = np.asarray(out[1], dtype=np.int64)[:, :4]
    tets, _, n_degenerate = orient_tets(nodes, tets)
    if n_degenerate:
        raise MeshingError(f"TetGen returned {n_degenerate} zero-volume tetrahedra")
    return nodes, tets


class TetWildError(MeshingError):
    """fTetWild failed or returned no usable tetrahedra."""


def tetrahedralize_tetwild(vertices, faces, edge_length_mm=None, epsilon=TETWILD_EPSILON,
                           stop_energy=TETWILD_STOP_ENERGY, threads=1):
    """fTetWild (pytetwild) tetrahedralization of a surface: robust to self-intersections
    and holes, the fallback when TetGen fails.

    fTetWild works in an envelope of ``epsilon`` times the bounding-box diagonal around
    the input, so the boundary is not the input's triangles. ``edge_length_mm`` None is
    fTetWild's own default target edge (1/20 of the bounding-box diagonal, refined near
    the surface; TetGen's 1.2 mm is far too slow: docs/tuning.md). What pytetwild does
    that the workflow cannot accept is undone here: its tets are negatively oriented
    (re-oriented by :func:`orient_tets`), and it writes ``__tracked_surface.stl`` into the
    working directory (run in a temporary folder). Even with ``threads=1`` this engine is
    not bitwise repeatable (docs/fe-export.md, "Meshing engines").
    """
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int32)
    cwd = os.getcwd()
    with tempfile.TemporaryDirectory(prefix="vertebraflow-tetwild-") as tmp:
        os.chdir(tmp)  # the job is one process and nothing else runs meanwhile
        try:
            size = {} if edge_length_mm is None else {"edge_length_abs": float(edge_length_mm)}
            nodes, tets = pytetwild.tetrahedralize(v, f, epsilon=float(epsilon), stop_energy=float(stop_energy),
                                                   num_threads=int(threads), **size)
        finally:
            os.chdir(cwd)
    nodes = np.asarray(nodes, dtype=np.float64)
    tets = np.asarray(tets, dtype=np.int64)[:, :4]
    if len(tets) == 0:
        raise TetWildError(f"fTetWild returned no tetrahedra for a surface of {len(f)} faces")
    used, inv = np.unique(tets.ravel(), return_inverse=True)  # drop nodes no tet uses
    nodes, tets = nodes[used], inv.reshape(-1, 4)
    tets, _, n_degenerate = orient_tets(nodes, tets)
    if n_degenerate:
        raise TetWildError(f"fTetWild returned {n_degenerate} zero-volume tetrahedra")
    return nodes, tets


ENGINES = ("tetgen", "tetwild")


def tetrahedralize_surface(vertices, faces, engine="tetgen", tetwild_edge_length_mm=None,
                           tetwild_epsilon=TETWILD_EPSILON, threads=1, **tetgen_options):
    """Fill a closed surface with the chosen engine -> ``(nodes, tets, engine_used, tetgen_error)``.

    ``engine='tetgen'``: :func:`tetrahedralize` (``tetgen_options`` are its keywords);
    where TetGen fails on the surface (:class:`MeshingError`: self-intersections,
    "Internal TetGen error ..."), :func:`tetrahedralize_tetwild` instead, and
    ``tetgen_error`` says why. ``engine='tetwild'``: fTetWild only.
    """
    if engine not in ENGINES:
        raise ValueError(f"cdt.engine = {engine!r}: expected one of {', '.join(ENGINES)}")
    if engine == "tetgen":
        try:
            return (*tetrahedralize(vertices, faces, **tetgen_options), "tetgen", None)
        except MeshingError as exc:
            error = f"{type(exc).__name__}: {exc}"
    else:
        error = None
    nodes, tets = tetrahedralize_tetwild(vertices, faces, edge_length_mm=tetwild_edge_length_mm,
                                         epsilon=tetwild_epsilon, threads=threads)
    return nodes, tets, "tetwild", error
