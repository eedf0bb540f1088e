"""The subject stages: dual kriging of the standard vertebrae onto a subject's points, the stacked
spine, the cohort's deformation table and the personalisation accuracy against real shapes.
"""
from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from vertebraflow import io

from vertebraflow.geometry import mesh

log = logging.getLogger("vertebraflow")


def personalise_level(initial_path, final_path, standard, subject, level, drift="constant", kernel="linear",
                      nugget=0.0, prealign="rigid", timer=None):
    """Dual kriging of one standard vertebra onto one subject's control points (in memory).

    ``standard`` holds the level's standard model as arrays: ``surface`` and
    ``decimated`` (vertices, faces), ``tets`` (nodes, tets). The same field moves all
    three. ``initial_path``/``final_path`` are point files or points dicts. The subject's
    points are refused when degenerate or unlike the standard's
    (:func:`~vertebraflow.personalisation.guards.check_subject_points`). Returns
    ``(moved, stats, final_points)`` with ``moved`` shaped like ``standard``; ``timer``
    (a dict, optional) gathers CPU seconds of the ``kriging`` and ``checks`` steps.
    """
    from vertebraflow.personalisation.kriging import KrigingDeformation
    from vertebraflow.geometry.tets import tet_inversions
    from vertebraflow.geometry.mesh import self_intersections
    from vertebraflow.io.control_points import read_points
    from vertebraflow.personalisation.guards import check_subject_points, deformation_plausibility

    timer = {} if timer is None else timer
    cpu = time.process_time()
    initial = initial_path if isinstance(initial_path, dict) else read_points(initial_path)
    final = final_path if isinstance(final_path, dict) else read_points(final_path)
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
        "self_intersecting_faces": self_intersections(mv, f),
        "self_intersecting_faces_decimated": self_intersections(mdv, df),
        "kriging_seconds": seconds,
    }
    volume = standard["surface_volume"] if "surface_volume" in standard else mesh.signed_volume(v, f)
    stats |= deformation_plausibility(v, mv, mesh.signed_volume(mv, f) / volume,
                                      tet_inversions(mnodes, tets))
    timer["checks"] = timer.get("checks", 0.0) + time.process_time() - cpu
    return moved, stats, {n: final[n] for n in field.names}


DEFORMATION_COLUMNS = [
    "subject", "level", "control_points", "max_control_point_residual_mm", "mean_vertex_displacement_mm",
    "max_vertex_displacement_mm", "inverted_tets", "self_intersecting_faces",
    "self_intersecting_faces_decimated", "volume_ratio", "stretch_max", "stretch_mid", "stretch_min",
    "interpenetration_mm", "interpenetration_with", "similarity_rms_mm", "similarity_scale", "warnings",
    "drift", "kernel", "nugget", "prealign", "kriging_seconds",
]
#: the cohort table's columns: the per-subject ones less the timing (two runs give the same table)
COHORT_DEFORMATION_COLUMNS = [c for c in DEFORMATION_COLUMNS if not c.endswith("_seconds")]


def read_standards(levels, standard_paths):
    """Each level's standard model as arrays (``surface``, ``decimated``, ``tets``), its ``initial``
    points and the surface's ``surface_volume`` (the volume ratio's denominator, computed once)."""
    from vertebraflow.io.control_points import read_points

    standards = {lv: {"surface": io.read_ply(standard_paths[lv]["surface"]),
                      "decimated": io.read_ply(standard_paths[lv]["decimated"]),
                      "tets": io.read_vtu(standard_paths[lv]["tets"]),
                      "initial": read_points(standard_paths[lv]["initial"])} for lv in levels}
    for standard in standards.values():
        standard["surface_volume"] = mesh.signed_volume(*standard["surface"])
    return standards


def personalise_vertebrae(subject, levels, standards, control_points, timer=None, **kriging):
    """One subject's vertebrae kriged and checked, in memory: ``(moved, rows, points)`` by level.

    ``standards`` is :func:`read_standards`' result; ``control_points`` maps each level
    to the subject's final points (a path or a points dict). ``rows`` are the deformation
    table's rows with interpenetration of adjacent levels and plausibility ``warnings``.
    ``timer`` (optional) is a dict that gathers CPU seconds by step.
    """
    from vertebraflow.anatomy import level_order, sorted_levels
    from vertebraflow.personalisation.guards import warnings_for
    from vertebraflow.personalisation.overlap import ClosedSurface, interpenetration

    timer = {} if timer is None else timer
    moved, rows, points = {}, {}, {}
    order = sorted_levels(levels)
    for level in order:
        moved[level], rows[level], points[level] = personalise_level(
            standards[level]["initial"], control_points[level], standards[level], subject, level,
            timer=timer, **kriging)
    # adjacent stacked vertebrae must not overlap (deepest point of one inside the other)
    t0 = time.process_time()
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
    timer["interpenetration"] = timer.get("interpenetration", 0.0) + time.process_time() - t0
    for level in order:
        rows[level]["warnings"] = "; ".join(warnings_for(rows[level]))
        log.info("personalised %s %s: %s", subject, level, rows[level])
        if rows[level]["warnings"]:
            log.warning("%s %s: %s", subject, level, rows[level]["warnings"])
    return moved, rows, points


def plausibility_summary(rows):
    """The plausibility keys of each level's row, as the indices JSON keeps them."""
    return {lv: {k: row[k] for k in ("volume_ratio", "stretch_max", "stretch_mid", "stretch_min",
                                     "interpenetration_mm", "warnings")} for lv, row in rows.items()}


def personalise_subject(subject, levels, standard_paths, control_points, *, vertebrae, deformation, vtm, ply, png,
                        indices, drift="constant", kernel="linear", nugget=0.0, prealign="rigid"):
    """All of one subject's vertebrae and its stacked spine, in one job.

    ``standard_paths`` maps each level to its standard model files (``initial``
    landmarks.csv, ``surface`` mc.ply, ``decimated`` decimated.ply, ``tets`` cdt.vtu);
    ``control_points`` maps each level to the subject's final points (a file, or the
    cohort points table). Outputs (paths):
    ``vertebrae`` (a folder: ``{level}.ply``, ``{level}_decimated.ply``, ``{level}.vtu``),
    ``deformation`` (one TSV row per level, with plausibility ``warnings``) and the
    spine files of :func:`stack_spine`.  A bad level fails the subject with the file named;
    nothing is left half-written. A batch (:func:`vertebraflow.stages.cohort.personalise_batch`)
    computes the same rows with the same functions.
    """
    from vertebraflow.io.points_table import read_subject_points

    finals = {lv: read_subject_points(control_points[lv], subject, lv) for lv in levels}
    standards = read_standards(levels, standard_paths)
    moved, rows, points = personalise_vertebrae(subject, levels, standards, finals, drift=drift, kernel=kernel,
                                                nugget=nugget, prealign=prealign)
    order = list(rows)
    write_vertebrae(vertebrae, moved)
    io.write_rows_tsv([rows[lv] for lv in order], DEFORMATION_COLUMNS, deformation)
    stack_spine(subject, {lv: m["surface"] for lv, m in moved.items()},
                {lv: m["decimated"] for lv, m in moved.items()}, points, vtm=vtm, ply=ply, png=png,
                indices=indices, plausibility=plausibility_summary(rows))


def write_vertebrae(folder, moved):
    """A subject's moved vertebrae into ``folder`` (atomically): ``{level}.ply``, ``{level}_decimated.ply``
    (with vertex normals) and ``{level}.vtu`` (tets)."""
    with io.atomic_directory(folder) as out:
        for level, m in moved.items():
            (v, f), (dv, df), (nodes, tets) = m["surface"], m["decimated"], m["tets"]
            io.write_ply(out / f"{level}.ply", v, f, normals=mesh.vertex_normals(v, f))
            io.write_ply(out / f"{level}_decimated.ply", dv, df, normals=mesh.vertex_normals(dv, df))
            io.write_vtu(out / f"{level}.vtu", nodes, tets)


def stack_spine(subject, surfaces, decimated, points, *, vtm, ply, png, indices, plausibility=None, measured=None):
    """A subject's personalised vertebrae as one spine: ``vtm``, labelled ``ply``, picture ``png``, ``indices`` JSON.

    ``surfaces``, ``decimated`` map level -> (vertices, faces); ``points`` level -> the
    subject's control points.  The indices are measured on ``surfaces``
    (:mod:`vertebraflow.personalisation.indices`) unless ``measured`` holds them already
    (a batch's). A path given as None is not written (a batch writes the outputs chosen).
    """
    from vertebraflow.anatomy import sorted_levels
    from vertebraflow.spine import model as spine
    from vertebraflow.personalisation.indices import spine_indices
    from vertebraflow.views.render import render_spine

    levels = list(surfaces)
    if vtm is not None:
        spine.write_multiblock(vtm, surfaces)
    if ply is not None:
        v, f, label = spine.stack(surfaces)
        io.write_ply(ply, v, f, normals=mesh.vertex_normals(v, f), point_data={"level": label})
    if png is not None:
        render_spine(surfaces, png, landmarks_by_level=points,
                     title=f"{subject}: personalised vertebrae {', '.join(sorted_levels(levels))}")
    if indices is None:
        return
    measured = spine_indices(points, surfaces) if measured is None else \
        {k: v for k, v in measured.items() if k != "plausibility"}
    measured["subject"] = subject
    measured["level_labels"] = spine.level_label_map(levels)
    if plausibility is not None:
        measured["plausibility"] = plausibility
    io.write_json(measured, indices)
    log.info("spine %s: Cobb %s", subject, measured["cobb"])


def personalisation_accuracy(levels, scans, meshes, landmark_files, table_path, png_path, all_pairs=False,
                             trials=20, noise_mm=(0.0, 1.0, 2.0), samples=500, seed=0, drift="constant",
                             kernel="linear", nugget=0.0, prealign="rigid", threads=1, picture_pair=None):
    """Personalisation against real shapes: each level's ``mc.ply`` deformed onto its neighbour's points.

    ``levels``, ``scans``, ``meshes``, ``landmark_files`` are parallel lists (``scans``:
    which scan each level comes from; only levels of one scan are paired).  Writes the
    table (:mod:`vertebraflow.personalisation.accuracy`) and an error colour map of one
    pair (``picture_pair`` or the first pair: kriging, six points, no noise).
    """
    from vertebraflow.io.control_points import read_points
    from vertebraflow.personalisation import accuracy
    from vertebraflow.personalisation.error_map import render_error_map

    data = {lv: (io.read_ply(m), read_points(p)) for lv, m, p in zip(levels, meshes, landmark_files)}
    by_scan = {}
    for lv, scan in zip(levels, scans):
        by_scan.setdefault(scan, []).append(lv)
    pairs = accuracy.pairs_of_levels(by_scan, all_pairs=all_pairs)
    kriging = {"drift": drift, "kernel": kernel, "nugget": nugget, "prealign": prealign}
    rows, seconds = accuracy.accuracy_table(data, pairs, samples=samples, seed=seed, threads=threads,
                                            trials=trials, noise_mm=tuple(noise_mm), **kriging)
    io.write_rows_tsv(rows, accuracy.COLUMNS, table_path)
    log.info("personalisation accuracy: %d rows, %d pairs, %.1f s", len(rows), len(pairs), seconds)
    if not pairs:
        _placeholder_png(png_path, "no two adjacent levels of one scan: nothing to compare")
        return
    src, dst = tuple(picture_pair) if picture_pair else pairs[0]
    (sv, sf), sp = data[src]
    (tv, tf), tp = data[dst]
    names = list(accuracy.point_names(sp, tp, "six"))
    move = accuracy.Deformation("kriging", np.array([sp[n] for n in names]), np.array([tp[n] for n in names]),
                                **kriging).apply
    from vertebraflow.meshing.decimate import decimate
    from vertebraflow.personalisation.surface_distance import TriangleSurface

    dv, df = decimate(sv, sf, target_vertices=min(6000, len(sv)))   # matplotlib draws 12k faces, not 40k
    moved = move(dv)
    dist = TriangleSurface(tv, tf).distance(moved)
    render_error_map(moved, df, dist, png_path, vmax_mm=5.0,
                     title=f"{src} personalised onto {dst}'s six points (kriging): distance to the real {dst} "
                           f"(mean {dist.mean():.2f} mm at these vertices)")


def _placeholder_png(path, text):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6, 1.5))
    FigureCanvasAgg(fig)
    fig.text(0.5, 0.5, text, ha="center", va="center")
    with io.atomic_output(Path(path)) as tmp:
        fig.savefig(tmp, format="png")


def discs_subject(subject, levels, vertebrae_dir, control_points, *, discs_dir, table, png, disc=None):
    """A subject's intervertebral discs (config ``spine.discs``): one tet mesh per two
    adjacent personalised vertebrae in the folder ``discs_dir``
    (``{upper}_{lower}.vtu``), one row of the TSV ``table`` per consecutive pair (heights,
    volume, tet quality, or why there is none) and the spine with its discs (``png``). See :mod:`vertebraflow.spine.discs`; a pair without a disc is a warning."""
    from vertebraflow.spine.discs import COLUMNS, build_discs, pair_name
    from vertebraflow.io.points_table import read_subject_points
    from vertebraflow.views.render import render_spine
    from vertebraflow.anatomy import sorted_levels
    from vertebraflow.geometry.tets import boundary_surface

    cfg = disc or {}
    folder = Path(vertebrae_dir)
    vertebrae = {}
    for level in sorted_levels(levels):
        vertebrae[level] = {"points": read_subject_points(control_points[level], subject, level),
                            "surfaces": [io.read_ply(folder / f"{level}.ply"),
                                         boundary_surface(*io.read_vtu(folder / f"{level}.vtu"))]}
    discs, rows = build_discs(vertebrae, gap_mm=cfg.get("gap_mm", 0.3), edge_length_mm=cfg.get("edge_length_mm", 1.2),
                              inset_mm=cfg.get("inset_mm", 1.0))
    for row in rows:
        log.info("disc %s %s", subject, {k: v for k, v in row.items() if k in ("disc", "status", "tetrahedra",
                                                                                 "volume_mm3", "mean_height_mm",
                                                                                 "reason")})
    with io.atomic_directory(discs_dir) as out:
        for (upper, lower), d in discs.items():
            io.write_vtu(out / f"{pair_name(upper, lower)}.vtu", d["nodes"], d["tets"])
    io.write_rows_tsv(rows, COLUMNS, table)
    render_spine({lv: v["surfaces"][0] for lv, v in vertebrae.items()}, png,
                 title=f"{subject}: personalised vertebrae and {len(discs)} intervertebral disc(s)",
                 discs={f"disc {u}/{lo}": d["surface"] for (u, lo), d in discs.items()})
