"""The discs stage (rule group discs, config ``spine.discs``): one intervertebral disc between each
two adjacent personalised vertebrae of a subject (:mod:`vertebraflow.spine.discs`)."""
from __future__ import annotations

import logging
from pathlib import Path

from vertebraflow import io
from vertebraflow.geometry.tets import boundary_surface
from vertebraflow.io.points_table import read_subject_points
from vertebraflow.spine.discs import COLUMNS, build_discs, pair_name
from vertebraflow.anatomy import sorted_levels
from vertebraflow.views.render import render_spine

log = logging.getLogger("vertebraflow")
#: the disc table's columns the job log shows
LOGGED = ("disc", "status", "tetrahedra", "volume_mm3", "mean_height_mm", "reason")


def discs_subject(subject, levels, vertebrae_dir, control_points, *, discs_dir, table, png, gap_mm, edge_length_mm,
                  inset_mm):
    """A subject's intervertebral discs: one tet mesh per two adjacent personalised vertebrae in
    the folder ``discs_dir`` (``{upper}_{lower}.vtu``), one row of the TSV ``table`` per
    consecutive pair (heights, volume, tet quality, or why there is none) and the spine with
    its discs (``png``); ``gap_mm``, ``edge_length_mm``, ``inset_mm`` are config ``spine.disc.*``.
    A pair without a disc is a warning."""
    folder = Path(vertebrae_dir)
    vertebrae = {}
    for level in sorted_levels(levels):
        vertebrae[level] = {"points": read_subject_points(control_points[level], subject, level),
                            "surfaces": [io.read_ply(folder / f"{level}.ply"),
                                         boundary_surface(*io.read_vtu(folder / f"{level}.vtu"))]}
    discs, rows = build_discs(vertebrae, gap_mm=gap_mm, edge_length_mm=edge_length_mm, inset_mm=inset_mm)
    for row in rows:
        log.info("disc %s %s", subject, {k: v for k, v in row.items() if k in LOGGED})
    with io.atomic_directory(discs_dir) as out:
        for (upper, lower), d in discs.items():
            io.write_vtu(out / f"{pair_name(upper, lower)}.vtu", d["nodes"], d["tets"])
    io.write_rows_tsv(rows, COLUMNS, table)
    render_spine({lv: v["surfaces"][0] for lv, v in vertebrae.items()}, png,
                 title=f"{subject}: personalised vertebrae and {len(discs)} intervertebral disc(s)",
                 discs={f"disc {u}/{lo}": d["surface"] for (u, lo), d in discs.items()})
