"""A subject's control points from its annotated radiographs (one table row per point).

Two-view points are triangulated (:mod:`vertebraflow.radiography.triangulate`); a point
marked in one view only is placed on its ray where it passes nearest the same landmark of
the standard vertebra brought onto the level's two-view points by a similarity fit, and
flagged single-view. Refused, naming the file and rows: views that disagree (rays passing
each other farther apart than ``max_ray_gap_mm``), a point behind a source, a level short
of the six control points.
"""
from __future__ import annotations

import functools
import logging
from pathlib import Path

import numpy as np
from scipy.stats import chi2

from vertebraflow.anatomy import CONTROL_POINTS
from vertebraflow.io.control_points import read_points
from vertebraflow.io.files import read_ply
from vertebraflow.personalisation.fits import similarity_transform
from vertebraflow.radiography.annotations import VIEWS, read_annotations
from vertebraflow.radiography.errors import RadiographError
from vertebraflow.radiography.triangulate import (
    closest_on_ray, ray_surface_hits, single_view_cov, triangulate,
)

log = logging.getLogger("vertebraflow")

COLUMNS = ["level", "landmark", "x", "y", "z", "views", "reprojection_frontal_px", "reprojection_lateral_px",
           "ray_gap_mm", "along_scan_mm", "sigma_x_mm", "sigma_y_mm", "sigma_z_mm", "uncertainty_mm",
           "warnings"]

#: A two-view point whose whitened residual (chi-square, 1 degree of freedom) exceeds this
#: is more than its sigma_px explains (p < 0.001): warned.
CHI2_WARN = float(chi2.ppf(0.999, 1))
#: Two-view points a level needs before its single-view points can be placed.
MIN_FIT_POINTS = 4


def reconstruct(annotations_path, views, standard_landmarks, *, max_ray_gap_mm, default_sigma_px,
                notes=(), standard_meshes=None):
    """Rows (dicts with :data:`COLUMNS`) of every annotated point, grouped by level.

    ``standard_landmarks``: {level: landmarks file}; ``standard_meshes``: {level: surface file
    or (vertices, faces)} of the standard models, read only for single-view points."""
    marks = read_annotations(annotations_path, default_sigma_px)
    rows, pending = [], []
    for (level, landmark), by_view in marks.items():
        where = f"{annotations_path}, rows {', '.join(str(m['row']) for m in by_view.values())} ({level} {landmark})"
        if len(by_view) == 2:
            rows.append(_two_view_row(level, landmark, by_view, views, where, max_ray_gap_mm))
        else:
            pending.append((level, landmark, by_view, where))
    for level, landmark, by_view, where in pending:
        rows.append(_single_view_row(level, landmark, by_view, views, rows, standard_landmarks, where,
                                     standard_meshes))
    for row in rows:
        row["warnings"] = "; ".join(list(notes) + row["warnings"])
    _check_levels(rows, annotations_path)
    return sorted(rows, key=lambda r: (r["level"], _order(r["landmark"])))


def _order(name):
    return CONTROL_POINTS.index(name) if name in CONTROL_POINTS else len(CONTROL_POINTS)


def _two_view_row(level, landmark, by_view, views, where, max_gap):
    vs = [views[v] for v in VIEWS]
    uvs = [np.array(by_view[v]["uv"]) for v in VIEWS]
    sig = [by_view[v]["sigma"] for v in VIEWS]
    t = triangulate(vs, uvs, sig, where=where)
    if t["ray_gap_mm"] > max_gap:
        raise RadiographError(
            f"{where}: the views disagree: the frontal and lateral rays pass each other {t['ray_gap_mm']:.2f} mm "
            f"apart (bound {max_gap} mm): a wrong correspondence, or the patient moved between the exposures")
    warnings = []
    if t["chi2"] > CHI2_WARN:
        warnings.append(f"reprojection residual {t['chi2']:.1f} sigma^2 exceeds what sigma_px explains")
    return _row(level, landmark, t["xyz"], t["cov"], "frontal+lateral", t["reprojection_px"], t["ray_gap_mm"],
                t["along_scan_mm"], warnings) | {"_chi2": t["chi2"]}


def _row(level, landmark, xyz, cov, views, res, gap, along, warnings):
    sd = np.sqrt(np.diag(cov))
    return {"level": level, "landmark": landmark, "x": xyz[0], "y": xyz[1], "z": xyz[2], "views": views,
            "reprojection_frontal_px": res[0], "reprojection_lateral_px": res[1], "ray_gap_mm": gap,
            "along_scan_mm": along, "sigma_x_mm": sd[0], "sigma_y_mm": sd[1], "sigma_z_mm": sd[2],
            "uncertainty_mm": float(np.sqrt(np.trace(cov))), "warnings": warnings, "_cov": cov}


def _single_view_row(level, landmark, by_view, views, rows, standard_landmarks, where, standard_meshes=None):
    (name, mark), = by_view.items()
    placed = {r["landmark"]: np.array([r["x"], r["y"], r["z"]]) for r in rows
              if r["level"] == level and r["views"] == "frontal+lateral"}
    if level not in standard_landmarks:
        raise RadiographError(f"{where}: marked in the {name} view only, and level {level} has no standard model "
                              "to place it with")
    standard = read_points(standard_landmarks[level])
    common = [n for n in placed if n in standard]
    if len(common) < MIN_FIT_POINTS or landmark not in standard:
        raise RadiographError(f"{where}: marked in the {name} view only; placing it needs the landmark on the "
                              f"standard model and >= {MIN_FIT_POINTS} two-view points of {level} (has {len(common)})")
    s, rot, t = similarity_transform(np.array([standard[n] for n in common]), np.array([placed[n] for n in common]))
    fitted = np.array([s * rot @ standard[n] + t for n in common])
    misfit = np.linalg.norm(fitted - np.array([placed[n] for n in common]), axis=1)
    fit_rms = float(np.sqrt((misfit ** 2).mean()))
    view = views[name]
    uv = np.array(mark["uv"])
    predicted = s * rot @ standard[landmark] + t
    point, direction = closest_on_ray(view, uv, predicted)
    where_on_ray = "nearest the fitted standard's landmark"
    if level in (standard_meshes or {}):
        vertices, faces = _mesh(standard_meshes[level])
        origin = view.rays(uv)[0][0]
        hits = origin + ray_surface_hits(origin, direction, s * vertices @ rot.T + t, faces)[:, None] * direction
        if len(hits):
            best = hits[np.argmin(np.linalg.norm(hits - predicted, axis=1))]
            if np.linalg.norm(best - predicted) <= max(3 * float(misfit.max()), 5.0):
                point, where_on_ray = best, "where it meets the fitted standard's surface"
    if view.depth(point)[0] <= 0:
        raise RadiographError(f"{where}: the point lies behind the {name} source")
    # along the ray: the standard's largest misfit at the level's two-view points (>= 1 mm)
    cov = single_view_cov(view, uv, mark["sigma"], point, direction, max(float(misfit.max()), 1.0))
    res = [float(np.linalg.norm(view.project(point)[0] - uv)) if other == name else float("nan") for other in VIEWS]
    warning = (f"single-view ({name} only): placed on its ray {where_on_ray} (fitted to "
               f"{len(common)} two-view points (RMS {fit_rms:.2f} mm, largest {misfit.max():.2f} mm))")
    log.warning("%s: %s", where, warning)
    return _row(level, landmark, point, cov, name, res, float("nan"), float("nan"), [warning])


def _mesh(mesh):
    """``(vertices, faces)`` of a surface given as arrays or a PLY file (read once per file)."""
    return _read_mesh(str(mesh)) if isinstance(mesh, (str, Path)) else mesh


@functools.lru_cache(maxsize=8)
def _read_mesh(path):
    return read_ply(path)


def _check_levels(rows, path):
    for level in sorted({r["level"] for r in rows}):
        have = {r["landmark"] for r in rows if r["level"] == level}
        missing = [n for n in CONTROL_POINTS if n not in have]
        if missing:
            raise RadiographError(f"{path}: level {level} has {6 - len(missing)} of the six control points; "
                                  f"missing {missing}")


def consistency(rows):
    """``(chi2, dof, p)`` of all two-view points' whitened residuals: a small p says the two
    views disagree more than the annotations' sigma_px explains (motion, wrong geometry)."""
    values = [r["_chi2"] for r in rows if "_chi2" in r]
    total = float(sum(values))
    return total, len(values), float(chi2.sf(total, len(values))) if values else float("nan")


def level_points(rows, level):
    """``{landmark: xyz}`` of one level (the control-point file's content)."""
    return {r["landmark"]: np.array([r["x"], r["y"], r["z"]], float) for r in rows if r["level"] == level}
