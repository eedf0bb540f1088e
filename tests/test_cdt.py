"""Tests of the constrained-Delaunay branch (contour cloud -> surface -> tets).

Geometry is checked against the image itself (SimpleITK's index <-> physical
transform, the mask voxels) and against a reference surface made independently
here with VTK's discrete flying edges, never against the module's own helpers.
"""
from pathlib import Path

import numpy as np
import pytest
import SimpleITK as sitk
from scipy import ndimage
from scipy.spatial import cKDTree

from vertebraflow.meshing import cdt

from vertebraflow.geometry import mesh

from vertebraflow.geometry.tets import boundary_faces, boundary_surface, dihedral_angles, orient_tets, tet_quality, tet_volumes
from vertebraflow.meshing import tetmesh

from conftest import schema_default

LABELS = Path(__file__).resolve().parents[1] / "data" / "ct" / "lumbar_ct_labels.nii.gz"
L3 = 29


# ----------------------------------------------------------------------------- masks
def label_mask(label=L3, spacing=None, sigma=1.5, margin=3):
    """Binary mask of one reference label, cropped; optionally resampled like real masks.

    Resampling goes through a Gaussian-smoothed float version of the label, linearly
    interpolated and thresholded at 0.5 (what a segmentation's mask looks like).
    """
    lab = sitk.ReadImage(str(LABELS))
    z, y, x = np.nonzero(sitk.GetArrayFromImage(lab) == label)
    lo = np.array([x.min(), y.min(), z.min()]) - margin
    hi = np.array([x.max(), y.max(), z.max()]) + margin + 1
    m = sitk.RegionOfInterest(sitk.Cast(lab == label, sitk.sitkUInt8),
                              [int(v) for v in hi - lo], [int(v) for v in lo])
    if spacing is None:
        return m
    f = sitk.SmoothingRecursiveGaussian(sitk.Cast(m, sitk.sitkFloat32), sigma)
    sp = np.array(m.GetSpacing())
    size = np.round(np.array(m.GetSize()) * sp / spacing).astype(int)
    D = np.array(m.GetDirection()).reshape(3, 3)
    origin = np.array(m.GetOrigin()) + D @ (0.5 * (spacing - sp))  # same outer extent
    r = sitk.Resample(f, [int(v) for v in size], sitk.Transform(), sitk.sitkLinear, origin.tolist(),
                      [float(spacing)] * 3, m.GetDirection(), 0.0, sitk.sitkFloat32)
    return sitk.Cast(r > 0.5, sitk.sitkUInt8)


ROT = np.radians(30.0)
CYL_R, CYL_HALF_H = 9.0, 6.0


def rotated_image(size=(32, 60, 22), spacing=(1.0, 0.5, 1.2), origin=(-20.0, 10.0, 5.0)):
    """Blank image rotated 30 deg about z with anisotropic spacing."""
    c, s = np.cos(ROT), np.sin(ROT)
    img = sitk.Image([int(v) for v in size], sitk.sitkUInt8)
    img.SetSpacing(spacing)
    img.SetOrigin(origin)
    img.SetDirection([c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0])
    return img


def cylinder_mask():
    """Cylinder (axis = patient z, flat ends need caps) in the rotated, anisotropic grid."""
    img = rotated_image()
    size = np.array(img.GetSize())
    centre = np.array(img.TransformContinuousIndexToPhysicalPoint(((size - 1) / 2).tolist()))
    k, j, i = np.meshgrid(*[np.arange(n) for n in size[::-1]], indexing="ij")
    ijk = np.stack([i, j, k], axis=-1).reshape(-1, 3).astype(float)
    D = np.array(img.GetDirection()).reshape(3, 3)
    xyz = np.array(img.GetOrigin()) + (ijk * np.array(img.GetSpacing())) @ D.T
    d = xyz - centre
    inside = (np.hypot(d[:, 0], d[:, 1]) <= CYL_R) & (np.abs(d[:, 2]) <= CYL_HALF_H)
    m = sitk.GetImageFromArray(inside.reshape(size[::-1]).astype(np.uint8))
    m.CopyInformation(img)
    return m, centre


def voxel_volume(mask):
    return float((sitk.GetArrayFromImage(mask) != 0).sum() * np.prod(mask.GetSpacing()))


def to_index(mask, points):
    return np.array([mask.TransformPhysicalPointToContinuousIndex(p.tolist()) for p in points])


def reference_surface(mask):
    """Independent surface: discrete flying edges in index space -> physical mm, smoothed."""
    from vtkmodules.util.numpy_support import numpy_to_vtk
    from vtkmodules.vtkCommonDataModel import vtkImageData
    from vtkmodules.vtkFiltersCore import vtkWindowedSincPolyDataFilter
    from vtkmodules.vtkFiltersGeneral import vtkDiscreteFlyingEdges3D

    a = np.pad((sitk.GetArrayFromImage(mask) != 0).astype(np.uint8), 1)
    img = vtkImageData()
    img.SetDimensions(a.shape[2], a.shape[1], a.shape[0])
    img.SetOrigin(-1.0, -1.0, -1.0)  # undo the padding: VTK points are (i, j, k) indices
    img.GetPointData().SetScalars(numpy_to_vtk(a.ravel(), deep=True))
    fe = vtkDiscreteFlyingEdges3D()
    fe.SetInputData(img)
    fe.SetValue(0, 1)
    sm = vtkWindowedSincPolyDataFilter()
    sm.SetInputConnection(fe.GetOutputPort())
    sm.SetNumberOfIterations(15)
    sm.SetPassBand(0.1)
    sm.NormalizeCoordinatesOn()
    sm.Update()
    v, f = mesh.from_polydata(sm.GetOutput())
    D = np.array(mask.GetDirection()).reshape(3, 3)
    v = np.array(mask.GetOrigin()) + (v * np.array(mask.GetSpacing())) @ D.T
    return v, mesh.orient_outward(v, f)


# ----------------------------------------------------------------------------- fixtures
def configured_cdt(mask):
    """build_cdt with the config's cdt values and its automatic Poisson depth."""
    return cdt.build_cdt(mask, cdt.CDTParams(**{k: schema_default("cdt", k) for k in ("edge_length_mm", "quality",
                                                                                      "engine")}))


@pytest.fixture(scope="module")
def cyl():
    m, centre = cylinder_mask()
    return m, centre, configured_cdt(m)


@pytest.fixture(scope="module")
def l3_fine():
    m = label_mask(spacing=0.5)
    return m, configured_cdt(m)


@pytest.fixture(scope="module")
def l3_coarse():
    m = label_mask(spacing=1.0)
    return m, configured_cdt(m)


# ----------------------------------------------------------------------------- 1. cloud
@pytest.mark.parametrize("which", ["cylinder", "l3_native"])
def test_contour_points_are_simpleitk_physical_points(which):
    """Back through SimpleITK, every point is a contour vertex or cap point of the grid."""
    m = cylinder_mask()[0] if which == "cylinder" else label_mask()
    a = (sitk.GetArrayFromImage(m) != 0).astype(float)
    pts, _ = cdt.contour_point_cloud(m, subdivide=1)
    idx = to_index(m, pts)
    frac_k = idx[:, 2] - np.floor(idx[:, 2])
    cap = np.isclose(frac_k, 0.5, atol=1e-6)
    contour = np.isclose(frac_k, 0.0, atol=1e-6) | np.isclose(frac_k, 1.0, atol=1e-6)
    assert np.all(cap | contour)
    # In-plane points are where the mask's linear interpolant on their slice is 0.5,
    # on a grid edge (one of col/row integral), i.e. find_contours' vertices.
    ci = idx[contour]
    padded = np.pad(a, 1)
    val = ndimage.map_coordinates(padded, (ci[:, ::-1] + 1).T, order=1)
    np.testing.assert_allclose(val, 0.5, atol=1e-6)
    on_edge = np.isclose(ci[:, :2], np.round(ci[:, :2]), atol=1e-6).any(axis=1)
    assert on_edge.all()
    # Cap points sit at pixel centres between an inside and an outside voxel.
    cp = idx[cap]
    np.testing.assert_allclose(cp[:, :2], np.round(cp[:, :2]), atol=1e-6)
    c, r = np.round(cp[:, 0]).astype(int) + 1, np.round(cp[:, 1]).astype(int) + 1
    k0 = np.floor(cp[:, 2]).astype(int) + 1
    assert np.all(padded[k0, r, c] != padded[k0 + 1, r, c])
    # ... and there is exactly one per exposed face (no cap is missing).
    exposed = np.abs(np.diff(np.pad(a, ((1, 1), (0, 0), (0, 0))), axis=0)).sum()
    assert cap.sum() == exposed


@pytest.mark.parametrize("which", ["cylinder", "l3_native", "l3_1mm"])
def test_contour_points_hug_boundary_voxels(which):
    m = {"cylinder": lambda: cylinder_mask()[0], "l3_native": label_mask,
         "l3_1mm": lambda: label_mask(spacing=1.0)}[which]()
    a = sitk.GetArrayFromImage(m) != 0
    boundary = a & ~ndimage.binary_erosion(a, border_value=0)  # has an outside 6-neighbour
    k, j, i = np.nonzero(boundary)
    ijk = np.column_stack([i, j, k]).astype(float)
    centres = np.array([m.TransformContinuousIndexToPhysicalPoint(p.tolist()) for p in ijk])
    pts, _ = cdt.contour_point_cloud(m)
    diag = float(np.linalg.norm(m.GetSpacing()))
    d_pts, _ = cKDTree(centres).query(pts)
    assert d_pts.max() <= diag + 1e-9
    # Conversely every boundary voxel has a sample on its exposed face(s): half a
    # voxel away. Without end caps the flat tops/bottoms would fail this.
    d_vox, _ = cKDTree(pts).query(centres)
    assert d_vox.max() <= 0.5 * diag + 1e-6


def test_normals_outward_and_in_physical_frame():
    m, centre = cylinder_mask()
    pts, nrm = cdt.contour_point_cloud(m)
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-9)
    d = pts - centre
    rad = np.hypot(d[:, 0], d[:, 1])
    side = np.abs(d[:, 2]) < CYL_HALF_H - 3.0
    radial = np.column_stack([d[:, 0], d[:, 1], np.zeros(len(d))]) / rad[:, None]
    err = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", nrm[side], radial[side]), -1, 1)))
    # measured 2.7 / 7.3 deg; a wrong rotation gives ~60 deg, ignoring the spacing ~11 / 25
    assert np.median(err) < 5.0 and np.percentile(err, 95) < 12.0
    top = (rad < CYL_R - 3.0) & (d[:, 2] > 0)
    bottom = (rad < CYL_R - 3.0) & (d[:, 2] < 0)
    assert top.sum() > 100 and bottom.sum() > 100
    assert np.all(nrm[top, 2] > 0.95) and np.all(nrm[bottom, 2] < -0.95)


def test_normals_point_down_the_mask_on_real_bone():
    m = label_mask(spacing=1.0)
    a = np.pad((sitk.GetArrayFromImage(m) != 0).astype(float), 2)
    pts, nrm = cdt.contour_point_cloud(m)
    step = 0.25 * min(m.GetSpacing())
    f_out = ndimage.map_coordinates(a, (to_index(m, pts + step * nrm)[:, ::-1] + 2).T, order=1)
    f_in = ndimage.map_coordinates(a, (to_index(m, pts - step * nrm)[:, ::-1] + 2).T, order=1)
    assert np.mean(f_out < f_in) > 0.97


def test_empty_mask_raises():
    with pytest.raises(ValueError):
        cdt.contour_point_cloud(rotated_image())


# ----------------------------------------------------------------------------- 2-5 on the cylinder
def test_cylinder_surface_and_tets(cyl):
    m, centre, r = cyl
    sv, sf = r.surface_vertices, r.surface_faces
    assert mesh.is_closed_manifold(sv, sf)
    nodes, tets = r.nodes, r.tets
    q = tet_quality(nodes, tets)
    assert q["inverted"] == 0 and np.all(tet_volumes(nodes, tets) > 0)
    assert q["volume_mm3"] == pytest.approx(mesh.signed_volume(sv, sf), rel=1e-6)
    assert q["volume_mm3"] == pytest.approx(voxel_volume(m), rel=0.05)
    assert q["volume_mm3"] == pytest.approx(np.pi * CYL_R**2 * 2 * CYL_HALF_H, rel=0.05)
    # the surface is where the cylinder is: radial/axial error under one voxel
    d = sv - centre
    err = np.maximum(np.hypot(d[:, 0], d[:, 1]) - CYL_R, np.abs(d[:, 2]) - CYL_HALF_H)
    assert np.abs(err).max() < float(np.linalg.norm(m.GetSpacing()))


# ----------------------------------------------------------------------------- L3 at 0.5 mm
@pytest.mark.slow
def test_l3_surface_closed_and_tets_valid(l3_fine):
    m, r = l3_fine
    st = r.stats
    sv, sf = r.surface_vertices, r.surface_faces
    assert mesh.is_closed_manifold(sv, sf)
    t = mesh.topology(sv, sf)
    assert t["components"] == 1
    q = tet_quality(r.nodes, r.tets)
    assert q["inverted"] == 0 == st["inverted"]
    assert q["volume_mm3"] == pytest.approx(mesh.signed_volume(sv, sf), rel=1e-6)
    assert q["volume_mm3"] == pytest.approx(voxel_volume(m), rel=0.05)
    # quality guards (measured: min ~3.5 deg, p1 ~22 deg, per-tet-min p1 ~15.8 deg)
    assert q["min_dihedral_deg"] > 1.0
    assert q["p1_tet_min_dihedral_deg"] > 10.0
    for key in ("points", "faces", "vertices", "tetrahedra", "seconds_point_cloud", "seconds_surface",
                "seconds_tetrahedralize", "seconds_total", "min_dihedral_deg", "p1_dihedral_deg",
                "volume_mm3"):
        assert key in st


@pytest.mark.slow
def test_l3_boundary_matches_plc_volume_and_reference_surface(l3_fine):
    m, r = l3_fine
    # the PLC given to TetGen: closed, and the tets fill exactly its volume
    pv, pf = r.plc_vertices, r.plc_faces
    assert mesh.is_closed_manifold(pv, pf)
    vol = tet_volumes(r.nodes, r.tets).sum()
    assert vol == pytest.approx(mesh.signed_volume(pv, pf), rel=1e-6)
    h = mesh.hausdorff((r.surface_vertices, r.surface_faces), reference_surface(m))
    assert h["max"] < 1.0
    assert h["mean"] < 0.1


def test_vtu_roundtrip(l3_coarse, tmp_path):
    import meshio

    from vertebraflow.io import read_ply, write_ply, write_vtu

    _, r = l3_coarse
    # written as the cdt stage writes cdt.vtu and cdt_surface.ply (stages.mesh.cdt)
    write_vtu(tmp_path / "cdt.vtu", r.nodes, r.tets)
    write_ply(tmp_path / "cdt_surface.ply", r.surface_vertices, r.surface_faces,
              normals=mesh.vertex_normals(r.surface_vertices, r.surface_faces))
    got = meshio.read(tmp_path / "cdt.vtu")
    np.testing.assert_array_equal(got.cells_dict["tetra"], r.tets)
    np.testing.assert_allclose(got.points, r.nodes, rtol=0, atol=0)
    # orientation kept: every tet read back has the positive volume it was built with
    np.testing.assert_array_equal(tet_volumes(got.points, got.cells_dict["tetra"]), tet_volumes(r.nodes, r.tets))
    v, f = read_ply(tmp_path / "cdt_surface.ply")
    np.testing.assert_array_equal(f, r.surface_faces)
    np.testing.assert_allclose(v, r.surface_vertices)


def test_l3_1mm_tets_valid_without_slivers(l3_coarse):
    # On the 1 mm staircase cloud a point weight of 100 gave 0.1-0.5 deg slivers
    # (real L3/L5); the grid-dependent default (10 here) keeps them away.
    m, r = l3_coarse
    st = r.stats
    assert st["point_weight"] == 10.0 and st["poisson_depth"] == 7
    assert mesh.is_closed_manifold(r.surface_vertices, r.surface_faces)
    q = tet_quality(r.nodes, r.tets)
    assert q["inverted"] == 0
    assert q["volume_mm3"] == pytest.approx(voxel_volume(m), rel=0.05)
    assert q["min_dihedral_deg"] > 1.0
    assert q["p1_dihedral_deg"] > 10.0 and q["p1_tet_min_dihedral_deg"] > 10.0
    # Only the mean: this smoothed label keeps a one-voxel process tip that depth 7
    # rounds off by ~3.2 mm whatever the point weight (10, 30 or 100)
    h = mesh.hausdorff((r.surface_vertices, r.surface_faces), reference_surface(m))
    assert h["mean"] < 0.1  # measured 0.063


# ----------------------------------------------------------------------------- small units
CORNER = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])


def test_dihedral_angles_known_tets():
    d = np.sort(dihedral_angles(CORNER, [[0, 1, 2, 3]])[0])
    np.testing.assert_allclose(d, [np.degrees(np.arccos(1 / np.sqrt(3)))] * 3 + [90.0] * 3)
    reg = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1.0]])
    np.testing.assert_allclose(dihedral_angles(reg, [[0, 1, 2, 3], [0, 2, 1, 3]]),
                               np.degrees(np.arccos(1 / 3)))


def test_orientation_and_inverted_count():
    tets = np.array([[0, 1, 2, 3], [0, 2, 1, 3]])
    q = tet_quality(CORNER, tets)
    assert q["inverted"] == 1 and q["volume_mm3"] == pytest.approx(0.0)
    fixed, swapped, degenerate = orient_tets(CORNER, tets)
    assert (swapped, degenerate) == (1, 0)
    np.testing.assert_allclose(tet_volumes(CORNER, fixed), [1 / 6, 1 / 6])
    flat = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.0]])
    assert tet_quality(flat, [[0, 1, 2, 3]])["inverted"] == 1


def test_boundary_faces_outward():
    nodes = np.vstack([CORNER, [[1, 1, 1.0]]])
    tets = np.array([[0, 1, 2, 3], [1, 2, 3, 4]])
    tets, _, _ = orient_tets(nodes, tets)
    bf = boundary_faces(tets)
    assert len(bf) == 6  # the shared face (1, 2, 3) is interior
    assert not any(set(f) == {1, 2, 3} for f in bf.tolist())
    assert mesh.is_closed_manifold(nodes, bf)
    assert mesh.signed_volume(nodes, bf) == pytest.approx(tet_volumes(nodes, tets).sum())


def test_tetrahedralize_box_preserves_volume():
    # a 10 x 6 x 4 mm box made of 12 triangles, CCW from outside
    v = np.array([[x, y, z] for x in (0, 10) for y in (0, 6) for z in (0, 4)], dtype=float)
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    assert mesh.signed_volume(v, f) == pytest.approx(240.0)
    nodes, tets = tetmesh.tetrahedralize(v, f, quality=1.2, max_volume=1.0)
    q = tet_quality(nodes, tets)
    assert q["inverted"] == 0 and q["tetrahedra"] > 240
    assert q["volume_mm3"] == pytest.approx(240.0, rel=1e-9)
    bv, bf = boundary_surface(nodes, tets)
    assert mesh.is_closed_manifold(bv, bf)
    assert mesh.signed_volume(bv, bf) == pytest.approx(240.0, rel=1e-9)


def test_auto_poisson_depth_follows_cell_size():
    # finest cell 1.1 * extent / 2**depth must not exceed the given length
    pts = np.array([[0.0, 0.0, 0.0], [93.0, 40.0, 20.0]])
    assert cdt.auto_poisson_depth(pts, 1.0) == 7   # 102.3 / 128 = 0.80 mm
    assert cdt.auto_poisson_depth(pts, 0.5) == 8   # 0.40 mm
    assert cdt.auto_poisson_depth(pts * 1.2, 1.0) == 7  # 122.8 mm: still < 128 cells of 1 mm
    assert cdt.auto_poisson_depth(pts * 1.3, 1.0) == 8  # 133.0 mm
    assert cdt.auto_poisson_depth(pts, 0.75) == 8       # 136.4 cells


@pytest.mark.slow
def test_build_cdt_depth_follows_edge_length_not_voxel(cyl, l3_fine):
    # the depth comes from the remesh's target edge (1.2 mm by default), so a 0.5 mm
    # mask of a ~95 mm vertebra gets depth 7 like a 1 mm one (the voxel's depth 8
    # took ~3x as long for the same tets)
    m, _, r = cyl
    assert r.stats["poisson_depth"] == cdt.auto_poisson_depth(r.points, 1.2)
    assert l3_fine[1].stats["poisson_depth"] == 7
    # point weight: 100 on the fine grid (10 smoothed thin processes away), 10 on the
    # cylinder's 1.2 mm slices
    assert l3_fine[1].stats["point_weight"] == 100.0 and r.stats["point_weight"] == 10.0
    # at the automatic depth the short remesh is used; a finer depth gets the long one
    assert r.stats["remesh_iterations"] == 3 == l3_fine[1].stats["remesh_iterations"]
