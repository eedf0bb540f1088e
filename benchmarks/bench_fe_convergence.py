"""Mesh convergence of the virtual test: linear (C3D4) against quadratic (C3D10) tets and
refined meshes, and where the linear tets' excess stiffness sits.

Experiments per level (each row of ``benchmarks/results/fe_convergence.tsv`` is one
CalculiX solve of the level's compression model, docs/fe-virtual-test.md):

* ``base``: the workflow's model (``cdt.vtu``, C3D4); ``c3d10``: the same tets made
  quadratic (mid-edge nodes), as the workflow's test solves them (SPOOLES);
  ``c3d10_iterative``: with ccx's iterative Cholesky solver instead (on request);
* ``a{V}``: TetGen again on the same surface (``cdt_surface.ply``) with a maximum tet
  volume V mm^3, the material mapped again from the CT, the regions found again (C3D4);
* ``plates``: the surface remeshed to 0.6 mm edges on the end plates and two rings
  of faces around them, then TetGen as the workflow runs it (C3D4), and ``plates_a1``
  with a 1 mm^3 volume bound as well;
* ``split8``: every tet of the base cut into 8 (its C3D10 nodes), each keeping its
  parent's material and the plates' sets of the C3D10 model: the same material field
  at half the element size (on request: ~150 s).

``extrapolated`` rows: K(N) = K_inf + c N^(-2/3) (energy error ~ h^2) through the two
finest ``a{V}`` meshes. ``benchmarks/results/fe_convergence_energy.tsv``: the energy of
u10 - u4 per element (C3D4's space lies in C3D10's, with the same prescribed
displacements, so its sum is (K4 - K10) d^2), by region.

    .venv/bin/python benchmarks/bench_fe_convergence.py [--results results] [--levels L5 L3]
        [--volumes 1.0 0.4] [--only base c3d10 ...] [--threads 2]
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))
sys.path.insert(0, str(REPO / "benchmarks"))

from bench_virtual_test import LAW, MATERIAL, level_model  # noqa: E402
from vertebraflow import io  # noqa: E402
from vertebraflow.fe import calculix, compression, export as fe, regions  # noqa: E402
from vertebraflow.fe.material import map_material  # noqa: E402
from vertebraflow.geometry.mesh import is_closed_manifold, orient_outward  # noqa: E402
from vertebraflow.geometry.topology import compact  # noqa: E402
from vertebraflow.geometry.tets import orient_tets, tet_volumes  # noqa: E402
from vertebraflow.io.control_points import read_points  # noqa: E402
from vertebraflow.meshing.tetmesh import tetrahedralize  # noqa: E402
from vertebraflow.stages.virtual_test import solve_compression  # noqa: E402
from vertebraflow.workflow.config import schema_defaults  # noqa: E402

COLUMNS = ["experiment", "level", "element_type", "solver", "elements", "nodes", "stiffness_n_per_mm",
           "strength_n", "relative_to_c3d10", "relative_to_extrapolated", "mesh_seconds", "solve_seconds",
           "load_average"]
ENERGY_COLUMNS = ["level", "region", "gap_share", "volume_share", "energy_share", "relative_error"]
#: corners and octahedron of a C3D10 (mid-edge nodes 4-9 on edges 01, 12, 20, 03, 13, 23), diagonal 6-8
SPLIT8 = np.array([[0, 4, 6, 7], [4, 1, 5, 8], [6, 5, 2, 9], [7, 8, 9, 3],
                   [4, 5, 6, 8], [4, 6, 7, 8], [6, 5, 9, 8], [6, 9, 7, 8]])
PLATE_EDGE_MM, PLATE_RINGS = 0.6, 2


def split8(model):
    """Each tet cut into 8 through its C3D10 nodes, each child with its parent's material."""
    q = compression.quadratic(model)
    tets, _, degenerate = orient_tets(q.nodes, q.tets[:, SPLIT8].reshape(-1, 4))
    assert degenerate == 0
    children = {k: (np.asarray(v)[:, None] * 8 + np.arange(8)).ravel() for k, v in q.element_sets.items()}
    return replace(q, tets=tets, element_part=np.repeat(q.element_part, 8),
                   element_material=np.repeat(q.element_material, 8), source_element=np.arange(len(tets)),
                   element_sets=children, surfaces={})


def plate_surface(std, level, edge_mm=PLATE_EDGE_MM, rings=PLATE_RINGS):
    """The level's CDT surface with its end-plate faces (and ``rings`` around) remeshed to ``edge_mm``."""
    import pymeshlab
    from scipy.spatial import cKDTree

    sv, sf = io.read_ply(std / "cdt_surface.ply")
    nodes, tets = io.read_vtu(std / "cdt.vtu")
    reg = regions.vertebra_regions(nodes, tets, read_points(std / "landmarks.csv"), level)
    plate = nodes[np.concatenate([reg["node_sets"][f"{level}_endplate_{p}"] for p in ("superior", "inferior")])]
    on_plate = cKDTree(plate).query(sv)[0] < 1e-6
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=sv, face_matrix=sf, f_scalar_array=on_plate[sf].all(1).astype(float)))
    ms.compute_selection_by_scalar_per_face(minq=0.5, maxq=1.5)
    for _ in range(rings):
        ms.apply_selection_dilatation()
    ms.meshing_isotropic_explicit_remeshing(iterations=3, targetlen=pymeshlab.PureValue(edge_mm), selectedonly=True,
                                             featuredeg=60.0, checksurfdist=True, maxsurfdist=pymeshlab.PureValue(0.1))
    v, f = compact(ms.current_mesh().vertex_matrix().astype(np.float64), ms.current_mesh().face_matrix())
    f = orient_outward(v, f)
    if not is_closed_manifold(v, f):
        raise RuntimeError(f"{level}: the plate-refined surface is not a closed manifold")
    return v, f


def remeshed(results, level, max_volume=None, plates=False):
    """(model with regions, regions) on a new TetGen mesh of the level, material mapped again."""
    std = Path(results) / "standard" / level
    v, f = plate_surface(std, level) if plates else io.read_ply(std / "cdt_surface.ply")
    nodes, tets = tetrahedralize(v, f, max_volume=max_volume)
    mat = map_material(nodes, tets, io.read_image(std / "volume.nii.gz"), LAW,
                       points_per_edge=MATERIAL["points_per_edge"])
    model = fe.assemble([fe.FEPart(level, nodes, tets, mat["modulus_mpa"], mat["density_g_cm3"])],
                        n_bins=MATERIAL["bins"], spacing=MATERIAL["bin_spacing"], poisson_ratio=LAW.poisson_ratio)
    reg = regions.vertebra_regions(nodes, tets, read_points(std / "landmarks.csv"), level)
    return compression.add_regions(model, level, reg), reg


def solve(model, level, reg, threads, workdir, solver=None, keep=False):
    """Solve; with ``keep`` also return every integration point's strain (elements, points, 6)."""
    inp = Path(workdir) / f"{level}_compression.inp"
    axis = reg["frame"]["superior"]
    d = schema_defaults()["virtual_test"]["displacement_mm"]
    compression.write_compression(model, level, axis, inp=inp, displacement_mm=d, solver=solver)
    if not keep:
        out, _, _ = solve_compression(inp, level, axis, d, reg["summary"]["height_mm"], threads=threads,
                                      workdir=workdir, cfg=schema_defaults()["virtual_test"])
        return out, None
    run = calculix.run(inp, threads=threads)
    force = calculix.total_forces(run["dat"])[f"{level}_ENDPLATE_SUPERIOR".upper()]
    text = Path(run["dat"]).read_text()
    rows = np.array(calculix._blocks(text, "strains (elem, integ.pnt.,exx,eyy,ezz,exy,exz,eyz)")[level.upper()]
                    .split(), dtype=np.float64).reshape(-1, 8)
    rows = rows[np.lexsort((rows[:, 1], rows[:, 0]))]
    out = {"stiffness_n_per_mm": float(-force @ axis / d), "strength_n": float("nan"), "solve_seconds": run["seconds"],
           "element_type": "C3D10" if model.tets.shape[1] == 10 else "C3D4"}
    return out, rows[:, 2:].reshape(len(model.tets), -1, 6)


def energy_density(eps, modulus, nu=0.3):
    """eps : C : eps of isotropic elasticity (tensor shear components)."""
    lam, mu = modulus * nu / ((1 + nu) * (1 - 2 * nu)), modulus / (2 * (1 + nu))
    trace = eps[..., :3].sum(-1)
    return lam * trace ** 2 + 2 * mu * ((eps[..., :3] ** 2).sum(-1) + 2 * (eps[..., 3:] ** 2).sum(-1))


def energy_rows(level, model, reg, e4, e10):
    """The gap's energy by region: plate layer (elements with a plate node), stiff elements, posterior."""
    modulus = np.array([model.materials[j]["modulus_mpa"] for j in model.element_material])
    volume = tet_volumes(model.nodes, model.tets)
    gap = energy_density(e10 - e4[:, :1, :], modulus[:, None]).mean(1) * volume
    energy = energy_density(e10, modulus[:, None]).mean(1) * volume
    plates = np.concatenate([model.node_sets[f"{level}_endplate_{p}"] for p in ("superior", "inferior")])
    touch = np.isin(model.tets, plates).any(1)
    body = np.zeros(len(model.tets), bool)
    body[model.element_sets[f"{level}_body"]] = True
    stiff = modulus > np.quantile(modulus, 0.9)
    rows = []
    for name, sel in (("all", np.ones_like(body)), ("plate layer", touch), ("rest", ~touch),
                      ("stiffest 10%", stiff), ("stiffest 10% in plate layer", stiff & touch), ("posterior", ~body)):
        rows.append({"level": level, "region": name, "gap_share": gap[sel].sum() / gap.sum(),
                     "volume_share": volume[sel].sum() / volume.sum(), "energy_share": energy[sel].sum() / energy.sum(),
                     "relative_error": gap[sel].sum() / energy[sel].sum()})
    return rows


def run_level(args, level, workdir, rows, energy):
    base, reg = level_model(args.results, level)
    todo = args.only or ["base", "c3d10", *[f"a{v:g}" for v in args.volumes], "plates", "plates_a1"]
    e4 = e10 = None
    for name in todo:
        t0 = time.perf_counter()
        solver, model, r = None, base, reg
        if name in ("c3d10", "c3d10_iterative"):
            model, solver = compression.quadratic(base), ("ITERATIVE CHOLESKY" if name == "c3d10_iterative" else None)
        elif name == "split8":
            model = split8(base)
        elif name.startswith("a"):
            model, r = remeshed(args.results, level, max_volume=float(name[1:]))
        elif name.startswith("plates"):
            model, r = remeshed(args.results, level, max_volume=1.0 if name == "plates_a1" else None, plates=True)
        mesh_s, load = time.perf_counter() - t0, os.getloadavg()[0]
        out, strains = solve(model, level, r, args.threads, workdir, solver, keep=name in ("base", "c3d10"))
        e4, e10 = (strains, e10) if name == "base" else (e4, strains) if name == "c3d10" else (e4, e10)
        rows.append({"experiment": name, "level": level, **out, "solver": solver or "SPOOLES",
                     "elements": len(model.tets), "nodes": len(model.nodes), "mesh_seconds": mesh_s,
                     "load_average": load})
        print(f"{level} {name:>14} {out['element_type']} {len(model.tets):8d} tets {out['stiffness_n_per_mm']:8.0f} N/mm"
              f"  solve {out['solve_seconds']:6.1f} s  (load {load:.1f})", flush=True)
    if e4 is not None and e10 is not None:
        energy += energy_rows(level, base, reg, e4, e10)
    finish(rows, level)


def finish(rows, level):
    """Ratios to the level's C3D10 row and to the extrapolation through its two finest a{V} meshes."""
    mine = [r for r in rows if r["level"] == level]
    ref = next((r["stiffness_n_per_mm"] for r in mine if r["experiment"] == "c3d10"), None)
    refined = sorted((r for r in mine if r["experiment"][1:].replace(".", "").isdigit() and r["experiment"][0] == "a"),
                     key=lambda r: r["elements"])[-2:]
    k_inf = None
    if len(refined) == 2:
        x = [r["elements"] ** (-2 / 3) for r in refined]
        k = [r["stiffness_n_per_mm"] for r in refined]
        k_inf = k[1] - (k[0] - k[1]) / (x[0] - x[1]) * x[1]
        rows.append({"experiment": "extrapolated", "level": level, "element_type": "C3D4", "stiffness_n_per_mm": k_inf})
    for r in [r for r in rows if r["level"] == level]:
        r["relative_to_c3d10"] = r["stiffness_n_per_mm"] / ref if ref else None
        r["relative_to_extrapolated"] = r["stiffness_n_per_mm"] / k_inf if k_inf else None


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", default="results")
    ap.add_argument("--levels", nargs="+", default=["L5", "L3"])
    ap.add_argument("--volumes", nargs="+", type=float, default=[1.0, 0.4])
    ap.add_argument("--only", nargs="*", default=[], help="these experiments only (base, c3d10, c3d10_iterative, "
                                                          "a<V>, plates, plates_a1, split8)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default=str(REPO / "benchmarks" / "results" / "fe_convergence.tsv"))
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; ccx on {args.threads} threads")
    rows, energy = [], []
    with tempfile.TemporaryDirectory() as workdir:
        for level in args.levels:
            run_level(args, level, workdir, rows, energy)
            io.write_rows_tsv(rows, COLUMNS, args.out)
    io.write_rows_tsv(rows, COLUMNS, args.out)
    if energy:
        io.write_rows_tsv(energy, ENERGY_COLUMNS, str(Path(args.out).with_name("fe_convergence_energy.tsv")))
    for r in energy:
        print(f"{r['level']} {r['region']:>28}: {100 * r['gap_share']:5.1f}% of the gap, {100 * r['volume_share']:5.1f}% "
              f"of the volume, {100 * r['energy_share']:5.1f}% of the energy (relative error {r['relative_error']:.3f})")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
