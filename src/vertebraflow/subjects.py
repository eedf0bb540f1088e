"""Control points of the bundled example subjects (what a subject sheet personalises to).

Two generators; both return *final* control points (``{landmark: (3,) array}``, patient
mm, LPS) in the frame of our standard models, to pair with the *initial* points detected
on those models (:mod:`vertebraflow.landmarks`):

:func:`paper_subject_final_points`
    The reference paper's subject (Table 2 / Table 3, ``data/control_points/
    paper_subject{1,2}.csv``).  The paper gives initial points on *its* standard model
    and final points from stereo-radiography, both in the paper's own model frame.  A
    similarity (scale, rotation, translation; :func:`similarity_transform`) is fitted
    mapping the paper's initial points onto our detected initial points of the level,
    and applied to the paper's final points (``final_ours = s R final_paper + t``) or,
    with ``transfer="displacement"``, to the paper's displacements only
    (``final_ours = initial_ours + s R (final_paper - initial_paper)``).

:func:`scoliosis_demo_final_points`
    A synthetic scoliotic lumbar spine with a known Cobb angle: each level's own
    control points moved rigidly onto a prescribed frontal curve, so that
    :func:`vertebraflow.spine.spine_indices` measures exactly the imposed Cobb angle.
"""
from __future__ import annotations

import numpy as np

from .landmarks_io import LANDMARKS, Landmarks, read_point_pairs
from .spine import level_angles, sorted_levels, vertebra_frame


def _as_array(points, names=None):
    if isinstance(points, dict):
        names = list(names) if names is not None else list(points)
        return np.array([np.asarray(points[n], dtype=np.float64) for n in names]).reshape(-1, 3), names
    a = np.asarray(points, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"points of shape {a.shape}, expected (N, 3)")
    return a, names


def similarity_transform(src, dst, allow_reflection=False):
    """Least-squares similarity ``dst ~ s R src + t`` (Umeyama 1991) -> ``(s, R, t)``.

    ``src``, ``dst``: (N, 3) arrays (N >= 3, not collinear) or dicts ``{name: (3,)}``
    (matched by name, ``src``'s names).  ``R`` is a proper rotation (det +1) unless
    ``allow_reflection`` (then the best orthogonal matrix, det +-1).  ``s > 0``.
    Minimises ``sum |dst_i - (s R src_i + t)|^2``.
    """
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
    if len(x) < 3:
        raise ValueError("a similarity in 3-D needs at least 3 points")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ValueError("points are not finite")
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


def apply_similarity(points, s, R, t):
    """``s R p + t`` for (N, 3) arrays or ``{name: (3,)}`` dicts (returns the same kind)."""
    if isinstance(points, dict):
        return Landmarks({n: s * R @ np.asarray(p, dtype=np.float64) + t for n, p in points.items()})
    p = np.asarray(points, dtype=np.float64)
    return s * p @ R.T + t


def _rms(a, b):
    return float(np.sqrt(((a - b) ** 2).sum(axis=1).mean()))


TRANSFERS = ("position", "displacement")


def paper_subject_fit(paper_csv, our_initial_landmarks, transfer="position") -> dict:
    """The similarity from the paper's model frame to ours, and the subject's final points.

    ``transfer``:

    * ``"position"`` (default): ``final = s R final_paper + t``, the paper's final points
      mapped into our frame.  The kriging from our initial points then carries both the
      subject's deformation *and* the misfit between the paper's initial points and
      ours (``rms_mm``), which is large when the two landmark sets are not defined
      alike.
    * ``"displacement"``: ``final = our_initial + s R (final_paper - initial_paper)``,
      only the subject's displacements, rotated and scaled into our frame; the misfit
      does not enter.

    Returns ``{"s", "R", "t", "rms_mm", "residuals_mm" {name: mm}, "reflection_rms_mm",
    "reflection_s", "reflection_det", "left_is_left", "transfer", "paper_initial",
    "paper_final", "final"}``.  The proper (det +1) fit is the one used; the best fit
    allowing a reflection is reported so that a handedness mismatch between the paper's
    frame and LPS would show (a reflection fitting much better).  ``left_is_left``: the
    lateral axis (right -> left pedicle midpoint) of the mapped paper points points the
    same way as ours (it must: left stays patient left).

    With the bundled files and the lumbar CT's L1..L5 the proper fit is also the best
    orthogonal one (the paper's frame is right-handed: x posterior, y left, z
    inferior), but its RMS is 12.8-14.4 mm with ``s`` 0.30-0.33: the paper's points
    are not placed like ours (its pedicle points are ~75 mm apart laterally and span
    the front of the body, its end plate line is ~65 mm long; ours are on the pedicles'
    medial walls ~20 mm apart, end plate ~38 mm), so no similarity maps one set onto
    the other.  With ``"position"`` the kriged L3 then loses a third of its volume
    (volume ratio 0.62-0.66, height 44 -> 60-71 mm); with ``"displacement"`` the
    ratio is 1.00-1.21.
    """
    if transfer not in TRANSFERS:
        raise ValueError(f"transfer={transfer!r}: expected one of {TRANSFERS}")
    initial, final = read_point_pairs(paper_csv)
    names = list(LANDMARKS)
    for pts, role in ((initial, "paper initial"), (final, "paper final"), (our_initial_landmarks, "our initial")):
        missing = [n for n in names if n not in pts]
        if missing:
            raise ValueError(f"{role} points lack {missing}")
    ours = {n: np.asarray(our_initial_landmarks[n], dtype=np.float64) for n in names}
    pi, _ = _as_array(initial, names)
    pf, _ = _as_array(final, names)
    oi, _ = _as_array(ours, names)
    s, R, t = similarity_transform(pi, oi)
    s_r, R_r, t_r = similarity_transform(pi, oi, allow_reflection=True)
    mapped = apply_similarity(pi, s, R, t)
    if transfer == "position":
        out = apply_similarity(pf, s, R, t)
    else:
        out = oi + s * (pf - pi) @ R.T
    mapped_final = Landmarks({n: out[i] for i, n in enumerate(names)})
    _, R_ours = vertebra_frame(ours)
    _, R_mapped = vertebra_frame({n: mapped[i] for i, n in enumerate(names)})
    return {
        "s": s, "R": R, "t": t,
        "rms_mm": _rms(mapped, oi),
        "residuals_mm": {n: float(np.linalg.norm(mapped[i] - oi[i])) for i, n in enumerate(names)},
        "reflection_rms_mm": _rms(apply_similarity(pi, s_r, R_r, t_r), oi),
        "reflection_s": s_r,
        "reflection_det": float(np.linalg.det(R_r)),
        "left_is_left": bool(R_mapped[:, 0] @ R_ours[:, 0] > 0),
        "transfer": transfer,
        "paper_initial": initial, "paper_final": final,
        "final": mapped_final,
    }


def paper_subject_final_points(paper_csv, our_initial_landmarks, transfer="position"):
    """The paper's subject's final points in our model's frame -> ``(final_points, fit_rms_mm)``.

    ``paper_csv``: a paired file (``landmark,initial_x..z,final_x..z``, the paper's frame).
    ``our_initial_landmarks``: our detected initial points of the level to personalise.
    The proper similarity (no reflection) mapping the paper's initial points onto ours
    in the least-squares sense is applied to the paper's final points
    (``transfer="position"``) or to its displacements (``"displacement"``, added to our
    initial points); see :func:`paper_subject_fit`.  ``fit_rms_mm`` is the RMS distance
    between the mapped paper initial points and ours.
    """
    fit = paper_subject_fit(paper_csv, our_initial_landmarks, transfer=transfer)
    return fit["final"], fit["rms_mm"]


# ------------------------------------------------------------------ synthetic scoliosis
def _rot_frontal(angle_deg):
    """Rotation about the patient's AP axis raising the left side by ``angle_deg``.

    It rotates the x-z components of a vector by +angle (x towards z) and leaves y
    unchanged, so it adds exactly ``angle_deg`` to the frontal tilt of any lateral axis.
    """
    a = np.radians(angle_deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


def scoliosis_demo_final_points(standard_landmarks_by_level, cobb_deg=25.0, lateral_shift_mm=None,
                                convex="left", tilts_deg=None):
    """Synthetic scoliotic spine: each level's own control points moved rigidly onto a curve.

    ``standard_landmarks_by_level``: ``{level: {landmark: (3,)}}`` (our standard models'
    initial points, LPS mm, e.g. L1..L5 of the lumbar CT).  For each level ``i``
    (cranial -> caudal, frame origin ``o_i`` from :func:`spine.vertebra_frame`):

    1. its natural frontal tilt ``phi_i`` (:func:`spine.level_angles`) is removed and the
       imposed tilt ``theta_i`` applied in one rotation about the patient's
       antero-posterior (y) axis through ``o_i`` by ``theta_i - phi_i``.  That rotation
       changes the x-z direction of the lateral axis only, so the measured frontal tilt
       becomes exactly ``theta_i`` (the axial rotation and end plate slope change only
       by the small amount the natural pose couples into them);
    2. the level is shifted laterally (+x) by ``shift_i``.

    Tilts: ``theta`` goes linearly from ``+cobb/2`` (most cranial level) to ``-cobb/2``
    (most caudal) for a curve convex to the patient's ``convex="left"`` (signs swapped
    for ``"right"``), or ``tilts_deg`` ``{level: deg}`` as given (then the Cobb angle is
    ``max - min`` of them).  Shifts: the curve whose tangent is each level's tilted
    superior axis, ``dx/dz = -tan(theta)``, integrated (trapezoid) over the origins'
    heights and offset so that the two end levels keep their place (``shift = 0``);
    ``lateral_shift_mm`` (a number) rescales that curve so its largest shift has this
    magnitude.

    Returns ``(final_by_level, truth)``: ``final_by_level`` ``{level: Landmarks}`` and
    ``truth`` (JSON-serialisable) ``{"cobb_deg", "upper_level", "lower_level",
    "convex_side", "levels", "per_level": {level: {"natural_frontal_tilt_deg",
    "imposed_frontal_tilt_deg", "rotation_deg", "lateral_shift_mm", "origin_mm",
    "rotation", "translation"}}}`` where ``final = rotation @ initial + translation``.
    """
    levels = sorted_levels(standard_landmarks_by_level)
    if len(levels) < 2:
        raise ValueError("a scoliotic curve needs at least two levels")
    if convex not in ("left", "right"):
        raise ValueError(f"convex={convex!r}: expected 'left' or 'right'")
    if tilts_deg is None:
        sign = 1.0 if convex == "left" else -1.0
        theta = dict(zip(levels, sign * np.linspace(cobb_deg / 2.0, -cobb_deg / 2.0, len(levels))))
    else:
        missing = [lv for lv in levels if lv not in tilts_deg]
        if missing:
            raise ValueError(f"tilts_deg lacks level(s) {missing}")
        theta = {lv: float(tilts_deg[lv]) for lv in levels}

    origins = {lv: vertebra_frame(standard_landmarks_by_level[lv])[0] for lv in levels}
    natural = {lv: level_angles(standard_landmarks_by_level[lv])["frontal_tilt_deg"] for lv in levels}

    # lateral curve: dx/dz = -tan(theta) along the origins' heights, ends fixed at 0
    z = np.array([origins[lv][2] for lv in levels])
    slope = -np.tan(np.radians([theta[lv] for lv in levels]))
    x = np.concatenate([[0.0], np.cumsum(0.5 * (slope[1:] + slope[:-1]) * np.diff(z))])
    frac = (z - z[0]) / (z[-1] - z[0]) if z[-1] != z[0] else np.linspace(0, 1, len(z))
    x = x - (x[0] + frac * (x[-1] - x[0]))
    if lateral_shift_mm is not None:
        peak = np.abs(x).max()
        x = x * (float(lateral_shift_mm) / peak) if peak > 0 else x
    shift = dict(zip(levels, x))

    final, per = {}, {}
    for lv in levels:
        lm = standard_landmarks_by_level[lv]
        rot_deg = theta[lv] - natural[lv]
        Rf = _rot_frontal(rot_deg)
        o = origins[lv]
        trans = o - Rf @ o + np.array([shift[lv], 0.0, 0.0])
        final[lv] = Landmarks({n: Rf @ np.asarray(lm[n], dtype=np.float64) + trans for n in LANDMARKS})
        per[str(lv)] = {
            "natural_frontal_tilt_deg": float(natural[lv]),
            "imposed_frontal_tilt_deg": float(theta[lv]),
            "rotation_deg": float(rot_deg),
            "lateral_shift_mm": float(shift[lv]),
            "origin_mm": [float(v) for v in o],
            "rotation": Rf.tolist(),
            "translation": [float(v) for v in trans],
        }
    hi = max(levels, key=lambda lv: theta[lv])
    lo = min(levels, key=lambda lv: theta[lv])
    upper, lower = sorted([hi, lo], key=levels.index)
    cobb = theta[hi] - theta[lo]
    d = theta[upper] - theta[lower]
    truth = {
        "cobb_deg": float(cobb),
        "upper_level": str(upper), "lower_level": str(lower),
        "convex_side": None if cobb < 1e-9 else ("left" if d > 0 else "right"),
        "levels": [str(lv) for lv in levels],
        "method": "each level rotated about the patient AP (y) axis through its frame origin by "
                  "(imposed - natural) frontal tilt, then shifted laterally along the curve "
                  "dx/dz = -tan(tilt); Cobb = max - min imposed tilt",
        "per_level": per,
    }
    return final, truth


def synthetic_cohort(standard_landmarks_by_level, n_subjects, seed=0, max_cobb_deg=40.0, noise_mm=0.5):
    """Final control points for a generated cohort (benchmarks, scale tests).

    Each subject is a :func:`scoliosis_demo_final_points` spine with its own Cobb angle
    (uniform in ``[0, max_cobb_deg]``) and convex side, and Gaussian noise of
    ``noise_mm`` per coordinate on every control point (stereo-radiographic
    reconstruction error). Deterministic for a given ``seed``.

    Returns ``{subject_id: ({level: Landmarks}, truth)}`` with ids ``cohort0001``...
    """
    rng = np.random.default_rng(seed)
    width = max(4, len(str(n_subjects)))
    out = {}
    for i in range(1, n_subjects + 1):
        cobb = float(rng.uniform(0.0, max_cobb_deg))
        convex = "left" if rng.random() < 0.5 else "right"
        if len(standard_landmarks_by_level) > 1:
            final, truth = scoliosis_demo_final_points(standard_landmarks_by_level, cobb_deg=cobb, convex=convex)
        else:  # one level: no curve, only the noise
            final = {lv: Landmarks(dict(lm)) for lv, lm in standard_landmarks_by_level.items()}
            truth = {"cobb_deg": 0.0, "levels": list(final)}
        for lv, lm in final.items():
            final[lv] = Landmarks({n: np.asarray(p, dtype=np.float64) + rng.normal(0.0, noise_mm, 3)
                                   for n, p in lm.items()})
        truth["noise_mm"] = noise_mm
        out[f"cohort{i:0{width}d}"] = (final, truth)
    return out
