"""Constrained-Delaunay branch: contour point cloud -> surface -> tetrahedral mesh.

This follows the paper's second modelling route and deliberately does *not* start
from the marching-cubes mesh (another module builds that), so comparing the two
surfaces measures the difference between the methods rather than a copy of one.

1. :func:`contour_point_cloud` traces every axial slice of the binary mask
   (eq. 1-4 of the paper, generalised to any image direction) and adds the end-cap
   points where a slice's region is not covered by its neighbour slice.
2. :func:`surface_from_point_cloud` connects the oriented cloud into a closed
   2-manifold (screened Poisson) and remeshes it isotropically into well-shaped,
   near-Delaunay triangles.
3. :func:`~vertebraflow.meshing.tetmesh.tetrahedralize` fills the surface with TetGen's constrained, quality
   Delaunay tetrahedralization (``p`` keeps the surface as a PLC, ``q`` bounds the
   radius-edge ratio).

Arrays follow :mod:`vertebraflow.geometry.mesh`: vertices (N, 3) float64 patient mm (LPS),
faces (M, 3) counter-clockwise seen from outside, tets (K, 4) with
``det[v1-v0, v2-v0, v3-v0] > 0`` (VTK's VTK_TETRA convention).
"""
from __future__ import annotations

import time

import numpy as np

from vertebraflow.geometry.mesh import compact, is_closed_manifold, meshset, orient_outward, signed_volume
from vertebraflow.meshing.tetmesh import tetrahedralize_surface
from vertebraflow.geometry.tets import boundary_surface, tet_quality
from vertebraflow.geometry.image import grid, index_to_physical
from vertebraflow.meshing.errors import MeshingError

#: This stage's columns of the cohort table ``mesh_comparison.tsv``: (column, key of ``cdt.json``).
TABLE_FIELDS = (("cdt_faces", "faces"), ("cdt_vertices", "vertices"), ("cdt_tetrahedra", "tetrahedra"),
                ("cdt_seconds", "seconds_total"), ("cdt_volume_mm3", "volume_mm3"),
                ("cdt_min_dihedral_deg", "min_dihedral_deg"), ("cdt_p1_dihedral_deg", "p1_dihedral_deg"),
                ("cdt_inverted_tets", "inverted"))

# ------------------------------------------------------------------ 1. point cloud
def contour_point_cloud(mask_image, normal_sigma_mm=None, subdivide=None, point_spacing_mm=0.5):
    """Contour points of every axial slice plus end-cap points, with outward normals.

    Parameters
    ----------
    mask_image : SimpleITK.Image
        Binary mask (non-zero = inside), any origin/spacing/direction.
    normal_sigma_mm : float or None
        Gaussian sigma (mm, same on every axis) of the smoothed mask whose gradient
        gives the normals; None = the largest voxel spacing. One voxel removes the
        staircase without merging nearby walls; a physical rather than per-voxel
        sigma keeps normals unbiased on anisotropic grids (on a 1.0 x 0.5 mm
        cylinder: 95th-percentile normal error 7 deg vs 18 deg with 1 voxel per axis).
    subdivide : int or None
        Samples per voxel edge: 1 keeps the traced contour vertices and one cap
        point per exposed pixel face; n > 1 adds n-1 points on every contour
        segment and an n x n grid on every cap face. None: the smallest n giving
        in-plane samples no further apart than ``point_spacing_mm``.
    point_spacing_mm : float
        Target sample spacing for ``subdivide=None``. 0.5 mm: on L3 a 1 mm mask's
        raw cloud (one point per pixel edge) was too sparse for Poisson to keep a
        one-voxel process tip (3.1 mm Hausdorff); doubling the samples gave 0.34 mm.

    Returns
    -------
    points, normals : (N, 3) float64
        Points in patient mm and unit outward normals.

    Notes
    -----
    Contours are traced with ``skimage.measure.find_contours`` at level 0.5 on each
    zero-padded slice (padding closes contours touching the image border), so the
    in-plane points lie half way between an inside and an outside pixel centre. The
    caps lie at the same half-way level between slices: wherever a pixel is inside
    on slice k but outside on slice k+1 (or k-1, or beyond the image) a point at
    slice index k +- 0.5 is added. Without these, the top and bottom of the bone and
    every overhang would have no samples and the surface could not close there.
    """
    import SimpleITK as sitk
    from scipy import ndimage
    from skimage import measure

    arr = sitk.GetArrayFromImage(mask_image) != 0  # (slices, rows, cols)
    if not arr.any():
        raise ValueError("empty mask: no contour points")
    # Work on the mask's bounding box: everything outside it is background, so the
    # contours, caps and (zero-padded) smoothing are identical, and dropping the
    # segmentation ROI's margin saved ~0.07 s of 0.42 s on the 0.5 mm L3 mask.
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


def surface_from_point_cloud(points, normals, poisson_depth=7, edge_length_mm=1.2, max_surface_dist_mm=0.25,
                             remesh_iterations=3, checked_iterations=None, feature_deg=60.0, point_weight=100.0,
                             samples_per_node=1.0, poisson_iters=2, poisson_full_depth=3, threads=1, timings=None):
    """Closed, manifold, outward triangle surface on an oriented point cloud.

    Parameters
    ----------
    points, normals : (N, 3)
        Oriented cloud from :func:`contour_point_cloud` (mm, unit outward normals).
    poisson_depth : int
        Screened-Poisson octree depth; the finest cell is ~1.1 * bbox / 2**depth, i.e.
        ~0.85 mm for a 100 mm lumbar vertebra at 7. On the six real 1 mm masks
        (L1-L5, T12; benchmarks/bench_cdt.py) depth 7 keeps the CDT boundary within
        ~0.4-0.9 mm (symmetric Hausdorff) of the marching-cubes surface, like depth 9
        (0.58-0.90 mm), while Poisson takes ~1-2 s instead of ~7-8 s. Depth 8 is not
        worth it on finer grids either: on the 0.5 mm L3 mask it took 5 s (depth 7:
        1.1-1.5 s) and output 227k triangles instead of 56k, so the remesh took 6-8 s
        instead of ~1 s, for a surface that is remeshed to 1 mm edges anyway.
    edge_length_mm : float
        Target edge length of the isotropic remesh. The remesh turns the Poisson output's
        irregular triangles into near-equilateral ones (a Delaunay-like surface),
        which is what lets TetGen's quality refinement succeed quickly. 1.2 mm gives
        22-26k faces and 75-93k tets on L1-L5 (1 mm: 31-40k faces, 112-147k tets,
        TetGen ~0.7 s slower) for the same worst boundary error (Hausdorff to the
        marching-cubes surface, set by the Poisson depth) and ~0.01 mm more mean
        error; 0.75 mm doubles the faces and tets of 1 mm for 0.05 mm less error.
    max_surface_dist_mm : float
        The remesh may not move the surface further than this from the Poisson
        surface (MeshLab's check; without it thin processes shrink by ~1 mm).
    remesh_iterations : int
        Isotropic remeshing iterations. 3 (was 10) on the depth-7 Poisson surface: the
        same boundary error and TetGen tet quality at about a third of the remesh
        time; 1-2 leave worse triangles, which TetGen then spends longer refining
        (on 0.5 mm L3: 150k tets instead of 133k).
    checked_iterations : int or None
        How many of those iterations check ``max_surface_dist_mm`` (the rest run as a
        second remesh without the check); None = all. The check is ~60% of the remesh
        time, but checking only the first iteration (~0.2-0.3 s faster) let the 1.2 mm
        remesh cut thin tips on the 0.5 mm masks (Hausdorff to the marching-cubes
        surface 1.15-1.20 mm on L2/L4 instead of 0.62-0.69; 2 of 3: up to 1.20 mm);
        with no check at all the 1 mm remesh left the 0.5 mm L3 boundary 1.35 mm off.
    feature_deg : float
        Crease angle the remesh preserves. The Poisson surface has no true creases;
        MeshLab's default 30 deg froze a few slivers (min angle 0.5 deg), 60 deg
        gives a minimum triangle angle of ~26 deg.
    point_weight : float
        Screened-Poisson interpolation weight (higher pulls the surface onto the
        points). MeshLab's default 4 and ``samples_per_node`` 1.5 round off thin
        process tips; 10 and 1.0 halved the worst cloud-to-surface distance on L3.
        At depth 7 on 0.5 mm masks 10 still lost thin processes (boundary 4.3 mm
        from the marching-cubes surface on L2, 2.2 mm on the tests' L3 mask);
        100 gave 0.5-0.9 mm there (see :func:`build_cdt` for the grid-dependent
        default).
    samples_per_node : float
        Minimum samples per octree node (lower lets the octree refine on sparse
        thin features).
    poisson_iters : int
        Gauss-Seidel relaxations per octree level of the Poisson solver. 4 instead of
        MeshLab's 8 saved ~0.3-0.5 s at depth 7 on the six 1 mm masks with the same
        boundary error (within 0.04 mm; worst level L2 0.88 mm vs 0.84 mm); 2 (with
        ``poisson_full_depth`` 3) another ~0.2-0.3 s at the same error.
    poisson_full_depth : int
        Depth up to which the octree is complete (MeshLab's default 5 = 32**3 nodes
        mostly far from the surface); 3 lets the adaptive octree start earlier.
    threads : int
        OpenMP threads for Poisson. One is the default because two threads on a
        shared 2-core machine spun for 4-40 s instead of a steady ~6 s (depth 9), and
        at depth 7 used 14-23 s of CPU instead of 2 s.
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
def auto_poisson_depth(points, cell_mm, scale=1.1):
    """Smallest screened-Poisson depth whose finest cell is no larger than ``cell_mm``.

    MeshLab's octree spans ``scale`` times the cloud's largest extent, so the finest
    cell is ``scale * extent / 2**depth``. :func:`build_cdt` passes the remesh's
    target edge length: a finer Poisson surface is remeshed away anyway. For 1 mm
    this gives 7 for every level measured (L1-L5, T12: extents 84-101 mm, cells
    0.72-0.87 mm).
    """
    extent = float(np.ptp(np.asarray(points, dtype=np.float64), axis=0).max())
    return int(max(4, np.ceil(np.log2(scale * extent / float(cell_mm)) - 1e-9)))


def build_cdt(mask_image, normal_sigma_mm=None, subdivide=None, point_spacing_mm=0.5, poisson_depth=None,
              point_weight=None, samples_per_node=1.0, poisson_iters=2, poisson_full_depth=3, edge_length_mm=1.2,
              max_surface_dist_mm=0.25, remesh_iterations=None, checked_iterations=None, feature_deg=60.0, threads=1,
              quality=1.5, min_dihedral=15.0, opt_max_dihedral=150.0, max_volume=None,
              preserve_boundary=False, engine="tetgen", tetwild_edge_length_mm=None, tetwild_epsilon=1e-3) -> dict:
    """Mask -> contour cloud -> surface -> constrained Delaunay tets, with timings.

    Parameters are those of :func:`contour_point_cloud`,
    :func:`surface_from_point_cloud` and :func:`~vertebraflow.meshing.tetmesh.tetrahedralize`, except that
    ``poisson_depth=None`` picks :func:`auto_poisson_depth` for the remesh's target
    edge ``edge_length_mm``, not the voxel (7 for a lumbar vertebra at 1 mm edges, on
    a 1 mm or a 0.5 mm grid: the voxel-based depth 8 at 0.5 mm made the CDT take
    ~14 s instead of ~4-5 s for the same tet count and quality), and
    ``remesh_iterations=None`` is 3 when the depth is at most that automatic depth and
    10 (the previous default) for a finer Poisson surface: its many more, smaller
    triangles need the longer remesh -- depth 9 with 3 iterations left T12's boundary
    1.52 mm from the marching-cubes surface; and ``point_weight=None`` is 10 on grids
    coarser than 0.75 mm and 100 on finer ones. The 1 mm cloud is a one-voxel
    staircase: 100 made Poisson follow its steps into creases that left TetGen
    0.1-0.5 deg slivers on L3/L5 (10: every tet above 3.3 deg, Hausdorff 0.46-0.86
    mm); the 0.5 mm cloud is accurate enough to be followed, and 10 there smoothed
    thin processes away (L2 4.3 mm off). The defaults are the ones measured on L1-L5
    at 1 and 0.5 mm (benchmarks/bench_cdt.py) to give < 1 mm Hausdorff to the
    marching-cubes surface, 21-26k PLC faces, 74-93k tets, no inverted tet, a
    1st-percentile dihedral of ~21 deg (per-tet minimum ~14.5 deg) and ~4-5 s on
    a shared 2-core machine.

    ``engine`` ``'tetgen'`` (default) uses :func:`~vertebraflow.meshing.tetmesh.tetrahedralize` and, if TetGen fails
    on the surface, :func:`tetrahedralize_tetwild` instead (``stats['engine']`` says
    which ran, ``stats['tetgen_error']`` why); ``'tetwild'`` uses fTetWild directly, with
    ``tetwild_edge_length_mm`` as its target edge (None: fTetWild's default) and
    ``tetwild_epsilon`` as its envelope.

    Returns a dict with ``points``/``normals`` (cloud), ``plc_vertices``/``plc_faces``
    (the remeshed surface given to TetGen), ``nodes``/``tets``,
    ``surface_vertices``/``surface_faces`` (the tet mesh's boundary, written as
    ``cdt_surface.ply``) and ``stats`` (counts, seconds per step, dihedral angles,
    inverted count, volumes).
    """
    t0 = time.perf_counter()
    points, normals = contour_point_cloud(mask_image, normal_sigma_mm=normal_sigma_mm, subdivide=subdivide,
                                          point_spacing_mm=point_spacing_mm)
    t1 = time.perf_counter()
    auto_depth = auto_poisson_depth(points, edge_length_mm)
    if point_weight is None:
        point_weight = 10.0 if max(mask_image.GetSpacing()) > 0.75 else 100.0
    if poisson_depth is None:
        poisson_depth = auto_depth
    if remesh_iterations is None:
        remesh_iterations = 3 if poisson_depth <= auto_depth else 10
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
