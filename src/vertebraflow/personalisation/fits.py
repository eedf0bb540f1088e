"""Least-squares point fits: rigid, similarity (Umeyama 1991) and affine.

Each ``fit_*`` returns ``(A, t)`` with ``dst ~ src @ A.T + t``: the baselines the
personalisation accuracy compares dual kriging against, and the similarity with which
subject points are compared with the standard model's (:mod:`.guards`).  Closed
forms with NumPy's SVD / least squares; no library has all three in this form
(SciPy's ``Rotation.align_vectors`` fits only the rotation of centred vectors).
"""
from __future__ import annotations

import numpy as np


def _as_array(points, names=None):
    if isinstance(points, dict):
        names = list(names) if names is not None else list(points)
        return np.array([np.asarray(points[n], dtype=np.float64) for n in names]).reshape(-1, 3), names
    a = np.asarray(points, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"points of shape {a.shape}, expected (N, 3)")
    return a, names


def _pair(src, dst):
    if isinstance(src, dict):
        names = list(src)
        missing = [n for n in names if not isinstance(dst, dict) or n not in dst]
        if missing:
            raise ValueError(f"destination lacks point(s) {missing}")
        x, _ = _as_array(src, names)
        y, _ = _as_array(dst, names)
    else:
        x, _ = _as_array(src)
        y, _ = _as_array(dst)
    if x.shape != y.shape:
        raise ValueError(f"{len(x)} source but {len(y)} destination points")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ValueError("points are not finite")
    return x, y


def similarity_transform(src, dst, allow_reflection=False):
    """Least-squares similarity ``dst ~ s R src + t`` (Umeyama 1991) -> ``(s, R, t)``.

    ``src``, ``dst``: (N, 3) arrays (N >= 3, not collinear) or dicts ``{name: (3,)}``
    (matched by name, ``src``'s names).  ``R`` is a proper rotation (det +1) unless
    ``allow_reflection`` (then the best orthogonal matrix, det +-1).  ``s > 0``.
    Minimises ``sum |dst_i - (s R src_i + t)|^2``.
    """
    x, y = _pair(src, dst)
    if len(x) < 3:
        raise ValueError("a similarity in 3-D needs at least 3 points")
    mx, my = x.mean(axis=0), y.mean(axis=0)
    xc, yc = x - mx, y - my
    var_x = (xc ** 2).sum() / len(x)
    if var_x <= 0:
        raise ValueError("source points coincide")
    if np.linalg.matrix_rank(xc, tol=1e-9 * max(1.0, np.abs(xc).max())) < 2:
        raise ValueError("source points are collinear: rotation undetermined")
    cov = yc.T @ xc / len(x)
    U, D, Vt = np.linalg.svd(cov)
    S = np.ones(3)
    if not allow_reflection and np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2] = -1.0
    R = U @ np.diag(S) @ Vt
    s = float((D * S).sum() / var_x)
    t = my - s * R @ mx
    return s, R, t


def fit_rigid(src, dst):
    """Best rotation + translation (Kabsch) -> ``(R, t)``."""
    x, y = _pair(src, dst)
    mx, my = x.mean(axis=0), y.mean(axis=0)
    U, _, Vt = np.linalg.svd((y - my).T @ (x - mx))
    S = np.diag([1.0, 1.0, np.sign(np.linalg.det(U) * np.linalg.det(Vt)) or 1.0])
    R = U @ S @ Vt
    return R, my - R @ mx


def fit_similarity(src, dst):
    """Best similarity as ``(A = s R, t)``."""
    s, R, t = similarity_transform(src, dst)
    return s * R, t


def fit_affine(src, dst):
    """Best affine map (least squares, >= 4 points not coplanar) -> ``(A, t)``."""
    x, y = _pair(src, dst)
    if len(x) < 4:
        raise ValueError("an affine map in 3-D needs at least 4 points")
    X = np.c_[x, np.ones(len(x))]
    sol, *_ = np.linalg.lstsq(X, y, rcond=None)
    return sol[:3].T, sol[3]


FITS = {"rigid": fit_rigid, "similarity": fit_similarity, "affine": fit_affine}


def principal_stretches(A):
    """Singular values of the linear part ``A`` (largest first): the stretches of an affine map."""
    return np.linalg.svd(np.asarray(A, dtype=np.float64), compute_uv=False)
