"""The export stages: finite-element models with bone material and the interactive 3D viewers."""
from __future__ import annotations

import logging
import sys
import time
from pathlib import Path

import numpy as np

from vertebraflow import io
from vertebraflow.fe import export as fe
from vertebraflow.fe.compression import add_regions, write_compression
from vertebraflow.fe.material import (MaterialLaw, bin_materials, carry_material, implausible_material, map_material,
                                      read_material_vtu, write_material_vtu)
from vertebraflow.fe.regions import frame_json, vertebra_regions
from vertebraflow.geometry.tets import boundary_surface, tet_volumes
from vertebraflow.io.control_points import read_points
from vertebraflow.io.points_table import read_subject_points
from vertebraflow.spine.discs import disc_fe_parts, disc_files
from vertebraflow.anatomy import sorted_levels
from vertebraflow.views.viewer import write_viewer

log = logging.getLogger("vertebraflow")


def fe_standard(level, tets_path, volume_path, material_path, *, inp, msh, feb, materials, material, displacement_mm,
                landmarks=None, axes=None, compression_inp=None, compression_feb=None):
    """Standard tets + HU volume -> per-element bone material (``material.vtu``) and the
    level's FE model (``inp``, ``msh``, ``feb`` and the ``materials`` TSV), as Bonemat does.
    With the level's ``landmarks``: its named regions and axes in the files and in
    ``axes`` (JSON), and the ready-to-run compression model (``compression_inp``/``_feb``).
    ``material`` is config ``material``, ``displacement_mm`` config ``virtual_test.displacement_mm``."""
    law = MaterialLaw.from_config(material)
    nodes, tets = io.read_vtu(tets_path)
    t0 = time.perf_counter()
    mat = map_material(nodes, tets, io.read_image(volume_path), law, points_per_edge=material["points_per_edge"])
    log.info("material of %s: %d tets in %.2f s; modulus MPa p1/median/p99 %s; %.2f%% of samples floored",
             level, len(tets), time.perf_counter() - t0,
             np.percentile(mat["modulus_mpa"], [1, 50, 99]).round(1).tolist(), 100 * mat["floored"].mean())
    for warning in implausible_material(mat, law, level):
        log.warning("material: %s", warning)
        print(f"vertebraflow warning: material of {warning}", file=sys.stderr)
    write_material_vtu(material_path, nodes, tets, mat)
    model = assemble_model([fe.FEPart(level, nodes, tets, mat["modulus_mpa"], mat["density_g_cm3"])], material)
    if landmarks is not None:
        model, found = with_regions(model, {level: (nodes, tets, read_points(landmarks))}, axes)
        write_compression(model, level, found[level]["frame"]["superior"], compression_inp, compression_feb,
                          displacement_mm=displacement_mm)
    fe.write_all(model, inp, msh, feb, materials, heading=f"vertebraflow standard model {level}")
    log.info("FE model of %s: %d nodes, %d tets, %d materials", level, len(model.nodes), len(model.tets),
             len(model.materials))


def assemble_model(parts, material):
    """The FE model of ``parts`` binned and with the Poisson ratio of the ``material`` config:
    one place for the standard level's files, a subject's and the compression models."""
    return fe.assemble(parts, n_bins=material["bins"], spacing=material["bin_spacing"],
                       poisson_ratio=MaterialLaw.from_config(material).poisson_ratio)


def with_regions(model, parts, axes_path=None):
    """``model`` with each part's regions (``parts``: ``{name: (nodes, tets, control points)}``),
    and the regions found; their axes and summaries to ``axes_path`` (JSON)."""
    found = {}
    for name, (nodes, tets, points) in parts.items():
        found[name] = vertebra_regions(nodes, tets, points, name)
        model = add_regions(model, name, found[name])
        s = found[name]["summary"]
        log.info("%s: end plates %d / %d faces (%.0f / %.0f mm2), body %d tets, axis %.1f deg from z", name,
                 s[f"{name}_endplate_superior"]["faces"], s[f"{name}_endplate_inferior"]["faces"],
                 s[f"{name}_endplate_superior"]["area_mm2"], s[f"{name}_endplate_inferior"]["area_mm2"],
                 s[f"{name}_body"]["elements"], s["tilt_from_z_deg"])
    if axes_path is not None:
        io.write_json({name: frame_json(r) for name, r in found.items()}, axes_path)
    return model, found


def fe_subject(subject, levels, vertebrae_dir, standard_materials, *, inp, msh, feb, materials, material,
               extra_parts=(), discs_dir=None, disc_material=None, control_points=None, axes=None):
    """A subject's personalised vertebrae as one FE model, one part (element set) per
    vertebra, each element with its standard model's material (``material.conserve_mass``
    scales the density by the element's volume change). Each vertebra keeps its standard
    model's materials (same names, binned on the standard geometry) unless the mass is
    conserved (then binned on its own). ``extra_parts`` are further
    :class:`~vertebraflow.fe.export.FEPart`; ``discs_dir`` (:func:`..discs.discs_subject`'s
    folder) adds a part ``disc_{upper}_{lower}`` per disc with the fixed ``disc_material``.
    ``control_points`` (``{level: file or points table}``) adds each vertebra's regions and axes (``axes`` JSON);
    ``material`` is config ``material``, ``disc_material`` config ``spine.disc.material``."""
    order = sorted_levels(levels)
    vtus = {lv: Path(vertebrae_dir) / f"{lv}.vtu" for lv in order}
    meshes = {lv: io.read_vtu(vtus[lv]) for lv in order}
    standards = {lv: read_material_vtu(standard_materials[lv]) for lv in order}
    points = None if control_points is None else \
        {lv: read_subject_points(control_points[lv], subject, lv) for lv in order}
    if discs_dir is not None:
        extra_parts = list(extra_parts) + disc_fe_parts(discs_dir, disc_material)
    write_subject_fe(subject, meshes, standards, points, inp=inp, msh=msh, feb=feb, materials=materials,
                     material=material, extra_parts=extra_parts, axes=axes,
                     sources={lv: (vtus[lv], standard_materials[lv]) for lv in order})


def write_subject_fe(subject, meshes, standards, points, *, inp, msh, feb, materials, material,
                     extra_parts=(), axes=None, sources=None):
    """The FE files of :func:`fe_subject` from arrays: ``meshes`` ``{level: (nodes, tets)}``
    in spine order, ``standards`` ``{level: read_material_vtu(...)}``, ``points`` ``{level:
    control points}`` (or None: no regions). A batch calls it with its in-memory vertebrae;
    ``sources`` (``{level: (vtu, material file)}``) name the files in errors."""
    sources = sources or {lv: (f"{subject} {lv}", f"the standard {lv}") for lv in meshes}
    parts = [subject_part_arrays(lv, *meshes[lv], standards[lv], material, sources[lv]) for lv in meshes]
    geometry = {} if points is None else {p.name: (p.nodes, p.tets, points[p.name]) for p in parts}
    parts += list(extra_parts)
    model = assemble_model(parts, material)
    if geometry:
        model, _ = with_regions(model, geometry, axes)
    fe.write_all(model, inp, msh, feb, materials, heading=f"vertebraflow subject {subject}: {', '.join(model.part_names)}")
    log.info("FE model of %s: parts %s, %d nodes, %d tets, %d materials", subject, model.part_names,
             len(model.nodes), len(model.tets), len(model.materials))


def subject_part(level, vtu, standard_material, cfg):
    """One personalised vertebra (its ``.vtu``) as an FE part with its standard model's material
    (:func:`subject_part_arrays`)."""
    return subject_part_arrays(level, *io.read_vtu(vtu), read_material_vtu(standard_material), cfg,
                               (vtu, standard_material))


def subject_part_arrays(level, nodes, tets, standard, cfg, names=("tets", "standard")):
    """One personalised vertebra as an FE part with its standard model's material: each
    element's density and modulus carried over (:func:`~vertebraflow.fe.material.carry_material`)
    and, unless the mass is conserved, the standard model's own binning (same names).
    ``standard`` is ``read_material_vtu``'s result; ``names`` (its tets, the standard) go in errors;
    ``cfg`` is config ``material``."""
    conserve = bool(cfg["conserve_mass"])
    std_nodes, std_tets, mat = standard
    if not np.array_equal(tets, std_tets):
        raise fe.FEExportError(f"{names[0]}: its tets are not those of {names[1]} "
                               f"({len(tets)} vs {len(std_tets)})")
    std_volumes = tet_volumes(std_nodes, tets)
    rho, e = carry_material(mat["density_g_cm3"], mat["modulus_mpa"], std_volumes, tet_volumes(nodes, tets),
                            MaterialLaw.from_config(cfg), conserve_mass=conserve)
    bins = None if conserve else bin_materials(e, rho, std_volumes, n_bins=cfg["bins"],
                                               spacing=cfg["bin_spacing"])
    return fe.FEPart(level, nodes, tets, e, rho, bins=bins)


def viewer_standard(level, mc_path, cdt_path, decimated_path, landmarks_path, html_path):
    """Interactive page of one standard model: the three surfaces and its control points."""
    (v, f), (cv, cf), (dv, df) = io.read_ply(mc_path), io.read_ply(cdt_path), io.read_ply(decimated_path)
    meshes = [{"name": "marching cubes", "vertices": v, "faces": f},
              {"name": "CDT boundary", "vertices": cv, "faces": cf, "visible": False, "colour": "#9fc5e8"},
              {"name": "decimated", "vertices": dv, "faces": df, "visible": False, "edges": True,
               "colour": "#e6c27a"}]
    points = [{"group": f"{level} initial", "name": n, "position": p} for n, p in read_points(landmarks_path).items()]
    write_viewer(html_path, f"{level} standard model", meshes, points,
                 subtitle="marching cubes, CDT boundary and decimated surface; six initial control points")


def viewer_subject(subject, levels, vertebrae_dir, control_points, html_path, discs_dir=None):
    """Interactive page of a subject's spine: each personalised vertebra and its control
    points (and its intervertebral discs, from :func:`..discs.discs_subject`'s folder)."""
    order = sorted_levels(levels)
    surfaces = {lv: io.read_ply(Path(vertebrae_dir) / f"{lv}.ply") for lv in order}
    points = {lv: read_subject_points(control_points[lv], subject, lv) for lv in order}
    discs = []
    if discs_dir is not None:
        discs = [(f"disc {upper}/{lower}", boundary_surface(*io.read_vtu(path)))
                 for upper, lower, path in disc_files(discs_dir)]
    write_subject_viewer(subject, surfaces, points, html_path, discs)


def write_subject_viewer(subject, surfaces, points, html_path, discs=()):
    """The page of :func:`viewer_subject` from arrays: ``surfaces`` ``{level: (vertices, faces)}``
    in spine order, ``points`` ``{level: control points}``, ``discs`` ``[(name, (vertices, faces))]``."""
    meshes = [{"name": lv, "vertices": v, "faces": f} for lv, (v, f) in surfaces.items()]
    marks = [{"group": lv, "name": n, "position": p} for lv in surfaces for n, p in points[lv].items()]
    meshes += [{"name": name, "vertices": v, "faces": f, "colour": "#edeff7"} for name, (v, f) in discs]
    write_viewer(html_path, f"{subject}: personalised spine", meshes, marks,
                 subtitle=f"{', '.join(surfaces)}, dual kriging onto the subject's control points")
