"""Decimate a closed surface to a few hundred vertices, keeping it closed, manifold and its genus.

MeshLab's quadric edge collapse (Garland & Heckbert, with topology preservation,
normal-flip prevention, optimal vertex placement and planar quadrics) through pymeshlab
makes the last step. The face target follows from the vertex target by Euler's formula:
a closed triangle mesh has ``E = 3F/2`` and ``V - E + F = chi``, so ``F = 2 (V - chi)``;
for one component of genus g, ``chi = 2 - 2g`` and ``F = 2V + 4(g - 1)``.  MeshLab stops
at exactly that face count, so a closed result has exactly the target vertex count.
The result is checked (``mesh.topology``) and the decimation retried with safer
settings if it is not a closed, manifold, consistently oriented surface of the input's
genus and component count.

Large inputs (at least twice ``max(PRE_DECIMATION_FACES, 4 x target faces)`` faces) are
first reduced to that many faces by fast-simplification (pyvista's wrapper of Sp4cerat's
Fast-Quadric-Mesh-Simplification: fast, but no topology guarantee); the intermediate is
checked like the result, then MeshLab's topology-preserving collapse goes to the target.
That is several times faster than MeshLab alone at the same error (docs/tuning.md,
"Decimation"; benchmarks/bench_decimate.py). fast-simplification straight to the target
is not used: it can miss the exact face count and leave non-manifold edges. A broken
first stage is retried at 4x the face count, then replaced by ``vtkDecimatePro``
(topology-preserving, slower), then by the MeshLab-only settings.
"""
from __future__ import annotations

import time

import fast_simplification
import numpy as np
from vtkmodules.vtkFiltersCore import vtkDecimatePro

from vertebraflow.geometry import mesh as _mesh
from vertebraflow.meshing.errors import MeshingError

#: This stage's columns of the cohort table ``mesh_comparison.tsv``: (column, key of ``decimated.json``).
TABLE_FIELDS = (("decimated_vertices", "vertices"), ("decimated_faces", "faces"),
                ("decimated_hausdorff_max_mm", "hausdorff_max_mm"), ("decimated_hausdorff_mean_mm", "hausdorff_mean_mm"))


def euler_characteristic(vertices, faces) -> int:
    """V - E + F over referenced vertices (2 - 2g per closed component)."""
    f = np.asarray(faces, dtype=np.int64)
    edges, _ = _mesh.edge_face_counts(f)
    return int(len(np.unique(f)) - len(edges) + len(f))


def target_face_count(target_vertices: int, chi: int) -> int:
    """Faces of a closed triangle mesh with ``target_vertices`` vertices and Euler characteristic ``chi``."""
    return int(2 * (int(target_vertices) - int(chi)))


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


# Settings tried in turn; later ones trade speed or a little accuracy for robustness.
# ``pre``: first stage down to the pre-decimation face count (only for inputs with at
# least twice that many faces): fast-simplification, else VTK's DecimatePro.
PRE_DECIMATION_FACES = 4_000
_ATTEMPTS = (
    {"name": "fast-simplification + quadric", "stages": 1, "qualitythr": 0.3, "planarquadric": True,
     "pre": "fast-simplification"},
    # fast-simplification can pinch a thin handle at one face count and not at a
    # larger one (docs/tuning.md)
    {"name": "fast-simplification x4 + quadric", "stages": 1, "qualitythr": 0.3, "planarquadric": True,
     "pre": "fast-simplification", "pre_scale": 4},
    {"name": "vtk pre-decimation + quadric", "stages": 1, "qualitythr": 0.3, "planarquadric": True, "pre": "vtk"},
    {"name": "quadric", "stages": 1, "qualitythr": 0.3, "planarquadric": True},
    {"name": "two-stage quadric", "stages": 2, "qualitythr": 0.3, "planarquadric": True},
    {"name": "two-stage quadric, quality 0.5, no planar", "stages": 2, "qualitythr": 0.5, "planarquadric": False},
)
PRE_DECIMATORS = ("fast-simplification", "vtk")


def _fast_simplify(vertices, faces, target_faces):
    """fast-simplification's quadric collapse (fast, but no topology guarantee: checked by the caller)."""
    v, f = fast_simplification.simplify(np.ascontiguousarray(vertices, dtype=np.float64),
                                        np.ascontiguousarray(faces, dtype=np.int32),
                                        target_count=int(target_faces))
    return np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64)


def _pre_decimate(vertices, faces, target_faces):
    """VTK ``vtkDecimatePro`` with topology preservation (no splitting, no boundary deletion)."""
    pro = vtkDecimatePro()
    pro.SetInputData(_mesh.to_polydata(vertices, faces))
    pro.SetTargetReduction(1.0 - float(target_faces) / len(faces))
    pro.PreserveTopologyOn()
    pro.SplittingOff()
    pro.BoundaryVertexDeletionOff()
    pro.Update()
    return _mesh.from_polydata(pro.GetOutput())


#: first-stage decimator of each ``pre_decimate`` name
_PRE = {"fast-simplification": _fast_simplify, "vtk": _pre_decimate}


def decimate(vertices, faces, target_vertices: int, **options):
    """Quadric-edge-collapse a closed manifold surface to ``target_vertices`` vertices ->
    ``(vertices, faces)`` (float64 mm in the input's frame, int64, counter-clockwise from
    outside); the keywords and checks are :func:`decimate_with_info`'s."""
    v_out, f_out, _ = decimate_with_info(vertices, faces, target_vertices, **options)
    return v_out, f_out


def decimate_with_info(vertices, faces, target_vertices: int, *, preserve_normal: bool = True,
                       optimal_placement: bool = True, planar_weight: float = 0.001,
                       pre_decimate: bool | str = True):
    """:func:`decimate`, and what it did -> ``(vertices, faces, info)``.

    The input is cleaned first (duplicate vertices/faces, null faces, unreferenced
    vertices); the face target is ``F = 2 (target_vertices - chi)``, which MeshLab hits
    exactly, so the output has exactly ``target_vertices`` vertices (raised to at least
    a tetrahedron per component).  The output is checked to be watertight,
    edge/vertex-manifold, consistently and outward oriented, with the input's genus and
    number of components; otherwise the next of a few safer settings is tried, and
    ``MeshingError`` raised if none passes. Inputs with at least
    ``2 * max(PRE_DECIMATION_FACES, 4 * target faces)`` faces are first pre-decimated
    (see the module docstring): ``pre_decimate=True`` tries fast-simplification, then
    VTK; ``"fast-simplification"`` or ``"vtk"`` only that one; ``False`` none (MeshLab
    alone). The MeshLab-only settings are always the last fallback. ``info``: target
    faces, attempt used, failed attempts, seconds, input topology.
    """
    pre_allowed = _pre_decimators(pre_decimate)
    t0 = time.perf_counter()
    v_in, f_in, want, info = _cleaned_input(vertices, faces, target_vertices)
    target_faces = info["target_faces"]
    if target_faces >= len(f_in):  # nothing to do
        info.update(attempt="none (already at or below target)", seconds=time.perf_counter() - t0)
        return v_in, _mesh.orient_outward(v_in, f_in), info
    pre_faces = max(PRE_DECIMATION_FACES, 4 * target_faces)
    info["pre_decimation_faces"] = pre_faces
    collapse = {"preservenormal": preserve_normal, "optimalplacement": optimal_placement, "planarweight": planar_weight}
    for attempt in _ATTEMPTS:
        ms_try = _attempt_start(attempt, v_in, f_in, want, pre_allowed, pre_faces, info)
        if ms_try is None:
            continue
        v_out, f_out = _collapse(ms_try, attempt, target_faces, len(f_in), collapse)
        problems = _problems(v_out, f_out, want)
        if not problems:
            f_out = _mesh.orient_outward(v_out, f_out)
            info.update(attempt=attempt["name"], vertices=len(v_out), faces=len(f_out),
                        seconds=time.perf_counter() - t0)
            return v_out, f_out, info
        info["failed_attempts"].append({"attempt": attempt["name"], "problems": problems})
    raise MeshingError(f"decimation to {target_faces} faces failed the topology checks: {info['failed_attempts']}")


def _pre_decimators(pre_decimate):
    """The first-stage decimators ``pre_decimate`` allows (True: all, False: none, or one name)."""
    if pre_decimate is True:
        return set(PRE_DECIMATORS)
    if not pre_decimate:
        return set()
    if pre_decimate in PRE_DECIMATORS:
        return {pre_decimate}
    raise ValueError(f"pre_decimate must be a bool or one of {PRE_DECIMATORS}, not {pre_decimate!r}")


def _cleaned_input(vertices, faces, target_vertices):
    """The cleaned input, its topology (what the result must keep) and the start of ``info``
    with the face target; refuses an input that is not a closed manifold."""
    ms = _mesh.meshset(vertices, faces)
    _clean(ms)
    v_in, f_in = _arrays(ms)
    want = _mesh.meshset_topology(ms)
    if want["boundary_edges"] or want["non_manifold_edges"] or want["non_manifold_vertices"]:
        raise ValueError(f"input is not a closed manifold surface: {want}")
    # cleaned, so every vertex is referenced; closed: E = 3F/2, so chi = V - F/2
    chi = len(v_in) - len(f_in) // 2
    # at least a tetrahedron's worth of vertices per genus-0 component
    target_vertices = max(int(target_vertices), chi + 2, 4 * want["components"])
    info = {"input_vertices": len(v_in), "input_faces": len(f_in), "input_topology": want,
            "euler_characteristic": chi, "target_vertices": target_vertices,
            "target_faces": target_face_count(target_vertices, chi), "failed_attempts": []}
    return v_in, f_in, want, info


def _attempt_start(attempt, v_in, f_in, want, pre_allowed, pre_faces, info):
    """The MeshLab mesh an attempt collapses: the input, or its checked pre-decimation;
    None when the attempt does not apply (small input, decimator not allowed) or its
    first stage failed (recorded in ``info``): an already broken intermediate is not
    handed on to MeshLab."""
    pre = attempt.get("pre")
    if not pre:
        return _mesh.meshset(v_in, f_in)
    pre_target = pre_faces * attempt.get("pre_scale", 1)
    if pre not in pre_allowed or len(f_in) < 2 * pre_target:
        return None  # small input: MeshLab alone is fast enough
    try:
        v_pre, f_pre = _PRE[pre](v_in, f_in, pre_target)
    except Exception as exc:  # noqa: BLE001 - any first-stage failure: next attempt
        info["failed_attempts"].append({"attempt": attempt["name"], "problems": [repr(exc)]})
        return None
    ms_try = _mesh.meshset(v_pre, f_pre)
    _clean(ms_try)
    problems = _problems(*_arrays(ms_try), want)
    if problems:
        info["failed_attempts"].append({"attempt": attempt["name"], "stage": pre, "problems": problems})
        return None
    return ms_try


def _collapse(ms_try, attempt, target_faces, input_faces, collapse):
    """MeshLab's topology-preserving quadric collapse to the target (in one or two stages),
    re-oriented coherently if needed -> ``(vertices, faces)``."""
    stage_targets = [target_faces]
    if attempt["stages"] == 2:
        stage_targets = [max(target_faces, min(input_faces // 2, 8 * target_faces)), target_faces]
    for tf in stage_targets:
        ms_try.meshing_decimation_quadric_edge_collapse(
            targetfacenum=int(tf), qualitythr=attempt["qualitythr"],
            preserveboundary=False, preservenormal=collapse["preservenormal"],
            preservetopology=True, optimalplacement=collapse["optimalplacement"],
            planarquadric=attempt["planarquadric"], planarweight=collapse["planarweight"],
            qualityweight=False, autoclean=True)
        _clean(ms_try)
    v_out, f_out = _arrays(ms_try)
    if not _mesh.is_consistently_oriented(f_out) and len(f_out):
        ms_try.meshing_re_orient_faces_coherently()
        v_out, f_out = _arrays(ms_try)
    return v_out, f_out
