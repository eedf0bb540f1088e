"""Pictures that look like 3D Slicer's 3D view: VTK offscreen rendering.

Shaded, smooth-normal surfaces under a light kit (key, fill, back and head lights, as
Slicer's views have) on Slicer's blue gradient background, orthographic cameras (equal
mm in every direction) fitted to what they show, in the anatomical views of the LPS
frame:

* ``anterior``: from the front, looking along +y; patient's left on the right, superior up;
* ``left``: from the patient's left, looking along -x; posterior on the right, superior up;
* ``superior``: from above, looking along -z; anterior up, patient's right on the right.

The offscreen back end is VTK's EGL window (``vtkEGLRenderWindow``) on Mesa's software
driver (Debian ``libegl1``, ``libegl-mesa0``, ``libgl1-mesa-dri``; ``.ci/run`` installs
them): no X server or GPU needed. The PyPI VTK wheel chooses it by itself when there is
no display; :func:`_window` asks for it directly so no X connection is tried first.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from vtkmodules.vtkFiltersCore import vtkPolyDataNormals
from vtkmodules.vtkFiltersSources import vtkSphereSource
from vtkmodules.vtkIOImage import vtkPNGWriter

from vertebraflow.anatomy import sorted_levels
from vertebraflow.geometry.mesh import from_polydata, to_polydata
from vertebraflow.io import atomic_output

#: Slicer's 3D view background (top, bottom) and its default model colour.
BACKGROUND = ((0.7568627, 0.7647059, 0.9098039), (0.4549020, 0.4705882, 0.7450980))
BONE = (0.945, 0.839, 0.569)
#: one colour per level (cranial first); soft, distinct on the blue background
PALETTE = [(0.945, 0.839, 0.569), (0.565, 0.776, 0.580), (0.910, 0.612, 0.545), (0.561, 0.702, 0.859),
           (0.851, 0.659, 0.839), (0.600, 0.820, 0.820), (0.929, 0.737, 0.451), (0.757, 0.757, 0.600)]
#: intervertebral discs: near white (cartilage), apart from every level's colour
DISC_COLOUR = (0.93, 0.94, 0.97)

VIEWS = {  # direction of projection, view up, label
    "anterior": ((0.0, 1.0, 0.0), (0.0, 0.0, 1.0), "Anterior"),
    "left": ((-1.0, 0.0, 0.0), (0.0, 0.0, 1.0), "Left lateral"),
    "superior": ((0.0, 0.0, -1.0), (0.0, -1.0, 0.0), "Superior (axial)"),
}


def _axes(view):
    d, up, _ = VIEWS[view]
    d, up = np.asarray(d, dtype=np.float64), np.asarray(up, dtype=np.float64)
    return d, up, np.cross(d, up)  # right = direction x up


def _window(width, height):
    try:  # EGL directly: no failed X connection first
        from vtkmodules.vtkRenderingOpenGL2 import vtkEGLRenderWindow as Window
    except ImportError:  # a VTK build without EGL: the default (X, or OSMesa) window
        from vtkmodules.vtkRenderingCore import vtkRenderWindow as Window
    import vtkmodules.vtkRenderingFreeType  # noqa: F401  (text)
    import vtkmodules.vtkRenderingOpenGL2  # noqa: F401  (the OpenGL back end)

    win = Window()
    win.SetOffScreenRendering(1)
    win.SetSize(int(width), int(height))
    win.SetMultiSamples(0)  # FXAA per renderer instead: MSAA is slow on Mesa's llvmpipe (docs/tuning.md)
    return win


def _polydata(vertices, faces):
    normals = vtkPolyDataNormals()
    normals.SetInputData(to_polydata(vertices, faces))
    normals.SplittingOff()  # smooth shading across the whole surface, as Slicer's models
    normals.ConsistencyOff()  # faces are already outward
    normals.Update()
    return normals.GetOutput()


def _surface_actor(pd, colour, edges=False):
    from vtkmodules.vtkRenderingCore import vtkActor, vtkPolyDataMapper

    mapper = vtkPolyDataMapper()
    mapper.SetInputData(pd)
    actor = vtkActor()
    actor.SetMapper(mapper)
    prop = actor.GetProperty()
    prop.SetColor(*colour)
    prop.SetInterpolationToGouraud()
    prop.SetAmbient(0.08)
    prop.SetDiffuse(0.9)
    prop.SetSpecular(0.15)
    prop.SetSpecularPower(25)
    if edges:
        prop.EdgeVisibilityOn()
        prop.SetEdgeColor(0.35, 0.30, 0.20)
        prop.SetLineWidth(1.0)
    return actor


def _points_actor(points, radius, colour=(0.85, 0.1, 0.1)):
    sphere = vtkSphereSource()
    sphere.SetRadius(radius)
    sphere.SetThetaResolution(16)
    sphere.SetPhiResolution(12)
    sphere.Update()
    sv, sf = from_polydata(sphere.GetOutput())
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    v = np.concatenate([sv + p for p in pts])
    f = np.concatenate([sf + i * len(sv) for i in range(len(pts))])
    actor = _surface_actor(_polydata(v, f), colour)
    actor.GetProperty().SetSpecular(0.4)
    return actor


def _text(text, x, y, size, colour=(0.05, 0.05, 0.1), bold=False, justify="left", normalized=True):
    from vtkmodules.vtkRenderingCore import vtkTextActor

    actor = vtkTextActor()
    actor.SetInput(text)
    prop = actor.GetTextProperty()
    prop.SetFontSize(int(size))
    prop.SetColor(*colour)
    prop.SetBold(bold)
    prop.SetFontFamilyToArial()
    prop.SetJustification({"left": 0, "center": 1, "right": 2}[justify])
    prop.SetVerticalJustificationToCentered()
    coord = actor.GetPositionCoordinate()
    coord.SetCoordinateSystemToNormalizedViewport() if normalized else coord.SetCoordinateSystemToViewport()
    coord.SetValue(float(x), float(y))
    return actor


def _extent(points, view):
    """(right_min, right_max, up_min, up_max) of points projected in a view (mm)."""
    _, up, right = _axes(view)
    r, u = points @ right, points @ up
    return r.min(), r.max(), u.min(), u.max()


def _add_view(win, viewport, items, view, extent, margin_px=(0, 0, 0, 0), label=None, labels=()):
    """One orthographic panel. ``items``: actors; ``extent``: the (right, up) box to fit;
    ``labels``: (text, world point, colour) placed to the right of that point."""
    from vtkmodules.vtkRenderingCore import vtkLightKit, vtkRenderer

    ren = vtkRenderer()
    ren.SetViewport(*viewport)
    ren.UseFXAAOn()
    ren.GradientBackgroundOn()
    ren.SetBackground(*BACKGROUND[1])
    ren.SetBackground2(*BACKGROUND[0])
    for a in items:
        ren.AddActor(a)
    kit = vtkLightKit()
    kit.AddLightsToRenderer(ren)
    d, up, right = _axes(view)
    r0, r1, u0, u1 = extent
    W, H = win.GetSize()
    vw = (viewport[2] - viewport[0]) * W - margin_px[0] - margin_px[1]
    vh = (viewport[3] - viewport[1]) * H - margin_px[2] - margin_px[3]
    mm_per_px = max((r1 - r0) / max(vw, 1), (u1 - u0) / max(vh, 1))
    # centre of the drawable area, shifted for asymmetric margins (left/right, bottom/top)
    cr = 0.5 * (r0 + r1) + 0.5 * (margin_px[1] - margin_px[0]) * mm_per_px
    cu = 0.5 * (u0 + u1) + 0.5 * (margin_px[3] - margin_px[2]) * mm_per_px
    depth_centre = np.mean([a.GetCenter() for a in items], axis=0) @ d if items else 0.0
    focal = cr * right + cu * up + depth_centre * d
    cam = ren.GetActiveCamera()
    cam.ParallelProjectionOn()
    cam.SetFocalPoint(*focal)
    cam.SetPosition(*(focal - 1000.0 * d))
    cam.SetViewUp(*up)
    cam.SetParallelScale(0.5 * (viewport[3] - viewport[1]) * H * mm_per_px)
    ren.ResetCameraClippingRange()
    if label:
        ren.AddViewProp(_text(label, 0.03, 0.95, 15, bold=True))
    for text, point, colour in labels:
        p = np.asarray(point, dtype=np.float64)
        x = (p @ right - cr) / mm_per_px + 0.5 * (viewport[2] - viewport[0]) * W
        y = (p @ up - cu) / mm_per_px + 0.5 * (viewport[3] - viewport[1]) * H
        ren.AddViewProp(_text(text, x, y, 20, colour=colour, bold=True, normalized=False))
    win.AddRenderer(ren)
    return ren


def _write_png(win, path):
    from vtkmodules.vtkRenderingCore import vtkWindowToImageFilter

    win.Render()
    grab = vtkWindowToImageFilter()
    grab.SetInput(win)
    grab.ReadFrontBufferOff()
    grab.Update()
    with atomic_output(path) as tmp:
        writer = vtkPNGWriter()
        writer.SetFileName(str(tmp))
        writer.SetInputConnection(grab.GetOutputPort())
        writer.Write()
        if not Path(tmp).is_file() or Path(tmp).stat().st_size == 0:
            raise OSError(f"vtkPNGWriter could not write {path}")
    win.Finalize()
    return Path(path)


def _title_band(win, height_frac, title, subtitle=None):
    from vtkmodules.vtkRenderingCore import vtkRenderer

    ren = vtkRenderer()
    ren.SetViewport(0.0, 1.0 - height_frac, 1.0, 1.0)
    ren.SetBackground(0.96, 0.96, 0.97)
    ren.AddViewProp(_text(title, 0.5, 0.62 if subtitle else 0.5, 20, bold=True, justify="center"))
    if subtitle:
        ren.AddViewProp(_text(subtitle, 0.5, 0.22, 14, colour=(0.25, 0.25, 0.3), justify="center"))
    win.AddRenderer(ren)


def render_models(models, path, title, views=("anterior", "left", "superior"), width=1500, column_px=None):
    """Standard model pictures: one column per model, one row per view.

    ``models``: ``{name: (vertices, faces)}`` (e.g. marching cubes, CDT boundary,
    decimated); a name containing ``decimated`` is drawn with its edges. Every panel
    uses the same mm per pixel in its row and is fitted to the largest model.
    """
    names = list(models)
    ncol = len(names)
    pts = np.concatenate([np.asarray(v, dtype=np.float64) for v, _ in models.values()])
    col_w = column_px or width / ncol
    ext = {view: _extent(pts, view) for view in views}
    pad = 0.06
    row_h = {view: col_w * (1 + pad) * (e[3] - e[2]) / max(e[1] - e[0], 1e-9) for view, e in ext.items()}
    row_h = {k: max(v, 0.45 * col_w) for k, v in row_h.items()}
    title_px = 70
    height = int(round(sum(row_h.values()) + title_px))
    win = _window(int(round(col_w * ncol)), height)
    _title_band(win, title_px / height, title, "LPS patient mm; orthographic, equal scale in each row")
    pds = {n: _polydata(*models[n]) for n in names}
    y = height - title_px
    for view in views:
        y0 = y - row_h[view]
        e = ext[view]
        for c, n in enumerate(names):
            actor = _surface_actor(pds[n], BONE, edges="decimated" in n.lower())
            margin = 0.5 * pad * col_w
            _add_view(win, (c / ncol, y0 / height, (c + 1) / ncol, y / height), [actor], view, e,
                      margin_px=(margin, margin, margin, margin + 26),
                      label=f"{n} \u2013 {VIEWS[view][2]}")
        y = y0
    return _write_png(win, path)


def render_spine(meshes_by_level, path, title, landmarks_by_level=None, height=1100,
                 views=("anterior", "left", "superior"), discs=None):
    """A subject's spine: anterior, left lateral and superior views side by side at one
    scale, each vertebra in its own colour with its level written beside it, and the
    control points as red spheres; ``discs`` (``{name: (vertices, faces)}``, optional)
    drawn in :data:`DISC_COLOUR`, unlabelled."""
    try:
        levels = sorted_levels(meshes_by_level)
    except ValueError:
        levels = list(meshes_by_level)
    colours = {lv: PALETTE[i % len(PALETTE)] for i, lv in enumerate(levels)}
    pts = [np.asarray(meshes_by_level[lv][0], dtype=np.float64) for lv in levels]
    lm = []
    if landmarks_by_level:
        lm = [np.asarray(p, dtype=np.float64) for lv in landmarks_by_level
              for p in landmarks_by_level[lv].values()]
    allp = np.concatenate(pts + ([np.array(lm)] if lm else []))
    ext = {view: _extent(allp, view) for view in views}
    title_px, pad_px, label_px = 70, 24, 70
    up_max = max(e[3] - e[2] for e in ext.values())
    scale = (height - title_px - 2 * pad_px - 20) / up_max  # px per mm, the same in every panel
    widths = [(ext[v][1] - ext[v][0]) * scale + 2 * pad_px + (label_px if v != "superior" else 0) for v in views]
    width = int(round(sum(widths)))
    win = _window(width, height)
    _title_band(win, title_px / height, title, "LPS patient mm; orthographic, one scale in all views"
                + ("; red: control points" if lm else "") + ("; white: intervertebral discs" if discs else ""))
    pds = {lv: _polydata(*meshes_by_level[lv]) for lv in levels}
    radius = max(1.0, 0.012 * up_max)
    x = 0.0
    for view, w in zip(views, widths):
        actors = [_surface_actor(pds[lv], colours[lv]) for lv in levels]
        actors += [_surface_actor(_polydata(*m), DISC_COLOUR) for m in (discs or {}).values()]
        if lm:
            actors.append(_points_actor(np.array(lm), radius))
        labels = []
        if view != "superior":  # one column of labels right of the spine, each at its vertebra's height
            _, up, right = _axes(view)
            column = ext[view][1] + 0.02 * up_max
            for lv, p in zip(levels, pts):
                labels.append((lv, right * column + up * np.median(p @ up), (0.08, 0.08, 0.12)))
        e = ext[view]
        # the same scale in every panel: stretch the up extent to this panel's height
        vh = height - title_px - 2 * pad_px - 20
        r0, r1, u0, u1 = e
        cu = 0.5 * (u0 + u1)
        e = (r0, r1, cu - 0.5 * vh / scale, cu + 0.5 * vh / scale)
        _add_view(win, (x / width, 0.0, (x + w) / width, (height - title_px) / height), actors, view, e,
                  margin_px=(pad_px, pad_px + (label_px if view != "superior" else 0), pad_px, pad_px + 20),
                  label=VIEWS[view][2], labels=labels)
        x += w
    return _write_png(win, path)
