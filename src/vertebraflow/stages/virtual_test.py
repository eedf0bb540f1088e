"""The virtual compression test of a vertebra: solve its compression model with CalculiX and
turn the solution into stiffness, apparent modulus, strength and a strain picture.

The test solves the level's model with the element type of ``virtual_test.element``:
quadratic tets (C3D10, the default) on the workflow's tet mesh are within 0.5 % of the
mesh-converged stiffness on L5, where linear tets (C3D4, the ready-to-run file's) are
4-8 % too stiff (benchmarks/bench_fe_convergence.py, docs/fe-virtual-test.md)."""
from __future__ import annotations

import json
import logging
import shutil
import tempfile
from pathlib import Path

import numpy as np

import meshio

from vertebraflow import io
from vertebraflow.fe import calculix, strength
from vertebraflow.fe import export as fe
from vertebraflow.fe.compression import quadratic, write_compression
from vertebraflow.fe.material import read_material_vtu
from vertebraflow.fe.regions import boundary_element_faces, face_triangles
from vertebraflow.geometry.tets import tet_volumes
from vertebraflow.io.control_points import read_points
from vertebraflow.io.points_table import read_subject_points
from vertebraflow.anatomy import sorted_levels
from vertebraflow.stages.export import assemble_model, subject_part, with_regions
from vertebraflow.views.strain import render_strain

log = logging.getLogger("vertebraflow")

#: columns of results/tables/virtual_test.tsv
VIRTUAL_TEST_COLUMNS = [
    "level", "stiffness_n_per_mm", "strength_n", "apparent_modulus_mpa", "force_n", "displacement_mm",
    "nominal_strain", "height_mm", "mean_area_mm2", "superior_area_mm2", "inferior_area_mm2", "axis_tilt_deg",
    "elements", "element_type", "boundary_conditions", "criterion", "solve_seconds",
]
#: element types of the test; ccx solves both with SPOOLES, its direct solver (its iterative
#: Cholesky solver is 30 % faster on C3D10 but leaves 0.3-1.3 % of the force unbalanced)
ELEMENTS = ("C3D10", "C3D4")
BOUNDARY_CONDITIONS = ("inferior end plate fixed (x, y, z); superior end plate displaced along -superior axis, "
                       "no lateral motion")


def _criterion(cfg):
    return (f"{100 * cfg['critical_fraction']:g}% of body volume beyond principal yield strain "
            f"(-{100 * cfg['yield_strain_compression']:g}% / +{100 * cfg['yield_strain_tension']:g}%)")


def solve_compression(inp, part, superior, displacement_mm, height_mm, *, cfg, threads=1, workdir=None,
                      fractions=()):
    """Run ``inp`` (a :mod:`vertebraflow.fe.compression` model) in ``workdir`` (a temporary
    folder if None) and return (results dict, mesh (nodes, tets), (K,) min principal strain);
    ``cfg`` is config ``virtual_test``; ``fractions``: further critical fractions, their
    strengths in ``strength_at``."""
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        job = Path(tmp) / Path(inp).name
        shutil.copy(inp, job)
        run = calculix.run(job, threads=threads)
        forces = calculix.total_forces(run["dat"])
        mesh = meshio.read(job)
        tets = mesh.cells[0].data
        tensors = calculix.element_strains(run["dat"], part, len(tets))
    nodes = mesh.points
    tets4 = tets[:, :4]  # quadratic tets (straight-sided): the corners give the volume
    body = np.asarray(mesh.cell_sets_dict[f"{part}_body"][mesh.cells[0].type])
    top, bottom = forces[f"{part}_ENDPLATE_SUPERIOR".upper()], forces[f"{part}_ENDPLATE_INFERIOR".upper()]
    out = strength.summarise(top, superior, displacement_mm, tensors,
                             tet_volumes(nodes, tets4), body, height_mm,
                             yield_compression=cfg["yield_strain_compression"],
                             yield_tension=cfg["yield_strain_tension"], fraction=cfg["critical_fraction"])
    balance = top + bottom
    ratio = strength.yield_ratio(tensors[body], cfg["yield_strain_compression"], cfg["yield_strain_tension"])
    volumes = tet_volumes(nodes, tets4)[body]
    out["strength_at"] = {float(f): strength.strength(out["force_n"], ratio, volumes, f) for f in fractions}
    out.update(displacement_mm=float(displacement_mm), elements=int(len(tets)), solve_seconds=run["seconds"],
               element_type="C3D10" if tets.shape[1] == 10 else "C3D4",
               force_balance_n=float(np.linalg.norm(balance)))
    return out, (nodes, tets4), strength.principal_strains(tensors)[:, 0]


def compression_model(part, points, cfg, material, workdir="."):
    """Write the compression model of one vertebra (an :class:`~vertebraflow.fe.export.FEPart`
    with its control ``points``) with ``cfg['element']`` tets into ``workdir`` (``cfg``: config
    ``virtual_test``, ``material``: config ``material``); returns (the ``.inp`` path, its
    regions as :func:`..export.with_regions` found them)."""
    if cfg["element"] not in ELEMENTS:
        raise ValueError(f"virtual_test.element = {cfg['element']!r}: expected one of {', '.join(ELEMENTS)}")
    model = assemble_model([part], material)
    model, found = with_regions(model, {part.name: (part.nodes, part.tets, points)})
    if cfg["element"] == "C3D10":
        model = quadratic(model)
    inp = Path(workdir) / f"{part.name}_compression.inp"
    write_compression(model, part.name, found[part.name]["frame"]["superior"], inp=inp,
                      displacement_mm=cfg["displacement_mm"])
    return inp, found[part.name]


def _row(level, out, regions, cfg):
    summary = regions["summary"]
    return {"level": level, **out, "superior_area_mm2": summary[f"{level}_endplate_superior"]["area_mm2"],
            "inferior_area_mm2": summary[f"{level}_endplate_inferior"]["area_mm2"],
            "axis_tilt_deg": summary["tilt_from_z_deg"], "boundary_conditions": BOUNDARY_CONDITIONS,
            "criterion": _criterion(cfg)}


def virtual_test(level, material_vtu, landmarks, *, result, config, material, picture=None, threads=1):
    """Build and solve the level's compression model (its ``material.vtu`` binned as
    ``fe_standard`` bins it, its regions from the ``landmarks``); write ``result`` (JSON,
    one table row) and ``picture``. ``config`` is config ``virtual_test``, ``material`` config ``material``."""
    cfg = config
    nodes, tets, mat = read_material_vtu(material_vtu)
    part = fe.FEPart(level, nodes, tets, mat["modulus_mpa"], mat["density_g_cm3"])
    with tempfile.TemporaryDirectory(dir=Path(result).parent) as tmp:
        inp, regions = compression_model(part, read_points(landmarks), cfg, material, tmp)
        out, (mesh_nodes, tets4), emin = solve_compression(inp, level, regions["frame"]["superior"],
                                                           cfg["displacement_mm"], regions["summary"]["height_mm"],
                                                           threads=threads, cfg=cfg, workdir=tmp)
    row = _row(level, out, regions, cfg)
    log.info("%s: %.0f N/mm, strength %.0f N, apparent modulus %.0f MPa (%s, %d elements, ccx %.1f s, "
             "force balance %.2g N)", level, row["stiffness_n_per_mm"], row["strength_n"],
             row["apparent_modulus_mpa"], row["element_type"], row["elements"], row["solve_seconds"],
             row["force_balance_n"])
    io.write_json(row, result)
    if picture is not None:
        strain_picture(level, mesh_nodes, tets4, emin, row, picture)
    return row


def virtual_test_subject(subject, levels, vertebrae_dir, standard_materials, control_points, *, table,
                         material, config, threads=1):
    """Each personalised vertebra of a subject tested alone as a standard level is (its
    standard model's materials, its own end plates and axes): one row per level in ``table``.
    ``config`` is config ``virtual_test``, ``material`` config ``material``."""
    cfg, mcfg = config, material
    rows = []
    with tempfile.TemporaryDirectory(dir=Path(table).parent) as tmp:
        for level in sorted_levels(levels):
            part = subject_part(level, Path(vertebrae_dir) / f"{level}.vtu", standard_materials[level], mcfg)
            points = read_subject_points(control_points[level], subject, level)
            inp, regions = compression_model(part, points, cfg, mcfg, tmp)
            out, _, _ = solve_compression(inp, level, regions["frame"]["superior"], cfg["displacement_mm"],
                                          regions["summary"]["height_mm"], threads=threads, cfg=cfg, workdir=tmp)
            rows.append({"subject": subject, **_row(level, out, regions, cfg)})
            log.info("%s %s: %.0f N/mm, strength %.0f N", subject, level, out["stiffness_n_per_mm"], out["strength_n"])
    io.write_rows_tsv(rows, ["subject", *VIRTUAL_TEST_COLUMNS], table)
    return rows


def strain_picture(level, nodes, tets, emin, row, path):
    """The surface coloured by its elements' minimum principal strain."""
    elements, opposite = boundary_element_faces(tets)
    lo = float(np.percentile(emin, 1))
    render_strain(nodes, face_triangles(tets, elements, opposite), emin[elements], path,
                  f"{level}: minimum principal strain, compression by {row['displacement_mm']:g} mm",
                  f"stiffness {row['stiffness_n_per_mm'] / 1000:.1f} kN/mm, strength {row['strength_n'] / 1000:.2f} kN "
                  f"({row['criterion']})", (lo, 0.0), label="min principal strain")


def virtual_test_table(results, path):
    """One row per level's result JSON."""
    rows = [json.loads(Path(p).read_text()) for p in results]
    io.write_rows_tsv(rows, VIRTUAL_TEST_COLUMNS, path)
