"""Opening the window: the Qt application, the model (built behind a progress dialog on the
first start, with Cancel and progress in the terminal too), the faces from files or the demo."""

from __future__ import annotations

import os
import sys
from concurrent.futures import Future
from pathlib import Path

import numpy as np

from .window import EmbodyWindow  # isort: skip  (before Qt: see window.py)
from .state import WindowState, open_state, opening_faces  # isort: skip
import facecore  # isort: skip
from facecore.errors import CancelledError  # isort: skip
from PySide6 import QtCore, QtGui, QtWidgets  # isort: skip

APPLICATION = "embody"


def application() -> QtWidgets.QApplication:
    """The Qt application, named, so Qt's settings and caches go under "embody" and not under
    the name of whatever script started the process.

    On Linux it runs on X11 (XWayland under Wayland): VTK draws each viewport into an X window.
    """
    if sys.platform.startswith("linux") and os.environ.get("DISPLAY"):
        os.environ.setdefault("QT_QPA_PLATFORM", "xcb")
    QtWidgets.QApplication.setApplicationName(APPLICATION)
    QtWidgets.QApplication.setOrganizationName(APPLICATION)
    return QtWidgets.QApplication.instance() or QtWidgets.QApplication(sys.argv[:1])


def _model_with_progress(app: QtWidgets.QApplication, terminal=None) -> facecore.FaceModel:
    """The cached model, or one built behind a dialog that can cancel the build."""
    if facecore.model.default_model_path().exists():
        return facecore.load_model()
    dialog = QtWidgets.QProgressDialog("Building the face model (first start only)…", "Cancel", 0, 100)
    dialog.setWindowTitle("embody")
    dialog.setMinimumDuration(0)

    def progress(fraction: float, message: str) -> None:
        if terminal is not None:
            terminal(fraction, message)
        app.processEvents()
        if dialog.wasCanceled():
            raise CancelledError("the first start's model build was cancelled; nothing was saved")
        dialog.setLabelText(f"Building the face model (first start only): {message}")
        dialog.setValue(int(100 * fraction))

    try:
        return facecore.load_model(progress=progress)
    finally:
        dialog.close()


def open_window(
    human: str | None = None,
    artistic: str | None = None,
    threshold: float = 0.5,
    model_path: str | None = None,
    progress=None,
    *,
    pending: Future[WindowState] | None = None,
) -> EmbodyWindow:
    """Show the window on the given mesh files (the demo faces for what is not given), with the
    model from ``model_path`` or the cached default (built behind a progress dialog the first
    time, reporting also to ``progress(fraction, message)``). ``pending`` is the ``open_state``
    of these arguments when the caller started it already (the command line, before Qt loads)."""
    facecore.blend.check_threshold(threshold)
    if pending is None and (model_path or facecore.model.default_model_path().exists()):
        pending = open_state(human, artistic, threshold, model_path)
    app = application()
    if pending is None:
        model = _model_with_progress(app, progress)
        window = EmbodyWindow(model, *opening_faces(human, artistic, model), threshold)
    else:
        window = EmbodyWindow(pending=pending)
    window.show()
    return window


def run_until_closed() -> int:
    """Run the event loop until the last window closes; the exit code."""
    return QtWidgets.QApplication.instance().exec()


def window_pixels(window: EmbodyWindow) -> np.ndarray:
    """The window as shown, (h, w, 3) uint8: Qt's grab of its widgets with each viewport's frame
    laid in (VTK draws those into their own native windows, which a grab cannot read)."""
    image = window.grab().toImage().convertToFormat(QtGui.QImage.Format.Format_RGB888)
    pixels = np.frombuffer(image.constBits(), np.uint8).reshape(image.height(), image.bytesPerLine())
    pixels = pixels[:, : image.width() * 3].reshape(image.height(), image.width(), 3).copy()
    scale = image.devicePixelRatio()
    for view in window.views:
        frame = view.image()
        corner = view.mapTo(window, QtCore.QPoint(0, 0))
        top, left = round(corner.y() * scale), round(corner.x() * scale)
        height, width = pixels[top : top + frame.shape[0], left : left + frame.shape[1]].shape[:2]
        pixels[top : top + height, left : left + width] = frame[:height, :width]
    return pixels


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
        rgb = window_pixels(window)
    finally:
        window.close()
    return save_png(rgb, path)
