"""Sample sheets: read a TSV, validate every row against its JSON schema, refuse up front.

All problems of a sheet are collected and raised together in one :class:`SheetError`,
each naming the sheet, the row (1-based data row, as a spreadsheet shows it: header is
row 1) and the column, so a user fixes the whole sheet in one go before any job runs.
"""
from __future__ import annotations

import math
from pathlib import Path

import jsonschema
import pandas as pd
import yaml


CROP_NAMES = ("xmin", "xmax", "ymin", "ymax", "zmin", "zmax")


class SheetError(ValueError):
    """A sample sheet is invalid; the message lists every problem found."""


def _load_schema(schema_path):
    return yaml.safe_load(Path(schema_path).read_text())


def _typed_row(row: dict, schema: dict) -> dict:
    """Drop empty cells and convert cells to the types the schema asks for."""
    out = {}
    for key, value in row.items():
        value = value.strip() if isinstance(value, str) else value
        if value == "" or value is None:
            continue
        kind = schema.get("properties", {}).get(key, {}).get("type")
        if kind == "integer":
            try:
                value = int(value)
            except ValueError:
                pass  # left as a string: the schema check reports it with the column name
        elif kind == "number":
            try:
                value = float(value)
            except ValueError:
                pass
        out[key] = value
    return out


def raise_problems(path, problems):
    if problems:
        raise SheetError(f"sheet {path} has {len(problems)} problem(s):\n  - " + "\n  - ".join(problems))


def read_rows(path, schema_path, id_column):
    """Rows of a TSV sheet and the list of its schema problems (row, column, message)."""
    path = Path(path)
    if not path.is_file():
        raise SheetError(f"sheet {path}: file not found")
    schema = _load_schema(schema_path)
    table = pd.read_csv(path, sep="\t", dtype=str, keep_default_na=False, comment=None)
    validator = jsonschema.Draft202012Validator(schema)
    problems, rows, seen = [], [], {}
    unknown = [c for c in table.columns if c not in schema.get("properties", {})]
    if unknown:
        problems.append(f"unknown column(s) {unknown}; expected some of {list(schema['properties'])}")
    for i, raw in enumerate(table.to_dict("records"), start=2):
        row = _typed_row(raw, schema)
        where = f"row {i}" + (f" ({id_column}={row[id_column]!r})" if id_column in row else "")
        for err in sorted(validator.iter_errors(row), key=lambda e: list(e.path)):
            column = ".".join(str(p) for p in err.path) or _missing_column(err)
            problems.append(f"{where}, column {column!r}: {err.message}")
        ident = row.get(id_column)
        if ident is not None:
            if ident in seen:
                problems.append(f"{where}: duplicate {id_column} {ident!r} (first at row {seen[ident]})")
            seen.setdefault(ident, i)
        row["_row"] = i
        rows.append(row)
    if not rows and not problems:
        problems.append("the sheet has no rows")
    return rows, problems


def _missing_column(err):
    if err.validator in ("required", "dependentRequired"):
        return err.message.split("'")[1] if "'" in err.message else err.validator
    return "(row)"


def check_files(rows, sheet_path, columns, kind="path"):
    """Problems for sheet cells naming files or folders that do not exist."""
    problems = []
    for row in rows:
        for column, want_dir in columns.items():
            value = row.get(column)
            if value is None:
                continue
            p = Path(value)
            ok = p.is_dir() if want_dir else p.is_file()
            if not ok:
                what = "folder" if want_dir else "file"
                problems.append(f"row {row['_row']} ({row.get('level', row.get('subject'))}), column {column!r}: "
                                f"{what} {value!r} not found")
    return problems


def load_vertebrae(path, schema_path):
    """The standard-model sheet, validated; returns {level: row}.

    Beyond the schema: its DICOM folder and label map must exist and the label must be
    in the map.  A row with neither a label map nor a crop box takes the whole series
    (one vertebra alone in the scan, the paper's cadaveric case).
    """
    rows, problems = read_rows(path, schema_path, "level")
    problems += check_files(rows, path, {"dicom": True, "label_map": False, "landmarks": False})
    for row in rows:
        if "seed_mm" in row:
            seed = _numbers(row["seed_mm"])
            if seed is None or len(seed) != 3:
                problems.append(f"row {row['_row']} ({row['level']}), column 'seed_mm': {row['seed_mm']!r} must be "
                                "three finite numbers x,y,z (mm, LPS)")
            else:
                row["seed_mm"] = seed
        if "crop_mm" in row:
            box, problem = parse_crop_box(row["crop_mm"])
            if problem:
                problems.append(f"row {row['_row']} ({row['level']}), column 'crop_mm': {problem}")
            else:
                row["crop_mm"] = box
    problems += _check_labels_present(rows)
    raise_problems(path, problems)
    return {row["level"]: row for row in rows}


def _numbers(text):
    """Comma-separated finite numbers, or None."""
    try:
        values = [float(v) for v in str(text).split(",")]
    except ValueError:
        return None
    return values if all(math.isfinite(v) for v in values) else None

def parse_crop_box(text):
    """``(box, None)`` for six finite numbers with min < max per axis, else ``(None, problem)``.

    The cell is ``xmin,xmax,ymin,ymax,zmin,zmax`` in patient mm (LPS). Parsed here, not by
    a schema pattern: a pattern like ``-?[0-9.]+`` also accepts ``...`` and ``1.2.3``.
    """
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != 6:
        return None, f"{text!r} has {len(parts)} value(s); expected six numbers xmin,xmax,ymin,ymax,zmin,zmax (mm, LPS)"
    box = []
    for name, part in zip(CROP_NAMES, parts):
        try:
            value = float(part)
        except ValueError:
            return None, f"{name} {part!r} in {text!r} is not a number; expected six numbers xmin,xmax,ymin,ymax,zmin,zmax"
        if not math.isfinite(value):
            return None, f"{name} {part!r} in {text!r} is not a finite number"
        box.append(value)
    bad = [axis for axis, (lo, hi) in zip("xyz", zip(box[0::2], box[1::2])) if not lo < hi]
    if bad:
        return None, (f"{text!r} must be xmin<xmax, ymin<ymax, zmin<zmax (mm, LPS); not so for "
                      + ", ".join(bad))
    return box, None


def _check_labels_present(rows):
    import numpy as np
    import SimpleITK as sitk

    problems, cache = [], {}
    for row in rows:
        lm = row.get("label_map")
        if lm is None or not isinstance(row.get("label"), int) or not Path(lm).is_file():
            continue
        if lm not in cache:
            try:
                # GetArrayFromImage copies: a view into the temporary ReadImage(lm) would read freed memory
                cache[lm] = set(np.unique(sitk.GetArrayFromImage(sitk.ReadImage(lm))).tolist())
            except RuntimeError as exc:
                problems.append(f"row {row['_row']} ({row['level']}), column 'label_map': cannot read {lm!r}: {exc}")
                cache[lm] = None
                continue
        if cache[lm] is not None and row["label"] not in cache[lm]:
            labels = sorted(v for v in cache[lm] if v)
            problems.append(f"row {row['_row']} ({row['level']}), column 'label': label {row['label']} is not in "
                            f"{lm!r} (it holds {labels})")
    return problems


def load_subjects(path, schema_path, levels):
    """The subject sheet, validated; returns {subject: {level: control_points path}}.

    Each (subject, level) pair appears once, its level has a standard model in the
    vertebrae sheet and its control-point file exists.
    """
    rows, problems = read_rows(path, schema_path, id_column=None)
    problems = [p for p in problems if p != "the sheet has no rows"]  # standard models only
    problems += check_files(rows, path, {"control_points": False})
    subjects, seen = {}, {}
    for row in rows:
        subject, level = row.get("subject"), row.get("level")
        if subject is None or level is None:
            continue
        if level not in levels:
            problems.append(f"row {row['_row']} ({subject}), column 'level': unknown level {level!r}; "
                            f"the vertebrae sheet has {sorted(levels)}")
        key = (subject, level)
        if key in seen:
            problems.append(f"row {row['_row']}: duplicate subject {subject!r} level {level!r} "
                            f"(first at row {seen[key]})")
        seen.setdefault(key, row["_row"])
        subjects.setdefault(subject, {})[level] = row["control_points"]
    raise_problems(path, problems)
    return subjects
