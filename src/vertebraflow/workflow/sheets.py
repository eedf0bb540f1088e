"""Sample sheets: read a TSV, validate every row against its JSON schema, refuse up front.

All problems of a sheet are collected and raised together in one :class:`SheetError`,
each naming the sheet, the row (1-based data row, as a spreadsheet shows it: header is
row 1) and the column, so a user fixes the whole sheet in one go before any job runs.
"""
from __future__ import annotations

import csv
import io as _stdio
import math
import re
from pathlib import Path

import jsonschema
import numpy as np
import SimpleITK as sitk
import yaml

from vertebraflow.io.files import read_image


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


def _row_of(problem):
    match = re.match(r"row (\d+)\b", problem)
    return int(match.group(1)) if match else 0


def raise_problems(path, problems):
    """Raise one :class:`SheetError` listing ``problems``, those of the sheet first, then row by row."""
    problems = sorted(problems, key=_row_of)
    if problems:
        raise SheetError(f"sheet {path} has {len(problems)} problem(s):\n  - " + "\n  - ".join(problems))


def describe(row):
    """How a problem names its row: the spreadsheet row number and its subject and/or level."""
    names = [row[key] for key in ("subject", "level") if isinstance(row.get(key), str)]
    return f"row {row['_row']}" + (f" ({', '.join(names)})" if names else "")


def read_table(path):
    """``(header, [(row number, cells)], problems)`` of a TSV sheet, each cell a stripped string.

    The csv module rather than pandas: a row with too many or too few cells, an unclosed
    quote or a byte that is not UTF-8 becomes a problem naming its row, not a parser
    exception naming nothing. Rows are numbered as a spreadsheet shows them (header = 1).
    """
    try:
        text = Path(path).read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        line = Path(path).read_bytes()[:exc.start].count(b"\n") + 1
        return [], [], [f"row {line}: not UTF-8 text ({exc.reason}); save the sheet as UTF-8"]
    reader = csv.reader(_stdio.StringIO(text, newline=""), delimiter="\t", strict=True)
    records, problems = [], []
    try:
        for cells in reader:
            records.append((len(records) + 1, [c.strip() for c in cells]))
    except csv.Error as exc:
        problems.append(f"row {reader.line_num}: {exc} (an unclosed quote?); rows from there on are not read")
    records = [(i, cells) for i, cells in records if any(cells)]
    if not records:
        return [], [], problems + ["the sheet is empty; expected a header row of column names"]
    (_, header), body = records[0], records[1:]
    while header and not header[-1]:
        header = header[:-1]
    repeated = sorted({c for c in header if header.count(c) > 1})
    if repeated:
        problems.append(f"header repeats column(s) {repeated}")
    rows = []
    for i, cells in body:
        while len(cells) > len(header) and not cells[-1]:
            cells = cells[:-1]
        where = describe({k: v for k, v in zip(header, cells) if v} | {"_row": i})
        if len(cells) > len(header):
            problems.append(f"{where}: {len(cells)} cells but the header has {len(header)} columns "
                            f"({', '.join(header)}); extra cells {cells[len(header):]}")
        bad = [h for h, c in zip(header, cells) if "\0" in c or "\n" in c or "\r" in c]
        problems += [f"{where}, column {h!r}: the cell holds a NUL or line break" for h in bad]
        rows.append((i, cells + [""] * (len(header) - len(cells))))
    return header, rows, problems


def read_rows(path, schema_path, id_column):
    """Rows of a TSV sheet and the list of its problems (row, subject or level, column, message)."""
    path = Path(path)
    if not path.is_file():
        raise SheetError(f"sheet {path}: file not found")
    schema = _load_schema(schema_path)
    header, records, problems = read_table(path)
    validator = jsonschema.Draft202012Validator(schema)
    rows, seen = [], {}
    unknown = [c for c in header if c not in schema.get("properties", {})]
    if unknown:
        problems.append(f"unknown column(s) {unknown}; expected some of {list(schema['properties'])}")
    for i, cells in records:
        row = _typed_row(dict(zip(header, cells)), schema) | {"_row": i}
        where = f"row {i} ({id_column}={row[id_column]!r})" if id_column in row else describe(row)
        for err in sorted(validator.iter_errors({k: v for k, v in row.items() if k != "_row"}),
                          key=lambda e: list(e.path)):
            column = ".".join(str(p) for p in err.path) or _missing_column(err)
            problems.append(f"{where}, column {column!r}: {err.message}")
        ident = row.get(id_column)
        if ident is not None:
            if ident in seen:
                problems.append(f"{where}: duplicate {id_column} {ident!r} (first at row {seen[ident]})")
            seen.setdefault(ident, i)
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
                problems.append(f"{describe(row)}, column {column!r}: {what} {value!r} not found")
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
                problems.append(f"{describe(row)}, column 'seed_mm': {row['seed_mm']!r} must be "
                                "three finite numbers x,y,z (mm, LPS)")
            else:
                row["seed_mm"] = seed
        if "crop_mm" in row:
            box, problem = parse_crop_box(row["crop_mm"])
            if problem:
                problems.append(f"{describe(row)}, column 'crop_mm': {problem}")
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
    problems, cache = [], {}
    for row in rows:
        lm = row.get("label_map")
        if lm is None or not isinstance(row.get("label"), int) or not Path(lm).is_file():
            continue
        if lm not in cache:
            try:
                # GetArrayFromImage copies: a view into the temporary image would read freed memory
                cache[lm] = set(np.unique(sitk.GetArrayFromImage(read_image(lm))).tolist())
            except (RuntimeError, ValueError) as exc:
                problems.append(f"{describe(row)}, column 'label_map': cannot read {lm!r}: {exc}")
                cache[lm] = None
                continue
        if cache[lm] is not None and row["label"] not in cache[lm]:
            labels = sorted(v for v in cache[lm] if v)
            problems.append(f"{describe(row)}, column 'label': label {row['label']} is not in "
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
        subject, level, points = row.get("subject"), row.get("level"), row.get("control_points")
        if not all(isinstance(v, str) for v in (subject, level, points)):
            continue  # a blank or malformed cell: the schema check above names it
        if level not in levels:
            problems.append(f"{describe(row)}, column 'level': unknown level {level!r}; "
                            f"the vertebrae sheet has {sorted(levels)}")
        key = (subject, level)
        if key in seen:
            problems.append(f"{describe(row)}: duplicate subject {subject!r} level {level!r} "
                            f"(first at row {seen[key]})")
        seen.setdefault(key, row["_row"])
        subjects.setdefault(subject, {})[level] = points
    raise_problems(path, problems)
    return subjects
