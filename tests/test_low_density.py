"""Box and whole-scan standard models right on low-density bone, with a shape prior (segmentation.prior).

Variants of the bundled lumbar CT (tests/ct_variants.py), written as DICOM series and read
by the workflow's ingest; Dice against the reference label on the 1 mm working grid.  The
shape prior of a level is another level of the bundled reference (``PRIOR_LEVEL``,
leave-one-level-out): the label Dice is measured against is never registered onto it.
"""
from __future__ import annotations

import pytest
import SimpleITK as sitk

from vertebraflow.geometry import mesh
from vertebraflow.io.dicom import read_series
from vertebraflow.meshing import marching_cubes as surface
from vertebraflow.segmentation import crop_to_box, dice_against_label, segment_vertebra

from conftest import INGEST, LUMBAR_DICOM, LUMBAR_LABEL, MARCHING_CUBES, SEGMENTATION
from ct_variants import (contrast_aorta, label_box, leave_one_out_prior, neighbour_fraction, osteoporotic, severe,
                         water_bath, write_series)

pytestmark = pytest.mark.slow     # CT variants written as DICOM and segmented whole: minutes

LEVELS = list(LUMBAR_LABEL)
TEMPLATE = sorted(LUMBAR_DICOM.iterdir())[0]


def _as_dicom(image, folder, orientation="axial"):
    return read_series(write_series(image, folder, TEMPLATE, orientation=orientation), **INGEST)[0]


@pytest.fixture(scope="module")
def ct_osteoporotic(ct, labels, tmp_path_factory):
    return _as_dicom(osteoporotic(ct, labels), tmp_path_factory.mktemp("osteoporotic"))


def _genus(mask):
    return mesh.topology(*surface.marching_cubes(mask, **MARCHING_CUBES))["genus"]


def _whole(image, labels, level, folder, prior=None, medium="water", orientation="axial"):
    scan = _as_dicom(water_bath(image, labels, LUMBAR_LABEL[level], medium=medium), folder, orientation)
    return segment_vertebra(scan, prior=prior, **SEGMENTATION)


@pytest.mark.parametrize("level", LEVELS)
def test_osteoporotic_vertebra_alone_in_water_with_a_prior(ct, ct_osteoporotic, labels, level, tmp_path):
    """Cancellous bone at ~40 HU (as dark as the soft tissue left on it): the prior keeps the body solid."""
    res = _whole(ct_osteoporotic, labels, level, tmp_path, leave_one_out_prior(ct, labels, level))
    assert res.summary["mode"] == "whole" and "prior" in res.summary
    assert dice_against_label(res.mask, labels, LUMBAR_LABEL[level]) >= WHOLE_OSTEOPOROTIC_MIN[level]
    assert res.summary["body_solidity"] >= 0.85


@pytest.mark.parametrize("level", LEVELS)
def test_osteoporotic_crop_box_with_a_prior(ct, ct_osteoporotic, labels, level):
    """Box = label box + 8 mm on the osteoporotic CT: Dice >= 0.86 (goal 0.83), <= 2 % in a neighbour's label."""
    box = label_box(labels, LUMBAR_LABEL[level], 8.0)
    res = segment_vertebra(crop_to_box(ct_osteoporotic, box), box_mm=box, prior=leave_one_out_prior(ct, labels, level),
                           **SEGMENTATION)
    assert dice_against_label(res.mask, labels, LUMBAR_LABEL[level]) >= 0.86
    assert neighbour_fraction(res.mask, labels, LUMBAR_LABEL[level]) <= 0.02
    assert res.summary["body_solidity"] >= 0.85


def test_without_a_prior_the_osteoporotic_body_is_flagged(ct_osteoporotic, labels, tmp_path):
    """The measure above can fail: the HU alone leave the body hollow, and the flags say so."""
    res = _whole(ct_osteoporotic, labels, "L3", tmp_path)
    assert dice_against_label(res.mask, labels, LUMBAR_LABEL["L3"]) < 0.8
    assert any("body not solid" in f for f in res.flags)


@pytest.mark.parametrize("variant, medium", [("osteoporotic", "fat"), ("severe", "water"), ("bundled", "air")])
def test_low_density_vertebra_in_any_medium_with_a_prior_is_right_and_ok(ct, ct_osteoporotic, labels, variant, medium,
                                                                         tmp_path):
    """Cancellous bone at ~40 HU or 40-70 HU, the specimen in fat, water or air: right, and flagged ok."""
    image = {"osteoporotic": lambda: ct_osteoporotic, "bundled": lambda: ct,
             "severe": lambda: _as_dicom(severe(ct, labels), tmp_path / "severe")}[variant]()
    res = _whole(image, labels, "L3", tmp_path / "bath", leave_one_out_prior(ct, labels, "L3"), medium=medium)
    assert dice_against_label(res.mask, labels, LUMBAR_LABEL["L3"]) >= 0.895
    assert res.flags == [] and _genus(res.mask) in (1, 2)


def test_a_prior_that_does_not_fit_is_flagged(ct, ct_osteoporotic, labels, tmp_path):
    """S1 registered onto osteoporotic L3: solid-looking but wrong; the scan's bone left out says so."""
    from vertebraflow.segmentation.prior import ShapePrior

    res = _whole(ct_osteoporotic, labels, "L3", tmp_path, ShapePrior(ct, labels, 26))
    assert dice_against_label(res.mask, labels, LUMBAR_LABEL["L3"]) < 0.7
    assert any("bone left out" in f for f in res.flags)


def test_contrast_filled_aorta_stays_out(ct, labels, tmp_path):
    """A 250-350 HU aorta touching L3's body: the vessel test keeps it out of the model.

    Measured: 2.1 % of the model lies in the tube, most of it inside the registered
    reference where the tube meets the cortex (0.6 % on the scan without the tube), Dice
    0.897 (0.907 without the aorta; the HU-only box gives 0.808), flags ok.
    """
    scan = _as_dicom(contrast_aorta(ct, labels), tmp_path)
    box = label_box(labels, LUMBAR_LABEL["L3"], 8.0)
    tube = _image_like((sitk.GetArrayFromImage(scan) - sitk.GetArrayFromImage(ct)) != 0, ct)
    res = segment_vertebra(crop_to_box(scan, box), box_mm=box, prior=leave_one_out_prior(ct, labels, "L3"),
                           **SEGMENTATION)
    assert dice_against_label(res.mask, labels, LUMBAR_LABEL["L3"]) >= 0.89
    on_mask = sitk.GetArrayFromImage(sitk.Resample(tube, res.mask, sitk.Transform(), sitk.sitkLinear, 0.0,
                                                   sitk.sitkFloat32)) > 0.5
    m = sitk.GetArrayFromImage(res.mask) != 0
    assert (m & on_mask).sum() <= 0.03 * m.sum()
    assert res.flags == []


@pytest.mark.parametrize("level, medium, floor", [("L5", "water", 0.885), ("L1", "fat", 0.895)])
def test_boundary_cut_follows_what_touches_the_bone(ct, labels, level, medium, floor, tmp_path):
    """L5 alone in water (no neighbours' bone to pull a region-wide cut down) and L1 in fat (a cut between
    fat and soft tissue would coat it with muscle): the cut half way across the surface is right on both.

    Measured 0.892 and 0.904; a region-wide binary Otsu cut gave 0.880 and 0.878.
    """
    res = _whole(ct, labels, level, tmp_path, leave_one_out_prior(ct, labels, level), medium=medium)
    assert dice_against_label(res.mask, labels, LUMBAR_LABEL[level]) >= floor
    assert res.flags == []


def _image_like(arr, reference):
    img = sitk.GetImageFromArray(arr.astype("uint8"))
    img.CopyInformation(reference)
    return img


#: Whole scan, osteoporotic CT in water, prior from another level: the measured floor per level
#: (benchmarks/results/segmentation.tsv), so that a regression fails.
WHOLE_OSTEOPOROTIC_MIN = {"L1": 0.89, "L2": 0.90, "L3": 0.895, "L4": 0.90, "L5": 0.88}
