"""Intervertebral discs: the closed volume between two stacked vertebrae's end plates.

For each pair of adjacent levels (``L1``/``L2`` ...) the disc is the gap between the
upper vertebra's inferior end plate and the lower one's superior end plate, filled
with quality tetrahedra. All in patient mm, LPS, as every mesh of the workflow.

How (:func:`build_disc`; the geometry in :mod:`vertebraflow.spine.disc_shape`):

1. **Frame.** The end plate planes of both vertebrae
   (:func:`~vertebraflow.personalisation.indices.endplate_planes`): the disc axis ``a``
   is the mean of the two plate normals, the mid-plane passes through the midpoint of
   the two plate centres; ``e1`` is the vertebrae's mean lateral axis in that plane.
2. **Heights.** Along a *column* (a line along ``a`` through a point of the mid-plane)
   the bone is cast from the mid-plane up and down (VTK ``vtkModifiedBSPTree``) against
   *every* closed surface of both vertebrae: the marching-cubes surface and the tet
   mesh's boundary, which differ by up to ~0.9 mm, so the disc keeps out of both. A
   column is usable when its mid-plane point is outside every surface and the first
   surface above is the upper vertebra's, the first below the lower one's.
3. **Outline.** On a 0.5 mm grid of columns, the region where both hits face the disc
   (within 60 deg of the axis: an end plate, not the body's wall), are not much
   farther from the mid-plane than at the centre (a pedicle's underside is) and do not
   jump from one column to the next (from the rim to another bone surface); the
   connected part around the centre, opened, holes filled, eroded by ``inset_mm`` off
   the rim, traced smoothly and resampled to the edge length.
4. **Surface.** The outline's inside is triangulated (Shewchuk's Triangle, ``q30``, no
   point added on the outline) and lifted twice, ``gap_mm`` below the upper bone and
   ``gap_mm`` above the lower bone, each vertex at the nearest bone over a disc as wide
   as its longest edge: every point of its triangles lies in that disc, so the plates
   keep clear of the bone between the vertices too, not only at them. The wall joins
   the two outlines with vertical facets. This shape -- two height fields over one
   triangulation and a vertical wall between their common boundary -- is a closed
   2-manifold by construction wherever the top is above the bottom, so nothing can fail
   to close, self-intersect or need repair; it was chosen over the convex hull of the
   two facing patches minus the bones (a boolean of ~40k-face bone surfaces, which can
   leave slivers and non-manifold edges where they nearly touch, and a hull that
   bridges the end plates' concavities) and over a ruled surface between the two
   plates' outlines (which needs two matching outlines of irregular vertex patches).
5. **Tets.** TetGen as for the vertebrae (:func:`vertebraflow.meshing.tetmesh.tetrahedralize`,
   ``pq1.5/15o/150``), positively oriented. Every node is then checked against every
   closed surface of both vertebrae (VTK's ray-parity ``vtkSelectEnclosedPoints``);
   a node inside the bone refuses the disc (:class:`DiscError`).

A pair whose disc cannot be built -- not adjacent levels, end plates overlapping or
closer than the two gaps, too small a region between them -- is a :class:`DiscError`,
which :func:`build_discs` turns into a warning and a table row, not a crash.
"""
from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from vertebraflow import io
from vertebraflow.anatomy import LEVELS, canonical_level, level_order, sorted_levels
from vertebraflow.fe.export import FEPart
from vertebraflow.geometry.mesh import enclosed, is_closed_manifold, signed_volume, surface_area
from vertebraflow.geometry.tets import tet_quality
from vertebraflow.meshing.errors import MeshingError
from vertebraflow.meshing.tetmesh import tetrahedralize
from vertebraflow.personalisation.indices import endplate_planes, vertebra_axes
from vertebraflow.spine.disc_shape import (MIN_THICKNESS_MM, BoneSurface, ColumnGrid, DiscError, cast_columns, disc_surface, outline,
                         polygon_area)

log = logging.getLogger("vertebraflow")

__all__ = ["DiscError", "build_disc", "build_discs", "disc_fe_parts", "disc_files", "pair_name"]

#: A disc smaller than this (mm^2 of outline area) is refused.
MIN_AREA_MM2 = 50.0



def pair_name(upper, lower):
    """``'L1', 'L2'`` -> ``'L1_L2'`` (the disc's file stem and FE part name ``disc_L1_L2``)."""
    return f"{upper}_{lower}"


# ------------------------------------------------------------------ one disc
def disc_frame(upper_points, upper_surface, lower_points, lower_surface):
    """``(origin, R, plates)``: mid-plane origin, ``R`` columns ``e1, e2, a`` (a = disc axis,
    towards the upper vertebra), and both end plates (``endplate_planes`` entries)."""
    up = endplate_planes(upper_points, upper_surface)["inferior"]
    lo = endplate_planes(lower_points, lower_surface)["superior"]
    a = up["normal"] + lo["normal"]
    if np.linalg.norm(a) < 1e-6:
        raise DiscError("the end plates face away from each other")
    a /= np.linalg.norm(a)
    lateral = vertebra_axes(upper_points)[1][:, 0] + vertebra_axes(lower_points)[1][:, 0]
    e1 = lateral - (lateral @ a) * a
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    origin = 0.5 * (up["centre"] + lo["centre"])
    return origin, np.column_stack([e1, e2, a]), {"upper": up, "lower": lo}


def build_disc(upper, lower, *, gap_mm, edge_length_mm, inset_mm, quality=1.5):
    """The disc between two vertebrae -> dict ``nodes``, ``tets``, ``surface`` (vertices,
    faces) and ``stats``.

    ``upper`` / ``lower``: dicts with ``level``, ``points`` (the vertebra's control
    points) and ``surfaces``: its closed outward surfaces (the first, the
    marching-cubes one, gives the end plate planes; every one is kept out of). The disc
    keeps ``gap_mm`` from each end plate and ``inset_mm`` (plus the outline's rounding)
    inside the rim (config ``spine.disc``). Raises :class:`DiscError` when there is no room for it.
    """
    name = pair_name(upper["level"], lower["level"])
    try:
        origin, R, endplates = disc_frame(upper["points"], upper["surfaces"][0], lower["points"], lower["surfaces"][0])
    except ValueError as exc:
        raise DiscError(f"disc {name}: no end plate planes: {exc}") from None
    ups = [BoneSurface(v, f, f"{upper['level']} surface {i}") for i, (v, f) in enumerate(upper["surfaces"])]
    los = [BoneSurface(v, f, f"{lower['level']} surface {i}") for i, (v, f) in enumerate(lower["surfaces"])]
    grid = _column_grid(name, origin, R, endplates, ups, los, gap_mm, edge_length_mm)
    polygon, xyz, faces, n_plate = _disc_shape(name, grid, gap_mm, inset_mm, edge_length_mm)
    sv = grid.world(xyz[:, :2], xyz[:, 2])
    nodes, tets, inside = _disc_tets(name, sv, faces, quality, ups + los)
    top_c, bottom_c, _, _ = cast_columns(grid.world(np.zeros((1, 2))), R[:, 2], ups, los)
    stats = {"disc": name, "upper": upper["level"], "lower": lower["level"],
             **_disc_stats(nodes, tets, sv, faces, polygon, xyz, n_plate, top_c, bottom_c, endplates, gap_mm),
             "gap_mm": float(gap_mm), "inset_mm": float(inset_mm), "nodes_inside_bone": int(sum(inside.values()))}
    return {"nodes": nodes, "tets": tets, "surface": (sv, faces), "plate_vertices": n_plate,
            "frame": (origin, R), "stats": stats}


def _column_grid(name, origin, R, endplates, ups, los, gap_mm, edge_length_mm):
    """The grid of columns between the plates; refuses plates too close for two gaps and a disc."""
    centre_gap = float((endplates["upper"]["centre"] - endplates["lower"]["centre"]) @ R[:, 2])
    if centre_gap < 2 * gap_mm + MIN_THICKNESS_MM:
        raise DiscError(f"disc {name}: the end plate centres are {centre_gap:.2f} mm apart along the disc axis "
                        f"(overlapping or too close; at least {2 * gap_mm + MIN_THICKNESS_MM:g} mm needed)")
    try:
        return ColumnGrid(origin, R, ups, los, gap_mm, edge_length_mm)
    except DiscError as exc:
        raise DiscError(f"disc {name}: {exc}") from None


def _disc_shape(name, grid, gap_mm, inset_mm, edge_length_mm):
    """``(polygon, xyz, faces, n_plate)``: the outline and the closed disc surface in the
    grid's frame, the outline shrunk by 1 then 2 mm more when a vertex falls off the plates.
    The bone heights of a column are cast once (cached): the retries ask the same ones."""
    cache = {}

    def heights(xy, radii):
        key = xy.tobytes()
        if key not in cache:
            cache[key] = grid.heights(xy, radii)
        return cache[key]

    error = None
    for extra in (0.0, 1.0, 2.0):
        try:
            polygon = outline(grid.region, grid.xs, grid.ys, grid.centre, inset_mm + extra, edge_length_mm)
            if abs(polygon_area(polygon)) < MIN_AREA_MM2:
                raise DiscError(f"{abs(polygon_area(polygon)):.0f} mm^2 between the end plates "
                                f"(at least {MIN_AREA_MM2:g} needed)")
            xyz, faces, n_plate = disc_surface(polygon, lambda p, r: heights(p, r)[0] - gap_mm,
                                               lambda p, r: heights(p, r)[1] + gap_mm, edge_length_mm)
            return polygon, xyz, faces, n_plate
        except DiscError as exc:
            error = exc
    raise DiscError(f"disc {name}: {error}") from None


def _disc_tets(name, sv, faces, quality, bones):
    """TetGen's tets of the disc surface -> ``(nodes, tets, inside)``; refuses a surface that is
    not closed and outward, and nodes inside any bone surface (``inside``: count per surface)."""
    if not is_closed_manifold(sv, faces) or signed_volume(sv, faces) <= 0:
        raise DiscError(f"disc {name}: its surface is not a closed outward manifold")
    try:
        nodes, tets = tetrahedralize(sv, faces, quality=quality)
    except MeshingError as exc:
        raise DiscError(f"disc {name}: {exc}") from None
    inside = {s.name: int(enclosed(nodes, s.vertices, s.faces).sum()) for s in bones}
    if any(inside.values()):
        raise DiscError(f"disc {name}: nodes inside the bone {inside}; try a larger spine.disc.gap_mm")
    return nodes, tets, inside


def _disc_stats(nodes, tets, sv, faces, polygon, xyz, n_plate, top_c, bottom_c, endplates, gap_mm):
    """The disc's counts, quality, volumes, areas, heights and plate angle (``discs.tsv``)."""
    q = tet_quality(nodes, tets)
    area = abs(polygon_area(polygon))
    thick = xyz[:n_plate, 2] - xyz[n_plate:2 * n_plate, 2]
    return {
        "nodes": int(len(nodes)), "tetrahedra": q["tetrahedra"], "inverted": q["inverted"],
        "min_dihedral_deg": q["min_dihedral_deg"], "p1_tet_min_dihedral_deg": q["p1_tet_min_dihedral_deg"],
        "volume_mm3": q["volume_mm3"], "surface_volume_mm3": signed_volume(sv, faces),
        "surface_area_mm2": surface_area(sv, faces), "faces": int(len(faces)),
        "outline_area_mm2": area,
        "centre_height_mm": float(top_c[0] - bottom_c[0]),
        "mean_height_mm": float(q["volume_mm3"] / area + 2 * gap_mm),
        "min_height_mm": float(thick.min() + 2 * gap_mm), "max_height_mm": float(thick.max() + 2 * gap_mm),
        "plate_angle_deg": float(np.degrees(np.arccos(np.clip(endplates["upper"]["normal"] @ endplates["lower"]["normal"],
                                                              -1, 1)))),
    }


# ------------------------------------------------------------------ a spine's discs
COLUMNS = ["disc", "upper", "lower", "status", "reason", "nodes", "tetrahedra", "inverted", "min_dihedral_deg",
           "p1_tet_min_dihedral_deg", "volume_mm3", "outline_area_mm2", "centre_height_mm", "mean_height_mm",
           "min_height_mm", "max_height_mm", "plate_angle_deg", "nodes_inside_bone", "gap_mm", "inset_mm",
           "seconds"]


def adjacent_pairs(levels):
    """``[(upper, lower, reason)]`` of consecutive levels (anatomical order); ``reason`` is
    None for adjacent levels, else why they get no disc (a level missing between them)."""
    order = sorted_levels(levels)
    out = []
    for upper, lower in zip(order, order[1:]):
        a, b = level_order(upper), level_order(lower)
        if b - a == 1:
            out.append((upper, lower, None))
        else:
            missing = ", ".join(LEVELS[a + 1:b])
            out.append((upper, lower, f"{missing} missing between {canonical_level(upper)} and "
                                      f"{canonical_level(lower)}: not adjacent"))
    return out


def build_discs(vertebrae, *, gap_mm, edge_length_mm, inset_mm):
    """Discs between each two adjacent levels of ``vertebrae`` (``{level: {"points",
    "surfaces"}}``) -> ``(discs, rows)``: ``{(upper, lower): build_disc result}`` and one
    table row (:data:`COLUMNS`) per consecutive pair, built or not (``status``,
    ``reason``). A pair that gets no disc is logged as a warning, never raised."""
    discs, rows = {}, []
    for upper, lower, reason in adjacent_pairs(vertebrae):
        row = {"disc": pair_name(upper, lower), "upper": upper, "lower": lower}
        t0 = time.perf_counter()
        if reason is None:
            try:
                result = build_disc({"level": upper, **vertebrae[upper]}, {"level": lower, **vertebrae[lower]},
                                    gap_mm=gap_mm, edge_length_mm=edge_length_mm, inset_mm=inset_mm)
                discs[(upper, lower)] = result
                row |= result["stats"] | {"status": "ok", "reason": ""}
            except DiscError as exc:
                reason = str(exc)
        if reason is not None:
            log.warning("no disc between %s and %s: %s", upper, lower, reason)
            row |= {"status": "skipped", "reason": reason}
        row["seconds"] = time.perf_counter() - t0
        rows.append(row)
    return discs, rows


def disc_files(folder):
    """``[(upper, lower, path)]`` of the ``{upper}_{lower}.vtu`` in a discs folder, cranial first."""
    out = []
    for path in Path(folder).glob("*.vtu"):
        parts = path.stem.split("_")
        if len(parts) != 2:
            raise DiscError(f"{path}: expected a disc file named {{upper}}_{{lower}}.vtu")
        out.append((parts[0], parts[1], path))
    return sorted(out, key=lambda item: level_order(item[0]))


def disc_fe_parts(folder, material):
    """One :class:`~vertebraflow.fe.export.FEPart` per disc of a discs folder, named
    ``disc_{upper}_{lower}``, with the fixed ``material`` (config ``spine.disc.material``: name,
    modulus_mpa, poisson_ratio, density_g_cm3; the schema says why its default)."""
    mat = dict(material)
    return [FEPart(f"disc_{pair_name(u, lo)}", *io.read_vtu(path), material=mat) for u, lo, path in disc_files(folder)]
