"""Guided landmark picking for a mesh that has no sidecar and is not in the reference topology.

Beside the user's mesh the reference face shows the landmark wanted next; a click on the mesh
(press and release without dragging, so rotating the view does not place a point) puts it there.
Points can be undone and skipped; once three are placed the next one is suggested (its mirror
partner reflected across the face's plane of symmetry, or the reference point carried over), and
Enter accepts the suggestion. Finish writes ``NAME.landmarks.json`` beside the mesh.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyvista as pv
import trimesh
from PySide6 import QtGui, QtWidgets

import facecore
from facecore.landmarks import GUIDED_ORDER, KEY_LANDMARKS, landmark_name, suggest_landmark
from facecore.registration import MIN_LANDMARKS, sidecar_path, write_landmarks

from .views import FaceView, titled

CLICK_SLOP = 4  # pixels a press may move and still count as a click, not a rotation
PLACED, CURRENT, SUGGESTED = "#4cd964", "#ff3b30", "#ffcc00"


class LandmarkPicker(QtWidgets.QDialog):
    """Place iBUG-68 landmarks on ``face`` by clicking; ``landmarks`` holds them after ``accept``.

    Parameters
    ----------
    face : Face
        The mesh to place landmarks on, in its own coordinates.
    reference : Reference
        Shown beside it with the wanted landmark highlighted.
    path : path
        The mesh file; the sidecar is written beside it.
    """

    def __init__(self, face: facecore.Face, reference: facecore.Reference, path, parent=None):
        super().__init__(parent)
        self.setWindowTitle(f"Place landmarks on {Path(path).name}")
        self.resize(1100, 620)
        self.face, self.reference, self.path = face, reference, Path(path)
        self.mesh = trimesh.Trimesh(face.vertices, face.faces, process=False)
        # Marker sizes: a fixed share of each face's bounding-box diagonal.
        self._marker_radius = 0.012 * float(np.linalg.norm(np.ptp(face.vertices, axis=0)))
        self._reference_marker_radius = 0.012 * float(np.linalg.norm(np.ptp(reference.vertices, axis=0)))
        self.landmarks: dict[int, np.ndarray] = {}
        self.sidecar: Path | None = None
        self._cursor = 0
        self._history: list[tuple[int, bool]] = []  # (landmark, placed?) per step, for undo
        self.suggestion: np.ndarray | None = None

        layout = QtWidgets.QVBoxLayout(self)
        self.prompt = QtWidgets.QLabel(self)
        self.prompt.setWordWrap(True)
        layout.addWidget(self.prompt)
        views = QtWidgets.QHBoxLayout()
        self.reference_view = FaceView(self, "reference: the point wanted")
        self.mesh_view = FaceView(self, "your mesh: click the same point")
        views.addWidget(titled(self.reference_view, self), 1)
        views.addWidget(titled(self.mesh_view, self), 1)
        layout.addLayout(views, 1)
        buttons = QtWidgets.QHBoxLayout()
        self.undo_button = self._button(buttons, "Undo last", QtGui.QKeySequence.StandardKey.Undo, self.undo)
        self.skip_button = self._button(buttons, "Skip", QtGui.QKeySequence("S"), self.skip)
        self.suggest_button = self._button(
            buttons, "Use suggestion", QtGui.QKeySequence("Return"), self.accept_suggestion
        )
        buttons.addStretch(1)
        self.finish_button = self._button(buttons, "Finish", QtGui.QKeySequence("Ctrl+Return"), self.finish)
        self._button(buttons, "Cancel", QtGui.QKeySequence("Escape"), self.reject)
        layout.addLayout(buttons)

        reference_face = facecore.Face(reference.vertices, reference.faces)
        self.reference_view.show_face(reference_face)
        self.mesh_view.show_face(face)
        for view in (self.reference_view, self.mesh_view):
            view.view_xy()
            view.reset_camera()
        self._pressed: tuple[int, int] | None = None
        self.mesh_view.iren.add_observer("LeftButtonPressEvent", self._on_press)
        self.mesh_view.iren.add_observer("LeftButtonReleaseEvent", self._on_release)
        self._refresh()

    def _button(self, row, label, shortcut, slot) -> QtWidgets.QPushButton:
        button = QtWidgets.QPushButton(label, self)
        button.setShortcut(shortcut)
        button.setAutoDefault(False)
        button.clicked.connect(slot)
        row.addWidget(button)
        return button

    @property
    def current(self) -> int | None:
        """The landmark wanted next, or None when every one has been placed or skipped."""
        return GUIDED_ORDER[self._cursor] if self._cursor < len(GUIDED_ORDER) else None

    def _on_press(self, *_) -> None:
        self._pressed = self.mesh_view.iren.interactor.GetEventPosition()

    def _on_release(self, *_) -> None:
        try:
            released = self.mesh_view.iren.interactor.GetEventPosition()
            if self._pressed is None or max(abs(a - b) for a, b in zip(released, self._pressed)) > CLICK_SLOP:
                return
            point = self.mesh_view.pick_surface(*released)
            if point is not None:
                self.place(point)
        except Exception as error:  # an exception escaping a VTK/Qt callback aborts the process
            QtWidgets.QMessageBox.critical(self, "embody", str(error))
        finally:
            self._pressed = None

    def place(self, point: np.ndarray) -> None:
        """Put the current landmark at ``point`` (mesh coordinates) and move to the next."""
        if self.current is None:
            return
        self.landmarks[self.current] = np.asarray(point, np.float64)
        self._history.append((self.current, True))
        self._cursor += 1
        self._refresh()

    def skip(self) -> None:
        """Leave the current landmark out."""
        if self.current is None:
            return
        self._history.append((self.current, False))
        self._cursor += 1
        self._refresh()

    def undo(self) -> None:
        """Take back the last placed or skipped landmark."""
        if not self._history:
            return
        index, placed = self._history.pop()
        if placed:
            del self.landmarks[index]
        self._cursor -= 1
        self._refresh()

    def accept_suggestion(self) -> None:
        """Place the current landmark where it is suggested."""
        if self.suggestion is not None:
            self.place(self.suggestion)

    def finish(self) -> None:
        """Write the sidecar beside the mesh and close; needs at least MIN_LANDMARKS points."""
        if len(self.landmarks) < MIN_LANDMARKS:
            return
        try:
            self.sidecar = write_landmarks(self.landmarks, sidecar_path(self.path))
        except OSError as error:
            QtWidgets.QMessageBox.warning(
                self,
                "embody",
                f"{sidecar_path(self.path)}: cannot save the landmarks ({error.strerror or error}); "
                "they are used for this session only",
            )
        self.accept()

    def _refresh(self) -> None:
        index = self.current
        count = len(self.landmarks)
        if index is None:
            text = f"All landmarks done ({count} placed). Press Finish."
        else:
            need = "" if count >= MIN_LANDMARKS else f"; at least {MIN_LANDMARKS} needed to finish"
            optional = "" if index in KEY_LANDMARKS else " (optional: Skip if unsure)"
            text = (
                f"<b>Click the {landmark_name(index)}</b>{optional}<br>"
                f"landmark {index}, step {self._cursor + 1} of {len(GUIDED_ORDER)}; {count} placed{need}. "
                "Drag to rotate; Enter takes the yellow suggestion."
            )
        self.prompt.setText(text)
        self.suggestion = (
            None if index is None else suggest_landmark(index, self.landmarks, self.reference, self.mesh)
        )
        self.finish_button.setEnabled(count >= MIN_LANDMARKS)
        self.undo_button.setEnabled(bool(self._history))
        self.skip_button.setEnabled(index is not None)
        self.suggest_button.setEnabled(self.suggestion is not None)

        scale, reference_scale = self._marker_radius, self._reference_marker_radius
        placed_reference = self.reference.vertices[self.reference.landmarks[sorted(self.landmarks)]]
        self._markers(self.reference_view, "placed", placed_reference, PLACED, reference_scale * 0.6)
        current = None if index is None else self.reference.vertices[self.reference.landmarks[index]][None]
        self._markers(self.reference_view, "current", current, CURRENT, reference_scale)
        placed = np.array([self.landmarks[i] for i in sorted(self.landmarks)]).reshape(-1, 3)
        self._markers(self.mesh_view, "placed", placed, PLACED, scale * 0.6)
        self._markers(
            self.mesh_view,
            "suggested",
            None if self.suggestion is None else self.suggestion[None],
            SUGGESTED,
            scale,
        )
        for view in (self.reference_view, self.mesh_view):
            view.render()

    @staticmethod
    def _markers(view: FaceView, name: str, points, color: str, radius: float) -> None:
        if points is None or len(points) == 0:
            view.remove_actor(name)
            return
        glyphs = pv.PolyData(np.asarray(points, np.float64)).glyph(
            geom=pv.Sphere(radius=radius), scale=False, orient=False
        )
        view.add_mesh(glyphs, color=color, name=name, pickable=False)

    def closeEvent(self, event) -> None:
        self.close_views()
        super().closeEvent(event)

    def done(self, result: int) -> None:
        self.close_views()
        super().done(result)

    def close_views(self) -> None:
        """Close both plotters before the dialog goes (a render window left open crashes at exit otherwise)."""
        for view in (self.reference_view, self.mesh_view):
            if not getattr(view, "_closed", False):
                view.close()
