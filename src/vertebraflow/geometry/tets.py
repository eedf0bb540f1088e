"""Tetrahedral meshes: orientation, signed volumes, inversions, dihedral quality, boundary.

Arrays follow :mod:`vertebraflow.geometry.mesh`: nodes (N, 3) float64 patient mm (LPS),
tets (K, 4) with ``det[v1-v0, v2-v0, v3-v0] > 0`` (VTK's VTK_TETRA convention), so a
standard model, its personalised copies and the FE export share one orientation test.
"""
from __future__ import annotations

import numpy as np

from vertebraflow.geometry.topology import compact, cross_rows


def determinants(nodes, tets):
    """``det[v1-v0, v2-v0, v3-v0]`` of every tet (six times its signed volume)."""
    p, t = np.asarray(nodes, dtype=np.float64), np.asarray(tets)
    a = p[t[:, 0]]
    return np.einsum("ij,ij->i", p[t[:, 1]] - a, cross_rows(p[t[:, 2]] - a, p[t[:, 3]] - a))


def orient_tets(nodes, tets):
    """Swap two indices of every negatively oriented tet; return (tets, n_swapped, n_degenerate)."""
    tets = np.array(tets, dtype=np.int64, copy=True)
    det = determinants(nodes, tets)
    neg = det < 0
    tets[neg, 2], tets[neg, 3] = tets[neg, 3].copy(), tets[neg, 2].copy()
    return tets, int(neg.sum()), int((det == 0).sum())


def tet_inversions(nodes, tets) -> int:
    """Tets with ``det[v1-v0, v2-v0, v3-v0] <= 0`` (inverted or flat; VTK orientation)."""
    t = np.asarray(tets, dtype=np.int64)
    if len(t) == 0:
        return 0
    return int((~(determinants(nodes, t) > 0)).sum())  # NaN counts as inverted


# For tet (0,1,2,3) with positive det, these faces have outward right-hand normals.
_TET_FACES = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])  # face i is opposite vertex i


def tet_volumes(nodes, tets):
    """Signed tet volumes (mm^3); positive for VTK-oriented tets."""
    return determinants(nodes, tets) / 6.0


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
    after :func:`vertebraflow.meshing.tetmesh.tetrahedralize` it must be zero. ``min``/``p1``/``median``/``max``
    dihedral are over all 6 angles of all tets; ``p1_tet_min_dihedral_deg`` is the
    stricter 1st percentile of each tet's worst angle (1% of tets are worse).
    """
    vol = tet_volumes(nodes, tets)
    out = {"tetrahedra": int(len(tets)), "inverted": tet_inversions(nodes, tets),
           "volume_mm3": float(vol.sum())}
    if len(tets) == 0:
        nan = float("nan")
        return {**out, "min_volume_mm3": nan, "min_dihedral_deg": nan, "p1_dihedral_deg": nan,
                "p1_tet_min_dihedral_deg": nan, "median_dihedral_deg": nan, "max_dihedral_deg": nan}
    dih = dihedral_angles(nodes, tets)
    return {
        **out,
        "min_volume_mm3": float(vol.min()),
        "min_dihedral_deg": float(dih.min()),
        "p1_dihedral_deg": float(np.percentile(dih, 1)),
        "p1_tet_min_dihedral_deg": float(np.percentile(dih.min(axis=1), 1)),
        "median_dihedral_deg": float(np.median(dih)),
        "max_dihedral_deg": float(dih.max()),
    }


def boundary_faces(tets):
    """Triangles used by exactly one tet, outward (CCW seen from outside).

    Assumes positively oriented tets (as :func:`orient_tets` leaves them).
    """
    t = np.asarray(tets, dtype=np.int64)
    faces = t[:, _TET_FACES].reshape(-1, 3)
    if len(faces) == 0:
        return faces
    key = np.sort(faces, axis=1)
    n = int(key.max()) + 1
    if n ** 3 < 2 ** 63:  # one int64 per face: 1-D sorting is several times faster than rows
        key = (key[:, 0] * n + key[:, 1]) * n + key[:, 2]
        _, inv, counts = np.unique(key, return_inverse=True, return_counts=True)
    else:
        _, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    return faces[counts[inv.ravel()] == 1]


def boundary_surface(nodes, tets):
    """Boundary of the tet mesh as a compact (vertices, faces) triangle mesh."""
    return compact(nodes, boundary_faces(tets))
