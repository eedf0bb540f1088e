"""Binary mask -> closed triangle surface in patient mm (LPS).

Modelled on 3D Slicer's ``vtkBinaryLabelmapToClosedSurfaceConversionRule``:

1. the mask is cropped to its bounding box and padded with one voxel of zeros on every
   side (one uint8 copy of the box), so a mask touching the image border still gives a
   closed surface; 6-connected islands and enclosed 26-connected cavities below a size
   are dropped / filled first (labelled on x-runs, see :func:`_remove_specks`);
2. ``vtkDiscreteFlyingEdges3D`` extracts the label boundary in *index* space
   (origin at the box corner's image index, spacing 1, identity direction);
3. ``vtkWindowedSincPolyDataFilter`` (NormalizeCoordinates on, boundary and feature-edge
   smoothing off) removes the voxel staircase; Slicer's non-manifold smoothing has
   nothing to act on here (the contour is manifold) and is left off because it is slow;
4. vertices are mapped with the image's own index -> physical transform
   ``physical = origin + D @ (spacing * index)``, the faces are flipped if that map is
   orientation-reversing (the case table's own orientation is asked once of a one-voxel
   mask), and outward area-weighted vertex normals are computed in physical space.

Running VTK in index space and applying the full affine map ourselves places the mesh
exactly for any origin, spacing and direction (including reflections) without relying
on VTK honouring an image direction matrix.  The windowed-sinc smoother uses uniform
(umbrella) weights, so it is linear in the coordinates and commutes with the affine
index -> physical map: smoothing in index space gives the same surface as smoothing in
physical space, also for anisotropic voxels (checked to round-off).
"""
from __future__ import annotations

import functools

import numpy as np
from vtkmodules.util.numpy_support import numpy_to_vtk, vtk_to_numpy
from vtkmodules.vtkCommonCore import vtkPoints, vtkSMPTools
from vtkmodules.vtkCommonDataModel import vtkImageData, vtkPolyData
from vtkmodules.vtkFiltersCore import vtkWindowedSincPolyDataFilter
from vtkmodules.vtkFiltersGeneral import vtkDiscreteFlyingEdges3D

from vertebraflow.geometry import mesh as _mesh
from vertebraflow.geometry.image import index_to_physical, index_to_physical_matrix

#: 6-connected islands (and enclosed background cavities) smaller than this are dropped
#: (filled) before contouring: windowed-sinc smoothing shrinks a speck of a few voxels
#: to (almost) a point, leaving zero-area triangles with undefined normals.
DEFAULT_MIN_COMPONENT_VOXELS = 10
#: This stage's columns of the cohort table ``mesh_comparison.tsv``, (column, key of ``mc.json``):
#: those of the paper's Table 1, and the checks.
TABLE1_FIELDS = (("mc_faces", "faces"), ("mc_vertices", "vertices"), ("mc_seconds", "seconds"))
TABLE_FIELDS = (("mc_volume_mm3", "volume_mm3"),)


def enable_vtk_threads(threads=True) -> str:
    """Switch VTK's SMP backend to STDThread (the wheels default to 'Sequential').

    ``threads`` may be an int to cap the thread count (e.g. a Snakemake rule's
    ``threads``); ``True`` uses all cores.  Returns the active backend name.
    """
    smp = vtkSMPTools()
    if smp.GetBackend() != "STDThread":
        smp.SetBackend("STDThread")
    if not isinstance(threads, bool) and int(threads) > 0:
        smp.Initialize(int(threads))
    return smp.GetBackend()


def _mask_array(mask_image, label=None):
    """Boolean (z, y, x) array of the inside voxels."""
    _check_mask(mask_image)
    arr = _array_view(mask_image)
    return (arr == label) if label is not None else (arr != 0)


def _check_mask(mask_image):
    if mask_image.GetDimension() != 3:
        raise ValueError(f"need a 3-D mask, got dimension {mask_image.GetDimension()}")
    if mask_image.GetNumberOfComponentsPerPixel() != 1:
        raise ValueError("need a scalar mask image")


def _array_view(mask_image):
    import SimpleITK as sitk   # lazy (0.14 s): every stage imports this module

    return sitk.GetArrayViewFromImage(mask_image)


def _padded_crop(mask_image, label=None):
    """uint8 0/1 (z, y, x) copy of the mask's bounding box with one zero voxel each side.

    Returns ``(padded, lo)`` with ``lo`` the (z, y, x) image index of the box corner, or
    ``(None, None)`` for an empty mask.  The bounding box is found on the (small)
    projections first, so only the box itself is compared and copied: one uint8 volume,
    no full-size boolean temporary.
    """
    _check_mask(mask_image)
    arr = _array_view(mask_image)
    test = arr if label is None else (arr == label)
    # max is a faster "any" for unsigned / bool voxels
    hit = np.max if test.dtype.kind in "ub" else np.any
    zs = np.flatnonzero(hit(test.reshape(test.shape[0], -1), axis=1))
    if len(zs) == 0:
        return None, None
    plane = hit(test[zs[0]:zs[-1] + 1], axis=0)
    ys = np.flatnonzero(hit(plane, axis=1))
    xs = np.flatnonzero(hit(plane, axis=0))
    lo = np.array([zs[0], ys[0], xs[0]])
    hi = np.array([zs[-1], ys[-1], xs[-1]]) + 1
    padded = np.zeros(tuple(hi - lo + 2), dtype=np.uint8)
    inner = padded.view(np.bool_)[1:-1, 1:-1, 1:-1]
    crop = arr[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
    if label is None:
        np.not_equal(crop, 0, out=inner)
    else:
        np.equal(crop, label, out=inner)
    return padded, lo


# Connected components on x-runs: scipy.ndimage.label / sitk.ConnectedComponent scan and
# write every voxel of the box, whereas a bone mask has few runs, so labelling the runs and
# the gaps between them (scipy.sparse.csgraph on overlap edges) is ~10x faster
# (docs/tuning.md).  Written by hand because no installed library labels a run-length image.

def _runs(flat):
    """(start, end) flat indices (end exclusive) of the runs of ones of a 0/1 uint8 array.

    The array's zero padding makes every run lie inside one x row.
    """
    t = np.flatnonzero(flat[1:] != flat[:-1])
    return t[0::2] + 1, t[1::2] + 1


def _overlap_pairs(a0, a1, b0, b1):
    """All (i, j) with [a0[i], a1[i]) overlapping [b0[j], b1[j]); the b intervals sorted, disjoint."""
    lo = np.searchsorted(b1, a0, side="right")
    n = np.maximum(np.searchsorted(b0, a1, side="left") - lo, 0)
    i = np.repeat(np.arange(len(a0)), n)
    first = np.repeat(lo - (np.cumsum(n) - n), n)
    return i, first + np.arange(len(i))


def _components(n_nodes, pairs):
    """Connected-component label per node (labels in order of each component's first node)."""
    # lazy: scipy.sparse costs ~0.7 s at start-up and every stage imports this module
    from scipy.sparse import coo_array
    from scipy.sparse.csgraph import connected_components

    i = np.concatenate([p[0] for p in pairs])
    j = np.concatenate([p[1] for p in pairs])
    g = coo_array((np.ones(len(i), dtype=np.int8), (i, j)), shape=(n_nodes, n_nodes))
    return connected_components(g, directed=False)[1]


def _set_intervals(flat, start, end, value):
    """``flat[start[k]:end[k]] = value`` for all k, vectorised."""
    n = end - start
    idx = np.repeat(start - (np.cumsum(n) - n), n) + np.arange(n.sum())
    flat[idx] = value


def _remove_specks(padded, min_voxels):
    """Drop 6-connected islands and fill enclosed 26-connected cavities below ``min_voxels``.

    ``padded`` is a 0/1 uint8 (z, y, x) array with a zero border, changed in place and
    returned.  The largest island is always kept; cavities are counted after the
    islands are dropped (a dropped speck inside a cavity is cavity).  Same result as
    ``scipy.ndimage.label`` with 6-connectivity on the mask, then with 26-connectivity
    on the background (tested).
    """
    nz, ny, nx = padded.shape
    flat = padded.reshape(-1)
    s, e = _runs(flat)
    if len(s) == 0:
        return padded
    # islands: runs in rows (y+1) and (z+1) sharing an x are 6-neighbours.  Of two
    # overlapping runs one contains the other's first voxel, so linking each run to the
    # run holding the voxel next to its first one (both ways) spans all overlaps.
    pairs = []
    for d in (nx, -nx, nx * ny, -nx * ny):
        i = np.flatnonzero(flat[s + d])
        pairs.append((i, np.searchsorted(s, s[i] + d, side="right") - 1))
    lab = _components(len(s), pairs)
    sizes = np.bincount(lab, weights=e - s)
    if len(sizes) > 1:
        keep = sizes >= min_voxels
        keep[np.argmax(sizes)] = True
        drop = ~keep[lab]
        if drop.any():
            _set_intervals(flat, s[drop], e[drop], 0)
            s, e = s[~drop], e[~drop]
    # cavities: the gaps between consecutive runs of one row are the only background
    # that can be enclosed (row ends touch the zero border = outside).  A gap touches
    # the background of a 26-neighbour row where [start-1, end+1) is not all island:
    # that row's outside part (before its first / after its last run) or another gap.
    row = s // nx
    inner = np.flatnonzero(row[1:] == row[:-1])
    g0, g1 = e[inner], s[inner + 1]
    if len(g0) == 0:
        return padded
    nrows = nz * ny
    first = np.arange(nrows) * nx + nx           # empty row: all outside
    last = np.arange(nrows) * nx
    r_start = np.r_[True, row[1:] != row[:-1]]
    r_end = np.r_[row[1:] != row[:-1], True]
    first[row[r_start]] = s[r_start]
    last[row[r_end]] = e[r_end]
    shifts = [(dz * ny + dy, (dz * ny + dy) * nx) for dz in (-1, 0, 1) for dy in (-1, 0, 1)
              if dz or dy]
    grow = g0 // nx
    # A gap touching the outside, or as long as min_voxels, is in a component that is
    # never filled: those all become one "keep" node, and only the others need a graph.
    big = (g1 - g0) >= min_voxels
    for dr, d in shifts:
        r = grow + dr
        big |= (g0 + d - 1 < first[r]) | (g1 + d + 1 > last[r])
    cand = np.flatnonzero(~big)
    if len(cand) == 0:
        return padded
    pos = np.full(len(g0), len(cand))              # node of each gap; big gaps -> keep node
    pos[cand] = np.arange(len(cand))
    c0, c1 = g0[cand], g1[cand]
    pairs = [(i, pos[j]) for i, j in (_overlap_pairs(c0 + d - 1, c1 + d + 1, g0, g1) for _, d in shifts)]
    lab = _components(len(cand) + 1, pairs)
    sizes = np.bincount(lab, weights=np.r_[c1 - c0, 0])
    fill = sizes < min_voxels
    fill[lab[-1]] = False
    fill = fill[lab[:-1]]
    if fill.any():
        _set_intervals(flat, c0[fill], c1[fill], 1)
    return padded


@functools.lru_cache(maxsize=None)
def _contour_faces_outward() -> bool:
    """Whether vtkDiscreteFlyingEdges3D's triangles are counter-clockwise seen from outside.

    Asked once of a one-voxel mask (8 triangles) instead of summing the signed volume of
    every mesh: the case table orients all cubes alike (the tests check consistency and
    a positive volume for every mask and direction matrix).
    """
    a = np.zeros((3, 3, 3), dtype=np.uint8)
    a[1, 1, 1] = 1
    vertices, faces = _from_contour(_discrete_flying_edges(a, (0.0, 0.0, 0.0)))
    return _mesh.signed_volume(vertices, faces) > 0


def _discrete_flying_edges(padded, origin):
    """vtkDiscreteFlyingEdges3D's label-1 boundary of a padded (z, y, x) uint8 array, spacing 1."""
    img = vtkImageData()
    img.SetDimensions(padded.shape[2], padded.shape[1], padded.shape[0])   # x fastest = C order
    img.SetSpacing(1.0, 1.0, 1.0)
    img.SetOrigin(*origin)
    img.GetPointData().SetScalars(numpy_to_vtk(padded.reshape(-1), deep=False))  # no copy
    fe = vtkDiscreteFlyingEdges3D()
    fe.SetInputData(img)
    fe.SetValue(0, 1)
    fe.ComputeNormalsOff()
    fe.ComputeGradientsOff()
    fe.ComputeScalarsOff()
    fe.Update()
    return fe.GetOutput()


def _from_contour(pd):
    """(float32 points, int64 triangles) of a flying-edges output, without copies."""
    points = vtk_to_numpy(pd.GetPoints().GetData())
    faces = vtk_to_numpy(pd.GetPolys().GetConnectivityArray()).reshape(-1, 3)
    return points, faces


def marching_cubes(
    mask_image,
    *,
    smoothing_iterations: int,
    passband: float,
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
        Windowed-sinc iterations (config ``marching_cubes.smoothing_iterations``); 0
        disables smoothing (raw discrete flying edges: vertices exactly on voxel-edge
        midpoints).
    passband : float
        Windowed-sinc pass band in (0, 2) (config ``marching_cubes.passband``); lower is
        smoother (Slicer maps its smoothing factor s to ``10**(-4 s)``: 0.02 is s = 0.42).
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
    if threads is not False:
        enable_vtk_threads(threads)
    contour = _label_contour(mask_image, label, min_component_voxels)
    points, faces = _from_contour(contour)
    if smoothing_iterations and smoothing_iterations > 0:
        points, faces = _smoothed(contour, points, smoothing_iterations, passband)
    vertices, faces = _to_physical(mask_image, points, faces)
    if return_normals:
        return vertices, faces, _mesh.vertex_normals(vertices, faces)
    return vertices, faces


def _label_contour(mask_image, label, min_component_voxels):
    """Discrete flying edges on the cropped, padded, speck-free mask, in image index space.

    The crop is padded with one zero voxel each side, which closes border contacts; point
    (i, j, k) of the VTK image is image index (i, j, k).
    """
    padded, lo = _padded_crop(mask_image, label)
    if padded is None:
        raise ValueError("mask is empty: no surface to extract")
    if min_component_voxels and min_component_voxels > 1:
        _remove_specks(padded, int(min_component_voxels))
    return _discrete_flying_edges(padded, tuple(lo[::-1].astype(np.float64) - 1.0))


def _smoothed(contour, points, smoothing_iterations, passband):
    """Windowed-sinc smoothing of the contour -> ``(points, faces)``, in float64 so that the
    flying edges' float32 vertices are not quantised."""
    pts64 = points.astype(np.float64)
    pts = vtkPoints()
    pts.SetData(numpy_to_vtk(pts64, deep=False))
    pd = vtkPolyData()
    pd.SetPoints(pts)
    pd.SetPolys(contour.GetPolys())
    sm = vtkWindowedSincPolyDataFilter()
    sm.SetInputData(pd)
    sm.SetNumberOfIterations(int(smoothing_iterations))
    sm.SetPassBand(float(passband))
    sm.BoundarySmoothingOff()
    sm.FeatureEdgeSmoothingOff()
    # The contour of a binary mask is manifold (tested), so there is no non-manifold
    # vertex for Slicer's NonManifoldSmoothingOn to act on; off, VTK takes a faster
    # path with the same vertices (tested; docs/tuning.md).
    sm.NonManifoldSmoothingOff()
    sm.NormalizeCoordinatesOn()
    sm.Update()
    return _from_contour(sm.GetOutput())


def _to_physical(mask_image, points, faces):
    """Index-space vertices mapped by the image's own affine map, the faces flipped where
    that map reflects or the case table's convention is inward (the contour's orientation
    is consistent either way)."""
    vertices = index_to_physical(mask_image, points)
    _, a = index_to_physical_matrix(mask_image)
    if (np.linalg.det(a) > 0) != _contour_faces_outward():
        faces = faces[:, ::-1]
    return vertices, np.ascontiguousarray(faces, dtype=np.int64)


def mask_voxel_volume(mask_image, label=None) -> float:
    """Number of inside voxels x voxel volume (mm^3)."""
    return float(np.prod(mask_image.GetSpacing())) * int(_mask_array(mask_image, label).sum())
