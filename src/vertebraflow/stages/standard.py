"""The standard-model stages: DICOM -> HU volume -> region -> masks -> surfaces and tets -> tables.

Each reads its inputs, calls the algorithm modules and writes its outputs atomically.
"""
from __future__ import annotations

import logging
import time

from vertebraflow import io
from vertebraflow.geometry import mesh
from vertebraflow.meshing.marching_cubes import mask_voxel_volume

log = logging.getLogger("vertebraflow")


def ingest(folder, volume_path, geometry_path, series_uid=None, resample_uneven_slices=False, threads=1,
           correct_gantry_tilt=False, max_slice_mb=None, max_series_mb=None, memory_mb=None,
           keep_series_description=False):
    """DICOM series -> ``volume.nii.gz`` (HU) + ``geometry.json`` (no patient identifiers).

    ``resample_uneven_slices`` / ``correct_gantry_tilt`` (config ``ingest.*``) repair a stack
    with uneven gaps / a gantry tilt instead of refusing it (see ``vertebraflow.io.dicom``);
    ``threads`` processes decode compressed slices. ``max_series_mb`` bounds the HU volume,
    by default what ``memory_mb`` (the job's declared memory) holds.
    """
    from vertebraflow.io import dicom_checks
    from vertebraflow.io.dicom import read_series

    if max_series_mb is None:
        max_series_mb = dicom_checks.series_limit_mb(memory_mb) if memory_mb else dicom_checks.DEFAULT_MAX_SERIES_MB
    t0 = time.perf_counter()
    image, geometry = read_series(folder, series_uid=series_uid, resample_uneven=bool(resample_uneven_slices),
                                  workers=int(threads), correct_tilt=bool(correct_gantry_tilt),
                                  max_slice_mb=float(max_slice_mb or dicom_checks.DEFAULT_MAX_SLICE_MB),
                                  max_series_mb=float(max_series_mb),
                                  keep_description=bool(keep_series_description))
    geometry["seconds"] = time.perf_counter() - t0
    try:
        with io.all_or_none(volume_path, geometry_path):
            io.write_image(image, volume_path)
            io.write_json(geometry, geometry_path)
    except OSError as exc:
        raise OSError(exc.errno, f"ingest: {exc.strerror}") from exc
    log.info("ingested %d slices %s from %s", geometry["slice_count"], geometry["size"], folder)


def make_roi(volume_path, roi_path, label_map=None, label=None, crop_mm=None, margin_mm=10.0):
    """Crop the HU volume to one vertebra's region: label box + margin, the sheet's box, or the whole scan."""
    from vertebraflow.segmentation import region

    image = io.read_image(volume_path)
    if label_map is not None:
        roi = region.crop_to_label(image, io.read_image(label_map), int(label), margin_mm)
    elif crop_mm is not None:
        roi = region.crop_to_box(image, crop_mm)
    else:
        roi = image
    io.write_image(roi, roi_path)
    log.info("roi %s voxels at %s mm", roi.GetSize(), roi.GetSpacing())


def segment(roi_path, binary_path, multilevel_path, mask_path, table_path, summary_path, level, label_map=None,
            label=None, crop_mm=None, seed_mm=None, resample_mm=1.0, levels=5, bone_classes=3,
            label_dilation_mm=3.0, strict=False, volume_path=None, prior=None, threads=1):
    """ROI -> binary and multilevel Otsu masks, the isolated vertebra, per-slice areas, summary with quality flags.

    ``strict`` (config ``segmentation.strict``) refuses a vertebra with quality flags
    instead of warning; either way the flags are in the summary and the job log.
    ``prior`` (config ``segmentation.prior``, crop-box and whole-scan rows) names the
    reference whose vertebra is registered onto the region; ``volume_path`` (the row's HU
    volume) tells whether the row is the reference scan itself (:func:`_shape_prior`).
    """
    import SimpleITK as sitk

    from vertebraflow.segmentation import SegmentationError, segment_vertebra, segmentation_table, table_totals

    sitk.ProcessObject.SetGlobalDefaultNumberOfThreads(max(1, int(threads)))
    shape, prior_info = _shape_prior(level, volume_path, prior) if prior else (None, None)
    result = segment_vertebra(
        io.read_image(roi_path), label_map=io.read_image(label_map) if label_map is not None else None,
        label=label, box_mm=crop_mm, seed_mm=seed_mm, spacing_mm=resample_mm, levels=levels,
        bone_classes=bone_classes, label_dilation_mm=label_dilation_mm, prior=shape)
    summary = {"level": level, **result.summary}
    if prior_info is not None:
        summary["prior"] = {"used": shape is not None, **prior_info, **summary.get("prior", {})}
    for flag in result.flags:
        log.warning("quality: %s %s", level, flag)
    if strict and result.flags:
        raise SegmentationError(f"{level}: segmentation.strict is true and the vertebra is flagged: "
                                + "; ".join(result.flags))
    table = segmentation_table(result.binary, result.multilevel, result.mask)
    summary |= table_totals(table)
    io.write_image(result.binary, binary_path)
    io.write_image(result.multilevel, multilevel_path)
    io.write_image(result.mask, mask_path)
    io.write_tsv(table, table_path)
    io.write_json(summary, summary_path)
    log.info("segmentation %s", {k: v for k, v in summary.items() if not isinstance(v, (list, dict))})


def _shape_prior(level, volume_path, prior):
    """(ShapePrior or None, what was chosen and why) for a crop-box or whole-scan row.

    ``prior["use"]`` ``always`` refuses a row without a reference level (a name that is no
    anatomical level, or none near it); ``auto`` then segments from the HU alone and says why.
    """
    from vertebraflow.segmentation import SegmentationError
    from vertebraflow.segmentation.reference import shape_prior_for

    t0 = time.perf_counter()
    shape, info = shape_prior_for(level, io.read_image(volume_path), prior["ct"], prior["label_map"],
                                  prior["labels"], max_apart=prior["max_levels_apart"])
    if shape is None and prior["use"] == "always":
        raise SegmentationError(f"{level}: segmentation.prior.use is 'always' but {info['reason']}")
    info["reference_seconds"] = time.perf_counter() - t0
    if shape is None:
        log.warning("shape prior: %s segmented from its HU alone: %s", level, info["reason"])
    else:
        log.info("shape prior: %s from reference level %s (label %d) of %s", level, info["reference_level"],
                 info["reference_label"], info["reference_ct"])
    return shape, info


def marching_cubes(mask_path, mesh_path, stats_path, smoothing_iterations=20, passband=0.02, threads=1,
                   level=None, strict=False):
    """Isolated mask -> ``mc.ply`` with outward normals + stats (faces, vertices, seconds, topology, quality flags)."""
    from vertebraflow.segmentation import SegmentationError
    from vertebraflow.segmentation.quality import surface_flags
    from vertebraflow.meshing.marching_cubes import marching_cubes as mc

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


def cdt(mask_path, tets_path, surface_path, stats_path, poisson_depth=7, edge_length_mm=1.2, quality=1.5,
        engine="tetgen"):
    """Isolated mask -> contour point cloud -> surface -> TetGen CDT (``cdt.vtu``, ``cdt_surface.ply``);
    ``engine`` (config ``cdt.engine``): tetgen, with fTetWild where TetGen fails, or tetwild."""
    from vertebraflow.meshing.cdt import CDTParams, build_cdt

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


def decimate(mesh_path, out_path, stats_path, target_vertices=500):
    """Full surface -> a few hundred vertices, watertight and manifold, with its Hausdorff error."""
    from vertebraflow.meshing.decimate import decimate as dec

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


# ------------------------------------------------------------------ personalisation


def control_points(mask_path, mesh_path, csv_path, mrk_path, override=None, level=None):
    """The initial control points on the standard model (the six and the extended set): detected, or the user's file."""
    from vertebraflow.io.control_points import read_points, write_csv
    from vertebraflow.io.markups import write_markups_json
    from vertebraflow.personalisation.control_points import detect_control_points

    if override is not None:
        points = read_points(override)
        source = f"user file {override}"
    else:
        points = detect_control_points(io.read_image(mask_path), surface=io.read_ply(mesh_path))
        source = "detected automatically (vertebraflow.personalisation.control_points)"
    write_csv(csv_path, points)
    write_markups_json(mrk_path, points, description=f"vertebraflow {level} initial control points, {source}")
    log.info("landmarks of %s %s", level, source)


def render_standard(level, mc_path, cdt_path, decimated_path, png_path):
    """Picture of one standard model three ways (MC, CDT boundary, decimated): anterior,
    left lateral and superior views, VTK offscreen (:mod:`vertebraflow.views.render`)."""
    from vertebraflow.views.render import render_models

    models = {"marching cubes": io.read_ply(mc_path), "CDT boundary": io.read_ply(cdt_path),
              "decimated": io.read_ply(decimated_path)}
    render_models(models, png_path, title=f"{level} standard model: marching cubes, CDT boundary, decimated")


# ------------------------------------------------------------------ FE export, viewers
