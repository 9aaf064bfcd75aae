"""The desktop window: human, result and artistic face side by side, and the identity slider.

Only the result viewport re-renders on a slider change, and its mesh is updated in place (points
and normals written into the existing VTK arrays). Slider events are coalesced: the newest value
is solved once the event queue is empty, so the picture never lags behind the slider.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pyvista as pv
import scipy.sparse as sp
import vtk
from pyvistaqt import QtInteractor
from PySide6 import QtCore, QtGui, QtWidgets
from vtk.util.numpy_support import numpy_to_vtk

import facecore

SLIDER_STEPS = 1000
MODE_LABELS = {"ie": "identity engineering", "linear": "linear interpolation", "transfer": "deformation transfer"}
MESH_FILTER = "Meshes (*.obj *.ply *.stl *.off *.glb *.gltf);;All files (*)"


def _shown(face) -> facecore.Face:
    """What a viewport shows of an input: the mesh as the user brought it."""
    return face.source if isinstance(face, facecore.Registration) else face
SKIN = "#d9a88c"
BACKGROUND = "#2b2d31"


def _polydata(vertices: np.ndarray, faces: np.ndarray) -> pv.PolyData:
    cells = np.hstack([np.full((len(faces), 1), 3, np.int64), faces]).ravel()
    return pv.PolyData(np.array(vertices, np.float64), cells)


class VertexNormals:
    """Area-weighted vertex normals of a fixed topology, as one sparse product per update."""

    def __init__(self, faces: np.ndarray, n_vertices: int):
        self.faces = faces
        rows = faces.ravel()
        cols = np.repeat(np.arange(len(faces)), 3)
        self.incidence = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(n_vertices, len(faces)))

    def __call__(self, vertices: np.ndarray) -> np.ndarray:
        p0, p1, p2 = (vertices[self.faces[:, k]] for k in range(3))
        normals = self.incidence @ np.cross(p1 - p0, p2 - p0)
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-30)
        return normals


class FaceView(QtInteractor):
    """One viewport showing one face mesh, front view, lit, without the default 5 Hz re-render."""

    def __init__(self, parent, title: str):
        super().__init__(parent, auto_update=False, multi_samples=0)
        self.set_background(BACKGROUND)
        self.title = title
        self.mesh: pv.PolyData | None = None
        self._normals: VertexNormals | None = None

    def show_face(self, face: facecore.Face) -> None:
        """Show a face (replacing the one shown; ``clear()`` would also remove the lights)."""
        self.mesh = _polydata(face.vertices, face.faces)
        self._normals = VertexNormals(np.asarray(face.faces), len(face.vertices))
        self.mesh.point_data["Normals"] = self._normals(face.vertices)
        self.mesh.point_data.active_normals_name = "Normals"
        self.texture_buffer = None
        if face.texture is not None and face.uv is not None:
            self.mesh.active_texture_coordinates = np.asarray(face.uv, np.float64)
            actor = self.add_mesh(self.mesh, texture=self._owned_texture(face.texture), specular=0.1, name="face")
        else:
            actor = self.add_mesh(self.mesh, color=SKIN, specular=0.15, name="face")
        actor.prop.interpolation = "gouraud"  # with our own normals, updated in place
        self.add_text(self.title, font_size=10, color="white", name="title")

    def _owned_texture(self, image: np.ndarray) -> vtk.vtkTexture:
        """A VTK texture reading a buffer of ours (bottom-up rows, as VTK wants), so an update is a copy."""
        height, width = image.shape[:2]
        self.texture_buffer = np.ascontiguousarray(image[::-1, :, :3])
        self._texture_array = numpy_to_vtk(self.texture_buffer.reshape(-1, 3), deep=0)
        self._texture_image = vtk.vtkImageData()
        self._texture_image.SetDimensions(width, height, 1)
        self._texture_image.GetPointData().SetScalars(self._texture_array)
        texture = vtk.vtkTexture()
        texture.SetInputData(self._texture_image)
        texture.InterpolateOn()
        return texture

    def update_face(self, vertices: np.ndarray, texture: np.ndarray | None = None) -> None:
        """Write new positions, normals (and texels) into the existing VTK arrays, then re-render."""
        self.mesh.points[:] = vertices
        self.mesh.point_data["Normals"][:] = self._normals(vertices)
        self.mesh.GetPoints().Modified()
        self.mesh.GetPointData().GetNormals().Modified()
        self.mesh.Modified()
        if texture is not None and self.texture_buffer is not None:
            np.copyto(self.texture_buffer, texture[::-1])
            self._texture_array.Modified()
            self._texture_image.Modified()
        self.render()


class EmbodyWindow(QtWidgets.QMainWindow):
    """Three linked viewports (human, result, artistic) and the threshold slider."""

    def __init__(self, model: facecore.FaceModel, human, artistic, threshold=0.5):
        super().__init__()
        self.setWindowTitle("embody")
        self.resize(1500, 680)
        self.model, self.human, self.artistic = model, human, artistic
        self.mode, self.human_hue = "ie", 0.0
        self.blend = facecore.IdentityBlend(model, human, artistic)

        central = QtWidgets.QWidget(self)
        layout = QtWidgets.QVBoxLayout(central)
        views = QtWidgets.QHBoxLayout()
        self.human_view = FaceView(central, "human (identity)")
        self.result_view = FaceView(central, "result")
        self.artistic_view = FaceView(central, "artistic (style)")
        self.views = (self.human_view, self.result_view, self.artistic_view)
        for view in self.views:
            views.addWidget(view.interactor, 1)
        layout.addLayout(views, 1)

        controls = QtWidgets.QHBoxLayout()
        self.slider = QtWidgets.QSlider(QtCore.Qt.Orientation.Horizontal, central)
        self.slider.setRange(0, SLIDER_STEPS)
        self.slider.setToolTip("threshold t: left takes more of the human's identity, right keeps the style")
        self.value_label = QtWidgets.QLabel(central)
        self.value_label.setMinimumWidth(70)
        controls.addWidget(QtWidgets.QLabel("identity", central))
        controls.addWidget(self.slider, 1)
        controls.addWidget(QtWidgets.QLabel("style", central))
        controls.addWidget(self.value_label)
        self.mode_box = QtWidgets.QComboBox(central)
        for mode, label in MODE_LABELS.items():
            self.mode_box.addItem(label, mode)
        self.mode_box.setToolTip("identity engineering, or the paper's baselines to compare with")
        controls.addWidget(self.mode_box)
        self.hue_slider = QtWidgets.QSlider(QtCore.Qt.Orientation.Horizontal, central)
        self.hue_slider.setRange(0, 100)
        self.hue_slider.setMaximumWidth(120)
        self.hue_slider.setToolTip("human hue: how far the colour moves toward the human's")
        controls.addWidget(QtWidgets.QLabel("human hue", central))
        controls.addWidget(self.hue_slider)
        layout.addLayout(controls)
        self.setCentralWidget(central)
        self._build_menus()

        self.human_view.show_face(_shown(human))
        self.result_view.show_face(self.blend.at(threshold))
        self.artistic_view.show_face(_shown(artistic))
        self._link_cameras()
        self.mode_box.currentIndexChanged.connect(self._on_mode)
        self.hue_slider.valueChanged.connect(self._on_hue)

        self._pending: float | None = None
        self._coalesce = QtCore.QTimer(self)
        self._coalesce.setSingleShot(True)
        self._coalesce.setInterval(0)
        self._coalesce.timeout.connect(self._apply_pending)
        self.slider.valueChanged.connect(self._on_slider)
        self.slider.setValue(int(round(threshold * SLIDER_STEPS)))
        self._show_threshold(threshold)

    @property
    def threshold(self) -> float:
        return self.slider.value() / SLIDER_STEPS

    def _build_menus(self) -> None:
        menu = self.menuBar().addMenu("&File")
        toolbar = self.addToolBar("File")
        for label, shortcut, slot in (
            ("Open &human face…", "Ctrl+O", lambda: self.open_face("human")),
            ("Open &artistic face…", "Ctrl+Shift+O", lambda: self.open_face("artistic")),
            ("&Export result…", "Ctrl+E", self.export_result),
        ):
            action = QtGui.QAction(label, self)
            action.setShortcut(QtGui.QKeySequence(shortcut))
            action.triggered.connect(slot)
            menu.addAction(action)
            toolbar.addAction(action)
        menu.addSeparator()
        quit_action = QtGui.QAction("&Quit", self)
        quit_action.setShortcut(QtGui.QKeySequence("Ctrl+Q"))
        quit_action.triggered.connect(self.close)
        menu.addAction(quit_action)

    def _error(self, error: Exception) -> None:
        QtWidgets.QMessageBox.critical(self, "embody", str(error))

    def open_face(self, role: str, path: str | None = None) -> bool:
        """Load a human or artistic face (from a dialog when no path is given); keeps the old one on error."""
        if path is None:
            path, _ = QtWidgets.QFileDialog.getOpenFileName(self, f"Open {role} face", "", MESH_FILTER)
            if not path:
                return False
        try:
            face = facecore.load_face(path)
            if not facecore.reference.is_reference_topology(face.vertices, face.faces):
                face = facecore.register(face, self.model, path=path)
            human = face if role == "human" else self.human
            artistic = face if role == "artistic" else self.artistic
            blend = facecore.IdentityBlend(self.model, human, artistic, mode=self.mode, human_hue=self.human_hue)
        except Exception as error:  # an exception escaping a Qt slot aborts the process
            self._error(error)
            return False
        self.human, self.artistic, self.blend = human, artistic, blend
        (self.human_view if role == "human" else self.artistic_view).show_face(_shown(face))
        self.result_view.show_face(self.blend.at(self.threshold))
        for view in self.views:
            view.render()
        self._show_threshold(self.threshold)
        return True

    def export_result(self, path: str | None = None) -> list[Path] | None:
        """Write the result at the current threshold (on the artist's own mesh where it has one)."""
        if path is None:
            path, _ = QtWidgets.QFileDialog.getSaveFileName(self, "Export result", "character.obj", "OBJ (*.obj)")
            if not path:
                return None
        try:
            written = facecore.save_obj(self.blend.at(self.threshold), path)
        except Exception as error:
            self._error(error)
            return None
        self.statusBar().showMessage(f"exported {', '.join(p.name for p in written)}")
        return written

    def _rebuild(self) -> None:
        try:
            self.blend = facecore.IdentityBlend(self.model, self.human, self.artistic, mode=self.mode,
                                                human_hue=self.human_hue)
        except Exception as error:
            self._error(error)
            return
        self._on_slider(self.slider.value())

    def _on_mode(self, index: int) -> None:
        self.mode = self.mode_box.itemData(index)
        self._rebuild()

    def _on_hue(self, value: int) -> None:
        self.human_hue = value / 100
        try:
            self.blend.set_human_hue(self.human_hue)
        except Exception as error:
            self._error(error)
            return
        self._on_slider(self.slider.value())

    def _link_cameras(self) -> None:
        camera = self.result_view.renderer.GetActiveCamera()
        for view in self.views:
            view.renderer.SetActiveCamera(camera)
            view.view_xy()
        self.result_view.reset_camera()
        camera.Zoom(1.25)
        for view in self.views:
            view.iren.add_observer("InteractionEvent", lambda *_, source=view: self._render_others(source))
            view.render()

    def _render_others(self, source) -> None:
        for view in self.views:
            if view is not source:
                view.render()

    def _on_slider(self, value: int) -> None:
        self._pending = value / SLIDER_STEPS
        self.value_label.setText(f"t = {self._pending:.3f}")
        if not self._coalesce.isActive():
            self._coalesce.start()

    def _apply_pending(self) -> None:
        if self._pending is None:
            return
        t, self._pending = self._pending, None
        try:
            started = time.perf_counter()
            if self.blend.own_mesh is not None:
                vertices, texture = self.blend.own_vertices_at(t), self.blend.own_texture_at(t)
            else:
                vertices, texture = self.blend.vertices_at(t), self.blend.texture_at(t)
            solved = time.perf_counter()
            self.result_view.update_face(vertices, texture)
            rendered = time.perf_counter()
        except Exception as error:  # an exception escaping a Qt slot aborts the process
            self._error(error)
            return
        self._show_threshold(t, core=solved - started, render=rendered - solved)

    def _show_threshold(self, t: float, core: float | None = None, render: float | None = None) -> None:
        self.value_label.setText(f"t = {t:.3f}")
        selection = self.blend.selection(t)
        message = "transferred: " + ", ".join(
            f"{name} {count}/{selection.total[name]}" for name, count in selection.transferred.items()
        )
        if core is not None:
            message += f"   |   core {core * 1e3:.1f} ms, render {render * 1e3:.1f} ms"
        self.statusBar().showMessage(message)

    def closeEvent(self, event) -> None:
        self._coalesce.stop()
        for view in self.views:
            view.close()
        # Qt may destroy this object only at exit; the core must not wait for that.
        self.blend = self.model = None
        super().closeEvent(event)


def _model_with_progress(app: QtWidgets.QApplication) -> facecore.FaceModel:
    dialog = QtWidgets.QProgressDialog("Building the face model (first start only)…", None, 0, 100)
    dialog.setWindowTitle("embody")
    dialog.setMinimumDuration(300)

    def progress(fraction: float, message: str) -> None:
        dialog.setLabelText(f"Building the face model (first start only): {message}")
        dialog.setValue(int(100 * fraction))
        app.processEvents()

    try:
        return facecore.load_model(progress=progress)
    finally:
        dialog.close()


def _faces(human: str | None, artistic: str | None):
    demo_human, demo_artistic = facecore.demo_faces()
    return (facecore.load_face(human) if human else demo_human, facecore.load_face(artistic) if artistic else demo_artistic)


def screenshot(path, human: str | None = None, artistic: str | None = None, threshold: float = 0.5,
               model_path: str | None = None) -> Path:
    """Open the window on an X display, render it and save it as a PNG (atomically)."""
    from app.render import save_png

    facecore.blend.check_threshold(threshold)
    facecore.meshio.check_output_path(Path(path).with_suffix(".obj"))
    human_face, artistic_face = _faces(human, artistic)
    app = QtWidgets.QApplication.instance() or QtWidgets.QApplication(sys.argv[:1])
    model = facecore.load_model(model_path) if model_path else _model_with_progress(app)
    window = EmbodyWindow(model, human_face, artistic_face, threshold)
    try:
        window.show()
        for _ in range(10):
            app.processEvents()
        for view in window.views:
            view.render()
        image = window.grab().toImage().convertToFormat(QtGui.QImage.Format.Format_RGB888)
        pixels = np.frombuffer(image.constBits(), np.uint8).reshape(image.height(), image.bytesPerLine())
        rgb = pixels[:, : image.width() * 3].reshape(image.height(), image.width(), 3).copy()
    finally:
        window.close()
    return save_png(rgb, path)


def run(human: str | None = None, artistic: str | None = None, threshold: float = 0.5) -> int:
    """Open the window (on the demo faces for what is not given) and run until it closes."""
    facecore.blend.check_threshold(threshold)
    human_face, artistic_face = _faces(human, artistic)
    app = QtWidgets.QApplication.instance() or QtWidgets.QApplication(sys.argv[:1])
    window = EmbodyWindow(_model_with_progress(app), human_face, artistic_face, threshold)
    window.show()
    return app.exec()
