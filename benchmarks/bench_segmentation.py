"""Standard-model segmentation on the bundled lumbar CT and on variants an unseen scan may look like.

For L1-L5 and each mode (label map, crop box = label box + 8 mm, one vertebra alone in a
water bath) on each variant of the scan (as bundled; osteoporotic: cancellous bone -80 HU
+ 20 HU noise; the same voxels stored as sagittal and as coronal slices), prints Dice
against the reference label on the 1 mm working grid, the fraction of the mask inside a
neighbour's label, the marching-cubes genus, the quality verdict and the seconds of the
segmentation (from the ROI to the isolated mask, one process, warm imports).

    .venv/bin/python benchmarks/bench_segmentation.py [--levels L1 L3] [--out results.tsv]
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

import SimpleITK as sitk  # noqa: E402

from ct_variants import label_box, neighbour_fraction, osteoporotic, water_bath, write_series  # noqa: E402
from vertebraflow.geometry import mesh  # noqa: E402
from vertebraflow.meshing import marching_cubes as surface  # noqa: E402
from vertebraflow.io.dicom import read_series  # noqa: E402
from vertebraflow.segmentation import crop_to_box, crop_to_label, dice_against_label, segment_vertebra  # noqa: E402
from vertebraflow.segmentation.quality import quality_text, surface_flags  # noqa: E402

DICOM = REPO / "data/ct/lumbar_ct_dicom"
LABELS = REPO / "data/ct/lumbar_ct_labels.nii.gz"
LEVELS = {"L1": 31, "L2": 30, "L3": 29, "L4": 28, "L5": 27}


def variants(work):
    """name -> CT image, each written as a DICOM series and read back by the workflow's ingest."""
    ct = read_series(DICOM)[0]
    labels = sitk.ReadImage(str(LABELS))
    template = sorted(DICOM.iterdir())[0]
    out = {"bundled": ct}
    out["osteoporotic"] = read_series(write_series(osteoporotic(ct, labels), work / "ost", template))[0]
    for orientation in ("sagittal", "coronal"):
        out[orientation] = read_series(write_series(ct, work / orientation, template, orientation=orientation))[0]
    return out, labels, template


def run(image, labels, level, mode, work, template):
    label = LEVELS[level]
    if mode == "label":
        roi, kwargs = crop_to_label(image, labels, label, 10.0), {"label_map": labels, "label": label}
    elif mode == "box":
        box = label_box(labels, label, 8.0)
        roi, kwargs = crop_to_box(image, box), {"box_mm": box}
    else:
        folder = write_series(water_bath(image, labels, label), work / f"bath_{level}", template)
        roi, kwargs = read_series(folder)[0], {}
    t0 = time.perf_counter()
    res = segment_vertebra(roi, **kwargs)
    seconds = time.perf_counter() - t0
    topo = mesh.topology(*surface.marching_cubes(res.mask))
    return {"dice": dice_against_label(res.mask, labels, label),
            "neighbour_pct": 100 * neighbour_fraction(res.mask, labels, label),
            "genus": topo["genus"], "quality": quality_text(res.flags + surface_flags(topo, level)),
            "seconds": seconds}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--levels", nargs="+", default=list(LEVELS))
    ap.add_argument("--out", type=Path, help="also write the rows as TSV")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        images, labels, template = variants(work)
        print(f"{'variant':<13}{'mode':<7}{'level':<6}{'Dice':>7}{'neigh %':>9}{'genus':>7}{'s':>7}  quality")
        for name, image in images.items():
            for mode in ("label", "box", "whole"):
                if mode == "whole" and name in ("sagittal", "coronal"):
                    continue  # the bath is written as axial slices; orientation is covered by the other modes
                for level in args.levels:
                    r = run(image, labels, level, mode, work, template)
                    rows.append({"variant": name, "mode": mode, "level": level, **r})
                    print(f"{name:<13}{mode:<7}{level:<6}{r['dice']:7.3f}{r['neighbour_pct']:9.2f}{r['genus']:7d}"
                          f"{r['seconds']:7.2f}  {r['quality']}", flush=True)
    print(f"\nmachine: {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}")
    if args.out:
        import pandas as pd

        pd.DataFrame(rows).to_csv(args.out, sep="\t", index=False, float_format="%.4g")


if __name__ == "__main__":
    main()
