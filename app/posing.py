"""The expression panel: sliders for a few key shapes, every target's weight, and the worker that
transfers the expressions onto the result whenever it changes.

A weight change redraws only the result viewport's positions and normals, from the targets made
already (neutral + Σ weight · target), as the threshold drag does. When the result changes, the
targets are stale: the viewport shows the neutral result and the panel says so until the new ones
arrive. They are made once the result has held still for ``SETTLE_MS`` and the threshold slider is
let go, so the worker never competes with a drag for the two cores; one worker at a time, as the
transfer writes into buffers of its own.
"""

from __future__ import annotations

import time

from PySide6 import QtCore, QtWidgets

from .state import TARGET_NAMES, make_targets
from .tasks import BackgroundTask

WEIGHT_STEPS = 100
SETTLE_MS = 150
KEY_SHAPES = {
    "jaw open": ("jawOpen",),
    "smile": ("mouthSmileLeft", "mouthSmileRight"),
    "blink": ("eyeBlinkLeft", "eyeBlinkRight"),
    "brow inner up": ("browInnerUp",),
}
"""The panel's sliders, each driving one or two targets."""
WIDTH = 250


class WeightDelegate(QtWidgets.QStyledItemDelegate):
    """A weight cell: shown with two decimals, edited in a spin box over [0, 1]."""

    def displayText(self, value, locale) -> str:
        return f"{float(value):.2f}"

    def createEditor(self, parent, option, index) -> QtWidgets.QWidget:
        editor = QtWidgets.QDoubleSpinBox(parent)
        editor.setRange(0.0, 1.0)
        editor.setSingleStep(0.05)
        editor.setDecimals(2)
        return editor


def weight_slider(parent, tip: str) -> QtWidgets.QSlider:
    slider = QtWidgets.QSlider(QtCore.Qt.Orientation.Horizontal, parent)
    slider.setRange(0, WEIGHT_STEPS)
    slider.setPageStep(WEIGHT_STEPS // 10)
    slider.setToolTip(tip)
    return slider


class ExpressionPanel(QtWidgets.QWidget):
    """The window's expression preview (it reads and poses ``window.state`` and its result view).

    Attributes
    ----------
    sliders : dict of str to QSlider
        The key sliders, by the first target each drives (``jawOpen``, ``mouthSmileLeft``, …).
    table : QTableWidget
        Every target and its weight.
    """

    def __init__(self, window):
        super().__init__(window)
        self.window = window
        self.worker: BackgroundTask | None = None
        self._made: list = []  # what the running worker made, for ``settle`` to take before its signal
        self._failed_for: tuple | None = None
        self.setFixedWidth(WIDTH)
        layout = QtWidgets.QVBoxLayout(self)
        layout.setContentsMargins(4, 0, 0, 0)
        title = QtWidgets.QLabel("expressions", self)
        title.setAlignment(QtCore.Qt.AlignmentFlag.AlignCenter)
        layout.addWidget(title)
        self.status = QtWidgets.QLabel(self)
        self.status.setWordWrap(True)
        layout.addWidget(self.status)

        keys = QtWidgets.QGridLayout()
        self.sliders: dict[str, QtWidgets.QSlider] = {}
        for row, (label, names) in enumerate(KEY_SHAPES.items()):
            slider = weight_slider(self, f"{label}: {' and '.join(names)}")
            slider.valueChanged.connect(lambda value, names=names: self._set(names, value / WEIGHT_STEPS))
            keys.addWidget(QtWidgets.QLabel(label, self), row, 0)
            keys.addWidget(slider, row, 1)
            self.sliders[names[0]] = slider
        layout.addLayout(keys)

        self.table = QtWidgets.QTableWidget(len(TARGET_NAMES), 2, self)
        self.table.setHorizontalHeaderLabels(["target", "weight"])
        self.table.verticalHeader().hide()
        self.table.verticalHeader().setDefaultSectionSize(self.fontMetrics().height() + 4)
        self.table.horizontalHeader().setSectionResizeMode(0, QtWidgets.QHeaderView.ResizeMode.Stretch)
        self.table.horizontalHeader().setSectionResizeMode(
            1, QtWidgets.QHeaderView.ResizeMode.ResizeToContents
        )
        self.table.setSelectionBehavior(QtWidgets.QAbstractItemView.SelectionBehavior.SelectRows)
        self.table.setSelectionMode(QtWidgets.QAbstractItemView.SelectionMode.SingleSelection)
        self.table.setItemDelegateForColumn(1, WeightDelegate(self.table))
        flags = QtCore.Qt.ItemFlag.ItemIsSelectable | QtCore.Qt.ItemFlag.ItemIsEnabled
        for row, name in enumerate(TARGET_NAMES):
            item = QtWidgets.QTableWidgetItem(name)
            item.setFlags(flags)
            self.table.setItem(row, 0, item)
            weight = QtWidgets.QTableWidgetItem()
            weight.setData(QtCore.Qt.ItemDataRole.EditRole, 0.0)
            weight.setFlags(flags | QtCore.Qt.ItemFlag.ItemIsEditable)
            self.table.setItem(row, 1, weight)
        self.table.itemChanged.connect(self._on_item)
        self.table.currentCellChanged.connect(lambda row, *_: self._show_selected(row))
        layout.addWidget(self.table, 1)

        selected = QtWidgets.QHBoxLayout()
        self.selected_label = QtWidgets.QLabel(self)
        self.selected_slider = weight_slider(self, "the selected target's weight")
        self.selected_slider.valueChanged.connect(self._on_selected_slider)
        selected.addWidget(self.selected_label)
        selected.addWidget(self.selected_slider, 1)
        layout.addLayout(selected)
        self.neutral_button = QtWidgets.QPushButton("Neutral", self)
        self.neutral_button.setToolTip("every weight back to 0")
        self.neutral_button.clicked.connect(self.neutral)
        layout.addWidget(self.neutral_button)

        self.timer = QtCore.QTimer(self)
        self.timer.setSingleShot(True)
        self.timer.timeout.connect(self._start)
        self.table.setCurrentCell(TARGET_NAMES.index("jawOpen"), 1)
        self.result_changed()

    # --- the weights ------------------------------------------------------------------------

    def _set(self, names, weight: float) -> None:
        state = self.window.state
        for name in names:
            state.set_weight(name, weight)
        self._show_weights(names)
        self.redraw()

    def _on_item(self, item: QtWidgets.QTableWidgetItem) -> None:
        if item.column() == 1:
            name = TARGET_NAMES[item.row()]
            self._set((name,), min(max(float(item.data(QtCore.Qt.ItemDataRole.EditRole)), 0.0), 1.0))

    def _on_selected_slider(self, value: int) -> None:
        row = self.table.currentRow()
        if row >= 0:
            self._set((TARGET_NAMES[row],), value / WEIGHT_STEPS)

    def _show_selected(self, row: int) -> None:
        if row < 0:
            return
        name = TARGET_NAMES[row]
        self.selected_label.setText(name)
        with QtCore.QSignalBlocker(self.selected_slider):
            self.selected_slider.setValue(round(self.window.state.weights[name] * WEIGHT_STEPS))

    def _show_weights(self, names) -> None:
        """Put the controls showing ``names`` to their weights, without feeding back."""
        weights = self.window.state.weights
        with QtCore.QSignalBlocker(self.table):
            for name in names:
                self.table.item(TARGET_NAMES.index(name), 1).setData(
                    QtCore.Qt.ItemDataRole.EditRole, weights[name]
                )
        for shape_names in KEY_SHAPES.values():
            if set(shape_names) & set(names):
                mean = sum(weights[name] for name in shape_names) / len(shape_names)
                with QtCore.QSignalBlocker(self.sliders[shape_names[0]]):
                    self.sliders[shape_names[0]].setValue(round(mean * WEIGHT_STEPS))
        self._show_selected(self.table.currentRow())

    def neutral(self) -> None:
        """Every weight back to 0, and the result shown neutral."""
        self.window.state.neutral()
        self._show_weights(TARGET_NAMES)
        self.redraw()

    def redraw(self) -> None:
        """Show the pose in the result viewport: its positions and normals only."""
        window = self.window
        started = time.perf_counter()
        vertices = window.state.posed_vertices()
        if vertices is None:  # stale: the neutral result is shown, and the new targets will pose it
            return
        posed = time.perf_counter()
        window.result_view.update_face(vertices)
        window.last_update = {"core": posed - started, **window.result_view.timings}

    # --- the targets, made off the GUI thread -----------------------------------------------

    def result_changed(self) -> None:
        """The result may have changed: if its targets are stale, say so and make new ones soon."""
        state = self.window.state
        if state.expressions_current:
            seconds = state.targets.expressions.seconds
            self._say(f"expressions ready for t = {state.threshold:.3f} (transferred in {seconds:.2f} s)")
            return
        if (state.blend, state.threshold) == self._failed_for:
            return  # the failure stays said; the same result would fail again
        self._say("expressions: updating for the new result (shown neutral until then)…")
        self.timer.start(SETTLE_MS)

    def _say(self, text: str) -> None:
        if self.status.text() != text:
            self.status.setText(text)

    def _start(self) -> None:
        window, state = self.window, self.window.state
        if state is None or state.expressions_current or self.worker is not None:
            return  # closed, done, or made when the running worker finishes
        if window.slider.isSliderDown() or (window.isVisible() and not all(v.framed for v in window.views)):
            self.timer.start(SETTLE_MS)  # a drag, and the window's first frames, come first
            return
        key = (state.blend, state.threshold)
        if key == self._failed_for:
            return
        result, made = state.result_at(), []
        self._made = made

        def job(_progress):
            made.append(make_targets(result))
            return made[0]

        self.worker = BackgroundTask(job, self)
        self.worker.succeeded.connect(self._arrived)
        self.worker.failed.connect(lambda error: self._failed(key, error))
        self.worker.finished.connect(self._worker_finished)
        self.worker.start()

    def _arrived(self, targets) -> None:
        state = self.window.state
        if state is None or targets is state.targets:
            return
        if state.adopt_targets(targets):
            self.redraw()
            self.result_changed()

    def _failed(self, key, error: Exception) -> None:
        self._failed_for = key
        self._say(f"expressions failed: {error}")

    def _worker_finished(self) -> None:
        self.worker.deleteLater()
        self.worker = None
        if self.window.state is not None and not self.window.state.expressions_current:
            self.result_changed()

    def settle(self) -> None:
        """Make the targets current now, on this thread (for an export): wait for the running
        worker and take what it made, or transfer here if that was for an older result."""
        state = self.window.state
        self.timer.stop()
        if self.worker is not None:
            self.worker.wait()
            if self._made:
                self._arrived(self._made[0])
        if not state.expressions_current:
            self._arrived(make_targets(state.result_at()))

    def stop(self) -> None:
        """Stop making targets (the window closes), and let go of the last ones made: they hold
        the blend and so the model, whose Cholesky factor must be freed before the interpreter
        tears cholespy down, while the window itself may live on in a frozen cycle (cli.entry)."""
        self.timer.stop()
        if self.worker is not None:
            self.worker.wait()
            self.worker.job = None
        self._made = []
