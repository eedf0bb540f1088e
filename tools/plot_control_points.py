"""Figures of docs/personalisation.md: control points on a standard model, error map.

    .venv/bin/python tools/plot_control_points.py          (after a workflow run)

writes docs/control_points.png (the six and the extended points on L3's marching-cubes
surface, front, side and top views) and copies results/tables/personalisation_accuracy.png
to docs/personalisation_error_map.png.
"""
from __future__ import annotations

import shutil
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

import numpy as np  # noqa: E402

from vertebraflow.io import read_ply  # noqa: E402
from vertebraflow.anatomy import CONTROL_POINTS  # noqa: E402
from vertebraflow.io.control_points import read_points  # noqa: E402


def main(level="L3"):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    v, f = read_ply(REPO / "results" / "standard" / level / "mc.ply")
    pts = read_points(REPO / "results" / "standard" / level / "landmarks.csv")
    fig = Figure(figsize=(15, 5.4), dpi=100)
    FigureCanvasAgg(fig)
    views = [("front (from anterior)", 0, 2, 1, False), ("side (from the patient's left)", 1, 2, 0, True),
             ("top (from above)", 0, 1, 2, False)]
    for k, (title, i, j, depth, flip) in enumerate(views):
        ax = fig.add_subplot(1, 3, k + 1)
        order = np.argsort(v[:, depth] * (1 if not flip else -1))
        ax.scatter(v[order, i], v[order, j], s=0.2, c=v[order, depth], cmap="Greys", alpha=0.5)
        for name, p in pts.items():
            six = name in CONTROL_POINTS
            ax.scatter(p[i], p[j], s=40 if six else 18, c="tab:red" if six else "tab:blue", zorder=3)
            if six or k == 2:
                ax.annotate(name.replace("endplate_", "ep_").replace("_process", ""), (p[i], p[j]), fontsize=6,
                            xytext=(3, 3), textcoords="offset points")
        ax.set_aspect("equal")
        if flip:
            ax.invert_xaxis()
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("xyz"[i] + " (mm, LPS)")
        ax.set_ylabel("xyz"[j] + " (mm, LPS)")
    fig.suptitle(f"{level}: the six stereo-radiographic control points (red) and the extended set (blue)")
    fig.tight_layout()
    out = REPO / "docs" / "control_points.png"
    fig.savefig(out)
    shutil.copy(REPO / "results" / "tables" / "personalisation_accuracy.png", REPO / "docs" / "personalisation_error_map.png")
    print(f"wrote {out} and docs/personalisation_error_map.png")


if __name__ == "__main__":
    main()
