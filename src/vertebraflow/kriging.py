"""Dual kriging personalisation of a standard vertebra model (the paper's eq. 9-15).

The displacement field ``u(x)`` (mm, LPS) that carries the six *initial* control
points (on the standard model) onto the six *final* ones (from the subject's
stereo-radiographs) is, per coordinate,

    u(x) = c(x) + sum_i d_i K(h_i),     h_i = |x - x_i|  (3D Euclidean)

with the drift ``c(x)`` constant (``c1``), linear (``c1 + c2 x + c3 y + c4 z``) or
quadratic (10 terms) and the generalised covariance ``K(h) = h`` (default), ``h^3``
or ``h^2 log h``. Imposing ``u(x_i) = final_i - initial_i`` and the drift's
orthogonality conditions gives the paper's eq. 14 system, one per vertebra, solved
once for the three right-hand sides (x, y, z displacements):

    [ K    P ] [d]   [v]        K_ij = K(|x_i - x_j|),  P_ik = p_k(x_i) (drift basis)
    [ P^T  0 ] [c] = [0]

Every vertex then moves to ``x + u(x)``. Interpolating displacements or final
positions is the same field when the drift contains ``x, y, z`` (linear, quadratic);
with a constant drift only the displacement form leaves far-away parts in place,
so the displacement is what is interpolated.

:class:`KrigingDeformation` solves the system with
``scipy.interpolate.RBFInterpolator(initial, final - initial, kernel, degree, smoothing=nugget)``.
SciPy writes the linear kernel as ``-r`` (its conditionally positive definite
sign); that only flips the sign of ``d``, the fitted field is identical.
:func:`direct_kriging_solve` is an independent plain-numpy solve of the system
above in the paper's sign convention, used by the tests to check the SciPy fit.

Control points are checked before solving and every problem is a
:class:`ControlPointError` naming the file and row of the point at fault (when the
points were read with :mod:`vertebraflow.landmarks_io`).
"""
from __future__ import annotations

import numpy as np

from .landmarks_io import LANDMARKS, ControlPointError, Landmarks  # noqa: F401  (re-exported)

__all__ = [
    "LANDMARKS", "ControlPointError", "KrigingDeformation", "direct_kriging_solve",
    "direct_kriging_evaluate", "drift_basis", "deform_mesh_points", "tet_inversions",
    "self_intersections", "DRIFTS", "KERNELS",
]

#: drift name -> polynomial degree (SciPy's ``degree``)
DRIFTS = {"constant": 0, "linear": 1, "quadratic": 2}
#: number of drift terms per degree (M in the (N+M) x (N+M) system)
DRIFT_TERMS = {0: 1, 1: 4, 2: 10}
#: kernel name -> K(h) in the paper's sign convention
KERNELS = {
    "linear": lambda h: h,
    "cubic": lambda h: h ** 3,
    "thin_plate_spline": lambda h: np.where(h > 0, h ** 2 * np.log(np.where(h > 0, h, 1.0)), 0.0),
}
_KERNEL_ALIASES = {"thin_plate": "thin_plate_spline", "tps": "thin_plate_spline"}
# Sign that makes each kernel conditionally positive definite (SciPy's convention);
# the nugget is added to the diagonal of that form (the kriging nugget effect).
_CPD_SIGN = {"linear": -1.0, "cubic": 1.0, "thin_plate_spline": 1.0}
# Lowest drift degree for which the system is well posed (Fasshauer ch. 8, as SciPy).
_MIN_DEGREE = {"linear": 0, "cubic": 1, "thin_plate_spline": 1}
_DRIFT_NAMES = {v: k for k, v in DRIFTS.items()}


def _drift_degree(drift) -> int:
    if isinstance(drift, str) and drift.lower() in DRIFTS:
        return DRIFTS[drift.lower()]
    if isinstance(drift, (int, np.integer)) and not isinstance(drift, bool) and int(drift) in DRIFT_TERMS:
        return int(drift)
    raise ValueError(f"drift {drift!r}: expected one of {list(DRIFTS)} (or degree 0, 1, 2)")


def _kernel_name(kernel) -> str:
    name = _KERNEL_ALIASES.get(str(kernel).lower(), str(kernel).lower())
    if name not in KERNELS:
        raise ValueError(f"kernel {kernel!r}: expected one of {list(KERNELS)}")
    return name


def _check_config(kernel, degree, nugget):
    if degree < _MIN_DEGREE[kernel]:
        raise ValueError(
            f"kernel {kernel!r} needs at least a {_DRIFT_NAMES[_MIN_DEGREE[kernel]]} drift "
            f"(with a {_DRIFT_NAMES[degree]} drift the kriging system is not well posed)")
    nugget = float(nugget)
    if not np.isfinite(nugget) or nugget < 0:
        raise ValueError(f"nugget {nugget!r} must be a finite number >= 0")
    return nugget


def drift_basis(points, drift="linear"):
    """Drift monomials at ``points`` (N, 3) -> (N, M): 1 | x y z | x^2 y^2 z^2 xy xz yz."""
    p = np.atleast_2d(np.asarray(points, dtype=np.float64))
    degree = _drift_degree(drift)
    cols = [np.ones(len(p))]
    if degree >= 1:
        cols += [p[:, 0], p[:, 1], p[:, 2]]
    if degree >= 2:
        x, y, z = p.T
        cols += [x * x, y * y, z * z, x * y, x * z, y * z]
    return np.column_stack(cols)


# ------------------------------------------------------------------ independent reference solve
def direct_kriging_solve(initial, values, kernel="linear", drift="linear", nugget=0.0):
    """Solve the paper's eq. 14 dual kriging system directly (numpy only) -> ``(d, c)``.

    ``[[K, P], [P^T, 0]] [d; c] = [v; 0]`` with ``K_ij = K(|x_i - x_j|)`` in the paper's
    sign convention (``h``, ``h^3``, ``h^2 log h``) and ``P`` = :func:`drift_basis` in
    raw coordinates. ``values`` is (N,) or (N, k) (k right-hand sides, one
    factorisation). ``d`` is (N, k), ``c`` (M, k) (squeezed like ``values``).
    ``nugget`` is added to the diagonal of the kernel's conditionally positive
    definite form (``-h``, ``h^3``, ``h^2 log h``), i.e. SciPy's ``smoothing``.
    Independent of SciPy: it is the reference the SciPy-based fit is tested against.
    """
    x = np.asarray(initial, dtype=np.float64)
    v = np.asarray(values, dtype=np.float64)
    squeeze = v.ndim == 1
    v = v.reshape(len(x), -1)
    kernel = _kernel_name(kernel)
    P = drift_basis(x, drift)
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
    return KERNELS[_kernel_name(kernel)](h) @ d + drift_basis(p, drift) @ c


# ------------------------------------------------------------------ control point checks
class _PointSet:
    """Coordinates of one control point set plus where each point came from."""

    def __init__(self, role, coords, names, path=None, locations=None):
        self.role, self.coords, self.names = role, coords, names
        self.path, self.locations = path, locations or {}

    def error(self, i, message):
        name = self.names[i] if self.names is not None else None
        where = self.locations.get(name) if name is not None else None
        if where is None and self.path is None:
            where = f"point {i}" if name is None else None
        return ControlPointError(f"{self.role} point: {message}", self.path, where, name)

    def describe(self, i):
        name = self.names[i] if self.names is not None else None
        where = self.locations.get(name) if name is not None else None
        parts = [p for p in (where, None if name is None else f"landmark {name!r}") if p]
        return ", ".join(parts) or f"point {i}"

    def whole(self, message):
        return ControlPointError(f"{self.role} points: {message}", self.path)


def _coerce(points, role, landmarks, names=None):
    """-> _PointSet with coordinates (N, 3) ordered by ``names`` (or LANDMARKS)."""
    path = getattr(points, "path", None)
    locations = getattr(points, "locations", None) or {}
    if isinstance(points, dict):
        given = list(points)
        if names is None:
            names = list(landmarks) if landmarks is not None else given
        expected = set(names)
        unknown = [n for n in given if n not in expected]
        missing = [n for n in names if n not in points]
        if unknown:
            name = unknown[0]
            what = f"expected the landmarks {list(names)}"
            raise ControlPointError(
                f"{role} point: unknown landmark name{'' if len(unknown) == 1 else 's ' + str(unknown)}; {what}",
                path, locations.get(name), name)
        if missing:
            raise ControlPointError(f"{role} points: missing landmark(s) {missing}; "
                                    f"have {given}, need {list(names)}", path)
        rows = []
        for i, n in enumerate(names):
            a = np.asarray(points[n], dtype=np.float64)
            if a.shape != (3,):
                raise _PointSet(role, None, names, path, locations).error(
                    i, f"position has shape {a.shape}, expected (3,)")
            rows.append(a)
        coords = np.array(rows, dtype=np.float64).reshape(-1, 3)
    else:
        coords = np.asarray(points, dtype=np.float64)
        if coords.ndim != 2 or coords.shape[1] != 3:
            raise ControlPointError(f"{role} points: array of shape {coords.shape}, expected (N, 3)", path)
        if names is None and landmarks is not None:
            names = list(landmarks)
        if names is not None and len(coords) != len(names):
            raise ControlPointError(f"{role} points: {len(coords)} given, expected {len(names)}"
                                    + (f" ({list(names)})" if landmarks is not None else ""), path)
    return _PointSet(role, coords, None if names is None else list(names), path, locations)


def _check_points(ps: _PointSet, tol):
    x = ps.coords
    bad = np.flatnonzero(~np.all(np.isfinite(x), axis=1))
    if len(bad):
        i = int(bad[0])
        raise ps.error(i, f"position {x[i].tolist()} is not finite")
    dist = np.sqrt(((x[:, None, :] - x[None, :, :]) ** 2).sum(-1))
    iu = np.triu_indices(len(x), k=1)
    close = np.flatnonzero(dist[iu] <= tol)
    if len(close):
        i, j = int(iu[0][close[0]]), int(iu[1][close[0]])
        raise ps.error(j, f"position {x[j].tolist()} coincides with {ps.describe(i)} "
                          f"(distance {dist[i, j]:.3g} mm <= {tol:g} mm): two landmarks at one place")


def _check_geometry(ps: _PointSet, degree, tol):
    """Drift solvability: enough points, not collinear/coplanar/on a quadric."""
    x = ps.coords
    n, m = len(x), DRIFT_TERMS[degree]
    if n < m:
        raise ps.whole(f"{n} control point(s) but a {_DRIFT_NAMES[degree]} drift has {m} terms and "
                       f"needs at least {m} points; use a lower-degree drift")
    if degree == 0:
        return
    centred = x - x.mean(axis=0)
    _, s, vt = np.linalg.svd(centred, full_matrices=False)
    off_line = np.linalg.norm(centred - np.outer(centred @ vt[0], vt[0]), axis=1).max()
    if off_line <= tol:
        raise ps.whole(f"all {n} points are collinear (max distance to their line {off_line:.3g} mm); "
                       f"the {_DRIFT_NAMES[degree]} drift's system [1, x, y, z] is singular")
    off_plane = np.abs(centred @ vt[2]).max()
    if off_plane <= tol:
        raise ps.whole(f"all {n} points are coplanar (max distance to their plane {off_plane:.3g} mm); "
                       f"the {_DRIFT_NAMES[degree]} drift's system [1, x, y, z] is singular (rank 3 < 4)")
    if degree == 2:
        P = drift_basis(centred / np.abs(centred).max(), 2)
        sv = np.linalg.svd(P, compute_uv=False)
        rank = int((sv > sv[0] * 1e-10).sum())
        if rank < m:
            raise ps.whole(f"the points lie on a common quadric surface: the quadratic drift's "
                           f"monomial matrix has rank {rank} < {m}")


# ------------------------------------------------------------------ the deformation
class KrigingDeformation:
    """Dual kriging displacement field through control points; ``apply`` moves points.

    Parameters
    ----------
    initial, final : dict ``{landmark: (3,)}`` (e.g. from :func:`landmarks_io.read_points`)
        or (N, 3) arrays in the same order. Patient mm, LPS.
    drift : 'constant' | 'linear' | 'quadratic' (or 0, 1, 2).
    kernel : 'linear' (K(h)=h, the paper's), 'cubic' (h^3) or 'thin_plate_spline' (h^2 log h).
    nugget : >= 0; 0 interpolates exactly, > 0 smooths (SciPy ``smoothing``).
    landmarks : the names required (default :data:`LANDMARKS`, exactly six);
        ``None`` accepts any names/number of points.
    tol : mm; two points closer than this, or all points within this of a line/plane,
        are rejected.

    Raises :class:`ControlPointError` (file and row named when known) for unusable
    control points and ``ValueError`` for a bad drift/kernel/nugget.
    """

    def __init__(self, initial, final, drift="linear", kernel="linear", nugget=0.0, *,
                 landmarks=LANDMARKS, tol=1e-6):
        from scipy.interpolate import RBFInterpolator

        self.degree = _drift_degree(drift)
        self.drift = _DRIFT_NAMES[self.degree]
        self.kernel = _kernel_name(kernel)
        self.nugget = _check_config(self.kernel, self.degree, nugget)
        self.tol = float(tol)

        src_i = _coerce(initial, "initial", landmarks)
        src_f = _coerce(final, "final", landmarks, names=src_i.names)
        if len(src_f.coords) != len(src_i.coords):
            raise ControlPointError(f"{len(src_i.coords)} initial but {len(src_f.coords)} final points",
                                    src_f.path or src_i.path)
        for ps in (src_i, src_f):
            _check_points(ps, self.tol)
        _check_geometry(src_i, self.degree, self.tol)

        self.names = src_i.names
        self.initial = src_i.coords.copy()
        self.final = src_f.coords.copy()
        self.displacements = self.final - self.initial
        self._sources = (src_i, src_f)
        try:
            self._rbf = RBFInterpolator(self.initial, self.displacements, kernel=self.kernel,
                                        degree=self.degree, smoothing=self.nugget)
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise ControlPointError(f"the kriging system for these control points is singular "
                                    f"({exc}); check the initial points", src_i.path) from exc
        if self.nugget == 0:
            worst = float(np.abs(self.residuals()).max())
            if not np.isfinite(worst) or worst > max(1e-6, 1e-10 * np.abs(self.initial).max()):
                raise ControlPointError(f"the kriging system is ill-conditioned: residual {worst:.3g} mm "
                                        f"at the control points; check the initial points", src_i.path)

    # -- evaluation
    def displacement(self, points, chunk_size=1_000_000):
        """Displacement field u(x) (mm) at ``points`` (N, 3) or (3,)."""
        p = np.asarray(points, dtype=np.float64)
        single = p.ndim == 1
        p = np.atleast_2d(p)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"points of shape {np.shape(points)}, expected (N, 3)")
        if len(p) == 0:
            return np.zeros((0, 3)) if not single else np.zeros(3)
        out = np.empty_like(p)
        for start in range(0, len(p), int(chunk_size)):
            out[start:start + chunk_size] = self._rbf(p[start:start + chunk_size])
        return out[0] if single else out

    def apply(self, points, chunk_size=1_000_000):
        """Moved points ``x + u(x)`` (same shape as ``points``)."""
        p = np.asarray(points, dtype=np.float64)
        return p + self.displacement(p, chunk_size)

    __call__ = apply

    def residuals(self):
        """(N, 3) ``apply(initial) - final`` in mm: ~0 for nugget 0, larger with smoothing."""
        return self.apply(self.initial) - self.final

    def summary(self) -> dict:
        """Scalars for a report table."""
        res = np.linalg.norm(self.residuals(), axis=1)
        return {
            "control_points": int(len(self.initial)),
            "drift": self.drift,
            "kernel": self.kernel,
            "nugget": self.nugget,
            "max_control_displacement_mm": float(np.linalg.norm(self.displacements, axis=1).max()),
            "max_residual_mm": float(res.max()),
            "rms_residual_mm": float(np.sqrt((res ** 2).mean())),
        }

    def __repr__(self):
        return (f"KrigingDeformation({len(self.initial)} points, drift={self.drift!r}, "
                f"kernel={self.kernel!r}, nugget={self.nugget:g})")


def deform_mesh_points(points, initial, final, **kw):
    """Move ``points`` (N, 3) by the kriging field through ``initial -> final``.

    Keyword arguments go to :class:`KrigingDeformation` (drift, kernel, nugget, ...).
    """
    return KrigingDeformation(initial, final, **kw).apply(points)


# ------------------------------------------------------------------ quality checks after deforming
def tet_inversions(nodes, tets) -> int:
    """Tets with ``det[v1-v0, v2-v0, v3-v0] <= 0`` (inverted or flat; VTK orientation)."""
    t = np.asarray(tets, dtype=np.int64)
    if len(t) == 0:
        return 0
    p = np.asarray(nodes, dtype=np.float64)[t]
    det = np.einsum("ij,ij->i", p[:, 1] - p[:, 0], np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]))
    return int((~(det > 0)).sum())  # NaN counts as inverted


def self_intersections(vertices, faces) -> int:
    """Faces of a triangle mesh that intersect another face of it (MeshLab's test)."""
    import pymeshlab

    faces = np.asarray(faces)
    if len(faces) == 0:
        return 0
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(np.asarray(vertices, dtype=np.float64), faces.astype(np.int32)))
    ms.compute_selection_by_self_intersections_per_face()  # returns None; result is the selection
    return int(np.asarray(ms.current_mesh().face_selection_array()).sum())
