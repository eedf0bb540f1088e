"""Multilevel Otsu: our exact dynamic programme vs scikit-image's exhaustive search.

Issue 5 asks for 5 thresholds on the full 12-bit histogram of a 512x512x95 volume in
well under 0.1 s, with the same thresholds as the exhaustive search. The volume is the
bundled 512x512 thoracic CT repeated to 95 slices. Printed: the histogram (one bin per
HU), the DP alone on it, and, at bin counts where scikit-image's exhaustive
``threshold_multiotsu`` is affordable, both methods on the same histogram: their
between-class variances, and whether the thresholds agree once a one-voxel sentinel bin
is put in front (scikit-image 0.26 counts its first bin one bin high, which on a CT with
its air peak in bin 0 gives it slightly suboptimal thresholds; see tests/test_segmentation.py).
Timings are printed, never asserted.

    .venv/bin/python benchmarks/bench_otsu.py [--repeat 5] [--skimage-bins 32 64 128]
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import SimpleITK as sitk

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from vertebraflow.io.dicom import read_series  # noqa: E402
from vertebraflow.stages.ingest import read_options  # noqa: E402
from vertebraflow.workflow.config import schema_defaults  # noqa: E402
from vertebraflow.segmentation.thresholds import integer_histogram, otsu_thresholds_from_histogram  # noqa: E402


def between_class_variance(counts, centers, thresholds):
    """sum_k w_k mu_k^2 over the classes the thresholds cut (the quantity Otsu maximises)."""
    counts, centers = np.asarray(counts, float), np.asarray(centers, float)
    cls = np.searchsorted(np.asarray(thresholds), centers, side="left")  # class i: t[i-1] < v <= t[i]
    w = np.bincount(cls, counts)
    m = np.bincount(cls, counts * centers)
    return float(np.sum(m[w > 0] ** 2 / w[w > 0]))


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
    ap.add_argument("--skimage-bins", type=int, nargs="*", default=[32, 64, 128])
    args = ap.parse_args()
    from skimage.filters import threshold_multiotsu

    ct, _ = read_series(REPO / "data/ct/thoracic_ct_dicom", **read_options(**schema_defaults()["ingest"]))
    arr = np.concatenate([sitk.GetArrayFromImage(ct)] * 5)[:95]
    print(f"# volume {arr.shape[::-1]} {arr.dtype}, {arr.size / 1e6:.1f} M voxels; median of {args.repeat}")
    t_hist, (counts, centers) = timed(lambda: integer_histogram(arr), args.repeat)
    t_dp, thr = timed(lambda: otsu_thresholds_from_histogram(counts, centers, 5), args.repeat)
    print("step\tbins\tseconds\tthresholds_HU")
    print(f"histogram (1 bin per HU)\t{len(counts)}\t{t_hist:.4f}\t")
    print(f"DP, 5 thresholds\t{len(counts)}\t{t_dp:.4f}\t{' '.join(f'{t:.0f}' for t in thr)}")
    print(f"histogram + DP\t{len(counts)}\t{t_hist + t_dp:.4f}\t")
    print("\nbins\tskimage_s\tours_s\tspeed-up\tvariance_ours/skimage\tsame_with_sentinel")
    for bins in args.skimage_bins:
        c, edges = np.histogram(arr, bins=bins)
        mid = 0.5 * (edges[:-1] + edges[1:])
        t_sk, sk = timed(lambda: threshold_multiotsu(hist=(c, mid), classes=6), 1)
        t_ours, ours = timed(lambda: otsu_thresholds_from_histogram(c, mid, 5), args.repeat)
        ratio = between_class_variance(c, mid, ours) / between_class_variance(c, mid, sk)
        cs, ms = np.concatenate([[1], c]), np.concatenate([[mid[0] - (mid[1] - mid[0])], mid])
        same = np.allclose(threshold_multiotsu(hist=(cs, ms), classes=6), otsu_thresholds_from_histogram(cs, ms, 5))
        print(f"{bins}\t{t_sk:.3f}\t{t_ours:.5f}\t{t_sk / t_ours:.0f}x\t{ratio:.9f}\t{same}", flush=True)


if __name__ == "__main__":
    main()
