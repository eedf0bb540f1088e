"""Standard-model segmentation on the bundled lumbar CT and on variants an unseen scan may look like.

For L1-L5, each mode and each variant of the scan, prints Dice against the reference
label on the 1 mm working grid, the fraction of the mask inside a neighbour's label, the
marching-cubes genus, the quality verdict and the seconds of the segmentation (from the
ROI to the isolated mask, one process, warm imports).

- **label** (the reference label map), on the CT as bundled, osteoporotic (cancellous
  bone -80 HU + 20 HU noise), severe (cancellous bone at 40-70 HU + 20 HU noise) and the
  same voxels stored as sagittal and as coronal slices;
- **box** (label box + 8 mm), on those and on the CT with a contrast-filled aorta
  (250-350 HU) touching the bodies;
- **whole** (one vertebra alone: its label + 3 mm cut out into water, air or fat), on the
  CT as bundled, osteoporotic and severe, and a water bath stored as sagittal slices.

Box and whole modes run twice: ``threshold`` (the scan's HU alone) and ``prior`` (a shape
prior: the bundled reference's vertebra registered onto the region).  The prior of a level
is another level's (tests/ct_variants.PRIOR_LEVEL: leave-one-level-out), so its own label,
against which Dice is measured, is never used.  Every variant is written as a DICOM series
and read back by the workflow's ingest.

    nice -n 10 .venv/bin/python benchmarks/bench_segmentation.py [--levels L1 L3] [--methods prior] [--out x.tsv]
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

from ct_variants import (LUMBAR_LABELS as LEVELS, contrast_aorta, label_box, leave_one_out_prior,  # noqa: E402
                         neighbour_fraction, osteoporotic, severe, water_bath, write_series)
from conftest import INGEST, MARCHING_CUBES, SEGMENTATION  # noqa: E402
from vertebraflow.geometry import mesh  # noqa: E402
from vertebraflow.meshing import marching_cubes as surface  # noqa: E402
from vertebraflow.io.dicom import read_series  # noqa: E402
from vertebraflow.segmentation import (SegmentationError, crop_to_box, crop_to_label, dice_against_label,  # noqa: E402
                                       segment_vertebra)
from vertebraflow.segmentation.quality import quality_text, surface_flags  # noqa: E402

DICOM = REPO / "data/ct/lumbar_ct_dicom"
LABELS = REPO / "data/ct/lumbar_ct_labels.nii.gz"
#: mode -> variants it runs on; whole-scan variants are (CT variant, medium, slice orientation).
LABEL_VARIANTS = ("bundled", "osteoporotic", "severe", "sagittal", "coronal")
BOX_VARIANTS = ("bundled", "osteoporotic", "severe", "contrast", "sagittal", "coronal")
WHOLE_VARIANTS = {"bundled": ("bundled", "water", "axial"), "air": ("bundled", "air", "axial"),
                  "fat": ("bundled", "fat", "axial"), "osteoporotic": ("osteoporotic", "water", "axial"),
                  "osteoporotic-fat": ("osteoporotic", "fat", "axial"), "severe": ("severe", "water", "axial"),
                  "sagittal": ("bundled", "water", "sagittal")}


def variants(work, ct, labels, template):
    """name -> CT image, each written as a DICOM series and read back by the workflow's ingest."""
    made = {"bundled": ct, "osteoporotic": osteoporotic(ct, labels), "severe": severe(ct, labels),
            "contrast": contrast_aorta(ct, labels)}
    out = {name: read_series(write_series(image, work / name, template), **INGEST)[0] if name != "bundled" else image
           for name, image in made.items()}
    for orientation in ("sagittal", "coronal"):
        out[orientation] = read_series(write_series(ct, work / orientation, template, orientation=orientation), **INGEST)[0]
    return out


def region_and_inputs(images, labels, level, mode, variant, work, template):
    label = LEVELS[level]
    if mode == "label":
        return crop_to_label(images[variant], labels, label, 10.0), {"label_map": labels, "label": label}
    if mode == "box":
        box = label_box(labels, label, 8.0)
        return crop_to_box(images[variant], box), {"box_mm": box}
    source, medium, orientation = WHOLE_VARIANTS[variant]
    bath = water_bath(images[source], labels, label, medium=medium)
    folder = write_series(bath, work / f"bath_{variant}_{level}", template, orientation=orientation)
    return read_series(folder, **INGEST)[0], {}


def run(roi, kwargs, labels, level):
    label = LEVELS[level]
    t0 = time.perf_counter()
    try:
        res = segment_vertebra(roi, **kwargs, **SEGMENTATION)
    except SegmentationError as exc:  # a refusal is a result too: the row says why
        return {"dice": float("nan"), "neighbour_pct": float("nan"), "genus": -1, "quality": f"error: {exc}",
                "seconds": time.perf_counter() - t0}
    seconds = time.perf_counter() - t0
    topo = mesh.topology(*surface.marching_cubes(res.mask, **MARCHING_CUBES))
    return {"dice": dice_against_label(res.mask, labels, label),
            "neighbour_pct": 100 * neighbour_fraction(res.mask, labels, label),
            "genus": topo["genus"], "quality": quality_text(res.flags + surface_flags(topo, level)),
            "seconds": seconds}


def cases(methods):
    """(mode, variant, method) in the order of the table."""
    for mode, names in (("label", LABEL_VARIANTS), ("box", BOX_VARIANTS), ("whole", WHOLE_VARIANTS)):
        for variant in names:
            for method in (("label",) if mode == "label" else methods):
                yield mode, variant, method


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--levels", nargs="+", default=list(LEVELS))
    ap.add_argument("--modes", nargs="+", default=["label", "box", "whole"])
    ap.add_argument("--methods", nargs="+", default=["threshold", "prior"])
    ap.add_argument("--out", type=Path, help="also write the rows as TSV")
    args = ap.parse_args()
    rows = []
    ct, labels = read_series(DICOM, **INGEST)[0], sitk.ReadImage(str(LABELS))
    template = sorted(DICOM.iterdir())[0]
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        images = variants(work, ct, labels, template)
        print(f"{'variant':<17}{'mode':<6}{'method':<10}{'level':<6}{'Dice':>7}{'neigh %':>9}{'genus':>6}{'s':>7}"
              "  quality")
        for mode, variant, method in cases(args.methods):
            if mode not in args.modes:
                continue
            for level in args.levels:
                roi, kwargs = region_and_inputs(images, labels, level, mode, variant, work, template)
                if method == "prior":
                    kwargs["prior"] = leave_one_out_prior(ct, labels, level)
                r = run(roi, kwargs, labels, level)
                rows.append({"variant": variant, "mode": mode, "method": method, "level": level, **r})
                print(f"{variant:<17}{mode:<6}{method:<10}{level:<6}{r['dice']:7.3f}{r['neighbour_pct']:9.2f}"
                      f"{r['genus']:6d}{r['seconds']:7.2f}  {r['quality']}", flush=True)
    print(f"\nmachine: {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}")
    if args.out:
        import pandas as pd

        pd.DataFrame(rows).to_csv(args.out, sep="\t", index=False, float_format="%.4g")


if __name__ == "__main__":
    main()
