"""3D Slicer Markups JSON (``.mrk.json``): read and write a vertebra's control points.

Reading keeps the control points of the file's ``Fiducial`` markups, label -> position;
``RAS`` files are converted to LPS (x and y negated), ``um`` coordinates to mm. The errors
and the :class:`~vertebraflow.io.control_points.ControlPoints` result are shared with the
CSV reader through :mod:`vertebraflow.io._points`;
:func:`~vertebraflow.io.control_points.read_points` reads ``.json`` files through
:func:`read_markups`.
"""
from __future__ import annotations

import json
import math
import re

import numpy as np

from vertebraflow.anatomy import short_repr
from vertebraflow.io._points import ControlPointFileError, ControlPoints, ordered_points, read_text
from vertebraflow.io.files import atomic_output

#: Deepest JSON nesting accepted (a Slicer point list is 5 deep).
MAX_JSON_DEPTH = 32

MARKUPS_SCHEMA = ("https://raw.githubusercontent.com/slicer/slicer/master/Modules/Loadable/"
                  "Markups/Resources/Schema/markups-schema-v1.0.3.json#")

# Slicer writes this orientation for each control point of an LPS file (identity in RAS).
_LPS_ORIENTATION = [-1.0, -0.0, -0.0, -0.0, -1.0, -0.0, 0.0, 0.0, 1.0]


_JSON_STRING = re.compile(r'"(?:[^"\\]|\\.)*"')


def _json_depth(text):
    """Deepest nesting of ``[``/``{`` outside strings (vectorised: no Python loop per character)."""
    bare = _JSON_STRING.sub('""', text).encode("utf-8", "replace")
    b = np.frombuffer(bare, dtype=np.uint8)
    step = np.isin(b, (ord("["), ord("{"))).astype(np.int64) - np.isin(b, (ord("]"), ord("}")))
    return int(np.cumsum(step).max(initial=0))


def read_markups(path):
    """Fiducial control points of a 3D Slicer markups JSON file (LPS mm), as :class:`ControlPoints`."""
    text = read_text(path)
    depth = _json_depth(text)
    if depth > MAX_JSON_DEPTH:
        raise ControlPointFileError(f"JSON nested {depth} deep; a markups file is at most {MAX_JSON_DEPTH} deep", path)
    try:
        doc = json.loads(text)
    except RecursionError:   # cannot happen after the depth check; kept as a last guard
        raise ControlPointFileError("JSON nested too deep", path) from None
    except json.JSONDecodeError as exc:
        raise ControlPointFileError(f"invalid JSON: {exc.msg} at line {exc.lineno}, column {exc.colno}",
                                path) from None
    markups = doc.get("markups") if isinstance(doc, dict) else None
    if not isinstance(markups, list):
        raise ControlPointFileError("not a Slicer markups file: no 'markups' list at the top level", path)
    points, locations, found_fiducial = {}, {}, False
    for m, markup in enumerate(markups):
        mwhere = f"markups[{m}]"
        if not isinstance(markup, dict):
            raise ControlPointFileError("markup is not a JSON object", path, mwhere)
        if markup.get("type") != "Fiducial":
            continue  # lines, planes, ROIs... are not landmarks
        found_fiducial = True
        system = markup.get("coordinateSystem", "LPS")  # the schema's default
        if system not in ("LPS", "RAS"):
            raise ControlPointFileError(f"coordinateSystem {short_repr(system)}; expected 'LPS' or 'RAS'", path, mwhere)
        scale = _unit_scale(markup.get("coordinateUnits", "mm"), path, mwhere)
        flip = np.array([-1.0, -1.0, 1.0]) if system == "RAS" else np.ones(3)
        cps = markup.get("controlPoints", [])
        if not isinstance(cps, list):
            raise ControlPointFileError("'controlPoints' is not a list", path, mwhere)
        for j, cp in enumerate(cps):
            where = f"{mwhere}.controlPoints[{j}]"
            if not isinstance(cp, dict):
                raise ControlPointFileError("control point is not a JSON object", path, where)
            name = cp.get("label")
            if not isinstance(name, str) or not name.strip():
                raise ControlPointFileError(f"missing or empty 'label' ({short_repr(name)})", path, where)
            name = name.strip()
            if name in points:
                raise ControlPointFileError(f"label repeated (first at {locations[name]})", path, where, name)
            status = cp.get("positionStatus", "defined")
            if status != "defined":
                raise ControlPointFileError(f"point not placed (positionStatus {short_repr(status)})",
                                            path, where, name)
            pos = cp.get("position")
            if not isinstance(pos, list) or len(pos) != 3:
                raise ControlPointFileError(f"'position' {short_repr(pos)} is not a list of 3 numbers",
                                            path, where, name)
            xyz = [_json_number(v, path, f"{where}.position[{k}]", name) for k, v in enumerate(pos)]
            points[name] = np.array(xyz, dtype=np.float64) * flip * scale
            locations[name] = where
    if not found_fiducial:
        raise ControlPointFileError("no 'Fiducial' markup (point list) in the file", path)
    if not points:
        raise ControlPointFileError("the Fiducial markup has no control points", path)
    return ControlPoints(points, path, locations)


def _json_number(value, path, where, name):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ControlPointFileError(f"value {short_repr(value)} is not a number", path, where, name)
    if not math.isfinite(value):  # json accepts NaN/Infinity literals
        raise ControlPointFileError(f"value {short_repr(value)} is not finite", path, where, name)
    return float(value)


def _unit_scale(units, path, where):
    code = units[0] if isinstance(units, list) and units else units
    if code == "mm":
        return 1.0
    if code == "um":
        return 1e-3
    raise ControlPointFileError(f"coordinateUnits {short_repr(units)}; expected 'mm' or 'um'", path, where)


def write_markups_json(path, points, description=None):
    """Write ``{name: xyz}`` (LPS mm) as a 3D Slicer point list (``.mrk.json``), atomically.

    ``description`` (optional) is stored on every control point, e.g. the subject.
    """
    items = ordered_points(points)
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
