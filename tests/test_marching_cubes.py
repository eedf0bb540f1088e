"""meshing.marching_cubes checked against the mask's own image geometry and an independent implementation.

Reference geometry comes from SimpleITK (TransformIndexToPhysicalPoint,
TransformPhysicalPointToIndex, SignedMaurerDistanceMap), not from the module's
vectorised index -> physical map, so a wrong origin/spacing/direction fails here.
The reference surface is scikit-image's marching cubes (Lewiner) of the same mask,
mapped to patient mm by hand; speck and cavity removal is checked against
scipy.ndimage.label over the whole box.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import SimpleITK as sitk
from scipy import ndimage
from scipy.spatial import cKDTree
from skimage import measure

from vertebraflow.geometry import mesh

from vertebraflow.meshing import marching_cubes as surface

from conftest import MARCHING_CUBES, RAW_MARCHING_CUBES
from oracles import point_to_surface_distance

LABELS = Path(__file__).resolve().parents[1] / "data" / "ct" / "lumbar_ct_labels.nii.gz"
L3 = 29


# ----------------------------------------------------------------------------- helpers
def label_mask(label=L3, margin=0):
    """Binary mask of one vertebra, cropped to its bounding box (+ margin voxels)."""
    mask = sitk.Cast(sitk.ReadImage(str(LABELS)) == label, sitk.sitkUInt8)
    z, y, x = np.nonzero(sitk.GetArrayViewFromImage(mask))
    lo = np.maximum(np.array([x.min(), y.min(), z.min()]) - margin, 0)
    hi = np.minimum(np.array([x.max(), y.max(), z.max()]) + 1 + margin, mask.GetSize())
    return sitk.RegionOfInterest(mask, [int(s) for s in hi - lo], [int(i) for i in lo])


def resample_nn(mask, spacing=0.5):
    """Same voxels on a finer grid covering the same extent (nearest neighbour)."""
    old = np.array(mask.GetSpacing())
    size = [int(round(n * s / spacing)) for n, s in zip(mask.GetSize(), old)]
    d = np.array(mask.GetDirection()).reshape(3, 3)
    origin = np.array(mask.GetOrigin()) + d @ ((spacing - old) / 2)
    return sitk.Resample(mask, size, sitk.Transform(), sitk.sitkNearestNeighbor, tuple(origin),
                         (spacing,) * 3, mask.GetDirection(), 0, sitk.sitkUInt8)


def voxel_count(mask):
    return int((sitk.GetArrayViewFromImage(mask) != 0).sum())


def voxel_volume(mask):
    return voxel_count(mask) * float(np.prod(mask.GetSpacing()))


def voxel_diagonal(mask):
    return float(np.linalg.norm(mask.GetSpacing()))


def _affine(img):
    """Index -> physical from the image's own origin/spacing/direction: p = o + D diag(s) i."""
    d = np.array(img.GetDirection()).reshape(3, 3)
    return np.array(img.GetOrigin()), d * np.array(img.GetSpacing())[None, :]


def index_to_point(img, idx):
    """Vectorised TransformIndexToPhysicalPoint, spot-checked against SimpleITK itself."""
    o, a = _affine(img)
    pts = o + np.asarray(idx, dtype=np.float64) @ a.T
    for n in np.linspace(0, len(idx) - 1, min(len(idx), 50)).astype(int):
        assert np.allclose(pts[n], img.TransformContinuousIndexToPhysicalPoint([float(c) for c in idx[n]]), atol=1e-9)
    return pts


def point_to_index(img, pts):
    """Vectorised TransformPhysicalPointToContinuousIndex, spot-checked against SimpleITK."""
    o, a = _affine(img)
    idx = (np.asarray(pts, dtype=np.float64) - o) @ np.linalg.inv(a).T
    for n in np.linspace(0, len(pts) - 1, min(len(pts), 50)).astype(int):
        assert np.allclose(idx[n], img.TransformPhysicalPointToContinuousIndex([float(c) for c in pts[n]]), atol=1e-6)
    return idx


def boundary_voxel_centres(mask):
    """Physical centres of mask voxels with a 6-neighbour outside (image border = outside)."""
    a = sitk.GetArrayFromImage(mask) != 0
    eroded = ndimage.binary_erosion(np.pad(a, 1), ndimage.generate_binary_structure(3, 1))[1:-1, 1:-1, 1:-1]
    z, y, x = np.nonzero(a & ~eroded)
    return index_to_point(mask, np.stack([x, y, z], axis=1))


def max_distance_to_boundary_voxels(mask, vertices):
    return float(cKDTree(boundary_voxel_centres(mask)).query(vertices)[0].max())


def inside_nn(mask, points):
    """Mask value at the nearest voxel of physical points; outside the image = False."""
    a = sitk.GetArrayViewFromImage(mask)
    idx = np.floor(point_to_index(mask, points) + 0.5).astype(int)
    ok = np.all((idx >= 0) & (idx < np.array(mask.GetSize())), axis=1)
    out = np.zeros(len(points), dtype=bool)
    out[ok] = a[idx[ok, 2], idx[ok, 1], idx[ok, 0]] != 0
    return out


def signed_distance_slope(mask, vertices, normals, h=0.5):
    """Along each normal, (SDF(v + h n) - SDF(v - h n)) / 2h of the mask's signed distance map.

    SDF is in mm, positive outside, linearly interpolated by SimpleITK; the slope is ~1
    where the normal points outward along the distance gradient and ~-1 if inward.
    """
    padded = sitk.ConstantPad(mask, [3] * 3, [3] * 3, 0)
    sdf = sitk.SignedMaurerDistanceMap(padded, insideIsPositive=False, squaredDistance=False, useImageSpacing=True)

    def ev(points):
        return np.array([sdf.EvaluateAtPhysicalPoint(tuple(float(c) for c in p), sitk.sitkLinear) for p in points])

    return (ev(vertices + h * normals) - ev(vertices - h * normals)) / (2 * h)


def make_mask(inside_fn, size, spacing, origin=(0.0, 0.0, 0.0), direction=np.eye(3)):
    """Mask from a predicate on the physical voxel centres (computed with SimpleITK's convention)."""
    direction = np.asarray(direction, dtype=np.float64)
    img = sitk.Image([int(s) for s in size], sitk.sitkUInt8)
    img.SetSpacing([float(s) for s in spacing])
    img.SetOrigin([float(o) for o in origin])
    img.SetDirection(tuple(direction.ravel()))
    k, j, i = np.meshgrid(*(np.arange(s) for s in size[::-1]), indexing="ij")
    idx = np.stack([i.ravel(), j.ravel(), k.ravel()], axis=1)
    # sanity of the formula against SimpleITK itself, on a few voxels
    a = direction * np.asarray(spacing)[None, :]
    for q in idx[:: max(1, len(idx) // 7)]:
        assert np.allclose(img.TransformIndexToPhysicalPoint([int(c) for c in q]), np.asarray(origin) + a @ q)
    pts = np.asarray(origin) + idx @ a.T
    arr = inside_fn(pts).reshape(tuple(size[::-1])).astype(np.uint8)
    out = sitk.GetImageFromArray(arr)
    out.CopyInformation(img)
    return out


def rot_z(deg):
    t = np.radians(deg)
    return np.array([[np.cos(t), -np.sin(t), 0.0], [np.sin(t), np.cos(t), 0.0], [0.0, 0.0, 1.0]])


ELL_CENTRE = np.array([31.0, -12.0, 40.0])
ELL_RADII = np.array([12.0, 8.0, 10.0])


def ellipsoid_mask(direction=rot_z(30), spacing=(0.8, 1.1, 2.0)):
    """Ellipsoid (axes along x, y, z of patient space) in a rotated, anisotropic grid."""
    size = (44, 40, 16)
    a = np.asarray(direction) * np.asarray(spacing)[None, :]
    origin = ELL_CENTRE - a @ ((np.array(size) - 1) / 2.0)
    return make_mask(lambda p: (((p - ELL_CENTRE) / ELL_RADII) ** 2).sum(axis=1) <= 1.0,
                     size, spacing, origin, direction)


def check_closed(vertices, faces, genus=None, components=1):
    t = mesh.topology(vertices, faces)
    assert mesh.is_watertight(faces)
    assert mesh.is_consistently_oriented(faces)
    assert t["non_manifold_edges"] == 0 and t["non_manifold_vertices"] == 0 and t["boundary_edges"] == 0, t
    assert mesh.is_closed_manifold(vertices, faces)
    assert t["components"] == components, t
    if genus is not None:
        assert t["genus"] == genus, t
    assert mesh.signed_volume(vertices, faces) > 0
    return t


def check_placement(mask, vertices):
    d = max_distance_to_boundary_voxels(mask, vertices)
    assert d <= voxel_diagonal(mask), (d, voxel_diagonal(mask))
    return d


def check_volume(mask, vertices, faces, rel=0.05):
    vol, ref = mesh.signed_volume(vertices, faces), voxel_volume(mask)
    assert abs(vol - ref) <= rel * ref, (vol, ref, 100 * (vol - ref) / ref)
    return 100 * (vol - ref) / ref


# ----------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def l3_3mm():
    return label_mask(L3, margin=0)      # touches the image border on all six sides


@pytest.fixture(scope="module")
def l3_half_mm(l3_3mm):
    return resample_nn(l3_3mm, 0.5)


# ----------------------------------------------------------------------------- tests
def test_l3_3mm_closed_placed_and_volume(l3_3mm):
    a = sitk.GetArrayViewFromImage(l3_3mm)
    # the crop touches every face of the image box, so padding is really exercised
    assert all(a[s].any() for s in (np.s_[0], np.s_[-1], np.s_[:, 0], np.s_[:, -1], np.s_[:, :, 0], np.s_[:, :, -1]))
    t0 = time.perf_counter()
    v, f, n = surface.marching_cubes(l3_3mm, **MARCHING_CUBES, return_normals=True)
    seconds = time.perf_counter() - t0
    check_closed(v, f, genus=1)               # the vertebral foramen makes a ring: genus 1
    d = check_placement(l3_3mm, v)
    err = check_volume(l3_3mm, v, f)
    slope = signed_distance_slope(l3_3mm, v, n)
    assert (slope > 0).mean() >= 0.99 and slope.mean() > 0.8, (slope > 0).mean()
    print(f"\nL3 3 mm: {len(f)} faces, {len(v)} vertices, {seconds:.3f} s, volume {err:+.2f} %, "
          f"max vertex-boundary voxel {d:.2f} mm (diag {voxel_diagonal(l3_3mm):.2f}), "
          f"sdf slope>0 {(slope > 0).mean():.3f}")


def test_l3_3mm_unsmoothed_vertices_on_voxel_edge_midpoints(l3_3mm):
    """No smoothing: each vertex is the midpoint of an inside and an outside voxel centre."""
    v, f = surface.marching_cubes(l3_3mm, **RAW_MARCHING_CUBES)
    check_closed(v, f, genus=1)
    idx = np.array([l3_3mm.TransformPhysicalPointToContinuousIndex(tuple(map(float, p))) for p in v])
    half = np.abs(idx - np.floor(idx) - 0.5) < 1e-4
    integral = np.abs(idx - np.rint(idx)) < 1e-4
    assert np.all(half.sum(axis=1) == 1) and np.all(integral.sum(axis=1) == 2)
    a = np.pad(sitk.GetArrayViewFromImage(l3_3mm) != 0, 1)
    axis = np.argmax(half, axis=1)
    lo = np.rint(np.where(half, np.floor(idx), idx)).astype(int) + 1           # +1 for the pad
    hi = lo + np.eye(3, dtype=int)[axis]
    assert np.all(a[lo[:, 2], lo[:, 1], lo[:, 0]] != a[hi[:, 2], hi[:, 1], hi[:, 0]])


def test_l3_half_mm(l3_half_mm, l3_3mm):
    assert voxel_count(l3_half_mm) == 216 * voxel_count(l3_3mm)   # resampling kept every voxel
    t0 = time.perf_counter()
    v, f, n = surface.marching_cubes(l3_half_mm, **MARCHING_CUBES, return_normals=True)
    seconds = time.perf_counter() - t0
    check_closed(v, f, genus=1)
    d = check_placement(l3_half_mm, v)
    err = check_volume(l3_half_mm, v, f)
    out = ~inside_nn(l3_half_mm, v + 0.5 * n)
    inn = inside_nn(l3_half_mm, v - 0.5 * n)
    assert out.mean() > 0.995 and inn.mean() > 0.995, (out.mean(), inn.mean())
    print(f"\nL3 0.5 mm: {len(f)} faces, {len(v)} vertices, {seconds:.3f} s, volume {err:+.2f} %, "
          f"max vertex-boundary voxel {d:.3f} mm (diag {voxel_diagonal(l3_half_mm):.3f}), "
          f"v+0.5n outside {out.mean():.4f}, v-0.5n inside {inn.mean():.4f}")


@pytest.mark.parametrize("direction", [rot_z(30), rot_z(30) @ np.diag([-1.0, 1.0, 1.0])],
                         ids=["rot30", "rot30-reflected"])
def test_rotated_anisotropic_ellipsoid(direction):
    mask = ellipsoid_mask(direction)
    v, f, n = surface.marching_cubes(mask, **MARCHING_CUBES, return_normals=True)
    check_closed(v, f, genus=0)
    check_placement(mask, v)
    check_volume(mask, v, f)
    true_volume = 4 / 3 * np.pi * ELL_RADII.prod()
    assert mesh.signed_volume(v, f) == pytest.approx(true_volume, rel=0.05)
    # the surface sits where the ellipsoid is, in patient space
    centroid = np.asarray(v).mean(axis=0)
    assert np.allclose(centroid, ELL_CENTRE, atol=0.5), centroid
    assert np.allclose(v.max(axis=0) - v.min(axis=0), 2 * ELL_RADII, atol=2.5)
    slope = signed_distance_slope(mask, v, n)
    assert (slope > 0).mean() >= 0.99 and slope.mean() > 0.8


def test_sphere_volume_and_radius():
    c, r = np.array([-5.0, 7.0, 3.0]), 9.0
    mask = make_mask(lambda p: np.linalg.norm(p - c, axis=1) <= r, (28, 28, 28), (0.75, 0.75, 0.75),
                     origin=c - 0.75 * 13.5)
    v, f, n = surface.marching_cubes(mask, **MARCHING_CUBES, return_normals=True)
    check_closed(v, f, genus=0)
    assert mesh.signed_volume(v, f) == pytest.approx(4 / 3 * np.pi * r**3, rel=0.05)
    radius = np.linalg.norm(v - c, axis=1)
    assert np.all(np.abs(radius - r) < voxel_diagonal(mask))
    radial = (v - c) / radius[:, None]
    assert np.all(np.einsum("ij,ij->i", n, radial) > 0.8)   # normals point away from the centre


def test_torus_genus_one():
    big, small = 10.0, 3.5
    def inside(p):
        q = np.hypot(p[:, 0], p[:, 1]) - big
        return q**2 + p[:, 2] ** 2 <= small**2
    size, spacing, direction = np.array([44, 44, 12]), np.array([0.7, 0.7, 0.8]), rot_z(17)
    origin = -(direction * spacing) @ ((size - 1) / 2)          # torus centred on (0, 0, 0)
    mask = make_mask(inside, size, spacing, origin, direction)
    v, f, n = surface.marching_cubes(mask, **MARCHING_CUBES, return_normals=True)
    check_closed(v, f, genus=1)
    check_placement(mask, v)
    check_volume(mask, v, f)
    assert mesh.signed_volume(v, f) == pytest.approx(2 * np.pi**2 * big * small**2, rel=0.05)


def test_mask_filling_the_whole_image_is_closed():
    img = sitk.Image([12, 10, 8], sitk.sitkUInt8) + 1
    img.SetSpacing((1.0, 2.0, 3.0))
    v, f = surface.marching_cubes(img, **MARCHING_CUBES)
    check_closed(v, f, genus=0)
    check_placement(img, v)
    v, f = surface.marching_cubes(img, **RAW_MARCHING_CUBES)
    check_closed(v, f, genus=0)
    assert v.min(axis=0) == pytest.approx([-0.5, -1.0, -1.5], abs=1e-6)   # half a voxel out
    assert v.max(axis=0) == pytest.approx([11.5, 19.0, 22.5], abs=1e-6)


def test_specks_and_cavities():
    a = np.zeros((20, 20, 20), np.uint8)
    a[4:15, 4:15, 4:15] = 1
    a[9, 9, 9] = 0                 # one-voxel cavity
    a[17, 17, 17] = 1              # one-voxel island
    img = sitk.GetImageFromArray(a)
    v, f = surface.marching_cubes(img, **MARCHING_CUBES)
    check_closed(v, f, genus=0, components=1)
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    assert area.min() > 1e-3
    v0, f0 = surface.marching_cubes(img, **MARCHING_CUBES, min_component_voxels=0)
    assert mesh.topology(v0, f0)["components"] == 3     # outer, cavity shell, island
    # a mask that is only a speck is kept (largest component), not emptied
    b = np.zeros((5, 5, 5), np.uint8)
    b[2, 2, 2] = 1
    vb, fb = surface.marching_cubes(sitk.GetImageFromArray(b), **RAW_MARCHING_CUBES)
    check_closed(vb, fb, genus=0)


def test_label_and_empty(l3_3mm):
    labels = sitk.ReadImage(str(LABELS))
    v1, f1 = surface.marching_cubes(labels, **MARCHING_CUBES, label=L3)
    v2, f2 = surface.marching_cubes(l3_3mm, **MARCHING_CUBES)
    assert np.array_equal(f1, f2) and np.allclose(v1, v2)       # cropping changes nothing
    with pytest.raises(ValueError):
        surface.marching_cubes(l3_3mm * 0, **MARCHING_CUBES)
    with pytest.raises(ValueError):
        surface.marching_cubes(sitk.Image([4, 4], sitk.sitkUInt8), **MARCHING_CUBES)


def test_deterministic_and_threads(l3_half_mm):
    assert surface.enable_vtk_threads() == "STDThread"
    v1, f1 = surface.marching_cubes(l3_half_mm, **MARCHING_CUBES)
    v2, f2 = surface.marching_cubes(l3_half_mm, **MARCHING_CUBES)
    assert np.array_equal(v1, v2) and np.array_equal(f1, f2)


def test_surface_stats(l3_3mm):
    # what the marching_cubes stage records (stages.mesh.marching_cubes)
    v, f = surface.marching_cubes(l3_3mm, **MARCHING_CUBES)
    stats = mesh.mesh_summary(v, f)
    assert stats["faces"] == len(f) and stats["vertices"] == len(v)
    assert stats["area_mm2"] > 0
    assert surface.mask_voxel_volume(l3_3mm) == pytest.approx(voxel_volume(l3_3mm))
    assert abs(stats["volume_mm3"] - voxel_volume(l3_3mm)) < 0.05 * voxel_volume(l3_3mm)
    assert stats["watertight"] and stats["genus"] == 1


# ------------------------------------------------- specks and cavities
def reference_remove_specks(padded, min_voxels):
    """Reference: scipy.ndimage.label over the whole padded box (6-connected bone, 26-connected air)."""
    padded = padded.astype(bool)
    lab, n = ndimage.label(padded)                       # 6-connected islands
    if n > 1:
        sizes = np.bincount(lab.ravel())
        sizes[0] = 0
        keep = sizes >= min_voxels
        keep[np.argmax(sizes)] = True
        keep[0] = False
        padded = keep[lab]
    bg, n = ndimage.label(~padded, structure=np.ones((3, 3, 3), dtype=bool))   # 26-connected
    if n > 1:
        sizes = np.bincount(bg.ravel())
        fill = sizes < min_voxels
        fill[0] = False
        fill[bg[0, 0, 0]] = False
        padded = padded | fill[bg]
    return padded


def noisy_mask(rng, shape, density):
    return np.pad((rng.random(shape) < density).astype(np.uint8), 1)


def test_remove_specks_matches_full_volume_labelling():
    """Run labelling = scipy.ndimage.label (6 / 26) on noise full of islands and cavities."""
    rng = np.random.default_rng(7)
    n_changed = 0
    for trial in range(40):
        a = noisy_mask(rng, tuple(rng.integers(2, 22, size=3)), rng.uniform(0.1, 0.9))
        for m in (2, 5, 10, 27, 80):
            ref = reference_remove_specks(a, m)
            got = surface._remove_specks(a.copy(), m)
            assert got.dtype == np.uint8
            assert np.array_equal(got.astype(bool), ref), (trial, m)
            n_changed += int((ref != a.astype(bool)).sum())
    assert n_changed > 1000                              # the noise really had specks and cavities


def test_remove_specks_cavity_with_speck_inside():
    """A dropped speck inside a cavity counts as cavity (dropped first, then filled)."""
    a = np.zeros((13, 13, 13), np.uint8)
    a[1:12, 1:12, 1:12] = 1
    a[4:9, 4:9, 4:9] = 0                                 # 125-voxel cavity ...
    a[6, 6, 6] = 1                                       # ... holding a one-voxel speck
    for m in (10, 125, 126):
        assert np.array_equal(surface._remove_specks(a.copy(), m).astype(bool), reference_remove_specks(a, m))
    assert surface._remove_specks(a.copy(), 126)[4:9, 4:9, 4:9].all()      # 124 + 1 < 126: filled
    assert not surface._remove_specks(a.copy(), 125)[4:9, 4:9, 4:9].any()  # speck gone, cavity kept


def test_two_big_components_and_a_big_cavity_are_kept():
    a = np.zeros((20, 30, 20), np.uint8)
    a[3:10, 3:10, 3:10] = 1                              # 343-voxel cube
    a[3:9, 14:27, 4:16] = 1                              # second block, with ...
    a[5:7, 17:22, 7:12] = 0                              # ... a 50-voxel cavity
    a[12, 12, 12] = 1                                    # speck
    v, f = surface.marching_cubes(sitk.GetImageFromArray(a), **RAW_MARCHING_CUBES)
    check_closed(v, f, components=3)                     # two outer shells + the cavity shell
    assert mesh.signed_volume(v, f) == pytest.approx(343 + 6 * 13 * 12 - 50, rel=0.03)


def test_contour_of_noise_is_manifold():
    """Binary flying edges gives a closed 2-manifold even on noise (why non-manifold
    smoothing can stay off)."""
    a = noisy_mask(np.random.default_rng(3), (18, 16, 14), 0.45)
    v, f = surface.marching_cubes(sitk.GetImageFromArray(a), **RAW_MARCHING_CUBES, min_component_voxels=0)
    t = mesh.topology(v, f)
    assert t["non_manifold_edges"] == 0 and t["non_manifold_vertices"] == 0 and t["boundary_edges"] == 0, t
    assert mesh.is_watertight(f) and mesh.is_consistently_oriented(f)
    assert t["components"] > 10


# ------------------------------------------------- scikit-image's marching cubes, an independent implementation
def skimage_surface(mask):
    """scikit-image's marching cubes (Lewiner) of the mask at level 0.5, mapped to patient mm
    by hand with the image's own origin, spacing and direction (:func:`index_to_point`)."""
    a = np.pad(sitk.GetArrayFromImage(mask) != 0, 1).astype(np.float32)       # outside the image = air
    verts, faces, _, _ = measure.marching_cubes(a, level=0.5)
    return index_to_point(mask, verts[:, ::-1] - 1.0), faces                  # (z, y, x) of the pad -> (x, y, z)


def enclosed_volume(vertices, faces):
    """|sum of the signed tetrahedra (origin, triangle)| / 6, whichever way the faces turn."""
    v = vertices[faces]
    return abs(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum()) / 6.0


def mirrored_ellipsoid():
    return ellipsoid_mask(rot_z(30) @ np.diag([-1.0, 1.0, 1.0]))


SKIMAGE_CASES = {"L3_3mm": lambda: label_mask(L3, margin=0), "L3_1mm": lambda: resample_nn(label_mask(L3), 1.0),
                 "ellipsoid_rotated_anisotropic": ellipsoid_mask, "ellipsoid_mirrored": mirrored_ellipsoid}


@pytest.mark.parametrize("case", SKIMAGE_CASES)
def test_unsmoothed_surface_is_scikit_images(case):
    """Without smoothing both are the 0.5 level set of the mask: every vertex of ours lies on
    scikit-image's surface, whose every point is within half a voxel of ours (the two resolve
    ambiguous cubes differently); the same area to 0.2 %, and the volume of the voxels."""
    mask = SKIMAGE_CASES[case]()
    vs, fs = skimage_surface(mask)
    v, f = surface.marching_cubes(mask, **RAW_MARCHING_CUBES)
    ours_to_reference, reference_to_ours = point_to_surface_distance(v, vs, fs), point_to_surface_distance(vs, v, f)
    assert ours_to_reference.max() < 1e-6, ours_to_reference.max()
    assert reference_to_ours.max() <= 0.5 * min(mask.GetSpacing()), reference_to_ours.max()
    area, reference_area = measure.mesh_surface_area(v, f), measure.mesh_surface_area(vs, fs)
    assert abs(area - reference_area) <= 2e-3 * reference_area, (area, reference_area)
    vol, voxels = enclosed_volume(v, f), voxel_volume(mask)
    assert abs(vol - enclosed_volume(vs, fs)) <= 2e-3 * voxels
    assert abs(vol - voxels) <= 0.03 * voxels, (vol, voxels)


@pytest.mark.parametrize("case", SKIMAGE_CASES)
def test_smoothed_surface_within_half_a_voxel_diagonal_of_scikit_images(case):
    """The default smoothing moves the surface less than half a voxel diagonal from the level set."""
    mask = SKIMAGE_CASES[case]()
    vs, fs = skimage_surface(mask)
    v, f = surface.marching_cubes(mask, **MARCHING_CUBES)
    hausdorff = max(point_to_surface_distance(v, vs, fs).max(), point_to_surface_distance(vs, v, f).max())
    assert hausdorff <= 0.5 * voxel_diagonal(mask), (hausdorff, voxel_diagonal(mask))
