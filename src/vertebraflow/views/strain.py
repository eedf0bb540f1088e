"""Strain pictures of a virtual test: the vertebra's surface coloured by an element value
(e.g. the minimum principal strain), VTK offscreen as :mod:`.render`'s pictures."""
from __future__ import annotations

import numpy as np
from vtkmodules.util.numpy_support import numpy_to_vtk
from vtkmodules.vtkCommonCore import vtkLookupTable

from vertebraflow.views.render import VIEWS, _add_view, _extent, _polydata, _title_band, _window, _write_png


def _lookup(lo, hi):
    lut = vtkLookupTable()
    lut.SetTableRange(lo, hi)
    lut.SetHueRange(0.0, 0.667)  # red (most compressive) -> blue
    lut.SetNumberOfTableValues(256)
    lut.Build()
    return lut


def _coloured_actor(vertices, faces, values, lut):
    from vtkmodules.vtkRenderingCore import vtkActor, vtkPolyDataMapper

    pd = _polydata(vertices, faces)
    arr = numpy_to_vtk(np.ascontiguousarray(values, dtype=np.float64), deep=True)
    arr.SetName("value")
    pd.GetCellData().SetScalars(arr)
    mapper = vtkPolyDataMapper()
    mapper.SetInputData(pd)
    mapper.SetLookupTable(lut)
    mapper.SetScalarModeToUseCellData()
    mapper.UseLookupTableScalarRangeOn()
    actor = vtkActor()
    actor.SetMapper(mapper)
    actor.GetProperty().SetAmbient(0.15)
    actor.GetProperty().SetDiffuse(0.85)
    return actor


def render_strain(vertices, faces, face_values, path, title, subtitle, value_range, label="strain",
                  views=("anterior", "left", "superior"), column_px=520):
    """One panel per view of the surface coloured by ``face_values`` in ``value_range`` and a colour bar."""
    from vtkmodules.vtkRenderingAnnotation import vtkScalarBarActor

    lut = _lookup(*value_range)
    pts = np.asarray(vertices, dtype=np.float64)
    ext = {v: _extent(pts, v) for v in views}
    panel_h = max(int(column_px * (e[3] - e[2]) / max(e[1] - e[0], 1e-9)) for e in ext.values())
    title_px, bar_px = 70, 110
    width, height = column_px * len(views), panel_h + title_px + bar_px
    win = _window(width, height)
    _title_band(win, title_px / height, title, subtitle)
    for c, view in enumerate(views):
        actor = _coloured_actor(vertices, faces, face_values, lut)
        _add_view(win, (c / len(views), bar_px / height, (c + 1) / len(views), 1 - title_px / height),
                        [actor], view, ext[view], margin_px=(20, 20, 20, 46), label=VIEWS[view][2])
        if c == len(views) - 1:
            bar = vtkScalarBarActor()
            bar.SetLookupTable(lut)
            bar.SetTitle(label)
            bar.SetOrientationToHorizontal()
            bar.SetNumberOfLabels(5)
            bar.SetLabelFormat("%.4f")
            for prop in (bar.GetTitleTextProperty(), bar.GetLabelTextProperty()):
                prop.SetColor(0.05, 0.05, 0.1)
                prop.SetFontSize(14)
            bar.UnconstrainedFontSizeOn()
            _bar_renderer(win, bar, bar_px / height)
    return _write_png(win, path)


def _bar_renderer(win, bar, height_frac):
    from vtkmodules.vtkRenderingCore import vtkRenderer

    ren = vtkRenderer()
    ren.SetViewport(0.0, 0.0, 1.0, height_frac)
    ren.SetBackground(0.96, 0.96, 0.97)
    bar.GetPositionCoordinate().SetCoordinateSystemToNormalizedViewport()
    bar.GetPositionCoordinate().SetValue(0.2, 0.1)
    bar.SetWidth(0.6)
    bar.SetHeight(0.8)
    ren.AddViewProp(bar)
    win.AddRenderer(ren)
