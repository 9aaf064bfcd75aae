"""VTK scene pieces with no dependency on the library, shared by the viewports and by the bare
window that measures the toolkit's part of opening."""

from __future__ import annotations

import numpy as np
from vtkmodules.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray
from vtkmodules.vtkCommonCore import vtkPoints
from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkPolyData


def polydata(vertices: np.ndarray, faces: np.ndarray) -> vtkPolyData:
    """A VTK triangle mesh of ``vertices`` (n, 3) and ``faces`` (m, 3), its points in float64."""
    faces = np.asarray(faces, np.int64)
    points = vtkPoints()
    points.SetData(numpy_to_vtk(np.array(vertices, np.float64), deep=1))
    cells = vtkCellArray()
    offsets = np.arange(0, 3 * len(faces) + 1, 3, dtype=np.int64)
    cells.SetData(numpy_to_vtkIdTypeArray(offsets, deep=1), numpy_to_vtkIdTypeArray(faces.ravel(), deep=1))
    mesh = vtkPolyData()
    mesh.SetPoints(points)
    mesh.SetPolys(cells)
    return mesh
