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
The tests check the SciPy fit against an independent plain-numpy solve of the
system above in the paper's sign convention (``tests/oracles.py``).

Control points are checked before solving (:mod:`vertebraflow.personalisation.point_checks`)
and every problem is a :class:`ControlPointError` naming the file and row of the point
at fault (when the points were read with :mod:`vertebraflow.io.control_points`); an
ill-conditioned result names the initial points' file when the system's matrix (built
from them alone) is ill-conditioned, else the final points' file.
"""
from __future__ import annotations

import numpy as np
from scipy.interpolate import RBFInterpolator

from vertebraflow.anatomy import CONTROL_POINTS, ControlPointError  # noqa: F401  (re-exported)
from vertebraflow.personalisation.fits import fit_rigid, fit_similarity
from vertebraflow.personalisation.point_checks import MAX_COORDINATE_MM  # noqa: F401  (re-exported)
from vertebraflow.personalisation.point_checks import PointSet as _PointSet
from vertebraflow.personalisation.point_checks import check_flat as _check_flat
from vertebraflow.personalisation.point_checks import check_points as _check_points
from vertebraflow.personalisation.point_checks import coerce_pair as _coerce_pair

__all__ = ["CONTROL_POINTS", "ControlPointError", "KrigingDeformation", "drift_basis", "DRIFTS", "KERNELS"]

#: what the field is built on: the kriging alone, or a rigid / similarity map plus kriging
PREALIGN = ("none", "rigid", "similarity")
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


# ------------------------------------------------------------------ control point checks
def _check_geometry(ps: _PointSet, degree, tol):
    """Drift solvability of the initial points: enough points, not collinear/coplanar/on a quadric."""
    x = ps.coords
    n, m = len(x), DRIFT_TERMS[degree]
    if n < m:
        raise ps.whole(f"{n} control point(s) but a {_DRIFT_NAMES[degree]} drift has {m} terms and "
                       f"needs at least {m} points; use a lower-degree drift")
    if degree == 0:
        return
    _check_flat(ps, tol, f"the {_DRIFT_NAMES[degree]} drift's system [1, x, y, z] is singular")
    if degree == 2:
        centred = x - x.mean(axis=0)
        P = drift_basis(centred / np.abs(centred).max(), 2)
        sv = np.linalg.svd(P, compute_uv=False)
        rank = int((sv > sv[0] * 1e-10).sum())
        if rank < m:
            raise ps.whole(f"the points lie on a common quadric surface: the quadratic drift's "
                           f"monomial matrix has rank {rank} < {m}")


def _system_condition(initial, kernel, degree):
    """2-norm condition number of the (scaled) kriging matrix of ``initial``."""
    x = np.asarray(initial, dtype=np.float64)
    span = max(float(np.ptp(x, axis=0).max()), 1e-300)
    xs = (x - x.mean(axis=0)) / span
    n = len(xs)
    P = drift_basis(xs, degree)
    K = KERNELS[kernel](np.sqrt(((xs[:, None, :] - xs[None, :, :]) ** 2).sum(-1)))
    A = np.zeros((n + P.shape[1],) * 2)
    A[:n, :n], A[:n, n:], A[n:, :n] = K, P, P.T
    with np.errstate(all="ignore"):
        return float(np.linalg.cond(A))


# ------------------------------------------------------------------ the deformation
class KrigingDeformation:
    """Dual kriging displacement field through control points; ``apply`` moves points.

    Parameters
    ----------
    initial, final : dict ``{landmark: (3,)}`` (e.g. from :func:`vertebraflow.io.control_points.read_points`)
        or (N, 3) arrays in the same order. Patient mm, LPS.
    drift : 'constant' | 'linear' | 'quadratic' (or 0, 1, 2).
    kernel : 'linear' (K(h)=h, the paper's), 'cubic' (h^3) or 'thin_plate_spline' (h^2 log h).
    nugget : >= 0; 0 interpolates exactly, > 0 smooths (SciPy ``smoothing``).
    landmarks : the names required (default :data:`CONTROL_POINTS`, the six).  With dicts the
        field goes through every name both give (e.g. the six plus any extended points
        the subject's file has); a final name the initial points lack is refused.
        ``None``: dicts must give the same names; arrays any number of points.
    tol : mm; two points closer than this, or all points within this of a line/plane,
        are rejected.
    prealign : 'none' (the paper's field), 'rigid' or 'similarity': the field is the
        least-squares rigid (similarity) map of the initial points onto the final ones
        plus the kriging of what it leaves at the points,
        ``u(x) = (A x + t - x) + r(x)``.  With a linear drift the two are the same field
        (the drift reproduces any affine map); with a constant drift the rigid map is
        what far parts (the arch, ~30 mm from the six points) follow, instead of an
        affine map extrapolated from six points ~25 mm apart.

    Raises :class:`ControlPointError` (file and row named when known) for unusable
    control points and ``ValueError`` for a bad drift/kernel/nugget.
    """

    def __init__(self, initial, final, drift="linear", kernel="linear", nugget=0.0, *,
                 landmarks=CONTROL_POINTS, tol=1e-6, prealign="none"):
        self.degree = _drift_degree(drift)
        self.drift = _DRIFT_NAMES[self.degree]
        self.kernel = _kernel_name(kernel)
        self.nugget = _check_config(self.kernel, self.degree, nugget)
        self.tol = float(tol)

        src_i, src_f = _coerce_pair(initial, final, landmarks)
        for ps in (src_i, src_f):
            _check_points(ps, self.tol)
        # Final points are also refused when flat (coplanar, collinear): the field would
        # squash the vertebra (volume ratio ~0).  Their tolerance is relative to the set's
        # size: within 1e-4 of its extent of a plane is flat, whatever tol says.
        _check_geometry(src_i, self.degree, self.tol)
        span = float(np.ptp(src_f.coords, axis=0).max()) if len(src_f.coords) else 0.0
        if len(src_f.coords) >= 4:
            _check_flat(src_f, max(self.tol, 1e-4 * span), "they would flatten the vertebra")

        self.names = src_i.names
        self.initial = src_i.coords.copy()
        self.final = src_f.coords.copy()
        self.displacements = self.final - self.initial
        self._sources = (src_i, src_f)
        if prealign not in PREALIGN:
            raise ValueError(f"prealign {prealign!r}: expected one of {list(PREALIGN)}")
        self.prealign = prealign
        self.pre_A, self.pre_t = np.eye(3), np.zeros(3)
        if prealign != "none":
            try:
                self.pre_A, self.pre_t = (fit_rigid if prealign == "rigid" else fit_similarity)(
                    self.initial, self.final)
            except ValueError as exc:
                raise ControlPointError(f"no {prealign} map of the initial onto the final points ({exc})",
                                        src_f.path) from exc
        residual = self.final - (self.initial @ self.pre_A.T + self.pre_t)
        try:
            self._rbf = RBFInterpolator(self.initial, residual, kernel=self.kernel,
                                        degree=self.degree, smoothing=self.nugget)
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise ControlPointError(f"the kriging system for these control points is singular "
                                    f"({exc}); check the initial points", src_i.path) from exc
        if self.nugget == 0:
            worst = float(np.abs(self.residuals()).max())
            scale = max(np.abs(self.initial).max(), np.abs(self.final).max())
            if not np.isfinite(worst) or worst > max(1e-6, 1e-10 * scale):
                # The system's matrix is built from the initial points alone: if it is well
                # conditioned, the final points (the right-hand side) caused the residual.
                cond = _system_condition(self.initial, self.kernel, self.degree)
                culprit = src_i if not np.isfinite(cond) or cond > 1e12 else src_f
                raise ControlPointError(f"the kriging system is ill-conditioned: residual {worst:.3g} mm "
                                        f"at the control points (condition number {cond:.3g}); check the "
                                        f"{culprit.role} points", culprit.path)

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
            q = p[start:start + chunk_size]
            out[start:start + chunk_size] = self._rbf(q)
            if self.prealign != "none":
                out[start:start + chunk_size] += q @ (self.pre_A - np.eye(3)).T + self.pre_t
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
            "prealign": self.prealign,
            "max_control_displacement_mm": float(np.linalg.norm(self.displacements, axis=1).max()),
            "max_residual_mm": float(res.max()),
            "rms_residual_mm": float(np.sqrt((res ** 2).mean())),
        }

    def __repr__(self):
        return (f"KrigingDeformation({len(self.initial)} points, drift={self.drift!r}, "
                f"kernel={self.kernel!r}, nugget={self.nugget:g}, prealign={self.prealign!r})")
