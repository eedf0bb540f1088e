"""Tests for vertebraflow.segmentation (thresholds, region, overlap, morphology) against independent references.

References used: an exhaustive search over all threshold combinations (written
here, float64), a plain O(k n^2) dynamic programme (written here),
scikit-image's threshold_otsu / threshold_multiotsu, SimpleITK's own geometry
(TransformIndexToPhysicalPoint), exact interpolation of a linear ramp, and the
TotalSegmentator label map shipped with the example CT.
"""
from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
import SimpleITK as sitk
from skimage.filters import threshold_multiotsu, threshold_otsu

from vertebraflow import segmentation as S
from vertebraflow.segmentation import morphology, region

from conftest import SEGMENTATION, THRESHOLDS

DATA = Path(__file__).resolve().parents[1] / "data" / "ct"
L3 = 29


def _read_series(folder):
    reader = sitk.ImageSeriesReader()
    reader.SetFileNames(reader.GetGDCMSeriesFileNames(str(folder)))
    return reader.Execute()


@pytest.fixture(scope="module")
def lumbar():
    return _read_series(DATA / "lumbar_ct_dicom"), sitk.ReadImage(str(DATA / "lumbar_ct_labels.nii.gz"))


@pytest.fixture(scope="module")
def l3_values(lumbar):
    ct, lab = lumbar
    roi = S.crop_to_label(ct, lab, L3, 10.0)
    return sitk.GetArrayFromImage(roi).ravel()


# ------------------------------------------------------------------ references


def _exhaustive(counts, centers, k):
    """Best between-class variance over every choice of k cut positions (float64)."""
    w = np.asarray(counts, float)
    v = np.asarray(centers, float)
    n = len(w)
    P = np.concatenate([[0.0], np.cumsum(w)])
    M = np.concatenate([[0.0], np.cumsum(w * v)])
    cuts = np.array(list(itertools.combinations(range(1, n), k)))  # prefix lengths
    b = np.column_stack([np.zeros(len(cuts), int), cuts, np.full(len(cuts), n)])
    W = P[b[:, 1:]] - P[b[:, :-1]]
    Sm = M[b[:, 1:]] - M[b[:, :-1]]
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(W > 0, Sm**2 / np.where(W > 0, W, 1), 0.0)
    ok = np.all(W > 0, axis=1)
    score = np.where(ok, terms.sum(axis=1), -np.inf)
    best = cuts[int(np.argmax(score))]
    return v[best - 1], score.max()


def _between_class(counts, centers, t):
    """Between-class variance sum_c W_c mu_c^2 (up to a constant) of thresholds t."""
    w = np.asarray(counts, float)
    v = np.asarray(centers, float)
    cls = np.searchsorted(np.asarray(t, float), v, side="left")  # class i: t[i-1] < v <= t[i]
    total = 0.0
    for c in range(len(t) + 1):
        sel = cls == c
        if w[sel].sum() > 0:
            total += (w[sel] @ v[sel]) ** 2 / w[sel].sum()
    return total


def _dp_quadratic(counts, centers, k):
    """Plain O(k n^2) multilevel Otsu DP over the non-empty bins."""
    keep = np.asarray(counts) > 0
    w = np.asarray(counts, float)[keep]
    v = np.asarray(centers, float)[keep]
    n = len(w)
    P = np.concatenate([[0.0], np.cumsum(w)])
    M = np.concatenate([[0.0], np.cumsum(w * (v - (w @ v) / w.sum()))])
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    with np.errstate(divide="ignore", invalid="ignore"):
        C = np.where(i < j, (M[j] - M[i]) ** 2 / (P[j] - P[i]), -np.inf)
    F = C[0].copy()
    back = []
    for _ in range(k):
        T = F[:, None] + C
        a = np.argmax(T, axis=0)
        F = T[a, np.arange(n + 1)]
        back.append(a)
    b = [n]
    for a in reversed(back):
        b.append(a[b[-1]])
    return v[np.array(b[::-1][:-1]) - 1]


def _synthetic_multimodal(seed=0):
    rng = np.random.default_rng(seed)
    parts = [rng.normal(-100, 25, 40000), rng.normal(40, 15, 60000), rng.normal(180, 40, 15000),
             rng.normal(450, 80, 6000), rng.normal(900, 120, 1500)]
    return np.concatenate(parts)


# ---------------------------------------------------------------------- Otsu


def _values(source, l3_values, lumbar, seed):
    if source == "l3_roi":
        return l3_values
    if source == "whole_ct":  # a third of the voxels in the lowest (air) bin
        return sitk.GetArrayFromImage(lumbar[0]).ravel()
    return _synthetic_multimodal(seed)


@pytest.mark.parametrize("source", ["l3_roi", "whole_ct", "synthetic"])
@pytest.mark.parametrize("nbins", [24, 40])
def test_dp_otsu_equals_exhaustive_search(source, nbins, l3_values, lumbar):
    values = _values(source, l3_values, lumbar, 0)
    counts, edges = np.histogram(values, bins=nbins)
    centers = 0.5 * (edges[:-1] + edges[1:])
    for k in range(1, 6):
        expected, best = _exhaustive(counts, centers, k)
        got = S.multilevel_otsu_thresholds(values, k, bins=nbins)
        np.testing.assert_array_equal(got, expected, err_msg=f"k={k}")
        assert _between_class(counts, centers, got) == pytest.approx(best, rel=1e-12)


@pytest.mark.parametrize("source", ["l3_roi", "whole_ct", "synthetic"])
@pytest.mark.parametrize("nbins", [32, 64])
def test_dp_otsu_equals_skimage_multiotsu(source, nbins, l3_values, lumbar):
    # scikit-image 0.26 gives its first bin a first moment of prob[0] instead of
    # 0 (``first_moment[0] = prob[0]`` in _multiotsu.pyx), i.e. it counts the lowest
    # bin one bin higher.  Harmless when that bin is nearly empty (ROI, synthetic),
    # but on the whole CT (air peak in bin 0) its thresholds are measurably
    # suboptimal (the exhaustive test above is the judge).  A leading sentinel bin
    # of one voxel makes the slip negligible, so both must then agree exactly.
    values = _values(source, l3_values, lumbar, 1)
    counts, edges = np.histogram(values, bins=nbins)
    centers = 0.5 * (edges[:-1] + edges[1:])
    counts = np.concatenate([[1], counts]).astype(float)
    centers = np.concatenate([[centers[0] - (centers[1] - centers[0])], centers])
    for k in range(1, 6 if nbins <= 32 else 4):
        expected = threshold_multiotsu(hist=(counts, centers), classes=k + 1)
        got = S.otsu_thresholds_from_histogram(counts, centers, k)
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9, err_msg=f"k={k}")


def test_binary_otsu_equals_skimage_threshold_otsu_on_full_integer_histogram(lumbar, l3_values):
    ct, _ = lumbar
    for values in (l3_values, sitk.GetArrayFromImage(ct).ravel()):
        lo = int(values.min())
        counts = np.bincount(values.astype(np.int64) - lo)
        centers = np.arange(lo, lo + len(counts))
        assert len(counts) > 1000  # one bin per HU: the full histogram
        expected = threshold_otsu(hist=(counts, centers))
        got = S.multilevel_otsu_thresholds(values, 1)
        assert got.shape == (1,)
        assert got[0] == expected


def test_fast_dp_equals_quadratic_dp_on_full_integer_histogram(l3_values):
    lo = int(l3_values.min())
    counts = np.bincount(l3_values.astype(np.int64) - lo)
    centers = np.arange(lo, lo + len(counts), dtype=float)
    for k in (2, 5):
        np.testing.assert_array_equal(S.multilevel_otsu_thresholds(l3_values, k), _dp_quadratic(counts, centers, k))


def test_otsu_on_float_values_uses_one_hu_bins():
    values = _synthetic_multimodal(2)
    got = S.multilevel_otsu_thresholds(values, 3)
    np.testing.assert_array_equal(got, S.multilevel_otsu_thresholds(np.rint(values).astype(int), 3))
    assert np.all(got == np.round(got))


def test_otsu_too_few_values_raises():
    with pytest.raises(S.SegmentationError, match="distinct"):
        S.multilevel_otsu_thresholds(np.array([0, 0, 100, 100]), 2)
    with pytest.raises(S.SegmentationError):
        S.multilevel_otsu_thresholds(np.array([], dtype=int), 1)


# ------------------------------------------------------------------ geometry


def _oblique_image(size=(30, 26, 12), spacing=(0.8, 0.9, 2.5)):
    img = sitk.Image(list(size), sitk.sitkFloat32)
    img.SetSpacing(spacing)
    img.SetOrigin((-20.0, 35.5, 110.0))
    rot = sitk.VersorTransform((0.2, 0.1, 1.0), 0.4).GetMatrix()
    img.SetDirection(rot)
    # value = linear function of the physical point, so interpolation is exact
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in size], indexing="ij"), -1).reshape(-1, 3)
    pts = np.array(img.GetOrigin()) + (np.array(rot).reshape(3, 3) @ (idx * np.array(spacing)).T).T
    vals = pts @ np.array([1.5, -2.0, 0.7]) + 3.0
    arr = np.zeros(size[::-1], np.float32)
    arr[idx[:, 2], idx[:, 1], idx[:, 0]] = vals
    out = sitk.GetImageFromArray(arr)
    out.CopyInformation(img)
    return out


def test_crop_to_box_keeps_physical_positions(lumbar):
    ct, _ = lumbar
    box = (-40.0, 25.0, -200.0, -150.0, 200.0, 260.0)
    roi = S.crop_to_box(ct, box)
    full, crop = sitk.GetArrayViewFromImage(ct), sitk.GetArrayViewFromImage(roi)
    offset = np.array(ct.TransformPhysicalPointToIndex(roi.GetOrigin()))
    for ijk in [(0, 0, 0), (3, 7, 5), tuple(int(s) - 1 for s in roi.GetSize())]:
        p = roi.TransformIndexToPhysicalPoint(ijk)
        q = ct.TransformIndexToPhysicalPoint([int(v) for v in np.add(ijk, offset)])
        np.testing.assert_allclose(p, q, atol=1e-6)
        assert crop[ijk[::-1]] == full[tuple(np.add(ijk, offset))[::-1]]
    # every kept voxel centre is inside the box, and the next one outside is not
    lo = np.array(roi.TransformIndexToPhysicalPoint((0, 0, 0)))
    hi = np.array(roi.TransformIndexToPhysicalPoint([int(s) - 1 for s in roi.GetSize()]))
    assert np.all(lo >= np.array(box[0::2]) - 1e-6) and np.all(hi <= np.array(box[1::2]) + 1e-6)
    assert np.all(lo - 3.0 < np.array(box[0::2])) and np.all(hi + 3.0 > np.array(box[1::2]))
    assert roi.GetSpacing() == ct.GetSpacing() and roi.GetDirection() == ct.GetDirection()


def test_crop_on_oblique_image_keeps_physical_positions():
    img = _oblique_image()
    ext = region.physical_extent(img)
    centre = 0.5 * (ext[0::2] + ext[1::2])
    box = np.ravel(np.column_stack([centre - 6.0, centre + 6.0]))
    roi = S.crop_to_box(img, box)
    arr, full = sitk.GetArrayViewFromImage(roi), sitk.GetArrayViewFromImage(img)
    for ijk in [(0, 0, 0), tuple(int(s) - 1 for s in roi.GetSize())]:
        p = roi.TransformIndexToPhysicalPoint(ijk)
        src = img.TransformPhysicalPointToIndex(p)
        np.testing.assert_allclose(img.TransformIndexToPhysicalPoint(src), p, atol=1e-6)
        assert arr[ijk[::-1]] == full[src[::-1]]


def test_crop_to_label_contains_label_with_margin(lumbar):
    ct, lab = lumbar
    roi = S.crop_to_label(ct, lab, L3, 10.0)
    zyx = np.argwhere(sitk.GetArrayViewFromImage(lab) == L3)
    ends = [zyx.min(axis=0), zyx.max(axis=0)]  # identity direction: index box = physical box
    pts = np.array([lab.TransformIndexToPhysicalPoint([int(v) for v in p[::-1]]) for p in ends])
    lo = np.array(roi.TransformIndexToPhysicalPoint((0, 0, 0)))
    hi = np.array(roi.TransformIndexToPhysicalPoint([int(s) - 1 for s in roi.GetSize()]))
    assert np.all(pts.min(axis=0) - lo >= 10.0 - 3.0) and np.all(hi - pts.max(axis=0) >= 10.0 - 3.0)
    assert np.all(pts.min(axis=0) - lo <= 10.0) and np.all(hi - pts.max(axis=0) <= 10.0)


def test_crop_errors(lumbar):
    ct, lab = lumbar
    with pytest.raises(S.SegmentationError, match="absent"):
        S.crop_to_label(ct, lab, 99, 10.0)
    with pytest.raises(S.SegmentationError, match="does not overlap"):
        S.crop_to_box(ct, (500, 600, 0, 10, 0, 10))


@pytest.mark.parametrize("spacing", [0.5, 1.0, 3.7])
def test_resample_keeps_origin_direction_extent(spacing):
    img = _oblique_image()
    out = S.resample(img, spacing)
    assert out.GetOrigin() == img.GetOrigin()
    assert out.GetDirection() == img.GetDirection()
    assert out.GetSpacing() == (spacing,) * 3
    span_in = (np.array(img.GetSize()) - 1) * np.array(img.GetSpacing())
    span_out = (np.array(out.GetSize()) - 1) * spacing
    assert np.all(span_out <= span_in + 1e-6) and np.all(span_out > span_in - spacing)
    # values: the linear ramp must be reproduced exactly at the new voxel centres
    arr = sitk.GetArrayViewFromImage(out)
    for ijk in [(0, 0, 0), (2, 5, 1), tuple(int(s) - 1 for s in out.GetSize())]:
        p = np.array(out.TransformIndexToPhysicalPoint(ijk))
        assert arr[ijk[::-1]] == pytest.approx(p @ np.array([1.5, -2.0, 0.7]) + 3.0, abs=1e-3)
    assert S.resample(img, None) is img


def test_resample_nearest_keeps_labels(lumbar):
    _, lab = lumbar
    out = S.resample(lab, 1.5, interpolator="nearest")
    assert out.GetPixelID() == lab.GetPixelID()
    assert set(np.unique(sitk.GetArrayViewFromImage(out))) == set(np.unique(sitk.GetArrayViewFromImage(lab)))


# ------------------------------------------------------ thresholds and masks


def test_threshold_masks_on_l3_region(lumbar):
    ct, lab = lumbar
    roi = S.crop_to_label(ct, lab, L3, 10.0)
    res = S.threshold_masks(roi, n_levels=5, bone_classes=3)
    t = res["multilevel_thresholds"]
    assert len(t) == 5 and np.all(np.diff(t) > 0)
    assert 120 <= res["binary_threshold"] <= 200  # soft tissue | bone
    assert res["multilevel_threshold"] == t[2]
    arr = sitk.GetArrayViewFromImage(roi)
    np.testing.assert_array_equal(sitk.GetArrayViewFromImage(res["binary_mask"]), arr > res["binary_threshold"])
    np.testing.assert_array_equal(sitk.GetArrayViewFromImage(res["multilevel_mask"]), arr > t[2])
    assert res["binary_mask"].GetOrigin() == roi.GetOrigin()


def test_air_only_region_raises(lumbar):
    ct, _ = lumbar
    air = S.crop_to_box(ct, (-185, -150, -311, -280, 95, 140))  # outside the patient
    with pytest.raises(S.SegmentationError, match="threshold found no bone"):
        S.threshold_masks(air, **THRESHOLDS)
    with pytest.raises(S.SegmentationError, match="threshold found no bone"):
        S.threshold_masks(air, **THRESHOLDS, air_hu=None)


def test_region_without_bone_raises_naming_it(lumbar):
    ct, lab = lumbar
    air = S.crop_to_box(ct, (-185, -150, -311, -280, 95, 140))  # outside the patient
    for kwargs in ({}, {"box_mm": (-185, -150, -311, -280, 95, 140)}):
        with pytest.raises(S.SegmentationError, match=r"threshold found no bone in region x -18\d"):
            S.segment_vertebra(air, **kwargs, **SEGMENTATION)


@pytest.mark.parametrize("spacing", [None, 1.0])
def test_l3_isolated_mask_matches_reference_label(lumbar, spacing):
    ct, lab = lumbar
    roi = S.crop_to_label(ct, lab, L3, 10.0)
    res = S.segment_vertebra(roi, label_map=lab, label=L3, **{**SEGMENTATION, "spacing_mm": spacing})
    mask = res.mask
    other = S.label_on_grid(lab, mask)
    other = (other != 0) & (other != L3)
    assert res.summary["mode"] == "label" and res.flags == []
    assert S.dice_against_label(mask, lab, L3) >= 0.88
    assert not np.any(sitk.GetArrayViewFromImage(mask).astype(bool) & other)  # no neighbour bone
    # the mask comes from the thresholds, not from the label: it is not the label
    assert S.dice_against_label(mask, lab, L3) < 0.99
    # and the label's interior matters: the raw threshold masks alone are far from the label
    assert S.dice_against_label(res.binary, lab, L3) < 0.7
    cmp = S.compare_masks(res.binary, res.multilevel)
    assert 0.9 < cmp["dice"] <= 1.0
    assert cmp["areas"]["area_px_binary"].sum() == cmp["voxels_binary"]


@pytest.mark.slow
def test_isolate_thoracic_cuts_ribs():
    ct = _read_series(DATA / "thoracic_ct_dicom")
    box = (-95.0, 95.0, -165.0, -40.0, -801.5, -775.5)  # wide: ribs inside on both sides
    res = S.segment_vertebra(S.crop_to_box(ct, box), box_mm=box, **SEGMENTATION)
    img = res.mask
    x = sitk.GetArrayViewFromImage(img) > 0
    raw = sitk.GetArrayViewFromImage(res.binary) > 0
    xs = img.GetOrigin()[0] + np.arange(x.shape[2]) * img.GetSpacing()[0]
    # the vertebra's midline is at x ~ -5 mm; its transverse processes end ~30 mm
    # from it.  Rib shafts lie beyond 40 mm (separate in the threshold mask), rib
    # necks joined to the transverse processes at 30-45 mm (these need the cut:
    # without it ~190 voxels remain beyond 35 mm).
    raw_far = raw[:, :, np.abs(xs + 5.0) > 40.0].sum()
    assert raw_far > 2000
    assert x[:, :, np.abs(xs + 5.0) > 40.0].sum() == 0
    assert x[:, :, np.abs(xs + 5.0) > 35.0].sum() < 100
    ys = img.GetOrigin()[1] + np.arange(x.shape[1]) * img.GetSpacing()[1]
    assert ys[np.any(x, axis=(0, 2))].max() > -56.0  # spinous process kept
    assert 40_000 < x.sum() < 80_000  # a solid vertebra (~60 ml at 1 mm^3)


# -------------------------------------------------------------------- overlap


def test_dice_known_values():
    a = np.zeros((4, 5, 6), bool)
    b = np.zeros_like(a)
    a[:2] = True  # 60 voxels
    b[1:4] = True  # 90 voxels, overlap 30
    assert S.dice(a, b) == pytest.approx(2 * 30 / 150)
    assert S.dice(a, a) == 1.0
    assert S.dice(a, ~a) == 0.0
    with pytest.raises(S.SegmentationError):
        S.dice(a, b[:3])


def test_area_per_slice_mm2_is_pixels_times_spacing():
    arr = np.zeros((5, 8, 9), np.uint8)
    arr[1, 2:5, 3:7] = 1  # 12 px
    arr[3, :, :] = 1  # 72 px
    img = sitk.GetImageFromArray(arr)
    img.SetSpacing((0.7, 0.9, 2.5))
    img.SetOrigin((1.0, 2.0, -30.0))
    df = S.area_per_slice(img)
    assert list(df.columns) == ["slice_index", "z_mm", "area_px", "area_mm2"]
    assert df["area_px"].tolist() == [0, 12, 0, 72, 0]
    np.testing.assert_allclose(df["area_mm2"], df["area_px"] * 0.7 * 0.9)
    np.testing.assert_allclose(df["z_mm"], -30.0 + 2.5 * np.arange(5))


def test_dice_against_label_resamples_label_onto_mask_grid(lumbar):
    _, lab = lumbar
    roi_lab = S.crop_to_label(lab, lab, L3, 6.0)
    target = sitk.Cast(roi_lab == L3, sitk.sitkUInt8)
    assert S.dice_against_label(target, lab, L3) == 1.0  # same grid, the label itself
    fine = S.resample(target, 1.0, interpolator="nearest")
    assert S.dice_against_label(fine, lab, L3) == pytest.approx(1.0, abs=1e-9)
    shifted = sitk.GetArrayFromImage(target)
    shifted = np.roll(shifted, 1, axis=0)
    moved = sitk.GetImageFromArray(shifted)
    moved.CopyInformation(target)
    assert S.dice_against_label(moved, lab, L3) < 0.95


def test_distance_map_morphology_matches_scipy_reference():
    from scipy import ndimage as ndi

    rng = np.random.default_rng(3)
    x = ndi.binary_opening(rng.random((24, 30, 28)) > 0.55)
    for spacing in [(2.0, 0.8, 0.9), (1.0, 1.0, 1.0)]:
        for r in (1.0, 2.0, 4.0):
            dil = ndi.distance_transform_edt(~x, sampling=spacing) <= r + 1e-9
            ero = ndi.distance_transform_edt(np.pad(x, 1), sampling=spacing)[1:-1, 1:-1, 1:-1] > r + 1e-9
            np.testing.assert_array_equal(morphology.dilate(x, r, spacing), dil)
            np.testing.assert_array_equal(morphology.erode(x, r, spacing), ero)
