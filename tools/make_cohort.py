"""Generate a synthetic cohort: a subject sheet and control points for N subjects.

``--table`` writes one cohort points table (subject, level, landmark, x, y, z) instead
of one file per subject and level; ``--degenerate K`` makes every K-th subject's first
level degenerate (its six points on one line: refused), ``--implausible K`` stretches
every K-th subject's last level by 1.5 along its superior axis (flagged, not refused).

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

import numpy as np  # noqa: E402

from vertebraflow.anatomy import CONTROL_POINTS  # noqa: E402
from vertebraflow.io.control_points import read_points, write_csv  # noqa: E402
from example_subjects import synthetic_cohort  # noqa: E402


def cohort_points(standard, levels, n_subjects, seed=0, degenerate=0, implausible=0):
    """``{subject: {level: ControlPoints}}`` of a generated cohort (see the module docstring)."""
    lms = {lv: read_points(Path(standard) / lv / "landmarks.csv") for lv in levels}
    out = {}
    for i, (subject, (final, _)) in enumerate(synthetic_cohort(lms, n_subjects, seed=seed).items(), start=1):
        if degenerate and i % degenerate == 0:
            pts = final[levels[0]]
            a, b = pts["endplate_superior_center"], pts["endplate_inferior_center"]
            final[levels[0]] = type(pts)({n: a + (b - a) * k / len(pts) for k, n in enumerate(pts)})
        if implausible and i % implausible == 0:
            pts = final[levels[-1]]
            centre = np.mean(list(pts.values()), axis=0)
            final[levels[-1]] = type(pts)({n: centre + (p - centre) * [1.0, 1.0, 1.5] for n, p in pts.items()})
        out[subject] = final
    return out


def make_cohort(standard, levels, n_subjects, out, sheet, seed=0, root=None, table=False, degenerate=0,
                implausible=0, six=False):
    """Write ``out/{subject}/{level}.csv`` and the TSV ``sheet`` (paths relative to ``root``),
    or with ``table`` only the points table ``sheet``."""
    out, sheet = Path(out), Path(sheet)
    root = Path(root) if root is not None else sheet.parent.parent
    cohort = cohort_points(standard, levels, n_subjects, seed=seed, degenerate=degenerate, implausible=implausible)
    sheet.parent.mkdir(parents=True, exist_ok=True)
    if table:
        lines = ["subject\tlevel\tlandmark\tx\ty\tz\n"]
        for subject, final in cohort.items():
            for lv in levels:
                pts = {n: p for n, p in final[lv].items() if not six or n in CONTROL_POINTS}
                lines += [f"{subject}\t{lv}\t{n}\t{float(p[0])!r}\t{float(p[1])!r}\t{float(p[2])!r}\n" for n, p in pts.items()]
        sheet.write_text("".join(lines))
        return sheet
    rows = []
    for subject, final in cohort.items():
        for lv in levels:
            path = out / subject / f"{lv}.csv"
            write_csv(path, final[lv])
            rows.append(f"{subject}\t{lv}\t{path.resolve().relative_to(root.resolve())}\n")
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
    ap.add_argument("--table", action="store_true", help="write one points table (the --sheet) instead of files")
    ap.add_argument("--degenerate", type=int, default=0, help="every K-th subject has degenerate points")
    ap.add_argument("--implausible", type=int, default=0, help="every K-th subject has a stretched level")
    ap.add_argument("--six", action="store_true", help="only the six stereo-radiographic points per level")
    a = ap.parse_args()
    sheet = make_cohort(a.standard, a.levels, a.subjects, a.out, a.sheet, seed=a.seed, root=a.root, table=a.table,
                        degenerate=a.degenerate, implausible=a.implausible, six=a.six)
    print(f"wrote {sheet}: {a.subjects} subjects x {len(a.levels)} levels")


if __name__ == "__main__":
    main()
