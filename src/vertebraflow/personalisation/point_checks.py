"""Checks of a pair of control point sets before a kriging system is built from them.

Which names are used (those both sets give, at least the required ones), and refusals
of unusable points: not finite, out of range, coincident, all on a line or a plane.
Every refusal is a :class:`~vertebraflow.anatomy.ControlPointError` that names the
file and the row (or markups point) of the point at fault, and the name the file used
when it wrote the paper's names (:data:`~vertebraflow.anatomy.PAPER_NAMES`).
"""
from __future__ import annotations

import numpy as np

from vertebraflow.anatomy import ALL_NAMES, ControlPointError

#: Control point coordinates beyond this (mm, 100 m) are refused: no patient frame reaches them,
#: and the kriging system's arithmetic loses all precision long before 1e300.
MAX_COORDINATE_MM = 1e5


class PointSet:
    """Coordinates of one control point set plus where each point came from."""

    def __init__(self, role, coords, names, path=None, locations=None, paper_names=None):
        self.role, self.coords, self.names = role, coords, names
        self.path, self.locations = path, locations or {}
        self.paper_names = paper_names or {}

    def _label(self, name):
        """The name as the file wrote it too, when it used the paper's names."""
        old = self.paper_names.get(name)
        return name if old is None else f"{name}, the file's {old}"

    def error(self, i, message):
        name = self.names[i] if self.names is not None else None
        where = self.locations.get(name) if name is not None else None
        if where is None and self.path is None:
            where = f"point {i}" if name is None else None
        return ControlPointError(f"{self.role} point: {message}", self.path, where,
                                 None if name is None else self._label(name))

    def describe(self, i):
        name = self.names[i] if self.names is not None else None
        where = self.locations.get(name) if name is not None else None
        parts = [p for p in (where, None if name is None else f"landmark {self._label(name)!r}") if p]
        return ", ".join(parts) or f"point {i}"

    def rows(self):
        """'rows 2-7' (or the point names) of the whole set, for messages about all points."""
        where = [self.locations.get(n) for n in (self.names or [])]
        if where and all(w and w.startswith("row ") for w in where):
            nums = sorted(int(w.split()[1]) for w in where)
            return f"rows {nums[0]}-{nums[-1]}" if nums == list(range(nums[0], nums[-1] + 1)) else \
                "rows " + ", ".join(map(str, nums))
        return f"points {', '.join(self.names)}" if self.names else f"{len(self.coords)} points"

    def whole(self, message):
        return ControlPointError(f"{self.role} points: {message}", self.path)


def _from_dict(points, role, names):
    path = getattr(points, "path", None)
    locations = getattr(points, "locations", None) or {}
    rows = []
    for i, n in enumerate(names):
        a = np.asarray(points[n], dtype=np.float64)
        if a.shape != (3,):
            raise PointSet(role, None, names, path, locations).error(i, f"position has shape {a.shape}, expected (3,)")
        rows.append(a)
    return PointSet(role, np.array(rows, dtype=np.float64).reshape(-1, 3), list(names), path, locations,
                     getattr(points, "paper_names", None))


def coerce_pair(initial, final, landmarks):
    """-> (_PointSet initial, _PointSet final) over the names both give (all of ``landmarks`` required).

    Dicts: the names used are those of ``initial`` that ``final`` also has, in
    ``initial``'s order; a name of ``final`` that ``initial`` lacks is refused (naming
    ``final``'s file and row: a typo, or a point the standard model does not have).
    ``landmarks=None`` requires the same names in both.  Arrays: the same length, and
    ``len(landmarks)`` rows in that order when ``landmarks`` is given.
    """
    if isinstance(initial, dict) != isinstance(final, dict):
        raise ControlPointError("initial and final points must both be dicts {name: xyz} or both (N, 3) arrays")
    if isinstance(initial, dict):
        ipath, fpath = getattr(initial, "path", None), getattr(final, "path", None)
        floc = getattr(final, "locations", None) or {}
        unknown = [n for n in final if n not in initial]
        if unknown:
            name = unknown[0]
            have = "the standard model's" if ipath is None else f"{ipath}'s"
            raise ControlPointError(
                f"final point: unknown landmark name{'' if len(unknown) == 1 else 's ' + str(unknown)}; "
                f"{have} landmarks are {list(initial)}", fpath, floc.get(name), name)
        required = list(initial) if landmarks is None else list(landmarks)
        for pts, role, path in ((initial, "initial", ipath), (final, "final", fpath)):
            missing = [n for n in required if n not in pts]
            if missing:
                loc = getattr(pts, "locations", None) or {}
                odd = [n for n in pts if n not in ALL_NAMES]
                hint = (f"; names we do not know: {odd}" + (f" ({loc[odd[0]]})" if odd[0] in loc else "")
                        if odd else "")
                raise ControlPointError(f"{role} points: missing landmark(s) {missing}; "
                                        f"need at least {required}{hint}", path)
        # the required names first (in their order), then the others both give
        names = [n for n in required if n in final] + [n for n in initial if n in final and n not in required]
        return _from_dict(initial, "initial", names), _from_dict(final, "final", names)
    sets = []
    for pts, role in ((initial, "initial"), (final, "final")):
        coords = np.asarray(pts, dtype=np.float64)
        if coords.ndim != 2 or coords.shape[1] != 3:
            raise ControlPointError(f"{role} points: array of shape {coords.shape}, expected (N, 3)")
        if landmarks is not None and len(coords) != len(landmarks):
            raise ControlPointError(f"{role} points: {len(coords)} given, expected {len(landmarks)} "
                                    f"({list(landmarks)})")
        sets.append(PointSet(role, coords, None if landmarks is None else list(landmarks)))
    if len(sets[0].coords) != len(sets[1].coords):
        raise ControlPointError(f"{len(sets[0].coords)} initial but {len(sets[1].coords)} final points")
    return sets[0], sets[1]


def check_points(ps: PointSet, tol):
    x = ps.coords
    bad = np.flatnonzero(~np.all(np.isfinite(x), axis=1))
    if len(bad):
        i = int(bad[0])
        raise ps.error(i, f"position {x[i].tolist()} is not finite")
    far = np.flatnonzero(np.abs(x).max(axis=1) > MAX_COORDINATE_MM)
    if len(far):
        i = int(far[0])
        raise ps.error(i, f"position {x[i].tolist()} is out of range: coordinates must be within "
                          f"+-{MAX_COORDINATE_MM:g} mm (patient mm, LPS)")
    dist = np.sqrt(((x[:, None, :] - x[None, :, :]) ** 2).sum(-1))
    iu = np.triu_indices(len(x), k=1)
    close = np.flatnonzero(dist[iu] <= tol)
    if len(close):
        i, j = int(iu[0][close[0]]), int(iu[1][close[0]])
        raise ps.error(j, f"position {x[j].tolist()} coincides with {ps.describe(i)} "
                          f"(distance {dist[i, j]:.3g} mm <= {tol:g} mm): two landmarks at one place")


def check_flat(ps: PointSet, tol, why):
    """Refuse a set whose points all lie on a line or a plane (within ``tol`` mm)."""
    x = ps.coords
    n = len(x)
    centred = x - x.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    off_line = np.linalg.norm(centred - np.outer(centred @ vt[0], vt[0]), axis=1).max()
    if off_line <= tol:
        raise ps.whole(f"all {n} points ({ps.rows()}) are collinear (max distance to their line "
                       f"{off_line:.3g} mm); {why}")
    if len(vt) < 3:
        raise ps.whole(f"only {n} points ({ps.rows()}): they always lie in a plane; {why}")
    off_plane = np.abs(centred @ vt[2]).max()
    if off_plane <= tol:
        raise ps.whole(f"all {n} points ({ps.rows()}) are coplanar (max distance to their plane "
                       f"{off_plane:.3g} mm); {why}" + (" (rank 3 < 4)" if ps.role == "initial" else ""))
