"""The renderings (VTK offscreen) and the interactive viewers, the latter in a real
headless Chromium (Debian's, installed by .ci/run): no console output but the page's
ready line, and a canvas that shows the meshes."""
from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from vertebraflow.views import render

from vertebraflow.views import viewer

from test_material import ball_tets

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
needs_chromium = pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed (.ci/run installs it with apt)")


def chromium(page: Path, png: Path, profile: Path, size=(1200, 800)):
    """Load ``page`` headless (SwiftShader WebGL), screenshot it; return its console lines."""
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
           "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run",
           "--disable-quic", "--disable-default-apps", f"--user-data-dir={profile}", "--enable-logging=stderr",
           "--v=0", f"--window-size={size[0]},{size[1]}", "--virtual-time-budget=20000", f"--screenshot={png}",
           page.resolve().as_uri()]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert png.is_file(), f"no screenshot (exit {res.returncode}):\n{res.stderr[-3000:]}"
    return [line for line in res.stderr.splitlines() if ":CONSOLE" in line]


def coloured_fraction(png, box=None):
    """Fraction of pixels that are neither the blue-grey background nor the grey panel:
    the meshes (warm bone colours) and the red control points (r clearly above b)."""
    a = np.asarray(Image.open(png).convert("RGB"), dtype=np.int32)
    if box is not None:
        a = a[box[1]:box[3], box[0]:box[2]]
    return float(((a[..., 0] - a[..., 2]) > 25).mean())


def two_balls(tmp_path):
    n1, t1 = ball_tets((0.0, 0.0, 0.0))
    n2, t2 = ball_tets((0.0, 0.0, 30.0), radius=10.0)
    from vertebraflow.geometry.tets import boundary_surface

    return {"L1": boundary_surface(n1, t1), "L2": boundary_surface(n2, t2)}


# ------------------------------------------------------------------ renderings
def test_render_models_fills_every_panel(tmp_path):
    models = {"marching cubes": two_balls(tmp_path)["L1"], "decimated": two_balls(tmp_path)["L2"]}
    png = render.render_models(models, tmp_path / "models.png", title="test")
    a = Image.open(png)
    w, h = a.size
    assert w == 1500
    rows = [(70, 70 + (h - 70) // 3)]  # the anterior row, below the 70 px title band
    for c in range(2):
        box = (c * w // 2, rows[0][0], (c + 1) * w // 2, rows[0][1])
        assert coloured_fraction(png, box) > 0.15, c  # a ball fills its panel, not a corner of it


@pytest.mark.slow
@pytest.mark.parametrize("level", ["L3", "T12"])
def test_models_png_shows_three_models_in_three_views(workflow_run, level):
    png = workflow_run / "results" / "standard" / level / "models.png"
    img = np.asarray(Image.open(png).convert("RGB"), dtype=np.int32)
    h, w, _ = img.shape
    bone = (img[..., 0] - img[..., 2]) > 25
    body = bone[70:]
    rows = np.flatnonzero(body.any(axis=1))
    cols = np.flatnonzero(body.any(axis=0))
    # the models fill the frame: bone from near the left edge to near the right edge, top to bottom
    assert cols.min() < 0.05 * w and cols.max() > 0.95 * w, (cols.min(), cols.max(), w)
    assert rows.max() - rows.min() > 0.85 * (h - 70)
    for c in range(3):
        assert body[:, c * w // 3:(c + 1) * w // 3].mean() > 0.2, c


@pytest.mark.slow
def test_spine_png_colours_each_level(workflow_run):
    png = workflow_run / "results" / "subjects" / "scoliosis_demo" / "spine.png"
    img = np.asarray(Image.open(png).convert("RGB"), dtype=np.float64) / 255
    for colour in render.PALETTE[:5]:  # the five levels' colours appear (shaded) in the picture
        c = np.asarray(colour)
        cosine = (img @ c) / np.maximum(np.linalg.norm(img, axis=2) * np.linalg.norm(c), 1e-9)
        assert (cosine > 0.9995).mean() > 0.002, colour
    assert Image.open(png).size[1] == 1100


# ------------------------------------------------------------------ viewers
@pytest.mark.slow
@needs_chromium
def test_viewer_page_renders_in_chromium(tmp_path):
    meshes = [{"name": lv, "vertices": v, "faces": f} for lv, (v, f) in two_balls(tmp_path).items()]
    points = [{"group": "L1", "name": "a", "position": (0.0, -12.0, 0.0)}]
    page = viewer.write_viewer(tmp_path / "viewer.html", "two balls <test>", meshes, points)
    text = page.read_text()
    assert "<script src" not in text and "http" not in text.split("const DATA")[0].split("<script>/*")[0]
    console = chromium(page, tmp_path / "shot.png", tmp_path / "profile")
    assert any("VIEWER_READY meshes=2 points=1" in line for line in console), console
    assert [line for line in console if "VIEWER_READY" not in line] == []
    assert coloured_fraction(tmp_path / "shot.png", (350, 0, 1200, 800)) > 0.05


@needs_chromium
def test_broken_viewer_is_caught(tmp_path):
    """The same check fails on a page whose script breaks (so it can fail)."""
    meshes = [{"name": lv, "vertices": v, "faces": f} for lv, (v, f) in two_balls(tmp_path).items()]
    page = viewer.write_viewer(tmp_path / "viewer.html", "broken", meshes)
    page.write_text(page.read_text().replace("const DATA = ", "const DATA = undefinedThing || "))
    console = chromium(page, tmp_path / "shot.png", tmp_path / "profile")
    assert not any("VIEWER_READY" in line for line in console)
    assert any("undefinedThing is not defined" in line for line in console), console
    assert coloured_fraction(tmp_path / "shot.png", (350, 0, 1200, 800)) < 0.01


@needs_chromium
@pytest.mark.slow
@pytest.mark.parametrize("which", ["standard/L3", "subjects/scoliosis_demo"])
def test_workflow_viewers_render_in_chromium(workflow_run, tmp_path, which):
    page = workflow_run / "results" / which / "viewer.html"
    n = 3 if which.startswith("standard") else 5
    console = chromium(page, tmp_path / "shot.png", tmp_path / "profile")
    assert any(f"VIEWER_READY meshes={n} " in line for line in console), console
    assert [line for line in console if "VIEWER_READY" not in line] == []
    assert coloured_fraction(tmp_path / "shot.png", (350, 0, 1200, 800)) > 0.05
    assert re.search(r"three\.js r187", page.read_text()[:20000])


@pytest.mark.slow
def test_report_links_the_viewers(workflow_run, tmp_path):
    from conftest import snakemake

    snakemake(workflow_run, "--report", str(tmp_path / "report.html"))
    text = (tmp_path / "report.html").read_text(errors="ignore")
    assert "viewer.html" in text and "3D viewers" in text
    assert "materials.tsv" in text
