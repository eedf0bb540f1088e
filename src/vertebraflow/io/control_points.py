"""Read and write the control points (landmarks) of a vertebra.

Two formats, chosen by the file name:

* CSV (``.csv``; ``.tsv`` with tabs): a header row with ``landmark,x,y,z`` and one
  row per landmark, patient mm, LPS. A *paired* file such as
  ``data/control_points/paper_subject1.csv`` (``landmark,initial_x,...,final_z``)
  holds both point sets; read it with :func:`read_point_pairs` or with
  ``read_points(path, prefix="initial_")``.
* 3D Slicer Markups JSON (``.mrk.json`` or ``.json``): the control points of the
  file's ``Fiducial`` markups, label -> position (:mod:`vertebraflow.io.markups`).

Names (:mod:`vertebraflow.anatomy`): the six stereo-radiographic points
:data:`~vertebraflow.anatomy.CONTROL_POINTS` and the optional :data:`~vertebraflow.anatomy.EXTENDED`
ones.  Files written with the reference paper's names (front/back of the end plate centre
and of each pedicle) are read through :data:`~vertebraflow.anatomy.PAPER_NAMES`:
*front* is the superior and *back* the inferior point (the paper's end plate
"front/back" are 64.7 units apart, each pedicle's 40-41, and each pedicle "front"
shares the x of the end plate "front": superior/inferior pairs, not anterior/posterior
ones), and the paper's *left* pedicle is the patient's *right*: a proper similarity
(rotation, scale, translation) fits the paper's initial points onto our detected
points of L1-L5 with RMS 5.1-6.2 mm when left and right are swapped, but only a
reflection fits them (14.3-15.1 mm for any rotation) when they are not
(``tests/test_control_points_io.py``).  A file may not mix the two naming schemes.

Points come back as a :class:`ControlPoints` dict ``{name: np.array([x, y, z])}`` (LPS,
mm) that also remembers its file and where each point is in it, so that later
checks (:mod:`vertebraflow.personalisation.kriging`) can name the file and row of a bad point.

Every problem is a :class:`ControlPointFileError` (a :class:`~vertebraflow.anatomy.ControlPointError`, a
``ValueError``) whose one-line message names the file, the row (CSV: the row number a
spreadsheet shows, header = row 1) or control point (JSON:
``markups[i].controlPoints[j]``), and the offending value (shortened to
:data:`~vertebraflow.anatomy.MAX_VALUE_CHARS` characters).  Files larger than :data:`MAX_FILE_BYTES`, JSON
nested deeper than :data:`~vertebraflow.io.markups.MAX_JSON_DEPTH` and files with more than
:data:`MAX_POINTS` points are refused before they are parsed.

The result and the file error are shared with the markups reader (:mod:`vertebraflow.io._points`).
"""
from __future__ import annotations

import csv
import io as _stdio
import math
from pathlib import Path

import numpy as np

from vertebraflow.anatomy import PAPER_NAMES, short_repr
from vertebraflow.io._points import ControlPointFileError, ControlPoints, ordered_points, read_text
from vertebraflow.io.files import atomic_output
from vertebraflow.io.markups import read_markups

#: Control point files larger than this are refused unread (a file of 21 points is ~2 KB).
MAX_FILE_BYTES = 4 * 1024 * 1024
#: Most points accepted in one file.
MAX_POINTS = 1000


# ------------------------------------------------------------------ reading
def read_points(path, prefix="") -> ControlPoints:
    """ControlPoints of a CSV/TSV or Slicer markups JSON file, as ``{name: (3,) array}`` LPS mm.

    ``prefix`` selects the coordinate columns of a CSV (``prefix + "x"`` etc.), e.g.
    ``"initial_"`` or ``"final_"`` for a paired file; it must be empty for JSON.
    Raises :class:`ControlPointFileError` naming the file, row/point and value.
    """
    path = Path(path)
    if not path.is_file():
        raise ControlPointFileError("file not found" if not path.exists() else "not a regular file", path)
    kind = _kind(path)
    size = path.stat().st_size
    if size > MAX_FILE_BYTES:
        raise ControlPointFileError(f"file of {size:,} bytes is larger than the {MAX_FILE_BYTES:,} bytes a control "
                                f"point file may have (a few hundred bytes per point)", path)
    if kind == "json":
        if prefix:
            raise ControlPointFileError(f"prefix {prefix!r} only applies to CSV files", path)
        points = read_markups(path)
    else:
        points = _read_csv(path, prefix, delimiter="\t" if kind == "tsv" else ",")
    if len(points) > MAX_POINTS:
        raise ControlPointFileError(f"{len(points)} points; at most {MAX_POINTS} are accepted", path)
    return _paper_names(points)


def _paper_names(points):
    """Rename the paper's front/back names to ours (:data:`PAPER_NAMES`); refuse a mix of both."""
    old = [n for n in points if n in PAPER_NAMES]
    if not old:
        return points
    clash = [n for n in old if PAPER_NAMES[n] in points]
    if clash:
        n = clash[0]
        raise ControlPointFileError(f"has both the paper's name {n!r} and ours {PAPER_NAMES[n]!r} (the paper's "
                                f"name means ours); use one naming scheme", points.path, points.location(n), n)
    renamed = {PAPER_NAMES.get(n, n): p for n, p in points.items()}
    locations = {PAPER_NAMES.get(n, n): w for n, w in points.locations.items()}
    return ControlPoints(renamed, points.path, locations, {PAPER_NAMES[n]: n for n in old})


def read_point_pairs(path):
    """(initial, final) landmarks of a paired CSV (``landmark,initial_x..z,final_x..z``)."""
    return read_points(path, prefix="initial_"), read_points(path, prefix="final_")


def _kind(path):
    name = path.name.lower()
    if name.endswith(".json"):
        return "json"
    if name.endswith(".csv"):
        return "csv"
    if name.endswith(".tsv"):
        return "tsv"
    raise ControlPointFileError("unknown landmark file type; expected .csv, .tsv or .mrk.json", path)


def _read_csv(path, prefix, delimiter):
    text = read_text(path)
    rows = list(csv.reader(_stdio.StringIO(text), delimiter=delimiter))
    # Row numbers as a spreadsheet shows them: the i-th line of the file is row i.
    numbered = [(i, [c.strip() for c in r]) for i, r in enumerate(rows, start=1)]
    numbered = [(i, r) for i, r in numbered if any(r) and not r[0].startswith("#")]
    if not numbered:
        raise ControlPointFileError("empty file; expected a header row 'landmark,x,y,z'", path)
    header_row, header = numbered[0]
    while header and not header[-1]:  # spreadsheet exports may pad rows with empty cells
        header = header[:-1]
    lower = [h.lower() for h in header]
    coords = [f"{prefix}{a}" for a in "xyz"]
    missing = [c for c in ["landmark", *coords] if c not in lower]
    if missing:
        hint = ""
        if not prefix and "initial_x" in lower:
            hint = "; this is a paired file: use read_point_pairs() or prefix='initial_'/'final_'"
        raise ControlPointFileError(
            f"header {short_repr(header)} lacks column(s) {missing}; expected 'landmark,{','.join(coords)}'"
            f" (a header row is required){hint}", path, f"row {header_row}")
    dup_cols = sorted({h for h in lower if lower.count(h) > 1 and h})
    if dup_cols:
        raise ControlPointFileError(f"header repeats column(s) {dup_cols}", path, f"row {header_row}")
    col = {name: lower.index(name) for name in ["landmark", *coords]}

    points, locations = {}, {}
    for row_no, cells in numbered[1:]:
        where = f"row {row_no}"
        while len(cells) > len(header) and not cells[-1]:
            cells = cells[:-1]
        if len(cells) != len(header):
            raise ControlPointFileError(
                f"has {len(cells)} field(s) but the header has {len(header)}: {short_repr(delimiter.join(cells))}",
                path, where)
        name = cells[col["landmark"]]
        if not name:
            raise ControlPointFileError("empty landmark name", path, where)
        if name in points:
            raise ControlPointFileError(f"landmark repeated (first at {locations[name]})", path, where, name)
        xyz = []
        for c in coords:
            xyz.append(_number(cells[col[c]], path, f"{where}, column {c!r}", name))
        points[name] = np.array(xyz, dtype=np.float64)
        locations[name] = where
    if not points:
        raise ControlPointFileError("no landmark rows after the header", path)
    return ControlPoints(points, path, locations)


def _number(value, path, where, name):
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ControlPointFileError(f"value {short_repr(value)} is not a number", path, where, name) from None
    if isinstance(value, bool):
        raise ControlPointFileError(f"value {short_repr(value)} is not a number", path, where, name)
    if not math.isfinite(number):
        raise ControlPointFileError(f"value {short_repr(value)} is not finite", path, where, name)
    return number


# ------------------------------------------------------------------ writing
def write_csv(path, points):
    """Write ``{name: xyz}`` (LPS mm) as ``landmark,x,y,z`` CSV, atomically, exact round trip."""
    items = ordered_points(points)
    buf = _stdio.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["landmark", "x", "y", "z"])
    for name, xyz in items:
        writer.writerow([name, *(repr(float(v)) for v in xyz)])  # shortest exact repr
    with atomic_output(path) as tmp:
        tmp.write_text(buf.getvalue())
