"""The standard model's mesh stages (rule group mesh): the isolated mask -> marching-cubes surface,
CDT tets, decimated surface, their comparison and picture. Each reads its inputs, calls the
meshing modules and writes its outputs atomically.
"""
from __future__ import annotations

import logging
import time

from vertebraflow import io
from vertebraflow.geometry import mesh
from vertebraflow.meshing.cdt import CDTParams, build_cdt
from vertebraflow.meshing.decimate import decimate as dec
from vertebraflow.meshing.marching_cubes import marching_cubes as mc, mask_voxel_volume
from vertebraflow.segmentation import SegmentationError
from vertebraflow.segmentation.quality import surface_flags
from vertebraflow.views.render import render_models

log = logging.getLogger("vertebraflow")


def marching_cubes(mask_path, mesh_path, stats_path, *, smoothing_iterations, passband, strict, threads=1,
                   level=None):
    """Isolated mask -> ``mc.ply`` with outward normals + stats (faces, vertices, seconds, topology, quality flags);
    the keyword values are config ``marching_cubes.*`` and ``segmentation.strict``."""
    m = io.read_image(mask_path)
    t0 = time.perf_counter()
    v, f = mc(m, smoothing_iterations=smoothing_iterations, passband=passband, threads=threads)
    seconds = time.perf_counter() - t0
    stats = mesh.mesh_summary(v, f) | {"seconds": seconds}
    stats["mask_volume_mm3"] = mask_voxel_volume(m)
    stats["quality_flags"] = surface_flags(stats, level)
    for flag in stats["quality_flags"]:
        log.warning("quality: %s %s", level, flag)
    if strict and stats["quality_flags"]:
        raise SegmentationError(f"{level}: segmentation.strict is true and the surface is flagged: "
                                + "; ".join(stats["quality_flags"]))
    io.write_ply(mesh_path, v, f, normals=mesh.vertex_normals(v, f))
    io.write_json(stats, stats_path)
    log.info("marching cubes %s", stats)


def cdt(mask_path, tets_path, surface_path, stats_path, *, poisson_depth, edge_length_mm, quality, engine):
    """Isolated mask -> contour point cloud -> surface -> TetGen CDT (``cdt.vtu``, ``cdt_surface.ply``);
    ``engine`` (config ``cdt.engine``): tetgen, with fTetWild where TetGen fails, or tetwild."""
    m = io.read_image(mask_path)
    result = build_cdt(m, CDTParams(poisson_depth=poisson_depth, edge_length_mm=edge_length_mm, quality=quality,
                                    engine=engine))
    nodes, tets = result.nodes, result.tets
    sv, sf = result.surface_vertices, result.surface_faces
    io.write_vtu(tets_path, nodes, tets)
    io.write_ply(surface_path, sv, sf, normals=mesh.vertex_normals(sv, sf))
    stats = dict(result.stats)
    stats["mask_volume_mm3"] = mask_voxel_volume(m)
    io.write_json(stats, stats_path)
    log.info("cdt %s", stats)


def decimate(mesh_path, out_path, stats_path, *, target_vertices):
    """Full surface -> ``target_vertices`` (config ``decimate.target_vertices``) vertices, watertight and
    manifold, with its Hausdorff error."""
    v, f = io.read_ply(mesh_path)
    t0 = time.perf_counter()
    dv, df = dec(v, f, target_vertices=target_vertices)
    seconds = time.perf_counter() - t0
    err = mesh.hausdorff((v, f), (dv, df))
    stats = mesh.mesh_summary(dv, df) | {
        "seconds": seconds, "source_vertices": len(v), "source_faces": len(f),
        "hausdorff_max_mm": err["max"], "hausdorff_mean_mm": err["mean"],
    }
    io.write_ply(out_path, dv, df, normals=mesh.vertex_normals(dv, df))
    io.write_json(stats, stats_path)
    log.info("decimated %s", stats)


#: This stage's column of the cohort table ``mesh_comparison.tsv``: (column, key of ``mc_vs_cdt.json``).
COMPARISON_FIELDS = (("mc_vs_cdt_hausdorff_mm", "hausdorff_max_mm"),)


def compare_meshes(mc_path, cdt_path, out_path):
    """Symmetric Hausdorff distance between the two standard surfaces (mm)."""
    a, b = io.read_ply(mc_path), io.read_ply(cdt_path)
    d = mesh.hausdorff(a, b)
    io.write_json({"hausdorff_max_mm": d["max"], "hausdorff_mean_mm": d["mean"],
                   "mc_to_cdt_max_mm": d["a_to_b_max"], "cdt_to_mc_max_mm": d["b_to_a_max"]}, out_path)
    log.info("mc vs cdt %s", d)


def render_standard(level, mc_path, cdt_path, decimated_path, png_path):
    """Picture of one standard model three ways (MC, CDT boundary, decimated): anterior,
    left lateral and superior views, VTK offscreen (:mod:`vertebraflow.views.render`)."""
    models = {"marching cubes": io.read_ply(mc_path), "CDT boundary": io.read_ply(cdt_path),
              "decimated": io.read_ply(decimated_path)}
    render_models(models, png_path, title=f"{level} standard model: marching cubes, CDT boundary, decimated")

