"""TetGen against fTetWild (pytetwild) on the workflow's L1-L5 surfaces.

For each level the workflow's own mask (``results/standard/<level>/mask.nii.gz``, run
``make run`` first) goes through the CDT branch up to the remeshed surface (the PLC
TetGen gets, :func:`vertebraflow.meshing.cdt.build_cdt`'s defaults), which both engines then
fill: TetGen once (it is deterministic) and fTetWild ``--repeat`` times, at its own
default target edge (``--tetwild-edge-mm`` to change it) and one thread. Printed per run:
wall and CPU seconds of the tetrahedralization alone, tets, inverted tets before
re-orientation, dihedral angles (minimum, 1st percentile of all angles and of each
tet's minimum), the boundary's distance to the PLC surface (symmetric Hausdorff max
and mean, ``mesh.hausdorff``), the tet volume against the PLC's enclosed volume, and
a hash of the nodes and tets (equal hashes = bitwise repeatable). The load average is
printed first; timings are never asserted. Results: ``benchmarks/results/tetwild.tsv``.

    .venv/bin/python benchmarks/bench_tetwild.py [--levels L1 L3] [--repeat 2] [--edge-mm 1.2]
"""
from __future__ import annotations

import argparse
import hashlib
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from vertebraflow.meshing import cdt  # noqa: E402

from vertebraflow import io

from vertebraflow.geometry import mesh

from vertebraflow.geometry.tets import boundary_surface, tet_quality
from vertebraflow.meshing import tetmesh


def plc(mask_path, edge_mm):
    """The remeshed surface build_cdt gives TetGen (same defaults)."""
    m = io.read_image(mask_path)
    points, normals = cdt.contour_point_cloud(m)
    depth = cdt.auto_poisson_depth(points, edge_mm)
    weight = 10.0 if max(m.GetSpacing()) > 0.75 else 100.0
    s = cdt.surface_from_point_cloud(points, normals, cdt.SurfaceParams(poisson_depth=depth, edge_length_mm=edge_mm,
                                                                        point_weight=weight, remesh_iterations=3))
    return s.vertices, s.faces


def measure(engine, sv, sf, tetwild_mm):
    t0, c0 = time.perf_counter(), time.process_time()
    if engine == "tetgen":
        nodes, tets = tetmesh.tetrahedralize(sv, sf)
        raw_inverted = 0
    else:
        nodes, tets = tetmesh.tetrahedralize_tetwild(sv, sf, edge_length_mm=tetwild_mm, threads=1)
        raw_inverted = None  # re-oriented inside; pytetwild returns them all negative
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    q = tet_quality(nodes, tets)
    bv, bf = boundary_surface(nodes, tets)
    d = mesh.hausdorff((bv, bf), (sv, sf))
    return {
        "engine": engine, "seconds": wall, "cpu_seconds": cpu, "tets": q["tetrahedra"], "nodes": len(nodes),
        "inverted": q["inverted"], "raw_inverted": raw_inverted,
        "min_dihedral_deg": q["min_dihedral_deg"], "p1_dihedral_deg": q["p1_dihedral_deg"],
        "p1_tet_min_dihedral_deg": q["p1_tet_min_dihedral_deg"],
        "boundary_hausdorff_mm": d["max"], "boundary_mean_mm": d["mean"],
        "volume_ratio": q["volume_mm3"] / mesh.signed_volume(sv, sf),
        "hash": hashlib.sha1(nodes.tobytes() + tets.tobytes()).hexdigest()[:10],
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--levels", nargs="+", default=["L1", "L2", "L3", "L4", "L5"])
    ap.add_argument("--repeat", type=int, default=2, help="fTetWild runs per level")
    ap.add_argument("--edge-mm", type=float, default=1.2, help="the PLC surface's remesh edge (the workflow's)")
    ap.add_argument("--tetwild-edge-mm", type=float, default=None,
                    help="fTetWild's target edge; default: its own (1/20 of the bounding-box diagonal)")
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "tetwild.tsv")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()}, {os.cpu_count()} CPUs", flush=True)
    cols = ["level", "engine", "run", "seconds", "cpu_seconds", "tets", "nodes", "inverted", "min_dihedral_deg",
            "p1_dihedral_deg", "p1_tet_min_dihedral_deg", "boundary_hausdorff_mm", "boundary_mean_mm",
            "volume_ratio", "hash", "load"]
    rows = []
    print("\t".join(cols), flush=True)
    cwd_before = set(os.listdir("."))
    for level in args.levels:
        mask = REPO / "results" / "standard" / level / "mask.nii.gz"
        if not mask.is_file():
            sys.exit(f"{mask}: missing; run `make run` first")
        sv, sf = plc(mask, args.edge_mm)
        for engine, runs in (("tetgen", 1), ("tetwild", args.repeat)):
            for run in range(1, runs + 1):
                r = {"level": level, "run": run, **measure(engine, sv, sf, args.tetwild_edge_mm),
                     "load": os.getloadavg()[0]}
                rows.append(r)
                print("\t".join(f"{r[c]:.4g}" if isinstance(r[c], float) else str(r[c]) for c in cols), flush=True)
    stray = set(os.listdir(".")) - cwd_before
    print(f"files left in the working directory: {sorted(stray) or 'none'}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "w") as fh:
        fh.write("\t".join(cols) + "\n")
        for r in rows:
            fh.write("\t".join(f"{r[c]:.6g}" if isinstance(r[c], float) else str(r[c]) for c in cols) + "\n")
    for engine in ("tetgen", "tetwild"):
        sel = [r for r in rows if r["engine"] == engine]
        print(f"{engine}: median {np.median([r['seconds'] for r in sel]):.1f} s, tets "
              f"{min(r['tets'] for r in sel)}-{max(r['tets'] for r in sel)}, p1 dihedral "
              f"{min(r['p1_dihedral_deg'] for r in sel):.1f}-{max(r['p1_dihedral_deg'] for r in sel):.1f} deg, "
              f"boundary Hausdorff {min(r['boundary_hausdorff_mm'] for r in sel):.2f}-"
              f"{max(r['boundary_hausdorff_mm'] for r in sel):.2f} mm")


if __name__ == "__main__":
    main()
