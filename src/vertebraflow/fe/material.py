"""Bone material from the CT, as Bonemat does (Taddei et al. 2004, 2007).

For every tetrahedron of a standard model:

1. the HU volume is sampled at the points of a tetrahedral quadrature rule
   (:func:`tet_quadrature`), with trilinear interpolation in patient space
   (:func:`sample_hu`), so the result does not depend on how the CT was sliced;
2. each sample's HU is turned into an ash (QCT-equivalent) density by a linear
   calibration ``rho_ash = intercept + slope * HU`` and into the wet apparent density
   the density-modulus laws expect, ``rho_app = rho_ash / ash_fraction``
   (``ash_fraction`` 0.6: Schileo et al. 2008, J Biomech 41:356, measured 0.598 +- 0.004
   in cortical and 0.598 +- 0.036 in small trabecular specimens, constant over the
   density range);
3. densities at or below zero (fat, marrow, the partial-volume rim) are raised to a
   floor (``min_density_g_cm3``) so that every element has a positive modulus;
4. Young's modulus follows a power law ``E = a * rho_app ** b`` (default Morgan et al.
   2003, vertebral trabecular bone: a = 4730 MPa, b = 1.56, rho_app in g/cm3), with an
   optional separate law above a cortical density threshold and a cap
   (``max_modulus_mpa``);
5. the element's density is the quadrature mean of the sample densities and its
   modulus the quadrature mean of the sample moduli (``average: modulus``, Bonemat
   V3, which Taddei et al. 2007 found the most accurate against strain gauges) or the
   law applied to the mean density (``average: density``, Bonemat V2).

The elements are then grouped into a configurable number of materials
(:func:`bin_materials`) for the FE solvers, which want a material per element set.

Default HU calibration (no phantom in the bundled CT): ``rho_ash = 0.0008 * HU``
g/cm3. Water (0 HU) has no mineral, and 1 HU is taken as 1 mg/cm3 of K2HPO4-equivalent
mineral (the common single-energy QCT rule of thumb at 120 kVp, an assumption here),
i.e. 0.8 mg/cm3 of hydroxyapatite (K2HPO4/HA density ratio 0.81-0.86 for single-
energy scans, Goodsitt 1992, Bone Miner 19:145). It is phantom-less and not
patient-specific: it scales every modulus, so replace it by a phantom's or an
internal (air/fat/muscle) calibration when one is available.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from vtkmodules.util.numpy_support import vtk_to_numpy
from vtkmodules.vtkIOXML import vtkXMLUnstructuredGridReader

from vertebraflow.geometry.image import physical_to_index
from vertebraflow.io import read_vtu, write_vtu


class MaterialError(ValueError):
    """A material parameter or input that cannot give a meaningful modulus."""


@dataclass(frozen=True)
class MaterialLaw:
    """The HU -> density -> modulus chain; every value from config ``material`` (:meth:`from_config`:
    the config schema holds the defaults)."""

    slope_g_cm3_per_hu: float
    intercept_g_cm3: float
    ash_fraction: float
    coefficient_mpa: float
    exponent: float
    cortical_threshold_g_cm3: float | None
    cortical_coefficient_mpa: float
    cortical_exponent: float
    max_modulus_mpa: float | None
    min_density_g_cm3: float
    poisson_ratio: float
    average: str

    def __post_init__(self):
        checks = [
            (self.ash_fraction > 0, "ash_to_apparent", self.ash_fraction, "> 0"),
            (self.coefficient_mpa > 0, "law.coefficient_mpa", self.coefficient_mpa, "> 0"),
            (self.min_density_g_cm3 > 0, "min_density_g_cm3", self.min_density_g_cm3, "> 0"),
            (-1.0 < self.poisson_ratio < 0.5, "poisson_ratio", self.poisson_ratio, "in (-1, 0.5)"),
            (self.average in ("modulus", "density"), "average", self.average, "'modulus' or 'density'"),
            (self.max_modulus_mpa is None or self.max_modulus_mpa > 0, "max_modulus_mpa", self.max_modulus_mpa,
             "> 0 or null"),
        ]
        for ok, key, value, expected in checks:
            if not ok:
                raise MaterialError(f"material.{key} = {value!r}: expected {expected}")

    @classmethod
    def from_config(cls, cfg: dict) -> "MaterialLaw":
        """From the ``material`` config section with every key present: the config schema
        (``workflow/schemas/config.schema.yaml``) fills the defaults, the one place they are written."""
        cal, law, cort = cfg["calibration"], cfg["law"], cfg["cortical"]
        return cls(
            slope_g_cm3_per_hu=float(cal["slope_g_cm3_per_hu"]),
            intercept_g_cm3=float(cal["intercept_g_cm3"]),
            ash_fraction=float(cfg["ash_to_apparent"]),
            coefficient_mpa=float(law["coefficient_mpa"]),
            exponent=float(law["exponent"]),
            cortical_threshold_g_cm3=cort["threshold_g_cm3"],
            cortical_coefficient_mpa=float(cort["coefficient_mpa"]),
            cortical_exponent=float(cort["exponent"]),
            max_modulus_mpa=cfg["max_modulus_mpa"],
            min_density_g_cm3=float(cfg["min_density_g_cm3"]),
            poisson_ratio=float(cfg["poisson_ratio"]),
            average=str(cfg["average"]),
        )

    def density(self, hu):
        """Wet apparent density (g/cm3) of HU values, floored at ``min_density_g_cm3``."""
        rho_ash = self.intercept_g_cm3 + self.slope_g_cm3_per_hu * np.asarray(hu, dtype=np.float64)
        return np.maximum(rho_ash / self.ash_fraction, self.min_density_g_cm3)

    def modulus(self, rho_app):
        """Young's modulus (MPa) of apparent densities (g/cm3): trabecular law, cortical law, cap."""
        rho = np.asarray(rho_app, dtype=np.float64)
        e = self.coefficient_mpa * rho ** self.exponent
        if self.cortical_threshold_g_cm3 is not None:
            cortical = rho >= float(self.cortical_threshold_g_cm3)
            e = np.where(cortical, self.cortical_coefficient_mpa * rho ** self.cortical_exponent, e)
        if self.max_modulus_mpa is not None:
            e = np.minimum(e, float(self.max_modulus_mpa))
        return e


# ------------------------------------------------------------------ quadrature
def tet_quadrature(points_per_edge):
    """Barycentric points (Q, 4) and weights (Q,) summing to 1 of a tetrahedron rule.

    Stroud's conical product (collapsed coordinates): Gauss-Jacobi rules with weights
    (1-u)^2, (1-v) and 1 on the unit cube mapped onto the tetrahedron. ``n`` points per
    edge give n^3 points with positive weights, exact for polynomials of degree
    2n - 1 (n = 1 is the centroid). Hand-written because scipy has no simplex rules and
    this one is generated, not a table of copied constants (tests check exactness).
    """
    from scipy.special import roots_jacobi

    n = int(points_per_edge)
    if n < 1:
        raise MaterialError(f"material.points_per_edge = {points_per_edge!r}: expected an integer >= 1")
    rules = []
    for alpha in (2, 1, 0):  # weight (1 - t)^alpha on [0, 1]
        x, w = roots_jacobi(n, alpha, 0)
        rules.append(((x + 1.0) / 2.0, w / w.sum()))
    (u, wu), (v, wv), (s, ws) = rules
    U, V, S = (g.ravel() for g in np.meshgrid(u, v, s, indexing="ij"))
    W = np.einsum("i,j,k->ijk", wu, wv, ws).ravel()
    x = U
    y = V * (1.0 - U)
    z = S * (1.0 - U) * (1.0 - V)
    bary = np.column_stack([1.0 - x - y - z, x, y, z])
    return bary, W / W.sum()


# ------------------------------------------------------------------ sampling
def sample_hu(image, points):
    """HU at patient points (mm, LPS) by trilinear interpolation on the image grid.

    Works for any origin, spacing and direction (the inverse of SimpleITK's index ->
    physical map), so a volume stored as axial, sagittal or flipped slices gives the
    same values. Points beyond the outermost voxel centres take the nearest edge
    voxel's value.
    """
    import SimpleITK as sitk
    from scipy import ndimage

    arr = sitk.GetArrayFromImage(image).astype(np.float32)  # (k, j, i)
    idx = physical_to_index(image, np.asarray(points, dtype=np.float64).reshape(-1, 3))  # (N, 3): i, j, k
    return ndimage.map_coordinates(arr, idx.T[::-1], order=1, mode="nearest")


def map_material(nodes, tets, image, law: MaterialLaw, *, points_per_edge, chunk=200_000):
    """Per-element HU, apparent density and modulus of a tet mesh in the CT ``image``.

    Returns a dict of (K,) float64 arrays: ``hu`` (quadrature mean), ``density_g_cm3``
    (wet apparent, quadrature mean of the floored sample densities), ``modulus_mpa``
    (see the module doc for ``law.average``) and ``floored`` (fraction of the
    element's samples raised to the density floor).
    """
    nodes = np.asarray(nodes, dtype=np.float64)
    tets = np.asarray(tets, dtype=np.int64)
    bary, w = tet_quadrature(points_per_edge)
    out = {k: np.empty(len(tets)) for k in ("hu", "density_g_cm3", "modulus_mpa", "floored")}
    floor_hu = (law.min_density_g_cm3 * law.ash_fraction - law.intercept_g_cm3) / law.slope_g_cm3_per_hu \
        if law.slope_g_cm3_per_hu > 0 else None
    for start in range(0, len(tets), chunk):  # bounded memory on large meshes
        t = tets[start:start + chunk]
        pts = np.einsum("qv,kvd->kqd", bary, nodes[t])  # (K, Q, 3)
        hu = sample_hu(image, pts.reshape(-1, 3)).reshape(len(t), len(w)).astype(np.float64)
        rho = law.density(hu)
        sl = slice(start, start + len(t))
        out["hu"][sl] = hu @ w
        out["density_g_cm3"][sl] = rho @ w
        out["modulus_mpa"][sl] = law.modulus(rho) @ w if law.average == "modulus" else law.modulus(rho @ w)
        out["floored"][sl] = (hu <= floor_hu).astype(np.float64) @ w if floor_hu is not None else 0.0
    return out


def carry_material(density, modulus, standard_volumes, moved_volumes, law: MaterialLaw, *, conserve_mass):
    """Element material of a personalised mesh from its standard model's (same tets).

    ``conserve_mass=False`` (config ``material.conserve_mass``, false by default) keeps each
    element's density and modulus: bone density is a property of the tissue, and a kriging
    that scales a vertebra to a larger subject does not make its bone sparser. ``True`` scales the density by
    V_standard / V_personalised (each element keeps its mass) and the modulus by the
    law's ratio ``E(rho') / E(rho)``.
    """
    density = np.asarray(density, dtype=np.float64)
    modulus = np.asarray(modulus, dtype=np.float64)
    if not conserve_mass:
        return density.copy(), modulus.copy()
    v0, v1 = np.asarray(standard_volumes, dtype=np.float64), np.asarray(moved_volumes, dtype=np.float64)
    if np.any(v1 <= 0):
        raise MaterialError(f"{int((v1 <= 0).sum())} personalised tetrahedra have non-positive volume; "
                            "cannot conserve their mass")
    rho = density * v0 / v1
    return rho, modulus * law.modulus(rho) / law.modulus(density)


# ------------------------------------------------------------------ plausibility
#: what bone gives, per vertebra: median element modulus (MPa) and the largest fractions of
#: elements wholly at the density floor or at the modulus cap (docs/material-bounds.md)
PLAUSIBLE_MEDIAN_MPA = (30.0, 5000.0)
PLAUSIBLE_FLOORED, PLAUSIBLE_CAPPED = 0.10, 0.05


def implausible_material(material, law: MaterialLaw, name):
    """Warnings (strings naming ``name``) when a mapped model's moduli are unlike bone's.

    Vertebral trabecular bone is 90-540 MPa (Kopperdahl and Keaveny 1998; Morgan et al.
    2003) and the cortical shell a few GPa, so the median element lies within
    :data:`PLAUSIBLE_MEDIAN_MPA`; on real CT only the partial-volume rim reaches the
    floor (0-2.5 % of the elements of the bundled vertebrae) and no element the cap. A
    calibration or law valid key by key can still give neither: this says so.
    """
    e = np.asarray(material["modulus_mpa"], dtype=np.float64)
    if len(e) == 0:
        return []
    out, median = [], float(np.median(e))
    lo, hi = PLAUSIBLE_MEDIAN_MPA
    if not lo <= median <= hi:
        out.append(f"{name}: median element modulus {median:.4g} MPa is outside the {lo:g}-{hi:g} MPa bone gives; "
                   "check material.calibration and material.law")
    floored = float(np.mean(np.asarray(material["floored"]) >= 1.0))
    if floored > PLAUSIBLE_FLOORED:
        out.append(f"{name}: {100 * floored:.1f}% of the elements are at the density floor "
                   f"(material.min_density_g_cm3 = {law.min_density_g_cm3:g}); bone gives at most "
                   f"{100 * PLAUSIBLE_FLOORED:g}%: check material.calibration")
    if law.max_modulus_mpa is not None:
        capped = float(np.mean(e >= float(law.max_modulus_mpa) * (1 - 1e-9)))
        if capped > PLAUSIBLE_CAPPED:
            out.append(f"{name}: {100 * capped:.1f}% of the elements are at the modulus cap "
                       f"(material.max_modulus_mpa = {law.max_modulus_mpa:g}); bone gives at most "
                       f"{100 * PLAUSIBLE_CAPPED:g}%: check material.calibration and material.law")
    return out


# ------------------------------------------------------------------ binning
def bin_materials(modulus, density, volumes, *, n_bins, spacing):
    """Group elements into at most ``n_bins`` materials by modulus.

    Bin edges are equally spaced in log(E) (``spacing='log'``: the same relative step
    from the softest rim to the cortex, like a Bonemat gap proportional to E) or in E
    (``'linear'``) between the smallest and largest modulus. A bin's modulus and
    density are the volume-weighted means of its elements' (so the binned model keeps
    each bin's mass). Empty bins are dropped.

    Returns ``(material_index (K,) int64 into the table, table)`` with ``table`` a list
    of dicts ``{modulus_mpa, density_g_cm3, elements, volume_mm3, min_modulus_mpa,
    max_modulus_mpa}`` in increasing modulus.
    """
    e = np.asarray(modulus, dtype=np.float64)
    rho = np.asarray(density, dtype=np.float64)
    vol = np.asarray(volumes, dtype=np.float64)
    n_bins = int(n_bins)
    if n_bins < 1:
        raise MaterialError(f"material.bins = {n_bins}: expected an integer >= 1")
    if len(e) == 0:
        return np.zeros(0, dtype=np.int64), []
    if not np.all(np.isfinite(e)) or e.min() <= 0:
        raise MaterialError(f"moduli must be finite and positive; smallest {e.min()!r}")
    if spacing == "log":
        key, lo, hi = np.log(e), np.log(e.min()), np.log(e.max())
    elif spacing == "linear":
        key, lo, hi = e, e.min(), e.max()
    else:
        raise MaterialError(f"material.bin_spacing = {spacing!r}: expected 'log' or 'linear'")
    raw = np.zeros(len(e), dtype=np.int64) if hi <= lo else \
        np.minimum(((key - lo) / (hi - lo) * n_bins).astype(np.int64), n_bins - 1)
    used, index = np.unique(raw, return_inverse=True)
    wsum = np.bincount(index, weights=vol, minlength=len(used))
    e_bin = np.bincount(index, weights=vol * e, minlength=len(used)) / wsum
    rho_bin = np.bincount(index, weights=vol * rho, minlength=len(used)) / wsum
    count = np.bincount(index, minlength=len(used))
    e_min = np.full(len(used), np.inf)
    e_max = np.full(len(used), -np.inf)
    np.minimum.at(e_min, index, e)
    np.maximum.at(e_max, index, e)
    table = [{"modulus_mpa": float(e_bin[i]), "density_g_cm3": float(rho_bin[i]), "elements": int(count[i]),
              "volume_mm3": float(wsum[i]), "min_modulus_mpa": float(e_min[i]), "max_modulus_mpa": float(e_max[i])}
             for i in range(len(used))]
    return index.astype(np.int64), table


# ------------------------------------------------------------------ files
MATERIAL_ARRAYS = ("hu", "density_g_cm3", "modulus_mpa", "floored")


def write_material_vtu(path, nodes, tets, material):
    """The tets with their per-element material as cell arrays (ParaView colours by them)."""
    write_vtu(path, nodes, tets, cell_data={k: np.asarray(material[k], dtype=np.float64) for k in MATERIAL_ARRAYS})


def read_material_vtu(path):
    """``(nodes, tets, {array: (K,)})`` of a file written by :func:`write_material_vtu`."""
    nodes, tets = read_vtu(path)
    reader = vtkXMLUnstructuredGridReader()
    reader.SetFileName(str(path))
    reader.Update()
    cd = reader.GetOutput().GetCellData()
    arrays = {}
    for name in MATERIAL_ARRAYS:
        arr = cd.GetArray(name)
        if arr is None:
            raise MaterialError(f"{path}: no cell array {name!r}; expected a material .vtu "
                                f"with {', '.join(MATERIAL_ARRAYS)}")
        arrays[name] = vtk_to_numpy(arr).astype(np.float64)
    return nodes, tets, arrays
