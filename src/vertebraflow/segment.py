"""Vertebra segmentation: Otsu thresholds, cropping, resampling, isolation, overlap.

Follows "3D biomedical modelling of human vertebrae and its deformation": a binary
Otsu threshold and a multilevel (5-threshold) Otsu are computed on the CT values of
a region around one vertebra, each gives a bone mask, the masks are cleaned and one
vertebra is isolated, then the two masks are compared (Dice, area per axial slice).

Everything here is a small pure function on SimpleITK images or numpy arrays;
geometry (origin, spacing, direction) is always carried by the SimpleITK image, and
numpy arrays taken from an image are in SimpleITK's (z, y, x) order.  Coordinates in
mm are LPS patient coordinates, as DICOM and SimpleITK use them.
"""
from __future__ import annotations

import numpy as np
import SimpleITK as sitk

# pandas and scipy.ndimage (~0.2 s each to import) are imported by the functions that
# use them, not here: the roi job imports this module for cropping only.

__all__ = [
    "SegmentationError",
    "multilevel_otsu_thresholds",
    "otsu_thresholds_from_histogram",
    "crop_to_label",
    "crop_to_box",
    "resample",
    "threshold_masks",
    "isolate_vertebra",
    "dice",
    "area_per_slice",
    "compare_masks",
    "dice_against_label",
    "label_box_mm",
    "label_on_grid",
]


class SegmentationError(ValueError):
    """Raised when a region, threshold or mask cannot give a usable vertebra."""


# --------------------------------------------------------------------------- Otsu


def otsu_thresholds_from_histogram(counts, centers, n_thresholds):
    """Exact multilevel Otsu thresholds of a histogram.

    Maximises the between-class variance over all ways of cutting the (sorted)
    bins into ``n_thresholds + 1`` contiguous non-empty classes, i.e. the same
    optimum as an exhaustive search, but by dynamic programming so that a full
    12-bit CT histogram (one bin per HU) takes milliseconds.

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
    With prefix sums ``W`` (counts) and ``S`` (counts x centred value), the
    between-class variance is ``sum_c S_c**2 / W_c`` up to constants, which is
    additive over classes, so ``F_m(j) = max_i F_{m-1}(i) + C(i, j)`` (best split of
    the first j bins into m classes) is an exact recursion.  Otsu's class cost
    satisfies the quadrangle (Monge) inequality (Luessi et al., IEEE TIP 2009), so
    the optimal split point is monotone in ``j``; each layer is evaluated by the
    divide-and-conquer optimisation, breadth-first so every recursion level is one
    vectorised numpy pass.  Cost O(k n log n) instead of O(k n**2).  Empty bins are
    dropped first: they cannot change the criterion, only create ties.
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


def _integer_histogram(values, chunk=1 << 18):
    """Counts and HU values with one bin per integer between min and max.

    Counted in chunks: ``np.bincount`` needs an intp copy of its input, and a
    whole-volume 8-byte temporary (200 MB for 512x512x95) costs more in page faults
    than the counting itself; 256k-voxel chunks stay in cache (~65 ms per 25 M voxels).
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

    Why the full histogram: CT values are integers in HU, so one bin per HU is the
    data's own resolution; coarser bins would move thresholds by up to a bin width.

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
        counts, centers = _integer_histogram(values)
    else:
        a = np.asarray(values, dtype=np.float64).ravel()
        if a.size == 0:
            raise SegmentationError("no values to threshold (empty region)")
        counts, edges = np.histogram(a, bins=int(bins))
        centers = 0.5 * (edges[:-1] + edges[1:])
    return otsu_thresholds_from_histogram(counts, centers, n_thresholds)


# ----------------------------------------------------------------------- geometry


def _index_box_of_physical_box(image, box_lps_mm):
    """Index range [lo, hi] (inclusive, x,y,z) of voxels whose centres lie in a box.

    The box is axis-aligned in patient space; with an oblique direction matrix its
    image-index footprint is the bounding range of its 8 corners.
    """
    box = np.asarray(box_lps_mm, dtype=np.float64).ravel()
    if box.shape != (6,):
        raise SegmentationError(f"box must be (xmin, xmax, ymin, ymax, zmin, zmax) in mm, got {box_lps_mm!r}")
    lo_mm, hi_mm = box[0::2], box[1::2]
    if np.any(hi_mm < lo_mm) or not np.all(np.isfinite(box)):
        raise SegmentationError(f"box has min > max or non-finite bounds: {box.tolist()}")
    origin = np.array(image.GetOrigin())
    spacing = np.array(image.GetSpacing())
    direction = np.array(image.GetDirection()).reshape(3, 3)
    corners = np.array([[x, y, z] for x in (lo_mm[0], hi_mm[0])
                        for y in (lo_mm[1], hi_mm[1]) for z in (lo_mm[2], hi_mm[2])])
    # continuous index = D^-1 (p - origin) / spacing
    cidx = np.linalg.solve(direction, (corners - origin).T).T / spacing
    eps = 1e-6
    lo = np.ceil(cidx.min(axis=0) - eps).astype(int)
    hi = np.floor(cidx.max(axis=0) + eps).astype(int)
    size = np.array(image.GetSize())
    return np.maximum(lo, 0), np.minimum(hi, size - 1)


def crop_to_box(image, box_lps_mm):
    """Crop to the voxels whose centres lie in a patient-space box.

    Why region extraction: ``sitk.RegionOfInterest`` sets the origin of the crop to
    the physical point of its first voxel, so every kept voxel stays at exactly the
    same LPS position (meshes built later line up with the full CT).

    Parameters
    ----------
    image : SimpleITK.Image
    box_lps_mm : sequence of 6 floats
        ``(xmin, xmax, ymin, ymax, zmin, zmax)`` in LPS mm; intersected with the image.

    Returns
    -------
    SimpleITK.Image
        Same pixel type, spacing and direction.

    Raises
    ------
    SegmentationError
        If the box does not overlap any voxel centre of the image.
    """
    lo, hi = _index_box_of_physical_box(image, box_lps_mm)
    if np.any(hi < lo):
        raise SegmentationError(
            f"crop box {np.round(np.asarray(box_lps_mm, float), 2).tolist()} mm does not overlap the image "
            f"(physical extent {np.round(_physical_extent(image), 2).tolist()} mm)"
        )
    return sitk.RegionOfInterest(image, [int(v) for v in hi - lo + 1], [int(v) for v in lo])


def _physical_extent(image):
    """(xmin, xmax, ymin, ymax, zmin, zmax) of the voxel centres, in mm."""
    size = np.array(image.GetSize())
    corners = [image.TransformIndexToPhysicalPoint([int(i), int(j), int(k)])
               for i in (0, size[0] - 1) for j in (0, size[1] - 1) for k in (0, size[2] - 1)]
    c = np.array(corners)
    return np.ravel(np.column_stack([c.min(axis=0), c.max(axis=0)]))


def label_box_mm(label_map, label):
    """Patient-space box ``(xmin, xmax, ymin, ymax, zmin, zmax)`` of a label's voxel centres.

    Raises
    ------
    SegmentationError
        If ``label`` does not occur in ``label_map``.
    """
    arr = sitk.GetArrayViewFromImage(label_map)
    zyx = np.argwhere(arr == label)
    if len(zyx) == 0:
        present = [int(v) for v in np.unique(arr) if v != 0]
        raise SegmentationError(f"label {label} is absent from the label map (labels present: {present})")
    lo, hi = zyx.min(axis=0)[::-1], zyx.max(axis=0)[::-1]  # -> x, y, z index
    corners = np.array([label_map.TransformIndexToPhysicalPoint([int(x), int(y), int(z)])
                        for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    return np.ravel(np.column_stack([corners.min(axis=0), corners.max(axis=0)]))


def crop_to_label(image, label_map, label, margin_mm=10.0):
    """Crop ``image`` to the bounding box of one label plus a margin.

    Why a margin: Otsu needs both bone and the surrounding soft tissue in the
    region; the margin also leaves room for the thresholded vertebra to be a little
    larger than the reference label.  The label map may be on another grid: the box
    is computed in patient mm.

    Parameters
    ----------
    image : SimpleITK.Image
    label_map : SimpleITK.Image
        Integer label map (e.g. TotalSegmentator output).
    label : int
        Label value of the vertebra.
    margin_mm : float
        Added on every side of the label's voxel-centre box.

    Returns
    -------
    SimpleITK.Image

    Raises
    ------
    SegmentationError
        If the label is absent or the box misses the image.
    """
    if margin_mm < 0:
        raise SegmentationError(f"margin_mm must be >= 0, got {margin_mm}")
    box = label_box_mm(label_map, label)
    box = box + np.array([-1, 1, -1, 1, -1, 1]) * float(margin_mm)
    return crop_to_box(image, box)


def resample(image, spacing_mm, interpolator="linear", default_value=None):
    """Resample to an isotropic spacing, keeping the first voxel centre and direction.

    Why: thresholding a linearly resampled CT gives smoother masks (and meshes)
    than upsampling a blocky 3 mm mask, and isotropic voxels make the morphology
    radii (mm) mean the same in every direction.
    The new grid starts at the same origin (first voxel centre) and has
    ``floor((n - 1) * s / s_new) + 1`` voxels per axis, so its voxel centres cover
    the original centres' span to within one new voxel and never extrapolate
    beyond the last original centre.

    Parameters
    ----------
    image : SimpleITK.Image
    spacing_mm : float or None
        New isotropic spacing; None returns ``image`` unchanged.
    interpolator : {'linear', 'nearest', 'bspline'}
        Use 'nearest' for masks and label maps.  'linear' / 'bspline' output float32.
    default_value : float, optional
        Value for points outside the input (none are generated by the grid above
        except through rounding); defaults to the image minimum.

    Returns
    -------
    SimpleITK.Image
    """
    if spacing_mm is None:
        return image
    s_new = float(spacing_mm)
    if not s_new > 0:
        raise SegmentationError(f"spacing_mm must be > 0, got {spacing_mm}")
    interps = {"linear": sitk.sitkLinear, "nearest": sitk.sitkNearestNeighbor, "bspline": sitk.sitkBSpline}
    if interpolator not in interps:
        raise SegmentationError(f"interpolator must be one of {sorted(interps)}, got {interpolator!r}")
    size = np.array(image.GetSize())
    spacing = np.array(image.GetSpacing())
    new_size = np.floor((size - 1) * spacing / s_new + 1e-6).astype(int) + 1
    if interpolator == "nearest":
        out_type = image.GetPixelID()
    else:
        out_type = sitk.sitkFloat32
    if default_value is None:
        default_value = float(np.min(sitk.GetArrayViewFromImage(image)))
    return sitk.Resample(
        image,
        [int(v) for v in new_size],
        sitk.Transform(),
        interps[interpolator],
        image.GetOrigin(),
        (s_new,) * 3,
        image.GetDirection(),
        float(default_value),
        out_type,
    )


def _as_mask_array(mask):
    if isinstance(mask, sitk.Image):
        return sitk.GetArrayViewFromImage(mask) != 0
    return np.asarray(mask) != 0


def _mask_image(arr, reference):
    img = sitk.GetImageFromArray(np.ascontiguousarray(arr, dtype=np.uint8))
    img.CopyInformation(reference)
    return img


# --------------------------------------------------------------------- thresholds


def threshold_masks(roi_image, n_levels=5, bone_classes=3, *, threshold_image=None, air_hu=-200.0,
                    min_bone_hu=100.0):
    """Binary-Otsu and multilevel-Otsu bone masks of a region around one vertebra.

    Why on the region: on a whole CT the histogram is dominated by air and soft
    tissue and Otsu separates those; around one vertebra the binary threshold falls
    between soft tissue and bone (~130-170 HU on the lumbar example).

    Parameters
    ----------
    roi_image : SimpleITK.Image
        CT in HU, cropped around the vertebra (and possibly resampled); the masks
        are made on this grid.
    n_levels : int
        Number of multilevel Otsu thresholds (the paper's 5 levels: 6 classes).
    bone_classes : int
        How many of the brightest classes count as bone; the multilevel mask is
        ``HU > thresholds[n_levels - bone_classes]``.  With 5 levels around a lumbar
        vertebra the classes are roughly fat | fat/muscle | muscle/cancellous |
        cancellous/cortical | cortical | dense cortical, so 3 is the bone mask
        (top 1-2 keep only the cortical shell).
    threshold_image : SimpleITK.Image, optional
        Image whose voxels give the thresholds, default ``roi_image``.  Pass the
        native-resolution crop when ``roi_image`` is a resampled copy: linear
        interpolation manufactures intermediate HU values that drag the Otsu
        thresholds down (L3: 149 HU native vs 113 HU from the 1 mm resampling).
    air_hu : float or None
        Voxels below this (lung base, bowel gas, outside the body) are left out of
        the histograms, so that an ROI that happens to contain air (L1 next to the
        lung) gets the same soft-tissue/bone split as the others; None keeps all.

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
            f"threshold found no bone in region {_region_text(src)}: no voxel at or above {air_hu} HU (air only)"
        )
    try:
        t_bin = float(multilevel_otsu_thresholds(values, 1)[0])
        t_multi = multilevel_otsu_thresholds(values, n_levels)
    except SegmentationError as exc:
        raise SegmentationError(f"threshold found no bone in region {_region_text(src)}: {exc}") from None
    if min_bone_hu is not None and t_bin < min_bone_hu:
        raise SegmentationError(
            f"threshold found no bone in region {_region_text(src)}: binary Otsu threshold {t_bin:.0f} HU "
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
        "binary_mask": _mask_image(arr > t_bin, roi_image),
        "multilevel_mask": _mask_image(arr > t_used, roi_image),
    }


# ------------------------------------------------------------------------ overlap


def dice(a, b):
    """Dice coefficient 2|A & B| / (|A| + |B|) of two masks on the same grid.

    Returns 1.0 when both are empty (identical empty segmentations).
    """
    a, b = _as_mask_array(a), _as_mask_array(b)
    if a.shape != b.shape:
        raise SegmentationError(f"masks differ in shape: {a.shape} vs {b.shape}")
    total = int(a.sum()) + int(b.sum())
    if total == 0:
        return 1.0
    return 2.0 * int(np.logical_and(a, b).sum()) / total


def area_per_slice(mask_img):
    """Mask area in every axial slice (the image's 3rd axis), in pixels and mm^2.

    Why: the paper compares binary and multilevel masks slice by slice by area
    in pixels; mm^2 makes slices of differently resampled volumes comparable.

    Returns
    -------
    pandas.DataFrame
        Columns ``slice_index``, ``z_mm`` (patient z of the slice's first voxel),
        ``area_px``, ``area_mm2`` (= area_px * dx * dy).
    """
    import pandas as pd

    arr = _as_mask_array(mask_img)
    dx, dy = mask_img.GetSpacing()[:2]
    px = arr.reshape(arr.shape[0], -1).sum(axis=1).astype(np.int64)
    z = [mask_img.TransformIndexToPhysicalPoint([0, 0, int(k)])[2] for k in range(arr.shape[0])]
    return pd.DataFrame({
        "slice_index": np.arange(arr.shape[0], dtype=np.int64),
        "z_mm": np.asarray(z, dtype=np.float64),
        "area_px": px,
        "area_mm2": px * float(dx) * float(dy),
    })


def compare_masks(binary, multilevel):
    """Dice and per-slice areas of the binary vs the multilevel mask (paper, Results).

    Returns
    -------
    dict
        ``dice`` (float), ``voxels_binary``, ``voxels_multilevel`` (int) and
        ``areas``: DataFrame of ``area_per_slice`` for both masks side by side
        (``area_px_binary``, ``area_px_multilevel``, ``area_mm2_*``, ``area_px_diff``).
    """
    if binary.GetSize() != multilevel.GetSize():
        raise SegmentationError(f"masks differ in size: {binary.GetSize()} vs {multilevel.GetSize()}")
    a, b = area_per_slice(binary), area_per_slice(multilevel)
    areas = a[["slice_index", "z_mm"]].copy()
    areas["area_px_binary"] = a["area_px"]
    areas["area_px_multilevel"] = b["area_px"]
    areas["area_mm2_binary"] = a["area_mm2"]
    areas["area_mm2_multilevel"] = b["area_mm2"]
    areas["area_px_diff"] = b["area_px"] - a["area_px"]
    return {
        "dice": dice(binary, multilevel),
        "voxels_binary": int(a["area_px"].sum()),
        "voxels_multilevel": int(b["area_px"].sum()),
        "areas": areas,
    }


def label_on_grid(label_map, reference):
    """Label map resampled (nearest neighbour) onto ``reference``'s grid, as an array."""
    same = (label_map.GetSize() == reference.GetSize()
            and np.allclose(label_map.GetOrigin(), reference.GetOrigin(), atol=1e-4)
            and np.allclose(label_map.GetSpacing(), reference.GetSpacing(), atol=1e-6)
            and np.allclose(label_map.GetDirection(), reference.GetDirection(), atol=1e-6))
    if not same:
        label_map = sitk.Resample(label_map, reference, sitk.Transform(), sitk.sitkNearestNeighbor,
                                  0, label_map.GetPixelID())
    return sitk.GetArrayFromImage(label_map)


def dice_against_label(mask_img, label_map_img, label):
    """Dice of our mask against one reference label, on our mask's grid.

    The label map is resampled with nearest neighbour onto the mask grid, so a mask
    computed on a finer (resampled) grid is compared at its own resolution.
    """
    lab = label_on_grid(label_map_img, mask_img)
    return dice(mask_img, lab == label)


# ---------------------------------------------------------------------- isolation


def _zyx_spacing(image):
    return tuple(float(s) for s in image.GetSpacing()[::-1])


def _sq_distance_to(x, spacing):
    """Squared Euclidean distance (mm^2) from every voxel to the nearest voxel of ``x``.

    SimpleITK's Maurer transform: exact, multithreaded, ~3x faster than scipy's EDT
    (a 4 mm ball at 0.5 mm spacing would be a 17^3 structuring element for scipy's
    morphology, seconds per call).  ``spacing`` is in array (z, y, x) order.
    """
    img = sitk.GetImageFromArray(x.astype(np.uint8))
    img.SetSpacing(tuple(float(v) for v in spacing[::-1]))
    d = sitk.SignedMaurerDistanceMap(img, insideIsPositive=False, squaredDistance=True,
                                     useImageSpacing=True, backgroundValue=0)
    return np.maximum(sitk.GetArrayFromImage(d), 0.0)


def _r2(radius_mm):
    # closed ball; the distance map is float32, so allow for its rounding at ties
    return float(radius_mm) ** 2 * (1 + 1e-5)


def _dilate(x, radius_mm, spacing):
    """Binary dilation by a Euclidean ball of ``radius_mm`` (anisotropic-spacing aware)."""
    if radius_mm <= 0 or not x.any():
        return x.copy()
    return _sq_distance_to(x, spacing) <= _r2(radius_mm)


def _erode(x, radius_mm, spacing):
    """Binary erosion by a Euclidean ball; the array border counts as background."""
    if radius_mm <= 0:
        return x.copy()
    background = ~np.pad(x, 1)
    return (_sq_distance_to(background, spacing) > _r2(radius_mm))[1:-1, 1:-1, 1:-1]


def _close(x, radius_mm, spacing):
    """Binary closing, padded so objects touching the ROI border are closed too."""
    if radius_mm <= 0 or not x.any():
        return x.copy()
    pad = int(np.ceil(radius_mm / min(spacing))) + 1
    xp = _dilate(np.pad(x, pad), radius_mm, spacing)
    xp = _sq_distance_to(~xp, spacing) > _r2(radius_mm)
    return xp[pad:-pad, pad:-pad, pad:-pad] | x


_CONN26 = np.ones((3, 3, 3), dtype=bool)


def _components(x):
    from scipy import ndimage as ndi

    labels, n = ndi.label(x, structure=_CONN26)
    sizes = np.bincount(labels.ravel(), minlength=n + 1)
    sizes[0] = 0
    return labels, n, sizes


def _remove_small(x, min_voxels):
    if min_voxels <= 1 or not x.any():
        return x
    labels, _, sizes = _components(x)
    return (sizes >= min_voxels)[labels]


def _fill_planes(x, axes=(0, 1, 2), hu=None, min_hu=None):
    """2D hole filling slice by slice along each axis (0 = axial, 1 = coronal, 2 = sagittal).

    Why several orientations: the low-density cancellous interior is only
    enclosed where the cortical shell is closed in that plane.  At the posterior
    wall (basivertebral foramen, partial volume at 3 mm) axial rings are often open,
    while coronal planes are closed by the end plates and lateral walls and sagittal
    planes by the end plates and anterior/posterior walls.

    With ``hu`` and ``min_hu`` a hole is filled only if its median HU reaches
    ``min_hu``: the spinal canal (CSF ~0-30 HU) is a hole in every axial slice
    where the neural arch is closed, and a calcified aortic wall can ring the
    lumen (blood ~40 HU); cancellous bone (~100-200 HU) is filled.
    """
    from scipy import ndimage as ndi

    out = x.copy()
    gate = hu is not None and min_hu is not None
    for axis in axes:
        view = np.moveaxis(out, axis, 0)
        hview = np.moveaxis(hu, axis, 0) if gate else None
        for i in range(view.shape[0]):
            if not view[i].any():
                continue
            filled = ndi.binary_fill_holes(view[i])
            if gate:
                holes = filled & ~view[i]
                if holes.any():
                    hl, n = ndi.label(holes)
                    med = np.asarray(ndi.median(hview[i], hl, np.arange(1, n + 1)))
                    ok = np.concatenate([[False], med >= min_hu])
                    filled = view[i] | ok[hl]
            view[i] = filled
    return out


def _solidify(x, closing_mm, spacing, hu=None, min_hu=None):
    """Closing, 3D hole filling, then 2D hole filling in the three orthogonal planes."""
    from scipy import ndimage as ndi

    closed = _close(x, closing_mm, spacing)
    if hu is not None and min_hu is not None:
        closed = x | (closed & (hu >= min_hu))
    x = closed
    x = ndi.binary_fill_holes(x)
    return _fill_planes(x, hu=hu, min_hu=min_hu)


def isolate_vertebra(mask, label_region=None, *, image=None, fill_min_hu=None, min_object_mm3=30.0,
                     closing_mm=4.0, label_dilation_mm=3.0, cut_mm=1.5, regrow_mm=1.5, seed_mm=None):
    """Clean a threshold mask and keep one whole (solid) vertebra.

    Why filling: a vertebra model (and the reference label) is solid, but the
    low-density cancellous bone inside the cortical shell (~100-150 HU here) is
    below the Otsu cut, so once the vertebra is selected its interior is filled:
    closing, 3D hole filling and 2D hole filling in axial, coronal and sagittal
    planes (one orientation alone leaves the body half empty at 3 mm).

    Parameters
    ----------
    mask : SimpleITK.Image
        Thresholded bone mask (e.g. ``threshold_masks(...)["binary_mask"]``).
    label_region : (SimpleITK.Image, int), optional
        ``(label_map, label)``: a reference label map (any grid; resampled with
        nearest neighbour onto the mask grid) and the vertebra's label.  The mask
        is restricted to that label dilated by ``label_dilation_mm`` minus the
        voxels of every *other* label (neighbouring vertebrae), and its largest
        component is kept.  The result is the thresholded bone, only bounded by
        the label.  Without it (a crop box around a thoracic vertebra) the ribs are
        cut off at the costovertebral joints, see Notes.
    image : SimpleITK.Image, optional
        The CT the mask was thresholded from (same grid), for ``fill_min_hu``.
    fill_min_hu : float, optional
        HU gate for the filling: a 2D hole is filled only if its median HU is at
        least this, and the closing only adds voxels at least this bright.  Keeps
        the spinal canal (CSF ~0-30 HU) open and stops the closing welding a
        calcified aortic wall onto the body across fat.  Recommended:
        ``multilevel_thresholds[1]`` of ``threshold_masks`` (the cut between soft
        tissue and the lowest bone class, 57-85 HU on the examples).  None: no gate.
    min_object_mm3 : float
        Components smaller than this are dropped first (noise, small calcifications).
    closing_mm : float
        Radius of the closing that bridges gaps in the cortical shell before filling.
    label_dilation_mm : float
        Tolerance around the reference label (at least one voxel is always used).
    cut_mm : float
        No label map: erosion radius that breaks contacts thinner than ``2 * cut_mm``
        (rib-vertebra joints, bone touching through partial volume).
    regrow_mm : float or None
        No label map: the vertebra is regrown at most ``cut_mm + regrow_mm`` from
        its eroded core; None regrows without limit inside its Voronoi cell.
    seed_mm : (x, y, z), optional
        LPS point inside the wanted vertebra (no-label case); default: ROI centre.

    Returns
    -------
    SimpleITK.Image
        uint8 mask on the input grid.

    Raises
    ------
    SegmentationError
        If no bone is left ("threshold found no bone in region ...").

    Notes
    -----
    No-label case, tuned on the thoracic example (0.98 x 0.98 x 2 mm resampled to
    1 mm; ribs, a contrast-filled aorta with a calcified wall against the body).
    In the threshold mask the rib shafts are already separate components, but the
    rib necks are joined to the transverse processes and the body through
    partial-volume bridges across the joint spaces.  So:

    1. solidify with the HU gate: the closing may only add voxels >= fill_min_hu,
       so it bridges gaps in the cortex (partial-volume bone) but not the fat
       between the body and the aortic wall; canal and aortic lumen stay open;
    2. erode by ``cut_mm`` (1.5 mm): bridges thinner than 3 mm break, while the
       body, pedicles, laminae and spinous process keep one connected core (at
       2 mm the thin laminae break as well and the posterior arch is lost);
    3. keep the core nearest the seed, give every solid voxel to its nearest core
       (Euclidean Voronoi split: where a rib has a core of its own, the cut runs
       midway through the joint) and regrow the kept core inside its cell, but no
       further than ``cut_mm + regrow_mm`` (3 mm), so a thin rib neck with no
       core of its own is cut there instead of being kept whole;
    4. close and fill the isolated vertebra again.

    Measured on the recommended box: threshold-mask voxels more than 35 mm
    lateral of the midline (rib necks) 142 -> 10 kept; rib shafts all removed;
    spinous process, laminae and transverse processes kept.
    """
    from scipy import ndimage as ndi

    m = _as_mask_array(mask).copy()
    spacing = _zyx_spacing(mask)
    voxel_mm3 = float(np.prod(spacing))
    min_voxels = min_object_mm3 / voxel_mm3
    where = _region_text(mask)
    hu = None
    if image is not None:
        if image.GetSize() != mask.GetSize():
            raise SegmentationError(f"image {image.GetSize()} and mask {mask.GetSize()} are not on the same grid")
        hu = sitk.GetArrayFromImage(image)
    elif fill_min_hu is not None:
        raise SegmentationError("fill_min_hu needs the CT image (image=...)")
    if not m.any():
        raise SegmentationError(f"threshold found no bone in region {where}: the mask is empty")

    allowed = None
    if label_region is not None:
        label_map, label = label_region
        lab = label_on_grid(label_map, mask)
        target = lab == label
        if not target.any():
            raise SegmentationError(f"label {label} is absent from the label map inside region {where}")
        allowed = _dilate(target, max(float(label_dilation_mm), max(spacing) + 1e-6), spacing)
        allowed &= ~((lab != 0) & ~target)
        m = _remove_small(m & allowed, min_voxels)
        if not m.any():
            raise SegmentationError(f"threshold found no bone in region {where} near label {label}")
        labels, _, sizes = _components(m)
        m = labels == int(np.argmax(sizes))
        m = _solidify(m, closing_mm, spacing, hu, fill_min_hu) & allowed
    else:
        m = _remove_small(m, min_voxels)
        if not m.any():
            raise SegmentationError(f"threshold found no bone in region {where}: only specks below {min_object_mm3} mm^3")
        solid = _solidify(m, closing_mm, spacing, hu, fill_min_hu)
        m = _cut_at_thin_contacts(solid, cut_mm, regrow_mm, spacing, mask, seed_mm, min_voxels)
        m = _solidify(m, closing_mm, spacing, hu, fill_min_hu)
    if not m.any():
        raise SegmentationError(f"threshold found no bone in region {where}")
    # One face-connected solid without enclosed cavities: pieces touching only at an
    # edge or corner, or a sealed pocket of marrow below the HU gate, would give a
    # surface of several components (a vertebra model is one closed surface).
    # A one-voxel opening then closing (morphological smoothing) removes one-voxel
    # spicules and pits: noise that a surface reconstruction cannot follow and that
    # no anatomy has at this grid size.
    cross = ndi.generate_binary_structure(3, 1)
    m = ndi.binary_opening(m, structure=cross)
    m = ndi.binary_closing(np.pad(m, 1), structure=cross)[1:-1, 1:-1, 1:-1]
    if allowed is not None:
        m &= allowed  # never into a neighbour vertebra's label
    labels, n = ndi.label(m)
    if n > 1:
        m = labels == 1 + int(np.argmax(np.bincount(labels.ravel())[1:]))
    m = ndi.binary_fill_holes(m)
    if allowed is not None:
        m &= allowed
    if not m.any():
        raise SegmentationError(f"threshold found no bone in region {where}: nothing thicker than one voxel")
    return _mask_image(m, mask)


def _region_text(image):
    ext = _physical_extent(image)
    return "x {:.1f}..{:.1f}, y {:.1f}..{:.1f}, z {:.1f}..{:.1f} mm".format(*ext)


def _cut_at_thin_contacts(solid, cut_mm, regrow_mm, spacing, ref, seed_mm, min_voxels):
    """Keep the seed's object after splitting ``solid`` at contacts thinner than 2*cut_mm."""
    from scipy import ndimage as ndi

    core = _erode(solid, cut_mm, spacing)
    core = _remove_small(core, min_voxels)
    if not core.any():  # everything thinner than the cut: nothing to split
        core = solid
    labels, n, sizes = _components(core)
    if seed_mm is None:
        seed_idx = (np.array(solid.shape) - 1) / 2.0
    else:
        seed_idx = np.array(ref.TransformPhysicalPointToContinuousIndex([float(v) for v in seed_mm]))[::-1]
    # core nearest the seed (physical distance); a core containing the seed wins
    zyx = np.argwhere(core)
    d = np.sqrt((((zyx - seed_idx) * np.array(spacing)) ** 2).sum(axis=1))
    nearest = np.full(n + 1, np.inf)
    np.minimum.at(nearest, labels[tuple(zyx.T)], d)
    keep = int(np.argmin(nearest))
    # Voronoi split of the solid mask between the cores, then the kept core's piece
    _, idx = ndi.distance_transform_edt(labels == 0, sampling=spacing, return_indices=True)
    owner = labels[tuple(idx)]
    piece = solid & (owner == keep)
    if regrow_mm is not None:
        piece &= _dilate(labels == keep, cut_mm + regrow_mm, spacing)
    plabels, _, _ = _components(piece)
    hit = np.unique(plabels[core & (labels == keep)])
    return np.isin(plabels, hit[hit > 0])
