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
3. :func:`tetrahedralize` fills the surface with TetGen's constrained, quality
   Delaunay tetrahedralization (``p`` keeps the surface as a PLC, ``q`` bounds the
   radius-edge ratio).

Arrays follow :mod:`vertebraflow.mesh`: vertices (N, 3) float64 patient mm (LPS),
faces (M, 3) counter-clockwise seen from outside, tets (K, 4) with
``det[v1-v0, v2-v0, v3-v0] > 0`` (VTK's VTK_TETRA convention).
"""
from __future__ import annotations

import time

import numpy as np

from .mesh import is_closed_manifold, orient_outward, signed_volume

# TetGen was chosen over fTetWild/pytetwild: on a remeshed (~30k face) vertebra
# surface ``pq1.2`` takes ~2-3 s with a 1st-percentile dihedral of ~14 deg and keeps
# the boundary exactly (so volumes and surface distances can be checked to round-off),
# whereas pytetwild took 37-52 s, moves the boundary within its envelope and is not in
# the pinned environment. TetGen's weakness (fails on raw, sliver-prone marching-cubes
# input) does not apply because its input here is the isotropically remeshed surface.


# --------------------------------------------------------------------------- geometry
def _image_geometry(image):
    origin = np.asarray(image.GetOrigin(), dtype=np.float64)
    spacing = np.asarray(image.GetSpacing(), dtype=np.float64)
    direction = np.asarray(image.GetDirection(), dtype=np.float64).reshape(3, 3)
    return origin, spacing, direction


def index_to_physical(index, image):
    """Continuous (i, j, k) = (col, row, slice) indices -> patient mm.

    Eq. 1-4 of the paper (X = x*pixelspace + refx, Z_k = Z_{k-1} - gap) assume an
    axis-aligned grid; with direction cosines D this is ``origin + D @ (spacing * idx)``,
    which is exactly SimpleITK's TransformContinuousIndexToPhysicalPoint.
    """
    origin, spacing, direction = _image_geometry(image)
    return origin + (np.asarray(index, dtype=np.float64) * spacing) @ direction.T


# ------------------------------------------------------------------ 1. point cloud
def contour_point_cloud(mask_image, normal_sigma=1.0):
    """Contour points of every axial slice plus end-cap points, with outward normals.

    Parameters
    ----------
    mask_image : SimpleITK.Image
        Binary mask (non-zero = inside), any origin/spacing/direction.
    normal_sigma : float
        Gaussian sigma in voxels of the smoothed mask whose gradient gives the
        normals; one voxel removes the staircase without merging nearby walls.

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
    nz = arr.shape[0]
    idx = []
    for k in np.flatnonzero(arr.any(axis=(1, 2))):
        padded = np.pad(arr[k], 1).astype(np.float32)
        for c in measure.find_contours(padded, 0.5):
            rc = c - 1.0  # undo the padding
            idx.append(np.column_stack([rc[:, 1], rc[:, 0], np.full(len(rc), float(k))]))
    contour_idx = np.concatenate(idx)
    # find_contours repeats the first point to close a contour; keep each point once.
    contour_idx = np.unique(contour_idx, axis=0)

    # End caps: faces between a slice's region and the next/previous slice's absence.
    above = np.zeros_like(arr)
    above[:-1] = arr[1:]
    below = np.zeros_like(arr)
    below[1:] = arr[:-1]
    caps = []
    for exposed, dz in ((arr & ~above, 0.5), (arr & ~below, -0.5)):
        k, r, c = np.nonzero(exposed)
        caps.append(np.column_stack([c, r, k + dz]).astype(np.float64))
    index = np.concatenate([contour_idx, *caps])

    # Normals: gradient of the lightly smoothed mask, sampled trilinearly at the points.
    pad = int(np.ceil(4 * normal_sigma)) + 1
    smooth = ndimage.gaussian_filter(np.pad(arr, pad).astype(np.float32), normal_sigma)
    coords = index[:, ::-1].T + pad  # (slice, row, col) order for the array
    grad_idx = np.column_stack([
        ndimage.map_coordinates(np.gradient(smooth, axis=ax), coords, order=1)
        for ax in (2, 1, 0)  # d/dcol, d/drow, d/dslice
    ])
    _, spacing, direction = _image_geometry(mask_image)
    # f(x) = g(S^-1 D^T (x - o))  =>  grad_x f = D S^-1 grad_idx g; inside is 1, so negate.
    n = -(grad_idx / spacing) @ direction.T
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    bad = norm[:, 0] < 1e-6
    if bad.any():  # cancelling walls: fall back to the slice axis for caps
        cap_dir = np.sign(index[bad, 2] - np.round(index[bad, 2]))[:, None] * direction[:, 2]
        n[bad] = cap_dir
        norm[bad] = np.linalg.norm(cap_dir, axis=1, keepdims=True)
    keep = norm[:, 0] > 0
    points = index_to_physical(index[keep], mask_image)
    return points, n[keep] / norm[keep]


# ------------------------------------------------------------------ 2. surface
def _largest_component(faces):
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    f = np.asarray(faces, dtype=np.int64)
    nv = int(f.max()) + 1
    rows = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    cols = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    g = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(nv, nv))
    ncomp, lab = connected_components(g, directed=False)
    if ncomp == 1:
        return f
    flab = lab[f[:, 0]]
    return f[flab == np.bincount(flab).argmax()]


def _compact(vertices, faces):
    used, inv = np.unique(np.asarray(faces).ravel(), return_inverse=True)
    return np.asarray(vertices)[used], inv.reshape(-1, 3).astype(np.int64)


def surface_from_point_cloud(points, normals, depth=9, target_edge_mm=1.0,
                             remesh_iterations=10, point_weight=4.0):
    """Closed, manifold, outward triangle surface on an oriented point cloud.

    Parameters
    ----------
    points, normals : (N, 3)
        Oriented cloud from :func:`contour_point_cloud` (mm, unit outward normals).
    depth : int
        Screened-Poisson octree depth. The finest cell is ~1.1 * bbox / 2**depth.
    target_edge_mm : float
        Edge length of the isotropic remesh. The remesh turns the Poisson output's
        irregular triangles into near-equilateral ones (a Delaunay-like surface),
        which is what lets TetGen's quality refinement succeed quickly.
    remesh_iterations : int
        Isotropic remeshing iterations.
    point_weight : float
        Screened-Poisson interpolation weight (higher pulls the surface onto the
        points; MeshLab's default 4).

    Returns
    -------
    vertices, faces
        Outward-oriented, watertight, edge- and vertex-manifold triangle mesh.
    """
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.asarray(points, dtype=np.float64),
                               v_normals_matrix=np.asarray(normals, dtype=np.float64)))
    ms.generate_surface_reconstruction_screened_poisson(depth=int(depth), pointweight=float(point_weight),
                                                         preclean=True)
    m = ms.current_mesh()
    v, f = _compact(m.vertex_matrix(), _largest_component(m.face_matrix()))
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(v, f.astype(np.int32)))
    ms.meshing_remove_duplicate_vertices()
    ms.meshing_remove_null_faces()
    ms.meshing_repair_non_manifold_edges()
    ms.meshing_repair_non_manifold_vertices()
    ms.meshing_isotropic_explicit_remeshing(iterations=int(remesh_iterations),
                                             targetlen=pymeshlab.PureValue(float(target_edge_mm)),
                                             maxsurfdist=pymeshlab.PureValue(0.5 * float(target_edge_mm)))
    ms.meshing_repair_non_manifold_edges()
    ms.meshing_repair_non_manifold_vertices()
    ms.meshing_remove_unreferenced_vertices()
    m = ms.current_mesh()
    v, f = _compact(m.vertex_matrix().astype(np.float64), _largest_component(m.face_matrix()))
    f = orient_outward(v, f)
    if not is_closed_manifold(v, f):
        raise RuntimeError("surface reconstruction did not give a closed manifold; "
                           "try a different depth or target_edge_mm")
    return v, f


# ------------------------------------------------------------------ 3. tetrahedra
def _tet_det(nodes, tets):
    p = np.asarray(nodes, dtype=np.float64)[np.asarray(tets)]
    return np.einsum("ij,ij->i", p[:, 1] - p[:, 0], np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]))


def orient_tets(nodes, tets):
    """Swap two indices of every negatively oriented tet; return (tets, n_swapped, n_degenerate)."""
    tets = np.array(tets, dtype=np.int64, copy=True)
    det = _tet_det(nodes, tets)
    neg = det < 0
    tets[neg, 2], tets[neg, 3] = tets[neg, 3].copy(), tets[neg, 2].copy()
    return tets, int(neg.sum()), int((det == 0).sum())


def tetrahedralize(vertices, faces, quality=1.2, min_dihedral=0.0, max_volume=None,
                   preserve_boundary=False):
    """TetGen constrained quality Delaunay tetrahedralization of a closed surface.

    Parameters
    ----------
    vertices, faces
        Closed manifold surface (the PLC); preferably well-shaped (remeshed), since
        TetGen's quality refinement can fail on raw marching-cubes slivers.
    quality : float or None
        Radius-edge ratio bound (``q``); None disables quality refinement (``p`` only,
        fast but with slivers).
    min_dihedral : float
        Optional minimum-dihedral target in degrees for ``q`` (0 = TetGen default).
    max_volume : float or None
        Optional maximum tet volume in mm^3 (``a``).
    preserve_boundary : bool
        TetGen ``Y``: forbid Steiner points on the surface so the boundary is exactly
        the input triangles. Off by default because refining boundary faces gives
        better tets near the surface; the boundary stays geometrically the same
        either way (split faces are coplanar with the originals).

    Returns
    -------
    nodes : (N, 3) float64
    tets : (K, 4) int64, positively oriented.
    """
    import tetgen

    sw = "p"
    if quality is not None:
        sw += f"q{float(quality):g}" + (f"/{float(min_dihedral):g}" if min_dihedral else "")
    if max_volume is not None:
        sw += f"a{float(max_volume):g}"
    if preserve_boundary:
        sw += "Y"
    sw += "Q"
    tg = tetgen.TetGen(np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int32))
    out = tg.tetrahedralize(switches=sw)
    nodes = np.asarray(out[0], dtype=np.float64)
    tets = np.asarray(out[1], dtype=np.int64)[:, :4]
    tets, _, _ = orient_tets(nodes, tets)
    return nodes, tets


# ------------------------------------------------------------------ 4. quality
# For tet (0,1,2,3) with positive det, these faces have outward right-hand normals.
_TET_FACES = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])  # face i is opposite vertex i


def tet_volumes(nodes, tets):
    """Signed tet volumes (mm^3); positive for VTK-oriented tets."""
    return _tet_det(nodes, tets) / 6.0


def dihedral_angles(nodes, tets):
    """(K, 6) dihedral angles in degrees, one per tet edge.

    The dihedral angle at the edge shared by the faces opposite vertices a and b is
    pi minus the angle between those faces' outward normals.
    """
    p = np.asarray(nodes, dtype=np.float64)[np.asarray(tets)]
    normals = []
    for i, (a, b, c) in enumerate(_TET_FACES):
        n = np.cross(p[:, b] - p[:, a], p[:, c] - p[:, a])
        # orient away from the opposite vertex whatever the tet's orientation
        s = np.sign(np.einsum("ij,ij->i", n, p[:, a] - p[:, i]))
        normals.append(n * np.where(s == 0, 1.0, s)[:, None])
    n = np.stack(normals, axis=1)
    n /= np.maximum(np.linalg.norm(n, axis=2, keepdims=True), 1e-300)
    pairs = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]
    cos = np.stack([np.einsum("ij,ij->i", n[:, a], n[:, b]) for a, b in pairs], axis=1)
    return np.degrees(np.pi - np.arccos(np.clip(cos, -1.0, 1.0)))


def tet_quality(nodes, tets) -> dict:
    """Tet count, volumes and dihedral-angle statistics (degrees).

    ``inverted`` counts tets with signed volume <= 0 (inverted or degenerate);
    after :func:`tetrahedralize` it must be zero.
    """
    vol = tet_volumes(nodes, tets)
    if len(tets) == 0:
        return {"tetrahedra": 0, "inverted": 0, "volume_mm3": 0.0, "min_volume_mm3": 0.0,
                "min_dihedral_deg": float("nan"), "p1_dihedral_deg": float("nan"),
                "median_dihedral_deg": float("nan"), "max_dihedral_deg": float("nan")}
    dih = dihedral_angles(nodes, tets)
    return {
        "tetrahedra": int(len(tets)),
        "inverted": int((vol <= 0).sum()),
        "volume_mm3": float(vol.sum()),
        "min_volume_mm3": float(vol.min()),
        "min_dihedral_deg": float(dih.min()),
        # per-tet worst angle: "1% of tets have a dihedral below this"
        "p1_dihedral_deg": float(np.percentile(dih.min(axis=1), 1)),
        "median_dihedral_deg": float(np.median(dih)),
        "max_dihedral_deg": float(dih.max()),
    }


# ------------------------------------------------------------------ 5. boundary
def boundary_faces(tets):
    """Triangles used by exactly one tet, outward (CCW seen from outside).

    Assumes positively oriented tets (as returned by :func:`tetrahedralize`).
    """
    t = np.asarray(tets, dtype=np.int64)
    faces = t[:, _TET_FACES].reshape(-1, 3)
    key = np.sort(faces, axis=1)
    _, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    return faces[counts[inv.ravel()] == 1]


def boundary_surface(nodes, tets):
    """Boundary of the tet mesh as a compact (vertices, faces) triangle mesh."""
    return _compact(nodes, boundary_faces(tets))


# ------------------------------------------------------------------ 6. pipeline
def build_cdt(mask_image, normal_sigma=1.0, depth=9, target_edge_mm=1.0, remesh_iterations=10,
              quality=1.2, min_dihedral=0.0, max_volume=None, preserve_boundary=False) -> dict:
    """Mask -> contour cloud -> surface -> constrained Delaunay tets, with timings.

    Returns a dict with ``points``/``normals`` (cloud), ``nodes``/``tets``,
    ``surface_vertices``/``surface_faces`` (the tet mesh's boundary, written as
    ``cdt_surface.ply``) and ``stats`` (counts, seconds per step, dihedral angles,
    inverted count, volumes).
    """
    t0 = time.perf_counter()
    points, normals = contour_point_cloud(mask_image, normal_sigma=normal_sigma)
    t1 = time.perf_counter()
    sv, sf = surface_from_point_cloud(points, normals, depth=depth, target_edge_mm=target_edge_mm,
                                      remesh_iterations=remesh_iterations)
    t2 = time.perf_counter()
    nodes, tets = tetrahedralize(sv, sf, quality=quality, min_dihedral=min_dihedral,
                                 max_volume=max_volume, preserve_boundary=preserve_boundary)
    t3 = time.perf_counter()
    q = tet_quality(nodes, tets)
    bv, bf = boundary_surface(nodes, tets)
    t4 = time.perf_counter()
    stats = {
        "points": int(len(points)),
        "plc_faces": int(len(sf)),
        "plc_vertices": int(len(sv)),
        "faces": int(len(bf)),
        "vertices": int(len(bv)),
        "nodes": int(len(nodes)),
        "tetrahedra": q["tetrahedra"],
        "inverted": q["inverted"],
        "min_dihedral_deg": q["min_dihedral_deg"],
        "p1_dihedral_deg": q["p1_dihedral_deg"],
        "median_dihedral_deg": q["median_dihedral_deg"],
        "volume_mm3": q["volume_mm3"],
        "surface_volume_mm3": signed_volume(bv, bf),
        "seconds_point_cloud": t1 - t0,
        "seconds_surface": t2 - t1,
        "seconds_tetrahedralize": t3 - t2,
        "seconds_quality": t4 - t3,
        "seconds_total": t4 - t0,
    }
    return {"points": points, "normals": normals, "nodes": nodes, "tets": tets,
            "surface_vertices": bv, "surface_faces": bf, "stats": stats}
