"""One points table for a whole cohort: ``subject, level, landmark, x, y, z`` rows.

A cohort of 10,000 subjects is 300,000 control points; one file per subject and level
(the per-file subject sheet) is 50,000 files. The points table holds them all in one
TSV (``.tsv``) or CSV file, one row per control point, in patient mm. An optional
``coordinate_system`` column says ``LPS`` (the default) or ``RAS`` per row; RAS points
are turned to LPS (x and y negated) on reading.

The table is recognised by its header (:func:`is_points_table`), so the ``subjects``
config key names either sheet. Validation is vectorised (pandas), so 300,000 rows are
checked in about a second, and every problem names its row (the row a spreadsheet shows:
header = row 1) and column. Landmark names are those of control point files
(:data:`~vertebraflow.anatomy.ALL_NAMES`, or the paper's names).
"""
from __future__ import annotations

import functools
import hashlib
from pathlib import Path

import numpy as np

from vertebraflow.anatomy import ALL_NAMES, PAPER_NAMES
from vertebraflow.io.control_points import ControlPoints, read_points

COLUMNS = ("subject", "level", "landmark", "x", "y", "z")
OPTIONAL = ("coordinate_system",)
SYSTEMS = ("LPS", "RAS")
#: problems listed in full before the rest are only counted
MAX_LISTED = 50


class PointsTableError(ValueError):
    """The points table is unusable; the message lists every problem with its row and column."""


def _delimiter(path):
    return "," if Path(path).suffix.lower() == ".csv" else "\t"


def is_points_table(path):
    """True when the file's header holds the points table's columns (``subject ... z``)."""
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            header = fh.readline()
    except OSError:
        return False
    names = {c.strip() for c in header.rstrip("\r\n").split(_delimiter(path))}
    return set(COLUMNS) <= names


@functools.lru_cache(maxsize=4)
def _read(path, mtime_ns):
    import pandas as pd

    return pd.read_csv(path, sep=_delimiter(path), dtype=str, keep_default_na=False)


def read_table(path):
    """The table as strings (cached per process while the file is unchanged)."""
    path = str(path)
    return _read(path, Path(path).stat().st_mtime_ns)


def _codes(column):
    """``(codes, stripped unique values)`` of a string column: checks run on the few unique values."""
    import pandas as pd

    codes, uniques = pd.factorize(column, sort=False)
    return codes, pd.Index(uniques).str.strip()


def _problems(table, coded, xyz, levels, subject_pattern):
    """Every problem of ``table`` as ``row N, column 'c': ...`` lines (``N`` = spreadsheet row).

    ``coded`` holds :func:`_codes` of the text columns, ``xyz`` the coordinates (NaN where not a number).
    """
    import pandas as pd

    problems = []
    extra = [c for c in table.columns if c not in COLUMNS + OPTIONAL]
    if extra:
        problems.append(f"unknown column(s) {extra}; expected {list(COLUMNS)} and optionally {list(OPTIONAL)}")

    def add(bad_rows, column, message):
        for i in np.flatnonzero(bad_rows):
            problems.append(f"row {i + 2}, column {column!r}: {message(table[column].iat[i].strip())}")

    def check(column, is_bad, message):
        codes, uniques = coded[column]
        bad = np.asarray(is_bad(uniques), dtype=bool)
        if bad.any():
            add(bad[codes], column, message)

    known = {"subject": None, "level": set(levels), "landmark": set(ALL_NAMES) | set(PAPER_NAMES),
             "coordinate_system": set(SYSTEMS)}
    for column in ("subject", "level", "landmark"):
        check(column, lambda u: u == "", lambda v: "empty cell")
    check("subject", lambda u: (u != "") & ~u.str.fullmatch(subject_pattern),
          lambda v: f"{v!r} is not a subject id (letters, digits, '_', '.', '-'; no spaces or path separators)")
    check("level", lambda u: (u != "") & ~u.isin(known["level"]),
          lambda v: f"unknown level {v!r}; the vertebrae sheet has {sorted(levels)}")
    check("landmark", lambda u: (u != "") & ~u.isin(known["landmark"]),
          lambda v: f"unknown landmark {v!r}; expected one of {list(ALL_NAMES)}")
    for k, axis in enumerate("xyz"):
        add(~np.isfinite(xyz[:, k]), axis, lambda v: f"{v!r} is not a finite number (mm)" if v else "empty cell")
    if "coordinate_system" in coded:
        check("coordinate_system", lambda u: (u != "") & ~u.str.upper().isin(known["coordinate_system"]),
              lambda v: f"{v!r} is not one of {list(SYSTEMS)}")
    names = coded["landmark"][1].map(lambda n: PAPER_NAMES.get(n, n))
    key = pd.DataFrame({c: coded[c][0] for c in ("subject", "level")} | {"landmark": names[coded["landmark"][0]]})
    dup = key.duplicated(keep="first").to_numpy()
    if dup.any():
        first = {k: i for i, k in reversed(list(enumerate(map(tuple, key.to_numpy()))))}
        for i in np.flatnonzero(dup):
            s_, lv, n = (table["subject"].iat[i].strip(), table["level"].iat[i].strip(), key["landmark"].iat[i])
            problems.append(f"row {i + 2}, column 'landmark': duplicate {n!r} of subject {s_!r} level {lv!r} "
                            f"(first at row {first[tuple(key.iloc[i])] + 2})")
    return problems


def load_points_table(path, levels, subject_pattern=r"[A-Za-z0-9][A-Za-z0-9_.-]*", validate=True):
    """``({subject: {level: path}}, {subject: digest})`` for the table ``path``, validated.

    Subjects and levels keep the table's order of first appearance. The digest of a
    subject changes when any of its rows does (a batch's rerun trigger). With
    ``validate=False`` (a cluster job re-reading a table its main process checked) only
    the mapping is built. Raises :class:`PointsTableError` listing every problem.
    """
    import pandas as pd

    path = Path(path)
    table = read_table(path)
    missing = [c for c in COLUMNS if c not in table.columns]
    if missing:
        raise PointsTableError(f"points table {path}: missing column(s) {missing}; expected {list(COLUMNS)}")
    coded = {c: _codes(table[c]) for c in COLUMNS[:3] + OPTIONAL if c in table}
    xyz = np.stack([pd.to_numeric(table[a], errors="coerce").to_numpy(dtype=float) for a in "xyz"], axis=1)
    if validate:
        problems = _problems(table, coded, xyz, set(levels), subject_pattern)
        if not len(table):
            problems.append("the table has no rows")
        if problems:
            shown = problems[:MAX_LISTED] + ([f"... and {len(problems) - MAX_LISTED} more"]
                                             if len(problems) > MAX_LISTED else [])
            raise PointsTableError(f"points table {path} has {len(problems)} problem(s):\n  - " + "\n  - ".join(shown))
    subjects, digests = {}, {}
    # a row's digest: fixed-key hashes of its (few distinct) names and its coordinates' bits,
    # the same in every process and unchanged by other subjects' rows
    columns = [pd.util.hash_array(np.asarray(uniques, dtype=object))[codes] for codes, uniques in coded.values()]
    rows = np.column_stack(columns + [xyz.view(np.uint64)])
    subject_codes, subject_names = coded["subject"]
    level_codes, level_names = coded["level"]
    order = np.argsort(subject_codes, kind="stable")
    starts = np.flatnonzero(np.diff(subject_codes[order], prepend=-1))
    for code, idx in zip(subject_codes[order][starts], np.split(order, starts[1:])):
        digests[subject_names[code]] = hashlib.sha1(np.ascontiguousarray(rows[idx]).tobytes()).hexdigest()[:16]
    pairs = np.unique(subject_codes.astype(np.int64) * len(level_names) + level_codes, return_index=True)[1]
    for i in np.sort(pairs):   # first appearance order
        subjects.setdefault(subject_names[subject_codes[i]], {})[level_names[level_codes[i]]] = str(path)
    return subjects, digests


def subject_points(path, subject, level):
    """The ``ControlPoints`` (LPS mm) of ``subject``'s ``level`` in the table ``path``."""
    table = read_table(path)
    index = _index(str(path), Path(path).stat().st_mtime_ns)
    rows = index.get((subject, level))
    if rows is None:
        raise PointsTableError(f"points table {path}: no rows for subject {subject!r} level {level!r}")
    points, locations = {}, {}
    system = table["coordinate_system"] if "coordinate_system" in table else None
    for i in rows:
        name = table.at[i, "landmark"].strip()
        name = PAPER_NAMES.get(name, name)
        xyz = np.array([float(table.at[i, a]) for a in "xyz"])
        if system is not None and system.at[i].strip().upper() == "RAS":
            xyz = xyz * np.array([-1.0, -1.0, 1.0])
        points[name] = xyz
        locations[name] = f"row {i + 2}"
    return ControlPoints(points, path=path, locations=locations)


@functools.lru_cache(maxsize=4)
def _index(path, mtime_ns):
    table = read_table(path)
    keys = zip(table["subject"].str.strip(), table["level"].str.strip())
    out = {}
    for i, key in zip(table.index, keys):
        out.setdefault(key, []).append(i)
    return out


def read_subject_points(source, subject, level):
    """A subject level's control points from its file, or from the cohort points table."""
    if is_points_table(source):
        return subject_points(source, subject, level)
    return read_points(source)
