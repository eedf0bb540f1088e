"""VTK's ray-parity inside test, point by point, on a surface indexed once.

:func:`vertebraflow.geometry.mesh.enclosed` runs ``vtkSelectEnclosedPoints``, which builds
a cell locator over the whole surface on every call (~3 ms for 40k faces) and then
votes with up to 9 random rays per point.  The rays of the point at index ``i`` of the
call's input come from a ``vtkRandomPool`` of ``max(n, 1500)`` values read from
position ``i`` on.  :class:`ParityTest` builds the locator once and calls the filter's
own static ``IsInsideSurface`` with that pool and that index, so each verdict is the
filter's, for any subset and order of points asked about (``tests/test_guards.py``
compares them); :meth:`ParityTest.first_inside` stops at the first inside point.
"""
from __future__ import annotations

import numpy as np
from vtkmodules.vtkCommonCore import vtkIdList, vtkRandomPool
from vtkmodules.vtkCommonDataModel import vtkGenericCell, vtkIntersectionCounter, vtkStaticCellLocator
from vtkmodules.vtkFiltersModeling import vtkSelectEnclosedPoints

from vertebraflow.geometry.mesh import to_polydata

#: the tolerance :func:`~vertebraflow.geometry.mesh.enclosed` sets (a fraction of the box diagonal)
TOLERANCE = 1e-6
#: vtkSelectEnclosedPoints' smallest random pool
MIN_POOL = 1500


class ParityTest:
    """The inside test of ``vtkSelectEnclosedPoints`` against one closed surface."""

    def __init__(self, vertices, faces):
        self.surface = to_polydata(vertices, faces)
        self.bounds = self.surface.GetBounds()
        b = self.bounds
        self.length = float(np.sqrt((b[1] - b[0]) ** 2 + (b[3] - b[2]) ** 2 + (b[5] - b[4]) ** 2))
        self.locator = vtkStaticCellLocator()
        self.locator.SetDataSet(self.surface)
        self.locator.BuildLocator()
        self.cell_ids, self.cell = vtkIdList(), vtkGenericCell()
        self.counter = vtkIntersectionCounter()
        self.counter.SetTolerance(TOLERANCE)
        self._pools = {}

    def _pool(self, n):
        size = max(int(n), MIN_POOL)
        if size not in self._pools:
            pool = vtkRandomPool()
            pool.SetSize(size)
            pool.GeneratePool()
            self._pools[size] = pool
        return self._pools[size]

    def inside(self, points, index, n):
        """Verdict on ``points[index]`` as the filter gives it when called on an array of ``n`` points."""
        x = [float(c) for c in points[index]]
        return bool(vtkSelectEnclosedPoints.IsInsideSurface(
            x, self.surface, self.bounds, self.length, TOLERANCE, self.locator, self.cell_ids, self.cell,
            self.counter, self._pool(n), int(index)))

    def first_inside(self, points, order):
        """Index (in ``points``) of the first point of ``order`` the filter, called on ``points``,
        finds inside; ``None`` when none is."""
        points = np.asarray(points, dtype=np.float64)
        for index in order:
            if self.inside(points, index, len(points)):
                return int(index)
        return None
