"""What both control-point formats share: the result, the file error, text reading, point checks.

:mod:`vertebraflow.io.control_points` (CSV/TSV, and the public names) and
:mod:`vertebraflow.io.markups` (Slicer JSON) build on this module, so neither imports the other's
internals.
"""
from __future__ import annotations

import numpy as np

from vertebraflow.anatomy import ControlPointError, short_repr


class ControlPointFileError(ControlPointError):
    """A landmark file cannot be read: missing, malformed, or a bad value in it."""


class ControlPoints(dict):
    """``{name: np.array([x, y, z])}`` (LPS mm) plus where each point came from.

    ``path`` is the source file (``None`` if built in memory) and ``locations`` maps
    each name to its place in that file (``"row 3"``, ``"markups[0].controlPoints[1]"``).
    """

    def __init__(self, points=(), path=None, locations=None, paper_names=None):
        super().__init__(points)
        self.path = None if path is None else str(path)
        self.locations = dict(locations or {})
        #: our name -> the paper's name the file used (empty when it used ours)
        self.paper_names = dict(paper_names or {})

    def location(self, name):
        return self.locations.get(name)

    def __reduce__(self):  # keep path/locations through pickling (e.g. multiprocessing)
        return (type(self), (dict(self), self.path, self.locations, self.paper_names))


def read_text(path):
    """The text of a UTF-8 file (a BOM tolerated), or a :class:`ControlPointFileError`."""
    try:
        return path.read_text(encoding="utf-8-sig")  # tolerate a BOM (spreadsheet exports)
    except UnicodeDecodeError as exc:
        raise ControlPointFileError(f"not UTF-8 text ({exc.reason} at byte {exc.start})", path) from None


def ordered_points(points):
    """(name, xyz) pairs, checked: names non-empty strings, 3 finite coordinates."""
    out = []
    for name, xyz in dict(points).items():
        if not isinstance(name, str) or not name.strip() or name != name.strip() or "\n" in name:
            raise ControlPointError(f"landmark name {short_repr(name)} must be a non-empty string without "
                                    "surrounding whitespace")
        arr = np.asarray(xyz, dtype=np.float64)
        if arr.shape != (3,):
            raise ControlPointError(f"position has shape {arr.shape}, expected (3,)", landmark=name)
        if not np.all(np.isfinite(arr)):
            raise ControlPointError(f"position {arr.tolist()} is not finite", landmark=name)
        out.append((name, arr))
    return out
