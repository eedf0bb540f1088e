"""cdt.engine: fTetWild (pytetwild) oriented, run out of the working directory, and
used automatically where TetGen fails on a surface."""
from __future__ import annotations

import os

import numpy as np
import pytest

from vertebraflow import io

from vertebraflow.geometry import mesh

from vertebraflow.geometry.tets import boundary_surface, tet_volumes
from vertebraflow.meshing import tetmesh
from vertebraflow.meshing.errors import MeshingError
from vertebraflow.geometry.mesh import from_polydata


def sphere(centre, radius, res=24):
    from vtkmodules.vtkFiltersSources import vtkSphereSource

    s = vtkSphereSource()
    s.SetCenter(*centre)
    s.SetRadius(radius)
    s.SetThetaResolution(res)
    s.SetPhiResolution(res)
    s.Update()
    return from_polydata(s.GetOutput())


def overlapping_spheres():
    """Two spheres that cut through each other: one self-intersecting 'surface', which
    TetGen refuses and fTetWild fills (their union)."""
    (v1, f1), (v2, f2) = sphere((0.0, 0.0, 0.0), 10.0), sphere((8.0, 0.0, 0.0), 10.0)
    return np.vstack([v1, v2]), np.vstack([f1, f2 + len(v1)])


def test_tetwild_tets_are_positive_and_leave_no_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    v, f = sphere((5.0, -3.0, 100.0), 10.0)
    nodes, tets = tetmesh.tetrahedralize_tetwild(v, f, edge_length_mm=3.0)
    assert os.listdir(tmp_path) == []  # no __tracked_surface.stl here
    vol = tet_volumes(nodes, tets)
    assert (vol > 0).all()
    assert vol.sum() == pytest.approx(mesh.signed_volume(v, f), rel=0.02)
    bv, bf = boundary_surface(nodes, tets)
    assert mesh.hausdorff((bv, bf), (v, f))["max"] < 0.5  # within fTetWild's envelope of the input


@pytest.mark.slow
def test_tetgen_failure_falls_back_to_tetwild():
    v, f = overlapping_spheres()
    with pytest.raises(MeshingError, match="TetGen failed"):
        tetmesh.tetrahedralize(v, f)  # TetGen really fails here
    nodes, tets, used, error = tetmesh.tetrahedralize_surface(v, f, engine="tetgen", tetwild_edge_length_mm=3.0)
    assert used == "tetwild" and "TetGen" in error
    assert (tet_volumes(nodes, tets) > 0).all()
    # the union of two r=10 spheres 8 mm apart: 2 * 4/3 pi r^3 - lens
    r, d = 10.0, 8.0
    lens = np.pi * (4 * r + d) * (2 * r - d) ** 2 / 12
    assert tet_volumes(nodes, tets).sum() == pytest.approx(2 * 4 / 3 * np.pi * r ** 3 - lens, rel=0.03)
    ok = tetmesh.tetrahedralize_surface(*sphere((0.0, 0.0, 0.0), 10.0), engine="tetgen")
    assert ok[2:] == ("tetgen", None)
    with pytest.raises(ValueError, match="cdt.engine = 'gmsh'"):
        tetmesh.tetrahedralize_surface(v, f, engine="gmsh")


@pytest.mark.slow
def test_workflow_says_which_engine_ran(workflow_run):
    for level in ["L1", "T12"]:
        stats = io.read_json(workflow_run / "results" / "standard" / level / "cdt.json")
        assert stats["engine"] == stats["engine_requested"] == "tetgen" and stats["tetgen_error"] is None
