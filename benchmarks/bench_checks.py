"""CPU seconds per vertebra of a cohort subject's steps, in one process (no Snakemake).

Generated 5-level subjects (tools/make_cohort.py, every ``--implausible``-th one with a
stretched level) personalised with :func:`vertebraflow.stages.cohort.personalise_one`,
the batches' function: kriging, plausibility checks (of which the self-intersection
tests), interpenetration of neighbours, indices.  Needs a finished run's standard
models.  Figures are printed, never asserted.

    nice -n 10 .venv/bin/python benchmarks/bench_checks.py --standard results/standard --subjects 20
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tools"))

from make_cohort import cohort_points  # noqa: E402
from vertebraflow.geometry import mesh  # noqa: E402
from vertebraflow.stages.cohort import STEPS, personalise_one  # noqa: E402
from vertebraflow.stages.personalise import read_standards  # noqa: E402
from vertebraflow.workflow.config import schema_defaults  # noqa: E402

LEVELS = ["L1", "L2", "L3", "L4", "L5"]


def timed(fn, total):
    """``fn`` that adds its CPU seconds to ``total[0]``."""
    def wrapper(*args, **kwargs):
        t0 = time.process_time()
        try:
            return fn(*args, **kwargs)
        finally:
            total[0] += time.process_time() - t0
    return wrapper


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--standard", default="results/standard", help="folder of the standard models")
    ap.add_argument("--subjects", type=int, default=20)
    ap.add_argument("--implausible", type=int, default=4)
    a = ap.parse_args()
    std = Path(a.standard)
    paths = {lv: {"initial": std / lv / "landmarks.csv", "surface": std / lv / "mc.ply",
                  "decimated": std / lv / "decimated.ply", "tets": std / lv / "cdt.vtu"} for lv in LEVELS}
    standards = read_standards(LEVELS, paths)
    subjects = cohort_points(std, LEVELS, a.subjects + 1, seed=1, implausible=a.implausible)
    kriging = schema_defaults()["kriging"]
    first = next(iter(subjects))
    personalise_one(first, LEVELS, standards, subjects.pop(first), kriging)      # warm caches, imports
    selfint = [0.0]
    mesh.self_intersections = timed(mesh.self_intersections, selfint)
    totals = dict.fromkeys(STEPS, 0.0)
    for name, finals in subjects.items():
        _, _, timer = personalise_one(name, LEVELS, standards, finals, kriging)
        for step in STEPS:
            totals[step] += timer.get(step, 0.0)
    n = len(subjects) * len(LEVELS)
    figures = {f"cpu_s_per_vertebra_{s}": round(v / n, 4) for s, v in totals.items()}
    figures["of_checks_self_intersections"] = round(selfint[0] / n, 4)
    figures["cpu_s_per_subject"] = round(sum(totals.values()) / len(subjects), 3)
    print(f"# {len(subjects)} subjects x {len(LEVELS)} levels, load {os.getloadavg()}")
    print("\t".join(f"{k}={v}" for k, v in figures.items()))


if __name__ == "__main__":
    main()
