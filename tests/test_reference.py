"""Which reference vertebra is a row's shape prior (segmentation.reference; config segmentation.prior)."""
from __future__ import annotations

import pytest
import SimpleITK as sitk

from vertebraflow.segmentation import SegmentationError, crop_to_box
from vertebraflow.segmentation.reference import choose_level, complete_levels, reference_labels, same_scan

from conftest import DATA, LUMBAR_LABELS, schema_default

LUMBAR_NAMES = DATA / "ct" / "lumbar_ct_labels.tsv"
MAX_APART = schema_default("segmentation", "prior", "max_levels_apart")   # 1
FIVE = {"L1": 31, "L2": 30, "L3": 29, "L4": 28, "L5": 27}


@pytest.mark.parametrize("level, exclude, expected", [
    ("L3", None, "L3"),              # the same level of another scan
    ("l3", None, "L3"),              # names as level_order reads them
    ("L3", "L3", "L4"),              # the reference scan itself: a neighbour, ties to the caudal one
    ("L1", "L1", "L2"),
    ("L5", "L5", "L4"),
    ("T12", None, "L1"),             # not in the reference: the nearest level
    ("T12", "T12", "L1"),
    ("T10", None, None),             # two levels away: no lumbar shape for it
    ("C3", None, None),
    ("donor7", None, None),          # not an anatomical name
])
def test_choose_level(level, exclude, expected):
    assert choose_level(level, FIVE, exclude=exclude, max_apart=MAX_APART) == expected


def test_choose_level_distance_is_a_setting():
    assert choose_level("T10", FIVE, max_apart=3) == "L1"
    assert choose_level("L3", FIVE, exclude="L3", max_apart=0) is None
    assert choose_level("L3", {}, max_apart=24) is None


def test_bundled_reference_levels_and_the_ones_cut_by_its_scan():
    named = reference_labels(LUMBAR_NAMES)
    assert named == {"S1": 26, **FIVE, "T12": 32, "T11": 33}
    # T11 and T12 reach the scan's top slice: cut vertebrae are no shape
    assert complete_levels(sitk.ReadImage(str(LUMBAR_LABELS)), named) == {"S1": 26, **FIVE}


def test_labels_table_errors_name_the_file(tmp_path):
    bad = tmp_path / "labels.tsv"
    bad.write_text("value\tstructure\n1\tL1\n")
    with pytest.raises(SegmentationError, match=r"labels.tsv has columns \['value', 'structure'\]"):
        reference_labels(bad)
    bad.write_text("label\tname\n1\tliver\n")
    with pytest.raises(SegmentationError, match="names no vertebra level"):
        reference_labels(bad)


def test_same_scan_is_the_reference_lattice():
    ref = sitk.Image([40, 30, 20], sitk.sitkInt16)
    ref.SetSpacing((0.8, 0.8, 3.0))
    ref.SetOrigin((-100.0, -50.0, 10.0))
    assert same_scan(ref, ref)
    assert same_scan(crop_to_box(ref, [-90, -70, -40, -30, 20, 40]), ref)       # a crop of it
    other = sitk.Image(ref)
    other.SetOrigin((-100.3, -50.0, 10.0))                                     # off the lattice
    assert not same_scan(other, ref)
    other.SetOrigin((-100.0 + 0.8 * 40, -50.0, 10.0))                          # on it, not overlapping
    assert not same_scan(other, ref)
    other = sitk.Image(ref)
    other.SetSpacing((0.8, 0.8, 2.0))
    assert not same_scan(other, ref)


@pytest.mark.parametrize("use", ["auto", "always"])
def test_a_row_without_a_reference_level(tmp_path, use):
    """auto: the HU alone and the reason recorded; always: the row's job fails naming the setting."""
    from vertebraflow.stages.segment import _shape_prior

    volume = tmp_path / "volume.nii.gz"
    sitk.WriteImage(sitk.Image([8, 8, 8], sitk.sitkInt16), str(volume))
    prior = {"use": use, "ct": str(LUMBAR_LABELS.parent / "lumbar_ct_dicom"), "label_map": str(LUMBAR_LABELS),
             "labels": str(LUMBAR_NAMES), "max_levels_apart": 1}
    if use == "always":
        with pytest.raises(SegmentationError, match=r"donor7: segmentation.prior.use is 'always' but no reference "
                                                    r"level within 1 of 'donor7'"):
            _shape_prior("donor7", volume, prior, schema_default("ingest"))
    else:
        shape, info = _shape_prior("donor7", volume, prior, schema_default("ingest"))
        assert shape is None and "no reference level within 1 of 'donor7'" in info["reason"]
        assert info["same_scan_as_reference"] is False
