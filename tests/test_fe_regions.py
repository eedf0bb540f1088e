"""Named regions of the FE files: end plates that follow a tilted plate, element-face
surfaces whose face numbers name the right nodes, axes in the header, and per-vertebra
material names that are the same in a spine's file as in the level's own."""
from __future__ import annotations

import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vertebraflow.fe import compression, export as fe, regions
from vertebraflow.geometry.mesh import face_normals

from conftest import ASSEMBLE, material_law, prism_tets

#: the ccx/Abaqus C3D4 faces S1..S4 (1-based node positions), from the CalculiX manual
CCX_FACES = {1: (1, 2, 3), 2: (1, 4, 2), 3: (2, 4, 3), 4: (3, 4, 1)}


def tilted_prism(tilt_deg=12.0, n=32, r=16.0, h=25.0, centre=(4.0, -140.0, 310.0)):
    """A polygonal prism (a vertebral body's stand-in) tilted about x, its control points,
    its rotation and its cross-section area."""
    nodes, tets = prism_tets(n, r, h, max_volume=4.0)
    rot = Rotation.from_euler("x", tilt_deg, degrees=True)
    place = lambda p: rot.apply(np.asarray(p, dtype=np.float64) - [0, 0, h / 2]) + centre  # noqa: E731
    points = {"endplate_superior_center": place([0, 0, h]), "endplate_inferior_center": place([0, 0, 0]),
              "left_pedicle_superior": place([r, 1.5 * r, 0.75 * h]),
              "left_pedicle_inferior": place([r, 1.5 * r, 0.25 * h]),
              "right_pedicle_superior": place([-r, 1.5 * r, 0.75 * h]),
              "right_pedicle_inferior": place([-r, 1.5 * r, 0.25 * h])}
    area = 0.5 * n * r * r * np.sin(2 * np.pi / n)
    return place(nodes), tets, points, rot, area, h


def test_end_plates_follow_a_tilted_plate_not_global_z():
    nodes, tets, points, rot, _, h = tilted_prism()
    reg = regions.vertebra_regions(nodes, tets, points, "L3")
    axis = rot.apply([0, 0, 1.0])
    np.testing.assert_allclose(reg["frame"]["superior"], axis, atol=1e-9)
    np.testing.assert_allclose(reg["frame"]["left"], rot.apply([1.0, 0, 0]), atol=1e-9)
    np.testing.assert_allclose(reg["frame"]["anterior"], rot.apply([0, -1.0, 0]), atol=1e-9)
    local = rot.inv().apply(nodes - points["endplate_inferior_center"])  # prism frame: caps at 0 and h
    boundary = np.unique(regions.face_triangles(tets, *regions.boundary_element_faces(tets)))
    for plate, z in (("superior", h), ("inferior", 0.0)):
        got = reg["node_sets"][f"L3_endplate_{plate}"]
        want = boundary[np.abs(local[boundary, 2] - z) < 1e-6]
        np.testing.assert_array_equal(np.sort(got), np.sort(want))  # the whole cap, nothing else
        assert reg["summary"][f"L3_endplate_{plate}"]["area_mm2"] == pytest.approx(
            0.5 * 32 * 16 ** 2 * np.sin(2 * np.pi / 32), rel=1e-9)
    # a 1.5 mm slab of global z catches only part of the tilted top cap, and some side nodes
    slab = np.flatnonzero(nodes[:, 2] >= nodes[:, 2].max() - 1.5)
    top = reg["node_sets"]["L3_endplate_superior"]
    assert len(np.intersect1d(slab, top)) < 0.5 * len(top)
    assert reg["summary"]["tilt_from_z_deg"] == pytest.approx(12.0, abs=1e-6)
    assert reg["summary"]["height_mm"] == pytest.approx(h, abs=1e-6)
    assert len(reg["element_sets"]["L3_body"]) == len(tets)  # pedicles behind the prism: all body


def test_posterior_elements_are_not_end_plate_or_body():
    """Pedicle points inside the prism: faces behind them are neither plate nor body."""
    nodes, tets, points, rot, _, h = tilted_prism(tilt_deg=0.0)
    for name in ("left_pedicle_superior", "left_pedicle_inferior", "right_pedicle_superior", "right_pedicle_inferior"):
        points[name] = points[name] - rot.apply([0, 1.5 * 16 - 8.0, 0])  # 8 mm behind the axis
    reg = regions.vertebra_regions(nodes, tets, points, "L3")
    y = nodes[:, 1] - points["endplate_inferior_center"][1]  # +y posterior
    top = reg["node_sets"]["L3_endplate_superior"]
    cap = np.flatnonzero(np.abs(nodes[:, 2] - nodes[:, 2].max()) < 1e-6)
    assert y[cap].max() > 14.0 and y[top].max() < 8.0 + 3.0  # faces whose centroid is in front of the cut
    assert len(top) > 0.5 * np.mean(y[cap] < 8.0) * len(cap)
    cent = nodes[tets[reg["element_sets"]["L3_body"]]].mean(axis=1)
    assert (cent[:, 1] - points["endplate_inferior_center"][1]).max() <= 8.0 + 1e-9


def test_surfaces_in_the_inp_and_feb_name_the_plate_faces(tmp_path):
    nodes, tets, points, rot, _, h = tilted_prism()
    law = material_law()
    rho = np.linspace(0.2, 0.8, len(tets))
    model = fe.assemble([fe.FEPart("L3", nodes, tets, law.modulus(rho), rho)], **{**ASSEMBLE, "n_bins": 5})
    reg = regions.vertebra_regions(nodes, tets, points, "L3")
    model = compression.add_regions(model, "L3", reg)
    inp, feb = tmp_path / "L3.inp", tmp_path / "L3.feb"
    fe.write_all(model, inp, None, feb)
    text = inp.read_text()
    assert "** units: mm, N, MPa, s, tonne/mm^3" in text.split("*NODE")[0]
    assert "L3 axes (unit vectors, LPS)" in text.split("*NODE")[0]
    import meshio

    mesh = meshio.read(inp)
    cells = mesh.cells_dict["tetra"]
    local = rot.inv().apply(mesh.points - points["endplate_inferior_center"])
    for plate, z in (("superior", h), ("inferior", 0.0)):
        name = f"L3_endplate_{plate}"
        nset = set(mesh.point_sets[name].tolist())
        block = re.search(rf"\*SURFACE, NAME={name}, TYPE=ELEMENT\n(.*?)(?=\n\*)", text, re.S).group(1)
        faces = [(int(a), int(b.strip()[1:])) for a, b in (ln.split(",") for ln in block.splitlines())]
        assert len(faces) == reg["summary"][name]["faces"]
        for elem, face in faces:
            corner = cells[elem - 1][[k - 1 for k in CCX_FACES[face]]]
            assert set(corner.tolist()) <= nset
            np.testing.assert_allclose(local[corner, 2], z, atol=1e-6)
    root = ET.parse(feb).getroot()
    mesh_el = root.find("Mesh")
    xyz = np.array([[float(c) for c in n.text.split(",")] for n in mesh_el.find("Nodes")])
    for plate, sign in (("superior", 1), ("inferior", -1)):
        surf = next(s for s in mesh_el.findall("Surface") if s.get("name") == f"L3_endplate_{plate}")
        tri = np.array([[int(c) for c in f.text.split(",")] for f in surf]) - 1
        normals = face_normals(xyz, tri, unit=True)
        np.testing.assert_allclose(normals @ rot.apply([0, 0, 1.0]), sign, atol=1e-9)  # outward
        nset = next(s for s in mesh_el.findall("NodeSet") if s.get("name") == f"L3_endplate_{plate}")
        assert set(tri.ravel() + 1) <= {int(i) for i in nset.text.split(",")}


def test_a_spines_vertebra_keeps_its_own_material_names():
    """Two parts binned each on its own: part L2's materials equal L2's file alone."""
    nodes, tets, *_ = tilted_prism()
    law = material_law()
    rho1, rho2 = np.linspace(0.05, 0.4, len(tets)), np.linspace(0.3, 1.1, len(tets))
    l2 = fe.FEPart("L2", nodes, tets, law.modulus(rho2), rho2)
    alone = fe.assemble([l2], **{**ASSEMBLE, "n_bins": 8})
    spine = fe.assemble([fe.FEPart("L1", nodes + [0, 0, 40], tets, law.modulus(rho1), rho1), l2],
                        **{**ASSEMBLE, "n_bins": 8})
    own = [m for m in spine.materials if m["name"].startswith("L2_")]
    assert [m["name"] for m in own] == [m["name"] for m in alone.materials]
    assert [m["modulus_mpa"] for m in own] == [m["modulus_mpa"] for m in alone.materials]
    names_in_spine = {spine.materials[j]["name"] for j in spine.element_material[spine.part_elements("L2")]}
    assert names_in_spine == {m["name"] for m in alone.materials}


def test_too_few_plate_faces_is_a_clear_error():
    nodes, tets, points, *_ = tilted_prism()
    with pytest.raises(regions.RegionError, match="L3: only 0 boundary faces on the superior end plate"):
        regions.vertebra_regions(nodes, tets, points, "L3", facing_deg=0.0, radius_mm=0.1)


@pytest.mark.slow
def test_subject_files_keep_each_levels_materials_and_regions(workflow_run):
    """The workflow's subject spine: each vertebra's materials are its standard file's
    (names and moduli), and every vertebra has its plates, body and axes."""
    import json

    import pandas as pd

    subject, levels = "scoliosis_demo", ["L1", "L2", "L3", "L4", "L5"]
    d = workflow_run / "results" / "subjects" / subject / "fe"
    spine = pd.read_csv(d / "materials.tsv", sep="\t").set_index("material")
    text = (d / f"{subject}.inp").read_text()
    axes = json.loads((d / f"{subject}_axes.json").read_text())
    for lv in levels:
        own = pd.read_csv(workflow_run / "results" / "standard" / lv / "fe" / "materials.tsv",
                          sep="\t").set_index("material")
        assert own.index.str.startswith(f"{lv}_bone_").all()
        np.testing.assert_allclose(spine.loc[own.index, "modulus_mpa"], own["modulus_mpa"], rtol=1e-12)
        for name in (f"{lv}_endplate_superior", f"{lv}_endplate_inferior"):
            assert f"*NSET, NSET={name}\n" in text and f"*SURFACE, NAME={name}, TYPE=ELEMENT\n" in text
        assert f"*ELSET, ELSET={lv}_body\n" in text and f"{lv} axes (unit vectors, LPS)" in text
        assert np.linalg.norm(axes[lv]["superior"]) == pytest.approx(1.0)


def test_boundary_faces_are_the_faces_of_one_tet_only():
    """Each boundary face (a face no other tet shares), found by counting sorted face triples
    independently; shuffled node numbers so the 1-D face key meets arbitrary ids."""
    from collections import Counter

    nodes, tets = prism_tets(n=12, max_volume=5.0)
    perm = np.random.default_rng(0).permutation(len(nodes))
    tets = perm[tets]
    elements, opposite = regions.boundary_element_faces(tets)
    count = Counter(tuple(sorted(f)) for t in tets for f in t[regions._TET_FACES])
    want = sorted((k // 4, k % 4) for k, f in enumerate(tets[:, regions._TET_FACES].reshape(-1, 3))
                  if count[tuple(sorted(f))] == 1)
    assert sorted(zip(elements.tolist(), opposite.tolist())) == want and len(want) > 20
