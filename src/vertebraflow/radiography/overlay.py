"""The overlay picture of a radiograph subject: each radiograph with the personalised
vertebrae's projected outlines (silhouettes of their projected surfaces), the annotated
points (circles) and the reconstructed points reprojected (crosses)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from PIL import Image
from skimage.draw import polygon
from skimage.measure import find_contours

from vertebraflow.io.files import atomic_output, read_ply
from vertebraflow.radiography.annotations import VIEWS, read_annotations
from vertebraflow.radiography.dicom_dx import read_pixels


def read_image(path):
    """A radiograph as a float array: DICOM (any file pydicom reads) or an image file (PNG...)."""
    path = Path(path)
    if path.suffix.lower() in (".png", ".jpg", ".jpeg", ".tif", ".tiff"):
        return np.asarray(Image.open(path).convert("L"), float)
    return read_pixels(path)


def silhouette(view, vertices, faces):
    """Outlines (list of (K, 2) arrays of u, v) of a mesh's projection on an image."""
    uv = view.project(vertices)
    lo = np.floor(uv.min(0)).astype(int) - 2
    hi = np.ceil(uv.max(0)).astype(int) + 3
    mask = np.zeros((hi[1] - lo[1], hi[0] - lo[0]), bool)
    local = uv - lo
    for tri in faces:
        rr, cc = polygon(local[tri, 1], local[tri, 0], mask.shape)
        mask[rr, cc] = True
    return [c[:, ::-1] + lo for c in find_contours(mask.astype(float), 0.5)]


def overlay(table, annotations, views, images, meshes, out_png, title=""):
    """Write the picture: one panel per view (``images``: {view: array or None}; ``meshes``:
    {level: (vertices, faces)} of the personalised vertebrae)."""
    df = pd.read_csv(table, sep="\t")
    marks = read_annotations(annotations, default_sigma_px=None)   # the picture draws positions, no sigma
    fig = Figure(figsize=(12, 7.5), dpi=110)
    for k, name in enumerate(VIEWS):
        ax = fig.add_subplot(1, 2, k + 1)
        view, image = views[name], images.get(name)
        if image is not None:
            body = image[image > 0] if (image > 0).any() else image.ravel()
            lo, hi = np.percentile(body, [5, 99.8])  # window on the body, bone bright
            ax.imshow(np.clip((image - lo) / (hi - lo + 1e-12), 0, 1) ** 2, cmap="gray", interpolation="bilinear")
        for i, (level, (v, f)) in enumerate(meshes.items()):
            for line in silhouette(view, v, f):
                ax.plot(line[:, 0], line[:, 1], color=("tab:cyan", "tab:green")[i % 2], lw=0.8)
        ann = np.array([m[name]["uv"] for m in marks.values() if name in m]).reshape(-1, 2)
        rep = view.project(df[["x", "y", "z"]].to_numpy(float))
        single = df["views"].astype(str).ne("frontal+lateral").to_numpy()
        ax.scatter(ann[:, 0], ann[:, 1], s=22, facecolors="none", edgecolors="yellow", lw=0.8, label="annotated")
        ax.scatter(rep[~single, 0], rep[~single, 1], s=14, marker="x", color="red", lw=0.8, label="reconstructed")
        if single.any():
            ax.scatter(rep[single, 0], rep[single, 1], s=18, marker="+", color="magenta", lw=0.9,
                       label="single-view")
        if image is None:
            ax.invert_yaxis()
        ax.set_aspect("equal")
        ax.set_title(f"{name}: outlines of the personalised vertebrae")
        ax.legend(loc="lower right", fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    with atomic_output(out_png) as tmp:
        FigureCanvasAgg(fig).print_png(str(tmp))


def subject_overlay(subject, row, table, vertebrae_dir, levels, out_png, views):
    """The rule's entry: the personalised decimated meshes of ``levels`` over the row's images."""
    images = {name: read_image(row[name]) if name in row else None for name in VIEWS}
    meshes = {lv: read_ply(Path(vertebrae_dir) / f"{lv}_decimated.ply") for lv in levels}
    df = pd.read_csv(table, sep="\t")
    two = df["views"].eq("frontal+lateral")
    title = (f"{subject}: {len(df)} points ({int(two.sum())} two-view), reprojection error "
             f"frontal {df.loc[two, 'reprojection_frontal_px'].mean():.2f} px, lateral "
             f"{df.loc[two, 'reprojection_lateral_px'].mean():.2f} px (mean)")
    overlay(table, row["annotations"], views, images, meshes, out_png, title)
