"""Marching cubes: our surface.marching_cubes vs a bare vtkFlyingEdges3D call, side by side.

Issue 5 asks for ours within 1.5x of a bare flying-edges extraction on the same
volume.  The bare call gets its uint8 mask array ready-made (outside the timing), as
ours gets a ready SimpleITK mask; both use VTK's STDThread backend.  Ours also crops,
removes specks/cavities, maps to patient mm and orients; the default call smooths
(windowed sinc) too, so both figures are printed.  The three calls are interleaved in
every repeat so load changes hit them alike; medians are printed, never asserted.

    .venv/bin/python benchmarks/bench_marching_cubes.py [--repeat 7]
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import SimpleITK as sitk
from vtkmodules.util.numpy_support import numpy_to_vtk
from vtkmodules.vtkCommonDataModel import vtkImageData
from vtkmodules.vtkFiltersCore import vtkFlyingEdges3D

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from vertebraflow.io.dicom import read_series  # noqa: E402
from vertebraflow.stages.ingest import read_options  # noqa: E402
from vertebraflow.geometry.image import index_to_physical  # noqa: E402
from vertebraflow.meshing import marching_cubes as surface  # noqa: E402
from vertebraflow.meshing.marching_cubes import enable_vtk_threads, marching_cubes  # noqa: E402
from vertebraflow.workflow.config import schema_defaults  # noqa: E402

SMOOTHING = schema_defaults()["marching_cubes"]   # the workflow's smoothing_iterations, passband
RAW = {**SMOOTHING, "smoothing_iterations": 0}


def bare_flying_edges(arr, level):
    """Just the contour: wrap the array (no copy) and run vtkFlyingEdges3D."""
    img = vtkImageData()
    img.SetDimensions(arr.shape[2], arr.shape[1], arr.shape[0])
    img.GetPointData().SetScalars(numpy_to_vtk(arr.reshape(-1), deep=False))
    fe = vtkFlyingEdges3D()
    fe.SetInputData(img)
    fe.SetValue(0, level)
    fe.ComputeNormalsOff()
    fe.ComputeGradientsOff()
    fe.ComputeScalarsOff()
    fe.Update()
    return fe.GetOutput().GetNumberOfCells()


def stages(mask):
    """Where the unsmoothed call spends its time (the steps of surface.marching_cubes)."""
    out = {}
    t0 = time.perf_counter()
    padded, lo = surface._padded_crop(mask)
    t1 = time.perf_counter()
    surface._remove_specks(padded, surface.DEFAULT_MIN_COMPONENT_VOXELS)
    t2 = time.perf_counter()
    contour = surface._discrete_flying_edges(padded, tuple(lo[::-1].astype(float) - 1.0))
    t3 = time.perf_counter()
    points, _ = surface._from_contour(contour)
    index_to_physical(mask, points)
    t4 = time.perf_counter()
    out["crop+pad"], out["specks+cavities"], out["flying edges"], out["to mm"] = t1 - t0, t2 - t1, t3 - t2, t4 - t3
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args()
    enable_vtk_threads()
    ct, _ = read_series(REPO / "data/ct/thoracic_ct_dicom", **read_options(**schema_defaults()["ingest"]))
    # the thoracic series repeated to 95 slices: the paper's L3 case is 512x512x95
    arr = np.concatenate([sitk.GetArrayFromImage(ct)] * 5)[:95]
    big = sitk.GetImageFromArray(arr)
    big.SetSpacing(ct.GetSpacing())
    mask = sitk.Cast(big > 200, sitk.sitkUInt8)
    marr = np.ascontiguousarray(sitk.GetArrayFromImage(mask))       # the bare call's input

    calls = {
        "vtkFlyingEdges3D (bare, on the mask)": lambda: bare_flying_edges(marr, 0.5),
        # the bare call's work only: no speck/cavity removal (the workflow's masks are one
        # island already), no smoothing; still cropped, closed at the border, in mm, oriented
        "surface.marching_cubes, no smoothing, no speck removal": lambda: len(
            marching_cubes(mask, **RAW, min_component_voxels=0)[1]),
        "surface.marching_cubes, no smoothing": lambda: len(marching_cubes(mask, **RAW)[1]),
        "surface.marching_cubes, default smoothing": lambda: len(marching_cubes(mask, **SMOOTHING)[1]),
    }
    for fn in calls.values():                                         # warm-up (imports, caches)
        fn()
    times = {name: [] for name in calls}
    faces = {}
    load0 = os.getloadavg()
    for _ in range(args.repeat):
        for name, fn in calls.items():
            t0 = time.perf_counter()
            faces[name] = fn()
            times[name].append(time.perf_counter() - t0)
    parts = [stages(mask) for _ in range(args.repeat)]
    load1 = os.getloadavg()
    print(f"# volume {arr.shape[::-1]}, bone mask {int(marr.sum())} voxels; median of {args.repeat}, "
          f"interleaved; {os.cpu_count()} cores, load average {load0[0]:.2f} -> {load1[0]:.2f}")
    bare = statistics.median(times[next(iter(calls))])
    print("method\tseconds\tmin_s\tmax_s\tfaces\tratio_to_bare")
    for name in calls:
        t = statistics.median(times[name])
        print(f"{name}\t{t:.3f}\t{min(times[name]):.3f}\t{max(times[name]):.3f}\t{faces[name]}\t{t / bare:.2f}")
    print("# no-smoothing call by step (median s): " + ", ".join(
        f"{k} {statistics.median(p[k] for p in parts):.3f}" for k in parts[0]))


if __name__ == "__main__":
    main()
