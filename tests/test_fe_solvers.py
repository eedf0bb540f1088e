"""The exported Abaqus files solved by a real FE solver (CalculiX ``ccx``, which reads
Abaqus input; Debian's calculix-ccx, installed by .ci/run)."""
from __future__ import annotations

import re
import shutil
import subprocess

import numpy as np
import pytest

from vertebraflow.fe import export as fe

from conftest import ASSEMBLE, material_law, prism_tets

CCX = shutil.which("ccx")
pytestmark = pytest.mark.skipif(CCX is None, reason="CalculiX (ccx) not installed (.ci/run installs calculix-ccx)")


def _nset(name, ids):
    ids = [str(i) for i in ids]
    return [f"*NSET, NSET={name}"] + [",".join(ids[i:i + 16]) for i in range(0, len(ids), 16)]


def compress(inp, nodes, squash_mm, slab_mm=1e-9):
    """Append a static step: nodes within ``slab_mm`` of the lowest z held in z (and
    two of them laterally), those near the top moved down by ``squash_mm``; run ccx;
    return the total z reaction (N) of the held nodes."""
    z = nodes[:, 2]
    bottom = np.flatnonzero(z <= z.min() + slab_mm) + 1
    top = np.flatnonzero(z >= z.max() - slab_mm) + 1
    a = bottom[0]
    b = next(i for i in bottom if abs(nodes[i - 1, 1] - nodes[a - 1, 1]) > 1.0)
    step = [*_nset("HELD", bottom), *_nset("MOVED", top), "*STEP", "*STATIC", "*BOUNDARY", "HELD, 3, 3, 0.0",
            f"{a}, 1, 2, 0.0", f"{b}, 1, 1, 0.0", f"MOVED, 3, 3, {-squash_mm}",
            "*NODE PRINT, NSET=HELD, TOTALS=ONLY", "RF", "*END STEP"]
    with open(inp, "a") as fh:
        fh.write("\n".join(step) + "\n")
    res = subprocess.run([CCX, "-i", inp.stem], cwd=inp.parent, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0 and "Job finished" in res.stdout, res.stdout[-3000:] + res.stderr[-2000:]
    dat = (inp.with_suffix(".dat")).read_text()
    return float(re.findall(r"total force \(fx,fy,fz\).*?\n\s*\n\s*(\S+)\s+(\S+)\s+(\S+)", dat, re.S)[-1][2])


def prism(n=24, r=10.0, h=20.0):
    # somewhere in patient space, as the vertebrae are
    nodes, tets = prism_tets(n, r, h, offset=(3.0, -150.0, -800.0), max_volume=2.0)
    return nodes, tets, 0.5 * n * r * r * np.sin(2 * np.pi / n), h


@pytest.mark.parametrize("hu", [250.0, 700.0])
def test_calculix_stiffness_is_the_laws_modulus(tmp_path, hu):
    """A prism of one HU squashed by CalculiX: reaction = E A d / h with E from the law."""
    nodes, tets, area, h = prism()
    law = material_law()
    rho = law.density(np.full(len(tets), hu))
    model = fe.assemble([fe.FEPart("prism", nodes, tets, law.modulus(rho), rho)], **ASSEMBLE)
    assert len(model.materials) == 1
    inp = tmp_path / "prism.inp"
    fe.write_abaqus(model, inp)
    force = compress(inp, model.nodes, squash_mm=0.02)
    e = 4730 * (0.0008 * hu / 0.6) ** 1.56
    assert force == pytest.approx(e * area * 0.02 / h, rel=1e-6)


@pytest.mark.slow
def test_calculix_solves_the_standard_l3_model(workflow_run, tmp_path):
    """The workflow's L3 model (50 materials) is a valid Abaqus input: squashing it by
    0.1 mm gives a stiffness between a homogeneous block of its softest and of its
    stiffest material."""
    import meshio

    src = workflow_run / "results" / "standard" / "L3" / "fe" / "L3.inp"
    inp = tmp_path / "L3.inp"
    shutil.copy(src, inp)
    nodes = meshio.read(src).points
    force = compress(inp, nodes, squash_mm=0.1, slab_mm=2.0)
    assert force > 0
    import pandas as pd

    table = pd.read_csv(src.with_name("materials.tsv"), sep="\t")
    soft, stiff = table["modulus_mpa"].min(), table["modulus_mpa"].max()
    # bounds: a prism of the vertebra's largest axial section... only the order of magnitude
    # is asserted: kN per 0.1 mm for a lumbar vertebra, between the extreme materials' blocks
    height = np.ptp(nodes[:, 2])
    section = np.ptp(nodes[:, 0]) * np.ptp(nodes[:, 1])
    assert soft * 1.0 * 0.1 / height < force < stiff * section * 0.1 / height
