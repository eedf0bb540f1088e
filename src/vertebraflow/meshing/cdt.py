"""Constrained-Delaunay branch: contour point cloud -> surface -> tetrahedral mesh.

The paper's second modelling route; it deliberately does *not* start from the
marching-cubes mesh, so comparing the two surfaces measures the methods, not a copy.

1. :func:`contour_point_cloud` traces every axial slice of the mask (eq. 1-4 of the
   paper, any image direction) plus end-cap points where a neighbour slice is empty.
2. :func:`surface_from_point_cloud` connects the oriented cloud into a closed
   2-manifold (screened Poisson) and remeshes it into near-Delaunay triangles.
3. :func:`~vertebraflow.meshing.tetmesh.tetrahedralize` fills it with TetGen's
   constrained quality Delaunay tetrahedralization (``p`` keeps the PLC, ``q`` bounds it).

Arrays follow :mod:`vertebraflow.geometry.mesh`: vertices (N, 3) float64 patient mm (LPS),
faces (M, 3) counter-clockwise seen from outside, tets (K, 4) with
``det[v1-v0, v2-v0, v3-v0] > 0`` (VTK's VTK_TETRA convention). The defaults below were
measured on the bundled L1-L5 at 1 and 0.5 mm: see docs/tuning.md, "CDT".
"""
from __future__ import annotations

import time

import numpy as np

from vertebraflow.geometry.mesh import compact, is_closed_manifold, meshset, orient_outward, signed_volume
from vertebraflow.meshing.tetmesh import (MIN_DIHEDRAL_DEG, OPT_MAX_DIHEDRAL_DEG, QUALITY, TETWILD_EPSILON,
                                           tetrahedralize_surface)
from vertebraflow.geometry.tets import boundary_surface, tet_quality
from vertebraflow.geometry.image import grid, index_to_physical
from vertebraflow.meshing.errors import MeshingError

#: Target contour-sample spacing (mm): a one-voxel process tip survives Poisson.
POINT_SPACING_MM = 0.5
#: Screened-Poisson octree depth when the caller fixes none (~0.85 mm cells for a lumbar vertebra).
POISSON_DEPTH = 7
#: Octree span / cloud extent in MeshLab's Poisson, and the smallest depth :func:`auto_poisson_depth` gives.
POISSON_OCTREE_SCALE = 1.1
MIN_POISSON_DEPTH = 4
#: Poisson point weight on grids coarser than POINT_WEIGHT_SWITCH_MM (mm) and on finer ones.
POINT_WEIGHT_COARSE = 10.0
POINT_WEIGHT_FINE = 100.0
POINT_WEIGHT_SWITCH_MM = 0.75
#: Poisson octree: minimum samples per node, Gauss-Seidel relaxations per level, complete depth.
SAMPLES_PER_NODE = 1.0
POISSON_ITERS = 2
POISSON_FULL_DEPTH = 3
#: Isotropic-remesh target edge (mm): near-equilateral triangles let TetGen refine quickly.
EDGE_LENGTH_MM = 1.2
#: Farthest (mm) the remesh may move the surface from the Poisson surface (keeps thin processes).
MAX_SURFACE_DIST_MM = 0.25
#: Remesh iterations on a Poisson surface no finer than the automatic depth, and on a finer one.
REMESH_ITERATIONS = 3
REMESH_ITERATIONS_FINE = 10
#: Crease angle (deg) the remesh preserves: the Poisson surface has no true creases.
FEATURE_DEG = 60.0
#: This stage's columns of the cohort table ``mesh_comparison.tsv``, (column, key of ``cdt.json``):
#: those of the paper's Table 1, and the checks.
TABLE1_FIELDS = (("cdt_faces", "faces"), ("cdt_vertices", "vertices"), ("cdt_tetrahedra", "tetrahedra"),
                 ("cdt_seconds", "seconds_total"))
TABLE_FIELDS = (("cdt_volume_mm3", "volume_mm3"), ("mask_volume_mm3", "mask_volume_mm3"),
                ("cdt_min_dihedral_deg", "min_dihedral_deg"), ("cdt_p1_dihedral_deg", "p1_dihedral_deg"),
                ("cdt_inverted_tets", "inverted"))

# ------------------------------------------------------------------ 1. point cloud
def contour_point_cloud(mask_image, normal_sigma_mm=None, subdivide=None, point_spacing_mm=POINT_SPACING_MM):
    """Contour points of every axial slice plus end-cap points, with outward normals.

    Parameters
    ----------
    mask_image : SimpleITK.Image
        Binary mask (non-zero = inside), any origin/spacing/direction.
    normal_sigma_mm : float or None
        Gaussian sigma (mm, same on every axis) of the smoothed mask whose gradient
        gives the normals; None = the largest voxel spacing (removes the staircase, keeps
        walls apart; physical, so unbiased on anisotropic grids: docs/tuning.md).
    subdivide : int or None
        Samples per voxel edge: 1 keeps the contour vertices and one cap point per
        exposed pixel face; n > 1 adds n-1 points per contour segment and n x n per cap
        face. None: the smallest n with in-plane samples <= ``point_spacing_mm`` apart.
    point_spacing_mm : float
        Target sample spacing for ``subdivide=None`` (:data:`POINT_SPACING_MM`).

    Returns
    -------
    points, normals : (N, 3) float64
        Points in patient mm and unit outward normals.

    Notes
    -----
    ``skimage.measure.find_contours`` at level 0.5 on each zero-padded slice (padding
    closes contours at the image border): points half way between inside and outside
    pixel centres. Caps at slice index k +- 0.5 where a pixel is inside on slice k but not
    on k+-1: without them the top, bottom and overhangs could not close.
    """
    import SimpleITK as sitk
    from scipy import ndimage
    from skimage import measure

    arr = sitk.GetArrayFromImage(mask_image) != 0  # (slices, rows, cols)
    if not arr.any():
        raise ValueError("empty mask: no contour points")
    # Work on the mask's bounding box: everything outside it is background, so the
    # contours, caps and (zero-padded) smoothing are identical, and faster (docs/tuning.md).
    box = ndimage.find_objects(arr.astype(np.uint8))[0]
    arr = arr[box]
    offset = np.array([box[2].start, box[1].start, box[0].start], dtype=np.float64)  # (col, row, slice)
    _, spacing, direction = grid(mask_image)
    if subdivide is None:
        subdivide = int(np.ceil(spacing[:2].max() / float(point_spacing_mm) - 1e-9))
    sub = max(1, int(subdivide))
    t = np.arange(sub) / sub  # positions along each contour segment
    idx = []
    for k in np.flatnonzero(arr.any(axis=(1, 2))):
        padded = np.pad(arr[k], 1).astype(np.float32)
        for c in measure.find_contours(padded, 0.5):
            rc = c - 1.0  # undo the padding
            # Closed contours repeat their first point last; the segments
            # rc[i] -> rc[i+1] (start included, end excluded) cover each point once.
            seg = (rc[:-1, None, :] + t[None, :, None] * (rc[1:] - rc[:-1])[:, None, :]).reshape(-1, 2)
            if not np.array_equal(rc[0], rc[-1]):  # open contour: cannot happen when padded
                seg = np.concatenate([seg, rc[-1:]])
            idx.append(np.column_stack([seg[:, 1], seg[:, 0], np.full(len(seg), float(k))]))
    contour_idx = np.unique(np.concatenate(idx), axis=0)

    # End caps: faces between a slice's region and the next/previous slice's absence.
    above = np.zeros_like(arr)
    above[:-1] = arr[1:]
    below = np.zeros_like(arr)
    below[1:] = arr[:-1]
    off = (np.arange(sub) + 0.5) / sub - 0.5
    oc, orow = (g.ravel() for g in np.meshgrid(off, off))
    caps, cap_sign = [], []
    for exposed, dz in ((arr & ~above, 0.5), (arr & ~below, -0.5)):
        k, r, c = np.nonzero(exposed)
        pts = np.column_stack([(c[:, None] + oc).ravel(), (r[:, None] + orow).ravel(),
                               np.repeat(k + dz, len(oc))])
        caps.append(pts)
        cap_sign.append(np.full(len(pts), np.sign(dz)))
    index = np.concatenate([contour_idx, *caps])
    sign = np.concatenate([np.zeros(len(contour_idx)), *cap_sign])

    # Normals: gradient of the lightly smoothed mask, sampled trilinearly at the points.
    sigma_mm = spacing.max() if normal_sigma_mm is None else float(normal_sigma_mm)
    sigma = sigma_mm / spacing[::-1]  # per array axis (slice, row, col), in voxels
    pad = int(np.ceil(4 * sigma.max())) + 1
    smooth = ndimage.gaussian_filter(np.pad(arr, pad).astype(np.float32), sigma)
    coords = index[:, ::-1].T + pad  # (slice, row, col) order for the array
    grad_idx = np.column_stack([
        ndimage.map_coordinates(np.gradient(smooth, axis=ax), coords, order=1)
        for ax in (2, 1, 0)  # d/dcol, d/drow, d/dslice
    ])
    # Where walls cancel (saddles) a cap still knows its normal: along the slice axis.
    weak = np.linalg.norm(grad_idx, axis=1) < 1e-4
    grad_idx[weak & (sign != 0), 2] = -sign[weak & (sign != 0)]
    # f(x) = g(S^-1 D^T (x - o))  =>  grad_x f = D S^-1 grad_idx g; inside is 1, so negate.
    n = -(grad_idx / spacing) @ direction.T
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    keep = norm[:, 0] > 1e-4 / spacing.max()  # drop the rare contour point with no direction
    points = index_to_physical(mask_image, index[keep] + offset)
    return points, n[keep] / norm[keep]


# ------------------------------------------------------------------ 2. surface
def _largest_component(faces):
    """Faces of the largest vertex-connected component (Poisson can add small blobs)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    f = np.asarray(faces, dtype=np.int64)
    if len(f) == 0:
        raise MeshingError("surface reconstruction produced no faces")
    nv = int(f.max()) + 1
    rows = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    cols = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    g = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(nv, nv))
    ncomp, lab = connected_components(g, directed=False)
    if ncomp == 1:
        return f
    flab = lab[f[:, 0]]
    return f[flab == np.bincount(flab).argmax()]


def surface_from_point_cloud(points, normals, poisson_depth=POISSON_DEPTH, edge_length_mm=EDGE_LENGTH_MM,
                             max_surface_dist_mm=MAX_SURFACE_DIST_MM, remesh_iterations=REMESH_ITERATIONS,
                             checked_iterations=None, feature_deg=FEATURE_DEG, point_weight=POINT_WEIGHT_FINE,
                             samples_per_node=SAMPLES_PER_NODE, poisson_iters=POISSON_ITERS,
                             poisson_full_depth=POISSON_FULL_DEPTH, threads=1, timings=None):
    """Closed, manifold, outward triangle surface on an oriented point cloud.

    Screened Poisson (pymeshlab) connects the cloud; an isotropic remesh makes its
    irregular triangles near-equilateral (Delaunay-like), which lets TetGen's quality
    refinement succeed quickly. Why each default: docs/tuning.md, "CDT".

    Parameters
    ----------
    points, normals : (N, 3)
        Oriented cloud from :func:`contour_point_cloud` (mm, unit outward normals).
    poisson_depth : int
        Screened-Poisson octree depth; the finest cell is ~1.1 * bbox / 2**depth.
    edge_length_mm : float
        Target edge length of the isotropic remesh.
    max_surface_dist_mm : float
        Farthest the remesh may move the surface from the Poisson one (MeshLab's check).
    remesh_iterations : int
        Isotropic remeshing iterations.
    checked_iterations : int or None
        How many of those check ``max_surface_dist_mm`` (the rest run as a second
        remesh without the check); None = all (fewer cut thin tips).
    feature_deg : float
        Crease angle the remesh preserves (MeshLab's default 30 deg froze slivers).
    point_weight : float
        Screened-Poisson interpolation weight (higher pulls the surface onto the
        points; :func:`build_cdt` picks it by grid).
    samples_per_node, poisson_iters, poisson_full_depth
        Minimum samples per octree node, Gauss-Seidel relaxations per level, depth up
        to which the octree is complete (lower values refine thin features earlier).
    threads : int
        OpenMP threads for Poisson; one, because two spun on a shared 2-core machine.
    timings : dict or None
        If given, filled with ``seconds_poisson`` and ``seconds_remesh``.

    Returns
    -------
    vertices, faces
        Outward-oriented, watertight, edge- and vertex-manifold triangle mesh.
    """
    import pymeshlab

    t0 = time.perf_counter()
    ms = meshset(points, normals=normals)
    ms.generate_surface_reconstruction_screened_poisson(depth=int(poisson_depth), pointweight=float(point_weight),
                                                         samplespernode=float(samples_per_node), iters=int(poisson_iters),
                                                         fulldepth=int(poisson_full_depth), preclean=True,
                                                         threads=int(threads))
    m = ms.current_mesh()
    v, f = compact(m.vertex_matrix(), _largest_component(m.face_matrix()))
    t1 = time.perf_counter()
    ms = meshset(v, f)
    ms.meshing_remove_duplicate_vertices()
    ms.meshing_remove_null_faces()
    ms.meshing_repair_non_manifold_edges()
    ms.meshing_repair_non_manifold_vertices()
    checked = int(remesh_iterations) if checked_iterations is None else min(int(remesh_iterations),
                                                                            int(checked_iterations))
    for n_iter, check in ((checked, True), (int(remesh_iterations) - checked, False)):
        if n_iter > 0:
            ms.meshing_isotropic_explicit_remeshing(iterations=n_iter,
                                                     targetlen=pymeshlab.PureValue(float(edge_length_mm)),
                                                     featuredeg=float(feature_deg), checksurfdist=check,
                                                     maxsurfdist=pymeshlab.PureValue(float(max_surface_dist_mm)))
    ms.meshing_repair_non_manifold_edges()
    ms.meshing_repair_non_manifold_vertices()
    ms.meshing_remove_unreferenced_vertices()
    _repair_self_intersections(ms)
    m = ms.current_mesh()
    v, f = compact(m.vertex_matrix().astype(np.float64), _largest_component(m.face_matrix()))
    f = orient_outward(v, f)
    if not is_closed_manifold(v, f):
        raise MeshingError("surface reconstruction did not give a closed manifold; "
                           "try another poisson_depth or edge_length_mm")
    if timings is not None:
        timings.update(seconds_poisson=t1 - t0, seconds_remesh=time.perf_counter() - t1)
    return v, f


def _repair_self_intersections(ms, max_rounds=5):
    """Cut out self-intersecting faces (plus a ring around them) and close the holes.

    The remesher can fold a few triangles through each other where two bone surfaces
    nearly touch (e.g. an articular process next to its neighbour); TetGen refuses
    such a PLC, so the folds are removed and the small holes re-triangulated.
    """

    for _ in range(max_rounds):
        ms.compute_selection_by_self_intersections_per_face()
        if ms.current_mesh().face_selection_array().sum() == 0:
            return
        ms.apply_selection_dilatation()
        ms.apply_selection_dilatation()
        ms.meshing_remove_selected_faces()
        ms.meshing_remove_unreferenced_vertices()
        ms.meshing_repair_non_manifold_edges()
        ms.meshing_repair_non_manifold_vertices()
        ms.meshing_close_holes(maxholesize=1000, newfaceselected=False, selfintersection=False)
    ms.compute_selection_by_self_intersections_per_face()
    n = int(ms.current_mesh().face_selection_array().sum())
    if n:
        raise MeshingError(f"surface still has {n} self-intersecting faces after {max_rounds} repair rounds; "
                           "try another edge_length_mm or poisson_depth")


# ------------------------------------------------------------------ 6. pipeline
def auto_poisson_depth(points, cell_mm, scale=POISSON_OCTREE_SCALE):
    """Smallest screened-Poisson depth whose finest cell is no larger than ``cell_mm``.

    MeshLab's octree spans ``scale`` times the cloud's largest extent, so the finest
    cell is ``scale * extent / 2**depth``. :func:`build_cdt` passes the remesh's
    target edge length: a finer Poisson surface is remeshed away anyway.
    """
    extent = float(np.ptp(np.asarray(points, dtype=np.float64), axis=0).max())
    return int(max(MIN_POISSON_DEPTH, np.ceil(np.log2(scale * extent / float(cell_mm)) - 1e-9)))


def build_cdt(mask_image, normal_sigma_mm=None, subdivide=None, point_spacing_mm=POINT_SPACING_MM,
              poisson_depth=None, point_weight=None, samples_per_node=SAMPLES_PER_NODE, poisson_iters=POISSON_ITERS,
              poisson_full_depth=POISSON_FULL_DEPTH, edge_length_mm=EDGE_LENGTH_MM,
              max_surface_dist_mm=MAX_SURFACE_DIST_MM, remesh_iterations=None, checked_iterations=None,
              feature_deg=FEATURE_DEG, threads=1, quality=QUALITY, min_dihedral=MIN_DIHEDRAL_DEG,
              opt_max_dihedral=OPT_MAX_DIHEDRAL_DEG, max_volume=None, preserve_boundary=False, engine="tetgen",
              tetwild_edge_length_mm=None, tetwild_epsilon=TETWILD_EPSILON) -> dict:
    """Mask -> contour cloud -> surface -> constrained Delaunay tets, with timings.

    Parameters are those of :func:`contour_point_cloud`, :func:`surface_from_point_cloud`
    and :func:`~vertebraflow.meshing.tetmesh.tetrahedralize`, except (docs/tuning.md, "CDT"):

    - ``poisson_depth=None``: :func:`auto_poisson_depth` for the remesh's target edge,
      not the voxel (a finer surface is remeshed away anyway);
    - ``remesh_iterations=None``: :data:`REMESH_ITERATIONS` up to that automatic depth,
      :data:`REMESH_ITERATIONS_FINE` on a finer Poisson surface (smaller triangles);
    - ``point_weight=None``: :data:`POINT_WEIGHT_COARSE` on grids coarser than
      :data:`POINT_WEIGHT_SWITCH_MM`, else :data:`POINT_WEIGHT_FINE`: Poisson must not
      follow a 1 mm cloud's staircase into creases, but must follow a 0.5 mm cloud.

    ``engine='tetgen'`` (default) falls back to fTetWild where TetGen fails
    (``stats['engine']`` says which ran, ``stats['tetgen_error']`` why); ``'tetwild'`` uses
    fTetWild directly (``tetwild_edge_length_mm`` its target edge, None: its default).

    Returns a dict with ``points``/``normals`` (cloud), ``plc_vertices``/``plc_faces``
    (the remeshed surface given to TetGen), ``nodes``/``tets``, ``surface_vertices``/
    ``surface_faces`` (the tet mesh's boundary, ``cdt_surface.ply``) and ``stats`` (counts,
    seconds per step, dihedral angles, inverted count, volumes).
    """
    t0 = time.perf_counter()
    points, normals = contour_point_cloud(mask_image, normal_sigma_mm=normal_sigma_mm, subdivide=subdivide,
                                          point_spacing_mm=point_spacing_mm)
    t1 = time.perf_counter()
    auto_depth = auto_poisson_depth(points, edge_length_mm)
    if point_weight is None:
        point_weight = POINT_WEIGHT_COARSE if max(mask_image.GetSpacing()) > POINT_WEIGHT_SWITCH_MM else POINT_WEIGHT_FINE
    if poisson_depth is None:
        poisson_depth = auto_depth
    if remesh_iterations is None:
        remesh_iterations = REMESH_ITERATIONS if poisson_depth <= auto_depth else REMESH_ITERATIONS_FINE
    sub_t = {}
    sv, sf = surface_from_point_cloud(points, normals, poisson_depth=poisson_depth, edge_length_mm=edge_length_mm,
                                      max_surface_dist_mm=max_surface_dist_mm, point_weight=point_weight,
                                      samples_per_node=samples_per_node, poisson_iters=poisson_iters,
                                      poisson_full_depth=poisson_full_depth, remesh_iterations=remesh_iterations,
                                      checked_iterations=checked_iterations, feature_deg=feature_deg,
                                      threads=threads, timings=sub_t)
    t2 = time.perf_counter()
    nodes, tets, used, tetgen_error = tetrahedralize_surface(
        sv, sf, engine=engine, quality=quality, min_dihedral=min_dihedral, opt_max_dihedral=opt_max_dihedral,
        max_volume=max_volume, preserve_boundary=preserve_boundary, tetwild_edge_length_mm=tetwild_edge_length_mm,
        tetwild_epsilon=tetwild_epsilon, threads=threads)
    t3 = time.perf_counter()
    q = tet_quality(nodes, tets)
    bv, bf = boundary_surface(nodes, tets)
    t4 = time.perf_counter()
    stats = {
        "engine": used,
        "engine_requested": engine,
        "tetgen_error": tetgen_error,
        "points": int(len(points)),
        "poisson_depth": int(poisson_depth),
        "remesh_iterations": int(remesh_iterations),
        "point_weight": float(point_weight),
        "plc_faces": int(len(sf)),
        "plc_vertices": int(len(sv)),
        "faces": int(len(bf)),
        "vertices": int(len(bv)),
        "nodes": int(len(nodes)),
        "tetrahedra": q["tetrahedra"],
        "inverted": q["inverted"],
        "min_dihedral_deg": q["min_dihedral_deg"],
        "p1_dihedral_deg": q["p1_dihedral_deg"],
        "p1_tet_min_dihedral_deg": q["p1_tet_min_dihedral_deg"],
        "max_dihedral_deg": q["max_dihedral_deg"],
        "median_dihedral_deg": q["median_dihedral_deg"],
        "volume_mm3": q["volume_mm3"],
        "surface_volume_mm3": signed_volume(bv, bf),
        "seconds_point_cloud": t1 - t0,
        "seconds_surface": t2 - t1,
        **sub_t,
        "seconds_tetrahedralize": t3 - t2,
        "seconds_quality": t4 - t3,
        "seconds_total": t4 - t0,
    }
    return {"points": points, "normals": normals, "plc_vertices": sv, "plc_faces": sf,
            "nodes": nodes, "tets": tets, "surface_vertices": bv, "surface_faces": bf, "stats": stats}
