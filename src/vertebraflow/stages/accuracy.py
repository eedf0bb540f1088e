"""The accuracy stage (rule group accuracy): personalisation against real shapes, its table and
its error map (:mod:`vertebraflow.personalisation.accuracy`)."""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from vertebraflow import io
from vertebraflow.io.control_points import read_points
from vertebraflow.meshing.decimate import decimate
from vertebraflow.personalisation import accuracy
from vertebraflow.personalisation.error_map import render_error_map
from vertebraflow.personalisation.surface_distance import TriangleSurface

log = logging.getLogger("vertebraflow")


def personalisation_accuracy(levels, scans, meshes, landmark_files, table_path, png_path, *, all_pairs, trials,
                             noise_mm, samples, seed, drift, kernel, nugget, prealign, threads=1, picture_pair=None):
    """Personalisation against real shapes: each level's ``mc.ply`` deformed onto its neighbour's points.

    ``levels``, ``scans``, ``meshes``, ``landmark_files`` are parallel lists (``scans``:
    which scan each level comes from; only levels of one scan are paired); the keyword
    values are config ``accuracy.*`` and ``kriging.*``.  Writes the table
    (:mod:`vertebraflow.personalisation.accuracy`) and an error colour map of one
    pair (``picture_pair`` or the first pair: kriging, six points, no noise).
    """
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
    dv, df = decimate(sv, sf, target_vertices=min(6000, len(sv)))   # matplotlib draws 12k faces, not 40k
    moved = move(dv)
    dist = TriangleSurface(tv, tf).distance(moved)
    render_error_map(moved, df, dist, png_path, vmax_mm=5.0,
                     title=f"{src} personalised onto {dst}'s six points (kriging): distance to the real {dst} "
                           f"(mean {dist.mean():.2f} mm at these vertices)")


def _placeholder_png(path, text):
    """A picture that says why there is no error map (the rule's output must exist)."""
    fig = Figure(figsize=(6, 1.5))
    FigureCanvasAgg(fig)
    fig.text(0.5, 0.5, text, ha="center", va="center")
    with io.atomic_output(Path(path)) as tmp:
        fig.savefig(tmp, format="png")
