"""Bone material from the CT: quadrature, HU sampling, the density-modulus law, binning."""
from __future__ import annotations

import math

import numpy as np
import pytest
import SimpleITK as sitk

from vertebraflow.fe import material as mat
from vertebraflow.meshing.tetmesh import tetrahedralize
from vertebraflow.geometry.mesh import from_polydata

from conftest import INGEST, LUMBAR_DICOM, POINTS_PER_EDGE, material_law, schema_material


@pytest.fixture(scope="module")
def lumbar_ct():
    """The bundled lumbar CT (HU, its own geometry), cropped around L3's body to stay small."""
    from vertebraflow.io.dicom import read_series

    image, _ = read_series(LUMBAR_DICOM, **INGEST)
    size = image.GetSize()
    return image[size[0] // 2 - 60: size[0] // 2 + 60, size[1] // 2 - 40: size[1] // 2 + 80, :]


def ball_tets(centre, radius=12.0):
    """TetGen tets of a sphere (a real quality mesh, about a thousand tets)."""
    from vtkmodules.vtkFiltersSources import vtkSphereSource

    s = vtkSphereSource()
    s.SetCenter(*centre)
    s.SetRadius(radius)
    s.SetThetaResolution(24)
    s.SetPhiResolution(16)
    s.Update()
    v, f = from_polydata(s.GetOutput())
    return tetrahedralize(v, f, quality=1.5)


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_quadrature_is_exact_to_degree_2n_minus_1(n):
    bary, w = mat.tet_quadrature(n)
    assert len(w) == n ** 3 and np.all(w > 0) and w.sum() == pytest.approx(1.0, abs=1e-14)
    assert np.all(bary >= 0) and np.allclose(bary.sum(axis=1), 1.0)
    x, y, z = bary[:, 1], bary[:, 2], bary[:, 3]
    for a in range(2 * n):
        for b in range(2 * n - a):
            for c in range(2 * n - a - b):
                # mean of x^a y^b z^c over the unit tetrahedron: 6 a! b! c! / (a+b+c+3)!
                exact = 6 * math.factorial(a) * math.factorial(b) * math.factorial(c) / math.factorial(a + b + c + 3)
                assert (w * x ** a * y ** b * z ** c).sum() == pytest.approx(exact, rel=1e-12, abs=1e-15), (a, b, c)
    beyond = 6 * math.factorial(2 * n) / math.factorial(2 * n + 3)  # x^(2n): one degree too many
    assert (w * x ** (2 * n)).sum() != pytest.approx(beyond, rel=1e-9)

def test_sampling_equals_simpleitk_linear_interpolation(lumbar_ct):
    """Trilinear HU at patient points: SimpleITK's own resampler at the same points."""
    nodes, tets = ball_tets(lumbar_ct.TransformContinuousIndexToPhysicalPoint(
        [s / 2 for s in lumbar_ct.GetSize()]))
    pts = nodes[tets].mean(axis=1)[:200]
    ours = mat.sample_hu(lumbar_ct, pts)
    ref = np.array([lumbar_ct.EvaluateAtPhysicalPoint(tuple(p), sitk.sitkLinear) for p in pts])
    np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-3)


@pytest.mark.parametrize("hu", [150.0, 400.0, 1200.0])
def test_uniform_phantom_gives_the_law(lumbar_ct, hu):
    """A phantom of one HU, on the real CT's grid: every element gets E = 4730 (0.0008 HU / 0.6)^1.56."""
    phantom = sitk.Image(lumbar_ct.GetSize(), sitk.sitkFloat32)
    phantom.CopyInformation(lumbar_ct)
    phantom += hu
    nodes, tets = ball_tets(phantom.TransformContinuousIndexToPhysicalPoint([s / 2 for s in phantom.GetSize()]))
    out = mat.map_material(nodes, tets, phantom, material_law(), points_per_edge=POINTS_PER_EDGE)
    rho = 0.0008 * hu / 0.6
    np.testing.assert_allclose(out["hu"], hu, rtol=1e-6)
    np.testing.assert_allclose(out["density_g_cm3"], rho, rtol=1e-6)
    np.testing.assert_allclose(out["modulus_mpa"], 4730.0 * rho ** 1.56, rtol=1e-6)
    assert out["floored"].max() == 0


def test_floor_cap_and_cortical_law():
    law = material_law()
    assert law.density([-500.0, 0.0])[0] == law.min_density_g_cm3 == law.density([-500.0, 0.0])[1]
    assert law.modulus(law.density([-500.0]))[0] == pytest.approx(4730 * 0.01 ** 1.56)
    assert law.modulus([5.0])[0] == 17000.0  # the cap
    cortical = material_law(cortical_threshold_g_cm3=1.0, cortical_coefficient_mpa=10000.0, cortical_exponent=2.0,
                            max_modulus_mpa=None)
    np.testing.assert_allclose(cortical.modulus([0.5, 1.5]), [4730 * 0.5 ** 1.56, 10000 * 1.5 ** 2])
    with pytest.raises(mat.MaterialError, match="ash_to_apparent = 0"):
        material_law(ash_fraction=0.0)
    from_cfg = mat.MaterialLaw.from_config(
        schema_material({"law": {"coefficient_mpa": 2000}, "calibration": {"intercept_g_cm3": 0.1}}))
    assert (from_cfg.coefficient_mpa, from_cfg.exponent, from_cfg.intercept_g_cm3) == (2000.0, 1.56, 0.1)


def test_mapping_does_not_depend_on_how_the_ct_is_sliced(lumbar_ct, tmp_path):
    """The same voxels stored as sagittal instead of axial slices (written and read back
    as NIfTI) give the same moduli; a half-voxel shift of the grid does not."""
    sagittal = sitk.PermuteAxes(lumbar_ct, [2, 0, 1])  # slices along x: sagittal
    sitk.WriteImage(sagittal, str(tmp_path / "sagittal.nii.gz"))
    sagittal = sitk.ReadImage(str(tmp_path / "sagittal.nii.gz"))
    assert sagittal.GetSize() == tuple(lumbar_ct.GetSize()[i] for i in (2, 0, 1))
    assert not np.allclose(sagittal.GetDirection(), lumbar_ct.GetDirection())
    centre = lumbar_ct.TransformContinuousIndexToPhysicalPoint([s / 2 for s in lumbar_ct.GetSize()])
    nodes, tets = ball_tets(centre, radius=20.0)
    axial = mat.map_material(nodes, tets, lumbar_ct, material_law(), points_per_edge=POINTS_PER_EDGE)
    other = mat.map_material(nodes, tets, sagittal, material_law(), points_per_edge=POINTS_PER_EDGE)
    assert np.ptp(axial["modulus_mpa"]) > 100  # real bone and soft tissue, not a flat field
    np.testing.assert_allclose(other["modulus_mpa"], axial["modulus_mpa"], rtol=1e-5)
    np.testing.assert_allclose(other["density_g_cm3"], axial["density_g_cm3"], rtol=1e-5)
    shifted = sitk.Image(lumbar_ct)
    shifted.SetOrigin(tuple(np.asarray(lumbar_ct.GetOrigin()) + 0.5 * np.asarray(lumbar_ct.GetSpacing())))
    moved = mat.map_material(nodes, tets, shifted, material_law(), points_per_edge=POINTS_PER_EDGE)
    assert np.abs(moved["modulus_mpa"] / axial["modulus_mpa"] - 1).max() > 0.01


def test_carry_material_keeps_or_conserves_mass():
    rho, e = np.array([0.2, 0.4]), np.array([4730 * 0.2 ** 1.56, 4730 * 0.4 ** 1.56])
    v0, v1 = np.array([1.0, 2.0]), np.array([8.0, 2.0])
    same = mat.carry_material(rho, e, v0, v1, material_law(), conserve_mass=False)
    np.testing.assert_array_equal(same[0], rho)
    np.testing.assert_array_equal(same[1], e)
    r2, e2 = mat.carry_material(rho, e, v0, v1, material_law(), conserve_mass=True)
    np.testing.assert_allclose(r2 * v1, rho * v0)  # each element keeps its mass
    np.testing.assert_allclose(e2, 4730 * r2 ** 1.56)
    with pytest.raises(mat.MaterialError, match="non-positive volume"):
        mat.carry_material(rho, e, v0, np.array([1.0, -1.0]), material_law(), conserve_mass=True)


def test_binning_bounds_the_error_and_keeps_the_mass():
    rng = np.random.default_rng(0)
    e = np.exp(rng.uniform(np.log(5), np.log(8000), 5000))
    rho = (e / 4730) ** (1 / 1.56)
    vol = rng.uniform(0.1, 2.0, len(e))
    idx, table = mat.bin_materials(e, rho, vol, n_bins=40, spacing="log")
    assert len(table) <= 40 and idx.min() == 0 and idx.max() == len(table) - 1
    assert sum(t["elements"] for t in table) == len(e)
    ratio = (8000 / 5) ** (1 / 40)  # one log step
    be = np.array([t["modulus_mpa"] for t in table])[idx]
    assert np.all(be / e <= ratio * (1 + 1e-12)) and np.all(e / be <= ratio * (1 + 1e-12))
    mass = sum(t["density_g_cm3"] * t["volume_mm3"] for t in table)
    assert mass == pytest.approx((rho * vol).sum(), rel=1e-12)
    assert [t["modulus_mpa"] for t in table] == sorted(t["modulus_mpa"] for t in table)
    one, t1 = mat.bin_materials(np.full(10, 300.0), np.full(10, 0.2), np.ones(10), n_bins=5, spacing="log")
    assert len(t1) == 1 and t1[0]["modulus_mpa"] == pytest.approx(300.0)
