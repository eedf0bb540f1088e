"""Plausibility of a personalisation: refuse impossible subject points, warn about odd results.

Refusals (:class:`~vertebraflow.anatomy.ControlPointError`, naming the subject's
file and row): :func:`check_subject_points`, after the checks of
:class:`~vertebraflow.personalisation.kriging.KrigingDeformation` (coincident, collinear, coplanar,
out-of-range points):

* after the best similarity (rotation, scale, translation; the subject's points may
  be in the radiographs' frame and scale) of the subject's six points onto the
  standard model's, their RMS distance exceeds :data:`FAR_RMS_MM`, or one of them is
  farther than :data:`FAR_POINT_MM` when the similarity is fitted on the other five,
  or an extended point farther than :data:`FAR_EXTENDED_MM`: the points are not the
  same landmarks (swapped names, left and right exchanged, a typo);
* that similarity's scale is outside :data:`SCALE_RANGE` (metres or inches for mm?).

Warnings (a ``warnings`` column, not refusals: subjects differ in size):
:func:`warnings_for` -- a principal stretch of the deformation's affine part or the
volume ratio outside :data:`PLAUSIBLE_RANGE`, an inverted tet, adjacent vertebrae
interpenetrating by more than :data:`MAX_INTERPENETRATION_MM`.
"""
from __future__ import annotations

import numpy as np

from vertebraflow.anatomy import CONTROL_POINTS, ControlPointError
from .fits import fit_affine, principal_stretches, similarity_transform
from .overlap import ClosedSurface, interpenetration

#: One of the six subject points farther than this (mm) from the standard's, the similarity
#: fitted on the other five, is refused (values met: docs/tuning.md, "Personalisation").
FAR_POINT_MM = 25.0
#: ... and so are six points whose RMS distance (mm) after their similarity exceeds this
#: (a mirror image is far above it).
FAR_RMS_MM = 10.0
#: An extended point farther than this (mm) under the six points' similarity is refused
#: (real level-to-level differences of process tips stay well below it).
FAR_EXTENDED_MM = 40.0
#: Accepted scale of the similarity from the subject's points onto the standard model's.
SCALE_RANGE = (0.5, 2.0)
#: Principal stretches and volume ratios outside this range are warned about.
PLAUSIBLE_RANGE = (0.8, 1.25)
#: Adjacent vertebrae overlapping deeper than this (mm) are warned about.
MAX_INTERPENETRATION_MM = 1.0


def _fit(y, x):
    s, R, t = similarity_transform(y, x)
    return lambda p: s * np.asarray(p) @ R.T + t, s


def check_subject_points(initial, final):
    """Refuse subject points (``final``) that no similarity brings near the standard's (``initial``).

    Both are ``{name: (3,)}``; ``final`` from :func:`~vertebraflow.io.control_points.read_points`
    (so its file and rows are named).  The six points are judged with the similarity
    fitted on them: their RMS residual, and each one's distance when the similarity is
    fitted on the other five (a single wrong point cannot hide in the fit); extended
    points by their distance under the six points' similarity.  Returns ``{"scale",
    "rms_mm", "max_mm"}`` (the six points' fit) when accepted.
    """
    path = getattr(final, "path", None)
    where = getattr(final, "locations", {}) or {}
    six = [n for n in CONTROL_POINTS if n in initial and n in final]
    if len(six) < 4:
        return {"scale": float("nan"), "rms_mm": float("nan"), "max_mm": float("nan")}
    x = np.array([np.asarray(initial[n], dtype=np.float64) for n in six])
    y = np.array([np.asarray(final[n], dtype=np.float64) for n in six])
    move, s = _fit(y, x)
    res = np.linalg.norm(move(y) - x, axis=1)
    rms = float(np.sqrt((res ** 2).mean()))
    if not SCALE_RANGE[0] <= 1.0 / s <= SCALE_RANGE[1]:
        raise ControlPointError(f"final points: they span {1.0 / s:.3g} times the standard model's points "
                                f"(accepted {SCALE_RANGE[0]:g}-{SCALE_RANGE[1]:g}); are they in mm?", path)

    def refuse(name, dist, what, hint):
        raise ControlPointError(f"final point: {what} it is {dist:.1f} mm from the standard's{hint}",
                                path, where.get(name), name)

    if rms > FAR_RMS_MM:
        s2, R2, t2 = similarity_transform(y, x, allow_reflection=True)
        mirror = float(np.sqrt(((s2 * y @ R2.T + t2 - x) ** 2).sum(axis=1).mean()))
        hint = (f"; a mirror image fits with RMS {mirror:.1f} mm: left and right swapped?"
                if np.linalg.det(R2) < 0 and mirror < 0.5 * rms else "")
        k = int(np.argmax(res))
        refuse(six[k], res[k], "after the best similarity onto the standard model's points",
               f" (RMS of the six: {rms:.1f} mm; at most {FAR_RMS_MM:g} mm accepted){hint}")
    for k, name in enumerate(six):
        others = np.arange(len(six)) != k
        loo, _ = _fit(y[others], x[others])
        d = float(np.linalg.norm(loo(y[k]) - x[k]))
        if d > FAR_POINT_MM:
            refuse(name, d, "after the best similarity of the other five onto the standard model's points",
                   f" (at most {FAR_POINT_MM:g} mm accepted): a typo, another landmark, another bone?")
    for name in (n for n in initial if n in final and n not in six):
        d = float(np.linalg.norm(move(final[name]) - np.asarray(initial[name], dtype=np.float64)))
        if d > FAR_EXTENDED_MM:
            refuse(name, d, "after the six points' best similarity onto the standard model's",
                   f" (at most {FAR_EXTENDED_MM:g} mm accepted for an extended point)")
    return {"scale": float(1.0 / s), "rms_mm": rms, "max_mm": float(res.max())}


def affine_part(points, moved):
    """Least-squares affine map ``moved ~ points @ A.T + t`` of a deformation, sampled on ``points``."""
    return fit_affine(points, moved)


def deformation_plausibility(points, moved, volume_ratio, inverted_tets):
    """``{"stretch_max", "stretch_mid", "stretch_min", "volume_ratio", "inverted_tets"}``."""
    A, _ = affine_part(points, moved)
    s = principal_stretches(A)
    return {"stretch_max": float(s[0]), "stretch_mid": float(s[1]), "stretch_min": float(s[2]),
            "volume_ratio": float(volume_ratio), "inverted_tets": int(inverted_tets)}


def warnings_for(row):
    """Warning texts for one deformation row (keys of :func:`deformation_plausibility`, and
    optionally ``interpenetration_mm`` / ``interpenetration_with``)."""
    lo, hi = PLAUSIBLE_RANGE
    out = []
    stretched = [f"{row[k]:.2f}" for k in ("stretch_max", "stretch_mid", "stretch_min") if not lo <= row[k] <= hi]
    if stretched:
        out.append(f"principal stretch {', '.join(stretched)} outside {lo:g}-{hi:g}")
    if not lo <= row["volume_ratio"] <= hi:
        out.append(f"volume ratio {row['volume_ratio']:.2f} outside {lo:g}-{hi:g}")
    if row["inverted_tets"] > 0:
        out.append(f"{row['inverted_tets']} inverted tet(s)")
    depth = row.get("interpenetration_mm")
    if depth is not None and np.isfinite(depth) and depth > MAX_INTERPENETRATION_MM:
        out.append(f"interpenetrates {row.get('interpenetration_with')} by {depth:.1f} mm "
                   f"(> {MAX_INTERPENETRATION_MM:g} mm)")
    return out


def interpenetration_depth(mesh_a, mesh_b):
    """Deepest point (mm) of either closed surface ``(vertices, faces)`` inside the other (0 when
    they do not overlap); see :mod:`.overlap`.  Both must be closed and outward oriented."""
    return interpenetration(ClosedSurface(*mesh_a), ClosedSurface(*mesh_b))
