"""Radiograph subjects' inputs: annotations, the sheet, geometry JSON, DICOM DX tags, and the
refusals (each naming the file and row), on the bundled simulated radiographs."""
import json
import shutil
from pathlib import Path

import numpy as np
import pydicom
import pytest

from vertebraflow.io.control_points import read_points
from vertebraflow.radiography import RadiographError
from vertebraflow.radiography.annotations import read_annotations
from vertebraflow.radiography.dicom_dx import nominal_geometry, view_from_dicom
from vertebraflow.radiography.reconstruct import reconstruct
from vertebraflow.radiography.sheet import load_radiographs, radiograph_subjects, views_from_json
from vertebraflow.radiography.stage import level_control_points, reconstruct_subject

from conftest import RADIOGRAPHY

SIGMA_PX = RADIOGRAPHY["default_sigma_px"]

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "data" / "radiographs"
SCHEMA = REPO / "workflow" / "schemas" / "radiographs.schema.yaml"
LEVELS = ("L1", "L2", "L3", "L4", "L5")


def truth():
    out = {}
    for line in (DATA / "truth.csv").read_text().splitlines()[1:]:
        level, name, *xyz = line.split(",")
        out[(level, name)] = np.array(xyz, float)
    return out


def standard(tmp_path):
    """The standard models' landmarks (the truth) as the files the rule reads."""
    paths = {}
    for level in LEVELS:
        p = tmp_path / "standard" / f"{level}.csv"
        p.parent.mkdir(exist_ok=True)
        p.write_text("landmark,x,y,z\n" + "".join(f"{n},{float(x[0])!r},{float(x[1])!r},{float(x[2])!r}\n"
                                                   for (lv, n), x in truth().items() if lv == level))
        paths[level] = p
    return paths


@pytest.mark.parametrize("model", ["eos", "cone"])
def test_exact_annotations_give_back_the_points(tmp_path, model):
    views, _, _ = views_from_json(DATA / f"{model}_geometry.json")
    rows = reconstruct(DATA / f"{model}_exact.csv", views, standard(tmp_path), **RADIOGRAPHY)
    t = truth()
    err = max(np.linalg.norm([r["x"], r["y"], r["z"]] - t[(r["level"], r["landmark"])]) for r in rows)
    assert len(rows) == len(t) and err <= 1e-6


def test_dicom_dx_nominal_geometry_reproduces_the_annotations():
    """The bundled cone-beam DX files' tags give the views in a frame centred on the isocentre."""
    g = json.loads((DATA / "cone_geometry.json").read_text())
    ds = pydicom.dcmread(DATA / "cone_frontal.dcm")
    assert ds.Modality == "DX" and ds.ViewPosition == "PA" and float(ds.DistanceSourceToDetector) == 1300
    nominal = nominal_geometry(DATA / "cone_frontal.dcm")
    assert nominal["source_to_isocenter_mm"] == 1000 and nominal["pixel_spacing_mm"] == [0.6, 0.6]
    marks = read_annotations(DATA / "cone_exact.csv", SIGMA_PX)
    iso = None
    for name in ("frontal", "lateral"):
        view = view_from_dicom(DATA / f"cone_{name}.dcm")
        m = np.array(g[name]["matrix"])
        # the true view is the nominal one moved to the isocentre: M_true (X) = M_nominal (X - iso)
        iso = -np.linalg.solve(m[:, :3], m[:, 3]) - view.source if iso is None else iso
        for (level, lm), by_view in list(marks.items())[:10]:
            uv = view.project(truth()[(level, lm)] - iso)[0]
            np.testing.assert_allclose(uv, by_view[name]["uv"], atol=1e-6)


def test_dicom_missing_tag_refused(tmp_path):
    ds = pydicom.dcmread(DATA / "cone_frontal.dcm")
    del ds.DistanceSourceToDetector
    ds.save_as(tmp_path / "x.dcm")
    with pytest.raises(RadiographError, match=r"x.dcm: missing geometry tag.*0018,1110"):
        view_from_dicom(tmp_path / "x.dcm")


def _write(path, lines):
    path.write_text("\n".join(lines) + "\n")
    return path


def test_annotation_refusals(tmp_path):
    head = "level,landmark,view,u,v"
    a = _write(tmp_path / "a.csv", [head, "L1,endplate_superior_center,frontal,1,2",
                                    "L1,endplate_superior_center,frontal,3,4"])
    with pytest.raises(RadiographError, match=r"a.csv, row 3: endplate_superior_center of L1 is marked twice in "
                                              r"the frontal view \(first at row 2\)"):
        read_annotations(a, SIGMA_PX)
    with pytest.raises(RadiographError, match=r"row 2: view 'side'"):
        read_annotations(_write(tmp_path / "b.csv", [head, "L1,endplate_superior_center,side,1,2"]), SIGMA_PX)
    with pytest.raises(RadiographError, match=r"row 2: u 'x'"):
        read_annotations(_write(tmp_path / "c.csv", [head, "L1,endplate_superior_center,frontal,x,2"]), SIGMA_PX)
    with pytest.raises(RadiographError, match=r"row 2: unknown landmark 'nose'"):
        read_annotations(_write(tmp_path / "d.csv", [head, "L1,nose,frontal,1,2"]), SIGMA_PX)


def test_views_that_disagree_are_refused(tmp_path):
    lines = (DATA / "eos_exact.csv").read_text().splitlines()
    i = next(k for k, line in enumerate(lines) if line.startswith("L3,left_pedicle_superior,lateral"))
    level, lm, view, u, v, s = lines[i].split(",")
    lines[i] = ",".join([level, lm, view, u, str(float(v) + 10), s])  # 6 mm along the scan
    views, _, _ = views_from_json(DATA / "eos_geometry.json")
    with pytest.raises(RadiographError, match=rf"bad.csv, rows {i}, {i + 1} \(L3 left_pedicle_superior\): the "
                                              "views disagree"):
        reconstruct(_write(tmp_path / "bad.csv", lines), views, standard(tmp_path), **RADIOGRAPHY)


def test_level_short_of_six_refused(tmp_path):
    lines = [line for line in (DATA / "eos_exact.csv").read_text().splitlines()
             if not line.startswith("L2,right_pedicle_inferior")]
    views, _, _ = views_from_json(DATA / "eos_geometry.json")
    with pytest.raises(RadiographError, match=r"level L2 has 5 of the six control points; missing "
                                              r"\['right_pedicle_inferior'\]"):
        reconstruct(_write(tmp_path / "short.csv", lines), views, standard(tmp_path), **RADIOGRAPHY)


def _box_mesh(points, level, half=3.0):
    """A closed surface around each point of a level (cubes of +-3 mm): every ray through a
    point meets it, within 3 sqrt(3) mm of the point."""
    from itertools import product

    corners = np.array(list(product((-half, half), repeat=3)))
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    tris = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))])
    pts = [p for (lv, _), p in points.items() if lv == level]
    v = np.concatenate([p + corners for p in pts])
    f = np.concatenate([tris + 8 * i for i in range(len(pts))])
    return v, f


def test_single_view_points_placed_and_flagged(tmp_path):
    views, _, _ = views_from_json(DATA / "eos_geometry.json")
    rows = reconstruct(DATA / "radiograph_demo.csv", views, standard(tmp_path), **RADIOGRAPHY,
                       standard_meshes={lv: _box_mesh(truth(), lv) for lv in LEVELS})
    single = [r for r in rows if r["views"] != "frontal+lateral"]
    assert sum("meets the fitted standard's surface" in r["warnings"] for r in single) == len(single)
    assert {r["landmark"] for r in single} == {"left_transverse_process_tip", "right_transverse_process_tip"}
    t = truth()
    for r in single:
        assert "single-view (frontal only)" in r["warnings"]
        err = np.linalg.norm([r["x"], r["y"], r["z"]] - t[(r["level"], r["landmark"])])
        assert err < 3 * r["uncertainty_mm"] + 1.0


def test_stage_writes_the_control_points_personalise_reads(tmp_path):
    row = {"subject": "s", "annotations": str(DATA / "eos_exact.csv"), "geometry": str(DATA / "eos_geometry.json")}
    reconstruct_subject("s", row, standard(tmp_path), tmp_path / "r.tsv", tmp_path / "r.json", max_ray_gap_mm=4.0,
                        sigma_px=1.0)
    level_control_points(tmp_path / "r.tsv", "L4", tmp_path / "L4.csv")
    points = read_points(tmp_path / "L4.csv")
    assert len(points) == 21
    assert max(np.linalg.norm(p - truth()[("L4", n)]) for n, p in points.items()) <= 1e-6
    assert json.loads((tmp_path / "r.json").read_text())["two_view_points"] == 105


def test_sheet_levels_and_both_sheets_refused(tmp_path, monkeypatch):
    monkeypatch.chdir(REPO)
    rows = load_radiographs(REPO / "config" / "radiographs.tsv", SCHEMA, set(LEVELS))
    assert rows["radiograph_demo"]["levels"] == list(LEVELS)
    out = radiograph_subjects(rows, {"other": {}}, "subjects.tsv", "radiographs.tsv")
    assert out["radiograph_demo"]["L3"] == "results/subjects/radiograph_demo/control_points/L3.csv"
    with pytest.raises(RadiographError, match=r"\['radiograph_demo'\] are in both the subjects sheet subjects.tsv "
                                              "and the radiographs sheet radiographs.tsv"):
        radiograph_subjects(rows, {"radiograph_demo": {}}, "subjects.tsv", "radiographs.tsv")
    bad = tmp_path / "r.tsv"
    bad.write_text("subject\tannotations\nx\tdata/radiographs/eos_exact.csv\n")
    with pytest.raises(ValueError, match="row 2 \\(x\\): give a geometry JSON or both frontal and lateral"):
        load_radiographs(bad, SCHEMA, set(LEVELS))
    bad.write_text("subject\tannotations\tgeometry\nx\tdata/radiographs/eos_exact.csv\tdata/radiographs/eos_geometry.json\n")
    with pytest.raises(ValueError, match=r"level\(s\) \['L1', 'L2'\] have no standard model"):
        load_radiographs(bad, SCHEMA, {"L3", "L4", "L5"})


@pytest.mark.parametrize("model,dicom_model", [("cone", "projective"), ("eos", "eos")])
def test_sheet_row_of_dicom_files_reconstructs_in_the_nominal_frame(tmp_path, model, dicom_model):
    row = {"subject": "dx", "annotations": str(DATA / f"{model}_exact.csv"),
           "frontal": str(DATA / f"{model}_frontal.dcm"), "lateral": str(DATA / f"{model}_lateral.dcm"),
           "dicom_model": dicom_model}
    rows = reconstruct_subject("dx", row, standard(tmp_path), tmp_path / "r.tsv", tmp_path / "r.json",
                               max_ray_gap_mm=4.0, sigma_px=1.0)
    t = truth()
    offsets = np.array([[r["x"], r["y"], r["z"]] - t[(r["level"], r["landmark"])] for r in rows])
    iso = -offsets[0]  # every point moved by minus the isocentre (the nominal frame's origin)
    assert np.abs(offsets + iso).max() < 1e-6
    np.testing.assert_allclose(iso, np.round(iso), atol=1e-9)  # the simulation's isocentre is whole mm
    assert all("nominal DICOM tags (not a calibration)" in r["warnings"] for r in rows)
    assert "nominal DICOM tags (not a calibration)" in json.loads((tmp_path / "r.json").read_text())["notes"][0]


def test_rows_numbered_as_the_file_lines_with_blank_lines(tmp_path):
    a = _write(tmp_path / "a.csv", ["level,landmark,view,u,v", "L1,endplate_superior_center,frontal,1,2", "",
                                    "L1,endplate_superior_center,lateral,x,4"])
    with pytest.raises(RadiographError, match=r"a.csv, row 4: u 'x'"):
        read_annotations(a, SIGMA_PX)


def test_bad_geometry_files_refused_naming_the_file(tmp_path):
    bad = _write(tmp_path / "g.json", ['{"frontal": {"model": "eos"}, "lateral": {"model": "projective"}}'])
    with pytest.raises(RadiographError, match=r"g.json, view 'frontal': missing key\(s\) \['isocenter_mm'"):
        views_from_json(bad)
    bad = _write(tmp_path / "h.json", ['{"frontal": {"model": "projective", "matrix": [[1, 0, 0]]}, "lateral": {}}'])
    with pytest.raises(RadiographError, match=r"h.json, view 'frontal': matrix must be 3 rows of 4"):
        views_from_json(bad)
    bad = _write(tmp_path / "i.json", ['{"frontal": {}}'])
    with pytest.raises(RadiographError, match=r"i.json: must be an object with exactly the keys"):
        views_from_json(bad)


def test_dlt_geometry_from_markers_reconstructs_the_points(tmp_path):
    """A calibration object's markers (16, known positions, exact pixels) in each cone-beam
    view: the DLT views reconstruct the bundled exact annotations."""
    views, _, _ = views_from_json(DATA / "cone_geometry.json")
    rng = np.random.default_rng(3)
    markers = np.array([-5.0, -115.0, 311.0]) + rng.uniform(-120, 120, (16, 3))
    for name, view in views.items():
        uv = view.project(markers)
        _write(tmp_path / f"{name}_markers.csv",
               ["x,y,z,u,v"] + [",".join(str(float(x)) for x in [*p, *q]) for p, q in zip(markers, uv)])
    geometry = tmp_path / "dlt.json"
    geometry.write_text(json.dumps({n: {"model": "dlt", "markers": f"{n}_markers.csv"} for n in views}))
    dlt_views, notes, calibration = views_from_json(geometry)
    assert notes == [] and max(calibration.values()) < 1e-6
    rows = reconstruct(DATA / "cone_exact.csv", dlt_views, standard(tmp_path), **RADIOGRAPHY)
    t = truth()
    assert max(np.linalg.norm([r["x"], r["y"], r["z"]] - t[(r["level"], r["landmark"])]) for r in rows) < 1e-6
