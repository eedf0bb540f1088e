"""decimate.decimate on real vertebra surfaces and synthetic shapes of known genus."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import SimpleITK as sitk

from vertebraflow.meshing import decimate as dec
from vertebraflow.meshing.errors import MeshingError
from vertebraflow.geometry import mesh
from vertebraflow.meshing import marching_cubes as surface

from conftest import MARCHING_CUBES
from oracles import point_to_surface_distance

LABELS = Path(__file__).resolve().parents[1] / "data" / "ct" / "lumbar_ct_labels.nii.gz"
L3 = 29


def label_mask(label=L3):
    mask = sitk.Cast(sitk.ReadImage(str(LABELS)) == label, sitk.sitkUInt8)
    z, y, x = np.nonzero(sitk.GetArrayViewFromImage(mask))
    lo = np.array([x.min(), y.min(), z.min()]) - 2
    hi = np.array([x.max(), y.max(), z.max()]) + 3
    return sitk.RegionOfInterest(mask, [int(s) for s in hi - lo], [int(i) for i in lo])


def smooth_resample(mask, spacing=0.5, sigma_mm=1.5):
    """Nearest-neighbour to ``spacing``, Gaussian-blurred and re-thresholded: a fine, smooth mask."""
    old = np.array(mask.GetSpacing())
    size = [int(round(n * s / spacing)) for n, s in zip(mask.GetSize(), old)]
    d = np.array(mask.GetDirection()).reshape(3, 3)
    origin = np.array(mask.GetOrigin()) + d @ ((spacing - old) / 2)
    fine = sitk.Resample(mask, size, sitk.Transform(), sitk.sitkNearestNeighbor, tuple(origin),
                         (spacing,) * 3, mask.GetDirection(), 0, sitk.sitkUInt8)
    blurred = sitk.SmoothingRecursiveGaussian(sitk.Cast(fine, sitk.sitkFloat32), sigma_mm)
    return sitk.Cast(blurred > 0.5, sitk.sitkUInt8)


def check_decimated(full, out, target, genus, components=1):
    (vf, ff), (v, f) = full, out
    assert len(v) == target, (len(v), target)  # MeshLab stops at the exact Euler face count
    t = mesh.topology(v, f)
    assert mesh.is_watertight(f) and mesh.is_consistently_oriented(f)
    assert t["non_manifold_edges"] == 0 and t["non_manifold_vertices"] == 0 and t["boundary_edges"] == 0, t
    assert t["genus"] == genus and t["components"] == components, t
    assert mesh.signed_volume(v, f) > 0
    assert dec.euler_characteristic(v, f) == dec.euler_characteristic(vf, ff)
    # no vertex appears from nowhere: every decimated vertex is close to the full surface
    assert point_to_surface_distance(v, vf, ff).max() < 4.0


@pytest.fixture(scope="module")
def l3_fine():
    """~150k-face L3 surface (0.5 mm, smoothed mask)."""
    v, f = surface.marching_cubes(smooth_resample(label_mask()), **MARCHING_CUBES)
    assert 140_000 <= len(f) <= 170_000
    return v, f


@pytest.fixture(scope="module")
def l3_coarse():
    return surface.marching_cubes(label_mask(), **MARCHING_CUBES)


def torus(big=10.0, small=3.5, spacing=0.6):
    n = int(np.ceil(2 * (big + small + 2) / spacing))
    nz = int(np.ceil(2 * (small + 2) / spacing))
    img = sitk.Image([n, n, nz], sitk.sitkUInt8)
    img.SetSpacing((spacing,) * 3)
    img.SetOrigin((-spacing * (n - 1) / 2, -spacing * (n - 1) / 2, -spacing * (nz - 1) / 2))
    k, j, i = np.meshgrid(np.arange(nz), np.arange(n), np.arange(n), indexing="ij")
    x, y, z = (np.array(img.GetOrigin())[:, None, None, None] + spacing * np.stack([i, j, k]))
    arr = ((np.hypot(x, y) - big) ** 2 + z**2 <= small**2).astype(np.uint8)
    out = sitk.GetImageFromArray(arr)
    out.CopyInformation(img)
    return surface.marching_cubes(out, **MARCHING_CUBES)


def test_target_face_count_is_euler():
    for genus in (0, 1, 3):
        assert dec.target_face_count(500, 2 - 2 * genus) == 2 * 500 + 4 * (genus - 1)


def test_l3_fine_to_500(l3_fine):
    v, f = l3_fine
    t0 = time.perf_counter()
    vd, fd, info = dec.decimate_with_info(v, f, 500)
    seconds = time.perf_counter() - t0
    check_decimated(l3_fine, (vd, fd), 500, genus=1)
    err = mesh.hausdorff((v, f), (vd, fd))
    assert err["max"] < 4.0 and err["mean"] < 0.5, err
    assert mesh.signed_volume(vd, fd) == pytest.approx(mesh.signed_volume(v, f), rel=0.03)
    assert info["attempt"] == "fast-simplification + quadric" and not info["failed_attempts"]
    assert info["target_faces"] == 1000 and info["pre_decimation_faces"] == 4000
    # same patient-mm frame: the decimated bounding box sits inside the full one (to Hausdorff error)
    assert np.all(vd.min(0) >= v.min(0) - err["max"]) and np.all(vd.max(0) <= v.max(0) + err["max"])
    print(f"\nL3 0.5 mm {len(f)} faces -> {len(vd)} vertices / {len(fd)} faces in {seconds:.2f} s; "
          f"Hausdorff max {err['max']:.2f} mm, mean {err['mean']:.3f} mm")


def test_l3_coarse_to_500(l3_coarse):
    v, f = l3_coarse
    vd, fd = dec.decimate(v, f, 500)
    check_decimated(l3_coarse, (vd, fd), 500, genus=1)
    err = mesh.hausdorff((v, f), (vd, fd))
    assert err["max"] < 4.0, err


@pytest.mark.parametrize("target", [150, 400])
def test_torus_keeps_genus(target):
    v, f = torus()
    assert mesh.topology(v, f)["genus"] == 1
    vd, fd = dec.decimate(v, f, target)
    check_decimated((v, f), (vd, fd), target, genus=1)


def test_unwelded_and_duplicated_input_is_cleaned(l3_coarse):
    v, f = l3_coarse
    soup_v = v[f].reshape(-1, 3)                      # every face has its own 3 vertices
    soup_f = np.arange(len(soup_v)).reshape(-1, 3)
    soup_f = np.concatenate([soup_f, soup_f[:10]])    # and a few duplicated faces
    vd, fd = dec.decimate(soup_v, soup_f, 300)
    check_decimated(l3_coarse, (vd, fd), 300, genus=1)


def test_already_small_is_returned(l3_coarse):
    v, f = l3_coarse
    vd, fd = dec.decimate(v, f, len(v) + 10)
    assert len(vd) == len(v) and mesh.signed_volume(vd, fd) > 0


def test_retry_and_failure(monkeypatch, l3_coarse):
    v, f = l3_coarse
    real = dec._problems
    calls = []

    def fail_first(*args):
        calls.append(1)
        return ["forced"] if len(calls) == 1 else real(*args)

    monkeypatch.setattr(dec, "_problems", fail_first)
    vd, fd, info = dec.decimate_with_info(v, f, 500)
    assert info["attempt"] == "two-stage quadric" and info["failed_attempts"][0]["problems"] == ["forced"]
    check_decimated(l3_coarse, (vd, fd), 500, genus=1)

    monkeypatch.setattr(dec, "_problems", lambda *a: ["forced"])
    with pytest.raises(MeshingError, match="failed the topology checks"):
        dec.decimate(v, f, 500)


def test_open_input_rejected(l3_coarse):
    v, f = l3_coarse
    with pytest.raises(ValueError):
        dec.decimate(v, f[1:], 500)


def test_decimation_error_measures_distance(l3_coarse):
    # the stage's error measure (stages.mesh.decimate): mesh.hausdorff
    v, f = l3_coarse
    assert mesh.hausdorff((v, f), (v, f))["max"] < 1e-6
    shifted = mesh.hausdorff((v, f), (v + [0.0, 0.0, 1.0], f))
    assert 0.3 < shifted["mean"] <= 1.0 + 1e-6 and shifted["max"] == pytest.approx(1.0, abs=1e-6)


def opened(real):
    """A first stage whose result has a hole: the intermediate checks must reject it."""
    def first_stage(*args):
        pv, pf = real(*args)
        return pv, pf[1:]
    return first_stage


@pytest.mark.slow
def test_l3_fine_falls_back_when_fast_simplification_breaks(monkeypatch, l3_fine):
    """A broken fast-simplification result (both sizes) or exception must not leak into the result."""
    v, f = l3_fine
    monkeypatch.setitem(dec._PRE, "fast-simplification", opened(dec._fast_simplify))
    vd, fd, info = dec.decimate_with_info(v, f, 500)
    failed = info["failed_attempts"]
    assert [a["attempt"] for a in failed] == ["fast-simplification + quadric", "fast-simplification x4 + quadric"]
    assert failed[0]["stage"] == "fast-simplification" and any("boundary_edges" in p for p in failed[0]["problems"])
    assert info["attempt"] == "vtk pre-decimation + quadric"
    check_decimated(l3_fine, (vd, fd), 500, genus=1)

    def broken(*args):
        raise RuntimeError("fast-simplification failed")

    monkeypatch.setitem(dec._PRE, "fast-simplification", broken)
    vd, fd, info = dec.decimate_with_info(v, f, 500)
    assert info["attempt"] == "vtk pre-decimation + quadric"
    assert "fast-simplification failed" in info["failed_attempts"][0]["problems"][0]
    check_decimated(l3_fine, (vd, fd), 500, genus=1)


def test_l3_fine_retries_fast_simplification_larger(monkeypatch, l3_fine):
    """fast-simplification that pinches at 4000 faces but not at 16000 (as on workflow L2) is retried larger."""
    v, f = l3_fine
    real = dec._fast_simplify
    broken_small = opened(real)
    monkeypatch.setitem(dec._PRE, "fast-simplification",
                        lambda vv, ff, n: broken_small(vv, ff, n) if n == dec.PRE_DECIMATION_FACES else real(vv, ff, n))
    vd, fd, info = dec.decimate_with_info(v, f, 500)
    assert info["attempt"] == "fast-simplification x4 + quadric"
    assert [a["attempt"] for a in info["failed_attempts"]] == ["fast-simplification + quadric"]
    check_decimated(l3_fine, (vd, fd), 500, genus=1)


@pytest.mark.slow
def test_l3_fine_falls_back_to_meshlab_when_all_first_stages_break(monkeypatch, l3_fine):
    v, f = l3_fine
    monkeypatch.setitem(dec._PRE, "fast-simplification", opened(dec._fast_simplify))

    def broken(*args):
        raise RuntimeError("vtk failed")

    monkeypatch.setitem(dec._PRE, "vtk", broken)
    vd, fd, info = dec.decimate_with_info(v, f, 500)
    assert info["attempt"] == "quadric" and "vtk failed" in info["failed_attempts"][-1]["problems"][0]
    check_decimated(l3_fine, (vd, fd), 500, genus=1)


@pytest.mark.slow
def test_vtk_first_stage_broken_is_rejected(monkeypatch, l3_fine):
    v, f = l3_fine
    monkeypatch.setitem(dec._PRE, "vtk", opened(dec._pre_decimate))
    vd, fd, info = dec.decimate_with_info(v, f, 500, pre_decimate="vtk")
    assert info["failed_attempts"][0]["attempt"] == "vtk pre-decimation + quadric"
    assert info["attempt"] == "quadric"
    check_decimated(l3_fine, (vd, fd), 500, genus=1)


@pytest.mark.parametrize("pre, attempt", [(False, "quadric"), ("vtk", "vtk pre-decimation + quadric"),
                                          ("fast-simplification", "fast-simplification + quadric")])
def test_pre_decimation_choice(l3_fine, pre, attempt):
    v, f = l3_fine
    vd, fd, info = dec.decimate_with_info(v, f, 500, pre_decimate=pre)
    assert info["attempt"] == attempt and not info["failed_attempts"]
    check_decimated(l3_fine, (vd, fd), 500, genus=1)


def test_pre_decimation_choice_checked(l3_coarse):
    with pytest.raises(ValueError):
        dec.decimate(*l3_coarse, 500, pre_decimate="open3d")


def test_small_input_skips_pre_decimation(l3_coarse):
    """Below 2 x 4000 faces MeshLab alone is fast: no first stage is tried."""
    v, f = l3_coarse
    assert len(f) < 2 * dec.PRE_DECIMATION_FACES
    _, _, info = dec.decimate_with_info(v, f, 500)
    assert info["attempt"] == "quadric" and not info["failed_attempts"]
