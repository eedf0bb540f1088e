"""Decimation of a ~150k-face vertebra surface: fast-simplification + MeshLab vs the alternatives.

Builds the same surface as tests/test_decimate.py's ``l3_fine`` fixture (L3 of the
bundled CT labels, nearest-neighbour resampled to 0.5 mm, Gaussian-smoothed and
re-thresholded, marching cubes: ~150k faces), plus any ``--ply`` files (e.g. the
workflow's ``results/standard/L*/mc.ply``), and decimates each to ``--target`` vertices:

* ``fast-simpl + meshlab`` - :func:`vertebraflow.meshing.decimate.decimate`'s default
  (fast-simplification to a few thousand faces, checked, then MeshLab's collapse);
* ``vtk pro + meshlab`` - the previous default (``pre_decimate="vtk"``);
* ``meshlab only`` - ``pre_decimate=False``, the pymeshlab-only reference;
* ``fast-simpl alone`` - bare ``fast_simplification.simplify`` to the target face
  count, no cleaning or checks (shown for speed and its topology, not used alone).

Prints the machine load (``os.getloadavg``) and, per row, median wall and CPU seconds
over ``--repeat`` runs (the whole function, including input cleaning and the topology
checks), vertex/face counts, manifoldness (closed, edge/vertex-manifold, consistently
oriented), genus and the symmetric Hausdorff error (``mesh.hausdorff``, max and mean in
mm) against the full surface. Timings are printed, never asserted.

    .venv/bin/python benchmarks/bench_decimate.py [--repeat 5] [--target 500] [--ply a.ply b.ply]
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))
sys.path.insert(0, str(REPO / "tests"))

from vertebraflow.meshing import decimate as dec  # noqa: E402
from conftest import MARCHING_CUBES, schema_default  # noqa: E402
from vertebraflow import io  # noqa: E402
from vertebraflow.geometry import mesh


def l3_fine():
    from test_decimate import label_mask, smooth_resample
    from vertebraflow.meshing import marching_cubes as surface

    return surface.marching_cubes(smooth_resample(label_mask()), **MARCHING_CUBES)


def fast_simplification_alone(v, f, target_faces):
    import fast_simplification

    return fast_simplification.simplify(np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int32),
                                        target_count=target_faces)


def load():
    return "/".join(f"{x:.2f}" for x in os.getloadavg())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--target", type=int, default=schema_default("decimate", "target_vertices"))
    ap.add_argument("--ply", nargs="*", type=Path, default=[])
    a = ap.parse_args(argv)
    inputs = [("L3 0.5 mm (test l3_fine)", l3_fine())] + [(p.parent.name + "/" + p.name, io.read_ply(p)) for p in a.ply]
    paths = (
        ("fast-simpl + meshlab", lambda v, f: dec.decimate_with_info(v, f, a.target)),
        ("vtk pro + meshlab", lambda v, f: dec.decimate_with_info(v, f, a.target, pre_decimate="vtk")),
        ("meshlab only", lambda v, f: dec.decimate_with_info(v, f, a.target, pre_decimate=False)),
        ("fast-simpl alone", lambda v, f: (*fast_simplification_alone(v, f, target_faces[id(f)]), {"attempt": "bare"})),
    )
    # the same Euler face target decimate() uses, computed outside the timed runs
    target_faces = {id(f): dec.target_face_count(a.target, dec.euler_characteristic(v, f)) for _, (v, f) in inputs}
    print(f"load average (1/5/15 min) at start: {load()}; {os.cpu_count()} cores; median of {a.repeat}")
    hdr = (f"{'input':26} {'faces':>6} {'path':20} {'wall s':>6} {'cpu s':>6} {'verts':>5} {'faces':>5} "
           f"{'manif':>5} {'genus':>5} {'H max':>6} {'H mean':>6} {'load 1m':>7}")
    print(hdr)
    print("-" * len(hdr))
    for name, (v, f) in inputs:
        for label, run in paths:
            wall, cpu = [], []
            for _ in range(a.repeat):
                t0, c0 = time.perf_counter(), time.process_time()
                vd, fd, info = run(v, f)
                wall.append(time.perf_counter() - t0)
                cpu.append(time.process_time() - c0)
            t = mesh.topology(vd, fd)
            closed = mesh.is_closed_manifold(vd, fd)
            h = mesh.hausdorff((v, f), (vd, fd))
            print(f"{name:26} {len(f):6d} {label:20} {statistics.median(wall):6.3f} {statistics.median(cpu):6.3f} "
                  f"{len(vd):5d} {len(fd):5d} {str(closed):>5} {t['genus']:5d} {h['max']:6.3f} {h['mean']:6.3f} "
                  f"{os.getloadavg()[0]:7.2f}   [{info['attempt']}]", flush=True)


if __name__ == "__main__":
    main()
