"""CDT branch on real 1 mm masks: seconds, tets, dihedral quality and Hausdorff to mc.ply.

For each level directory (holding ``mask.nii.gz`` and the marching-cubes surface
``mc.ply`` written by the workflow) runs :func:`vertebraflow.cdt.build_cdt` with the
old settings (Poisson depth 9, 10 remesh iterations) and the new defaults, and prints
one row per level and setting: median seconds over ``--repeat`` runs (wall total,
CPU total of this process -- steadier than wall time on a shared machine -- and wall
per step), tet count, inverted tets, 1st-percentile per-tet-minimum dihedral, and the
symmetric Hausdorff (``mesh.hausdorff``) between the CDT boundary and mc.ply. Timings
are printed, never asserted. Copy the level directories somewhere stable first
(``results/`` may be rewritten by running workflows).

    .venv/bin/python benchmarks/bench_cdt.py --root /tmp/levels [--levels L1 L3] [--repeat 3]
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from vertebraflow import cdt, io, mesh  # noqa: E402

SETTINGS = {
    # what the workflow ran before issue 5 (config cdt.poisson_depth 9, build_cdt's old remesh)
    "old": dict(poisson_depth=9, remesh_iterations=10, edge_length_mm=1.0, quality=1.2, min_dihedral=15.0),
    # build_cdt's current defaults (Poisson depth auto = 7 on these 1 mm masks, 4 solver
    # relaxations, 3 remesh iterations, TetGen q1.5/10); what the workflow runs with
    # config cdt.poisson_depth 7 and cdt.quality 1.5
    "new": dict(),
    # the new surface with the old config's TetGen radius-edge bound (q1.2/10)
    "new-q1.2": dict(quality=1.2),
}


def run(mask, mc, kwargs, repeat):
    secs, last = [], None
    for _ in range(repeat):
        c0 = time.process_time()
        last = cdt.build_cdt(mask, **kwargs)
        secs.append({**last["stats"], "cpu": time.process_time() - c0})
    st = last["stats"]
    med = {k: statistics.median(s[k] for s in secs)
           for k in ("seconds_total", "cpu", "seconds_point_cloud", "seconds_poisson", "seconds_remesh",
                     "seconds_tetrahedralize")}
    h = mesh.hausdorff((last["surface_vertices"], last["surface_faces"]), mc)
    closed = mesh.is_closed_manifold(last["surface_vertices"], last["surface_faces"])
    vol_ok = abs(st["volume_mm3"] - st["surface_volume_mm3"]) <= 1e-6 * abs(st["surface_volume_mm3"])
    return med, st, h, closed, vol_ok


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", type=Path, default=REPO / "results" / "standard")
    ap.add_argument("--levels", nargs="+", default=["L1", "L2", "L3", "L4", "L5", "T12"])
    ap.add_argument("--settings", nargs="+", default=["old", "new"], choices=list(SETTINGS))
    ap.add_argument("--repeat", type=int, default=1)
    a = ap.parse_args(argv)
    hdr = (f"{'level':5} {'setting':10} {'depth':>5} {'total s':>7} {'cpu s':>6} {'cloud':>6} {'poisson':>7} {'remesh':>6} {'tetgen':>6} "
           f"{'plc_f':>6} {'tets':>7} {'inv':>3} {'p1min':>6} {'min':>5} {'H max':>6} {'H mean':>6} closed vol=")
    print(hdr)
    print("-" * len(hdr))
    for level in a.levels:
        d = a.root / level
        mask = io.read_image(d / "mask.nii.gz")
        mc = io.read_ply(d / "mc.ply")
        for name in a.settings:
            med, st, h, closed, vol_ok = run(mask, mc, SETTINGS[name], a.repeat)
            print(f"{level:5} {name:10} {st['poisson_depth']:5d} {med['seconds_total']:7.2f} {med['cpu']:6.2f} {med['seconds_point_cloud']:6.2f} "
                  f"{med['seconds_poisson']:7.2f} {med['seconds_remesh']:6.2f} {med['seconds_tetrahedralize']:6.2f} "
                  f"{st['plc_faces']:6d} {st['tetrahedra']:7d} {st['inverted']:3d} "
                  f"{st['p1_tet_min_dihedral_deg']:6.1f} {st['min_dihedral_deg']:5.1f} {h['max']:6.3f} "
                  f"{h['mean']:6.3f} {str(closed):6} {vol_ok}", flush=True)


if __name__ == "__main__":
    main()
