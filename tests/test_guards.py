"""The fast plausibility checks give exactly the results of the plain ones, on real personalised meshes.

The references are the plain algorithms, kept here only: the interpenetration test on
every vertex in the neighbour's bounding box, and MeshLab's self-intersection test on the
whole mesh.  The meshes are the standard models kriged onto the bundled subjects and
onto a generated cohort with implausible subjects, plus vertebrae pushed into their
neighbours and surfaces folded on purpose.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from vertebraflow.geometry.mesh import enclosed, vertex_normals
from vertebraflow.io.control_points import read_points
from vertebraflow.personalisation.guards import interpenetration_depth, warnings_for
from vertebraflow.personalisation.surface_distance import TriangleSurface
from vertebraflow.personalisation.personalise import personalise_vertebrae
from vertebraflow.stages.personalise import read_standards
from vertebraflow.workflow.config import schema_defaults

# real standard models: the session's full run, unless VERTEBRAFLOW_STANDARD_FROM names a finished one
pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
LEVELS5 = ["L1", "L2", "L3", "L4", "L5"]


def reference_interpenetration(mesh_a, mesh_b):
    """Every vertex of one surface in the other's bounding box gets its signed distance; VTK's
    parity test confirms the inside ones; the deepest confirmed one counts."""
    depth = 0.0
    for (va, _), (vb, fb) in ((mesh_a, mesh_b), (mesh_b, mesh_a)):
        va, vb = np.asarray(va, dtype=np.float64), np.asarray(vb, dtype=np.float64)
        cand = va[np.all((va >= vb.min(axis=0)) & (va <= vb.max(axis=0)), axis=1)]
        if not len(cand):
            continue
        signed = TriangleSurface(vb, fb, exact=False).signed_depth(cand, vertex_normals(vb, fb))
        inside = signed < 0
        if inside.any():
            sure = enclosed(cand[inside], vb, fb)
            if sure.any():
                depth = max(depth, float(-signed[inside][sure].min()))
    return depth


def reference_self_intersections(vertices, faces):
    """MeshLab's per-face self-intersection selection on the whole mesh."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.asarray(vertices, dtype=np.float64),
                               face_matrix=np.asarray(faces, dtype=np.int32)))
    ms.compute_selection_by_self_intersections_per_face()
    return int(np.asarray(ms.current_mesh().face_selection_array()).sum())


@pytest.fixture(scope="module")
def standards(request):
    """The five lumbar standard models of a finished run (``VERTEBRAFLOW_STANDARD_FROM`` or the session's)."""
    src = os.environ.get("VERTEBRAFLOW_STANDARD_FROM")
    base = Path(src) if src else request.getfixturevalue("workflow_run")
    std = base / "results" / "standard"
    paths = {lv: {"initial": std / lv / "landmarks.csv", "surface": std / lv / "mc.ply",
                  "decimated": std / lv / "decimated.ply", "tets": std / lv / "cdt.vtu"} for lv in LEVELS5}
    return std, read_standards(LEVELS5, paths)


def cohort(std_dir):
    """The bundled subjects and a generated cohort in which every 2nd subject is implausible."""
    from make_cohort import cohort_points

    subjects = {}
    for folder in sorted((REPO / "data" / "subjects").iterdir()):
        levels = [lv for lv in LEVELS5 if (folder / f"{lv}.csv").exists()]
        subjects[folder.name] = {lv: read_points(folder / f"{lv}.csv") for lv in levels}
    subjects |= cohort_points(std_dir, LEVELS5, 6, seed=3, implausible=2)
    return subjects


def reference_rows(moved, rows):
    """The rows' interpenetration and warnings recomputed with the reference test."""
    order = list(rows)
    ref = {lv: dict(rows[lv], interpenetration_mm=0.0, interpenetration_with="") for lv in order}
    for upper, lower in zip(order, order[1:]):
        if LEVELS5.index(lower) - LEVELS5.index(upper) != 1:
            continue
        depth = reference_interpenetration(moved[upper]["surface"], moved[lower]["surface"])
        for lv, other in ((upper, lower), (lower, upper)):
            if depth >= ref[lv]["interpenetration_mm"]:
                ref[lv] |= {"interpenetration_mm": depth, "interpenetration_with": other}
    for lv in order:
        ref[lv]["warnings"] = "; ".join(warnings_for(ref[lv]))
    return ref


def test_bundled_and_implausible_subjects_get_the_same_flags_and_warnings(standards):
    std_dir, std = standards
    flagged = set()
    for subject, finals in cohort(std_dir).items():
        levels = list(finals)
        moved, rows, _ = personalise_vertebrae(subject, levels, std, finals, **schema_defaults()["kriging"])
        ref = reference_rows(moved, rows)
        for lv in levels:
            assert rows[lv]["interpenetration_mm"] == ref[lv]["interpenetration_mm"], (subject, lv)
            assert rows[lv]["interpenetration_with"] == ref[lv]["interpenetration_with"], (subject, lv)
            assert rows[lv]["warnings"] == ref[lv]["warnings"], (subject, lv)
            for part, key in (("surface", "self_intersecting_faces"), ("decimated", "self_intersecting_faces_decimated")):
                assert rows[lv][key] == reference_self_intersections(*moved[lv][part]), (subject, lv, part)
            if rows[lv]["warnings"]:
                flagged.add((subject, lv))
    # the comparison means something: stretched levels and interpenetrating neighbours are flagged
    assert {("cohort0002", "L5"), ("cohort0004", "L5"), ("cohort0006", "L5")} <= flagged
    assert any(s == "scoliosis_demo" for s, _ in flagged)


@pytest.mark.parametrize("shift_mm", [0.0, 1.5, 4.0, 9.0, 25.0])
def test_vertebrae_pushed_into_each_other_give_the_same_depth(standards, shift_mm):
    _, std = standards
    for upper, lower in zip(LEVELS5, LEVELS5[1:]):
        (va, fa), (vb, fb) = std[upper]["surface"], std[lower]["surface"]
        down = np.asarray(vb).mean(axis=0) - np.asarray(va).mean(axis=0)
        a = (np.asarray(va) + shift_mm * down / np.linalg.norm(down), fa)
        got, want = interpenetration_depth(a, (vb, fb)), reference_interpenetration(a, (vb, fb))
        assert got == want, (upper, lower, shift_mm)
        if shift_mm >= 4.0:
            assert got > 1.0


def test_a_folded_surface_gets_meshlabs_self_intersection_count(standards):
    from vertebraflow.geometry.mesh import self_intersections

    _, std = standards
    v, f = std["L3"]["surface"]
    v = np.array(v, dtype=np.float64)
    n = vertex_normals(v, f)
    centre = v[np.argmax(v[:, 2])]
    near = np.linalg.norm(v - centre, axis=1) < 4.0
    v[near] -= 12.0 * n[near]                       # a dent pushed through the opposite wall
    got = self_intersections(v, f)
    assert got == reference_self_intersections(v, f) and got > 0
