"""Decimate a closed surface to a few hundred vertices, keeping it closed, manifold and its genus.

MeshLab's quadric edge collapse (Garland & Heckbert, with topology preservation,
normal-flip prevention, optimal vertex placement and planar quadrics) through pymeshlab.
The face target follows from the vertex target by Euler's formula: a closed triangle
mesh has ``E = 3F/2`` and ``V - E + F = chi``, so ``F = 2 (V - chi)``; for one component
of genus g, ``chi = 2 - 2g`` and ``F = 2V + 4(g - 1)``.  The result is checked with
``mesh.topology`` and the decimation retried with safer settings if it is not a closed,
manifold, consistently oriented surface of the input's genus and component count.

Large inputs (the 0.5 mm marching-cubes surfaces, ~150k faces) are first reduced to
~10k faces by VTK's topology-preserving ``vtkDecimatePro``, then MeshLab's quadric
collapse goes to the target: on the 150k-face L3 surface this took ~1.4 s of CPU
instead of ~3.5 s for MeshLab alone (same loaded machine; ~2.6 s quiet), with the
same Hausdorff error (1.35 vs 1.38 mm max, 0.16 vs 0.15 mm mean;
benchmarks/bench_decimate.py). VTK's ``vtkQuadricDecimation`` as the first stage was
slower (~2.1 s in all) and vertex clustering (``vtkQuadricClustering``, MeshLab's
clustering) is fast but leaves hundreds of non-manifold edges and changes the genus.
If the two-stage result fails the checks, the MeshLab-only settings follow.
"""
from __future__ import annotations

import time

import numpy as np

from . import mesh as _mesh

DEFAULT_TARGET_VERTICES = 500


def euler_characteristic(vertices, faces) -> int:
    """V - E + F over referenced vertices (2 - 2g per closed component)."""
    f = np.asarray(faces, dtype=np.int64)
    edges, _ = _mesh.edge_face_counts(f)
    return int(len(np.unique(f)) - len(edges) + len(f))


def target_face_count(target_vertices: int, chi: int) -> int:
    """Faces of a closed triangle mesh with ``target_vertices`` vertices and Euler characteristic ``chi``."""
    return int(2 * (int(target_vertices) - int(chi)))


def _meshset(vertices, faces):
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(np.ascontiguousarray(vertices, dtype=np.float64),
                               np.ascontiguousarray(faces, dtype=np.int32)))
    return ms


def _clean(ms):
    ms.meshing_remove_duplicate_vertices()
    ms.meshing_remove_duplicate_faces()
    ms.meshing_remove_null_faces()
    ms.meshing_remove_unreferenced_vertices()


def _arrays(ms):
    m = ms.current_mesh()
    return (np.asarray(m.vertex_matrix(), dtype=np.float64).copy(),
            np.asarray(m.face_matrix(), dtype=np.int64).copy())


def _problems(vertices, faces, want) -> list[str]:
    """What is wrong with a decimated mesh compared with the wanted topology (empty if fine)."""
    if len(faces) == 0:
        return ["empty mesh"]
    t = _mesh.topology(vertices, faces)
    bad = [f"{k}={t[k]}" for k in ("non_manifold_edges", "non_manifold_vertices", "boundary_edges") if t[k]]
    for k in ("genus", "components"):
        if t[k] != want[k]:
            bad.append(f"{k}={t[k]} (input {want[k]})")
    if not _mesh.is_consistently_oriented(faces):
        bad.append("inconsistent orientation")
    return bad


# Settings tried in turn; later ones trade a little accuracy for robustness. ``pre``:
# VTK pre-decimation first (only for inputs well above PRE_DECIMATION_FACES).
PRE_DECIMATION_FACES = 10_000
_ATTEMPTS = (
    {"name": "vtk pre-decimation + quadric", "stages": 1, "qualitythr": 0.3, "planarquadric": True, "pre": True},
    {"name": "quadric", "stages": 1, "qualitythr": 0.3, "planarquadric": True},
    {"name": "two-stage quadric", "stages": 2, "qualitythr": 0.3, "planarquadric": True},
    {"name": "two-stage quadric, quality 0.5, no planar", "stages": 2, "qualitythr": 0.5, "planarquadric": False},
)


def _pre_decimate(vertices, faces, target_faces):
    """VTK ``vtkDecimatePro`` with topology preservation (no splitting, no boundary deletion)."""
    from vtkmodules.vtkFiltersCore import vtkDecimatePro

    pro = vtkDecimatePro()
    pro.SetInputData(_mesh.to_polydata(vertices, faces))
    pro.SetTargetReduction(1.0 - float(target_faces) / len(faces))
    pro.PreserveTopologyOn()
    pro.SplittingOff()
    pro.BoundaryVertexDeletionOff()
    pro.Update()
    return _mesh.from_polydata(pro.GetOutput())


def decimate(vertices, faces, target_vertices: int = DEFAULT_TARGET_VERTICES, *,
             preserve_normal: bool = True, optimal_placement: bool = True,
             planar_weight: float = 0.001, pre_decimate: bool = True, return_info: bool = False):
    """Quadric-edge-collapse a closed manifold surface to about ``target_vertices`` vertices.

    The input is cleaned first (duplicate vertices/faces, null faces, unreferenced
    vertices); the face target is ``F = 2 (target_vertices - chi)``.  The output is
    checked to be watertight, edge/vertex-manifold, consistently and outward oriented,
    with the input's genus and number of components; otherwise the next of a few
    safer settings is tried, and ``RuntimeError`` raised if none passes. Inputs with
    at least ``2 * max(PRE_DECIMATION_FACES, 10 * target faces)`` faces are first
    pre-decimated by VTK (see the module docstring) unless ``pre_decimate`` is False;
    the MeshLab-only settings are the fallback.

    Returns ``(vertices, faces)`` (float64 mm, int64, counter-clockwise from outside),
    plus an ``info`` dict (target faces, attempt used, seconds, input topology) if
    ``return_info``.
    """
    t0 = time.perf_counter()
    ms = _meshset(vertices, faces)
    _clean(ms)
    v_in, f_in = _arrays(ms)
    want = _mesh.topology(v_in, f_in)
    if want["boundary_edges"] or want["non_manifold_edges"] or want["non_manifold_vertices"]:
        raise ValueError(f"input is not a closed manifold surface: {want}")
    chi = len(np.unique(f_in)) - len(f_in) // 2   # closed: E = 3F/2, so chi = V - F/2
    # at least a tetrahedron's worth of vertices per genus-0 component
    target_vertices = max(int(target_vertices), chi + 2, 4 * want["components"])
    target_faces = target_face_count(target_vertices, chi)

    info = {"input_vertices": len(v_in), "input_faces": len(f_in), "input_topology": want,
            "euler_characteristic": chi, "target_vertices": target_vertices,
            "target_faces": target_faces, "failed_attempts": []}

    if target_faces >= len(f_in):  # nothing to do
        v_out, f_out = v_in, _mesh.orient_outward(v_in, f_in)
        info.update(attempt="none (already at or below target)", seconds=time.perf_counter() - t0)
        return (v_out, f_out, info) if return_info else (v_out, f_out)

    pre_faces = max(PRE_DECIMATION_FACES, 10 * target_faces)
    for attempt in _ATTEMPTS:
        if attempt.get("pre"):
            if not pre_decimate or len(f_in) < 2 * pre_faces:
                continue  # small input: MeshLab alone is fast enough
            try:
                ms_try = _meshset(*_pre_decimate(v_in, f_in, pre_faces))
            except Exception as exc:  # noqa: BLE001 - any VTK failure: fall back to MeshLab alone
                info["failed_attempts"].append({"attempt": attempt["name"], "problems": [repr(exc)]})
                continue
        else:
            ms_try = _meshset(v_in, f_in)
        stage_targets = [target_faces]
        if attempt["stages"] == 2:
            stage_targets = [max(target_faces, min(len(f_in) // 2, 8 * target_faces)), target_faces]
        for tf in stage_targets:
            ms_try.meshing_decimation_quadric_edge_collapse(
                targetfacenum=int(tf), qualitythr=attempt["qualitythr"],
                preserveboundary=False, preservenormal=preserve_normal,
                preservetopology=True, optimalplacement=optimal_placement,
                planarquadric=attempt["planarquadric"], planarweight=planar_weight,
                qualityweight=False, autoclean=True)
            _clean(ms_try)
        v_out, f_out = _arrays(ms_try)
        if not _mesh.is_consistently_oriented(f_out) and len(f_out):
            ms_try.meshing_re_orient_faces_coherently()
            v_out, f_out = _arrays(ms_try)
        problems = _problems(v_out, f_out, want)
        if not problems:
            f_out = _mesh.orient_outward(v_out, f_out)
            info.update(attempt=attempt["name"], vertices=len(v_out), faces=len(f_out),
                        seconds=time.perf_counter() - t0)
            return (v_out, f_out, info) if return_info else (v_out, f_out)
        info["failed_attempts"].append({"attempt": attempt["name"], "problems": problems})
    raise RuntimeError(f"decimation to {target_faces} faces failed the topology checks: {info['failed_attempts']}")


def decimation_error(full, decimated, density_per_mm2: float = 1.0) -> dict:
    """Symmetric surface distance (mm) between the full and the decimated mesh.

    ``full`` and ``decimated`` are ``(vertices, faces)`` pairs; returns
    ``mesh.hausdorff``'s dict: ``max`` (symmetric Hausdorff), ``mean``,
    ``a_to_b_max`` (full -> decimated) and ``b_to_a_max``.
    """
    return _mesh.hausdorff(full, decimated, density_per_mm2=density_per_mm2)
