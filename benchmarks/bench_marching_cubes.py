"""Marching cubes: our surface.marching_cubes vs a bare vtkFlyingEdges3D call, side by side.

Issue 5 asks for ours within 1.5x of a bare flying-edges extraction on the same
volume. Ours also smooths (windowed sinc), maps to patient mm and checks orientation,
so both figures are printed: contour only and the whole call. Timings are printed,
never asserted.

    .venv/bin/python benchmarks/bench_marching_cubes.py [--repeat 5]
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import SimpleITK as sitk
from vtkmodules.util.numpy_support import numpy_to_vtk
from vtkmodules.vtkCommonCore import vtkSMPTools
from vtkmodules.vtkCommonDataModel import vtkImageData
from vtkmodules.vtkFiltersCore import vtkFlyingEdges3D

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from vertebraflow.dicom import read_series  # noqa: E402
from vertebraflow.surface import marching_cubes  # noqa: E402


def bare_flying_edges(arr, level):
    img = vtkImageData()
    img.SetDimensions(arr.shape[2], arr.shape[1], arr.shape[0])
    img.GetPointData().SetScalars(numpy_to_vtk(arr.ravel(), deep=True))
    fe = vtkFlyingEdges3D()
    fe.SetInputData(img)
    fe.SetValue(0, level)
    fe.ComputeNormalsOff()
    fe.Update()
    return fe.GetOutput().GetNumberOfCells()


def timed(fn, repeat):
    out, times = None, []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    vtkSMPTools().SetBackend("STDThread")
    ct, _ = read_series(REPO / "data/ct/thoracic_ct_dicom")
    # the thoracic series repeated to 95 slices: the paper's L3 case is 512x512x95
    arr = np.concatenate([sitk.GetArrayFromImage(ct)] * 5)[:95]
    big = sitk.GetImageFromArray(arr)
    big.SetSpacing(ct.GetSpacing())
    mask = sitk.Cast(big > 200, sitk.sitkUInt8)
    marr = sitk.GetArrayFromImage(mask)
    print(f"# volume {arr.shape[::-1]}, bone mask {int(marr.sum())} voxels; median of {args.repeat}")
    t_bare, n_bare = timed(lambda: bare_flying_edges(marr.astype(np.float32), 0.5), args.repeat)
    t_ours_raw, (v, f) = timed(lambda: marching_cubes(mask, smoothing_iterations=0), args.repeat)
    t_ours, (v2, f2) = timed(lambda: marching_cubes(mask), args.repeat)
    print("method\tseconds\tfaces\tratio_to_bare")
    print(f"vtkFlyingEdges3D (bare, on the mask)\t{t_bare:.3f}\t{n_bare}\t1.00")
    print(f"surface.marching_cubes, no smoothing\t{t_ours_raw:.3f}\t{len(f)}\t{t_ours_raw / t_bare:.2f}")
    print(f"surface.marching_cubes, default smoothing\t{t_ours:.3f}\t{len(f2)}\t{t_ours / t_bare:.2f}")


if __name__ == "__main__":
    main()
