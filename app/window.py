"""The desktop window: human, result and artistic face side by side, and the identity slider.

Only the result viewport re-renders on a slider change, and its mesh is updated in place. A
slider event is solved at once, and the mouse moves that arrive meanwhile are compressed, so the
picture never lags behind the slider. Loading a face (registration, preparing the blend) runs in a worker
thread behind a progress dialog that can cancel it; the window keeps what it shows until the new
face is ready, and keeps it for good if loading fails.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

# Everything big is imported before Qt on purpose: once PySide6 is loaded it reads the source of
# every module imported after it (its __feature__ check), which cost about a second at start.
# pyvista loads its plotting package (and matplotlib) lazily, so it is named here.
import facecore  # isort: skip
import pyvista.plotting  # noqa: F401  isort: skip
from facecore.blend import MODE_LABELS  # isort: skip
from facecore.errors import CancelledError  # isort: skip
from facecore.reference import is_reference_topology  # isort: skip
from facecore.registration import sidecar_landmarks, sidecar_path  # isort: skip
from PySide6 import QtCore, QtGui, QtWidgets  # isort: skip

from .session import SESSION_FILTER, FaceSource, Session, read_session, write_session
from .tasks import BackgroundTask
from .views import FaceView, titled

if TYPE_CHECKING:
    from .picker import LandmarkPicker

SLIDER_STEPS = 1000
HUE_STEPS = 100
SETTLE_MS = 120  # a drag that pauses this long shows the full result
MESH_FILTER = f"Meshes ({' '.join('*' + suffix for suffix in facecore.meshio.MESH_SUFFIXES)});;All files (*)"
RECENT_LIMIT = 8
ROLES = ("human", "artistic")


def _shown(face) -> facecore.Face:
    """What a viewport shows of an input: the mesh as the user brought it, in the canonical frame
    (centimetres, Y up) that every viewport shares, whatever its own units and axes."""
    if isinstance(face, facecore.Registration):
        return face.source.with_vertices(face.frame.to_canonical(face.source.vertices))
    return facecore.registration.canonical_face(face, facecore.load_reference())


def _shown_result(blend, t: float) -> facecore.Face:
    """The result at t as the result viewport shows it: in the canonical frame, like the inputs."""
    result = blend.at(t)
    if blend.own_mesh is None:
        return result
    return result.with_vertices(blend.own_mesh.frame.to_canonical(result.vertices))


def _prepared_face(face: facecore.Face, path, model, landmarks, progress):
    """A loaded mesh made ready for blending: registered unless it is in the reference topology."""
    if is_reference_topology(face.vertices, face.faces):
        return face
    return facecore.register(face, model, landmarks=landmarks, path=path, progress=progress)


class _ValueCommand(QtGui.QUndoCommand):
    """An undoable change of one control (the threshold slider, the mode, the human hue)."""

    def __init__(self, window: EmbodyWindow, control: str, old, new, text: str):
        super().__init__(text)
        self.window, self.control, self.old, self.new = window, control, old, new

    def redo(self) -> None:
        self.window._set_control(self.control, self.new)

    def undo(self) -> None:
        self.window._set_control(self.control, self.old)


class EmbodyWindow(QtWidgets.QMainWindow):
    """Three linked viewports (human, result, artistic) and the threshold slider.

    Parameters
    ----------
    model : FaceModel
    human, artistic : Face or Registration
    threshold : float
        The slider's start value in [0, 1].
    settings : QSettings, optional
        Where recent files are kept (the user's embody settings by default).
    sources : dict of role to FaceSource, optional
        The files the given faces came from (``None``: embedded demo faces), for sessions.
    """

    def __init__(
        self, model: facecore.FaceModel, human, artistic, threshold=0.5, *, settings=None, sources=None
    ):
        super().__init__()
        self.setWindowTitle("embody")
        self.resize(1500, 680)
        self.model, self.human, self.artistic = model, human, artistic
        self.sources: dict[str, FaceSource | None] = {"human": None, "artistic": None, **(sources or {})}
        self.mode, self.human_hue = facecore.DEFAULT_MODE, 0.0
        self.blend = facecore.IdentityBlend(model, human, artistic, mode=self.mode)
        self.settings = settings if settings is not None else QtCore.QSettings("embody", "embody")
        self.undo_stack = QtGui.QUndoStack(self)
        self.task: BackgroundTask | None = None
        self.picker: LandmarkPicker | None = None
        self.progress_dialog: QtWidgets.QProgressDialog | None = None
        self.last_update: dict[str, float] = {}
        self.drag_preview = True
        self._texture_stale = False
        self._restoring = False
        self._committed = {"threshold": threshold, "mode": self.mode, "human_hue": 0.0}

        central = QtWidgets.QWidget(self)
        layout = QtWidgets.QVBoxLayout(central)
        views = QtWidgets.QHBoxLayout()
        self.human_view = FaceView(central, "human (identity)", accepts_drops=True)
        self.result_view = FaceView(central, "result")
        self.artistic_view = FaceView(central, "artistic (style)", accepts_drops=True)
        for view in (self.human_view, self.artistic_view):
            view.setToolTip("drop a mesh file here to open it")
        self.views = (self.human_view, self.result_view, self.artistic_view)
        for view in self.views:
            views.addWidget(titled(view, central), 1)
        layout.addLayout(views, 1)
        self.human_view.dropped.connect(lambda path: self.open_face("human", path))
        self.artistic_view.dropped.connect(lambda path: self.open_face("artistic", path))
        layout.addLayout(self._build_controls(central))
        self.setCentralWidget(central)
        self._build_menus()

        self.human_view.show_face(_shown(human))
        self.result_view.show_face(_shown_result(self.blend, threshold))
        self.artistic_view.show_face(_shown(artistic))
        self._link_cameras()

        self._pending: float | None = None
        self._updating = False
        self._settle = QtCore.QTimer(self)
        self._settle.setSingleShot(True)
        self._settle.setInterval(SETTLE_MS)
        self._settle.timeout.connect(self._finish_texture)
        self.slider.valueChanged.connect(self._on_slider)
        self.slider.sliderReleased.connect(self._on_release)
        self.slider.setValue(round(threshold * SLIDER_STEPS))
        self.mode_box.currentIndexChanged.connect(self._on_mode)
        self.hue_slider.valueChanged.connect(self._on_hue)
        self.hue_slider.sliderReleased.connect(lambda: self._commit("human_hue", self.human_hue))
        self._show_status(threshold)

    # --- layout -----------------------------------------------------------------------------

    def _build_controls(self, parent) -> QtWidgets.QHBoxLayout:
        controls = QtWidgets.QHBoxLayout()
        self.slider = QtWidgets.QSlider(QtCore.Qt.Orientation.Horizontal, parent)
        self.slider.setRange(0, SLIDER_STEPS)
        self.slider.setPageStep(SLIDER_STEPS // 20)
        self.slider.setToolTip("threshold t: left takes more of the human's identity, right keeps the style")
        self.value_label = QtWidgets.QLabel(parent)
        self.value_label.setMinimumWidth(70)
        controls.addWidget(QtWidgets.QLabel("identity", parent))
        controls.addWidget(self.slider, 1)
        controls.addWidget(QtWidgets.QLabel("style", parent))
        controls.addWidget(self.value_label)
        self.mode_box = QtWidgets.QComboBox(parent)
        for mode, label in MODE_LABELS.items():
            self.mode_box.addItem(label, mode)
        self.mode_box.setToolTip(
            "the imprint (the default), the paper's identity engineering, or its baselines to compare with"
        )
        controls.addWidget(self.mode_box)
        self.hue_slider = QtWidgets.QSlider(QtCore.Qt.Orientation.Horizontal, parent)
        self.hue_slider.setRange(0, HUE_STEPS)
        self.hue_slider.setMaximumWidth(120)
        self.hue_slider.setToolTip("human hue: how far the colour moves toward the human's")
        controls.addWidget(QtWidgets.QLabel("human hue", parent))
        controls.addWidget(self.hue_slider)
        return controls

    def _action(self, label: str, slot, shortcut=None, menu=None, toolbar=None) -> QtGui.QAction:
        action = QtGui.QAction(label, self)
        if shortcut is not None:
            action.setShortcut(QtGui.QKeySequence(shortcut))
        action.triggered.connect(lambda *_: self._guarded(slot))
        for place in (menu, toolbar):
            if place is not None:
                place.addAction(action)
        return action

    def _build_menus(self) -> None:
        menu = self.menuBar().addMenu("&File")
        toolbar = self.addToolBar("File")
        toolbar.setObjectName("file toolbar")
        self.open_actions = [
            self._action("Open &human face…", lambda: self.open_face("human"), "Ctrl+O", menu, toolbar),
            self._action(
                "Open &artistic face…", lambda: self.open_face("artistic"), "Ctrl+Shift+O", menu, toolbar
            ),
        ]
        self.recent_menu = menu.addMenu("Open &recent")
        demo_menu = menu.addMenu("&Demo faces")
        for name in facecore.demo.DEMO_MESHES:
            role = "human" if name == "human" else "artistic"
            self.open_actions.append(
                self._action(
                    f"{name} ({role}, own topology)",
                    lambda name=name, role=role: self.open_face(
                        role, str(facecore.demo.demo_mesh_path(name))
                    ),
                    menu=demo_menu,
                )
            )
        menu.addSeparator()
        self.open_actions.append(self._action("Open &session…", self.open_session, "Ctrl+Shift+L", menu))
        self._action("&Save session…", self.save_session, QtGui.QKeySequence.StandardKey.Save, menu)
        menu.addSeparator()
        self._action("&Export result…", self.export_result, "Ctrl+E", menu, toolbar)
        menu.addSeparator()
        self._action("&Quit", self.close, "Ctrl+Q", menu)
        edit = self.menuBar().addMenu("&Edit")
        undo = self.undo_stack.createUndoAction(self, "&Undo")
        undo.setShortcut(QtGui.QKeySequence.StandardKey.Undo)
        redo = self.undo_stack.createRedoAction(self, "&Redo")
        redo.setShortcuts([QtGui.QKeySequence.StandardKey.Redo, QtGui.QKeySequence("Ctrl+Shift+Z")])
        edit.addAction(undo)
        edit.addAction(redo)
        self._refresh_recent()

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

    # --- errors -----------------------------------------------------------------------------

    def _error(self, error: Exception) -> None:
        QtWidgets.QMessageBox.critical(self, "embody", str(error))

    def _guarded(self, slot) -> None:
        try:
            slot()
        except Exception as error:  # an exception escaping a Qt slot aborts the process
            self._error(error)

    # --- the slider and the other controls --------------------------------------------------

    @property
    def threshold(self) -> float:
        return self.slider.value() / SLIDER_STEPS

    @property
    def busy(self) -> bool:
        """Whether a face or session is still loading (a picker is open or a task is running)."""
        return self.task is not None or self.picker is not None

    def _on_slider(self, value: int) -> None:
        # The label follows with the result (``_show_status``): a label repainted on its own
        # makes Qt compose the whole window once more before the update, 15-20 ms in software.
        self._pending = value / SLIDER_STEPS
        if not self.slider.isSliderDown():
            self._commit("threshold", self._pending)
        if not self._updating:
            self._apply_pending()

    def _texture_at(self, t: float):
        return self.blend.own_texture_at(t) if self.blend.own_mesh is not None else self.blend.texture_at(t)

    def _apply_pending(self) -> None:
        """Show the newest slider value, and any that arrives meanwhile.

        Solved inside the slider's event rather than on a zero timer, so that the slider's own
        repaint and the new result share one composition of the window (each costs 15-20 ms
        in software); mouse moves that arrive meanwhile are compressed by Qt, so the picture
        never lags behind the slider. While dragging (with ``drag_preview``) the geometry only.
        """
        self._updating = True
        try:
            while self._pending is not None:
                self._apply(self._pending)
        finally:
            self._updating = False

    def _apply(self, t: float) -> None:
        self._pending = None
        preview = self.drag_preview and self.slider.isSliderDown()
        try:
            started = time.perf_counter()
            if self.blend.own_mesh is not None:
                vertices = self.blend.own_mesh.frame.to_canonical(self.blend.own_vertices_at(t))
            else:
                vertices = self.blend.vertices_at(t)
            texture = None if preview else self._texture_at(t)
            solved = time.perf_counter()
            self.result_view.update_face(vertices, texture)
        except Exception as error:  # an exception escaping a Qt slot aborts the process
            self._error(error)
            return
        self._texture_stale = preview
        if preview:
            self._settle.start()
        self.last_update = {"core": solved - started, **self.result_view.timings}
        self._show_status(t)

    def _on_release(self) -> None:
        self._commit("threshold", self.threshold)
        self._finish_texture()

    def _finish_texture(self) -> None:
        """Bring the texture up to the slider after a drag's geometry-only preview."""
        if not self._texture_stale or self._pending is not None:
            return
        try:
            self.result_view.update_face(None, self._texture_at(self.threshold))
        except Exception as error:  # an exception escaping a Qt slot aborts the process
            self._error(error)
            return
        self._texture_stale = False

    def _commit(self, control: str, value) -> None:
        """Record a finished change of a control as one undo step (a whole drag is one step)."""
        old = self._committed[control]
        if self._restoring or old == value:
            return
        self._committed[control] = value
        if control == "mode":
            label = f"mode: {MODE_LABELS[value]}"
        else:
            label = f"{control.replace('_', ' ')} {value:.3f}"
        self.undo_stack.push(_ValueCommand(self, control, old, value, label))

    def _set_control(self, control: str, value) -> None:
        """Put a control to ``value`` without recording it (undo, redo, opening a session)."""
        self._restoring = True
        try:
            self._committed[control] = value
            if control == "threshold":
                self.slider.setValue(round(value * SLIDER_STEPS))
            elif control == "mode":
                self.mode_box.setCurrentIndex(list(MODE_LABELS).index(value))
            else:
                self.hue_slider.setValue(round(value * HUE_STEPS))
        finally:
            self._restoring = False

    def _on_mode(self, index: int) -> None:
        mode = self.mode_box.itemData(index)
        try:
            blend = facecore.IdentityBlend(
                self.model, self.human, self.artistic, mode=mode, human_hue=self.human_hue
            )
        except Exception as error:
            self._error(error)
            return
        self.mode, self.blend = mode, blend
        self._commit("mode", mode)
        self._on_slider(self.slider.value())

    def _on_hue(self, value: int) -> None:
        amount = value / HUE_STEPS
        try:
            self.blend.set_human_hue(amount)
        except Exception as error:
            self._error(error)
            return
        self.human_hue = amount
        if not self.hue_slider.isSliderDown():
            self._commit("human_hue", amount)
        self._on_slider(self.slider.value())

    def _show_status(self, t: float) -> None:
        self.value_label.setText(f"t = {t:.3f}")
        message = self.blend.describe(t)
        if self.last_update:
            update = self.last_update
            message += (
                f"   |   core {update['core'] * 1e3:.1f} ms, "
                f"render {(update['upload'] + update['render']) * 1e3:.1f} ms"
            )
        self.statusBar().showMessage(message)

    # --- loading faces ----------------------------------------------------------------------

    def open_face(self, role: str, path: str | None = None, landmarks: dict | None = None) -> bool:
        """Load a human or artistic face, from a dialog when no path is given.

        A mesh in the reference topology is used as it is; any other is registered, with the
        given landmarks, its sidecar, or landmarks placed in the picker when it has neither. The
        work runs in a worker thread; the faces shown stay until the new one is ready, and for
        good if anything fails.

        Returns
        -------
        bool
            False when nothing will change (cancelled, or an error was shown); True when the
            face is loading or loaded (``busy`` tells which).
        """
        if role not in ROLES:
            raise ValueError(f"role must be one of {ROLES}, got {role!r}")
        if self.busy:
            self.statusBar().showMessage("still loading the last face; wait or cancel it first")
            return False
        if path is None:
            path, _ = QtWidgets.QFileDialog.getOpenFileName(
                self, f"Open {role} face", self._last_folder(), MESH_FILTER
            )
            if not path:
                return False
        try:
            face = facecore.load_face(path)
            if landmarks is None and not is_reference_topology(face.vertices, face.faces):
                if sidecar_path(path).exists():
                    landmarks = sidecar_landmarks(path)
                else:
                    return self._pick_landmarks(role, face, path)
        except Exception as error:  # an exception escaping a Qt slot aborts the process
            self._error(error)
            return False
        self._load({role: (face, Path(path), landmarks)})
        return True

    def _pick_landmarks(self, role: str, face: facecore.Face, path) -> bool:
        from .picker import LandmarkPicker  # with trimesh, which the default start does without

        self.picker = LandmarkPicker(face, self.model.reference, path, self)

        def finished(result: int) -> None:
            picker, self.picker = self.picker, None
            picker.deleteLater()
            if result == QtWidgets.QDialog.DialogCode.Accepted:
                self._load({role: (face, Path(path), dict(picker.landmarks))})

        self.picker.finished.connect(finished)
        self.picker.open()
        return True

    def _load(self, faces: dict, settings: dict | None = None) -> None:
        """Prepare the faces in ``faces`` (role → (Face, path, landmarks)) and the blend off the GUI thread."""
        model, mode, hue = (
            self.model,
            (settings or {}).get("mode", self.mode),
            (settings or {}).get("human_hue", self.human_hue),
        )
        current = {"human": self.human, "artistic": self.artistic}

        def job(progress):
            prepared = dict(current)
            for number, (role, (face, path, landmarks)) in enumerate(faces.items()):
                share = 1.0 / len(faces)

                def staged(fraction, message, number=number, role=role, share=share):
                    progress((number + fraction) * share * 0.9, f"{role} face: {message}")

                progress(number * share * 0.9, f"{role} face: preparing")
                prepared[role] = _prepared_face(face, path, model, landmarks, staged)
            progress(0.92, "preparing the blend")
            blend = facecore.IdentityBlend(
                model, prepared["human"], prepared["artistic"], mode=mode, human_hue=hue
            )
            return prepared, blend

        sources = {
            role: None if path is None else FaceSource(path, landmarks)
            for role, (_, path, landmarks) in faces.items()
        }
        self.task = BackgroundTask(job, self)
        self.progress_dialog = dialog = QtWidgets.QProgressDialog("Loading…", "Cancel", 0, 1000, self)
        dialog.setWindowTitle("embody")
        dialog.setWindowModality(QtCore.Qt.WindowModality.WindowModal)
        dialog.setMinimumDuration(400)
        dialog.setAutoClose(False)
        dialog.setAutoReset(False)
        dialog.canceled.connect(self.cancel_loading)
        self.task.progressed.connect(self._on_progress)
        self.task.succeeded.connect(lambda result: self._loaded(result, sources, settings))
        self.task.failed.connect(self._load_failed)
        self.task.finished.connect(self._task_finished)
        for action in self.open_actions:
            action.setEnabled(False)
        self.task.start()

    def cancel_loading(self) -> None:
        """Stop the running registration at its next stage; what is shown stays."""
        if self.task is not None:
            self.task.requestInterruption()

    def _on_progress(self, fraction: float, message: str) -> None:
        if self.progress_dialog is not None:
            self.progress_dialog.setLabelText(message)
            self.progress_dialog.setValue(int(fraction * 1000))

    def _loaded(self, result, sources: dict, settings: dict | None) -> None:
        try:
            prepared, blend = result
            self.human, self.artistic, self.blend = prepared["human"], prepared["artistic"], blend
            self.sources.update(sources)
            if settings:
                self._restore(settings)
            changed = [self.result_view]
            for role, view in (("human", self.human_view), ("artistic", self.artistic_view)):
                if role in sources:
                    view.show_face(_shown(prepared[role]))
                    changed.append(view)
            self.result_view.show_face(_shown_result(self.blend, self.threshold))
            for view in changed:
                view.render()
            self._show_status(self.threshold)
            for role, source in sources.items():
                if source is not None:
                    self._remember(role, source.path)
            names = ", ".join(
                f"{role} {source.path.name if source else 'demo face'}" for role, source in sources.items()
            )
            self.statusBar().showMessage(f"loaded {names}", 5000)
        except Exception as error:
            self._error(error)

    def _restore(self, settings: dict) -> None:
        """Put mode, hue and slider to a session's values; the blend already has them built in."""
        self.mode, self.human_hue = settings["mode"], settings["human_hue"]
        blockers = [QtCore.QSignalBlocker(w) for w in (self.mode_box, self.hue_slider, self.slider)]
        self.mode_box.setCurrentIndex(list(MODE_LABELS).index(self.mode))
        self.hue_slider.setValue(round(self.human_hue * HUE_STEPS))
        self.slider.setValue(round(settings["threshold"] * SLIDER_STEPS))
        del blockers
        self._committed = {"threshold": self.threshold, "mode": self.mode, "human_hue": self.human_hue}
        self._pending = None
        self.undo_stack.clear()

    def _load_failed(self, error: Exception) -> None:
        if isinstance(error, CancelledError):
            self.statusBar().showMessage("loading cancelled; nothing changed", 5000)
        else:
            self._error(error)

    def _task_finished(self) -> None:
        if self.progress_dialog is not None:
            self.progress_dialog.close()
            self.progress_dialog.deleteLater()
            self.progress_dialog = None
        if self.task is not None:
            self.task.deleteLater()
            self.task = None
        for action in self.open_actions:
            action.setEnabled(True)

    # --- recent files -----------------------------------------------------------------------

    def recent_files(self) -> list[tuple[str, str]]:
        """(role, path) of the recently opened faces, newest first."""
        try:
            entries = json.loads(self.settings.value("recent", "[]"))
        except (TypeError, ValueError):
            return []
        return [(role, path) for role, path in entries if role in ROLES and isinstance(path, str)]

    def _remember(self, role: str, path) -> None:
        entry = (role, str(Path(path).resolve()))
        entries = [entry] + [e for e in self.recent_files() if e != entry]
        self.settings.setValue("recent", json.dumps(entries[:RECENT_LIMIT]))
        self.settings.setValue("folder", str(Path(entry[1]).parent))
        self._refresh_recent()

    def _last_folder(self) -> str:
        return str(self.settings.value("folder", ""))

    def _refresh_recent(self) -> None:
        self.recent_menu.clear()
        entries = self.recent_files()
        for role, path in entries:
            action = self.recent_menu.addAction(f"{Path(path).name}  ({role})")
            action.setToolTip(path)
            action.triggered.connect(
                lambda *_, role=role, path=path: self._guarded(lambda: self.open_face(role, path))
            )
        self.recent_menu.setEnabled(bool(entries))

    # --- sessions and export ----------------------------------------------------------------

    def session(self) -> Session:
        """The window's state as a Session (faces, landmarks, slider, mode, hue)."""
        return Session(
            self.sources["human"], self.sources["artistic"], self.threshold, self.mode, self.human_hue
        )

    def save_session(self, path: str | None = None) -> Path | None:
        """Write the session to ``path`` (from a dialog when not given)."""
        if path is None:
            path, _ = QtWidgets.QFileDialog.getSaveFileName(
                self, "Save session", "session.embody.json", SESSION_FILTER
            )
            if not path:
                return None
        try:
            written = write_session(self.session(), path)
        except Exception as error:
            self._error(error)
            return None
        self.statusBar().showMessage(f"saved session {written.name}", 5000)
        return written

    def open_session(self, path: str | None = None) -> bool:
        """Reopen a saved session; nothing changes unless all of it loads."""
        if self.busy:
            return False
        if path is None:
            path, _ = QtWidgets.QFileDialog.getOpenFileName(
                self, "Open session", self._last_folder(), SESSION_FILTER
            )
            if not path:
                return False
        try:
            session = read_session(path)
            demo_human, demo_artistic = facecore.demo_faces()
            faces = {}
            for role, source, demo in (
                ("human", session.human, demo_human),
                ("artistic", session.artistic, demo_artistic),
            ):
                if source is None:
                    faces[role] = (demo, None, None)
                    continue
                face = facecore.load_face(source.path)
                landmarks = source.landmarks
                if landmarks is None and not is_reference_topology(face.vertices, face.faces):
                    landmarks = sidecar_landmarks(source.path)
                faces[role] = (face, source.path, landmarks)
        except Exception as error:
            self._error(error)
            return False
        self._load(
            faces, {"mode": session.mode, "human_hue": session.human_hue, "threshold": session.threshold}
        )
        return True

    def export_result(self, path: str | None = None) -> list[Path] | None:
        """Write the result at the current threshold (on the artist's own mesh where it has one)."""
        if path is None:
            path, _ = QtWidgets.QFileDialog.getSaveFileName(
                self, "Export result", "character.obj", "OBJ (*.obj)"
            )
            if not path:
                return None
        try:
            scale = facecore.frames.export_scale(self.blend.own_mesh is not None)
            written = facecore.save_obj(self.blend.at(self.threshold), path, scale=scale)
        except Exception as error:
            self._error(error)
            return None
        self.statusBar().showMessage(f"exported {', '.join(p.name for p in written)}")
        return written

    def closeEvent(self, event) -> None:
        self._settle.stop()
        if self.task is not None:
            self.task.requestInterruption()
            self.task.wait()
        if self.picker is not None:
            self.picker.reject()
        for view in self.views:
            view.close()
        # Qt may destroy this object only at exit; the core must not wait for that.
        self.blend = self.model = self.human = self.artistic = None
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


def _faces(human: str | None, artistic: str | None, model) -> tuple[object, object, dict]:
    """The faces to open the window on: files (registered when needed) or the embedded demo faces."""
    demo_human, demo_artistic = facecore.demo_faces()
    faces, sources = {}, {}
    for role, path, demo in (("human", human, demo_human), ("artistic", artistic, demo_artistic)):
        if path is None:
            faces[role], sources[role] = demo, None
            continue
        face = facecore.load_face(path)
        landmarks = None if is_reference_topology(face.vertices, face.faces) else sidecar_landmarks(path)
        faces[role] = _prepared_face(face, path, model, landmarks, None)
        sources[role] = FaceSource(Path(path), landmarks)
    return faces["human"], faces["artistic"], sources


def _grab(window: QtWidgets.QWidget) -> np.ndarray:
    image = window.grab().toImage().convertToFormat(QtGui.QImage.Format.Format_RGB888)
    pixels = np.frombuffer(image.constBits(), np.uint8).reshape(image.height(), image.bytesPerLine())
    return pixels[:, : image.width() * 3].reshape(image.height(), image.width(), 3).copy()


def open_window(
    human: str | None = None,
    artistic: str | None = None,
    threshold: float = 0.5,
    model_path: str | None = None,
) -> EmbodyWindow:
    """Show the window on the given mesh files (the demo faces for what is not given), with the
    model from ``model_path`` or the cached default (built behind a progress dialog the first time)."""
    facecore.blend.check_threshold(threshold)
    app = QtWidgets.QApplication.instance() or QtWidgets.QApplication(sys.argv[:1])
    model = facecore.load_model(model_path) if model_path else _model_with_progress(app)
    human_face, artistic_face, sources = _faces(human, artistic, model)
    window = EmbodyWindow(model, human_face, artistic_face, threshold, sources=sources)
    window.show()
    return window


def run_until_closed() -> int:
    """Run the event loop until the last window closes; the exit code."""
    return QtWidgets.QApplication.instance().exec()


def screenshot(
    path,
    human: str | None = None,
    artistic: str | None = None,
    threshold: float = 0.5,
    model_path: str | None = None,
) -> Path:
    """Open the window on an X display, render it and save it as a PNG (atomically)."""
    from .render import save_png

    facecore.blend.check_threshold(threshold)
    facecore.meshio.check_output_path(Path(path).with_suffix(".obj"))
    window = open_window(human, artistic, threshold, model_path)
    app = QtWidgets.QApplication.instance()
    try:
        for _ in range(10):
            app.processEvents()
        for view in window.views:
            view.render()
        rgb = _grab(window)
    finally:
        window.close()
    return save_png(rgb, path)
