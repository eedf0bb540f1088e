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
