"""Stiffness, apparent modulus and a strength estimate from one linear compression solution.

Strength criterion (a linear-solution criterion of the Pistoia type): the load at which a
set fraction of the bone's volume (config ``virtual_test.critical_fraction``, 2 % by
default, Pistoia et al. 2002, Bone 30:842, who used 2 % of the bone tissue beyond 0.7 %
strain for the distal radius) exceeds its yield strain. Here the strain is the element's
principal strain against the apparent yield strains of vertebral trabecular bone (config
``virtual_test.yield_strain_*``, by default 0.77 % in compression and 0.70 % in tension:
Morgan and Keaveny 2001, J Biomech 34:569), which do not depend on density, so one
threshold serves every element. The solution is linear: every strain scales with the
load, element ``e`` yields at ``F / r_e`` with ``r_e`` = its largest
strain-to-yield ratio at the solved load ``F``, and the strength is ``F / r*`` with
``r*`` the ratio that the chosen volume fraction reaches or exceeds.
"""
from __future__ import annotations

import numpy as np


def principal_strains(tensors):
    """(K, 3) principal strains, ascending (most compressive first), of (K, 3, 3) tensors."""
    return np.linalg.eigvalsh(np.asarray(tensors, dtype=np.float64))


def yield_ratio(tensors, yield_compression, yield_tension):
    """Per element: max(-e_min / yield_compression, e_max / yield_tension), >= 0."""
    p = principal_strains(tensors)
    return np.maximum(np.maximum(-p[:, 0] / yield_compression, p[:, 2] / yield_tension), 0.0)


def strength(force_n, ratio, volumes, fraction):
    """The load at which ``fraction`` of the volume has ``ratio * load / force_n >= 1``."""
    ratio = np.asarray(ratio, dtype=np.float64)
    volumes = np.asarray(volumes, dtype=np.float64)
    if not 0 < fraction < 1:
        raise ValueError(f"virtual_test.critical_fraction = {fraction}: expected in (0, 1)")
    order = np.argsort(-ratio)
    cum = np.cumsum(volumes[order]) / volumes.sum()
    k = int(np.searchsorted(cum, fraction))
    r = ratio[order][min(k, len(order) - 1)]
    if r <= 0:
        raise ValueError("no element strains: the solution carries no load")
    return float(force_n / r)


def summarise(force_vector, superior, displacement_mm, tensors, volumes, body, height_mm, *,
              yield_compression, yield_tension, fraction):
    """Stiffness (N/mm), strength (N), apparent modulus (MPa) and the strain figures.

    ``force_vector``: total reaction (N) on the displaced (superior) plate; ``tensors``
    and ``volumes``: every element's; ``body``: indices of the body's elements, over
    which the strength criterion and the apparent modulus are taken.
    """
    force = -float(np.asarray(force_vector) @ np.asarray(superior))
    if force <= 0:
        raise ValueError(f"the superior plate's reaction along -superior is {force:.4g} N; expected compression")
    stiffness = force / float(displacement_mm)
    ratio = yield_ratio(tensors[body], yield_compression, yield_tension)
    area = float(np.sum(volumes[body])) / height_mm  # mean cross-section of the body
    p = principal_strains(tensors[body])
    return {"force_n": force, "stiffness_n_per_mm": stiffness,
            "strength_n": strength(force, ratio, volumes[body], fraction),
            "apparent_modulus_mpa": stiffness * height_mm / area, "height_mm": height_mm,
            "mean_area_mm2": area, "min_principal_strain_p1": float(np.percentile(p[:, 0], 1)),
            "nominal_strain": float(displacement_mm) / height_mm}
