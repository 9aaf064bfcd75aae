"""A viewport showing one face mesh, updated in place.

A viewport is VTK's own Qt widget in its native window: VTK renders into it and presents the
frame itself, so Qt never composes OpenGL. pyvistaqt's widget renders into a framebuffer that Qt
then composes, with the whole window, in OpenGL: in software (Mesa llvmpipe) that composition
cost 12-20 ms after every render, and a label repainted alone cost as much. Here Qt paints only
its own widgets, in raster. The scene is built from VTK directly rather than through pyvista's
plotter, whose import (with matplotlib, which pyvista's plotting loads) was a second of opening
the window. Nothing is multisampled, nothing re-renders on a timer, and an update writes into the
existing VTK point, normal and texture arrays instead of replacing them.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from vtkmodules import vtkInteractionStyle, vtkRenderingOpenGL2  # noqa: F401  (the OpenGL classes)
from vtkmodules.util.numpy_support import numpy_to_vtk, vtk_to_numpy
from vtkmodules.vtkCommonCore import vtkUnsignedCharArray
from vtkmodules.vtkCommonDataModel import vtkImageData, vtkPolyData
from vtkmodules.vtkInteractionStyle import vtkInteractorStyleTrackballCamera
from vtkmodules.vtkRenderingCore import (
    vtkActor,
    vtkCellPicker,
    vtkCoordinate,
    vtkLight,
    vtkPolyDataMapper,
    vtkRenderer,
    vtkTexture,
)

import facecore
from facecore.gradients import VertexNormals
from facecore.meshio import MESH_SUFFIXES

from .scene import polydata

from vtkmodules.qt.QVTKRenderWindowInteractor import QVTKRenderWindowInteractor  # isort: skip  (Qt last)
from PySide6 import QtCore, QtWidgets  # isort: skip

SKIN = "#d9a88c"
BACKGROUND = "#2b2d31"


def rgb(color: str) -> tuple[float, float, float]:
    """A ``#rrggbb`` colour as three floats in [0, 1]."""
    return tuple(int(color[i : i + 2], 16) / 255 for i in (1, 3, 5))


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
    layout.addWidget(view, 1)
    return box


class Interactor:
    """A view's VTK interactor, with the two names the landmark picker uses."""

    def __init__(self, interactor):
        self.interactor = interactor

    def add_observer(self, event: str, callback) -> int:
        """Call ``callback`` on ``event``, also while the interactor style holds the focus (it
        does from a button press to its release, and would keep the release from us)."""
        tag = self.interactor.AddObserver(event, callback)
        self.interactor.GetCommand(tag).PassiveObserverOn()
        return tag


class FaceView(QVTKRenderWindowInteractor):
    """One viewport showing one face mesh, front view, lit; optionally a drop target for mesh files.

    Attributes
    ----------
    points : (n, 3) float64 array
        The shown mesh's positions, a view of its VTK points.
    texture_buffer : (h, w, 3) uint8 array or None
        The shown texture, bottom row first (as VTK reads it).
    timings : dict of str to float
        Seconds spent by the last ``update_face`` writing the arrays (``upload``) and rendering.
    """

    dropped = QtCore.Signal(str)

    def __init__(self, parent, title: str, accepts_drops: bool = False):
        super().__init__(parent)
        self.title = title
        self.ren_win = self.GetRenderWindow()
        self.ren_win.SetMultiSamples(0)
        self.renderer = vtkRenderer()
        self.renderer.SetBackground(*rgb(BACKGROUND))
        # Two lights, not a five-light kit: every light is a term in llvmpipe's fragment shader,
        # and the kit made a render of the result viewport 16 ms against 11 ms.
        self.renderer.AutomaticLightCreationOff()
        for kind, intensity, position in (("Headlight", 0.7, None), ("CameraLight", 0.45, (-1.0, 1.2, 1.0))):
            light = vtkLight()
            getattr(light, f"SetLightTypeTo{kind}")()
            light.SetIntensity(intensity)
            if position is not None:
                light.SetPosition(position)
            self.renderer.AddLight(light)
        self.ren_win.AddRenderer(self.renderer)
        self.iren = Interactor(self._Iren)
        self.style = vtkInteractorStyleTrackballCamera()  # it fires InteractionEvent as the camera moves
        self._Iren.SetInteractorStyle(self.style)
        self._Iren.Initialize()
        self.mesh: vtkPolyData | None = None
        self.points: np.ndarray | None = None
        self.texture_buffer: np.ndarray | None = None
        self._normals: VertexNormals | None = None
        self._actors: dict[str, vtkActor] = {}
        self._closed = False
        self._framed: tuple[int, int] | None = None  # the size of the frame VTK holds
        self.ren_win.AddObserver("EndEvent", self._on_frame)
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
        """Show a face, replacing the one shown."""
        self.mesh = polydata(face.vertices, face.faces)
        self.points = vtk_to_numpy(self.mesh.GetPoints().GetData())
        self._normals = VertexNormals(np.asarray(face.faces), len(face.vertices))
        normals = numpy_to_vtk(self._normals(face.vertices), deep=1)
        normals.SetName("Normals")
        self.mesh.GetPointData().SetNormals(normals)
        self._normal_values = vtk_to_numpy(normals)
        self.texture_buffer = None
        actor = self.add_mesh(self.mesh, SKIN, "face")
        prop = actor.GetProperty()
        prop.SetSpecular(0.15)
        if face.texture is not None and face.uv is not None:
            uv = numpy_to_vtk(np.asarray(face.uv, np.float64), deep=1)
            uv.SetName("Texture Coordinates")
            self.mesh.GetPointData().SetTCoords(uv)
            actor.SetTexture(self._owned_texture(face.texture))
            prop.SetColor(1.0, 1.0, 1.0)
            prop.SetSpecular(0.1)
        elif face.vertex_colors is not None:
            colors = numpy_to_vtk(
                np.ascontiguousarray(np.asarray(face.vertex_colors, np.uint8)[:, :3]), deep=1
            )
            colors.SetName("colors")
            self.mesh.GetPointData().AddArray(colors)
            mapper = actor.GetMapper()
            mapper.ScalarVisibilityOn()
            mapper.SetScalarModeToUsePointFieldData()
            mapper.SelectColorArray("colors")
            mapper.SetColorModeToDirectScalars()
            prop.SetColor(1.0, 1.0, 1.0)
            prop.SetSpecular(0.1)
        prop.SetInterpolationToGouraud()  # with our own normals, updated in place

    def add_mesh(self, mesh: vtkPolyData, color: str, name: str, pickable: bool = True) -> vtkActor:
        """Show ``mesh`` in ``color`` as the actor ``name``, replacing any actor of that name."""
        self.remove_actor(name)
        mapper = vtkPolyDataMapper()
        mapper.SetInputData(mesh)
        mapper.ScalarVisibilityOff()
        actor = vtkActor()
        actor.SetMapper(mapper)
        actor.SetPickable(pickable)
        prop = actor.GetProperty()
        prop.SetColor(*rgb(color))
        prop.SetSpecularPower(100.0)
        self.renderer.AddActor(actor)
        self._actors[name] = actor
        return actor

    def remove_actor(self, name: str) -> None:
        actor = self._actors.pop(name, None)
        if actor is not None:
            self.renderer.RemoveActor(actor)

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
            self.points[:] = vertices
            self._normal_values[:] = self._normals(vertices)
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

    def render(self) -> None:
        """Render now (VTK presents the frame in the viewport's window itself) if the view is
        shown; one that is not renders when it is first exposed."""
        if self._closed:
            return
        if self.isVisible():
            self.ren_win.Render()
        else:
            self._framed = None

    @property
    def framed(self) -> bool:
        """Whether VTK holds a frame of the shown scene (one was rendered since the last change
        asked for while hidden)."""
        return self._framed is not None

    def _on_frame(self, *_) -> None:
        self._framed = self.ren_win.GetSize()

    def paintEvent(self, event) -> None:
        """An expose: show the frame VTK holds again if it is still the window's size (Qt exposes
        a new native window twice), else render one; never after close."""
        if self._closed:
            return
        if self._framed == self.ren_win.GetSize():
            self.ren_win.Frame()
        else:
            self.ren_win.Render()

    def view_xy(self) -> None:
        """Look down the z axis at the middle of what is shown, y up."""
        bounds = self.renderer.ComputeVisiblePropBounds()
        middle = np.array([bounds[0] + bounds[1], bounds[2] + bounds[3], bounds[4] + bounds[5]]) / 2
        camera = self.renderer.GetActiveCamera()
        camera.SetFocalPoint(*middle)
        camera.SetPosition(*(middle + (0.0, 0.0, 1.0)))
        camera.SetViewUp(0.0, 1.0, 0.0)
        self.reset_camera()

    def reset_camera(self) -> None:
        """Keep the view direction and frame everything shown."""
        self.renderer.ResetCamera()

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

    def image(self) -> np.ndarray:
        """What the viewport shows, (h, w, 3) uint8, top row first, rendered now.

        A grab of the Qt window cannot see it: VTK draws into the native window, not into Qt."""
        self.render()
        width, height = self.ren_win.GetSize()
        pixels = vtkUnsignedCharArray()
        self.ren_win.GetPixelData(0, 0, width - 1, height - 1, 0, pixels, 0)
        return vtk_to_numpy(pixels).reshape(height, width, 3)[::-1].copy()

    def close(self) -> bool:
        """Release the OpenGL window before Qt destroys the native one; safe to call twice."""
        if not self._closed:
            self._closed = True
            self.Finalize()
        return super().close()
