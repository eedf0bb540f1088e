"""Read and write the six control points (landmarks) of a vertebra.

Two formats, chosen by the file name:

* CSV (``.csv``; ``.tsv`` with tabs): a header row with ``landmark,x,y,z`` and one
  row per landmark, patient mm, LPS. A *paired* file such as
  ``data/control_points/paper_subject1.csv`` (``landmark,initial_x,...,final_z``)
  holds both point sets; read it with :func:`read_point_pairs` or with
  ``read_points(path, prefix="initial_")``.
* 3D Slicer Markups JSON (``.mrk.json`` or ``.json``): the control points of the
  file's ``Fiducial`` markups, label -> position. ``RAS`` files are converted to
  LPS (x and y negated); ``um`` coordinates are converted to mm.

Points come back as a :class:`Landmarks` dict ``{name: np.array([x, y, z])}`` (LPS,
mm) that also remembers its file and where each point is in it, so that later
checks (:mod:`vertebraflow.kriging`) can name the file and row of a bad point.

Every problem is a :class:`LandmarkFileError` (a :class:`ControlPointError`, a
``ValueError``) whose message names the file, the row (CSV: the row number a
spreadsheet shows, header = row 1) or control point (JSON:
``markups[i].controlPoints[j]``), and the offending value.

This module depends on numpy only, so the error classes and :data:`LANDMARKS` live
here and :mod:`vertebraflow.kriging` re-exports them (no circular import).
"""
from __future__ import annotations

import csv
import io as _stdio
import json
import math
from pathlib import Path

import numpy as np

from .io import atomic_output

#: The paper's six control points per vertebra, in the order files are written.
LANDMARKS = (
    "endplate_center_front",
    "endplate_center_back",
    "left_pedicle_front",
    "left_pedicle_back",
    "right_pedicle_front",
    "right_pedicle_back",
)

MARKUPS_SCHEMA = ("https://raw.githubusercontent.com/slicer/slicer/master/Modules/Loadable/"
                  "Markups/Resources/Schema/markups-schema-v1.0.3.json#")

# Slicer writes this orientation for each control point of an LPS file (identity in RAS).
_LPS_ORIENTATION = [-1.0, -0.0, -0.0, -0.0, -1.0, -0.0, 0.0, 0.0, 1.0]


class ControlPointError(ValueError):
    """Control points are unusable; the message names the file and row when known.

    Attributes ``path`` (file or ``None``), ``where`` (e.g. ``"row 4"`` or
    ``"markups[0].controlPoints[2]"``, or ``None``) and ``landmark`` (or ``None``).
    """

    def __init__(self, message, path=None, where=None, landmark=None):
        self.path = None if path is None else str(path)
        self.where = where
        self.landmark = landmark
        self.detail = message
        prefix = ", ".join(str(p) for p in (path, where) if p is not None)
        if landmark is not None:
            prefix = f"{prefix} (landmark {landmark!r})" if prefix else f"landmark {landmark!r}"
        super().__init__(f"{prefix}: {message}" if prefix else message)


class LandmarkFileError(ControlPointError):
    """A landmark file cannot be read: missing, malformed, or a bad value in it."""


class Landmarks(dict):
    """``{name: np.array([x, y, z])}`` (LPS mm) plus where each point came from.

    ``path`` is the source file (``None`` if built in memory) and ``locations`` maps
    each name to its place in that file (``"row 3"``, ``"markups[0].controlPoints[1]"``).
    """

    def __init__(self, points=(), path=None, locations=None):
        super().__init__(points)
        self.path = None if path is None else str(path)
        self.locations = dict(locations or {})

    def location(self, name):
        return self.locations.get(name)

    def __reduce__(self):  # keep path/locations through pickling (e.g. multiprocessing)
        return (type(self), (dict(self), self.path, self.locations))


# ------------------------------------------------------------------ reading
def read_points(path, prefix="") -> Landmarks:
    """Landmarks of a CSV/TSV or Slicer markups JSON file, as ``{name: (3,) array}`` LPS mm.

    ``prefix`` selects the coordinate columns of a CSV (``prefix + "x"`` etc.), e.g.
    ``"initial_"`` or ``"final_"`` for a paired file; it must be empty for JSON.
    Raises :class:`LandmarkFileError` naming the file, row/point and value.
    """
    path = Path(path)
    if not path.is_file():
        raise LandmarkFileError("file not found" if not path.exists() else "not a regular file", path)
    kind = _kind(path)
    if kind == "json":
        if prefix:
            raise LandmarkFileError(f"prefix {prefix!r} only applies to CSV files", path)
        return _read_markups(path)
    return _read_csv(path, prefix, delimiter="\t" if kind == "tsv" else ",")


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
    raise LandmarkFileError("unknown landmark file type; expected .csv, .tsv or .mrk.json", path)


def _read_text(path):
    try:
        return path.read_text(encoding="utf-8-sig")  # tolerate a BOM (spreadsheet exports)
    except UnicodeDecodeError as exc:
        raise LandmarkFileError(f"not UTF-8 text ({exc.reason} at byte {exc.start})", path) from None


def _read_csv(path, prefix, delimiter):
    text = _read_text(path)
    rows = list(csv.reader(_stdio.StringIO(text), delimiter=delimiter))
    # Row numbers as a spreadsheet shows them: the i-th line of the file is row i.
    numbered = [(i, [c.strip() for c in r]) for i, r in enumerate(rows, start=1)]
    numbered = [(i, r) for i, r in numbered if any(r) and not r[0].startswith("#")]
    if not numbered:
        raise LandmarkFileError("empty file; expected a header row 'landmark,x,y,z'", path)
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
        raise LandmarkFileError(
            f"header {header!r} lacks column(s) {missing}; expected 'landmark,{','.join(coords)}'"
            f" (a header row is required){hint}", path, f"row {header_row}")
    dup_cols = sorted({h for h in lower if lower.count(h) > 1 and h})
    if dup_cols:
        raise LandmarkFileError(f"header repeats column(s) {dup_cols}", path, f"row {header_row}")
    col = {name: lower.index(name) for name in ["landmark", *coords]}

    points, locations = {}, {}
    for row_no, cells in numbered[1:]:
        where = f"row {row_no}"
        while len(cells) > len(header) and not cells[-1]:
            cells = cells[:-1]
        if len(cells) != len(header):
            raise LandmarkFileError(
                f"has {len(cells)} field(s) but the header has {len(header)}: {delimiter.join(cells)!r}",
                path, where)
        name = cells[col["landmark"]]
        if not name:
            raise LandmarkFileError("empty landmark name", path, where)
        if name in points:
            raise LandmarkFileError(f"landmark repeated (first at {locations[name]})", path, where, name)
        xyz = []
        for c in coords:
            xyz.append(_number(cells[col[c]], path, f"{where}, column {c!r}", name))
        points[name] = np.array(xyz, dtype=np.float64)
        locations[name] = where
    if not points:
        raise LandmarkFileError("no landmark rows after the header", path)
    return Landmarks(points, path, locations)


def _number(value, path, where, name):
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise LandmarkFileError(f"value {value!r} is not a number", path, where, name) from None
    if isinstance(value, bool):
        raise LandmarkFileError(f"value {value!r} is not a number", path, where, name)
    if not math.isfinite(number):
        raise LandmarkFileError(f"value {value!r} is not finite", path, where, name)
    return number


def _read_markups(path):
    try:
        doc = json.loads(_read_text(path))
    except json.JSONDecodeError as exc:
        raise LandmarkFileError(f"invalid JSON: {exc.msg} at line {exc.lineno}, column {exc.colno}",
                                path) from None
    markups = doc.get("markups") if isinstance(doc, dict) else None
    if not isinstance(markups, list):
        raise LandmarkFileError("not a Slicer markups file: no 'markups' list at the top level", path)
    points, locations, found_fiducial = {}, {}, False
    for m, markup in enumerate(markups):
        mwhere = f"markups[{m}]"
        if not isinstance(markup, dict):
            raise LandmarkFileError("markup is not a JSON object", path, mwhere)
        if markup.get("type") != "Fiducial":
            continue  # lines, planes, ROIs... are not landmarks
        found_fiducial = True
        system = markup.get("coordinateSystem", "LPS")  # the schema's default
        if system not in ("LPS", "RAS"):
            raise LandmarkFileError(f"coordinateSystem {system!r}; expected 'LPS' or 'RAS'", path, mwhere)
        scale = _unit_scale(markup.get("coordinateUnits", "mm"), path, mwhere)
        flip = np.array([-1.0, -1.0, 1.0]) if system == "RAS" else np.ones(3)
        cps = markup.get("controlPoints", [])
        if not isinstance(cps, list):
            raise LandmarkFileError("'controlPoints' is not a list", path, mwhere)
        for j, cp in enumerate(cps):
            where = f"{mwhere}.controlPoints[{j}]"
            if not isinstance(cp, dict):
                raise LandmarkFileError("control point is not a JSON object", path, where)
            name = cp.get("label")
            if not isinstance(name, str) or not name.strip():
                raise LandmarkFileError(f"missing or empty 'label' ({name!r})", path, where)
            name = name.strip()
            if name in points:
                raise LandmarkFileError(f"label repeated (first at {locations[name]})", path, where, name)
            status = cp.get("positionStatus", "defined")
            if status != "defined":
                raise LandmarkFileError(f"point not placed (positionStatus {status!r})", path, where, name)
            pos = cp.get("position")
            if not isinstance(pos, list) or len(pos) != 3:
                raise LandmarkFileError(f"'position' {pos!r} is not a list of 3 numbers", path, where, name)
            xyz = [_json_number(v, path, f"{where}.position[{k}]", name) for k, v in enumerate(pos)]
            points[name] = np.array(xyz, dtype=np.float64) * flip * scale
            locations[name] = where
    if not found_fiducial:
        raise LandmarkFileError("no 'Fiducial' markup (point list) in the file", path)
    if not points:
        raise LandmarkFileError("the Fiducial markup has no control points", path)
    return Landmarks(points, path, locations)


def _json_number(value, path, where, name):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise LandmarkFileError(f"value {value!r} is not a number", path, where, name)
    if not math.isfinite(value):  # json accepts NaN/Infinity literals
        raise LandmarkFileError(f"value {value!r} is not finite", path, where, name)
    return float(value)


def _unit_scale(units, path, where):
    code = units[0] if isinstance(units, list) and units else units
    if code == "mm":
        return 1.0
    if code == "um":
        return 1e-3
    raise LandmarkFileError(f"coordinateUnits {units!r}; expected 'mm' or 'um'", path, where)


# ------------------------------------------------------------------ writing
def _ordered(points):
    """(name, xyz) pairs, checked: names non-empty strings, 3 finite coordinates."""
    out = []
    for name, xyz in dict(points).items():
        if not isinstance(name, str) or not name.strip() or name != name.strip() or "\n" in name:
            raise ControlPointError(f"landmark name {name!r} must be a non-empty string without "
                                    "surrounding whitespace")
        arr = np.asarray(xyz, dtype=np.float64)
        if arr.shape != (3,):
            raise ControlPointError(f"position has shape {arr.shape}, expected (3,)", landmark=name)
        if not np.all(np.isfinite(arr)):
            raise ControlPointError(f"position {arr.tolist()} is not finite", landmark=name)
        out.append((name, arr))
    return out


def write_csv(path, points):
    """Write ``{name: xyz}`` (LPS mm) as ``landmark,x,y,z`` CSV, atomically, exact round trip."""
    items = _ordered(points)
    buf = _stdio.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["landmark", "x", "y", "z"])
    for name, xyz in items:
        writer.writerow([name, *(repr(float(v)) for v in xyz)])  # shortest exact repr
    with atomic_output(path) as tmp:
        tmp.write_text(buf.getvalue())


def write_markups_json(path, points, description=None):
    """Write ``{name: xyz}`` (LPS mm) as a 3D Slicer point list (``.mrk.json``), atomically.

    ``description`` (optional) is stored on every control point, e.g. the subject.
    """
    items = _ordered(points)
    control_points = [{
        "id": str(i),
        "label": name,
        "description": description or "",
        "associatedNodeID": "",
        "position": [float(v) for v in xyz],
        "orientation": list(_LPS_ORIENTATION),
        "selected": True,
        "locked": False,
        "visibility": True,
        "positionStatus": "defined",
    } for i, (name, xyz) in enumerate(items, start=1)]
    doc = {
        "@schema": MARKUPS_SCHEMA,
        "markups": [{
            "type": "Fiducial",
            "coordinateSystem": "LPS",
            "coordinateUnits": "mm",
            "locked": False,
            "fixedNumberOfControlPoints": False,
            "labelFormat": "%N-%d",
            "lastUsedControlPointNumber": len(control_points),
            "controlPoints": control_points,
            "measurements": [],
        }],
    }
    with atomic_output(path) as tmp:
        tmp.write_text(json.dumps(doc, indent=4) + "\n")
