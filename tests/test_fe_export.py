"""FE export read back: Abaqus and Gmsh with meshio, FEBio as XML; the workflow's files
against its meshes (patient mm) and the material law."""
from __future__ import annotations

import xml.etree.ElementTree as ET

import meshio
import numpy as np
import pandas as pd
import pytest

from vertebraflow.fe import export as fe
from vertebraflow import io
from vertebraflow.fe.material import read_material_vtu

from conftest import ASSEMBLE, material_law
from test_material import ball_tets


def sorted_rows(a):
    a = np.sort(np.asarray(a), axis=1)
    return a[np.lexsort(a.T[::-1])]


def read_feb(path):
    root = ET.parse(path).getroot()
    assert root.tag == "febio_spec" and root.get("version") == "4.0"
    assert root.find("Module").get("type") == "solid"
    nodes = np.array([[float(c) for c in n.text.split(",")] for n in root.find("Mesh/Nodes")])
    ids = [int(n.get("id")) for n in root.find("Mesh/Nodes")]
    assert ids == list(range(1, len(ids) + 1))
    materials = {m.get("name"): {"id": int(m.get("id")), "E": float(m.find("E").text),
                                 "v": float(m.find("v").text), "density": float(m.find("density").text),
                                 "type": m.get("type")} for m in root.find("Material")}
    blocks = {}
    for el in root.find("Mesh").findall("Elements"):
        assert el.get("type") == "tet4"
        blocks[el.get("name")] = (np.array([int(e.get("id")) for e in el]),
                                  np.array([[int(c) for c in e.text.split(",")] for e in el]))
    sets = {s.get("name"): np.array([int(i) for i in s.text.split(",")]) for s in root.find("Mesh").findall("ElementSet")}
    domains = {d.get("name"): d.get("mat") for d in root.find("MeshDomains")}
    return nodes, materials, blocks, sets, domains


def test_two_parts_and_a_fixed_material_round_trip(tmp_path):
    """Two bone parts and a part with its own material (the disc hook): every format
    holds the same nodes, elements, sets and materials."""
    n1, t1 = ball_tets((0.0, 0.0, 0.0))
    n2, t2 = ball_tets((0.0, 0.0, 40.0))
    n3, t3 = ball_tets((0.0, 0.0, 20.0), radius=5.0)
    law = material_law()
    rho1 = np.linspace(0.05, 0.6, len(t1))
    rho2 = np.linspace(0.1, 1.2, len(t2))
    disc = {"name": "disc", "modulus_mpa": 8.0, "density_g_cm3": 1.0, "poisson_ratio": 0.45}
    model = fe.assemble([fe.FEPart("L1", n1, t1, law.modulus(rho1), rho1),
                         fe.FEPart("L2", n2, t2, law.modulus(rho2), rho2),
                         fe.FEPart("L1_L2_disc", n3, t3, material=disc)], **{**ASSEMBLE, "n_bins": 12})
    paths = {k: tmp_path / f"m.{k}" for k in ("inp", "msh", "feb")}
    fe.write_all(model, paths["inp"], paths["msh"], paths["feb"], tmp_path / "materials.tsv")
    k1, k2, k3 = len(t1), len(t2), len(t3)
    allnodes = np.concatenate([n1, n2, n3])
    offsets = {"L1": 0, "L2": len(n1), "L1_L2_disc": len(n1) + len(n2)}
    parts = {"L1": t1, "L2": t2, "L1_L2_disc": t3}

    inp = meshio.read(paths["inp"])
    np.testing.assert_allclose(inp.points, allnodes, rtol=0, atol=1e-9)
    tets = inp.cells_dict["tetra"]
    assert len(tets) == k1 + k2 + k3
    for name, t in parts.items():
        ids = inp.cell_sets_dict[name]["tetra"]
        assert len(ids) == len(t)
        np.testing.assert_array_equal(sorted_rows(tets[ids]), sorted_rows(t + offsets[name]))
    text = paths["inp"].read_text()
    assert text.count("*MATERIAL,") == len(model.materials) == text.count("*SOLID SECTION,")
    assert "*MATERIAL, NAME=disc\n*ELASTIC\n8, 0.45\n*DENSITY\n1e-09" in text

    msh = meshio.read(paths["msh"])
    np.testing.assert_allclose(msh.points, allnodes, rtol=0, atol=1e-9)
    phys = msh.cell_data_dict["gmsh:physical"]["tetra"]
    assert {k: int(v[0]) for k, v in msh.field_data.items()} == {"L1": 1, "L2": 2, "L1_L2_disc": 3}
    assert np.bincount(phys)[1:].tolist() == [k1, k2, k3]
    mat_no = msh.cell_data_dict["gmsh:geometrical"]["tetra"]
    e = msh.cell_data_dict["modulus_mpa"]["tetra"]
    table = pd.read_csv(tmp_path / "materials.tsv", sep="\t")
    np.testing.assert_allclose(e, table.set_index("number").loc[mat_no, "modulus_mpa"], rtol=1e-5)
    assert set(mat_no[phys == 3]) == {table.index[table.material == "disc"][0] + 1}
    assert table.loc[table.material == "disc", "elements"].item() == k3
    assert len(table) <= 2 * 12 + 1 and table["elements"].sum() == k1 + k2 + k3

    nodes, materials, blocks, sets, domains = read_feb(paths["feb"])
    np.testing.assert_allclose(nodes, allnodes, rtol=0, atol=1e-9)
    assert set(domains) == set(blocks) and set(domains.values()) <= set(materials)
    ids = np.concatenate([b[0] for b in blocks.values()])
    np.testing.assert_array_equal(np.sort(ids), np.arange(1, k1 + k2 + k3 + 1))
    conn = {i: c for b in blocks.values() for i, c in zip(*b)}
    for name, t in parts.items():
        assert len(sets[name]) == len(t)
        np.testing.assert_array_equal(sorted_rows([conn[i] for i in sets[name]]), sorted_rows(t + offsets[name] + 1))
    assert materials["disc"]["E"] == 8.0 and materials["disc"]["type"] == "isotropic elastic"
    # every bone element's binned modulus within one log bin of its own
    steps = (law.modulus(1.2) / law.modulus(0.05)) ** (1 / 12)
    for name, (bids, _) in blocks.items():
        mname = domains[name]
        # a block is named after its material when that starts with the part's name, else <part>_<material>
        part = mname.split("_bone_")[0] if name == mname else name[: -len(mname) - 1]
        assert part in parts, name
        if mname == "disc":
            continue
        own = np.concatenate([law.modulus(rho1), law.modulus(rho2)])[
            [model.source_element[i - 1] + (0 if part == "L1" else k1) for i in bids]]
        ratio = materials[mname]["E"] / own
        assert np.all(ratio <= steps * 1.0001) and np.all(ratio >= 1 / steps / 1.0001), name


def test_refusals_name_the_part():
    n, t = ball_tets((0.0, 0.0, 0.0))
    with pytest.raises(fe.FEExportError, match="part L1: needs modulus_mpa"):
        fe.assemble([fe.FEPart("L1", n, t)], **ASSEMBLE)
    with pytest.raises(fe.FEExportError, match="unique"):
        fe.assemble([fe.FEPart("L1", n, t, np.ones(len(t)), np.ones(len(t)))] * 2, **ASSEMBLE)
    with pytest.raises(fe.FEExportError, match="out of range"):
        fe.assemble([fe.FEPart("L1", n[:3], t, np.ones(len(t)), np.ones(len(t)))], **ASSEMBLE)


# ------------------------------------------------------------------ the workflow's files


@pytest.mark.slow
@pytest.mark.parametrize("level", ["L3", "T12"])
def test_standard_fe_files_equal_the_mesh_and_the_law(workflow_run, level):
    d = workflow_run / "results" / "standard" / level
    nodes, tets = io.read_vtu(d / "cdt.vtu")
    mnodes, mtets, material = read_material_vtu(d / "material.vtu")
    np.testing.assert_array_equal(mtets, tets)
    # the law at each element's own density (default average 'modulus' is the mean of the
    # samples' moduli, which by Jensen's inequality is >= the modulus of the mean density)
    law = material_law()
    assert np.all(material["modulus_mpa"] >= law.modulus(material["density_g_cm3"]) * (1 - 1e-9))
    assert np.all(material["modulus_mpa"] <= 17000.0) and np.all(material["density_g_cm3"] >= 0.01)
    inp = meshio.read(d / "fe" / f"{level}.inp")
    np.testing.assert_allclose(inp.points, nodes, rtol=0, atol=1e-9)
    assert len(inp.cells_dict["tetra"]) == len(tets)
    assert len(inp.cell_sets_dict[level]["tetra"]) == len(tets)
    np.testing.assert_array_equal(sorted_rows(inp.cells_dict["tetra"]), sorted_rows(tets))
    msh = meshio.read(d / "fe" / f"{level}.msh")
    np.testing.assert_allclose(msh.points, nodes, rtol=0, atol=1e-9)
    src = msh.cell_data_dict["source_element"]["tetra"].astype(np.int64)
    np.testing.assert_array_equal(msh.cells_dict["tetra"], tets[src])
    binned = msh.cell_data_dict["modulus_mpa"]["tetra"]
    table = pd.read_csv(d / "fe" / "materials.tsv", sep="\t")
    assert len(table) <= 50 and table["elements"].sum() == len(tets)
    step = (table["max_modulus_mpa"].max() / table["min_modulus_mpa"].min()) ** (1 / 50)
    ratio = binned / material["modulus_mpa"][src]
    assert ratio.max() <= step * 1.0001 and ratio.min() >= 1 / step / 1.0001
    fnodes, materials, blocks, sets, domains = read_feb(d / "fe" / f"{level}.feb")
    np.testing.assert_allclose(fnodes, nodes, rtol=0, atol=1e-9)
    assert sum(len(b[0]) for b in blocks.values()) == len(tets) == len(sets[level])
    assert set(domains.values()) == set(materials) == set(table["material"])


@pytest.mark.slow
def test_subject_fe_model_has_one_part_per_vertebra(workflow_run):
    subject, levels = "scoliosis_demo", ["L1", "L2", "L3", "L4", "L5"]
    d = workflow_run / "results" / "subjects" / subject
    meshes = {lv: io.read_vtu(d / "vertebrae" / f"{lv}.vtu") for lv in levels}
    inp = meshio.read(d / "fe" / f"{subject}.inp")
    np.testing.assert_allclose(inp.points, np.concatenate([m[0] for m in meshes.values()]), rtol=0, atol=1e-9)
    offset = 0
    for lv in levels:
        nodes, tets = meshes[lv]
        ids = inp.cell_sets_dict[lv]["tetra"]
        assert len(ids) == len(tets)
        np.testing.assert_array_equal(sorted_rows(inp.cells_dict["tetra"][ids]), sorted_rows(tets + offset))
        offset += len(nodes)
    # each element carries its standard element's modulus (conserve_mass false), binned
    msh = meshio.read(d / "fe" / f"{subject}.msh")
    phys = msh.cell_data_dict["gmsh:physical"]["tetra"]
    src = msh.cell_data_dict["source_element"]["tetra"].astype(np.int64)
    binned = msh.cell_data_dict["modulus_mpa"]["tetra"]
    table = pd.read_csv(d / "fe" / "materials.tsv", sep="\t")
    step = (table["max_modulus_mpa"].max() / table["min_modulus_mpa"].min()) ** (1 / 50)
    for i, lv in enumerate(levels, start=1):
        own = read_material_vtu(workflow_run / "results" / "standard" / lv / "material.vtu")[2]["modulus_mpa"]
        ratio = binned[phys == i] / own[src[phys == i]]
        assert ratio.max() <= step * 1.0001 and ratio.min() >= 1 / step / 1.0001, lv
    fnodes, materials, blocks, sets, domains = read_feb(d / "fe" / f"{subject}.feb")
    assert [len(sets[lv]) for lv in levels] == [len(meshes[lv][1]) for lv in levels]
    assert {name.split("_bone_")[0] for name in blocks} == set(levels)


@pytest.mark.parametrize("cell_type", ["tetra", "tetra10"])
def test_abaqus_mesh_text_is_meshios_byte_for_byte(tmp_path, cell_type):
    """The fast writer of nodes, elements and sets against meshio's own (sets with ids on
    more than one line, an empty element set left out, an empty node set kept)."""
    import meshio

    from vertebraflow.fe.abaqus_text import mesh_text

    rng = np.random.default_rng(1)
    nodes = rng.normal(scale=40.0, size=(37, 3)) * 10.0 ** rng.integers(-6, 3, size=(37, 1))
    nodes[0] = [0.0, -0.0, 1e-300]
    cells = rng.integers(0, 37, size=(23, 10 if cell_type == "tetra10" else 4))
    cell_sets = {"a": np.arange(3, 20), "empty": np.array([], dtype=int), "b": np.array([0, 22])}
    point_sets = {"p": np.arange(0, 37, 2), "none": np.array([], dtype=int)}
    path = tmp_path / "m.inp"
    meshio.write(path, meshio.Mesh(nodes, [(cell_type, cells)], cell_sets={k: [v] for k, v in cell_sets.items()},
                                   point_sets=point_sets), file_format="abaqus", float_fmt=".12g")
    want = path.read_text().replace("TYPE=C3D10MH", "TYPE=C3D10")
    assert mesh_text(nodes, cells, cell_type, cell_sets, point_sets) == want
