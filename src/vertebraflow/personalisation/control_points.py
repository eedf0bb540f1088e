"""The control points of one segmented vertebra, detected on its standard model.

``detect_control_points(mask_image, surface)`` takes a binary SimpleITK mask of one
vertebra (any spacing, origin, direction) and its surface, and returns
``{name: np.array([x, y, z])}`` in patient mm, LPS: the six stereo-radiographic points of Aubin et al. (1997) and
Delorme et al. (2003) (:data:`~vertebraflow.anatomy.CONTROL_POINTS`) and, unless
``extended=False``, the extended set (:data:`~vertebraflow.anatomy.EXTENDED`).
Every point lies on the vertebra's surface (the ``surface`` given: the standard model's
marching-cubes surface in the workflow).  Left is the patient's left (+x in LPS), also
for a mirrored mask.  All directions are the vertebra's own (:mod:`.frame`: left, posterior,
superior), so the points turn with the vertebra.

The six
    ``endplate_superior_center`` / ``endplate_inferior_center``: where the body's axis
    (through the body centroid along the superior axis) leaves the body through its
    superior / inferior end plate (the outermost crossing, so a hollow body does not
    matter).
    ``{left,right}_pedicle_{superior,inferior}``: the top and bottom of the pedicle's
    outline as a PA radiograph sees it (the pedicle "eye").  The pedicle is measured on
    sections normal to the antero-posterior axis (coronal) in a window beside the
    canal, from 1 mm in front of the canal's front to 10 mm behind it; its isthmus is
    the section whose bone (largest component, >= 20 mm^2) is lowest (smoothed over
    1.5 mm).  The points are where a line along the superior axis through that
    section's centroid crosses the surface nearest the section's top and bottom.
Extended (optional)
    ``spinous_process_tip`` (most posterior bone within 10 mm of the midline, behind
    the canal), ``{left,right}_transverse_process_tip`` (most lateral bone behind the
    body's back wall), ``{left,right}_superior_articular_tip`` (highest bone 8-30 mm
    beside the midline behind the pedicles), ``{left,right}_inferior_articular_tip``
    (lowest bone 6-25 mm beside the midline behind the pedicles), and the end-plate
    rims ``endplate_{superior,inferior}_{anterior,posterior,left,right}``: corners of the
    body's mid-sagittal (anterior/posterior) and mid-coronal (left/right) outline, the
    extreme body vertex along the 45-degree diagonal (e.g. anterior + superior),
    averaged over the vertices within 0.5 mm of the extreme (stable on a bevelled corner).

Limitations: superior must be within ~45 degrees of patient +z (head); a vertebra cut by
the scan (T12 at the top of the bundled lumbar CT) has no superior end plate, so its
"end plate" points are on the cut face (a warning says so); a mask that holds more than
one vertebra or other bone gives an ambiguous body axis (warning) or no canal
(:class:`DetectionError`).  Hand-written: no library detects vertebral landmarks.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage as ndi

from vertebraflow.anatomy import EXTENDED, CONTROL_POINTS
from vertebraflow.geometry import mesh as _mesh
from vertebraflow.io.control_points import ControlPoints
from .surface_queries import corner as _corner, ray_hits
from .frame import (WORK_SPACING_MM, FrameGrid, DetectionError, analyse, largest, mask_frame, prepare_mask,
                    touches_border)

__all__ = ["detect_control_points", "ControlPointDetails", "DetectionError"]

#: Grid spacing (mm) of the volume around the canal in which the pedicles are measured.
PEDICLE_SPACING_MM = 0.5
#: Pedicle sections: from this far (mm) in front of the canal's front ...
PEDICLE_SEARCH_FRONT_MM = 1.0
#: ... to this far behind it.
PEDICLE_SEARCH_BACK_MM = 10.0
#: The window beside the canal: from this far (mm) inside the canal's lateral edge ...
PEDICLE_WINDOW_MEDIAL_MM = 3.0
#: ... to this far outside it.
PEDICLE_WINDOW_LATERAL_MM = 18.0
#: A section touching the window's medial edge along this much height (mm) or more is still the body.
PEDICLE_MAX_CONTACT_MM = 2.0
#: The isthmus is looked for this far (mm) behind the pedicle's first free section.
PEDICLE_RUN_MM = 3.0
#: The pedicle's centre: the centroid of the section's points at least this fraction of its
#: largest inscribed radius deep.
PEDICLE_CORE = 0.8
#: Spacing (mm) of the bundle of lines whose surface crossings are averaged into a pedicle point.
PEDICLE_BUNDLE_MM = 1.0
#: Smallest section (mm^2) that counts as a pedicle.
PEDICLE_MIN_AREA_MM2 = 20.0


@dataclass
class ControlPointDetails:
    """Intermediate measurements of :func:`detect_control_points` (patient mm, LPS)."""

    points: ControlPoints
    center: np.ndarray                 # body centroid
    axes: np.ndarray                   # 3x3, columns: left, posterior, superior unit vectors
    canal_center: np.ndarray
    canal_area_mm2: float              # hole area in the projection along the superior axis
    canal_closing_mm: float            # 0 if the canal was an enclosed hole as it is
    body_height_mm: float              # superior - inferior end plate centre
    pedicles: dict                     # side -> {"y_mm", "height_mm", "area_mm2", "centre"} (frame mm)
    warnings: list = field(default_factory=list)


# ------------------------------------------------------------------ the body: end plates
def _near_body(verts_u, analysis):
    """Vertices within ~2 mm of a body voxel (vertices sit on its boundary)."""
    grid = analysis.grid
    near = ndi.binary_dilation(analysis.body, iterations=2)
    idx = np.round(grid.to_index(verts_u)).astype(int)
    ok = np.all((idx >= 0) & (idx < np.array(near.shape[::-1])), axis=1)
    out = np.zeros(len(verts_u), dtype=bool)
    out[ok] = near[idx[ok, 2], idx[ok, 1], idx[ok, 0]]
    return out


def _endplate_centres(tri_u, body_u):
    """Superior and inferior end plate centres: outermost crossings of the body axis (frame mm).

    (Centring on each end plate's surface patch instead made the six points of adjacent
    levels less alike: docs/tuning.md.)
    """
    bc = body_u.mean(axis=0)
    reach = float(np.ptp(body_u[:, 2])) + 10.0
    out = {}
    for name, sign in (("superior", 1.0), ("inferior", -1.0)):
        d = np.array([0.0, 0.0, sign])
        hits = ray_hits(bc, d, reach, tri_u)
        if len(hits) == 0:
            raise DetectionError(f"the body's axis does not cross its {name} end plate")
        out[name] = bc + hits[-1] * d
    return out


def _rims(verts_u, near_body, centre_sup, centre_inf, body_u):
    """End plate rims: corners of the body's mid-sagittal and mid-coronal outline (vertex indices)."""
    bc = body_u.mean(axis=0)
    mid = 0.5 * (centre_sup + centre_inf)
    out = {}
    sagittal = near_body & (np.abs(verts_u[:, 0] - bc[0]) <= 1.0)
    coronal = near_body & (np.abs(verts_u[:, 1] - bc[1]) <= 1.0)
    sagittal &= verts_u[:, 1] <= body_u[:, 1].max() + 1.0
    v = verts_u - mid
    for plate, s in (("superior", 1.0), ("inferior", -1.0)):
        half = (s * v[:, 2]) > 0
        for rim, band, score in (("anterior", sagittal, -v[:, 1]), ("posterior", sagittal, v[:, 1]),
                                 ("left", coronal, v[:, 0]), ("right", coronal, -v[:, 0])):
            k = _corner(verts_u, band & half, score + s * v[:, 2])
            if k is None:
                raise DetectionError(f"no body surface for the {plate} end plate's {rim} rim")
            out[f"endplate_{plate}_{rim}"] = k
    return out


# ------------------------------------------------------------------ the pedicles
class _Canal:
    """The canal's projection hole (coarse frame grid) in frame mm."""

    def __init__(self, grid, canal):
        rows, cols = np.nonzero(canal)
        self.front = grid.lo[1] + grid.sp * rows.min()            # y of the body's back wall
        self.back = grid.lo[1] + grid.sp * rows.max()
        self.x_min = grid.lo[0] + grid.sp * cols.min()
        self.x_max = grid.lo[0] + grid.sp * cols.max()
        self.x_mid = grid.lo[0] + grid.sp * cols.mean()


def _window(fine, canal, side):
    """Column range (x0, x1) of the fine grid beside the canal on one side."""
    sp = fine.sp
    if side == "left":                                        # +x of the frame
        xa, xb = canal.x_max - PEDICLE_WINDOW_MEDIAL_MM, canal.x_max + PEDICLE_WINDOW_LATERAL_MM
    else:
        xa, xb = canal.x_min - PEDICLE_WINDOW_LATERAL_MM, canal.x_min + PEDICLE_WINDOW_MEDIAL_MM
    return (max(int(np.floor((xa - fine.lo[0]) / sp)), 0),
            min(int(np.ceil((xb - fine.lo[0]) / sp)) + 1, fine.arr.shape[2]))


def _isthmus(fine, canal, side):
    """The pedicle's isthmus on one side (frame mm) -> dict, or DetectionError.

    Coronal sections beside the canal are followed backwards from 1 mm in front of the
    canal's front (the body's back wall).  The pedicle starts at the first section whose
    bone (largest component, >= 20 mm^2) is free of the body, i.e. touches the window's
    medial edge (3 mm inside the canal's lateral edge) along less than 2 mm of height;
    within the next :data:`PEDICLE_RUN_MM` (before the lamina and articular pillar
    join behind it) the isthmus is the section of least height.
    """
    sp = fine.sp
    x0, x1 = _window(fine, canal, side)
    medial = 0 if side == "left" else x1 - x0 - 1
    ys = fine.lo[1] + sp * np.arange(fine.arr.shape[1])
    rows = np.flatnonzero((ys >= canal.front - PEDICLE_SEARCH_FRONT_MM)
                          & (ys <= min(canal.front + PEDICLE_SEARCH_BACK_MM, canal.back)))
    found = []
    for j in rows:
        sec = largest(fine.arr[:, j, x0:x1])
        if sec.sum() * sp * sp < PEDICLE_MIN_AREA_MM2:
            continue
        free = sec[:, medial].sum() * sp < PEDICLE_MAX_CONTACT_MM
        if not found and not free:
            continue
        if found and ys[j] > found[0][0] + PEDICLE_RUN_MM:
            break
        # The oval's centre: the point deepest inside the section (an appendage, lamina
        # or transverse process root, is thinner than the pedicle and does not move it).
        dist = ndi.distance_transform_edt(sec)
        core = largest(dist >= PEDICLE_CORE * dist.max())      # the thick middle, not one pixel of it
        zz, xx = np.nonzero(core)
        zc, xc = int(round(zz.mean())), int(round(xx.mean()))
        if not sec[zc, xc]:
            zc, xc = np.unravel_index(np.argmax(dist), dist.shape)
        half = max(1, int(round(1.0 / sp)))
        column = sec[:, max(xc - half, 0):xc + half + 1].mean(axis=1) >= 0.5
        lo = hi = zc
        while lo - 1 >= 0 and column[lo - 1]:
            lo -= 1
        while hi + 1 < len(column) and column[hi + 1]:
            hi += 1
        found.append((ys[j], j, (hi - lo + 1) * sp, x0 + xc, lo, hi, sec.sum() * sp * sp))
    if not found:
        raise DetectionError(f"no pedicle beside the canal on the {side} side (no section free of the body "
                            f"within {PEDICLE_SEARCH_BACK_MM:g} mm behind the canal's front)")
    # the isthmus: the middle of the sections within one grid step of the least height
    # (heights are flat along a pedicle; the first minimum would jump with the grid)
    least = min(f[2] for f in found)
    near = [f for f in found if f[2] <= least + sp + 1e-9]
    y, j, height, xc, lo, hi, area = near[len(near) // 2]
    u_c = fine.to_u([xc, j, 0.5 * (lo + hi)])
    return {"y_mm": float(y), "height_mm": float(height), "area_mm2": float(area),
            "centre": u_c, "top": fine.lo[2] + sp * (hi + 0.5), "bottom": fine.lo[2] + sp * (lo - 0.5)}


def _pedicle_points(isthmus, tri_u, verts_u):
    """Superior and inferior pedicle points: where lines along the superior axis through the
    isthmus' centre cross the surface nearest its top and bottom, averaged over a 3 x 3 bundle
    of lines 1 mm apart (one line would follow the grid's steps)."""
    c = isthmus["centre"]
    out = {}
    for name, sign, target in (("superior", 1.0, isthmus["top"]), ("inferior", -1.0, isthmus["bottom"])):
        d = np.array([0.0, 0.0, sign])
        hits = []
        for dx in (-PEDICLE_BUNDLE_MM, 0.0, PEDICLE_BUNDLE_MM):
            for dy in (-PEDICLE_BUNDLE_MM, 0.0, PEDICLE_BUNDLE_MM):
                o = c + np.array([dx, dy, 0.0])
                t = ray_hits(o, d, abs(target - c[2]) + 5.0, tri_u)
                if len(t):
                    hits.append(o + t[np.argmin(np.abs(o[2] + sign * t - target))] * d)
        if hits:
            out[name] = np.mean(hits, axis=0)
        else:   # no line crosses: the vertex nearest the section's top (bottom)
            q = np.array([c[0], c[1], target])
            out[name] = verts_u[np.argmin(np.linalg.norm(verts_u - q, axis=1))]
    return out


# ------------------------------------------------------------------ the arch (extended)
def _arch(verts_u, canal, body_u):
    """Vertex indices of the spinous, transverse and articular process tips."""
    x, y, z = verts_u.T
    dx = x - canal.x_mid
    behind_canal = y > canal.back
    behind_body = y > canal.front - 5.0
    behind_pedicles = y > canal.front + 2.0
    out = {"spinous_process_tip": _corner(verts_u, behind_canal & (np.abs(dx) <= 10.0), y)}
    for side, s in (("left", 1.0), ("right", -1.0)):
        out[f"{side}_transverse_process_tip"] = _corner(verts_u, behind_body & (s * dx > 0), s * dx)
        out[f"{side}_superior_articular_tip"] = _corner(
            verts_u, behind_pedicles & (s * dx >= 8.0) & (s * dx <= 30.0), z)
        out[f"{side}_inferior_articular_tip"] = _corner(
            verts_u, behind_pedicles & (s * dx >= 6.0) & (s * dx <= 25.0), -z)
    missing = [n for n, k in out.items() if k is None]
    if missing:
        raise DetectionError(f"no bone found for {missing}")
    return out


# ------------------------------------------------------------------ entry point
def detect_control_points(mask_image, surface, *, label=None, extended=True, return_details=False):
    """The control points of one segmented vertebra, patient mm (LPS), on its surface.

    Parameters
    ----------
    mask_image : SimpleITK.Image
        3-D mask of one vertebra (voxels != 0, or == ``label``, are bone); any spacing,
        origin and direction.  Superior must be within ~45 degrees of patient +z and
        the vertebra must contain its body and a closed (or nearly closed) arch.
    surface : (vertices, faces)
        The vertebra's surface in the same patient mm (e.g. from
        :func:`vertebraflow.meshing.marching_cubes.marching_cubes` with the configured smoothing).
    label : int, optional
        Use ``mask == label`` instead of ``mask != 0``.
    extended : bool
        Also the extended set (:data:`~vertebraflow.anatomy.EXTENDED`).
    return_details : bool
        Return a :class:`ControlPointDetails` (points + frame, canal, pedicles, warnings).

    Returns
    -------
    :class:`~vertebraflow.io.control_points.ControlPoints` (names: the six, then the extended
    ones), or :class:`ControlPointDetails`.

    Raises
    ------
    DetectionError
        If the mask is empty or has no canal, no body or no pedicle.
    """
    inside, mask_float, corners, c0 = prepare_mask(mask_image, label)
    c, R, pca_used = mask_frame(mask_float, corners, c0)
    a = analyse(mask_float, c, R, corners, WORK_SPACING_MM)
    verts_u, tri_u = _surface_in_frame(surface, c, R)

    to_patient = (lambda u: c + R @ u)
    plates = _endplate_centres(tri_u, a.body_u)
    points = {"endplate_superior_center": plates["superior"], "endplate_inferior_center": plates["inferior"]}
    can = _Canal(a.grid, a.canal)
    pedicles = {}
    for side, (isth, ends) in _pedicles(mask_float, c, R, a, can, tri_u, verts_u).items():
        pedicles[side] = ({k: isth[k] for k in ("y_mm", "height_mm", "area_mm2")}
                          | {"centre": to_patient(isth["centre"])})
        for end, p in ends.items():
            points[f"{side}_pedicle_{end}"] = p
    if extended:
        near = _near_body(verts_u, a)
        for name, k in (_rims(verts_u, near, plates["superior"], plates["inferior"], a.body_u)
                        | _arch(verts_u, can, a.body_u)).items():
            points[name] = verts_u[k]
    names = list(CONTROL_POINTS) + (list(EXTENDED) if extended else [])
    result = ControlPoints({n: to_patient(points[n]) for n in names})
    warnings = _warnings(inside, mask_image, R, pca_used, a.closing_mm)
    if not return_details:
        return result
    return ControlPointDetails(
        points=result, center=c, axes=R, canal_center=to_patient(a.canal_u),
        canal_area_mm2=float(a.canal.sum() * a.grid.sp ** 2), canal_closing_mm=a.closing_mm,
        body_height_mm=float(np.linalg.norm(plates["superior"] - plates["inferior"])),
        pedicles=pedicles, warnings=warnings)


def _surface_in_frame(surface, c, R):
    """The surface's vertices and triangles in the vertebra's frame (outward)."""
    verts = np.asarray(surface[0], dtype=np.float64)
    faces = _mesh.orient_outward(verts, np.asarray(surface[1], dtype=np.int64))
    verts_u = (verts - c) @ R
    return verts_u, verts_u[faces]


def _pedicles(mask_float, c, R, a, can, tri_u, verts_u):
    """``{side: (isthmus, {end: point})}``: each pedicle's isthmus section and its superior and
    inferior points, measured on a fine grid in a box around the canal and the body's height."""
    zlo, zhi = float(a.body_u[:, 2].min()), float(a.body_u[:, 2].max())
    margin = PEDICLE_WINDOW_LATERAL_MM + 4.0
    fine = FrameGrid(mask_float, c, R, None, PEDICLE_SPACING_MM,
                     box=([can.x_min - margin, can.front - PEDICLE_SEARCH_FRONT_MM - 2.0, zlo - 4.0],
                          [can.x_max + margin, can.front + PEDICLE_SEARCH_BACK_MM + 2.0, zhi + 4.0]))
    out = {}
    for side in ("left", "right"):
        isth = _isthmus(fine, can, side)
        out[side] = (isth, _pedicle_points(isth, tri_u, verts_u))
    return out


def _warnings(inside, mask_image, R, pca_used, closing_mm):
    """What the caller should know about a detection that succeeded on a doubtful mask."""
    warnings = []
    if touches_border(inside, mask_image, R[:, 2]):
        warnings.append("the mask touches the image border on the superior side: the vertebra may be cut "
                        "by the scan, and the superior end plate points then lie on the cut face")
    if not pca_used:
        warnings.append("the body's principal axes were ambiguous (not a short cylinder: cut by the scan or "
                        "merged with a neighbour?); the superior axis comes from the canal direction only")
    if closing_mm > 0:
        warnings.append(f"the canal was not enclosed; closed with a {closing_mm:g} mm disk to find it")
    return warnings
