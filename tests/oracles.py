"""Test oracles: independent plain-numpy versions of what the pipeline computes with libraries.

Not pipeline code (the workflow never calls them); the tests compare the pipeline's
results against them.  Each is written from the paper's equations and imports nothing
from ``vertebraflow``, so a mistake in the module under test cannot hide in its oracle.
"""
from __future__ import annotations

import numpy as np

#: kernel name -> K(h) in the paper's sign convention (``h``, ``h^3``, ``h^2 log h``)
KERNELS = {
    "linear": lambda h: h,
    "cubic": lambda h: h ** 3,
    "thin_plate_spline": lambda h: np.where(h > 0, h ** 2 * np.log(np.where(h > 0, h, 1.0)), 0.0),
}
# Sign of each kernel's conditionally positive definite form (where the nugget goes).
_CPD_SIGN = {"linear": -1.0, "cubic": 1.0, "thin_plate_spline": 1.0}
_DRIFT_DEGREE = {"constant": 0, "linear": 1, "quadratic": 2}


def _drift_monomials(points, drift):
    """Drift monomials (N, M): 1 | x y z | x^2 y^2 z^2 xy xz yz (paper eq. 10-12)."""
    p = np.atleast_2d(np.asarray(points, dtype=np.float64))
    degree = _DRIFT_DEGREE[drift]
    cols = [np.ones(len(p))]
    if degree >= 1:
        cols += [p[:, 0], p[:, 1], p[:, 2]]
    if degree >= 2:
        x, y, z = p.T
        cols += [x * x, y * y, z * z, x * y, x * z, y * z]
    return np.column_stack(cols)


def direct_kriging_solve(initial, values, kernel="linear", drift="linear", nugget=0.0):
    """Solve the paper's eq. 14 dual kriging system directly (numpy only) -> ``(d, c)``.

    ``[[K, P], [P^T, 0]] [d; c] = [v; 0]`` with ``K_ij = K(|x_i - x_j|)`` in the paper's
    sign convention (``h``, ``h^3``, ``h^2 log h``) and ``P`` the drift monomials in
    raw coordinates. ``values`` is (N,) or (N, k) (k right-hand sides, one
    factorisation). ``d`` is (N, k), ``c`` (M, k) (squeezed like ``values``).
    ``nugget`` is added to the diagonal of the kernel's conditionally positive
    definite form (``-h``, ``h^3``, ``h^2 log h``), i.e. SciPy's ``smoothing``.
    Independent of SciPy: it is the reference the SciPy-based fit
    (:class:`vertebraflow.personalisation.kriging.KrigingDeformation`) is tested against.
    """
    x = np.asarray(initial, dtype=np.float64)
    v = np.asarray(values, dtype=np.float64)
    squeeze = v.ndim == 1
    v = v.reshape(len(x), -1)
    P = _drift_monomials(x, drift)
    n, m = P.shape
    h = np.sqrt(((x[:, None, :] - x[None, :, :]) ** 2).sum(-1))
    K = KERNELS[kernel](h) + _CPD_SIGN[kernel] * float(nugget) * np.eye(n)
    A = np.zeros((n + m, n + m))
    A[:n, :n], A[:n, n:], A[n:, :n] = K, P, P.T
    rhs = np.vstack([v, np.zeros((m, v.shape[1]))])
    sol = np.linalg.solve(A, rhs)
    d, c = sol[:n], sol[n:]
    return (d[:, 0], c[:, 0]) if squeeze else (d, c)


def direct_kriging_evaluate(points, initial, d, c, kernel="linear", drift="linear"):
    """Evaluate ``c(x) + sum_i d_i K(|x - x_i|)`` from :func:`direct_kriging_solve`'s output."""
    p = np.atleast_2d(np.asarray(points, dtype=np.float64))
    x = np.asarray(initial, dtype=np.float64)
    h = np.sqrt(((p[:, None, :] - x[None, :, :]) ** 2).sum(-1))
    return KERNELS[kernel](h) @ d + _drift_monomials(p, drift) @ c


def paper_point_cloud_coordinates(geometry, k, l, slice_index):
    """Patient coordinates (mm, LPS) of voxel indices, the paper's eq. 1-4.

    The paper writes X = ref_x + k * pixelspace_x, Y = ref_y + l * pixelspace_y
    and Z = Z_k (the slice position); for an oblique scan the same mapping is
    ``origin + D @ (spacing * [k, l, slice_index])`` with D the direction
    cosines (``geometry`` as in geometry.json), which this evaluates. Arguments
    broadcast against each other and may be fractional; the result has shape
    ``broadcast_shape + (3,)``.
    """
    index = np.stack(np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (k, l, slice_index))), axis=-1)
    d = np.asarray(geometry["direction"], dtype=float).reshape(3, 3)
    scaled = index * np.asarray(geometry["spacing"], dtype=float)
    return np.asarray(geometry["origin"], dtype=float) + scaled @ d.T


def point_to_surface_distance(points, vertices, faces):
    """Unsigned distance (mm) from each point to the closest point of a triangle surface.

    VTK's ``vtkImplicitPolyDataDistance`` (exact closest point on the triangles, ~70 us
    a point): the reference for the pipeline's vectorised distances
    (:mod:`vertebraflow.personalisation.surface_distance`) and the tests' measure of how
    far points lie from a surface.
    """
    from vtkmodules.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray, vtk_to_numpy
    from vtkmodules.vtkCommonCore import vtkDoubleArray, vtkPoints
    from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkPolyData
    from vtkmodules.vtkFiltersCore import vtkImplicitPolyDataDistance

    pts = vtkPoints()
    pts.SetData(numpy_to_vtk(np.ascontiguousarray(vertices, dtype=np.float64), deep=True))
    faces = np.asarray(faces, dtype=np.int64)
    cells = vtkCellArray()
    cells.SetData(numpy_to_vtkIdTypeArray(np.arange(0, 3 * len(faces) + 1, 3, dtype=np.int64), deep=True),
                  numpy_to_vtkIdTypeArray(faces.ravel().copy(), deep=True))
    surface = vtkPolyData()
    surface.SetPoints(pts)
    surface.SetPolys(cells)
    dist = vtkImplicitPolyDataDistance()
    dist.SetInput(surface)
    out = vtkDoubleArray()
    dist.FunctionValue(numpy_to_vtk(np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3), deep=True), out)
    return np.abs(vtk_to_numpy(out).astype(np.float64))


def inside_by_ray_parity(points, vertices, faces, direction=(0.2713, 0.4197, 0.8662)):
    """Which points lie inside a closed triangle surface: a ray from each point along a generic
    ``direction`` crosses the surface an odd number of times (plain NumPy, no VTK).

    The surface is projected onto the plane across the ray; each triangle is put in the cells
    of a 2D grid its projected box covers, so each ray is tested only against the triangles of
    its own cell (a strict 2D barycentric test, then the crossing's height along the ray). A
    direction along no axis misses edges and vertices of grid-aligned surfaces.
    """
    d = np.asarray(direction, dtype=np.float64)
    d /= np.linalg.norm(d)
    e1 = np.cross(d, np.eye(3)[np.argmin(np.abs(d))])
    e1 /= np.linalg.norm(e1)
    frame = np.stack([e1, np.cross(d, e1), d])                  # rows: across, across, along the ray
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3) @ frame.T
    tri = (np.asarray(vertices, dtype=np.float64) @ frame.T)[np.asarray(faces)]
    lo, hi = tri[:, :, :2].min(axis=1), tri[:, :, :2].max(axis=1)
    cell = 2.0 * float(np.median(hi - lo)) + 1e-12
    origin = lo.min(axis=0)
    first, last = np.floor((lo - origin) / cell).astype(np.int64), np.floor((hi - origin) / cell).astype(np.int64)
    width = int(last[:, 1].max()) + 1
    span = last - first + 1
    count = span[:, 0] * span[:, 1]
    tid = np.repeat(np.arange(len(tri)), count)
    k = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
    keys = (first[tid, 0] + k // span[tid, 1]) * width + first[tid, 1] + k % span[tid, 1]
    order = np.argsort(keys, kind="stable")
    keys, tid = keys[order], tid[order]
    pc = np.floor((p[:, :2] - origin) / cell).astype(np.int64)
    ok = (pc >= 0).all(axis=1) & (pc[:, 1] < width)
    pkey = np.where(ok, pc[:, 0] * width + pc[:, 1], -1)
    start, stop = np.searchsorted(keys, pkey, "left"), np.searchsorted(keys, pkey, "right")
    n = np.where(ok, stop - start, 0)
    pid = np.repeat(np.arange(len(p)), n)
    t = tid[np.repeat(start, n) + np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)]
    a, b, c, q = tri[t, 0], tri[t, 1], tri[t, 2], p[pid]
    v0, v1, v2 = b[:, :2] - a[:, :2], c[:, :2] - a[:, :2], q[:, :2] - a[:, :2]
    den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = (v2[:, 0] * v1[:, 1] - v1[:, 0] * v2[:, 1]) / den
        w = (v0[:, 0] * v2[:, 1] - v2[:, 0] * v0[:, 1]) / den
    height = a[:, 2] + u * (b[:, 2] - a[:, 2]) + w * (c[:, 2] - a[:, 2])
    hit = (den != 0) & (u > 0) & (w > 0) & (u + w < 1) & (height > q[:, 2])
    return np.bincount(pid[hit], minlength=len(p)) % 2 == 1
