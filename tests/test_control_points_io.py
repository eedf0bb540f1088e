"""Control point files: CSV and 3D Slicer markups JSON, round trips, RAS->LPS, errors."""
from __future__ import annotations

import json

import jsonschema
import numpy as np
import pytest

from vertebraflow.anatomy import EXTENDED, CONTROL_POINTS, PAPER_NAMES, ControlPointError
from vertebraflow.io.control_points import (
    MAX_FILE_BYTES, ControlPointFileError, ControlPoints, read_point_pairs, read_points, write_csv,
)
from vertebraflow.io.markups import MARKUPS_SCHEMA, MAX_JSON_DEPTH, write_markups_json

from conftest import DATA

PAPER1 = DATA / "control_points" / "paper_subject1.csv"

# The parts of Slicer's markups-schema-v1.0.3.json a point list uses (the published
# schema allows additional properties everywhere; these are its types and enums).
_POINT_LIST_SCHEMA = {
    "type": "object",
    "required": ["@schema", "markups"],
    "properties": {
        "@schema": {"type": "string"},
        "markups": {"type": "array", "items": {
            "type": "object",
            "required": ["type"],
            "properties": {
                "type": {"enum": ["Fiducial", "Line", "Angle", "Curve", "ClosedCurve", "Plane", "ROI"]},
                "coordinateSystem": {"enum": ["LPS", "RAS"]},
                "coordinateUnits": {"enum": ["mm", "um"]},
                "locked": {"type": "boolean"},
                "fixedNumberOfControlPoints": {"type": "boolean"},
                "labelFormat": {"type": "string"},
                "controlPoints": {"type": "array", "items": {
                    "type": "object",
                    "properties": {
                        "id": {"type": "string"},
                        "label": {"type": "string"},
                        "description": {"type": "string"},
                        "associatedNodeID": {"type": "string"},
                        "position": {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3},
                        "orientation": {"type": "array", "items": {"type": "number"}, "minItems": 9, "maxItems": 9},
                        "selected": {"type": "boolean"},
                        "locked": {"type": "boolean"},
                        "visibility": {"type": "boolean"},
                        "positionStatus": {"enum": ["undefined", "preview", "defined"]},
                    },
                }},
            },
        }},
    },
}


def _points(seed=0):
    rng = np.random.default_rng(seed)
    # awkward floats on purpose: the round trip must be exact, not to 6 digits
    return {name: rng.normal(scale=80.0, size=3) for name in CONTROL_POINTS}


def _markups(points, system="LPS", **extra):
    return {"@schema": MARKUPS_SCHEMA, "markups": [{
        "type": "Fiducial", "coordinateSystem": system, "coordinateUnits": "mm", **extra,
        "controlPoints": [{"id": str(i), "label": n, "position": list(map(float, p)), "positionStatus": "defined"}
                          for i, (n, p) in enumerate(points.items(), start=1)]}]}


def _assert_same(a, b, tol=0.0):
    assert list(a) == list(b)
    for name in a:
        np.testing.assert_allclose(a[name], b[name], rtol=0, atol=tol)


# ------------------------------------------------------------------ round trips
def test_csv_round_trip_is_exact(tmp_path):
    pts = _points()
    write_csv(tmp_path / "p.csv", pts)
    back = read_points(tmp_path / "p.csv")
    _assert_same(pts, back)
    assert isinstance(back, ControlPoints) and back.path == str(tmp_path / "p.csv")
    assert back.locations[CONTROL_POINTS[0]] == "row 2"  # header is row 1
    assert (tmp_path / "p.csv").read_text().splitlines()[0] == "landmark,x,y,z"
    assert [p.name for p in tmp_path.iterdir()] == ["p.csv"]  # atomic: no temp file left


def test_markups_round_trip_and_schema(tmp_path):
    pts = _points(1)
    out = tmp_path / "sub" / "L3.mrk.json"
    write_markups_json(out, pts, description="subject 1, L3")
    doc = json.loads(out.read_text())
    jsonschema.validate(doc, _POINT_LIST_SCHEMA)
    assert doc["@schema"] == MARKUPS_SCHEMA
    m = doc["markups"][0]
    assert (m["type"], m["coordinateSystem"], m["coordinateUnits"]) == ("Fiducial", "LPS", "mm")
    cp = m["controlPoints"][0]
    assert set(cp) >= {"id", "label", "position", "orientation", "selected", "locked", "visibility",
                       "positionStatus"}
    assert cp["positionStatus"] == "defined" and cp["description"] == "subject 1, L3"
    assert [c["id"] for c in m["controlPoints"]] == ["1", "2", "3", "4", "5", "6"]
    back = read_points(out)
    _assert_same(pts, back)
    assert back.locations[CONTROL_POINTS[2]] == "markups[0].controlPoints[2]"
    assert sorted(p.name for p in out.parent.iterdir()) == ["L3.mrk.json"]


def test_csv_to_markups_to_csv(tmp_path):
    pts = read_points(PAPER1, prefix="final_")
    write_markups_json(tmp_path / "a.mrk.json", pts)
    write_csv(tmp_path / "b.csv", read_points(tmp_path / "a.mrk.json"))
    _assert_same(pts, read_points(tmp_path / "b.csv"))


def test_ras_file_is_converted_to_lps(tmp_path):
    lps = _points(2)
    ras = {n: p * [-1, -1, 1] for n, p in lps.items()}
    path = tmp_path / "ras.mrk.json"
    path.write_text(json.dumps(_markups(ras, system="RAS")))
    got = read_points(path)
    _assert_same(lps, got, tol=0)
    assert not np.allclose(got[CONTROL_POINTS[0]], ras[CONTROL_POINTS[0]])  # really negated


def test_micrometre_units_and_default_lps(tmp_path):
    pts = _points(3)
    doc = _markups({n: p * 1000 for n, p in pts.items()})
    del doc["markups"][0]["coordinateSystem"]  # schema default: LPS
    doc["markups"][0]["coordinateUnits"] = "um"
    (tmp_path / "um.mrk.json").write_text(json.dumps(doc))
    _assert_same(pts, read_points(tmp_path / "um.mrk.json"), tol=1e-9)


def test_non_fiducial_markups_are_ignored(tmp_path):
    doc = _markups(_points(4))
    doc["markups"].insert(0, {"type": "Line", "controlPoints": [{"label": "L-1", "position": [0, 0, 0]}]})
    got = read_points(_write(tmp_path / "m.mrk.json", json.dumps(doc)))
    assert list(got) == list(CONTROL_POINTS)
    assert got.locations[CONTROL_POINTS[0]] == "markups[1].controlPoints[0]"


def test_paper_pairs_are_read_through_the_mapping():
    """front = superior, back = inferior, the paper's left = the patient's right (PAPER_NAMES)."""
    initial, final = read_point_pairs(PAPER1)
    assert set(initial) == set(CONTROL_POINTS) == set(final)
    np.testing.assert_array_equal(initial["endplate_superior_center"], [61.5, 100.3, 9.773])   # "front of end plate"
    np.testing.assert_array_equal(final["left_pedicle_inferior"], [112.9, 76.933, 35.16])      # "back of right pedicle"
    np.testing.assert_array_equal(initial["right_pedicle_superior"], [60.47, 143.5, 30.46])    # "front of left pedicle"
    assert initial.locations["right_pedicle_superior"] == "row 4"
    assert initial.paper_names["right_pedicle_superior"] == "left_pedicle_front"
    assert PAPER_NAMES == {
        "endplate_center_front": "endplate_superior_center", "endplate_center_back": "endplate_inferior_center",
        "left_pedicle_front": "right_pedicle_superior", "left_pedicle_back": "right_pedicle_inferior",
        "right_pedicle_front": "left_pedicle_superior", "right_pedicle_back": "left_pedicle_inferior"}


def test_paper_names_in_a_markups_file_and_no_mix(tmp_path):
    old = {"endplate_center_front": [1.0, 2, 3], "left_pedicle_back": [4.0, 5, 6]}
    path = _write(tmp_path / "old.mrk.json", json.dumps(_markups(old)))
    got = read_points(path)
    assert list(got) == ["endplate_superior_center", "right_pedicle_inferior"]
    assert got.locations["right_pedicle_inferior"] == "markups[0].controlPoints[1]"
    mixed = _write(tmp_path / "mixed.csv", "landmark,x,y,z\nendplate_center_front,1,2,3\n"
                                           "endplate_superior_center,4,5,6\n")
    with pytest.raises(ControlPointFileError) as err:
        read_points(mixed)
    assert "mixed.csv, row 2" in str(err.value) and "one naming scheme" in str(err.value)


def test_tsv_and_comments_and_case(tmp_path):
    path = _write(tmp_path / "p.tsv", "# exported by hand\nLandmark\tX\tY\tZ\nA\t1\t2\t3\n\nB\t4\t5\t6\n")
    got = read_points(path)
    np.testing.assert_array_equal(got["B"], [4, 5, 6])
    assert got.locations == {"A": "row 3", "B": "row 5"}


# ------------------------------------------------------------------ errors name file, row, value
def _write(path, text):
    path.write_text(text)
    return path


CSV_CASES = [
    ("landmark,x,y,z\nA,1,2,3\nB,1,two,3\n", ["row 3", "'two'", "column 'y'", "'B'"]),
    ("landmark,x,y,z\nA,1,2,3\nB,1,nan,3\n", ["row 3", "'nan'", "not finite"]),
    ("landmark,x,y,z\nA,1,2,3\nB,inf,2,3\n", ["row 3", "'inf'", "not finite"]),
    ("landmark,x,y,z\nA,1,2,3\nA,4,5,6\n", ["row 3", "repeated", "row 2"]),
    ("landmark,x,y,z\nA,1,2\n", ["row 2", "3 field(s)", "header has 4"]),
    ("landmark,x,y,z\n,1,2,3\n", ["row 2", "empty landmark name"]),
    ("A,1,2,3\nB,4,5,6\n", ["row 1", "header", "required"]),
    ("name,x,y,z\nA,1,2,3\n", ["row 1", "lacks column(s) ['landmark']"]),
    ("landmark,x,y,z\n", ["no landmark rows"]),
    ("", ["empty file"]),
]


@pytest.mark.parametrize("text,needles", CSV_CASES)
def test_csv_errors_name_file_row_value(tmp_path, text, needles):
    path = _write(tmp_path / "bad.csv", text)
    with pytest.raises(ControlPointFileError) as err:
        read_points(path)
    msg = str(err.value)
    assert str(path) in msg and err.value.path == str(path)
    for needle in needles:
        assert needle in msg, (needle, msg)


def test_paired_file_needs_prefix():
    with pytest.raises(ControlPointFileError, match="read_point_pairs"):
        read_points(PAPER1)


JSON_CASES = [
    ('{"markups": [', ["invalid JSON", "line 1"]),
    ('{"points": []}', ["no 'markups' list"]),
    ('{"markups": [{"type": "Line", "controlPoints": []}]}', ["no 'Fiducial' markup"]),
    ('{"markups": [{"type": "Fiducial", "controlPoints": []}]}', ["no control points"]),
    ('{"markups": [{"type": "Fiducial", "coordinateSystem": "IJK", "controlPoints": []}]}',
     ["markups[0]", "'IJK'"]),
    ('{"markups": [{"type": "Fiducial", "coordinateUnits": "cm", "controlPoints": []}]}', ["'cm'"]),
    ('{"markups": [{"type": "Fiducial", "controlPoints": [{"label": "A", "position": [1, 2]}]}]}',
     ["markups[0].controlPoints[0]", "'A'", "[1, 2]"]),
    ('{"markups": [{"type": "Fiducial", "controlPoints": [{"label": "A", "position": [1, 2, 3]},'
     ' {"label": "B", "position": [1, "x", 3]}]}]}', ["controlPoints[1].position[1]", "'x'"]),
    ('{"markups": [{"type": "Fiducial", "controlPoints": [{"label": "A", "position": [1, NaN, 3]}]}]}',
     ["controlPoints[0].position[1]", "nan", "not finite"]),
    ('{"markups": [{"type": "Fiducial", "controlPoints": [{"label": "A", "position": [0, 0, 0],'
     ' "positionStatus": "undefined"}]}]}', ["controlPoints[0]", "not placed", "'undefined'"]),
    ('{"markups": [{"type": "Fiducial", "controlPoints": [{"position": [0, 0, 0]}]}]}',
     ["controlPoints[0]", "'label'"]),
    ('{"markups": [{"type": "Fiducial", "controlPoints": [{"label": "A", "position": [0, 0, 0]},'
     ' {"label": "A", "position": [1, 1, 1]}]}]}', ["controlPoints[1]", "repeated", "controlPoints[0]"]),
]


@pytest.mark.parametrize("text,needles", JSON_CASES)
def test_markups_errors_name_file_point_value(tmp_path, text, needles):
    path = _write(tmp_path / "bad.mrk.json", text)
    with pytest.raises(ControlPointFileError) as err:
        read_points(path)
    msg = str(err.value)
    assert str(path) in msg
    for needle in needles:
        assert needle in msg, (needle, msg)


def test_missing_file_and_unknown_type(tmp_path):
    with pytest.raises(ControlPointFileError, match="file not found"):
        read_points(tmp_path / "nope.csv")
    with pytest.raises(ControlPointFileError, match="unknown landmark file type"):
        read_points(_write(tmp_path / "p.txt", "landmark,x,y,z\n"))


def test_error_hierarchy():
    assert issubclass(ControlPointFileError, ControlPointError) and issubclass(ControlPointError, ValueError)
    from vertebraflow.personalisation import kriging
    assert kriging.ControlPointError is ControlPointError and kriging.CONTROL_POINTS == CONTROL_POINTS


def test_writers_refuse_bad_points(tmp_path):
    with pytest.raises(ControlPointError, match="not finite"):
        write_csv(tmp_path / "p.csv", {"A": [1, np.nan, 3]})
    with pytest.raises(ControlPointError, match="shape"):
        write_markups_json(tmp_path / "p.mrk.json", {"A": [1, 2]})
    assert list(tmp_path.iterdir()) == []


def test_spreadsheet_padding_is_tolerated(tmp_path):
    path = _write(tmp_path / "p.csv", "landmark,x,y,z,,\nA,1,2,3,,\nB,4,5,6\n")
    assert list(read_points(path)) == ["A", "B"]


# ------------------------------------------------------------------ hostile files: bounded, short messages
def test_a_huge_markups_file_is_refused_unread_with_a_short_message(tmp_path):
    """Before: a 169 MB file gave a 35 MB message (the position list's repr) and 2.7 GB peak."""
    path = tmp_path / "huge.mrk.json"
    n = MAX_FILE_BYTES // 3 + 1000          # > the limit as "1, " repeated
    path.write_text('{"markups": [{"type": "Fiducial", "controlPoints": [{"label": "A", "position": ['
                    + "1, " * n + '1]}]}]}')
    assert path.stat().st_size > MAX_FILE_BYTES
    with pytest.raises(ControlPointFileError) as err:
        read_points(path)
    msg = str(err.value)
    assert len(msg) < 300 and "huge.mrk.json" in msg and "larger than" in msg, msg[:500]


def test_a_long_position_under_the_limit_gives_a_short_message(tmp_path):
    path = tmp_path / "long.mrk.json"
    path.write_text('{"markups": [{"type": "Fiducial", "controlPoints": [{"label": "' + "L" * 100_000
                    + '", "position": [' + "1, " * 500_000 + '1]}]}]}')
    assert path.stat().st_size < MAX_FILE_BYTES
    with pytest.raises(ControlPointFileError) as err:
        read_points(path)
    msg = str(err.value)
    assert len(msg) < 400 and "long.mrk.json, markups[0].controlPoints[0]" in msg and "[1, 1, 1" in msg, msg[:600]


def test_deeply_nested_json_is_refused(tmp_path):
    """Before: RecursionError (not a domain error, no file named)."""
    path = _write(tmp_path / "deep.mrk.json", '{"markups": ' + "[" * 100_000 + "]" * 100_000 + "}")
    with pytest.raises(ControlPointFileError) as err:
        read_points(path)
    assert "deep.mrk.json" in str(err.value) and f"at most {MAX_JSON_DEPTH} deep" in str(err.value)
    ok = _write(tmp_path / "brackets.mrk.json", json.dumps(_markups({"[[[[[[[[[[[[": [1.0, 2, 3]})))
    assert list(read_points(ok)) == ["[[[[[[[[[[[["]       # brackets inside strings do not count


def test_too_many_points_are_refused(tmp_path):
    rows = "".join(f"p{i},{i},0,0\n" for i in range(1001))
    with pytest.raises(ControlPointFileError, match="1001 points; at most 1000"):
        read_points(_write(tmp_path / "many.csv", "landmark,x,y,z\n" + rows))


def test_extended_names_round_trip(tmp_path):
    pts = {n: np.array([i, 2.0 * i, -i]) for i, n in enumerate(CONTROL_POINTS + EXTENDED)}
    write_csv(tmp_path / "all.csv", pts)
    assert list(read_points(tmp_path / "all.csv")) == list(CONTROL_POINTS + EXTENDED)
