"""The desktop window: human, result and artistic face side by side, and the identity slider.

The window draws a ``state.WindowState`` (the faces, the blend, the controls and their undo
history) and forwards its controls to it. Only the result viewport re-renders on a slider change,
and its mesh is updated in place. A slider event is solved at once, and the mouse moves that
arrive meanwhile are compressed, so the picture never lags behind the slider. Loading a face and
switching the mode run in a worker thread behind a progress dialog that can cancel them; the
window keeps what it shows until the new blend is ready, and keeps it for good if that fails.
The expression panel beside the viewports (``posing``) poses the result.
"""

from __future__ import annotations

import time
from concurrent.futures import Future
from typing import TYPE_CHECKING

# Everything big is imported before Qt on purpose: once PySide6 is loaded it reads the source of
# every module imported after it (its __feature__ check), which cost about a second at start.
# The views bring VTK and then Qt.
import facecore  # isort: skip
from facecore.blend import MODE_LABELS  # isort: skip
from facecore.errors import CancelledError  # isort: skip
from .views import FaceView, titled  # isort: skip
from PySide6 import QtCore, QtGui, QtWidgets  # isort: skip

from .files import FileActions
from .posing import ExpressionPanel
from .recent import RecentFiles
from .state import Loaded, WindowState
from .tasks import BackgroundTask

if TYPE_CHECKING:
    from .picker import LandmarkPicker

SLIDER_STEPS = 1000
HUE_STEPS = 100
SIZE = (1500, 680)
"""The window's size where the screen has room; a smaller screen gets 90 % of it."""


class EmbodyWindow(FileActions, QtWidgets.QMainWindow):
    """Three linked viewports (human, result, artistic), the threshold slider and the expressions.

    Parameters
    ----------
    model : FaceModel
    human, artistic : PreparedFace, FaceInput, Face or Registration
    threshold : float
        The slider's start value in [0, 1].
    settings : QSettings, optional
        Where recent files are kept (the user's embody settings by default).
    pending : Future of WindowState, optional
        Instead of the four above: the state being made in another thread (``state.open_state``),
        waited for once the viewports exist.
    """

    def __init__(
        self,
        model: facecore.FaceModel | None = None,
        human=None,
        artistic=None,
        threshold=0.5,
        *,
        settings=None,
        pending: Future[WindowState] | None = None,
    ):
        super().__init__()
        self.setWindowTitle("embody")
        self._fit_screen()
        self.state = WindowState(model, human, artistic, threshold) if pending is None else None
        self.recent = RecentFiles(settings if settings is not None else QtCore.QSettings("embody", "embody"))
        self.task: BackgroundTask | None = None
        self.picker: LandmarkPicker | None = None
        self.progress_dialog: QtWidgets.QProgressDialog | None = None
        self.last_update: dict[str, float] = {}
        self._restoring = False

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
        if pending is not None:
            try:
                self.state = pending.result()
            except BaseException:
                for view in self.views:  # their render windows must not outlive a window never shown
                    view.close()
                raise
        self.posing = ExpressionPanel(self)
        views.addWidget(self.posing)
        self._build_menus()

        self.human_view.show_face(self.state.shown("human"))
        self.result_view.show_face(self.state.result())
        self.artistic_view.show_face(self.state.shown("artistic"))
        self._link_cameras()

        self._pending: float | None = None
        self._updating = False
        threshold = self.state.threshold
        self.slider.setValue(round(threshold * SLIDER_STEPS))  # before it is connected: shown already
        self.slider.valueChanged.connect(self._on_slider)
        self.slider.sliderReleased.connect(lambda: self._commit("threshold", self.threshold))
        self.mode_box.currentIndexChanged.connect(self._on_mode)
        self.hue_slider.valueChanged.connect(self._on_hue)
        self.hue_slider.sliderReleased.connect(lambda: self._commit("human_hue", self.state.human_hue))
        self._show_status(threshold)

    @property
    def blend(self) -> facecore.IdentityBlend:
        return self.state.blend

    @property
    def mode(self) -> str:
        return self.state.mode

    # --- layout -----------------------------------------------------------------------------

    def _fit_screen(self) -> None:
        screen = QtGui.QGuiApplication.primaryScreen()
        room = screen.availableGeometry() if screen is not None else None
        if room is None or (room.width() >= SIZE[0] and room.height() >= SIZE[1]):
            self.resize(*SIZE)
        else:
            self.resize(min(SIZE[0], int(0.9 * room.width())), min(SIZE[1], int(0.9 * room.height())))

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

    def _link_cameras(self) -> None:
        camera = self.result_view.renderer.GetActiveCamera()
        for view in self.views:
            view.renderer.SetActiveCamera(camera)
            view.view_xy()
        self.result_view.reset_camera()
        camera.Zoom(1.25)
        for view in self.views:
            view.style.AddObserver("InteractionEvent", lambda *_, source=view: self._render_others(source))
            view.render()

    def _render_others(self, source) -> None:
        for view in self.views:
            if view is not source:
                view.render()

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
        """Whether a face, session or mode is still loading (a picker is open or a task is running)."""
        return self.task is not None or self.picker is not None

    def _on_slider(self, value: int) -> None:
        self._pending = value / SLIDER_STEPS
        if not self.slider.isSliderDown():
            self._commit("threshold", self._pending)
        if not self._updating:
            self._apply_pending()

    def _apply_pending(self) -> None:
        """Show the newest slider value, and any that arrives meanwhile.

        Solved inside the slider's event rather than on a zero timer, and the whole result every
        time, geometry and texture, also while the slider is held (a frame is within the 33 ms
        of 30 Hz in software rendering; docs/benchmarks.md); mouse moves that arrive meanwhile
        are compressed by Qt, so the picture never lags behind the slider.
        """
        self._updating = True
        try:
            while self._pending is not None:
                self._apply(self._pending)
        finally:
            self._updating = False

    def _apply(self, t: float) -> None:
        self._pending = None
        try:
            started = time.perf_counter()
            self.state.set_threshold(t)
            vertices = self.state.shown_vertices(t)
            texture = self.state.result_texture(t)
            solved = time.perf_counter()
            self.result_view.update_face(vertices, texture)
        except Exception as error:  # an exception escaping a Qt slot aborts the process
            self._error(error)
            return
        self.last_update = {"core": solved - started, **self.result_view.timings}
        self.posing.result_changed()
        self._show_status(t)

    def _commit(self, control: str, value) -> None:
        if not self._restoring:
            self.state.commit(control, value)
            self._refresh_history()

    def _refresh_history(self) -> None:
        history = self.state.history
        self.undo_action.setEnabled(self.state.can_undo)
        self.undo_action.setText(f"&Undo {history[-1].text}" if history else "&Undo")
        self.redo_action.setEnabled(self.state.can_redo)

    def undo(self) -> None:
        step = self.state.undo()
        if step is not None:
            self._set_control(step.control, step.old)

    def redo(self) -> None:
        step = self.state.redo()
        if step is not None:
            self._set_control(step.control, step.new)

    def _set_control(self, control: str, value) -> None:
        """Put a control to ``value`` without recording it (undo, redo)."""
        self._restoring = True
        try:
            if control == "threshold":
                self.slider.setValue(round(value * SLIDER_STEPS))
            elif control == "mode":
                self.mode_box.setCurrentIndex(self.mode_box.findData(value))
            else:
                self.hue_slider.setValue(round(value * HUE_STEPS))
        finally:
            self._restoring = False
        self._refresh_history()

    def _on_mode(self, index: int) -> None:
        """A new mode's blend is made off the GUI thread (seconds on an own mesh); the old one
        stays on screen until it is ready."""
        mode, state, record = self.mode_box.itemData(index), self.state, not self._restoring
        if mode == state.mode:
            return
        if self.busy:
            self.statusBar().showMessage("still loading; wait or cancel it first")
            blocker = QtCore.QSignalBlocker(self.mode_box)
            self.mode_box.setCurrentIndex(self.mode_box.findData(state.mode))
            del blocker
            return

        def job(progress):
            progress(0.1, f"preparing {MODE_LABELS[mode]}")
            return Loaded(state.faces, state.style, state.blend_for(mode), mode, state.human_hue)

        def done(loaded: Loaded) -> None:
            self._adopt(loaded)
            if record:
                self._commit("mode", mode)

        self._run(job, done, f"preparing {MODE_LABELS[mode]}…")

    def _on_hue(self, value: int) -> None:
        amount = value / HUE_STEPS
        try:
            self.state.set_hue(amount)
        except Exception as error:
            self._error(error)
            return
        if not self.hue_slider.isSliderDown():
            self._commit("human_hue", amount)
        self._on_slider(self.slider.value())

    def _show_status(self, t: float) -> None:
        self.value_label.setText(f"t = {t:.3f}")
        message = self.state.blend.describe(t)
        if self.last_update:
            update = self.last_update
            message += (
                f"   |   core {update['core'] * 1e3:.1f} ms, "
                f"render {(update['upload'] + update['render']) * 1e3:.1f} ms"
            )
        self.statusBar().showMessage(message)

    def _run(self, job, done, label: str) -> None:
        """Run ``job(progress)`` in a worker thread behind a progress dialog; ``done(result)`` after."""
        self.task = BackgroundTask(job, self)
        self.progress_dialog = dialog = QtWidgets.QProgressDialog(label, "Cancel", 0, 1000, self)
        dialog.setWindowTitle("embody")
        dialog.setWindowModality(QtCore.Qt.WindowModality.WindowModal)
        dialog.setMinimumDuration(400)
        dialog.setAutoClose(False)
        dialog.setAutoReset(False)
        dialog.canceled.connect(self.cancel_loading)
        self.task.progressed.connect(self._on_progress)
        self.task.succeeded.connect(lambda result: self._guarded(lambda: done(result)))
        self.task.failed.connect(self._load_failed)
        self.task.finished.connect(self._task_finished)
        for action in self.open_actions:
            action.setEnabled(False)
        self.task.start()

    def _adopt(self, loaded: Loaded, threshold: float | None = None, *, roles=(), session=False) -> None:
        """Show what a task made: new faces, a new mode's blend, a session's values."""
        self.state.adopt(loaded, threshold, reset_history=session)
        blockers = [QtCore.QSignalBlocker(w) for w in (self.mode_box, self.hue_slider, self.slider)]
        self.mode_box.setCurrentIndex(self.mode_box.findData(self.state.mode))
        self.hue_slider.setValue(round(self.state.human_hue * HUE_STEPS))
        self.slider.setValue(round(self.state.threshold * SLIDER_STEPS))
        del blockers
        self._pending = None
        changed = [self.result_view]
        for role, view in (("human", self.human_view), ("artistic", self.artistic_view)):
            if role in roles:
                view.show_face(self.state.shown(role))
                changed.append(view)
        self.result_view.show_face(self.state.result())
        for view in changed:
            view.render()
        self.posing.result_changed()
        self._refresh_history()
        self._show_status(self.threshold)

    def cancel_loading(self) -> None:
        """Stop the running task at its next stage; what is shown stays."""
        if self.task is not None:
            self.task.requestInterruption()

    def _on_progress(self, fraction: float, message: str) -> None:
        if self.progress_dialog is not None:
            self.progress_dialog.setLabelText(message)
            self.progress_dialog.setValue(int(fraction * 1000))

    def _load_failed(self, error: Exception) -> None:
        blocker = QtCore.QSignalBlocker(self.mode_box)
        self.mode_box.setCurrentIndex(self.mode_box.findData(self.state.mode))
        del blocker
        if isinstance(error, CancelledError):
            self.statusBar().showMessage("cancelled; nothing changed", 5000)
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

    def closeEvent(self, event) -> None:
        if self.task is not None:
            self.task.requestInterruption()
            self.task.wait()
        self.posing.stop()
        if self.picker is not None:
            self.picker.reject()
        for view in self.views:
            view.close()
        # Qt may destroy this object only at exit; the core must not wait for that.
        self.state = None
        super().closeEvent(event)
