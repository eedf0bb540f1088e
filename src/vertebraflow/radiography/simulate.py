"""Simulated radiograph pairs: the views of a frontal (PA) and a lateral (left lateral)
exposure about an isocentre, and annotations made by projecting known points (exact or
with seeded Gaussian pixel noise). Used by ``tools/make_radiograph_demo.py``, the
accuracy benchmark and the tests."""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from vertebraflow.radiography.dicom_dx import BEAM
from vertebraflow.radiography.geometry import EosView, ProjectiveView, cone_beam_matrix

#: Source to isocentre and to detector (mm), detector pixel (mm) and image size (rows, columns).
SOURCE_TO_ISOCENTER_MM, SOURCE_TO_DETECTOR_MM = 1000.0, 1300.0
PIXEL_MM = 0.6
SHAPE = (520, 440)


def view_geometry(position, isocenter_mm, shape=SHAPE, pixel_mm=PIXEL_MM, source_to_isocenter_mm=None):
    """The parameters (EosView keywords) of a view position ("PA", "LL", ...) about an isocentre."""
    return {"isocenter_mm": [float(x) for x in isocenter_mm], "direction": [float(x) for x in BEAM[position]],
            "up": [0.0, 0.0, 1.0],
            "source_to_isocenter_mm": source_to_isocenter_mm or SOURCE_TO_ISOCENTER_MM,
            "source_to_detector_mm": SOURCE_TO_DETECTOR_MM, "pixel_spacing_mm": [pixel_mm, pixel_mm],
            "isocenter_pixel": [(shape[1] - 1) / 2, (shape[0] - 1) / 2]}


def rotated(geometry, degrees, axis=(0, 0, 1)):
    """The geometry with its beam rotated by ``degrees`` about ``axis`` through the isocentre."""
    rot = Rotation.from_rotvec(np.radians(degrees) * np.asarray(axis, float))
    return geometry | {"direction": rot.apply(geometry["direction"]).tolist(), "up": rot.apply(geometry["up"]).tolist()}


def make_view(model, geometry):
    if model == "eos":
        return EosView(**geometry)
    return ProjectiveView(cone_beam_matrix(**geometry))


def geometry_json(model, geometries):
    """The geometry JSON content of a pair: ``{"frontal": VIEW, "lateral": VIEW}``."""
    if model == "eos":
        return {name: {"model": "eos", **g} for name, g in geometries.items()}
    return {name: {"model": "projective", "matrix": cone_beam_matrix(**g).tolist()} for name, g in geometries.items()}


def annotate(views, points, noise_px=0.0, rng=None, omit=()):
    """Annotation rows ``level,landmark,view,u,v,sigma_px`` of ``{level: {landmark: xyz}}``.

    ``omit``: (view, landmark) pairs left unmarked (hidden in that view)."""
    rows = []
    for level, pts in points.items():
        for landmark, xyz in pts.items():
            for name, view in views.items():
                if (name, landmark) in omit:
                    continue
                uv = view.project(np.asarray(xyz, float))[0]
                if noise_px:
                    uv = uv + rng.normal(0.0, noise_px, 2)
                rows.append({"level": level, "landmark": landmark, "view": name, "u": float(uv[0]),
                             "v": float(uv[1]), "sigma_px": noise_px or 1.0})
    return rows
