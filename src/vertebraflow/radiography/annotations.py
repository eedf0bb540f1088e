"""Read a subject's annotations: CSV ``level,landmark,view,u,v[,sigma_px]``, one marked point
per row (``u`` the column, ``v`` the row in pixels, (0, 0) the centre of the top-left pixel).

Refused, naming the file and row: a missing column, an unknown view, a non-number, a
non-positive ``sigma_px``, an unknown landmark name, and a landmark marked twice in
one view.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

from vertebraflow.anatomy import CONTROL_POINTS, EXTENDED
from vertebraflow.radiography.errors import RadiographError

VIEWS = ("frontal", "lateral")
COLUMNS = ("level", "landmark", "view", "u", "v")


def read_annotations(path, default_sigma_px):
    """``{(level, landmark): {view: {"uv": (u, v), "sigma": s, "row": i}}}`` in file order; ``sigma`` is the
    row's ``sigma_px`` or ``default_sigma_px`` (config ``radiography.sigma_px``)."""
    path = Path(path)
    if not path.is_file():
        raise RadiographError(f"annotations file {path} not found")
    out = {}
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        missing = [c for c in COLUMNS if c not in (reader.fieldnames or [])]
        if missing:
            raise RadiographError(f"{path}: missing column(s) {missing}; expected level,landmark,view,u,v[,sigma_px]")
        for row in reader:
            i = reader.line_num  # the file's line, as a spreadsheet numbers it (blank lines counted)
            key, view, mark = _parse_row(path, i, row, default_sigma_px)
            marks = out.setdefault(key, {})
            if view in marks:
                raise RadiographError(f"{path}, row {i}: {key[1]} of {key[0]} is marked twice in the {view} view "
                                      f"(first at row {marks[view]['row']})")
            marks[view] = mark
    if not out:
        raise RadiographError(f"{path}: no annotations")
    return out


def _parse_row(path, i, row, default_sigma_px):
    where = f"{path}, row {i}"
    level, landmark, view = (str(row.get(k) or "").strip() for k in ("level", "landmark", "view"))
    if not level:
        raise RadiographError(f"{where}: empty level")
    if landmark not in CONTROL_POINTS + EXTENDED:
        raise RadiographError(f"{where}: unknown landmark {landmark!r}; expected one of {list(CONTROL_POINTS)} "
                              "or the extended set (vertebraflow.anatomy.EXTENDED)")
    if view not in VIEWS:
        raise RadiographError(f"{where}: view {view!r} must be one of {list(VIEWS)}")
    uv = tuple(_number(where, row, k) for k in ("u", "v"))
    sigma = default_sigma_px
    if str(row.get("sigma_px") or "").strip():
        sigma = _number(where, row, "sigma_px")
        if sigma <= 0:
            raise RadiographError(f"{where}: sigma_px {row['sigma_px']!r} must be > 0 (pixels)")
    return (level, landmark), view, {"uv": uv, "sigma": sigma, "row": i}


def _number(where, row, key):
    try:
        value = float(row[key])
    except (TypeError, ValueError):
        raise RadiographError(f"{where}: {key} {row.get(key)!r} is not a number") from None
    if not math.isfinite(value):
        raise RadiographError(f"{where}: {key} {row[key]!r} is not a finite number")
    return value


def annotated_levels(path):
    """The levels an annotations file marks (read when the workflow is parsed). Only the
    ``level`` column is read: any other problem of the file fails that subject's
    reconstruction job, not the whole run."""
    path = Path(path)
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        if "level" not in (reader.fieldnames or []):
            raise RadiographError(f"{path}: no 'level' column; expected level,landmark,view,u,v[,sigma_px]")
        levels = {str(row.get("level") or "").strip() for row in reader}
    levels.discard("")
    if not levels:
        raise RadiographError(f"{path}: no annotations")
    return sorted(levels)
