"""Binary mask -> closed triangle surface in patient mm (LPS).

Modelled on 3D Slicer's ``vtkBinaryLabelmapToClosedSurfaceConversionRule``:

1. the mask is cropped to its bounding box and padded with one voxel of zeros on every
   side, so a mask touching the image border still gives a closed surface;
2. ``vtkDiscreteFlyingEdges3D`` extracts the label boundary in *index* space
   (origin 0, spacing 1, identity direction);
3. ``vtkWindowedSincPolyDataFilter`` (NormalizeCoordinates on, boundary and feature-edge
   smoothing off, non-manifold smoothing on) removes the voxel staircase;
4. vertices are mapped with the image's own index -> physical transform
   ``physical = origin + D @ (spacing * index)``, the faces are flipped if that map is
   orientation-reversing (or the mesh otherwise comes out inside-out), and outward
   area-weighted vertex normals are computed in physical space.

Running VTK in index space and applying the full affine map ourselves places the mesh
exactly for any origin, spacing and direction (including reflections) without relying
on VTK honouring an image direction matrix.  The windowed-sinc smoother uses uniform
(umbrella) weights, so it is linear in the coordinates and commutes with the affine
index -> physical map: smoothing in index space gives the same surface as smoothing in
physical space, also for anisotropic voxels (checked: 1e-14 mm apart).
"""
from __future__ import annotations

import time

import numpy as np

from . import mesh as _mesh

#: Windowed-sinc defaults chosen by measurement on the reference label map (L1..L5 and
#: S1/T12 at 3 mm, L3 at 0.5 mm) and synthetic shapes.  Slicer's default (smoothing
#: factor 0.5 = 20 iterations, pass band 0.01) looks the same but shrinks the 3 mm
#: vertebrae by 3.2-4.1 % (L3 -4.1 %, close to the 5 % budget); pass band 0.02 gives
#: -2.8..-3.5 % (L3 -3.5 %), vertices <= 0.58 voxel diagonals from a boundary-voxel
#: centre, and no visible staircase; 0.05-0.1 leave visible voxel bumps at 3 mm.
#: At 0.5 mm the volume error is < 0.1 % for all of these.
DEFAULT_SMOOTHING_ITERATIONS = 20
DEFAULT_PASSBAND = 0.02
#: 6-connected islands (and enclosed background cavities) smaller than this are dropped
#: (filled) before contouring: windowed-sinc smoothing shrinks a speck of a few voxels
#: to (almost) a point, leaving zero-area triangles with undefined normals.
DEFAULT_MIN_COMPONENT_VOXELS = 10


def enable_vtk_threads(threads=True) -> str:
    """Switch VTK's SMP backend to STDThread (the wheels default to 'Sequential').

    ``threads`` may be an int to cap the thread count (e.g. a Snakemake rule's
    ``threads``); ``True`` uses all cores.  Returns the active backend name.
    """
    from vtkmodules.vtkCommonCore import vtkSMPTools

    smp = vtkSMPTools()
    if smp.GetBackend() != "STDThread":
        smp.SetBackend("STDThread")
    if not isinstance(threads, bool) and int(threads) > 0:
        smp.Initialize(int(threads))
    return smp.GetBackend()


def index_to_physical_matrix(image):
    """(origin (3,), A (3,3)) with ``physical = origin + A @ index``, ``A = D @ diag(spacing)``."""
    origin = np.asarray(image.GetOrigin(), dtype=np.float64)
    spacing = np.asarray(image.GetSpacing(), dtype=np.float64)
    direction = np.asarray(image.GetDirection(), dtype=np.float64).reshape(3, 3)
    return origin, direction * spacing[None, :]


def index_to_physical(image, index):
    """Vectorised ``TransformContinuousIndexToPhysicalPoint``: (N,3) (i,j,k) index -> (N,3) mm."""
    origin, a = index_to_physical_matrix(image)
    return origin + np.asarray(index, dtype=np.float64) @ a.T


def physical_to_index(image, points):
    """Inverse of :func:`index_to_physical`: (N,3) mm -> (N,3) continuous (i,j,k) index."""
    origin, a = index_to_physical_matrix(image)
    return np.linalg.solve(a, (np.asarray(points, dtype=np.float64) - origin).T).T


def _mask_array(mask_image, label=None):
    """Boolean (z, y, x) array of the inside voxels."""
    import SimpleITK as sitk

    if mask_image.GetDimension() != 3:
        raise ValueError(f"need a 3-D mask, got dimension {mask_image.GetDimension()}")
    if mask_image.GetNumberOfComponentsPerPixel() != 1:
        raise ValueError("need a scalar mask image")
    arr = sitk.GetArrayViewFromImage(mask_image)
    return (arr == label) if label is not None else (arr != 0)


def _remove_specks(padded, min_voxels):
    """Drop 6-connected islands and fill enclosed 26-connected cavities below ``min_voxels``.

    The largest island is always kept.  ``padded`` has a zero border, so background
    touching it is the outside, never a cavity.
    """
    from scipy import ndimage

    lab, n = ndimage.label(padded)          # 6-connectivity: what the contour separates
    if n > 1:
        sizes = np.bincount(lab.ravel())
        sizes[0] = 0
        keep = sizes >= min_voxels
        keep[np.argmax(sizes)] = True
        keep[0] = False
        padded = keep[lab]
    bg, n = ndimage.label(~padded, structure=np.ones((3, 3, 3), dtype=bool))
    if n > 1:
        sizes = np.bincount(bg.ravel())
        outside = bg[0, 0, 0]
        fill = (sizes < min_voxels)
        fill[0] = False
        fill[outside] = False
        if fill.any():
            padded = padded | fill[bg]
    return padded


def marching_cubes(
    mask_image,
    smoothing_iterations: int = DEFAULT_SMOOTHING_ITERATIONS,
    passband: float = DEFAULT_PASSBAND,
    *,
    label: int | None = None,
    min_component_voxels: int = DEFAULT_MIN_COMPONENT_VOXELS,
    return_normals: bool = False,
    threads=True,
):
    """Closed, manifold, outward-oriented surface of a binary SimpleITK mask.

    Parameters
    ----------
    mask_image : SimpleITK.Image
        3-D scalar mask; voxels ``!= 0`` (or ``== label``) are inside.  Any spacing,
        origin and direction; the mask may touch the image border.
    smoothing_iterations : int
        Windowed-sinc iterations; 0 disables smoothing (raw discrete flying edges:
        vertices exactly on voxel-edge midpoints).
    passband : float
        Windowed-sinc pass band in (0, 2); lower is smoother (Slicer maps its smoothing
        factor s to ``10**(-4 s)``; the default 0.02 is s = 0.42).
    label : int, optional
        Use ``mask == label`` instead of ``mask != 0``.
    min_component_voxels : int
        Islands (6-connected) and enclosed cavities smaller than this many voxels are
        removed/filled first; the largest island is always kept.  0 or 1 keeps all.
    return_normals : bool
        Also return (N, 3) unit outward vertex normals (area-weighted, physical space).
    threads : bool or int
        Use VTK's STDThread SMP backend (an int caps the thread count); False leaves
        the backend as it is.

    Returns
    -------
    vertices : (N, 3) float64, physical mm of the image (patient LPS for ITK images)
    faces : (M, 3) int64, counter-clockwise seen from outside (positive signed volume)
    normals : (N, 3) float64, only if ``return_normals``
    """
    from vtkmodules.util.numpy_support import numpy_to_vtk, vtk_to_numpy
    from vtkmodules.vtkCommonCore import vtkPoints
    from vtkmodules.vtkCommonDataModel import vtkImageData, vtkPolyData
    from vtkmodules.vtkFiltersCore import vtkWindowedSincPolyDataFilter
    from vtkmodules.vtkFiltersGeneral import vtkDiscreteFlyingEdges3D

    if threads is not False:
        enable_vtk_threads(threads)
    inside = _mask_array(mask_image, label)
    if not inside.any():
        raise ValueError("mask is empty: no surface to extract")

    # Crop to the bounding box and pad one zero voxel each side (closes border contacts).
    lo, hi = [], []
    for ax in range(3):
        nz = np.flatnonzero(inside.any(axis=tuple(a for a in range(3) if a != ax)))
        lo.append(nz[0])
        hi.append(nz[-1] + 1)
    lo, hi = np.array(lo), np.array(hi)                      # (z, y, x)
    sub = np.zeros(tuple(hi - lo + 2), dtype=bool)
    sub[1:-1, 1:-1, 1:-1] = inside[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
    if min_component_voxels and min_component_voxels > 1:
        sub = _remove_specks(sub, int(min_component_voxels))
    sub = sub.view(np.uint8)

    img = vtkImageData()
    img.SetDimensions(sub.shape[2], sub.shape[1], sub.shape[0])   # x fastest = C order
    img.SetSpacing(1.0, 1.0, 1.0)
    img.SetOrigin(*(lo[::-1].astype(np.float64) - 1.0))          # point (i,j,k) = image index
    img.GetPointData().SetScalars(numpy_to_vtk(sub.ravel(), deep=True))

    fe = vtkDiscreteFlyingEdges3D()
    fe.SetInputData(img)
    fe.SetValue(0, 1)
    fe.ComputeNormalsOff()
    fe.ComputeGradientsOff()
    fe.ComputeScalarsOff()
    fe.Update()
    contour = fe.GetOutput()

    # Flying edges emits float32 points; smooth in float64 so vertices are not quantised.
    pts = vtkPoints()
    pts.SetData(numpy_to_vtk(vtk_to_numpy(contour.GetPoints().GetData()).astype(np.float64), deep=True))
    pd = vtkPolyData()
    pd.SetPoints(pts)
    pd.SetPolys(contour.GetPolys())

    if smoothing_iterations and smoothing_iterations > 0:
        sm = vtkWindowedSincPolyDataFilter()
        sm.SetInputData(pd)
        sm.SetNumberOfIterations(int(smoothing_iterations))
        sm.SetPassBand(float(passband))
        sm.BoundarySmoothingOff()
        sm.FeatureEdgeSmoothingOff()
        sm.NonManifoldSmoothingOn()
        sm.NormalizeCoordinatesOn()
        sm.Update()
        pd = sm.GetOutput()

    vertices_ijk, faces = _mesh.from_polydata(pd)
    vertices = index_to_physical(mask_image, vertices_ijk)
    # The contour's orientation is consistent; a reflecting direction matrix (det < 0)
    # or the case table's convention can make it inward, which the volume sign tells.
    faces = _mesh.orient_outward(vertices, faces)
    if return_normals:
        return vertices, faces, _mesh.vertex_normals(vertices, faces)
    return vertices, faces


def mask_voxel_volume(mask_image, label=None) -> float:
    """Number of inside voxels x voxel volume (mm^3)."""
    return float(np.prod(mask_image.GetSpacing())) * int(_mask_array(mask_image, label).sum())


def surface_stats(vertices, faces, seconds: float | None = None, mask_image=None, label=None) -> dict:
    """``mesh.mesh_summary`` plus ``seconds`` and, given the mask, its voxel volume and the error (%)."""
    out = _mesh.mesh_summary(vertices, faces)
    if seconds is not None:
        out["seconds"] = float(seconds)
    if mask_image is not None:
        vox = mask_voxel_volume(mask_image, label)
        out["mask_volume_mm3"] = vox
        out["volume_error_pct"] = 100.0 * (out["volume_mm3"] - vox) / vox
    return out


def timed_marching_cubes(mask_image, **kwargs):
    """:func:`marching_cubes` timed, plus :func:`surface_stats`: (vertices, faces, stats)."""
    kwargs.pop("return_normals", None)
    t0 = time.perf_counter()
    vertices, faces = marching_cubes(mask_image, **kwargs)
    seconds = time.perf_counter() - t0
    return vertices, faces, surface_stats(vertices, faces, seconds, mask_image, kwargs.get("label"))
