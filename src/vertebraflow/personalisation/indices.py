"""Spinal indices by their clinical definitions, measured on the personalised geometry.

All in patient mm, LPS (+x left, +y posterior, +z superior); angles in degrees.

Per vertebra (:func:`vertebra_axes`, :func:`endplate_planes`)
    * superior axis ``e_s``: inferior -> superior end plate centre; lateral axis ``e_l``:
      right -> left pedicle centre (midpoint of its superior and inferior points),
      made orthogonal to ``e_s``; posterior ``e_p = e_s x e_l``.
    * end plate planes: least-squares planes (SVD) through the vertebra's surface
      vertices that face within 45 degrees of ``+e_s`` (superior plate) or ``-e_s``
      (inferior), lie within :data:`ENDPLATE_RADIUS_MM` of the plate centre across
      ``e_s`` and 5 mm below to 3 mm above it along its normal side; their normals are
      oriented towards ``+e_s``.  Without a surface, the plane through the plate's four
      rim points (extended set), if the file has them.
    * coronal angle of a plate (as a PA radiograph sees its edge): the line where the
      plate meets a coronal plane, ``d = y x n``, from +x towards +z:
      ``atan2(d.z, d.x)``; positive = the patient's left side higher.
    * sagittal angle (as a lateral radiograph sees it): ``d = n x x``, from +y
      (posterior) towards +z: ``atan2(d.z, d.y)``; positive = the back of the plate higher
      (as the sacral end plate).
    * frontal tilt: the coronal angle of ``e_l`` (``atan2(e_l.z, e_l.x)``).
    * axial rotation: the angle about the vertebra's own superior axis from the
      patient's lateral axis (+x, projected on the plane normal to ``e_s``) to ``e_l``,
      right-handed about ``e_s``: positive = the left pedicle turned posteriorly, the body
      towards the patient's left.

Spinal indices (:func:`spine_indices`)
    * **Cobb angle**: the largest ``|coronal(superior plate of U) - coronal(inferior plate
      of L)|`` over vertebrae U above L (the most tilted end vertebrae).  Convex to the
      left when U's plate is higher on the left side (positive difference).
    * **lumbar lordosis**: ``sagittal(S1 superior) - sagittal(L1 superior)`` when S1 is
      present, else ``sagittal(L5 inferior) - sagittal(L1 superior)`` (the output says
      which); positive = lordotic.
    * **thoracic kyphosis**: ``sagittal(T4 superior) - sagittal(T12 inferior)``;
      positive = kyphotic.
    * axial rotation per vertebra, as above.
An index that cannot be measured is ``None`` with a ``reason``.
"""
from __future__ import annotations

import numpy as np

from vertebraflow.anatomy import CONTROL_POINTS, canonical_level, sorted_levels
from vertebraflow.geometry.mesh import vertex_normals

#: End plate vertices: within this distance (mm) of the plate centre across the superior axis.
ENDPLATE_RADIUS_MM = 12.0
#: ... and facing within this angle (deg) of the plate's direction.
ENDPLATE_FACING_DEG = 45.0
#: ... and from this far (mm) on the body's side of the plate centre ...
ENDPLATE_DEPTH_MM = 5.0
#: ... to this far (mm) on the disc's side.
ENDPLATE_RISE_MM = 3.0

_X, _Y = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])


def _unit(v):
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v)
    if not np.isfinite(n) or n < 1e-9:
        raise ValueError("a zero-length axis")
    return v / n


def _need(points, names):
    missing = [n for n in names if n not in points]
    if missing:
        raise ValueError(f"control points lack {missing}")
    return {n: np.asarray(points[n], dtype=np.float64) for n in names}


def vertebra_axes(points):
    """``(origin, R)`` of one vertebra from its six points; ``R`` columns: lateral, posterior, superior."""
    p = _need(points, CONTROL_POINTS)
    e_s = _unit(p["endplate_superior_center"] - p["endplate_inferior_center"])
    left = 0.5 * (p["left_pedicle_superior"] + p["left_pedicle_inferior"])
    right = 0.5 * (p["right_pedicle_superior"] + p["right_pedicle_inferior"])
    lat = left - right
    e_l = _unit(lat - (lat @ e_s) * e_s)
    e_p = np.cross(e_s, e_l)
    origin = 0.5 * (p["endplate_superior_center"] + p["endplate_inferior_center"])
    return origin, np.column_stack([e_l, e_p, e_s])


def coronal_angle(normal):
    d = np.cross(_Y, normal)
    return float(np.degrees(np.arctan2(d[2], d[0])))


def sagittal_angle(normal):
    d = np.cross(normal, _X)
    return float(np.degrees(np.arctan2(d[2], d[1])))


def _plane(points):
    c = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    return c, vt[2]


def endplate_planes(points, surface=None):
    """``{"superior"|"inferior": {"centre", "normal", "vertices", "source"}}`` of one vertebra.

    ``surface``: (vertices, faces) of the (personalised) vertebra; without it the rim
    points (``endplate_{plate}_{anterior,posterior,left,right}``) are used.
    """
    origin, R = vertebra_axes(points)
    e_s = R[:, 2]
    out = {}
    if surface is not None:
        v = np.asarray(surface[0], dtype=np.float64)
        n = vertex_normals(v, surface[1])
    for plate, sign in (("superior", 1.0), ("inferior", -1.0)):
        centre = np.asarray(points[f"endplate_{plate}_center"], dtype=np.float64)
        if surface is not None:
            rel = v - centre
            along = rel @ e_s * sign                 # > 0: towards the disc
            across = np.linalg.norm(rel - np.outer(rel @ e_s, e_s), axis=1)
            sel = ((across <= ENDPLATE_RADIUS_MM) & (along >= -ENDPLATE_DEPTH_MM) & (along <= ENDPLATE_RISE_MM)
                   & (sign * (n @ e_s) >= np.cos(np.radians(ENDPLATE_FACING_DEG))))
            if sel.sum() < 10:
                raise ValueError(f"only {int(sel.sum())} surface vertices on the {plate} end plate")
            c, normal = _plane(v[sel])
            source, count = "surface", int(sel.sum())
        else:
            rims = [f"endplate_{plate}_{r}" for r in ("anterior", "posterior", "left", "right")]
            rim = _need(points, rims)
            c, normal = _plane(np.array([rim[r] for r in rims]))
            source, count = "rim points", 4
        normal = normal if normal @ e_s > 0 else -normal
        out[plate] = {"centre": c, "normal": normal, "vertices": count, "source": source}
    return out


def axial_rotation(R):
    """Rotation (deg) about the vertebra's own superior axis of its lateral axis from the patient's."""
    e_l, e_s = R[:, 0], R[:, 2]
    x = _unit(_X - (_X @ e_s) * e_s)
    return float(np.degrees(np.arctan2(np.cross(x, e_l) @ e_s, x @ e_l)))


def level_measures(points, surface=None):
    """Per-vertebra measures (JSON-serialisable): frame, tilt, rotation, end plate angles."""
    origin, R = vertebra_axes(points)
    out = {"origin_mm": origin.tolist(), "superior_axis": R[:, 2].tolist(),
           "frontal_tilt_deg": float(np.degrees(np.arctan2(R[2, 0], R[0, 0]))),
           "axial_rotation_deg": axial_rotation(R)}
    try:
        planes = endplate_planes(points, surface)
    except ValueError as exc:
        out["endplates"] = None
        out["endplate_reason"] = str(exc)
        return out
    out["endplates"] = {plate: {"coronal_deg": coronal_angle(p["normal"]), "sagittal_deg": sagittal_angle(p["normal"]),
                                "normal": p["normal"].tolist(), "centre_mm": p["centre"].tolist(),
                                "vertices": p["vertices"], "source": p["source"]}
                        for plate, p in planes.items()}
    return out


def _cobb(levels, per):
    have = [lv for lv in levels if per[lv]["endplates"]]
    if len(have) < 2:
        return {"angle_deg": None, "upper_level": None, "lower_level": None, "convex_side": None,
                "reason": f"{len(have)} level(s) with end plate planes; a Cobb angle needs two"}
    best = None
    for i, up in enumerate(have):
        for lo in have[i + 1:]:
            diff = per[up]["endplates"]["superior"]["coronal_deg"] - per[lo]["endplates"]["inferior"]["coronal_deg"]
            if best is None or abs(diff) > abs(best[2]):
                best = (up, lo, diff)
    up, lo, diff = best
    return {"angle_deg": float(abs(diff)), "upper_level": up, "lower_level": lo,
            "convex_side": None if abs(diff) < 1e-9 else ("left" if diff > 0 else "right"),
            "method": "coronal angle between the superior end plate of the upper and the inferior end plate "
                      "of the lower end vertebra, the pair (upper above lower) that maximises it"}


def _sagittal_between(per, upper, lower, sign, what, note=None):
    for lv, plate in (upper, lower):
        if lv not in per or not per[lv]["endplates"]:
            return {"angle_deg": None, "upper": f"{upper[0]} {upper[1]}", "lower": f"{lower[0]} {lower[1]}",
                    "reason": f"{lv} {'is not present' if lv not in per else 'has no end plate planes'}"}
    a = per[upper[0]]["endplates"][upper[1]]["sagittal_deg"]
    b = per[lower[0]]["endplates"][lower[1]]["sagittal_deg"]
    out = {"angle_deg": float(sign * (b - a)), "upper": f"{upper[0]} {upper[1]}", "lower": f"{lower[0]} {lower[1]}",
           "method": f"sagittal angle between the {upper[0]} {upper[1]} and the {lower[0]} {lower[1]} end plate; "
                     f"positive = {what}"}
    if note:
        out["note"] = note
    return out


def spine_indices(points_by_level, surfaces_by_level=None) -> dict:
    """Per-level measures and the spinal indices (JSON-serialisable); see the module docstring.

    ``points_by_level``: ``{level: {name: (3,)}}``; ``surfaces_by_level``: ``{level:
    (vertices, faces)}`` of the personalised vertebrae (else the rim points are used).
    """
    if not points_by_level:
        raise ValueError("no levels given")
    levels = sorted_levels(points_by_level)
    surfaces = surfaces_by_level or {}
    per = {lv: level_measures(points_by_level[lv], surfaces.get(lv)) for lv in levels}
    canon = {canonical_level(lv): lv for lv in levels}
    if "S1" in canon:
        lower, note = (canon["S1"], "superior"), "L1 superior to S1 superior"
    else:
        lower, note = (canon.get("L5", "L5"), "inferior"), "S1 not present: L1 superior to L5 inferior"
    lordosis = _sagittal_between(per, (canon.get("L1", "L1"), "superior"), lower, 1.0, "lordotic", note)
    kyphosis = _sagittal_between(per, (canon.get("T4", "T4"), "superior"), (canon.get("T12", "T12"), "inferior"),
                                 -1.0, "kyphotic")
    return {
        "levels": [str(lv) for lv in levels],
        "per_level": {str(lv): per[lv] for lv in levels},
        "cobb": _cobb(levels, per),
        "lordosis": lordosis,
        "kyphosis": kyphosis,
        "axial_rotation_deg": {str(lv): per[lv]["axial_rotation_deg"] for lv in levels},
        "conventions": {
            "frame": "LPS mm; superior = inferior -> superior end plate centre, lateral = right -> left pedicle "
                     "centre orthogonalised, posterior = superior x lateral",
            "endplate": "least-squares plane through the surface vertices facing the plate (within 45 deg), "
                        f"within {ENDPLATE_RADIUS_MM:g} mm of its centre; normal towards superior",
            "coronal_deg": "atan2(d.z, d.x), d = y x normal; positive = patient's left side higher",
            "sagittal_deg": "atan2(d.z, d.y), d = normal x x; positive = back of the plate higher",
            "axial_rotation_deg": "about the vertebra's superior axis, from the patient's +x to its lateral axis; "
                                  "positive = body turned to the patient's left",
        },
    }
