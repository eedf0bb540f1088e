"""The stack of slices: order, geometry problems (all reported together), and the two repairs.

A series is a regular grid only if its slices are distinct, stacked straight along the
slice normal and evenly spaced. :func:`check_stack` finds every way a stack breaks that,
most basic first -- slices at the same position, gantry tilt (the stack sheared: slice
positions drift in-plane as they advance along the normal), uneven gaps -- and refuses
them in one message, each naming the config key that repairs it:

- ``ingest.correct_gantry_tilt`` (:func:`correct_tilt`): each slice is shifted in its
  own plane by its drift, as dcm2niix corrects gantry tilt (``nii_saveNII3Dtilt``):
  linear interpolation between the two neighbouring rows (and columns), the grid widened
  so no voxel is lost, the new voxels set to the darkest value of the series. Unlike
  dcm2niix, the shift is taken from each slice's ImagePositionPatient, not from
  GantryDetectorTilt with vendor-specific sign rules, so it is right whatever the
  vendor. The result is an orthogonal grid on the slice plane's axes; the anatomy stays
  where it was in patient space.
- ``ingest.resample_uneven_slices`` (:func:`resample_uniform`, see ``vertebraflow.io.dicom``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from vertebraflow.io.dicom_header import DicomError

MAX_TILT_DEG = 0.5                   # stacking direction vs. slice normal
GAP_RTOL, GAP_ATOL_MM = 0.01, 0.01   # allowed deviation of a slice gap
TILT_LINE_ATOL_MM = 0.1              # a gantry tilt moves every slice along one line
TILT_METHOD = ("per-slice in-plane shift by the slice's drift from ImagePositionPatient, linear interpolation "
               "between neighbouring rows/columns, grid widened, new voxels = darkest value (as dcm2niix)")


@dataclass
class Stack:
    """Slices sorted along the normal, with what :func:`check_stack` found and allows repairing."""
    files: list
    ipp: np.ndarray                  # (n, 3) positions, sorted
    proj: np.ndarray                 # (n,) positions along the normal
    uneven: bool = False
    tilt_deg: float = 0.0
    drift_px: np.ndarray | None = None   # (n, 2) in-plane drift in (row, column) pixels when tilted
    warnings: list = field(default_factory=list)


def check_stack(folder, files, ipp, normal, row_cos, col_cos, spacing_yx, *, resample_uneven, correct_tilt):
    """Sort slices along ``normal`` and check the stack; a DicomError lists every problem found.

    ``spacing_yx`` is PixelSpacing (dy, dx). Returns a :class:`Stack`; ``uneven`` and
    ``drift_px`` say which repairs the caller applies (only the allowed ones are left).
    """
    if len(files) < 2:
        raise DicomError(f"{folder}: series has {len(files)} slice, expected at least 2 for a volume")
    ipp = np.asarray(ipp, dtype=float)
    proj = ipp @ normal
    order = np.argsort(proj, kind="stable")
    files, ipp, proj = [files[i] for i in order], ipp[order], proj[order]
    stack = Stack(files, ipp, proj)
    problems = []
    gaps = np.diff(proj)

    dup = np.flatnonzero(gaps < GAP_ATOL_MM)
    if dup.size:
        i = dup[0]
        problems.append(f"two slices at the same position {proj[i]:.4f} mm along the normal ({files[i][0].name}, "
                        f"{files[i + 1][0].name}); expected one slice per position")

    tilt = _tilt(stack, normal, row_cos, col_cos, spacing_yx)
    if tilt is not None:
        if tilt["off_line"] is not None:
            problems.append(f"sheared stack whose slice positions do not lie on one line ({tilt['off_line']}); "
                            "neither a gantry tilt nor a straight stack, cannot be corrected")
        elif not correct_tilt:
            problems.append(
                f"gantry tilt / sheared stack, {tilt['deg']:.2f} deg between the slice normal and the stacking "
                f"direction ({files[0][0].name} -> {files[tilt['worst']][0].name}); expected <= {MAX_TILT_DEG} deg "
                "(set ingest: {correct_gantry_tilt: true} to resample the sheared stack onto an orthogonal grid "
                "as dcm2niix does)")
        else:
            stack.drift_px = tilt["drift_px"]
        stack.tilt_deg = tilt["deg"]

    if not dup.size:
        nominal = float(np.median(gaps))
        bad = np.flatnonzero(np.abs(gaps - nominal) > max(GAP_RTOL * nominal, GAP_ATOL_MM))
        if bad.size:
            where = "; ".join(f"{gaps[i]:.4f} mm between {proj[i]:.4f} and {proj[i + 1]:.4f} mm" for i in bad[:8])
            more = f" (and {bad.size - 8} more)" if bad.size > 8 else ""
            if resample_uneven:
                stack.uneven = True
                stack.warnings.append(f"non-uniform slice gaps: {where}{more}; resampling")
            else:
                problems.append(f"non-uniform slice gaps (missing slice or uneven spacing): {where}{more}; expected "
                                f"{nominal:.4f} mm everywhere (set ingest: {{resample_uneven_slices: true}} to "
                                "resample onto a uniform grid instead)")
    if len(problems) == 1:
        raise DicomError(f"{folder}: {problems[0]}")
    if problems:
        raise DicomError(f"{folder}: {len(problems)} geometry problems, most basic first: "
                         + " | ".join(f"({k}) {p}" for k, p in enumerate(problems, 1)))
    return stack


def _tilt(stack, normal, row_cos, col_cos, spacing_yx):
    """The stack's shear: None when within :data:`MAX_TILT_DEG`, else its angle and per-slice drift."""
    along = stack.proj - stack.proj[0]
    drift = stack.ipp - stack.ipp[0] - along[:, None] * normal      # in-plane part of each slice's offset
    moved = along > GAP_ATOL_MM
    if not moved.any():
        return None
    angles = np.degrees(np.arctan2(np.linalg.norm(drift[moved], axis=1), along[moved]))
    if angles.max() <= MAX_TILT_DEG:
        return None
    worst = int(np.flatnonzero(moved)[np.argmax(angles)])
    shear = (along[:, None] * drift).sum(axis=0) / (along ** 2).sum()   # drift per mm along the normal
    off = np.linalg.norm(drift - along[:, None] * shear, axis=1)
    off_line = None
    if off.max() > TILT_LINE_ATOL_MM:
        k = int(np.argmax(off))
        off_line = f"{stack.files[k][0].name} lies {off.max():.3f} mm off the line"
    dy, dx = spacing_yx
    drift_px = np.column_stack([drift @ col_cos / dy, drift @ row_cos / dx])
    return {"deg": float(np.degrees(math.atan(float(np.linalg.norm(shear))))), "worst": worst,
            "off_line": off_line, "drift_px": drift_px, "shear": shear}


def correct_tilt(volume, drift_px):
    """Shift slice ``k`` of ``volume`` (z, y, x) by ``drift_px[k]`` (rows, columns) onto a widened grid.

    Returns ``(corrected, (row0, col0))``: the grid's first row and column in the input's
    pixel units (<= 0), so the corrected origin is ``origin + col0*dx*row_cos + row0*dy*col_cos``.
    Integer volumes are rounded to the nearest value and keep their dtype.
    """
    from scipy import ndimage   # lazy (0.66 s): only a tilted stack needs it; io.dicom imports this module

    drift_px = np.asarray(drift_px, dtype=float)
    lo = np.floor(np.minimum(drift_px.min(axis=0), 0) + 1e-9).astype(int)
    hi = np.ceil(np.maximum(drift_px.max(axis=0), 0) - 1e-9).astype(int)
    n, rows, cols = volume.shape
    shape = (rows + hi[0] - lo[0], cols + hi[1] - lo[1])
    fill = float(volume.min())
    out = np.empty((n,) + shape, dtype=volume.dtype)
    canvas = np.full(shape, fill, dtype=np.float64)
    integral = np.issubdtype(volume.dtype, np.integer)
    for k in range(n):
        canvas[:] = fill
        canvas[-lo[0]:-lo[0] + rows, -lo[1]:-lo[1] + cols] = volume[k]
        shift = np.round(drift_px[k], 6)  # no float noise on whole-pixel shifts
        moved = ndimage.shift(canvas, shift, order=1, mode="constant", cval=fill, prefilter=False)
        out[k] = np.rint(moved) if integral else moved
    return out, (int(lo[0]), int(lo[1]))


def resample_uniform(volume, positions):
    """Resample slices at increasing ``positions`` (mm) onto a uniform grid.

    The grid runs from the first to the last position with a step close to the
    median gap (``extent / round(extent / median)``, so both ends are on the
    grid). Each grid slice is the linear interpolation of the two original
    slices around it; a grid position within 1 um of an original slice takes
    that slice unchanged. Integer volumes are rounded to the nearest value and
    keep their dtype. Returns ``(new_volume, grid_positions)``.
    """
    positions = np.asarray(positions, dtype=float)
    extent = positions[-1] - positions[0]
    steps = max(1, int(round(extent / float(np.median(np.diff(positions))))))
    grid = positions[0] + extent * np.arange(steps + 1) / steps
    grid[-1] = positions[-1]
    out = np.empty((len(grid),) + volume.shape[1:], dtype=volume.dtype)
    for k, z in enumerate(grid):
        near = int(np.argmin(np.abs(positions - z)))
        if abs(positions[near] - z) < 1e-3:
            out[k] = volume[near]
            continue
        j = min(max(int(np.searchsorted(positions, z, side="right")) - 1, 0), len(positions) - 2)
        t = round(float((z - positions[j]) / (positions[j + 1] - positions[j])), 6)  # 1e-6: no float noise at .5
        value = (1.0 - t) * volume[j].astype(np.float64) + t * volume[j + 1].astype(np.float64)
        out[k] = np.rint(value) if np.issubdtype(volume.dtype, np.integer) else value
    return out, grid
