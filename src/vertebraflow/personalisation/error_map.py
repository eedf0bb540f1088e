"""Picture: a personalised vertebra coloured by its distance to the real one (front and side views)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from vertebraflow.geometry.mesh import face_normals
from vertebraflow.io import atomic_output


def render_error_map(vertices, faces, distance_mm, path, title="", vmax_mm=None, dpi=110):
    """PNG of a surface coloured per face by ``distance_mm`` (per vertex, mm), with a colour bar.

    Orthographic front view (from anterior, patient's left on the right) and side view
    (from the patient's left), flat shading, matplotlib's Agg canvas (headless).
    Written atomically.
    """
    import matplotlib
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    d = np.asarray(distance_mm, dtype=np.float64)[f].mean(axis=1)
    vmax = float(vmax_mm) if vmax_mm is not None else max(float(np.percentile(d, 99)), 1e-6)
    cmap = matplotlib.colormaps["viridis"]
    norm = matplotlib.colors.Normalize(0.0, vmax)
    tri = v[f]
    n = face_normals(v, f, unit=True)
    lo, hi = v.min(axis=0), v.max(axis=0)
    centre, half = 0.5 * (lo + hi), 0.55 * (hi - lo).max()

    fig = Figure(figsize=(10, 5.0), dpi=dpi)
    FigureCanvasAgg(fig)
    views = [("front (from anterior)", -90.0, np.array([0.3, -1.0, 0.4])),
             ("side (from the patient's left)", 0.0, np.array([1.0, -0.3, 0.4]))]
    for k, (name, azim, light) in enumerate(views):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        shade = 0.45 + 0.55 * np.abs(n @ (light / np.linalg.norm(light)))
        colours = cmap(norm(d))[:, :3] * shade[:, None]
        ax.add_collection3d(Poly3DCollection(tri, facecolors=np.clip(colours, 0, 1), edgecolors="none"))
        ax.set_proj_type("ortho")
        ax.view_init(elev=0.0, azim=azim)
        for setter, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre):
            setter(c - half, c + half)
        ax.set_box_aspect((1, 1, 1), zoom=1.5)
        ax.set_axis_off()
        ax.set_title(name, fontsize=10)
    fig.subplots_adjust(left=0.0, right=0.86, bottom=0.02, top=0.9, wspace=0.0)
    bar = fig.colorbar(matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap), ax=fig.axes, shrink=0.7,
                       pad=0.02, extend="max")
    bar.set_label("distance to the real vertebra (mm)")
    fig.suptitle(title, fontsize=11)
    path = Path(path)
    with atomic_output(path) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi)
    return path
