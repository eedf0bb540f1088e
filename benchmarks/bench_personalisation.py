"""Seconds of the two per-vertebra steps of personalisation that the tests exercise but do not time.

1. Control-point detection (:func:`vertebraflow.personalisation.control_points.detect_control_points`)
   on each lumbar label of the bundled 3 mm label map, smoothed onto a 0.5 mm and a 1 mm
   grid (the masks and surfaces of tests/test_control_points.py); the surface is given, so
   only the detection is timed. It was meant to take well under 10 s a level.
2. Kriging (:class:`vertebraflow.personalisation.kriging.KrigingDeformation`) of 350,000
   random points (a fine standard model) with the six points of the paper's subject 1
   (tests/test_kriging.py); it was meant to take well under 2 s (about 40 ms measured).

Best of ``--repeat`` runs, after one warm-up call; printed, never asserted.

    .venv/bin/python benchmarks/bench_personalisation.py [--repeat 3]
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))
sys.path.insert(0, str(REPO / "tests"))   # the tests' masks, so both measure the same input

from vertebraflow.io.control_points import read_point_pairs  # noqa: E402
from vertebraflow.meshing import marching_cubes as surface  # noqa: E402
from vertebraflow.personalisation.control_points import detect_control_points  # noqa: E402
from vertebraflow.personalisation.kriging import KrigingDeformation  # noqa: E402
from vertebraflow.workflow.config import schema_defaults  # noqa: E402
from test_control_points import LEVELS, smooth_mask  # noqa: E402


def best_of(fn, repeat):
    """Smallest wall time of ``repeat`` calls of ``fn`` (after one warm-up call)."""
    fn()
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    print(f"# machine: {os.cpu_count()} cores, load {os.getloadavg()}; best of {args.repeat} runs")
    print("step\tgrid_mm\tlevel\tseconds")
    for spacing in (0.5, 1.0):
        for level, label in LEVELS.items():
            mask = smooth_mask(label, spacing)
            surf = surface.marching_cubes(mask, **schema_defaults()["marching_cubes"])
            seconds = best_of(lambda: detect_control_points(mask, surf), args.repeat)
            print(f"detect_control_points\t{spacing}\t{level}\t{seconds:.3f}")
    k = KrigingDeformation(*read_point_pairs(REPO / "data" / "control_points" / "paper_subject1.csv"))
    pts = np.random.default_rng(0).uniform(k.initial.min(0) - 20, k.initial.max(0) + 20, size=(350_000, 3))
    print(f"kriging_apply_350000_points\t-\t-\t{best_of(lambda: k.apply(pts), args.repeat):.4f}")


if __name__ == "__main__":
    main()
