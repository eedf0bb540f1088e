"""Triangle-mesh helpers: VTK conversion, topology checks, area, volume, distances.

Meshes travel between modules as plain arrays: ``vertices`` (N, 3) float64 in patient
mm (LPS) and ``faces`` (M, 3) integer vertex indices, counter-clockwise seen from
outside (so the right-hand normal points outward and the signed volume is positive).
"""
from __future__ import annotations

import numpy as np
from vtkmodules.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray, vtk_to_numpy
from vtkmodules.vtkCommonCore import vtkDoubleArray, vtkPoints
from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkPolyData
from vtkmodules.vtkFiltersCore import vtkImplicitPolyDataDistance
from vtkmodules.vtkFiltersModeling import vtkSelectEnclosedPoints

from vertebraflow.geometry.topology import compact, cross_rows, edge_face_counts  # noqa: F401  (compact: callers of this module)


def to_polydata(vertices, faces) -> vtkPolyData:
    """Arrays -> vtkPolyData (triangles)."""
    pts = vtkPoints()
    pts.SetData(numpy_to_vtk(np.ascontiguousarray(vertices, dtype=np.float64), deep=True))
    faces = np.asarray(faces, dtype=np.int64)
    offsets = np.arange(0, 3 * len(faces) + 1, 3, dtype=np.int64)
    cells = vtkCellArray()
    cells.SetData(numpy_to_vtkIdTypeArray(offsets, deep=True),
                  numpy_to_vtkIdTypeArray(faces.ravel().copy(), deep=True))
    pd = vtkPolyData()
    pd.SetPoints(pts)
    pd.SetPolys(cells)
    return pd


def from_polydata(pd: vtkPolyData):
    """vtkPolyData of triangles -> (vertices, faces)."""
    if pd.GetNumberOfPoints() == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    vertices = vtk_to_numpy(pd.GetPoints().GetData()).astype(np.float64)
    polys = pd.GetPolys()
    conn = vtk_to_numpy(polys.GetConnectivityArray()).astype(np.int64)
    offsets = vtk_to_numpy(polys.GetOffsetsArray()).astype(np.int64)
    if len(conn) and not np.all(np.diff(offsets) == 3):
        raise ValueError("mesh has non-triangle polygons; triangulate first")
    return vertices, conn.reshape(-1, 3)


def is_watertight(faces) -> bool:
    """Closed 2-manifold edges: every edge is shared by exactly two faces."""
    if len(faces) == 0:
        return False
    _, counts = edge_face_counts(faces)
    return bool(np.all(counts == 2))


def is_consistently_oriented(faces) -> bool:
    """Every directed edge appears once: neighbouring faces agree on orientation."""
    f = np.asarray(faces, dtype=np.int64)
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    return len(np.unique(directed, axis=0)) == len(directed)


def topology(vertices, faces) -> dict:
    """MeshLab's topological measures (non-manifold edges/vertices, boundary edges, genus).

    pymeshlab is used rather than hand-written fan walking: it is the reference
    implementation MeshLab users check their meshes with.
    """
    return meshset_topology(meshset(vertices, faces))


def meshset(vertices, faces=None, normals=None):
    """A pymeshlab MeshSet holding one mesh (or a point cloud with ``normals``)."""
    import pymeshlab

    kw = {"vertex_matrix": np.ascontiguousarray(vertices, dtype=np.float64)}
    if faces is not None:
        kw["face_matrix"] = np.ascontiguousarray(faces, dtype=np.int32)
    if normals is not None:
        kw["v_normals_matrix"] = np.ascontiguousarray(normals, dtype=np.float64)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(**kw))
    return ms


def meshset_topology(ms) -> dict:
    """:func:`topology` of a pymeshlab MeshSet's current mesh (for callers that hold one)."""
    t = ms.get_topological_measures()
    return {
        "non_manifold_edges": int(t["non_two_manifold_edges"]),
        "non_manifold_vertices": int(t["non_two_manifold_vertices"]),
        "boundary_edges": int(t["boundary_edges"]),
        "components": int(t["connected_components_number"]),
        "genus": int(t["genus"]),
    }


def self_intersections(vertices, faces) -> int:
    """Faces of a triangle mesh that intersect another face of it (MeshLab's test)."""
    faces = np.asarray(faces)
    if len(faces) == 0:
        return 0
    ms = meshset(vertices, faces)
    ms.compute_selection_by_self_intersections_per_face()  # returns None; result is the selection
    return int(np.asarray(ms.current_mesh().face_selection_array()).sum())


def enclosed(points, vertices, faces):
    """Which points lie inside a closed surface: VTK's ray-parity test (``vtkSelectEnclosedPoints``)."""
    pts = vtkPoints()
    pts.SetData(numpy_to_vtk(np.ascontiguousarray(points, dtype=np.float64), deep=True))
    pd = vtkPolyData()
    pd.SetPoints(pts)
    sel = vtkSelectEnclosedPoints()
    sel.SetInputData(pd)
    sel.SetSurfaceData(to_polydata(vertices, faces))
    sel.SetCheckSurface(False)
    sel.SetTolerance(1e-6)
    sel.Update()
    return vtk_to_numpy(sel.GetOutput().GetPointData().GetArray("SelectedPoints")).astype(bool)


def is_closed_manifold(vertices, faces) -> bool:
    """Watertight, edge- and vertex-manifold, consistently oriented."""
    t = topology(vertices, faces)
    return (t["non_manifold_edges"] == 0 and t["non_manifold_vertices"] == 0
            and t["boundary_edges"] == 0 and is_consistently_oriented(faces))


def face_normals(vertices, faces, unit=False):
    """(M, 3) face normals, right-handed (outward for outward faces); length 2 x area unless ``unit``."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    a = v[f[:, 0]]
    n = cross_rows(v[f[:, 1]] - a, v[f[:, 2]] - a)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300) if unit else n


def face_areas(vertices, faces):
    """(M,) triangle areas (mm^2)."""
    return 0.5 * np.linalg.norm(face_normals(vertices, faces), axis=1)


def surface_area(vertices, faces) -> float:
    return float(face_areas(vertices, faces).sum())


def signed_volume(vertices, faces) -> float:
    """Enclosed volume (mm^3) by the divergence theorem; positive for outward faces."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    return float(np.einsum("ij,ij->i", v[f[:, 0]], cross_rows(v[f[:, 1]], v[f[:, 2]])).sum() / 6.0)


def vertex_normals(vertices, faces):
    """Area-weighted unit vertex normals (outward for outward-oriented faces)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    fn = face_normals(v, f)
    # scatter-add by bincount per axis: ~10x faster than np.add.at on 1M-face meshes
    idx = f.ravel()
    n = np.column_stack([np.bincount(idx, weights=np.repeat(fn[:, a], 3), minlength=len(v))
                         for a in range(3)]) if len(f) else np.zeros_like(v)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.where(norm > 0, norm, 1.0)


def orient_outward(vertices, faces):
    """Flip all faces if the mesh's signed volume is negative (inward normals)."""
    faces = np.asarray(faces)
    if signed_volume(vertices, faces) < 0:
        faces = faces[:, ::-1].copy()
    return faces


def _distance_filter(points, target_pd):
    # vtkImplicitPolyDataDistance gives the exact closest-point distance to triangles,
    # vectorised over a whole point array in C++.
    dist = vtkImplicitPolyDataDistance()
    dist.SetInput(target_pd)
    inp = numpy_to_vtk(np.ascontiguousarray(points, dtype=np.float64), deep=True)
    out = vtkDoubleArray()
    dist.FunctionValue(inp, out)
    return np.abs(vtk_to_numpy(out).astype(np.float64))


def random_surface_points(vertices, faces, n, seed=0):
    """``n`` area-weighted random points on a surface, deterministic for a seed -> (points, face index, barycentric)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    tri = v[f]
    area = face_areas(v, f)
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(f), size=int(n), p=area / area.sum())
    r1, r2 = rng.random(int(n)), rng.random(int(n))
    s = np.sqrt(r1)
    bary = np.c_[1 - s, s * (1 - r2), s * r2]
    points = bary[:, :1] * tri[idx, 0] + bary[:, 1:2] * tri[idx, 1] + bary[:, 2:] * tri[idx, 2]
    return points, idx, bary


def sample_surface(vertices, faces, density_per_mm2=1.0, seed=0):
    """Vertices + face centres + deterministic area-weighted random samples of a surface."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    n = int(max(1, surface_area(v, f) * density_per_mm2))
    samples, _, _ = random_surface_points(v, f, n, seed)
    return np.concatenate([v[np.unique(f)], v[f].mean(axis=1), samples])


def hausdorff(mesh_a, mesh_b, density_per_mm2=1.0):
    """Symmetric surface distance between two triangle meshes.

    Each surface is sampled (vertices, face centres, area-weighted points) and the
    point-to-surface distance to the other is taken (exact closest point on triangles).
    Returns dict with ``max`` (symmetric Hausdorff), ``mean`` (mean of both directions),
    ``a_to_b_max`` and ``b_to_a_max`` in mm.
    """
    (va, fa), (vb, fb) = mesh_a, mesh_b
    dab = _distance_filter(sample_surface(va, fa, density_per_mm2), to_polydata(vb, fb))
    dba = _distance_filter(sample_surface(vb, fb, density_per_mm2), to_polydata(va, fa))
    return {
        "max": float(max(dab.max(), dba.max())),
        "mean": float(0.5 * (dab.mean() + dba.mean())),
        "a_to_b_max": float(dab.max()),
        "b_to_a_max": float(dba.max()),
    }


def mesh_summary(vertices, faces) -> dict:
    """Counts, area, enclosed volume and topology flags, as written to the stage TSVs."""
    return {
        "vertices": int(len(vertices)),
        "faces": int(len(faces)),
        "area_mm2": surface_area(vertices, faces),
        "volume_mm3": signed_volume(vertices, faces),
        "watertight": is_watertight(faces),
        "oriented": is_consistently_oriented(faces),
        **topology(vertices, faces),
    }
