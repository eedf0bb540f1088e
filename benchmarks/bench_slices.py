"""Scaling of the standard model with the number of 512x512 slices (issue 5, "speed").

Builds DICOM series of 50, 95, 100, 300 and 600 slices in a temporary folder from the
bundled real thoracic series (20 JPEG 2000 slices of 512x512, 2 mm apart): copies of
the real slices, repeated back and forth along z (0..19, 18..1, 0.. so neighbouring
slices stay anatomically close), one uniform stack continuing the original 2 mm gap.
The first 20 keep their original positions, so the T12 crop box of
``config/vertebrae.tsv`` still selects the same vertebra; every copy gets its own
ImagePositionPatient, SliceLocation, InstanceNumber and SOPInstanceUID.

For each series the standard-model stages run as the workflow's rules run them, each
in its own Python process like a Snakemake ``script:`` job (same stage function,
same config, same ``rule_logging``): ingest, roi, segment, marching_cubes (2 threads,
as the rule), cdt, decimate. Per job it records the wall seconds; the part of them
spent starting Python and importing (interpreter start-up until the script runs, plus
every import after that, the stages' lazy ones included, from ``-X importtime``); the
CPU seconds (user + sys, less disturbed than wall time by other work on a shared
machine); and the peak resident memory of that job alone (``os.wait4`` returns the
child's own rusage; ``RUSAGE_CHILDREN`` would only give the maximum over all
children so far). Only the ingest and roi jobs see the whole series: the crop box
fixes the region, so segment, marching_cubes, cdt and decimate get the same input
at every size.

Prints a table, writes ``benchmarks/results/scaling_slices.tsv`` and a plot
``benchmarks/results/scaling_slices.png``. Timings are printed, never asserted.

    .venv/bin/python benchmarks/bench_slices.py [--slices 50 95 100 300 600] [--repeat 1] [--tmp DIR]
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]
SOURCE = REPO / "data" / "ct" / "thoracic_ct_dicom"
LEVEL = "T12"
STAGES = ["ingest", "roi", "segment", "marching_cubes", "cdt", "decimate"]
GOAL_SECONDS, GOAL_SLICES = 10.0, 95      # whole standard model, one 512x512x95 vertebra
MEMORY_GIB, MEMORY_SLICES = 4.0, 600      # per job, a whole-spine 512x512x600 series

# The job: a fresh interpreter (run with -X importtime) calls the stage function
# under rule_logging, as a rule script does. The marker on stderr separates the
# interpreter's own start-up imports from the job's; timestamps use CLOCK_MONOTONIC,
# shared by all processes on Linux, so the parent can subtract its launch time.
MARKER = "bench_slices: script starts"
CHILD = r"""
import json, sys, time
t_start = time.monotonic()
print("%s", file=sys.stderr, flush=True)
spec = json.loads(sys.argv[1])
import importlib
stage = importlib.import_module("vertebraflow.stages." + spec["module"])
from vertebraflow.workflow.logs import rule_logging
kwargs = spec["kwargs"]
with rule_logging(spec["log"]):
    getattr(stage, spec["function"])(*spec["args"], **kwargs)
with open(spec["report"], "w") as fh:
    json.dump({"start": t_start}, fh)
""" % MARKER


def import_seconds(stderr):
    """Seconds of top-level imports after the marker in ``-X importtime`` output (lazy ones included)."""
    lines = stderr.splitlines()
    lines = lines[lines.index(MARKER) + 1:] if MARKER in lines else lines
    total = 0
    for line in lines:
        parts = line.split("|")
        if line.startswith("import time:") and len(parts) == 3 and parts[1].strip().isdigit():
            if not parts[2].startswith("  "):  # nesting level 0: its cumulative time covers the nested ones
                total += int(parts[1])
    return total / 1e6


# ----------------------------------------------------------------- test series
def make_series(n_slices, folder, source=SOURCE, uncompressed=False):
    """Write an ``n_slices`` copy of the real series into ``folder`` (see module docstring).

    The compressed pixel data of the real slices is copied unchanged, so ingest decodes
    real JPEG 2000 slices exactly as it would for a scanner's series; ``uncompressed``
    stores the decoded pixels instead (Explicit VR Little Endian, as most CT series are).
    """
    import pydicom
    from pydicom.uid import generate_uid

    folder.mkdir(parents=True, exist_ok=True)
    originals = [pydicom.dcmread(p) for p in sorted(source.iterdir()) if p.is_file()]
    originals.sort(key=lambda ds: -float(ds.ImagePositionPatient[2]))  # original stacking order (head first)
    if uncompressed:
        for ds in originals:
            ds.decompress()
    z0 = float(originals[0].ImagePositionPatient[2])
    step = float(originals[1].ImagePositionPatient[2]) - z0  # -2 mm here: the copies continue the stack
    first_instance = int(originals[0].InstanceNumber)
    series_uid = generate_uid(entropy_srcs=["vertebraflow bench_slices", str(n_slices)])
    period = 2 * (len(originals) - 1)
    for i in range(n_slices):
        j = i % period
        src = originals[j if j < len(originals) else period - j]
        ds = src.copy()  # shallow copy; only top-level elements are replaced below
        ds.file_meta = src.file_meta.copy()
        z = z0 + i * step if i >= len(originals) else float(originals[i].ImagePositionPatient[2])
        x, y = (float(v) for v in src.ImagePositionPatient[:2])
        ds.ImagePositionPatient = [x, y, z]
        ds.SliceLocation = z
        ds.InstanceNumber = first_instance + i
        uid = generate_uid(entropy_srcs=[series_uid, str(i)])
        ds.SOPInstanceUID = uid
        ds.file_meta.MediaStorageSOPInstanceUID = uid
        ds.SeriesInstanceUID = series_uid
        ds.save_as(folder / f"slice_{i:04d}.dcm", enforce_file_format=True)
    return folder


# ----------------------------------------------------------------- jobs
def stage_jobs(row, cfg, dicom, out):
    """(name, stage function, args, kwargs) as the rule scripts pass them."""
    o = {k: str(out / k) for k in ("volume.nii.gz", "geometry.json", "roi.nii.gz", "mc.ply", "mc.json",
                                   "cdt.vtu", "cdt_surface.ply", "cdt.json", "decimated.ply", "decimated.json",
                                   "mask.nii.gz")}
    seg_out = {"binary": str(out / "mask_binary.nii.gz"), "multilevel": str(out / "mask_multilevel.nii.gz"),
               "mask": o["mask.nii.gz"], "table": str(out / "segmentation.tsv"),
               "summary": str(out / "segmentation.json")}
    seg = cfg["segmentation"]
    return [
        ("ingest", "ingest", [str(dicom), o["volume.nii.gz"], o["geometry.json"]],
         {"series_uid": row.get("series_uid"), **cfg["ingest"], "threads": 2}),  # as the ingest rule (threads: 2)
        ("roi", "make_roi", [o["volume.nii.gz"], o["roi.nii.gz"]],
         {"label_map": row.get("label_map"), "label": row.get("label"), "crop_mm": row.get("crop_mm"),
          "margin_mm": cfg["roi"]["margin_mm"]}),
        ("segment", "segment", [o["roi.nii.gz"], *seg_out.values()],
         {"level": row["level"], "label_map": row.get("label_map"), "label": row.get("label"),
          "resample_mm": cfg["resample_mm"], "levels": seg["levels"], "bone_classes": seg["bone_classes"],
          "label_dilation_mm": seg["label_dilation_mm"], "strict": seg["strict"]}),
        ("marching_cubes", "marching_cubes", [o["mask.nii.gz"], o["mc.ply"], o["mc.json"]],
         {**cfg["marching_cubes"], "strict": seg["strict"], "threads": 2}),
        ("cdt", "cdt", [o["mask.nii.gz"], o["cdt.vtu"], o["cdt_surface.ply"], o["cdt.json"]],
         dict(cfg["cdt"])),
        ("decimate", "decimate", [o["mc.ply"], o["decimated.ply"], o["decimated.json"]],
         dict(cfg["decimate"])),
    ]


def run_job(name, function, args, kwargs, out):
    """One stage in a fresh interpreter; wall s, start-up + import s, work s, peak RSS MiB of that process."""
    module = {"ingest": "ingest", "make_roi": "segment", "segment": "segment"}.get(function, "standard")
    spec = {"module": module, "function": function, "args": args, "kwargs": kwargs,
            "log": str(out / f"{name}.log"), "report": str(out / f"{name}.timing.json")}
    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-X", "importtime", "-c", CHILD, json.dumps(spec)], cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    err = proc.stderr.read().decode(errors="replace")
    _, status, usage = os.wait4(proc.pid, 0)  # this child's own rusage (ru_maxrss in KiB on Linux)
    wall = time.monotonic() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        log = Path(spec["log"]).read_text() if Path(spec["log"]).exists() else ""
        tail = "\n".join(line for line in err.splitlines() if not line.startswith("import time:"))
        raise RuntimeError(f"{name} failed ({proc.returncode}):\n{tail[-3000:]}\n{log[-3000:]}")
    stamps = json.loads(Path(spec["report"]).read_text())
    startup = (stamps["start"] - t0) + import_seconds(err)
    return {"seconds": wall, "startup": startup, "cpu": usage.ru_utime + usage.ru_stime,
            "rss_mib": usage.ru_maxrss / 1024}


def run_series(n, row, cfg, tmp, uncompressed=False):
    """Generate the series, run every stage once; returns {stage: job figures}, info."""
    dicom = make_series(n, tmp / f"dicom_{n}", uncompressed=uncompressed)
    out = tmp / f"out_{n}"
    out.mkdir()
    jobs = {}
    for name, function, args, kwargs in stage_jobs(row, cfg, dicom, out):
        jobs[name] = run_job(name, function, args, kwargs, out)
    geo = json.loads((out / "geometry.json").read_text())
    mc = json.loads((out / "mc.json").read_text())
    cd = json.loads((out / "cdt.json").read_text())
    info = {"size": "x".join(map(str, geo["size"])), "mc_faces": mc["faces"], "cdt_tets": cd["tetrahedra"],
            "volume_mib": (out / "volume.nii.gz").stat().st_size / 2**20}
    shutil.rmtree(dicom)
    shutil.rmtree(out)
    return jobs, info


# ----------------------------------------------------------------- report
def two_core_path(jobs):
    """Wall time of the chain if Snakemake overlaps what it can on 2 cores (derived, not measured).

    Every rule is 1 thread except ingest (2 decoding processes): after segment, cdt
    runs beside marching_cubes -> decimate. A best case; the plain sum (``total_s``)
    is what the jobs cost one after the other.
    """
    s = {k: v["seconds"] for k, v in jobs.items()}
    return s["ingest"] + s["roi"] + s["segment"] + max(s["cdt"], s["marching_cubes"] + s["decimate"])


def plot(table, path, note=""):
    """Seconds (stacked per stage) and peak RSS per job against slices."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = table["slices"]
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    bottom = None
    for s in STAGES:
        y = table[f"{s}_s"]
        a.fill_between(x, 0 if bottom is None else bottom, y if bottom is None else bottom + y, label=s, alpha=0.8)
        bottom = y if bottom is None else bottom + y
    a.plot(x, table["total_s"], "k.-", lw=1, label="total (one job after the other)")
    a.plot(x, table["two_core_path_s"], "k.--", lw=1, label="2-core path (cdt beside marching cubes + decimate)")
    a.axhline(GOAL_SECONDS, color="r", ls="--", lw=1)
    a.axvline(GOAL_SLICES, color="r", ls=":", lw=1)
    a.text(x.min(), GOAL_SECONDS, f" goal: < {GOAL_SECONDS:g} s at {GOAL_SLICES} slices", color="r", va="bottom",
           fontsize=8)
    a.set(xlabel="slices (512 x 512)", ylabel="seconds (one process per stage)",
          title="standard model, wall time per stage (stacked)")
    a.set_ylim(0, max(table["total_s"].max(), GOAL_SECONDS) * 1.7)  # room for the legend above the curves
    a.legend(fontsize=7, loc="upper left", ncol=2)
    for s in STAGES:
        b.plot(x, table[f"{s}_rss_mib"], ".-", label=s)
    b.axhline(MEMORY_GIB * 1024, color="r", ls="--", lw=1)
    b.text(x.min(), MEMORY_GIB * 1024, f" limit {MEMORY_GIB:g} GiB per job", color="r", va="top", fontsize=8)
    b.set(xlabel="slices (512 x 512)", ylabel="peak resident memory per job (MiB)", title="peak RSS per job",
          ylim=(0, MEMORY_GIB * 1024 * 1.08))
    b.legend(fontsize=8)
    fig.suptitle(f"{note}", fontsize=8, x=0.01, ha="left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--slices", type=int, nargs="+", default=[50, 95, 100, 300, 600])
    ap.add_argument("--repeat", type=int, default=1, help="runs per series; the fastest total is kept")
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results")
    ap.add_argument("--tmp", type=Path, default=None, help="parent of the temporary folder (default: system tmp)")
    ap.add_argument("--uncompressed", action="store_true",
                    help="store decoded pixels (no JPEG 2000); results go to scaling_slices_uncompressed.*")
    args = ap.parse_args()
    name = "scaling_slices_uncompressed" if args.uncompressed else "scaling_slices"

    import pandas as pd

    sys.path.insert(0, str(REPO / "src"))
    from vertebraflow.workflow.config import fill_defaults
    from vertebraflow.workflow.sheets import load_vertebrae

    os.chdir(REPO)
    cfg = fill_defaults(yaml.safe_load((REPO / "config" / "config.yaml").read_text()))
    row = load_vertebrae(REPO / cfg["vertebrae"], REPO / "workflow" / "schemas" / "vertebrae.schema.yaml")[LEVEL]
    row = {k: v for k, v in row.items() if not k.startswith("_")}
    print(f"# {os.cpu_count()} cores, load average {' '.join(f'{v:.2f}' for v in os.getloadavg())} at start; "
          f"{LEVEL} crop box {row['crop_mm']}; resample_mm={cfg['resample_mm']}; one process per stage; "
          f"fastest of {args.repeat}", flush=True)
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_slices_", dir=args.tmp) as tmp:
        for n in args.slices:
            best = None
            for _ in range(args.repeat):
                d = Path(tmp) / f"run_{n}_{time.monotonic_ns()}"
                d.mkdir()
                jobs, info = run_series(n, row, cfg, d, uncompressed=args.uncompressed)
                shutil.rmtree(d)
                total = sum(j["seconds"] for j in jobs.values())
                if best is None or total < best[0]:
                    best = (total, jobs, info)
            total, jobs, info = best
            r = {"slices": n, "size": info["size"]}
            r |= {f"{s}_s": round(jobs[s]["seconds"], 2) for s in STAGES}
            r["total_s"] = round(total, 2)
            r["two_core_path_s"] = round(two_core_path(jobs), 2)
            r["startup_s"] = round(sum(j["startup"] for j in jobs.values()), 2)
            r |= {f"{s}_startup_s": round(jobs[s]["startup"], 2) for s in STAGES}
            r |= {f"{s}_cpu_s": round(jobs[s]["cpu"], 2) for s in STAGES}
            r["total_cpu_s"] = round(sum(j["cpu"] for j in jobs.values()), 2)
            r |= {f"{s}_rss_mib": round(jobs[s]["rss_mib"]) for s in STAGES}
            r["max_rss_mib"] = max(r[f"{s}_rss_mib"] for s in STAGES)
            r |= {"mc_faces": info["mc_faces"], "cdt_tets": info["cdt_tets"],
                  "volume_nii_gz_mib": round(info["volume_mib"], 1),
                  "load_1min": round(os.getloadavg()[0], 2)}
            rows.append(r)
            print(f"# {n} slices: total {total:.2f} s (start-up {r['startup_s']:.2f} s), max RSS "
                  f"{r['max_rss_mib']} MiB, load {r['load_1min']}", flush=True)
    table = pd.DataFrame(rows)
    args.out.mkdir(parents=True, exist_ok=True)
    table.to_csv(args.out / f"{name}.tsv", sep="\t", index=False)
    loads = table["load_1min"]
    plot(table, args.out / f"{name}.png",
         note=f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {os.cpu_count()} cores shared with other work, "
              f"1-min load {loads.min():.1f}-{loads.max():.1f} during the run")

    show = ["slices"] + [f"{s}_s" for s in STAGES] + ["total_s", "two_core_path_s", "startup_s"]
    show += [f"{s}_rss_mib" for s in STAGES]
    show += ["max_rss_mib"]
    print("\n# seconds per job (wall, incl. start-up), their sum, the 2-core path (cdt beside marching cubes + decimate, derived)"
          " and peak RSS per job (MiB)")
    short = {"marching_cubes": "mc", "two_core_path": "2core"}
    print(table[show].rename(columns=lambda c: next((c.replace(k, v) for k, v in short.items() if k in c), c))
          .to_string(index=False))
    print("\n# start-up + import seconds per job (interpreter start + every import, lazy ones included)")
    print(table[["slices"] + [f"{s}_startup_s" for s in STAGES]].to_string(index=False))
    print("\n# CPU seconds per job (user + sys; less sensitive than wall time to other load on the machine)")
    print(table[["slices"] + [f"{s}_cpu_s" for s in STAGES] + ["total_cpu_s"]].to_string(index=False))
    for n, what, ok in [
        (GOAL_SLICES, f"whole standard model < {GOAL_SECONDS:g} s",
         lambda r: r["total_s"] < GOAL_SECONDS),
        (MEMORY_SLICES, f"every job < {MEMORY_GIB:g} GiB", lambda r: r["max_rss_mib"] < MEMORY_GIB * 1024),
    ]:
        sel = table[table["slices"] == n]
        if len(sel):
            r = sel.iloc[0]
            print(f"# goal {what} at {n} slices: {'met' if ok(r) else 'NOT met'} "
                  f"({r['total_s']:.2f} s wall one job after the other, {r['two_core_path_s']:.2f} s on the 2-core "
                  f"path, {r['total_cpu_s']:.2f} s CPU; max RSS {r['max_rss_mib']} MiB; load {r['load_1min']})")
    print(f"# load average at end: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    print(f"# wrote {args.out / (name + '.tsv')} and {args.out / (name + '.png')}")


if __name__ == "__main__":
    main()
