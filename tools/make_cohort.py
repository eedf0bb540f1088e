"""Generate a synthetic cohort: a subject sheet and control points for N subjects.

Every subject gets final control points for the given levels, made from the standard
models' landmarks by :func:`example_subjects.synthetic_cohort` (a scoliotic curve
with a random Cobb angle and apical axial rotation, plus 0.5 mm noise on every point:
the six and the extended set). Used by ``benchmarks/bench_cohort.py``;
run it after the standard models' landmarks exist:

    .venv/bin/python tools/make_cohort.py --subjects 200 --levels L1 L2 L3 L4 L5 \
        --standard results/standard --out cohort/ --sheet config/cohort.tsv
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from vertebraflow.io.control_points import read_points, write_csv  # noqa: E402
from example_subjects import synthetic_cohort  # noqa: E402


def make_cohort(standard, levels, n_subjects, out, sheet, seed=0, root=None):
    """Write ``out/{subject}/{level}.csv`` and the TSV ``sheet``; paths relative to ``root``."""
    standard, out, sheet = Path(standard), Path(out), Path(sheet)
    root = Path(root) if root is not None else sheet.parent.parent
    lms = {lv: read_points(standard / lv / "landmarks.csv") for lv in levels}
    rows = []
    for subject, (final, _) in synthetic_cohort(lms, n_subjects, seed=seed).items():
        for lv in levels:
            path = out / subject / f"{lv}.csv"
            write_csv(path, final[lv])
            rows.append(f"{subject}\t{lv}\t{path.resolve().relative_to(root.resolve())}\n")
    sheet.parent.mkdir(parents=True, exist_ok=True)
    sheet.write_text("subject\tlevel\tcontrol_points\n" + "".join(rows))
    return sheet


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--subjects", type=int, required=True)
    ap.add_argument("--levels", nargs="+", default=["L1", "L2", "L3", "L4", "L5"])
    ap.add_argument("--standard", default="results/standard", help="folder of the standard models")
    ap.add_argument("--out", default="cohort", help="folder for the control points")
    ap.add_argument("--sheet", default="config/cohort.tsv")
    ap.add_argument("--root", default=".", help="the workflow's working directory (sheet paths are relative to it)")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    sheet = make_cohort(a.standard, a.levels, a.subjects, a.out, a.sheet, seed=a.seed, root=a.root)
    print(f"wrote {sheet}: {a.subjects} subjects x {len(a.levels)} levels")


if __name__ == "__main__":
    main()
