"""Long work (registering a mesh, preparing a blend) off the GUI thread, with progress and cancel.

The core reports progress through a ``progress(fraction, message)`` callback; the task's callback
forwards it as a signal and raises ``CancelledError`` once cancellation is requested, which is
how a registration stops between stages without the core knowing about threads.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from PySide6 import QtCore

from facecore.errors import CancelledError


class BackgroundTask(QtCore.QThread):
    """Run ``job(progress)`` in a worker thread; its result or error arrives as a signal.

    Signals are delivered to the GUI thread (queued), so their slots may touch widgets.
    """

    progressed = QtCore.Signal(float, str)
    succeeded = QtCore.Signal(object)
    failed = QtCore.Signal(object)

    def __init__(self, job: Callable[[Callable[[float, str], None]], Any], parent=None):
        super().__init__(parent)
        self.job = job

    def _progress(self, fraction: float, message: str) -> None:
        if self.isInterruptionRequested():
            raise CancelledError("cancelled")
        self.progressed.emit(float(fraction), message)

    def run(self) -> None:
        try:
            result = self.job(self._progress)
            if self.isInterruptionRequested():
                raise CancelledError("cancelled")
        except Exception as error:  # everything must reach the GUI thread as a dialog, not kill the process
            self.failed.emit(error)
            return
        self.succeeded.emit(result)
