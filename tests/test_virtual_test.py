"""The virtual compression test: the load case written, solved by CalculiX and read back,
against a prism's analytic answer; the strength criterion; the FEBio twin's structure."""
from __future__ import annotations

import shutil
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from conftest import ASSEMBLE, schema_material
from tests.test_fe_regions import tilted_prism
from vertebraflow.fe import compression, export as fe, regions, strength
from vertebraflow.stages.virtual_test import compression_model, solve_compression
from vertebraflow.workflow.config import schema_defaults

VIRTUAL_TEST = schema_defaults()["virtual_test"]   # the workflow's yield strains, displacement, ...

CCX = shutil.which("ccx")
needs_ccx = pytest.mark.skipif(CCX is None, reason="CalculiX (ccx) not installed: apt-get install calculix-ccx "
                                                  "(tools/system_packages.sh)")
E_MPA = 800.0


def prism_model(poisson=0.0, tilt_deg=12.0):
    nodes, tets, points, rot, area, h = tilted_prism(tilt_deg=tilt_deg)
    material = {"name": "bone", "modulus_mpa": E_MPA, "density_g_cm3": 1.0, "poisson_ratio": poisson}
    model = fe.assemble([fe.FEPart("L3", nodes, tets, material=material)], **ASSEMBLE)
    reg = regions.vertebra_regions(nodes, tets, points, "L3")
    return compression.add_regions(model, "L3", reg), reg, area, h


@needs_ccx
@pytest.mark.parametrize("quadratic", [False, pytest.param(True, marks=pytest.mark.slow)], ids=["C3D4", "C3D10"])
def test_tilted_prism_stiffness_is_e_a_over_h(tmp_path, quadratic):
    """A prism tilted 12 degrees off z, squashed along its own axis (no Poisson effect, so
    the fixed plates do not stiffen it): the reaction is E A d / h to 1e-6 and every
    element's principal strains are (-d/h, 0, 0), which holds in the tilted frame only if
    the shear components are read as tensor components."""
    model, reg, area, h = prism_model()
    if quadratic:
        model = compression.quadratic(model)
    inp = tmp_path / "prism_compression.inp"
    d = 0.05
    compression.write_compression(model, "L3", reg["frame"]["superior"], inp=inp, displacement_mm=d)
    out, _, emin = solve_compression(inp, "L3", reg["frame"]["superior"], d, reg["summary"]["height_mm"],
                                     cfg=schema_defaults()["virtual_test"] | {"critical_fraction": 0.02})
    assert out["element_type"] == ("C3D10" if quadratic else "C3D4")
    assert out["stiffness_n_per_mm"] == pytest.approx(E_MPA * area / h, rel=1e-6)
    assert out["apparent_modulus_mpa"] == pytest.approx(E_MPA, rel=1e-6)
    np.testing.assert_allclose(emin, -d / h, rtol=1e-5)
    # uniform strain: every element yields at once, at the load that strains it to 0.77 %
    assert out["strength_n"] == pytest.approx(E_MPA * area * VIRTUAL_TEST["yield_strain_compression"], rel=1e-5)
    assert out["force_balance_n"] < 1e-6 * out["force_n"]


@needs_ccx
@pytest.mark.parametrize("element", ["C3D4", pytest.param("C3D10", marks=pytest.mark.slow)])
def test_compression_model_builds_the_configured_element(tmp_path, element):
    """The virtual test's model of a bone part (a material per element, binned as fe_standard
    bins it) with either element type: E A / h on the nu = 0 prism; an unknown element type
    is refused by name."""
    nodes, tets, points, _, area, h = tilted_prism(tilt_deg=12.0)
    part = fe.FEPart("L3", nodes, tets, np.full(len(tets), E_MPA), np.full(len(tets), 1.0))
    cfg = {**schema_defaults()["virtual_test"], "element": element}
    inp, reg = compression_model(part, points, cfg, schema_material({"poisson_ratio": 0.0}), tmp_path)
    out, _, _ = solve_compression(inp, "L3", reg["frame"]["superior"], cfg["displacement_mm"],
                                  reg["summary"]["height_mm"], cfg=cfg)
    assert out["element_type"] == element
    assert out["stiffness_n_per_mm"] == pytest.approx(E_MPA * area / h, rel=1e-6)
    assert out["force_balance_n"] < 1e-6 * out["force_n"]
    with pytest.raises(ValueError, match="virtual_test.element = 'C3D8'"):
        compression_model(part, points, {**cfg, "element": "C3D8"}, None, tmp_path)


@needs_ccx
def test_poisson_effect_stiffens_the_fixed_ends(tmp_path):
    """With nu = 0.3 the bonded plates stop the ends from widening: stiffer than E A / h, by a few per cent."""
    model, reg, area, h = prism_model(poisson=0.3)
    inp = tmp_path / "prism_compression.inp"
    compression.write_compression(model, "L3", reg["frame"]["superior"], inp=inp,
                                  displacement_mm=VIRTUAL_TEST["displacement_mm"])
    out, _, _ = solve_compression(inp, "L3", reg["frame"]["superior"], 0.1, reg["summary"]["height_mm"],
                                  cfg=schema_defaults()["virtual_test"])
    assert 1.0 < out["stiffness_n_per_mm"] / (E_MPA * area / h) < 1.2


def test_strength_is_the_load_at_the_critical_volume_fraction():
    ratio = np.array([4.0, 2.0, 1.0, 0.5])  # strain / yield at the solved load
    volumes = np.array([1.0, 1.0, 48.0, 50.0])
    # 2 % of 100 mm3 = 2 mm3: reached by the two most strained elements; the second yields at F / 2
    assert strength.strength(1000.0, ratio, volumes, fraction=0.02) == pytest.approx(500.0)
    assert strength.strength(1000.0, ratio, volumes, fraction=0.01) == pytest.approx(250.0)
    assert strength.strength(1000.0, ratio, volumes, fraction=0.5) == pytest.approx(1000.0)
    tensors = np.zeros((2, 3, 3))
    tensors[0, 2, 2] = -0.0077
    tensors[1, 0, 0] = 0.0140
    ratio_at = strength.yield_ratio(tensors, VIRTUAL_TEST["yield_strain_compression"],
                                    VIRTUAL_TEST["yield_strain_tension"])
    np.testing.assert_allclose(ratio_at, [1.0, 2.0])
    with pytest.raises(ValueError, match="critical_fraction"):
        strength.strength(1.0, ratio, volumes, fraction=1.5)


def test_febio_twin_is_a_complete_febio_4_model(tmp_path):
    """Structure of FEBio 4.0: sections in order, every referenced set, material and load controller defined."""
    model, reg, _, _ = prism_model(poisson=0.3)
    feb = tmp_path / "L3_compression.feb"
    compression.write_compression(model, "L3", reg["frame"]["superior"], feb=feb, displacement_mm=0.1)
    root = ET.parse(feb).getroot()
    assert root.tag == "febio_spec" and root.get("version") == "4.0"
    order = [c.tag for c in root]
    assert order == ["Module", "Control", "Material", "Mesh", "MeshDomains", "Boundary", "LoadData", "Output"]
    mesh = root.find("Mesh")
    node_sets = {s.get("name") for s in mesh.findall("NodeSet")}
    materials = {m.get("name") for m in root.find("Material")}
    assert {d.get("mat") for d in root.find("MeshDomains")} <= materials
    assert {d.get("name") for d in root.find("MeshDomains")} == {e.get("name") for e in mesh.findall("Elements")}
    lcs = {lc.get("id") for lc in root.find("LoadData")}
    bcs = root.find("Boundary").findall("bc")
    assert {bc.get("type") for bc in bcs} == {"zero displacement", "prescribed displacement"}
    for bc in bcs:
        assert bc.get("node_set") in node_sets
        if bc.get("type") == "prescribed displacement":
            assert bc.find("value").get("lc") in lcs and bc.find("dof").text in "xyz"
    u = {bc.find("dof").text: float(bc.find("value").text) for bc in bcs if bc.find("dof") is not None}
    np.testing.assert_allclose([u["x"], u["y"], u["z"]], -0.1 * reg["frame"]["superior"], atol=1e-12)
    sets = {s.get("name"): {int(i) for i in s.text.split(",")} for s in mesh.findall("NodeSet")}
    logged = [{int(i) for i in d.text.split(",")} for d in root.find("Output").find("logfile")]
    assert logged == [sets["L3_endplate_superior"], sets["L3_endplate_inferior"]]


@pytest.mark.slow
@needs_ccx
def test_workflow_virtual_test_table(workflow_run):
    """Every standard level tested: a positive stiffness and strength, the default C3D10,
    and the level's compression model is the one its own file describes (same nodes)."""
    import meshio
    import pandas as pd

    table = pd.read_csv(workflow_run / "results" / "tables" / "virtual_test.tsv", sep="\t")
    std = sorted(p.name for p in (workflow_run / "results" / "standard").iterdir())
    assert sorted(table["level"]) == std
    assert (table["stiffness_n_per_mm"] > 0).all() and (table["strength_n"] > 0).all()
    assert set(table["element_type"]) == {"C3D10"}
    level = table["level"][0]
    fe_dir = workflow_run / "results" / "standard" / level / "fe"
    assert (fe_dir / "strain.png").stat().st_size > 10_000
    np.testing.assert_array_equal(meshio.read(fe_dir / f"{level}.inp").points,
                                  meshio.read(fe_dir / f"{level}_compression.inp").points)
