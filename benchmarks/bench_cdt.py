"""CDT branch on real lumbar masks at the workflow's grids: points, faces, tets, seconds, dihedral angles.

For each grid (``--resample-mm``, default 1.0 and 0.5 mm) and level the masks are
made with the workflow's own stage functions (``stages.make_roi`` and
``stages.segment`` on ``results/standard/<level>/volume.nii.gz`` with the label map
and label of ``config/vertebrae.tsv``) into ``--work`` (never into ``results/``),
together with a marching-cubes reference surface (``stages.marching_cubes``); both
are reused on later runs. Then :func:`vertebraflow.meshing.cdt.build_cdt` runs ``--repeat``
times per setting and one row is printed: contour points, PLC faces (the remeshed
surface given to TetGen), tets, median wall seconds per step (cloud, Poisson,
remesh, TetGen, quality) and total, CPU seconds of this process (steadier than wall
time on a shared machine), inverted tets, 1st-percentile dihedral over all angles
and of each tet's minimum, the minimum dihedral, the symmetric Hausdorff
(``mesh.hausdorff``) of the CDT boundary to the marching-cubes surface, and whether
the tet volume equals the mask's voxel volume within 5 % (as the tests check).
Timings are printed, never asserted; the load average is printed first.

    .venv/bin/python benchmarks/bench_cdt.py [--resample-mm 1.0 0.5] [--levels L1 L3 L5] [--repeat 3]
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from vertebraflow.meshing import cdt  # noqa: E402

from vertebraflow import io

from vertebraflow.geometry import mesh

from vertebraflow.stages import mesh as mesh_stage, segment
from vertebraflow.workflow.config import schema_defaults
from vertebraflow.workflow.sheets import load_vertebrae  # noqa: E402
from vertebraflow.meshing.marching_cubes import mask_voxel_volume  # noqa: E402

import yaml  # noqa: E402

#: The config's cdt values the settings below do not change (the schema's defaults).
_SCHEMA = yaml.safe_load((REPO / "workflow" / "schemas" / "config.schema.yaml").read_text())
CONFIGURED = {k: _SCHEMA["properties"]["cdt"]["properties"][k]["default"] for k in ("edge_length_mm", "quality", "engine")}

SETTINGS = {
    # build_cdt's defaults: 1.2 mm target edge, Poisson depth from it (7 on a lumbar
    # vertebra at any grid), point weight 10 at 1 mm and 100 at 0.5 mm, 2 solver
    # relaxations, full octree to depth 3, 3 remesh iterations, TetGen pq1.5/15o/150
    "new": dict(),
    # the same with the workflow's current config cdt.edge_length_mm 1.0 (with its
    # cdt.poisson_depth 7 this is what the workflow now runs on either grid)
    "edge-1.0": dict(edge_length_mm=1.0),
    # the defaults before the 0.5 mm work: 1 mm edge, depth from the voxel size
    # (8 at 0.5 mm), point weight 10, 4 relaxations, full depth 5
    "voxel-depth": dict(edge_length_mm=1.0, poisson_depth="voxel", remesh_iterations=3,
                        point_weight=10.0, poisson_iters=4, poisson_full_depth=5),
    # what the workflow ran before issue 5 (config cdt.poisson_depth 9, 10 remesh iterations, q1.2)
    "old": dict(edge_length_mm=1.0, poisson_depth=9, remesh_iterations=10, point_weight=10.0,
                poisson_iters=4, poisson_full_depth=5, quality=1.2),
}
STEPS = ("seconds_point_cloud", "seconds_poisson", "seconds_remesh", "seconds_tetrahedralize", "seconds_quality",
         "seconds_total", "cpu")


def make_masks(work, level, row, grid_mm, volumes):
    """mask.nii.gz and mc.ply of one level on one grid, via the workflow's stage functions (cached)."""
    d = work / f"{grid_mm:g}mm" / level
    mask, mc = d / "mask.nii.gz", d / "mc.ply"
    if mask.exists() and mc.exists():
        return mask, mc
    d.mkdir(parents=True, exist_ok=True)
    label_map = row.get("label_map")
    cfg = schema_defaults()
    segment.make_roi(volumes / level / "volume.nii.gz", d / "roi.nii.gz", label_map=label_map,
                     label=row.get("label"), crop_mm=row.get("crop_mm"), **cfg["roi"])
    segment.segment(d / "roi.nii.gz", d / "mask_binary.nii.gz", d / "mask_multilevel.nii.gz", mask,
                    d / "segmentation.tsv", d / "segmentation.json", level, label_map=label_map,
                    label=row.get("label"), crop_mm=row.get("crop_mm"), seed_mm=row.get("seed_mm"),
                    resample_mm=grid_mm, **{k: v for k, v in cfg["segmentation"].items() if k != "prior"})
    mesh_stage.marching_cubes(mask, mc, d / "mc.json", **cfg["marching_cubes"], strict=cfg["segmentation"]["strict"])
    return mask, mc


def run(mask, kwargs, repeat):
    kwargs = dict(kwargs)
    if kwargs.get("poisson_depth") == "voxel":
        kwargs["poisson_depth"] = cdt.auto_poisson_depth(cdt.contour_point_cloud(mask)[0], max(mask.GetSpacing()))
    runs, last = [], None
    for _ in range(repeat):
        c0 = time.process_time()
        last = cdt.build_cdt(mask, cdt.CDTParams(**(CONFIGURED | kwargs)))
        runs.append({**last.stats, "cpu": time.process_time() - c0})
    return {k: statistics.median(r[k] for r in runs) for k in STEPS}, last


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--resample-mm", type=float, nargs="+", default=[1.0, 0.5], help="isotropic grids (mm)")
    ap.add_argument("--levels", nargs="+", default=["L1", "L2", "L3", "L4", "L5"])
    ap.add_argument("--settings", nargs="+", default=["new"], choices=list(SETTINGS))
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--volumes", type=Path, default=REPO / "results" / "standard",
                    help="folder with <level>/volume.nii.gz (read only)")
    ap.add_argument("--sheet", type=Path, default=REPO / "config" / "vertebrae.tsv")
    ap.add_argument("--work", type=Path, default=Path("/tmp/vertebraflow_bench_cdt"), help="mask cache")
    a = ap.parse_args(argv)
    os.chdir(REPO)  # the sheet's paths are relative to the repository
    rows = load_vertebrae(a.sheet, REPO / "workflow" / "schemas" / "vertebrae.schema.yaml")
    masks = {(g, lv): make_masks(a.work, lv, rows[lv], g, a.volumes) for g in a.resample_mm for lv in a.levels}
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} CPUs; "
          f"median of {a.repeat} runs")
    hdr = (f"{'level':5} {'mm':>4} {'setting':11} {'depth':>5} {'points':>6} {'faces':>6} {'tets':>7} "
           f"{'cloud':>5} {'poiss':>5} {'remsh':>5} {'tetgn':>5} {'qual':>5} {'total':>5} {'cpu':>5} "
           f"{'inv':>3} {'p1':>5} {'p1min':>5} {'min':>4} {'H max':>5} {'H mean':>6} vol/voxel")
    print(hdr)
    print("-" * len(hdr))
    for g in a.resample_mm:
        for level in a.levels:
            mask_path, mc_path = masks[(g, level)]
            mask, mc = io.read_image(mask_path), io.read_ply(mc_path)
            voxel_volume = mask_voxel_volume(mask)
            for name in a.settings:
                med, r = run(mask, SETTINGS[name], a.repeat)
                st = r.stats
                h = mesh.hausdorff((r.surface_vertices, r.surface_faces), mc)
                print(f"{level:5} {g:4.2g} {name:11} {st['poisson_depth']:5d} {st['points']:6d} {st['plc_faces']:6d} "
                      f"{st['tetrahedra']:7d} "
                      + " ".join(f"{med[k]:5.2f}" for k in STEPS)
                      + f" {st['inverted']:3d} {st['p1_dihedral_deg']:5.1f} {st['p1_tet_min_dihedral_deg']:5.1f} "
                      f"{st['min_dihedral_deg']:4.1f} {h['max']:5.2f} {h['mean']:6.3f} "
                      f"{st['volume_mm3'] / voxel_volume:.4f}", flush=True)


if __name__ == "__main__":
    main()
