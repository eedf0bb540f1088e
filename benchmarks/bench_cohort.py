"""Cohort scale: the whole workflow over generated cohorts of 1, 10, 100 and 1,000 vertebrae.

Issue 5 asks for 200 subjects x 5 levels (1,000 personalised vertebrae, 200 spines)
in under 10 minutes on 2 cores and a `snakemake -n` DAG in under 20 s. In a fresh
working directory (the bundled config and data) this

1. builds the standard models once (every level of config/vertebrae.tsv, no subjects);
2. for each size N writes a cohort (tools/make_cohort.py: ceil(N/5) subjects x up to
   L1-L5), times `snakemake -n` and then the real run (personalisation, spines,
   tables), with the subjects' results removed before each size;
3. prints a table (and writes benchmarks/results/scaling_vertebrae.{tsv,png}): DAG
   seconds, run seconds, seconds per vertebra, jobs, peak RSS of a personalise job
   (Snakemake's own `benchmark:` files).

Timings are printed, never asserted.

    .venv/bin/python benchmarks/bench_cohort.py [--sizes 1 10 100 1000] [--workdir DIR]
"""
from __future__ import annotations

import argparse
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tools"))

from make_cohort import make_cohort  # noqa: E402

SNAKEMAKE = str(Path(sys.executable).with_name("snakemake"))
LEVELS = ["L1", "L2", "L3", "L4", "L5"]


def snakemake(wd, *args):
    """Run the workflow in ``wd``; returns (seconds, completed process)."""
    cmd = [SNAKEMAKE, "-s", str(REPO / "Snakefile"), "--directory", str(wd), "--cores", "2", "--quiet", "rules",
           *args]
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=wd)
    seconds = time.perf_counter() - t0
    if res.returncode != 0:
        raise SystemExit(f"snakemake {' '.join(args)} failed:\n{res.stdout[-3000:]}\n{res.stderr[-6000:]}")
    return seconds, res


def job_count(dry_run_output: str) -> int:
    for line in dry_run_output.splitlines():
        parts = line.split()
        if len(parts) == 2 and parts[0] == "total" and parts[1].isdigit():
            return int(parts[1])
    return 0


def workdir(path=None) -> Path:
    wd = Path(path) if path else Path(tempfile.mkdtemp(prefix="vertebraflow-cohort-"))
    wd.mkdir(parents=True, exist_ok=True)
    shutil.copytree(REPO / "config", wd / "config", dirs_exist_ok=True)
    if not (wd / "data").exists():
        os.symlink(REPO / "data", wd / "data")
    return wd


def run_size(wd, n_vertebrae):
    levels = LEVELS[:min(n_vertebrae, len(LEVELS))]
    n_subjects = math.ceil(n_vertebrae / len(levels))
    shutil.rmtree(wd / "results" / "subjects", ignore_errors=True)
    shutil.rmtree(wd / "cohort", ignore_errors=True)
    shutil.rmtree(wd / "results" / "benchmarks" / "personalise", ignore_errors=True)
    sheet = make_cohort(wd / "results" / "standard", levels, n_subjects, wd / "cohort",
                        wd / "config" / f"cohort_{n_vertebrae}.tsv", root=wd)
    cfg = f"subjects={sheet.relative_to(wd)}"
    dag_s, dry = snakemake(wd, "-n", "--config", cfg)
    run_s, _ = snakemake(wd, "--config", cfg)
    bench = [pd.read_csv(p, sep="\t") for p in (wd / "results" / "benchmarks" / "personalise").glob("*.tsv")]
    bench = pd.concat(bench) if bench else pd.DataFrame({"max_rss": [float("nan")], "s": [float("nan")]})
    return {
        "vertebrae": n_subjects * len(levels), "subjects": n_subjects, "levels": len(levels),
        "jobs": job_count(dry.stdout + dry.stderr), "dag_s": round(dag_s, 2), "run_s": round(run_s, 1),
        "s_per_vertebra": round(run_s / (n_subjects * len(levels)), 3),
        "personalise_job_s_median": round(float(bench["s"].median()), 2),
        "personalise_job_rss_mib_max": round(float(bench["max_rss"].max()), 0),
    }


def plot(df, path):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6, 4))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ax.loglog(df["vertebrae"], df["run_s"], "o-", label="run (personalise + spines + tables)")
    ax.loglog(df["vertebrae"], df["dag_s"], "s--", label="snakemake -n (DAG)")
    ax.set_xlabel("personalised vertebrae")
    ax.set_ylabel("seconds (2 cores)")
    ax.set_title("vertebraflow: cohort scaling")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 10, 100, 1000])
    ap.add_argument("--workdir", help="reuse this working directory (default: a new temporary one)")
    ap.add_argument("--out", default=str(REPO / "benchmarks" / "results"), help="folder for the table and plot")
    args = ap.parse_args()
    wd = workdir(args.workdir)
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores; workdir {wd}")
    (wd / "config" / "no_subjects.tsv").write_text("subject\tlevel\tcontrol_points\n")
    std_s, _ = snakemake(wd, "--config", "subjects=config/no_subjects.tsv")
    print(f"# standard models (every level of config/vertebrae.tsv, from DICOM): {std_s:.1f} s")
    rows = []
    for n in args.sizes:
        rows.append(run_size(wd, n))
        print("\t".join(f"{k}={v}" for k, v in rows[-1].items()), flush=True)
    df = pd.DataFrame(rows)
    df.insert(0, "standard_models_s", round(std_s, 1))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    df.to_csv(out / "scaling_vertebrae.tsv", sep="\t", index=False)
    plot(df, out / "scaling_vertebrae.png")
    print(df.to_string(index=False))
    print(f"wrote {out / 'scaling_vertebrae.tsv'} and .png")


if __name__ == "__main__":
    main()
