"""The virtual compression test validated: analytic prism, element order, boundary
conditions, calibration, timing.

Experiments (each row of ``benchmarks/results/virtual_test.tsv`` is one CalculiX solve):

* ``prism``: a 12-degree tilted prism (nu = 0) through the workflow's regions, load-case
  writer, ccx and reader: relative error of the stiffness against E A / h, C3D4 and C3D10.
* ``default``: each standard level's ready-to-run compression model (C3D4, end-plate
  planes, SPOOLES), timed on ``--threads`` cores; with the strength at critical fractions
  of 1, 2 and 5 %.
* ``c3d10``: the same models with straight-sided quadratic tets (mid-edge nodes), the
  element type the workflow's test uses by default (it solves them with ccx's iterative
  Cholesky solver, within 0.1 % of SPOOLES' answer here; mesh study:
  ``bench_fe_convergence.py``).
* boundary conditions: ``slab_z`` (nodes within 1.5 mm of the vertebra's highest and
  lowest z, pushed along global z), ``slab_z_body`` (the same within the body's
  nodes), ``planes_z`` (the end-plate sets, pushed along global
  z), ``depth_2mm`` / ``depth_6mm`` / ``facing_30deg`` / ``facing_60deg`` (the plate
  selection's tolerances).
* calibration: the HU -> density slope x0.8 and x1.2, the material mapped again; the
  stiffness ratio against the power law's (slope ratio)^1.56.

Needs a finished run (``results/standard``). Timings are printed, never asserted.

    .venv/bin/python benchmarks/bench_virtual_test.py [--results results] [--levels L1 L2 L3 L4 L5]
        [--threads 2] [--skip c3d10 calibration ...] [--only slab_z_body ...] [--out file.tsv]

``--only facing_30deg c3d10_facing_30deg --levels L5`` repeats the C3D10 comparison with
the stricter plate (docs/fe-virtual-test.md).
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))
sys.path.insert(0, str(REPO))

from vertebraflow import io  # noqa: E402
from vertebraflow.fe import compression, export as fe, regions  # noqa: E402
from vertebraflow.fe.material import MaterialLaw, map_material, read_material_vtu  # noqa: E402
from vertebraflow.io.control_points import read_points  # noqa: E402
from vertebraflow.stages.virtual_test import solve_compression  # noqa: E402
from vertebraflow.workflow.config import schema_defaults  # noqa: E402

COLUMNS = ["experiment", "level", "element_type", "elements", "stiffness_n_per_mm", "strength_n",
           "strength_1pct_n", "strength_5pct_n", "apparent_modulus_mpa", "relative_to_default", "expected_ratio",
           "superior_nodes", "inferior_nodes", "solve_seconds", "total_seconds"]
Z = np.array([0.0, 0.0, 1.0])
MATERIAL = schema_defaults()["material"]   # the workflow's material section
LAW = MaterialLaw.from_config(MATERIAL)
VIRTUAL_TEST = schema_defaults()["virtual_test"]


def level_model(results, level, law=None, volume=None):
    """(model with regions, regions) of one standard level, as fe_standard builds it."""
    std = Path(results) / "standard" / level
    nodes, tets, mat = read_material_vtu(std / "material.vtu")
    if law is not None:
        mat = map_material(nodes, tets, io.read_image(volume or std / "volume.nii.gz"), law,
                           points_per_edge=MATERIAL["points_per_edge"])
    model = fe.assemble([fe.FEPart(level, nodes, tets, mat["modulus_mpa"], mat["density_g_cm3"])],
                        n_bins=MATERIAL["bins"], spacing=MATERIAL["bin_spacing"],
                        poisson_ratio=(law or LAW).poisson_ratio)
    reg = regions.vertebra_regions(nodes, tets, read_points(std / "landmarks.csv"), level)
    return compression.add_regions(model, level, reg), reg


def solve(model, level, axis, height, threads, workdir):
    t0 = time.perf_counter()
    inp = Path(workdir) / f"{level}_compression.inp"
    compression.write_compression(model, level, axis, inp=inp, displacement_mm=VIRTUAL_TEST["displacement_mm"])
    out, _, _ = solve_compression(inp, level, axis, VIRTUAL_TEST["displacement_mm"], height, threads=threads,
                                  workdir=workdir, fractions=(0.01, 0.05), cfg=VIRTUAL_TEST)
    out["total_seconds"] = time.perf_counter() - t0
    out["superior_nodes"] = len(model.node_sets[f"{level}_endplate_superior"])
    out["inferior_nodes"] = len(model.node_sets[f"{level}_endplate_inferior"])
    out["strength_1pct_n"], out["strength_5pct_n"] = out["strength_at"][0.01], out["strength_at"][0.05]
    return out


def slab_sets(model, level, slab_mm=1.5, body_only=False):
    """End-plate sets replaced by slabs of global z at the vertebra's (or its body's) extremes."""
    ids = model.node_sets[f"{level}_body"] if body_only else np.arange(len(model.nodes))
    z = model.nodes[ids, 2]
    sets = dict(model.node_sets)
    sets[f"{level}_endplate_superior"] = ids[z >= z.max() - slab_mm]
    sets[f"{level}_endplate_inferior"] = ids[z <= z.min() + slab_mm]
    return replace(model, node_sets=sets)


def run_level(args, level, workdir, rows):
    model, reg = level_model(args.results, level)
    axis, h = reg["frame"]["superior"], reg["summary"]["height_mm"]
    base = solve(model, level, axis, h, args.threads, workdir)
    rows.append({"experiment": "default", "level": level, **base, "relative_to_default": 1.0})
    k0 = base["stiffness_n_per_mm"]
    variants = {"slab_z": (slab_sets(model, level), Z), "slab_z_body": (slab_sets(model, level, body_only=True), Z),
                "planes_z": (model, Z)}
    for name, opts in (("depth_2mm", {"depth_mm": 2.0}), ("depth_6mm", {"depth_mm": 6.0}),
                       ("facing_30deg", {"facing_deg": 30.0}), ("facing_60deg", {"facing_deg": 60.0})):
        std = Path(args.results) / "standard" / level
        nodes, tets, _ = read_material_vtu(std / "material.vtu")
        r = regions.vertebra_regions(nodes, tets, read_points(std / "landmarks.csv"), level, **opts)
        variants[name] = (compression.add_regions(replace(model, node_sets={}, surfaces={}, element_sets={}),
                                                  level, r), axis)
    if "c3d10" not in args.skip:
        variants["c3d10"] = (compression.quadratic(model), axis)
    if "c3d10_facing_30deg" in args.only:  # on request only: the C3D10 gap with a stricter plate
        variants["c3d10_facing_30deg"] = (compression.quadratic(variants["facing_30deg"][0]), axis)
    for name, (m, ax) in variants.items():
        if (name.startswith(("slab", "planes", "depth", "facing")) and "bc" in args.skip
                or args.only and name not in args.only):
            continue
        out = solve(m, level, ax, h, args.threads, workdir)
        rows.append({"experiment": name, "level": level, **out, "relative_to_default": out["stiffness_n_per_mm"] / k0})
    if "calibration" not in args.skip and not args.only:
        for factor in (0.8, 1.2):
            law = replace(LAW, slope_g_cm3_per_hu=LAW.slope_g_cm3_per_hu * factor)
            m, _ = level_model(args.results, level, law=law)
            out = solve(m, level, axis, h, args.threads, workdir)
            rows.append({"experiment": f"slope_x{factor:g}", "level": level, **out,
                         "relative_to_default": out["stiffness_n_per_mm"] / k0, "expected_ratio": factor ** 1.56})


def prism_rows(workdir, rows):
    from tests.test_virtual_test import E_MPA, prism_model

    for quad in (False, True):
        model, reg, area, h = prism_model()
        model = compression.quadratic(model) if quad else model
        out = solve(model, "L3", reg["frame"]["superior"], reg["summary"]["height_mm"], 1, workdir)
        rows.append({"experiment": "prism", "level": "prism", **out,
                     "relative_to_default": out["stiffness_n_per_mm"] / (E_MPA * area / h), "expected_ratio": 1.0})


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", default="results")
    ap.add_argument("--levels", nargs="+", default=["L1", "L2", "L3", "L4", "L5"])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--skip", nargs="*", default=[], choices=["c3d10", "bc", "calibration", "prism"])
    ap.add_argument("--only", nargs="*", default=[], help="run only these variants (and the default)")
    ap.add_argument("--out", default=str(REPO / "benchmarks" / "results" / "virtual_test.tsv"))
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; ccx on {args.threads} threads")
    rows = []
    with tempfile.TemporaryDirectory() as workdir:
        if "prism" not in args.skip:
            prism_rows(workdir, rows)
        for level in args.levels:
            run_level(args, level, workdir, rows)
            for r in rows[-10:]:
                if r["level"] == level:
                    print(f"{r['experiment']:>13} {level} {r['element_type']} {r['stiffness_n_per_mm']:9.0f} N/mm "
                          f"x{r['relative_to_default']:.3f}  strength {r['strength_n']:7.0f} N  "
                          f"solve {r['solve_seconds']:5.1f} s  total {r['total_seconds']:5.1f} s", flush=True)
            io.write_rows_tsv(rows, COLUMNS, args.out)
    for r in rows:
        if r["experiment"] == "prism":
            print(f"prism {r['element_type']}: stiffness / (E A / h) - 1 = {r['relative_to_default'] - 1:.2e}")
    io.write_rows_tsv(rows, COLUMNS, args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
