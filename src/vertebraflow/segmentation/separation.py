"""Cut one vertebra out of a crop box that also holds parts of its neighbours.

No label says where one vertebra ends, so the anatomy is read from the image:

1. **Body**: the thickest part of the solid bone near the seed (box centre or
   ``seed_mm``) is inside a vertebral body.
2. **End plates and discs** along the spine: the smoothed HU profile over the body's
   cross-section, taken along its axis, peaks at every end plate; the intervals between
   peaks alternate body (long) and disc (short).  The body interval nearest the seed is
   the target; the axis is refined from plane fits to its end plates (tilted L5, S1).
3. **Markers**: the target body (between its end plates) and, beyond each disc plane,
   the neighbours (the body column beyond the disc, every bone voxel farther than a
   band from the plane, and the box face beyond the disc).  The band (a fraction of the
   vertebra's disc-to-disc height) is where the facet joints are: at CT resolution the
   joint space is often invisible, so the plane alone cannot tell which articular
   process belongs to which vertebra.
4. **Random walker** (scikit-image, Grady 2006) on the smoothed HU inside the solid
   bone decides everything between the markers.  Unlike a watershed, which follows the
   single brightest path and hands a whole arch to a neighbour through one bright
   joint, the walker weighs all paths: a pedicle is a wide path back to the body.

Accuracy on the bundled lumbar CT: docs/tuning.md, "Segmentation".
"""
from __future__ import annotations

import warnings

import numpy as np
from scipy import ndimage as ndi

from . import morphology as morph
from vertebraflow.geometry import components

#: Gaussian sigma (mm) of the HU image the profiles and the random walker read.
SMOOTH_SIGMA_MM = 1.0
#: The body core: voxels at least this fraction of the deepest point's depth inside the solid bone.
CORE_DEPTH_FRACTION = 0.7
#: An end plate is a profile peak at least this prominent (HU) over its neighbourhood.
END_PLATE_PROMINENCE_HU = 15.0
#: Axis refinement steps (end-plate plane fits); a refined axis more than this from +z is not trusted.
AXIS_ITERATIONS = 2
MAX_AXIS_TILT_DEG = 45.0
#: Column around the body core's axis that counts as the body column (mm beyond the core's radius).
COLUMN_MARGIN_MM = 6.0
#: Band around each disc plane left to the random walker, as a fraction of the disc-to-disc height.
BAND_FRACTION = 0.45
#: Random-walker edge weight on HU differences (scikit-image's beta, applied to HU / 1000).
WALKER_BETA = 1000.0


def smoothed(hu, spacing):
    return ndi.gaussian_filter(np.asarray(hu, dtype=np.float32), SMOOTH_SIGMA_MM / np.asarray(spacing))


def body_core(solid, spacing, seed_index, fraction=CORE_DEPTH_FRACTION):
    """The deep part of the solid bone nearest the seed: inside a vertebral body."""
    d = morph.depth(solid, spacing)
    cores = d >= fraction * d.max()
    labels, keep = components.nearest_to(cores, seed_index, spacing)
    return labels == keep


def column_profile(hs, centre, axis, spacing, radius):
    """Mean HU on 1 mm slabs normal to ``axis`` inside a cylinder of ``radius`` around it.

    Returns ``(profile, positions, along, radial)``; ``along``/``radial`` are every voxel's
    coordinates (mm) along and off the axis through ``centre`` (z, y, x mm).
    """
    g = np.indices(hs.shape).reshape(3, -1).T * np.asarray(spacing) - centre
    along = g @ axis
    radial = np.linalg.norm(g - np.outer(along, axis), axis=1)
    inside = radial <= radius
    b = np.round(along[inside]).astype(int)
    off = b.min()
    counts = np.bincount(b - off)
    profile = np.bincount(b - off, weights=hs.ravel()[inside]) / np.maximum(counts, 1)
    return profile, np.arange(len(profile)) + off, along.reshape(hs.shape), radial.reshape(hs.shape)


def classify_intervals(profile, positions, prominence=END_PLATE_PROMINENCE_HU):
    """End-plate peaks and which intervals between them are bodies (long) and discs (short).

    Bodies and discs alternate; of the two ways to assign them, the one whose bodies
    are longer than its discs and that puts a body around position 0 (the core) wins.
    Returns ``(peaks, body_intervals, disc_intervals)`` (interval i = peaks[i]..peaks[i+1])
    or None when fewer than two end plates are seen.
    """
    from scipy.signal import find_peaks

    # padded below its minimum, so that an end plate cut by the box face is a peak too
    low = float(np.min(profile)) - 2 * prominence
    idx, _ = find_peaks(np.concatenate([[low], profile, [low]]), prominence=prominence)
    peaks = positions[idx - 1]
    if len(peaks) < 2:
        return None
    lengths = np.diff(peaks).astype(float)
    best = None
    for parity in (0, 1):
        body = [i for i in range(len(lengths)) if i % 2 == parity]
        disc = [i for i in range(len(lengths)) if i % 2 != parity]
        if not body or (disc and lengths[body].mean() <= lengths[disc].mean()):
            continue
        contains = any(peaks[i] <= 0 <= peaks[i + 1] for i in body)
        score = lengths[body].mean() - (lengths[disc].mean() if disc else 0.0) + (1e3 if contains else 0.0)
        if best is None or score > best[0]:
            best = (score, body, disc)
    return None if best is None else (peaks, best[1], best[2])


def _dip(profile, positions, a, b):
    sel = (positions >= a) & (positions <= b)
    return float(positions[sel][np.argmin(profile[sel])]) if sel.any() else None


def _end_plate_normal(hs, along, radial, radius, centre, spacing, axis, plate):
    """Normal of the plane fitted to the brightest voxel of every column near one end plate."""
    near = np.argwhere((np.abs(along - plate) <= 5.0) & (radial <= radius))
    if len(near) < 50:
        return None
    pts = near * np.asarray(spacing) - centre
    u = np.linalg.svd(np.eye(3) - np.outer(axis, axis))[0][:, :2]
    cell = np.round(pts @ u).astype(int)
    key = (cell[:, 0] - cell[:, 0].min()) * 100003 + (cell[:, 1] - cell[:, 1].min())
    order = np.lexsort((-hs[tuple(near.T)], key))
    first = order[np.r_[True, key[order][1:] != key[order][:-1]]]
    q = pts[first] - pts[first].mean(axis=0)
    n = np.linalg.svd(q, full_matrices=False)[2][2]
    return n * np.sign(n @ axis)


def spine_levels(hs, core, spacing):
    """Axis, end plates and disc planes of the body that contains ``core``, or None.

    Returns a dict: ``axis`` (z, y, x unit vector, superior), ``centre`` (mm), ``radius``
    (the core's), ``along``/``radial`` (per voxel), ``end_plates`` (lo, hi positions along
    the axis) and ``discs`` {-1: inferior plane or None, +1: superior plane or None}.
    """
    spacing = np.asarray(spacing)
    pts = np.argwhere(core) * spacing
    centre = pts.mean(axis=0)
    axis = np.array([1.0, 0.0, 0.0])
    for step in range(AXIS_ITERATIONS + 1):
        rel = pts - centre
        radius = float(np.linalg.norm(rel - np.outer(rel @ axis, axis), axis=1).max())
        profile, positions, along, radial = column_profile(hs, centre, axis, spacing, radius)
        found = classify_intervals(profile, positions)
        if found is None:
            return None
        peaks, body, _ = found
        i = min(body, key=lambda k: 0.0 if peaks[k] <= 0 <= peaks[k + 1]
                else min(abs(peaks[k]), abs(peaks[k + 1])))
        lo, hi = float(peaks[i]), float(peaks[i + 1])
        if step == AXIS_ITERATIONS:
            break
        normals = [n for n in (_end_plate_normal(hs, along, radial, radius, centre, spacing, axis, p)
                               for p in (lo, hi)) if n is not None]
        if not normals:
            break
        new = np.mean(normals, axis=0)
        new /= np.linalg.norm(new)
        if np.degrees(np.arccos(np.clip(new[0], -1.0, 1.0))) > MAX_AXIS_TILT_DEG:
            break
        axis = new
    below = _dip(profile, positions, peaks[i - 1] if i >= 1 else positions[0], lo)
    above = _dip(profile, positions, hi, peaks[i + 2] if i + 2 < len(peaks) else positions[-1])
    # a disc is a dip between the target's end plate and the next one, or down to the box edge
    if i < 1 and (below is None or lo - positions[0] < 3):
        below = None
    if i + 2 >= len(peaks) and (above is None or positions[-1] - hi < 3):
        above = None
    return {"axis": axis, "centre": centre, "radius": radius, "along": along, "radial": radial,
            "end_plates": (lo, hi), "discs": {-1: below, 1: above}}


def separate_neighbours(hu, solid, spacing, seed_index):
    """The part of ``solid`` that belongs to the vertebra whose body is nearest the seed.

    ``hu`` and ``solid`` are patient-aligned (z, y, x) arrays (array axis 0 superior).
    Returns ``(region, body_index, info)``: the boolean region, the body core's centre
    (array index) and a JSON-able summary (axis, end plates, disc planes found, or why
    the box needed no cut).
    """
    from skimage.segmentation import random_walker

    core = body_core(solid, spacing, seed_index)
    body_index = np.argwhere(core).mean(axis=0)
    hs = smoothed(hu, spacing)
    levels = spine_levels(hs, core, spacing)
    if levels is None:
        return solid.copy(), body_index, {"separated": False, "reason": "fewer than two end plates in the box"}
    along, radial = levels["along"], levels["radial"]
    discs = levels["discs"]
    if all(p is None for p in discs.values()):
        return solid.copy(), body_index, {"separated": False,
                                          "reason": "no disc in the box beyond the body's end plates"}
    lo, hi = levels["end_plates"]
    column = radial <= levels["radius"] + COLUMN_MARGIN_MM
    known = [p for p in discs.values() if p is not None]
    height = (discs[1] - discs[-1]) if len(known) == 2 else 1.6 * (hi - lo)
    band = BAND_FRACTION * height

    target = solid & column & (along >= lo) & (along <= hi)
    target = components.largest(target)
    neighbours = np.zeros(solid.shape, dtype=bool)
    for side, plane in discs.items():
        if plane is None:
            continue
        beyond = side * (along - plane)
        neighbours |= solid & ((column & (beyond > 1.0)) | (beyond > band))
        face = np.zeros(solid.shape, dtype=bool)
        face[-1 if side > 0 else 0] = True
        neighbours |= solid & face
    inner = solid & (along > (discs[-1] if discs[-1] is not None else -np.inf) + band) \
        & (along < (discs[1] if discs[1] is not None else np.inf) - band)
    target = (target | (inner & components.touching(inner | target, target))) & ~neighbours
    markers = np.where(solid, 0, -1).astype(np.int32)
    markers[neighbours] = 2
    markers[target] = 1
    prob_data = np.clip(hs, -200.0, 1000.0) / 1000.0
    with warnings.catch_warnings():
        # the labels are the argmax: probabilities a little outside [0, 1] at tol 1e-3 do not matter
        warnings.filterwarnings("ignore", message="The probability range is outside")
        labels = random_walker(prob_data, markers, beta=WALKER_BETA, mode="cg_j", tol=1e-3)
    region = (labels == 1) & solid
    info = {"separated": True, "axis_zyx": [float(v) for v in levels["axis"]],
            "end_plates_mm": [lo, hi], "disc_planes_mm": {"inferior": discs[-1], "superior": discs[1]},
            "band_mm": float(band)}
    return region, body_index, info
