"""Constrained-Delaunay branch: contour point cloud -> surface -> tetrahedral mesh.

The paper's second modelling route; it deliberately does *not* start from the
marching-cubes mesh, so comparing the two surfaces measures the methods, not a copy.

1. :func:`~vertebraflow.meshing.contour_cloud.contour_point_cloud` traces every axial slice of the mask (eq. 1-4 of the
   paper, any image direction) plus end-cap points where a neighbour slice is empty.
2. :func:`surface_from_point_cloud` connects the oriented cloud into a closed
   2-manifold (screened Poisson) and remeshes it into near-Delaunay triangles.
3. :func:`~vertebraflow.meshing.tetmesh.tetrahedralize` fills it with TetGen's
   constrained quality Delaunay tetrahedralization (``p`` keeps the PLC, ``q`` bounds it).

Arrays follow :mod:`vertebraflow.geometry.mesh`: vertices (N, 3) float64 patient mm (LPS),
faces (M, 3) counter-clockwise seen from outside, tets (K, 4) with
``det[v1-v0, v2-v0, v3-v0] > 0`` (VTK's VTK_TETRA convention). The defaults below were
measured on the bundled L1-L5 at 1 and 0.5 mm: see docs/tuning.md, "CDT". The configured
values (edge length, TetGen quality, engine; ``config.schema.yaml``, ``cdt``) have no
default here: :class:`CDTParams` and :class:`SurfaceParams` require them.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from vertebraflow.geometry.mesh import compact, is_closed_manifold, meshset, orient_outward, signed_volume
from vertebraflow.geometry.tets import boundary_surface, tet_quality
from vertebraflow.meshing.contour_cloud import POINT_SPACING_MM, contour_point_cloud
from vertebraflow.meshing.errors import MeshingError
from vertebraflow.meshing.tetmesh import MIN_DIHEDRAL_DEG, OPT_MAX_DIHEDRAL_DEG, TETWILD_EPSILON, tetrahedralize_surface

__all__ = ["CDTParams", "CDTResult", "PoissonSurface", "SurfaceParams", "auto_poisson_depth", "build_cdt",
           "contour_point_cloud", "surface_from_point_cloud"]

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


# ------------------------------------------------------------------ 2. surface
def _largest_component(faces):
    """Faces of the largest vertex-connected component (Poisson can add small blobs)."""
    # lazy: scipy.sparse costs ~0.7 s, and the cohort tables import this module for its columns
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


@dataclass(frozen=True)
class SurfaceParams:
    """How :func:`surface_from_point_cloud` connects and remeshes a cloud (docs/tuning.md, "CDT").

    ``poisson_depth``: screened-Poisson octree depth (the finest cell is ~1.1 * bbox /
    2**depth); ``edge_length_mm``: target edge of the isotropic remesh (near-equilateral
    triangles let TetGen refine quickly); ``max_surface_dist_mm``: farthest the remesh
    may move the surface from the Poisson one (MeshLab's check); ``remesh_iterations``,
    of which ``checked_iterations`` check that distance (the rest run as a second remesh
    without it; None = all: fewer cut thin tips); ``feature_deg``: crease angle the
    remesh preserves (MeshLab's 30 deg froze slivers); ``point_weight``: Poisson's
    interpolation weight (higher pulls the surface onto the points; :func:`build_cdt`
    picks it by grid); ``samples_per_node``, ``poisson_iters``, ``poisson_full_depth``:
    minimum samples per octree node, Gauss-Seidel relaxations per level, depth up to which
    the octree is complete (lower values refine thin features earlier); ``threads``:
    OpenMP threads for Poisson (one: two spun on a shared 2-core machine).
    """
    poisson_depth: int
    edge_length_mm: float
    max_surface_dist_mm: float = MAX_SURFACE_DIST_MM
    remesh_iterations: int = REMESH_ITERATIONS
    checked_iterations: int | None = None
    feature_deg: float = FEATURE_DEG
    point_weight: float = POINT_WEIGHT_FINE
    samples_per_node: float = SAMPLES_PER_NODE
    poisson_iters: int = POISSON_ITERS
    poisson_full_depth: int = POISSON_FULL_DEPTH
    threads: int = 1


@dataclass
class PoissonSurface:
    """What :func:`surface_from_point_cloud` gives: an outward, watertight, edge- and
    vertex-manifold triangle mesh, and the seconds of its two steps."""
    vertices: np.ndarray
    faces: np.ndarray
    seconds_poisson: float
    seconds_remesh: float


def surface_from_point_cloud(points, normals, params: SurfaceParams) -> PoissonSurface:
    """Closed, manifold, outward triangle surface on an oriented point cloud.

    Screened Poisson (pymeshlab) connects the cloud (``points``, ``normals``: (N, 3) mm
    and unit outward normals, from :func:`contour_point_cloud`); an isotropic remesh
    makes its irregular triangles near-equilateral (Delaunay-like), which lets TetGen's
    quality refinement succeed quickly.
    """
    t0 = time.perf_counter()
    v, f = _poisson_surface(points, normals, params)
    t1 = time.perf_counter()
    v, f = _remeshed(v, f, params)
    f = orient_outward(v, f)
    if not is_closed_manifold(v, f):
        raise MeshingError("surface reconstruction did not give a closed manifold; "
                           "try another poisson_depth or edge_length_mm")
    return PoissonSurface(v, f, seconds_poisson=t1 - t0, seconds_remesh=time.perf_counter() - t1)


def _poisson_surface(points, normals, params):
    """Screened Poisson's surface on the cloud, its largest component only."""
    ms = meshset(points, normals=normals)
    ms.generate_surface_reconstruction_screened_poisson(
        depth=int(params.poisson_depth), pointweight=float(params.point_weight),
        samplespernode=float(params.samples_per_node), iters=int(params.poisson_iters),
        fulldepth=int(params.poisson_full_depth), preclean=True, threads=int(params.threads))
    m = ms.current_mesh()
    return compact(m.vertex_matrix(), _largest_component(m.face_matrix()))


def _remeshed(v, f, params):
    """The Poisson surface repaired, isotropically remeshed (checked iterations first) and
    freed of self-intersections: near-equilateral triangles for TetGen."""
    import pymeshlab   # lazy (0.25 s): the cohort tables import this module for its columns

    ms = meshset(v, f)
    ms.meshing_remove_duplicate_vertices()
    ms.meshing_remove_null_faces()
    ms.meshing_repair_non_manifold_edges()
    ms.meshing_repair_non_manifold_vertices()
    iterations = int(params.remesh_iterations)
    checked = iterations if params.checked_iterations is None else min(iterations, int(params.checked_iterations))
    for n_iter, check in ((checked, True), (iterations - checked, False)):
        if n_iter > 0:
            ms.meshing_isotropic_explicit_remeshing(iterations=n_iter,
                                                     targetlen=pymeshlab.PureValue(float(params.edge_length_mm)),
                                                     featuredeg=float(params.feature_deg), checksurfdist=check,
                                                     maxsurfdist=pymeshlab.PureValue(float(params.max_surface_dist_mm)))
    ms.meshing_repair_non_manifold_edges()
    ms.meshing_repair_non_manifold_vertices()
    ms.meshing_remove_unreferenced_vertices()
    _repair_self_intersections(ms)
    m = ms.current_mesh()
    return compact(m.vertex_matrix().astype(np.float64), _largest_component(m.face_matrix()))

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


# ------------------------------------------------------------------ 3. pipeline
def auto_poisson_depth(points, cell_mm, scale=POISSON_OCTREE_SCALE):
    """Smallest screened-Poisson depth whose finest cell is no larger than ``cell_mm``.

    MeshLab's octree spans ``scale`` times the cloud's largest extent, so the finest
    cell is ``scale * extent / 2**depth``. :func:`build_cdt` passes the remesh's
    target edge length: a finer Poisson surface is remeshed away anyway.
    """
    extent = float(np.ptp(np.asarray(points, dtype=np.float64), axis=0).max())
    return int(max(MIN_POISSON_DEPTH, np.ceil(np.log2(scale * extent / float(cell_mm)) - 1e-9)))


@dataclass(frozen=True)
class CDTParams:
    """How :func:`build_cdt` meshes a mask: the keywords of :func:`contour_point_cloud`,
    :class:`SurfaceParams` and :func:`~vertebraflow.meshing.tetmesh.tetrahedralize_surface`.

    ``edge_length_mm``, ``quality`` (TetGen's radius-edge bound) and ``engine`` are the
    config's ``cdt`` values, so they have no default. Otherwise (docs/tuning.md, "CDT"):

    - ``poisson_depth=None``: :func:`auto_poisson_depth` for the remesh's target edge,
      not the voxel (a finer surface is remeshed away anyway);
    - ``remesh_iterations=None``: :data:`REMESH_ITERATIONS` up to that automatic depth,
      :data:`REMESH_ITERATIONS_FINE` on a finer Poisson surface (smaller triangles);
    - ``point_weight=None``: :data:`POINT_WEIGHT_COARSE` on grids coarser than
      :data:`POINT_WEIGHT_SWITCH_MM`, else :data:`POINT_WEIGHT_FINE`: Poisson must not
      follow a 1 mm cloud's staircase into creases, but must follow a 0.5 mm cloud.

    ``engine='tetgen'`` falls back to fTetWild where TetGen fails (``stats['engine']``
    says which ran, ``stats['tetgen_error']`` why); ``'tetwild'`` uses fTetWild directly
    (``tetwild_edge_length_mm`` its target edge, None: its default).
    """
    edge_length_mm: float
    quality: float
    engine: str
    poisson_depth: int | None = None
    normal_sigma_mm: float | None = None
    subdivide: int | None = None
    point_spacing_mm: float = POINT_SPACING_MM
    point_weight: float | None = None
    samples_per_node: float = SAMPLES_PER_NODE
    poisson_iters: int = POISSON_ITERS
    poisson_full_depth: int = POISSON_FULL_DEPTH
    max_surface_dist_mm: float = MAX_SURFACE_DIST_MM
    remesh_iterations: int | None = None
    checked_iterations: int | None = None
    feature_deg: float = FEATURE_DEG
    threads: int = 1
    min_dihedral: float = MIN_DIHEDRAL_DEG
    opt_max_dihedral: float = OPT_MAX_DIHEDRAL_DEG
    max_volume: float | None = None
    preserve_boundary: bool = False
    tetwild_edge_length_mm: float | None = None
    tetwild_epsilon: float = TETWILD_EPSILON


@dataclass
class CDTResult:
    """What :func:`build_cdt` gives: the cloud (``points``, ``normals``), the remeshed surface
    given to TetGen (``plc_vertices``, ``plc_faces``), the tets (``nodes``, ``tets``), their
    boundary (``surface_vertices``, ``surface_faces``: ``cdt_surface.ply``) and ``stats``
    (counts, seconds per step, dihedral angles, inverted count, volumes: ``cdt.json``)."""
    points: np.ndarray
    normals: np.ndarray
    plc_vertices: np.ndarray
    plc_faces: np.ndarray
    nodes: np.ndarray
    tets: np.ndarray
    surface_vertices: np.ndarray
    surface_faces: np.ndarray
    stats: dict


def build_cdt(mask_image, params: CDTParams) -> CDTResult:
    """Mask -> contour cloud -> surface -> constrained Delaunay tets, with timings."""
    t0 = time.perf_counter()
    points, normals = contour_point_cloud(mask_image, normal_sigma_mm=params.normal_sigma_mm,
                                          subdivide=params.subdivide, point_spacing_mm=params.point_spacing_mm)
    t1 = time.perf_counter()
    surface_params = _surface_params(params, points, max(mask_image.GetSpacing()))
    surface = surface_from_point_cloud(points, normals, surface_params)
    t2 = time.perf_counter()
    nodes, tets, used, tetgen_error = tetrahedralize_surface(
        surface.vertices, surface.faces, engine=params.engine, quality=params.quality,
        min_dihedral=params.min_dihedral, opt_max_dihedral=params.opt_max_dihedral, max_volume=params.max_volume,
        preserve_boundary=params.preserve_boundary, tetwild_edge_length_mm=params.tetwild_edge_length_mm,
        tetwild_epsilon=params.tetwild_epsilon, threads=params.threads)
    t3 = time.perf_counter()
    q = tet_quality(nodes, tets)
    bv, bf = boundary_surface(nodes, tets)
    t4 = time.perf_counter()
    stats = {"engine": used, "engine_requested": params.engine, "tetgen_error": tetgen_error,
             **_mesh_stats(points, surface_params, surface, nodes, q, bv, bf),
             "seconds_point_cloud": t1 - t0, "seconds_surface": t2 - t1,
             "seconds_poisson": surface.seconds_poisson, "seconds_remesh": surface.seconds_remesh,
             "seconds_tetrahedralize": t3 - t2, "seconds_quality": t4 - t3, "seconds_total": t4 - t0}
    return CDTResult(points, normals, surface.vertices, surface.faces, nodes, tets, bv, bf, stats)


def _surface_params(params, points, max_spacing):
    """The :class:`SurfaceParams` of a cloud: the automatic depth, iterations and point
    weight wherever ``params`` leaves them None (see :class:`CDTParams`)."""
    auto_depth = auto_poisson_depth(points, params.edge_length_mm)
    point_weight = params.point_weight
    if point_weight is None:
        point_weight = POINT_WEIGHT_COARSE if max_spacing > POINT_WEIGHT_SWITCH_MM else POINT_WEIGHT_FINE
    depth = auto_depth if params.poisson_depth is None else params.poisson_depth
    iterations = params.remesh_iterations
    if iterations is None:
        iterations = REMESH_ITERATIONS if depth <= auto_depth else REMESH_ITERATIONS_FINE
    return SurfaceParams(poisson_depth=depth, edge_length_mm=params.edge_length_mm,
                         max_surface_dist_mm=params.max_surface_dist_mm, remesh_iterations=iterations,
                         checked_iterations=params.checked_iterations, feature_deg=params.feature_deg,
                         point_weight=point_weight, samples_per_node=params.samples_per_node,
                         poisson_iters=params.poisson_iters, poisson_full_depth=params.poisson_full_depth,
                         threads=params.threads)


def _mesh_stats(points, surface_params, surface, nodes, q, bv, bf):
    """The counts, settings used, dihedral angles and volumes of ``cdt.json``, in its order."""
    return {
        "points": int(len(points)),
        "poisson_depth": int(surface_params.poisson_depth),
        "remesh_iterations": int(surface_params.remesh_iterations),
        "point_weight": float(surface_params.point_weight),
        "plc_faces": int(len(surface.faces)),
        "plc_vertices": int(len(surface.vertices)),
        "faces": int(len(bf)),
        "vertices": int(len(bv)),
        "nodes": int(len(nodes)),
        **{k: q[k] for k in ("tetrahedra", "inverted", "min_dihedral_deg", "p1_dihedral_deg",
                             "p1_tet_min_dihedral_deg", "max_dihedral_deg", "median_dihedral_deg", "volume_mm3")},
        "surface_volume_mm3": signed_volume(bv, bf),
    }
