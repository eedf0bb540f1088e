"""The personalise stages (rule group personalise): each standard level's initial control points,
and one subject's vertebrae kriged onto its points (:mod:`vertebraflow.personalisation.personalise`)
with the stacked spine, its picture and indices.
"""
from __future__ import annotations

import logging

from vertebraflow import io
from vertebraflow.anatomy import sorted_levels
from vertebraflow.geometry import mesh
from vertebraflow.io.control_points import read_points, write_csv
from vertebraflow.io.markups import write_markups_json
from vertebraflow.io.points_table import read_subject_points
from vertebraflow.personalisation.control_points import detect_control_points
from vertebraflow.personalisation.indices import spine_indices
from vertebraflow.personalisation.personalise import personalise_vertebrae
from vertebraflow.spine import model as spine
from vertebraflow.views.render import render_spine

log = logging.getLogger("vertebraflow")

DEFORMATION_COLUMNS = [
    "subject", "level", "control_points", "max_control_point_residual_mm", "mean_vertex_displacement_mm",
    "max_vertex_displacement_mm", "inverted_tets", "self_intersecting_faces",
    "self_intersecting_faces_decimated", "volume_ratio", "stretch_max", "stretch_mid", "stretch_min",
    "interpenetration_mm", "interpenetration_with", "similarity_rms_mm", "similarity_scale", "warnings",
    "drift", "kernel", "nugget", "prealign", "kriging_seconds",
]
#: the cohort table's columns: the per-subject ones less the timing (two runs give the same table)
COHORT_DEFORMATION_COLUMNS = [c for c in DEFORMATION_COLUMNS if not c.endswith("_seconds")]


def control_points(mask_path, mesh_path, csv_path, mrk_path, override=None, level=None):
    """The initial control points on the standard model (the six and the extended set): detected, or the user's file."""
    if override is not None:
        points = read_points(override)
        source = f"user file {override}"
    else:
        points = detect_control_points(io.read_image(mask_path), surface=io.read_ply(mesh_path))
        source = "detected automatically (vertebraflow.personalisation.control_points)"
    write_csv(csv_path, points)
    write_markups_json(mrk_path, points, description=f"vertebraflow {level} initial control points, {source}")
    log.info("landmarks of %s %s", level, source)


def read_standards(levels, standard_paths):
    """Each level's standard model as arrays (``surface``, ``decimated``, ``tets``), its ``initial``
    points and the surface's ``surface_volume`` (the volume ratio's denominator, computed once)."""
    standards = {lv: {"surface": io.read_ply(standard_paths[lv]["surface"]),
                      "decimated": io.read_ply(standard_paths[lv]["decimated"]),
                      "tets": io.read_vtu(standard_paths[lv]["tets"]),
                      "initial": read_points(standard_paths[lv]["initial"])} for lv in levels}
    for standard in standards.values():
        standard["surface_volume"] = mesh.signed_volume(*standard["surface"])
    return standards


def plausibility_summary(rows):
    """The plausibility keys of each level's row, as the indices JSON keeps them."""
    return {lv: {k: row[k] for k in ("volume_ratio", "stretch_max", "stretch_mid", "stretch_min",
                                     "interpenetration_mm", "warnings")} for lv, row in rows.items()}


def personalise_subject(subject, levels, standard_paths, control_points, *, vertebrae, deformation, vtm, ply, png,
                        indices, drift, kernel, nugget, prealign):
    """All of one subject's vertebrae and its stacked spine, in one job.

    ``standard_paths`` maps each level to its standard model files (``initial``
    landmarks.csv, ``surface`` mc.ply, ``decimated`` decimated.ply, ``tets`` cdt.vtu);
    ``control_points`` maps each level to the subject's final points (a file, or the
    cohort points table); ``drift`` ... ``prealign`` are config ``kriging.*``. Outputs (paths):
    ``vertebrae`` (a folder: ``{level}.ply``, ``{level}_decimated.ply``, ``{level}.vtu``),
    ``deformation`` (one TSV row per level, with plausibility ``warnings``) and the
    spine files of :func:`stack_spine`.  A bad level fails the subject with the file named;
    nothing is left half-written. A batch (:func:`vertebraflow.stages.cohort.personalise_batch`)
    computes the same rows with the same functions.
    """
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
