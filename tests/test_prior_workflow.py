"""The shape prior through the workflow: a whole-scan row of an osteoporotic vertebra in water.

The row is derived from the bundled reference scan (its L3 cut out into water, its
cancellous bone lowered by 80 HU, written as a DICOM series), so the segment rule must
see that it is the reference scan and take another level (L4) as its prior: Dice is
measured against the L3 label, which is never registered onto it.
"""
from __future__ import annotations

import pytest
import SimpleITK as sitk

from vertebraflow import io
from vertebraflow.io.dicom import read_series
from vertebraflow.segmentation import dice_against_label

from conftest import INGEST, LUMBAR_DICOM, LUMBAR_LABELS, make_workdir, snakemake, no_subjects
from ct_variants import osteoporotic, water_bath, write_series

L3 = 29


@pytest.fixture(scope="module")
def donor_run(tmp_path_factory):
    wd = make_workdir(tmp_path_factory.mktemp("prior"))
    labels = sitk.ReadImage(str(LUMBAR_LABELS))
    bath = water_bath(osteoporotic(read_series(LUMBAR_DICOM, **INGEST)[0], labels), labels, L3)
    write_series(bath, wd / "donor", sorted(LUMBAR_DICOM.iterdir())[0])
    (wd / "config" / "vertebrae.tsv").write_text("level\tdicom\nL3\tdonor\n")
    no_subjects(wd)
    snakemake(wd, "results/standard/L3/segmentation.json")
    return wd, labels


def _segmented(wd):
    summary = io.read_json(wd / "results/standard/L3/segmentation.json")
    return summary, sitk.ReadImage(str(wd / "results/standard/L3/mask.nii.gz"))


@pytest.mark.slow
def test_whole_scan_row_uses_a_neighbour_prior_and_reaches_the_goal(donor_run):
    wd, labels = donor_run
    summary, mask = _segmented(wd)
    prior = summary["prior"]
    assert summary["mode"] == "whole" and prior["used"] is True
    assert prior["same_scan_as_reference"] is True                 # derived on the reference's grid
    assert (prior["reference_level"], prior["reference_label"]) == ("L4", 28)   # never its own L3
    assert prior["reference_ct"] == "data/ct/lumbar_ct_dicom"
    assert -1.0 < prior["registration_metric"] < -0.1               # Mattes MI of a fit (lower is better)
    assert dice_against_label(mask, labels, L3) >= 0.88
    assert summary["quality_flags"] == [], summary["quality_flags"]
    log = (wd / "results/logs/segment/L3.log").read_text()
    assert "shape prior: L3 from reference level L4 (label 28)" in log


@pytest.mark.slow
def test_turning_the_prior_off_reruns_segment_and_the_hu_alone_are_flagged(donor_run):
    """The measure above can fail: without the prior the same row's body is hollow, and flagged."""
    wd, labels = donor_run
    (wd / "never.yaml").write_text("segmentation:\n  prior:\n    use: never\n")
    dry = snakemake(wd, "results/standard/L3/segmentation.json", "-n", "--configfile", "never.yaml")
    assert "rule segment:" in dry.stdout + dry.stderr and "rule ingest:" not in dry.stdout + dry.stderr
    snakemake(wd, "results/standard/L3/segmentation.json", "--configfile", "never.yaml")
    summary, mask = _segmented(wd)
    assert "prior" not in summary
    assert dice_against_label(mask, labels, L3) < 0.8
    assert any("body not solid" in f for f in summary["quality_flags"]), summary["quality_flags"]
