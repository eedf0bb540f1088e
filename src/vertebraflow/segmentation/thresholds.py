"""Otsu thresholds (binary and the paper's multilevel) on the CT values of a region.

Exact multilevel Otsu by dynamic programming on the full integer-HU histogram
(one bin per HU: the data's own resolution), and the bone masks the paper compares.
"""
from __future__ import annotations

import numpy as np
import SimpleITK as sitk

from . import morphology
from .errors import SegmentationError
from .region import mask_image, region_text

#: HU below which voxels are air (lung base, bowel gas, outside the body) and are left out of
#: every histogram, so that a region next to the lung gets the same soft-tissue/bone split.
AIR_HU = -200.0
#: A binary Otsu threshold below this means the region holds no bone (air or soft tissue only).
MIN_BONE_HU = 100.0
#: Voxels per chunk of :func:`integer_histogram` (256k: stays in cache, see docs/tuning.md).
HISTOGRAM_CHUNK = 1 << 18


def otsu_thresholds_from_histogram(counts, centers, n_thresholds):
    """Exact multilevel Otsu thresholds of a histogram.

    Maximises the between-class variance over all cuts of the sorted bins into
    ``n_thresholds + 1`` contiguous non-empty classes (the exhaustive search's optimum),
    by dynamic programming, so a full 12-bit CT histogram takes milliseconds.

    Parameters
    ----------
    counts : (n,) array_like
        Bin counts (any non-negative weights).
    centers : (n,) array_like
        Increasing bin values (HU); need not be equally spaced.
    n_thresholds : int
        Number of thresholds k (k + 1 classes); 1 is the classic binary Otsu.

    Returns
    -------
    ndarray of float, shape (k,)
        Thresholds in the units of ``centers``.  Class ``i`` holds the values
        ``t[i-1] < v <= t[i]`` (the scikit-image convention); each threshold is the
        value of the last non-empty bin of its lower class.

    Notes
    -----
    With prefix sums ``W`` (counts) and ``S`` (counts x centred value) the criterion
    ``sum_c S_c**2 / W_c`` is additive over classes, so ``F_m(j) = max_i F_{m-1}(i) + C(i, j)``
    is exact. The class cost is Monge (Luessi et al., IEEE TIP 2009), so the optimal
    split is monotone in ``j``: divide and conquer per layer, breadth-first (one numpy
    pass per level), O(k n log n). Empty bins are dropped first (they only create ties).
    """
    k = int(n_thresholds)
    if k < 1:
        raise SegmentationError(f"n_thresholds must be >= 1, got {n_thresholds}")
    counts = np.asarray(counts, dtype=np.float64).ravel()
    centers = np.asarray(centers, dtype=np.float64).ravel()
    if counts.shape != centers.shape:
        raise SegmentationError(f"counts {counts.shape} and centers {centers.shape} differ in shape")
    if np.any(counts < 0) or not np.all(np.isfinite(counts)):
        raise SegmentationError("histogram counts must be finite and non-negative")
    if np.any(np.diff(centers) <= 0):
        raise SegmentationError("histogram bin centers must be strictly increasing")
    keep = counts > 0
    w, v = counts[keep], centers[keep]
    n = len(w)
    if n < k + 1:
        raise SegmentationError(
            f"cannot split {n} distinct value(s) into {k + 1} classes for {k} Otsu threshold(s)"
        )
    if n == k + 1:
        return v[:-1].copy()
    # Centre the values: same optimum, far better conditioned sums.
    mu = float(w @ v) / float(w.sum())
    P = np.concatenate([[0.0], np.cumsum(w)])
    S = np.concatenate([[0.0], np.cumsum(w * (v - mu))])

    F = np.full(n + 1, -np.inf)
    F[1:] = S[1:] ** 2 / P[1:]  # one class made of the first j bins
    choices = []
    for m in range(2, k + 2):
        j_first = n if m == k + 1 else m  # last layer only needs the full histogram
        F, opt = _dc_layer(F, P, S, j_first, n, m - 1)
        choices.append(opt)
    # Walk back: boundaries b (prefix lengths) of the classes.
    bounds = [n]
    for opt in reversed(choices):
        bounds.append(int(opt[bounds[-1]]))
    bounds = np.array(bounds[::-1][:-1])
    return v[bounds - 1]


def _dc_layer(F, P, S, j_lo, j_hi, i_min):
    """One DP layer ``G(j) = max_{i_min <= i < j} F(i) + C(i, j)`` by divide and conquer.

    Breadth-first: all pending intervals of ``j`` are bisected together, so the
    Python loop runs ~log2(n) times and each pass is a flat vectorised evaluation.
    """
    n1 = len(F)
    G = np.full(n1, -np.inf)
    opt = np.zeros(n1, dtype=np.int64)
    jl = np.array([j_lo]); jh = np.array([j_hi])
    ol = np.array([i_min]); oh = np.array([j_hi - 1])
    while len(jl):
        jm = (jl + jh) // 2
        hi = np.minimum(oh, jm - 1)
        cnt = hi - ol + 1
        starts = np.cumsum(cnt) - cnt
        seg = np.repeat(np.arange(len(jm)), cnt)
        ii = np.arange(int(cnt.sum())) - starts[seg] + ol[seg]
        jj = jm[seg]
        val = F[ii] + (S[jj] - S[ii]) ** 2 / (P[jj] - P[ii])
        best_val = np.maximum.reduceat(val, starts)
        # first (smallest i) maximiser in each segment, like an exhaustive scan
        hits = np.flatnonzero(val == best_val[seg])
        best = ii[hits[np.searchsorted(hits, starts)]]
        G[jm] = best_val
        opt[jm] = best
        left = jm - 1 >= jl
        right = jm + 1 <= jh
        jl, jh, ol, oh = (
            np.concatenate([jl[left], jm[right] + 1]),
            np.concatenate([jm[left] - 1, jh[right]]),
            np.concatenate([ol[left], best[right]]),
            np.concatenate([best[left], oh[right]]),
        )
    return G, opt


def integer_histogram(values, chunk=HISTOGRAM_CHUNK):
    """Counts and HU values with one bin per integer between min and max.

    Counted in chunks: ``np.bincount`` needs an intp copy of its input, and a
    whole-volume 8-byte temporary costs more in page faults than the counting itself.
    """
    a = np.asarray(values).ravel()
    if a.size == 0:
        raise SegmentationError("no values to threshold (empty region)")
    integral = np.issubdtype(a.dtype, np.integer) or a.dtype == bool
    if not integral and not np.all(np.isfinite(a)):
        raise SegmentationError("values contain NaN or infinity")
    lo, hi = int(np.rint(a.min())), int(np.rint(a.max()))
    counts = np.zeros(hi - lo + 1, dtype=np.int64)
    for start in range(0, a.size, chunk):
        part = a[start:start + chunk]
        # non-integer HU (e.g. after linear resampling) are rounded to 1 HU bins
        part = part.astype(np.intp) if integral else np.rint(part).astype(np.intp)
        part -= lo
        counts += np.bincount(part, minlength=len(counts))
    return counts, np.arange(lo, hi + 1, dtype=np.float64)


def multilevel_otsu_thresholds(values, n_thresholds, bins=None):
    """Exact multilevel Otsu thresholds of a set of CT values.

    One bin per HU by default: the data's own resolution (coarser bins move thresholds).

    Parameters
    ----------
    values : array_like or SimpleITK.Image
        Voxel values (HU).  Non-integer values are rounded to the nearest HU when
        ``bins`` is None.
    n_thresholds : int
        Number of thresholds (1 = binary Otsu, 5 = the paper's multilevel Otsu).
    bins : int, optional
        None (default): one bin per integer value from min to max (~4096 bins for
        12-bit CT).  An int: ``np.histogram(values, bins)`` equal-width bins,
        thresholds reported as bin centres (as scikit-image does).

    Returns
    -------
    ndarray of float, shape (n_thresholds,)
        Increasing thresholds; class i is ``t[i-1] < v <= t[i]``.

    Raises
    ------
    SegmentationError
        If there are fewer distinct (binned) values than classes.
    """
    if isinstance(values, sitk.Image):
        values = sitk.GetArrayViewFromImage(values)
    if bins is None:
        counts, centers = integer_histogram(values)
    else:
        a = np.asarray(values, dtype=np.float64).ravel()
        if a.size == 0:
            raise SegmentationError("no values to threshold (empty region)")
        counts, edges = np.histogram(a, bins=int(bins))
        centers = 0.5 * (edges[:-1] + edges[1:])
    return otsu_thresholds_from_histogram(counts, centers, n_thresholds)


def threshold_masks(roi_image, *, n_levels, bone_classes, threshold_image=None, air_hu=AIR_HU,
                    min_bone_hu=MIN_BONE_HU):
    """Binary-Otsu and multilevel-Otsu bone masks of a region around one vertebra.

    Why on the region: on a whole CT the histogram is dominated by air and soft
    tissue and Otsu separates those; around one vertebra the binary threshold falls
    between soft tissue and bone (docs/tuning.md, "Segmentation").

    Parameters
    ----------
    roi_image : SimpleITK.Image
        CT in HU, cropped around the vertebra (and possibly resampled); the masks
        are made on this grid.
    n_levels : int
        Number of multilevel Otsu thresholds (config ``segmentation.levels``; the paper's 5: 6 classes).
    bone_classes : int
        How many of the brightest classes count as bone (config ``segmentation.bone_classes``); the multilevel mask is
        ``HU > thresholds[n_levels - bone_classes]`` (3 of 6 classes is the bone around
        a lumbar vertebra: docs/tuning.md).
    threshold_image : SimpleITK.Image, optional
        Image whose voxels give the thresholds, default ``roi_image``.  Pass the
        native-resolution crop when ``roi_image`` is a resampled copy: linear
        interpolation manufactures intermediate HU values that drag the Otsu
        thresholds down (docs/tuning.md).
    air_hu : float or None
        Voxels below this (:data:`AIR_HU`) are left out of the histograms; None keeps all.
    min_bone_hu : float or None
        A binary threshold below this (:data:`MIN_BONE_HU`) is refused; None accepts any.

    Returns
    -------
    dict
        ``binary_threshold`` (float HU), ``multilevel_thresholds`` (ndarray, HU),
        ``multilevel_threshold`` (the cut actually used), ``binary_mask`` and
        ``multilevel_mask`` (uint8 SimpleITK images on the ROI grid, voxel > cut).
    """
    n_levels, bone_classes = int(n_levels), int(bone_classes)
    if not 1 <= bone_classes <= n_levels:
        raise SegmentationError(f"bone_classes must be in 1..n_levels={n_levels}, got {bone_classes}")
    src = roi_image if threshold_image is None else threshold_image
    values = sitk.GetArrayFromImage(src).ravel()
    if air_hu is not None:
        values = values[values >= air_hu]
    if values.size == 0:
        raise SegmentationError(
            f"threshold found no bone in region {region_text(src)}: no voxel at or above {air_hu} HU (air only)"
        )
    try:
        t_bin = float(multilevel_otsu_thresholds(values, 1)[0])
        t_multi = multilevel_otsu_thresholds(values, n_levels)
    except SegmentationError as exc:
        raise SegmentationError(f"threshold found no bone in region {region_text(src)}: {exc}") from None
    if min_bone_hu is not None and t_bin < min_bone_hu:
        raise SegmentationError(
            f"threshold found no bone in region {region_text(src)}: binary Otsu threshold {t_bin:.0f} HU "
            f"is below min_bone_hu={min_bone_hu:.0f} HU (air or soft tissue only?)"
        )
    t_used = float(t_multi[n_levels - bone_classes])
    arr = sitk.GetArrayViewFromImage(roi_image)
    if not np.issubdtype(arr.dtype, np.integer):
        arr = np.rint(arr)  # thresholds live on 1-HU bins: compare the same rounded values
    return {
        "binary_threshold": t_bin,
        "multilevel_thresholds": t_multi,
        "multilevel_threshold": t_used,
        "binary_mask": mask_image(arr > t_bin, roi_image),
        "multilevel_mask": mask_image(arr > t_used, roi_image),
    }


def boundary_threshold(native, exclude=None):
    """Binary Otsu threshold (HU) of a region's voxels, leaving out ``exclude``.

    Why: with a reference label the bone's interior is known; its density (what
    osteoporosis lowers) must not move the cut that places the cortical boundary, so
    the label's interior is left out and the cut separates cortex from soft tissue.
    ``exclude`` is a boolean array on ``native``'s grid (z, y, x) or None.
    """
    values = sitk.GetArrayFromImage(native)
    keep = values >= AIR_HU
    if exclude is not None:
        keep &= ~np.asarray(exclude, dtype=bool)
    if not keep.any():
        raise SegmentationError(f"threshold found no bone in region {region_text(native)}: "
                                "no voxel outside the label's interior above air")
    return float(multilevel_otsu_thresholds(values[keep], 1)[0])


def contact_threshold(hu, inside, layer_mm, spacing):
    """Half way (HU) between the bone just inside an expected surface and what touches it just outside.

    ``hu`` and ``inside`` (the expected vertebra) are (z, y, x) arrays on one grid of
    ``spacing``, best the scan's own voxels (interpolation invents HU); the bone level is
    the median of its voxels within ``layer_mm`` of its surface, the contact level the
    median of the voxels outside it within ``layer_mm``.  Why: a voxel on a blurred edge
    is a partial volume of its two sides, so the edge lies half way between them, whatever
    the specimen lies in (soft tissue, water, fat, air).  A binary Otsu cut of the region
    instead depends on what else the region holds: a fat bath puts it between fat and
    soft tissue (~50 HU), a vertebra alone in water, without its neighbours' cancellous
    bone, puts it high (~180 HU) and leaves the thin processes out.
    """
    inside = np.asarray(inside, dtype=bool)
    if not inside.any() or inside.all():
        raise SegmentationError("threshold: the expected vertebra does not lie inside the region")
    layer_in = inside & (morphology.depth(inside, spacing) <= layer_mm)
    layer_out = ~inside & (morphology.distance_to(inside, spacing) <= layer_mm)
    return 0.5 * (float(np.median(hu[layer_in])) + float(np.median(hu[layer_out])))
