"""Intervertebral discs on the bundled example: sizes, heights, quality, clearance, time.

Builds the discs (:func:`vertebraflow.spine.discs.build_discs`, the workflow's defaults) of the
real stacked spine of the bundled CT (the standard models L1-L5 where they lie in the
scan, ``results/standard``; run ``make run`` first) and of each subject with two or more
levels (``results/subjects/<subject>/vertebrae`` and the subject sheet's control
points). Printed per disc: seconds, tets, minimum dihedral and 1st percentile of each
tet's minimum, volume, outline area, heights (bone to bone along the disc axis: at the
centre column, mean = volume / area + the two gaps, min and max), the angle between the
end plates, the distance of the disc's facing plates to the nearest bone surface
(median, 95th percentile, max) and the nodes inside a bone (must be 0). The load
average is printed first; timings are never asserted. Results:
``benchmarks/results/discs.tsv``.

    .venv/bin/python benchmarks/bench_discs.py [--results results] [--subjects config/subjects.tsv]
"""
from __future__ import annotations

import argparse
import csv
import os
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))
sys.path.insert(0, str(REPO / "tests"))  # oracles: the exact VTK distance

from vertebraflow import io  # noqa: E402

from vertebraflow.geometry.tets import boundary_surface  # noqa: E402
from vertebraflow.spine.discs import build_discs  # noqa: E402
from vertebraflow.io.control_points import read_points  # noqa: E402
from oracles import point_to_surface_distance  # noqa: E402
from conftest import schema_default  # noqa: E402

#: The workflow's disc values (config spine.disc).
DISC = {k: schema_default("spine", "disc", k) for k in ("gap_mm", "edge_length_mm", "inset_mm")}

COLUMNS = ["spine", "disc", "status", "seconds", "tetrahedra", "min_dihedral_deg", "p1_tet_min_dihedral_deg",
           "volume_mm3", "outline_area_mm2", "centre_height_mm", "mean_height_mm", "min_height_mm", "max_height_mm",
           "plate_angle_deg", "plate_distance_p50_mm", "plate_distance_p95_mm", "plate_distance_max_mm",
           "nodes_inside_bone", "reason"]


def vertebra(surface_path, tets_path, points_path):
    return {"points": read_points(points_path),
            "surfaces": [io.read_ply(surface_path), boundary_surface(*io.read_vtu(tets_path))]}


def plate_distances(disc, upper, lower):
    """Distances (mm) of the top / bottom plate vertices to the nearest surface of their bone."""
    v, _ = disc["surface"]
    n = disc["plate_vertices"]
    out = []
    for plate, bone in ((v[:n], upper), (v[n:2 * n], lower)):
        out.append(np.min([point_to_surface_distance(plate, bv, bf) for bv, bf in bone["surfaces"]], axis=0))
    return np.concatenate(out)


def run(name, spine):
    discs, rows = build_discs(spine, **DISC)
    out = []
    for row in rows:
        r = {"spine": name, **{k: row.get(k, "") for k in COLUMNS if k != "spine"}}
        key = (row["upper"], row["lower"])
        if key in discs:
            d = plate_distances(discs[key], spine[key[0]], spine[key[1]])
            r |= {"plate_distance_p50_mm": float(np.median(d)), "plate_distance_p95_mm": float(np.percentile(d, 95)),
                  "plate_distance_max_mm": float(d.max())}
        out.append(r)
        print("  ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in r.items() if v != ""),
              flush=True)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", type=Path, default=REPO / "results")
    ap.add_argument("--subjects", type=Path, default=REPO / "config" / "subjects.tsv")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()}", flush=True)
    std = args.results / "standard"
    levels = [lv for lv in ("L1", "L2", "L3", "L4", "L5") if (std / lv / "mc.ply").is_file()]
    rows = run("standard (bundled CT)", {lv: vertebra(std / lv / "mc.ply", std / lv / "cdt.vtu",
                                                      std / lv / "landmarks.csv") for lv in levels})
    subjects = {}
    with open(args.subjects) as fh:
        for rec in csv.DictReader(fh, delimiter="\t"):
            subjects.setdefault(rec["subject"], {})[rec["level"]] = REPO / rec["control_points"]
    for subject, points in sorted(subjects.items()):
        folder = args.results / "subjects" / subject / "vertebrae"
        if len(points) < 2 or not folder.is_dir():
            continue
        rows += run(subject, {lv: vertebra(folder / f"{lv}.ply", folder / f"{lv}.vtu", p) for lv, p in points.items()})
    out = REPO / "benchmarks" / "results" / "discs.tsv"
    out.parent.mkdir(parents=True, exist_ok=True)
    io.write_rows_tsv(rows, COLUMNS, out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
