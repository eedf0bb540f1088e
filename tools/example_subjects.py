"""Control points of the bundled example subjects (what a subject sheet personalises to).

Not pipeline code: the workflow reads the subjects' control points from ``data/subjects``;
these generators make them (``tools/make_example_subjects.py``, ``tools/make_cohort.py``)
and the tests and benchmarks check and use them.  Import it with ``tools/`` on
``sys.path`` (``tests/conftest.py`` and the tools put it there).

Two generators; both return *final* control points (``{landmark: (3,) array}``, patient
mm, LPS) in the frame of our standard models, to pair with the *initial* points detected
on those models (:mod:`vertebraflow.personalisation.control_points`):

:func:`paper_subject_final_points`
    The reference paper's subject (Table 2 / Table 3, ``data/control_points/
    paper_subject{1,2}.csv``), read through the documented name mapping
    (:data:`~vertebraflow.anatomy.PAPER_NAMES`: front = superior, back = inferior,
    the paper's left = the patient's right).  The paper gives initial points on *its*
    standard model and final points from stereo-radiography, both in the paper's own
    frame.  A similarity (scale, rotation, translation) is fitted mapping the paper's
    initial points onto our detected points of the level and applied to the paper's
    final points (``final_ours = s R final_paper + t``) or, with
    ``transfer="displacement"``, to the paper's displacements only
    (``final_ours = initial_ours + s R (final_paper - initial_paper)``).

:func:`scoliosis_demo_final_points`
    A synthetic scoliotic lumbar spine: each whole level rotated about its own superior
    axis (the apex most: axial rotation towards the convexity), then about the
    patient's antero-posterior axis (frontal tilt, a C curve), then shifted along the
    curve.  Its truth (the indices by their definitions on the rotated geometry) is
    computed from the rotations, not read back from a measurement.
"""
from __future__ import annotations

import numpy as np

from vertebraflow.anatomy import CONTROL_POINTS
from vertebraflow.io.control_points import ControlPoints, read_point_pairs
from vertebraflow.personalisation.fits import _as_array, similarity_transform
from vertebraflow.personalisation.indices import (axial_rotation, coronal_angle, endplate_planes, sagittal_angle,
                                                  vertebra_axes)
from vertebraflow.anatomy import sorted_levels


def apply_similarity(points, s, R, t):
    """``s R p + t`` for (N, 3) arrays or ``{name: (3,)}`` dicts (returns the same kind)."""
    if isinstance(points, dict):
        return ControlPoints({n: s * R @ np.asarray(p, dtype=np.float64) + t for n, p in points.items()})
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
      ours (``rms_mm``).
    * ``"displacement"``: ``final = our_initial + s R (final_paper - initial_paper)``,
      only the subject's displacements, rotated and scaled into our frame; the misfit
      does not enter.

    Returns ``{"s", "R", "t", "rms_mm", "residuals_mm" {name: mm}, "reflection_rms_mm",
    "reflection_s", "reflection_det", "left_is_left", "transfer", "paper_initial",
    "paper_final", "final"}``.  The proper (det +1) fit is the one used; the best fit
    allowing a reflection is reported so that a handedness mismatch would show (a
    reflection fitting much better).  ``left_is_left``: the lateral axis (right -> left
    pedicle centre) of the mapped paper points points the same way as ours.

    With the bundled files and the lumbar CT's L1..L5, read through the mapping, the
    proper fit is the best orthogonal one with RMS 5.1-6.2 mm and ``s`` 0.45-0.51 mm
    per paper unit; keeping the paper's left as the patient's left only a reflection
    fits (RMS 14.3-15.1 mm for any rotation), ``tests/test_subjects.py``.
    """
    if transfer not in TRANSFERS:
        raise ValueError(f"transfer={transfer!r}: expected one of {TRANSFERS}")
    initial, final = read_point_pairs(paper_csv)
    names = list(CONTROL_POINTS)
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
    mapped_final = ControlPoints({n: out[i] for i, n in enumerate(names)})
    _, R_ours = vertebra_axes(ours)
    _, R_mapped = vertebra_axes({n: mapped[i] for i, n in enumerate(names)})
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

    See :func:`paper_subject_fit`.
    """
    fit = paper_subject_fit(paper_csv, our_initial_landmarks, transfer=transfer)
    return fit["final"], fit["rms_mm"]


# ------------------------------------------------------------------ synthetic scoliosis
def rotation_about(axis, angle_deg):
    """Right-handed rotation matrix about a unit ``axis`` (Rodrigues)."""
    k = np.asarray(axis, dtype=np.float64)
    k = k / np.linalg.norm(k)
    a = np.radians(angle_deg)
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(a) * K + (1.0 - np.cos(a)) * K @ K


def frontal_rotation(angle_deg):
    """Rotation about the patient's AP axis raising the left side by ``angle_deg``.

    It turns the x-z components of every vector by +angle (x towards z) and keeps y, so
    it adds exactly ``angle_deg`` to the coronal angle of any line or plane.
    """
    return rotation_about([0.0, -1.0, 0.0], angle_deg)


def scoliosis_demo_final_points(standard_landmarks_by_level, cobb_deg=25.0, apex_rotation_deg=15.0,
                                lateral_shift_mm=None, convex="left", tilts_deg=None, axial_deg=None,
                                standard_surfaces=None):
    """Synthetic scoliotic spine: each whole level rotated and shifted by known amounts.

    ``standard_landmarks_by_level``: ``{level: {landmark: (3,)}}`` (our standard models'
    points, LPS mm, e.g. L1..L5 of the lumbar CT).  For each level (cranial ->
    caudal), about its origin ``o`` (the midpoint of its end plate centres):

    1. an axial rotation ``alpha`` about its own superior axis (inferior -> superior end
       plate centre): ``apex_rotation_deg`` at the middle level, falling linearly to 0
       at the end levels, towards the convex side (the body turns to the convexity);
    2. a frontal rotation ``theta`` about the patient's AP axis (:func:`frontal_rotation`):
       linearly from ``+cobb/2`` (most cranial) to ``-cobb/2`` (most caudal) for a curve
       convex to the patient's left (signs swapped for ``"right"``), or ``tilts_deg``;
    3. a lateral shift along the curve whose tangent turns with ``theta``
       (``dx/dz = -tan(theta)``, integrated over the origins' heights, ends fixed), or
       rescaled so that its largest shift is ``lateral_shift_mm``.

    ``final = rotation @ (p - o) + o + shift``.  Returns ``(final_by_level, truth)``;
    ``truth`` (JSON-serialisable) has the imposed angles, each level's ``rotation`` and
    ``translation``, and -- with ``standard_surfaces`` ``{level: (vertices, faces)}`` --
    the indices by their definitions on the rotated geometry (``cobb_deg``,
    ``upper_level``, ``lower_level``, ``convex_side``, per-level end plate angles and
    axial rotations): the standard surfaces' end plate normals turned by the known
    rotations (:func:`rotated_truth`).
    """
    levels = sorted_levels(standard_landmarks_by_level)
    if len(levels) < 2:
        raise ValueError("a scoliotic curve needs at least two levels")
    if convex not in ("left", "right"):
        raise ValueError(f"convex={convex!r}: expected 'left' or 'right'")
    sign = 1.0 if convex == "left" else -1.0
    n = len(levels)
    if tilts_deg is None:
        theta = dict(zip(levels, sign * np.linspace(cobb_deg / 2.0, -cobb_deg / 2.0, n)))
    else:
        missing = [lv for lv in levels if lv not in tilts_deg]
        if missing:
            raise ValueError(f"tilts_deg lacks level(s) {missing}")
        theta = {lv: float(tilts_deg[lv]) for lv in levels}
    if axial_deg is None:
        mid = (n - 1) / 2.0
        alpha = {lv: sign * apex_rotation_deg * max(0.0, 1.0 - abs(i - mid) / max(mid, 1e-9))
                 for i, lv in enumerate(levels)}
    else:
        alpha = {lv: float(axial_deg.get(lv, 0.0)) for lv in levels}

    frames = {lv: vertebra_axes(standard_landmarks_by_level[lv]) for lv in levels}
    z = np.array([frames[lv][0][2] for lv in levels])
    slope = -np.tan(np.radians([theta[lv] for lv in levels]))
    x = np.concatenate([[0.0], np.cumsum(0.5 * (slope[1:] + slope[:-1]) * np.diff(z))])
    frac = (z - z[0]) / (z[-1] - z[0]) if z[-1] != z[0] else np.linspace(0, 1, len(z))
    x = x - (x[0] + frac * (x[-1] - x[0]))
    if lateral_shift_mm is not None:
        peak = np.abs(x).max()
        x = x * (float(lateral_shift_mm) / peak) if peak > 0 else x
    shift = dict(zip(levels, x))

    final, per, rotations = {}, {}, {}
    for lv in levels:
        o, R0 = frames[lv]
        rot = frontal_rotation(theta[lv]) @ rotation_about(R0[:, 2], alpha[lv])
        trans = o - rot @ o + np.array([shift[lv], 0.0, 0.0])
        lm = standard_landmarks_by_level[lv]
        final[lv] = ControlPoints({name: rot @ np.asarray(p, dtype=np.float64) + trans for name, p in lm.items()})
        rotations[lv] = (rot, trans)
        per[str(lv)] = {"imposed_frontal_rotation_deg": float(theta[lv]),
                        "imposed_axial_rotation_deg": float(alpha[lv]),
                        "lateral_shift_mm": float(shift[lv]), "origin_mm": [float(v) for v in o],
                        "rotation": rot.tolist(), "translation": [float(v) for v in trans]}
    truth = {
        "levels": [str(lv) for lv in levels], "convex": convex,
        "imposed_cobb_deg": float(max(theta.values()) - min(theta.values())),
        "method": "each level rotated about its own superior axis (axial rotation, apex most), then about the "
                  "patient's AP axis (frontal tilt, a C curve), then shifted laterally along the curve",
        "per_level": per,
    }
    if standard_surfaces is not None:
        measured = rotated_truth(standard_landmarks_by_level, standard_surfaces, rotations)
        for lv, values in measured.pop("levels_truth").items():
            per[lv] |= values
        truth |= measured
    return final, truth


def rotated_truth(standard_landmarks_by_level, standard_surfaces, rotations):
    """Indices by their definitions on whole levels turned by known rotations (no measurement of the result).

    The end plate planes and axes of the *standard* levels are turned by each level's
    rotation (``{level: (R, t)}``); the coronal/sagittal angles, axial rotations and the
    Cobb angle follow from the definitions (:mod:`vertebraflow.personalisation.indices`).
    """
    per, plates = {}, {}
    for lv, (rot, _) in rotations.items():
        _, R0 = vertebra_axes(standard_landmarks_by_level[lv])
        planes = endplate_planes(standard_landmarks_by_level[lv], standard_surfaces[lv])
        plates[lv] = {p: rot @ planes[p]["normal"] for p in planes}
        per[str(lv)] = {"axial_rotation_deg": axial_rotation(rot @ R0),
                        "superior_coronal_deg": coronal_angle(plates[lv]["superior"]),
                        "inferior_coronal_deg": coronal_angle(plates[lv]["inferior"]),
                        "superior_sagittal_deg": sagittal_angle(plates[lv]["superior"]),
                        "inferior_sagittal_deg": sagittal_angle(plates[lv]["inferior"])}
    levels = sorted_levels(rotations)
    best = None
    for i, up in enumerate(levels):
        for lo in levels[i + 1:]:
            d = per[str(up)]["superior_coronal_deg"] - per[str(lo)]["inferior_coronal_deg"]
            if best is None or abs(d) > abs(best[2]):
                best = (up, lo, d)
    up, lo, d = best
    return {"cobb_deg": float(abs(d)), "upper_level": str(up), "lower_level": str(lo),
            "convex_side": None if abs(d) < 1e-9 else ("left" if d > 0 else "right"),
            "levels_truth": per}


def synthetic_cohort(standard_landmarks_by_level, n_subjects, seed=0, max_cobb_deg=40.0, noise_mm=0.5):
    """Final control points for a generated cohort (benchmarks, scale tests).

    Each subject is a :func:`scoliosis_demo_final_points` spine with its own Cobb angle
    (uniform in ``[0, max_cobb_deg]``), convex side and apical rotation (0-20 deg), and
    Gaussian noise of ``noise_mm`` per coordinate on every control point
    (stereo-radiographic reconstruction error). Deterministic for a given ``seed``.

    Returns ``{subject_id: ({level: ControlPoints}, truth)}`` with ids ``cohort0001``...
    """
    rng = np.random.default_rng(seed)
    width = max(4, len(str(n_subjects)))
    out = {}
    for i in range(1, n_subjects + 1):
        cobb = float(rng.uniform(0.0, max_cobb_deg))
        convex = "left" if rng.random() < 0.5 else "right"
        apex = float(rng.uniform(0.0, 20.0))
        if len(standard_landmarks_by_level) > 1:
            final, truth = scoliosis_demo_final_points(standard_landmarks_by_level, cobb_deg=cobb, convex=convex,
                                                       apex_rotation_deg=apex)
        else:  # one level: no curve, only the noise
            final = {lv: ControlPoints(dict(lm)) for lv, lm in standard_landmarks_by_level.items()}
            truth = {"imposed_cobb_deg": 0.0, "levels": list(final)}
        for lv, lm in final.items():
            final[lv] = ControlPoints({n: np.asarray(p, dtype=np.float64) + rng.normal(0.0, noise_mm, 3)
                                   for n, p in lm.items()})
        truth["noise_mm"] = noise_mm
        out[f"cohort{i:0{width}d}"] = (final, truth)
    return out


__all__ = ["apply_similarity", "paper_subject_fit", "paper_subject_final_points", "scoliosis_demo_final_points", "rotated_truth",
           "synthetic_cohort", "rotation_about", "frontal_rotation"]
