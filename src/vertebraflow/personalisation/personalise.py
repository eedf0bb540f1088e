"""A subject's vertebrae personalised in memory: the dual kriging of each standard vertebra onto
the subject's control points (surface, decimated surface and tets moved by one field), the
checks of each moved vertebra and of adjacent pairs (interpenetration), and the warnings.

Arrays and point dicts in, arrays and table rows out; reading and writing files is the
stages' (:mod:`vertebraflow.stages.personalise`, :mod:`vertebraflow.stages.cohort`).
"""
from __future__ import annotations

import logging
import time

import numpy as np

from vertebraflow.geometry import mesh
from vertebraflow.geometry.tets import tet_inversions
from vertebraflow.personalisation.guards import check_subject_points, deformation_plausibility, warnings_for
from vertebraflow.personalisation.kriging import KrigingDeformation
from vertebraflow.personalisation.overlap import ClosedSurface, interpenetration
from vertebraflow.anatomy import level_order, sorted_levels

log = logging.getLogger("vertebraflow")


def personalise_level(initial, final, standard, subject, level, *, drift, kernel, nugget, prealign, timer=None):
    """Dual kriging of one standard vertebra onto one subject's control points.

    ``standard`` holds the level's standard model as arrays: ``surface`` and
    ``decimated`` (vertices, faces), ``tets`` (nodes, tets), optionally
    ``surface_volume``. The same field moves all three. ``initial``/``final`` are points
    dicts. The subject's points are refused when degenerate or unlike the standard's
    (:func:`~vertebraflow.personalisation.guards.check_subject_points`). The keyword values
    are config ``kriging.*``. Returns ``(moved, stats, final_points)`` with ``moved``
    shaped like ``standard``; ``timer`` (a dict, optional) gathers CPU seconds of the
    ``kriging`` and ``checks`` steps.
    """
    timer = {} if timer is None else timer
    cpu = time.process_time()
    field = KrigingDeformation(initial, final, drift=drift, kernel=kernel, nugget=nugget, prealign=prealign)
    fit = check_subject_points({n: initial[n] for n in field.names}, final)
    t0 = time.perf_counter()
    (v, f), (dv, df), (nodes, tets) = standard["surface"], standard["decimated"], standard["tets"]
    moved = {"surface": (field.apply(v), f), "decimated": (field.apply(dv), df),
             "tets": (field.apply(nodes), tets)}
    seconds = time.perf_counter() - t0
    timer["kriging"] = timer.get("kriging", 0.0) + time.process_time() - cpu
    cpu = time.process_time()
    mv, mdv, mnodes = moved["surface"][0], moved["decimated"][0], moved["tets"][0]
    disp = np.linalg.norm(mv - v, axis=1)
    stats = {
        "subject": subject, "level": level, "drift": drift, "kernel": kernel, "nugget": nugget,
        "prealign": prealign, "control_points": len(field.names),
        "similarity_rms_mm": fit["rms_mm"], "similarity_scale": fit["scale"],
        "max_control_point_residual_mm": float(np.linalg.norm(field.residuals(), axis=1).max()),
        "mean_vertex_displacement_mm": float(disp.mean()),
        "max_vertex_displacement_mm": float(disp.max()),
        "self_intersecting_faces": mesh.self_intersections(mv, f),
        "self_intersecting_faces_decimated": mesh.self_intersections(mdv, df),
        "kriging_seconds": seconds,
    }
    volume = standard["surface_volume"] if "surface_volume" in standard else mesh.signed_volume(v, f)
    stats |= deformation_plausibility(v, mv, mesh.signed_volume(mv, f) / volume,
                                      tet_inversions(mnodes, tets))
    timer["checks"] = timer.get("checks", 0.0) + time.process_time() - cpu
    return moved, stats, {n: final[n] for n in field.names}


def personalise_vertebrae(subject, levels, standards, control_points, *, drift, kernel, nugget, prealign,
                          timer=None):
    """One subject's vertebrae kriged and checked: ``(moved, rows, points)`` by level, in spine order.

    ``standards`` maps each level to its standard model (as :func:`personalise_level`
    takes it) with its ``initial`` points; ``control_points`` maps each level to the
    subject's final points (a dict). ``rows`` are the deformation table's rows with
    interpenetration of adjacent levels and plausibility ``warnings``. ``timer``
    (optional) is a dict that gathers CPU seconds by step.
    """
    timer = {} if timer is None else timer
    moved, rows, points = {}, {}, {}
    order = sorted_levels(levels)
    for level in order:
        moved[level], rows[level], points[level] = personalise_level(
            standards[level]["initial"], control_points[level], standards[level], subject, level,
            drift=drift, kernel=kernel, nugget=nugget, prealign=prealign, timer=timer)
    t0 = time.process_time()
    _adjacent_interpenetration(order, moved, rows)
    timer["interpenetration"] = timer.get("interpenetration", 0.0) + time.process_time() - t0
    for level in order:
        rows[level]["warnings"] = "; ".join(warnings_for(rows[level]))
        log.info("personalised %s %s: %s", subject, level, rows[level])
        if rows[level]["warnings"]:
            log.warning("%s %s: %s", subject, level, rows[level]["warnings"])
    return moved, rows, points


def _adjacent_interpenetration(order, moved, rows):
    """Adjacent stacked vertebrae must not overlap: each row gets the deepest point of one inside
    the other (``interpenetration_mm``) and which neighbour (``interpenetration_with``)."""
    surfaces = {level: ClosedSurface(*moved[level]["surface"]) for level in order}
    for level in order:
        rows[level] |= {"interpenetration_mm": 0.0, "interpenetration_with": ""}
    for upper, lower in zip(order, order[1:]):
        if level_order(lower) - level_order(upper) != 1:
            continue
        depth = interpenetration(surfaces[upper], surfaces[lower])
        for level, other in ((upper, lower), (lower, upper)):
            if depth >= rows[level]["interpenetration_mm"]:
                rows[level] |= {"interpenetration_mm": depth, "interpenetration_with": other}
