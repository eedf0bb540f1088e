"""Per-stage seconds of the standard-model pipeline on the bundled real CT.

Runs the same stage functions the workflow's rules call, for one lumbar vertebra
(3 mm CT resampled to the configured grid) and for the full-resolution 512x512
thoracic series, and prints a table (median of --repeat runs). Timings are printed,
never asserted.

    .venv/bin/python benchmarks/bench_stages.py [--repeat 3] [--levels L3 T12]
"""
from __future__ import annotations

import argparse
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from vertebraflow import io  # noqa: E402

from vertebraflow.stages import ingest, mesh as mesh_stage, segment
from vertebraflow.workflow.config import fill_defaults  # noqa: E402
from vertebraflow.workflow.sheets import load_vertebrae  # noqa: E402


def run_once(row, cfg, out):
    """All stages for one sheet row; returns {stage: seconds}."""
    p = {k: out / k for k in ("volume.nii.gz", "geometry.json", "roi.nii.gz", "mc.ply", "mc.json",
                              "cdt.vtu", "cdt_surface.ply", "cdt.json", "decimated.ply", "decimated.json")}
    seg_out = [out / n for n in ("mask_binary.nii.gz", "mask_multilevel.nii.gz", "mask.nii.gz",
                                 "segmentation.tsv", "segmentation.json")]
    seg_cfg = cfg["segmentation"]
    steps = [
        ("ingest", lambda: ingest.ingest(row["dicom"], p["volume.nii.gz"], p["geometry.json"], threads=2,
                                                 **cfg["ingest"])),
        ("roi", lambda: segment.make_roi(p["volume.nii.gz"], p["roi.nii.gz"], label_map=row.get("label_map"),
                                        label=row.get("label"), crop_mm=row.get("crop_mm"),
                                        margin_mm=cfg["roi"]["margin_mm"])),
        ("segment", lambda: segment.segment(p["roi.nii.gz"], *seg_out, row["level"], label_map=row.get("label_map"),
                                           label=row.get("label"), crop_mm=row.get("crop_mm"),
                                           seed_mm=row.get("seed_mm"), resample_mm=cfg["resample_mm"],
                                           levels=seg_cfg["levels"],
                                           bone_classes=seg_cfg["bone_classes"],
                                           label_dilation_mm=seg_cfg["label_dilation_mm"],
                                           strict=seg_cfg["strict"])),
        ("marching_cubes", lambda: mesh_stage.marching_cubes(seg_out[2], p["mc.ply"], p["mc.json"],
                                                         **cfg["marching_cubes"], strict=seg_cfg["strict"], threads=2)),
        ("cdt", lambda: mesh_stage.cdt(seg_out[2], p["cdt.vtu"], p["cdt_surface.ply"], p["cdt.json"], **cfg["cdt"])),
        ("decimate", lambda: mesh_stage.decimate(p["mc.ply"], p["decimated.ply"], p["decimated.json"],
                                             **cfg["decimate"])),
    ]
    times = {}
    for name, fn in steps:
        t0 = time.perf_counter()
        fn()
        times[name] = time.perf_counter() - t0
    mc, cd = io.read_json(p["mc.json"]), io.read_json(p["cdt.json"])
    geo = io.read_json(p["geometry.json"])
    info = {"slices": geo["slice_count"], "size": "x".join(map(str, geo["size"])),
            "mc_faces": mc["faces"], "cdt_tets": cd["tetrahedra"]}
    return times, info


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--levels", nargs="+", default=["L3", "T12"])
    args = ap.parse_args()

    import os

    os.chdir(REPO)
    cfg = fill_defaults(yaml.safe_load((REPO / "config" / "config.yaml").read_text()))
    rows = load_vertebrae(REPO / cfg["vertebrae"], REPO / "workflow" / "schemas" / "vertebrae.schema.yaml")
    print(f"# machine: {os.cpu_count()} cores; resample_mm={cfg['resample_mm']}; median of {args.repeat} runs")
    header = ["level", "slices", "size", "ingest", "roi", "segment", "marching_cubes", "cdt", "decimate", "total",
              "mc_faces", "cdt_tets"]
    print("\t".join(header))
    for level in args.levels:
        runs = []
        for _ in range(args.repeat):
            with tempfile.TemporaryDirectory() as tmp:
                runs.append(run_once(rows[level], cfg, Path(tmp)))
        med = {k: statistics.median(r[0][k] for r in runs) for k in runs[0][0]}
        info = runs[0][1]
        vals = [level, info["slices"], info["size"]] + [f"{med[k]:.2f}" for k in header[3:9]]
        vals += [f"{sum(med.values()):.2f}", info["mc_faces"], info["cdt_tets"]]
        print("\t".join(map(str, vals)))
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"# peak resident memory of this process: {peak:.0f} MiB")


if __name__ == "__main__":
    main()
