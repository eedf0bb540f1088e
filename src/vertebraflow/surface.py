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

Running VTK in index space and applying the full affine map ourselves is what places
the mesh exactly for any direction matrix: ``vtkImageData`` before VTK 9 had no
direction, and even now most polydata filters ignore it.  The windowed-sinc smoother
uses uniform (umbrella) weights, so it is a linear operator on the coordinates and
commutes with the affine index -> physical map: smoothing in index space gives the
same surface as smoothing in physical space, also for anisotropic voxels.
"""
from __future__ import annotations

import time

import numpy as np

from . import mesh as _mesh

#: Windowed-sinc defaults chosen by measurement (see tests/test_surface.py and the
#: module README in the reply): volume error < 5 %, every vertex within one voxel
#: diagonal of a boundary-voxel centre, staircase gone.  Slicer's default smoothing
#: factor 0.5 is 20 iterations with pass band 10**(-4*0.5) = 0.01.
DEFAULT_SMOOTHING_ITERATIONS = 20
DEFAULT_PASSBAND = 0.01


def enable_vtk_threads(backend: str = "STDThread") -> str:
    """Switch VTK's SMP backend (the wheels default to 'Sequential'); returns the active one."""
    from vtkmodules.vtkCommonCore import vtkSMPTools

    smp = vtkSMPTools()
    if smp.GetBackend() != backend:
        smp.SetBackend(backend)
    return smp.GetBackend()


def index_to_physical_matrix(image):
    """(origin (3,), A (3,3)) with physical = origin + A @ index, A = D @ diag(spacing)."""
    origin = np.asarray(image.GetOrigin(), dtype=np.float64)
    spacing = np.asarray(image.GetSpacing(), dtype=np.float64)
    direction = np.asarray(image.GetDirection(), dtype=np.float64).reshape(3, 3)
    return origin, direction * spacing[None, :]


def index_to_physical(image, index):
    """Vectorised ``TransformContinuousIndexToPhysicalPoint``: (N,3) x,y,z index -> (N,3) mm."""
    origin, a = index_to_physical_matrix(image)
    return origin + np.asarray(index, dtype=np.float64) @ a.T


def _mask_array(mask_image, label):
    import SimpleITK as sitk

    if mask_image.GetDimension() != 3:
        raise ValueError(f"need a 3-D mask, got dimension {mask_image.GetDimension()}")
    if mask_image.GetNumberOfComponentsPerPixel() != 1:
        raise ValueError("need a scalar mask image")
    arr = sitk.GetArrayViewFromImage(mask_image)  # (z, y, x)
    return (arr == label) if label is not None else (arr != 0)


def marching_cubes(
    mask_image,
    smoothing_iterations: int = DEFAULT_SMOOTHING_ITERATIONS,
    passband: float = DEFAULT_PASSBAND,
    *,
    label: int | None = None,
    non_manifold_smoothing: bool = True,
    return_normals: bool = False,
    threads: bool = True,
):
    """Closed, manifold, outward-oriented surface of a binary SimpleITK mask.

    Parameters
    ----------
    mask_image : SimpleITK.Image
        3-D scalar mask; voxels ``!= 0`` (or ``== label``) are inside.  Any spacing,
        origin and direction; the mask may touch the image border.
    smoothing_iterations : int
        Windowed-sinc iterations; 0 disables smoothing (raw discrete flying edges,
        vertices on voxel-edge midpoints).
    passband : float
        Windowed-sinc pass band in (0, 2); lower is smoother.
    label : int, optional
        Use ``mask == label`` instead of ``mask != 0``.
    return_normals : bool
        Also return (N, 3) unit outward vertex normals.
    threads : bool
        Use VTK's STDThread SMP backend.

    Returns
    -------
    vertices : (N, 3) float64, patient mm (the image's physical space, LPS for ITK)
    faces : (M, 3) int64, counter-clockwise seen from outside
    normals : (N, 3) float64, only if ``return_normals``
    """
    from vtkmodules.util.numpy_support import numpy_to_vtk
    from vtkmodules.vtkCommonDataModel import vtkImageData
    from vtkmodules.vtkFiltersCore import vtkWindowedSincPolyDataFilter
    from vtkmodules.vtkFiltersGeneral import vtkDiscreteFlyingEdges3D

    if threads:
        enable_vtk_threads()
    inside = _mask_array(mask_image, label)
    if not inside.any():
        raise ValueError("mask is empty: no surface to extract")

    # Crop to the bounding box and pad one zero voxel each side (closes border contacts).
    nz = [np.flatnonzero(inside.any(axis=tuple(a for a in range(3) if a != ax))) for ax in range(3)]
    lo = np.array([n[0] for n in nz])            # (z, y, x)
    hi = np.array([n[-1] + 1 for n in nz])
    sub = np.zeros(tuple(hi - lo + 2), dtype=np.uint8)
    sub[1:-1, 1:-1, 1:-1] = inside[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]

    img = vtkImageData()
    img.SetDimensions(sub.shape[2], sub.shape[1], sub.shape[0])   # x fastest, as in C order
    img.SetSpacing(1.0, 1.0, 1.0)
    img.SetOrigin(*(lo[::-1] - 1.0))                              # point (i,j,k) = image index
    img.GetPointData().SetScalars(numpy_to_vtk(sub.ravel(), deep=True))

    fe = vtkDiscreteFlyingEdges3D()
    fe.SetInputData(img)
    fe.SetValue(0, 1)
    fe.ComputeNormalsOff()
    fe.ComputeGradientsOff()
    fe.ComputeScalarsOff()
    fe.Update()
    pd = fe.GetOutput()

    if smoothing_iterations and smoothing_iterations > 0:
        sm = vtkWindowedSincPolyDataFilter()
        sm.SetInputData(pd)
        sm.SetNumberOfIterations(int(smoothing_iterations))
        sm.SetPassBand(float(passband))
        sm.BoundarySmoothingOff()
        sm.FeatureEdgeSmoothingOff()
        sm.SetNonManifoldSmoothing(bool(non_manifold_smoothing))
        sm.NormalizeCoordinatesOn()
        sm.Update()
        pd = sm.GetOutput()

    vertices_ijk, faces = _mesh.from_polydata(pd)
    vertices = index_to_physical(mask_image, vertices_ijk)
    faces = _mesh.orient_outward(vertices, faces)
    if return_normals:
        return vertices, faces, _mesh.vertex_normals(vertices, faces)
    return vertices, faces


def surface_stats(vertices, faces, seconds: float | None = None, mask_image=None, label=None) -> dict:
    """``mesh.mesh_summary`` plus timing and, given the mask, its voxel volume and the error."""
    out = _mesh.mesh_summary(vertices, faces)
    if seconds is not None:
        out["seconds"] = float(seconds)
    if mask_image is not None:
        vox = float(np.prod(mask_image.GetSpacing())) * int(_mask_array(mask_image, label).sum())
        out["mask_volume_mm3"] = vox
        out["volume_error_pct"] = 100.0 * (out["volume_mm3"] - vox) / vox
    return out


def timed_marching_cubes(mask_image, **kwargs):
    """``marching_cubes`` plus ``surface_stats`` (with seconds): (vertices, faces, stats)."""
    t0 = time.perf_counter()
    vertices, faces = marching_cubes(mask_image, **kwargs)[:2]
    seconds = time.perf_counter() - t0
    return vertices, faces, surface_stats(vertices, faces, seconds, mask_image, kwargs.get("label"))
