"""A viewport showing one face mesh, updated in place.

Software rendering (Mesa llvmpipe) is most of the latency of a slider update, so a viewport is
made without multisampling and without pyvistaqt's 5 Hz re-render, and an update writes into the
existing VTK point, normal and texture arrays instead of replacing them (assigning new arrays
leaves stale views and costs a new texture object per event).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pyvista as pv
from PySide6 import QtCore, QtWidgets
from pyvistaqt import QtInteractor
from vtkmodules.util.numpy_support import numpy_to_vtk
from vtkmodules.vtkCommonDataModel import vtkImageData
from vtkmodules.vtkRenderingCore import vtkCellPicker, vtkCoordinate, vtkTexture

import facecore
from facecore.gradients import VertexNormals
from facecore.meshio import MESH_SUFFIXES

SKIN = "#d9a88c"
BACKGROUND = "#2b2d31"


def polydata(vertices: np.ndarray, faces: np.ndarray) -> pv.PolyData:
    """A pyvista triangle mesh of ``vertices`` (n, 3) and ``faces`` (m, 3)."""
    cells = np.hstack([np.full((len(faces), 1), 3, np.int64), faces]).ravel()
    return pv.PolyData(np.array(vertices, np.float64), cells)


def dropped_mesh_path(mime: QtCore.QMimeData) -> str | None:
    """The first local mesh file among dropped URLs, or None."""
    for url in mime.urls() if mime.hasUrls() else ():
        if url.isLocalFile() and Path(url.toLocalFile()).suffix.lower() in MESH_SUFFIXES:
            return url.toLocalFile()
    return None


def titled(view: FaceView, parent) -> QtWidgets.QWidget:
    """The view under a Qt label with its title (VTK text in the scene cost 2.5 ms per render)."""
    box = QtWidgets.QWidget(parent)
    layout = QtWidgets.QVBoxLayout(box)
    layout.setContentsMargins(0, 0, 0, 0)
    layout.setSpacing(2)
    label = QtWidgets.QLabel(view.title, box)
    label.setAlignment(QtCore.Qt.AlignmentFlag.AlignCenter)
    layout.addWidget(label)
    layout.addWidget(view.interactor, 1)
    return box


class FaceView(QtInteractor):
    """One viewport showing one face mesh, front view, lit; optionally a drop target for mesh files.

    Attributes
    ----------
    timings : dict of str to float
        Seconds spent by the last ``update_face`` writing the arrays (``upload``) and rendering.
    """

    dropped = QtCore.Signal(str)

    def __init__(self, parent, title: str, accepts_drops: bool = False):
        super().__init__(parent, auto_update=False, multi_samples=0)
        self.set_background(BACKGROUND)
        # Two lights, not pyvista's five-light kit: every light is a term in llvmpipe's fragment
        # shader, and the kit made a render of the result viewport 16 ms against 11 ms.
        self.remove_all_lights()
        self.add_light(pv.Light(light_type="headlight", intensity=0.7))
        self.add_light(pv.Light(position=(-1.0, 1.2, 1.0), light_type="camera light", intensity=0.45))
        self.title = title
        self.mesh: pv.PolyData | None = None
        self.texture_buffer: np.ndarray | None = None
        self._normals: VertexNormals | None = None
        self.timings = {"upload": 0.0, "render": 0.0}
        self.setAcceptDrops(accepts_drops)

    def dragEnterEvent(self, event) -> None:
        if dropped_mesh_path(event.mimeData()):
            event.acceptProposedAction()
        else:
            event.ignore()

    def dragMoveEvent(self, event) -> None:
        self.dragEnterEvent(event)

    def dropEvent(self, event) -> None:
        path = dropped_mesh_path(event.mimeData())
        if path:
            event.acceptProposedAction()
            self.dropped.emit(path)

    def show_face(self, face: facecore.Face) -> None:
        """Show a face (replacing the one shown; ``clear()`` would also remove the lights)."""
        self.mesh = polydata(face.vertices, face.faces)
        self._normals = VertexNormals(np.asarray(face.faces), len(face.vertices))
        self.mesh.point_data["Normals"] = self._normals(face.vertices)
        self.mesh.point_data.active_normals_name = "Normals"
        self.texture_buffer = None
        if face.texture is not None and face.uv is not None:
            self.mesh.active_texture_coordinates = np.asarray(face.uv, np.float64)
            actor = self.add_mesh(
                self.mesh, texture=self._owned_texture(face.texture), specular=0.1, name="face"
            )
        elif face.vertex_colors is not None:
            self.mesh.point_data["colors"] = np.asarray(face.vertex_colors, np.uint8)[:, :3]
            actor = self.add_mesh(self.mesh, scalars="colors", rgb=True, specular=0.1, name="face")
        else:
            actor = self.add_mesh(self.mesh, color=SKIN, specular=0.15, name="face")
        actor.prop.interpolation = "gouraud"  # with our own normals, updated in place

    def _owned_texture(self, image: np.ndarray) -> vtkTexture:
        """A VTK texture reading a buffer of ours (bottom-up rows, as VTK wants), so an update is a copy."""
        height, width = image.shape[:2]
        self.texture_buffer = np.ascontiguousarray(image[::-1, :, :3])
        self._texture_array = numpy_to_vtk(self.texture_buffer.reshape(-1, 3), deep=0)
        self._texture_image = vtkImageData()
        self._texture_image.SetDimensions(width, height, 1)
        self._texture_image.GetPointData().SetScalars(self._texture_array)
        texture = vtkTexture()
        texture.SetInputData(self._texture_image)
        texture.InterpolateOn()
        return texture

    def update_face(self, vertices: np.ndarray | None, texture: np.ndarray | None = None) -> None:
        """Write new positions and normals (unless ``vertices`` is None) and texels (if given) into
        the existing VTK arrays, then re-render."""
        started = time.perf_counter()
        if vertices is not None:
            self.mesh.points[:] = vertices
            self.mesh.point_data["Normals"][:] = self._normals(vertices)
            self.mesh.GetPoints().Modified()
            self.mesh.GetPointData().GetNormals().Modified()
            self.mesh.Modified()
        if texture is not None and self.texture_buffer is not None:
            np.copyto(self.texture_buffer, texture[::-1])
            self._texture_array.Modified()
            self._texture_image.Modified()
        written = time.perf_counter()
        self.render()
        self.timings = {"upload": written - started, "render": time.perf_counter() - written}

    def pick_surface(self, x: int, y: int) -> np.ndarray | None:
        """The surface point of the shown mesh under display position (x, y) (VTK's bottom-up pixels)."""
        picker = vtkCellPicker()
        picker.SetTolerance(0.0005)
        if not picker.Pick(x, y, 0, self.renderer) or picker.GetCellId() < 0:
            return None
        return np.array(picker.GetPickPosition())

    def display_position(self, point: np.ndarray) -> tuple[float, float]:
        """Where a world point appears, in VTK display pixels (origin bottom-left)."""
        coordinate = vtkCoordinate()
        coordinate.SetCoordinateSystemToWorld()
        coordinate.SetValue(*map(float, point))
        x, y = coordinate.GetComputedDoubleDisplayValue(self.renderer)
        return x, y
