"""The window's File and Edit menus and what they do: open a face (from a dialog, a drop, the
recent list or the demo faces, with the landmark picker for a mesh without landmarks), open and
save sessions, export the result (OBJ, or GLB with its expressions), undo and redo. The work runs
through the window's background task; the faces shown stay until the new ones are ready, and for
good if anything fails."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import facecore  # isort: skip
from facecore.gltf import GLB_SUFFIX  # isort: skip
from facecore.prepare import read_input  # isort: skip
from PySide6 import QtGui, QtWidgets  # isort: skip

from .session import SESSION_FILTER, read_session, write_session
from .state import ROLES, Loaded

if TYPE_CHECKING:
    from .picker import LandmarkPicker

EXPORT_FILTER = "OBJ (*.obj);;glTF binary (*.glb)"
PHOTO_FILTER = "Images (*.png *.jpg *.jpeg *.webp *.bmp *.tif *.tiff);;All files (*)"
MESH_FILTER = f"Meshes ({' '.join('*' + suffix for suffix in facecore.meshio.MESH_SUFFIXES)});;All files (*)"


class FileActions:
    """The menus of ``EmbodyWindow`` (a mixin: it reads the window's state, recent files,
    background task and viewports)."""

    picker: LandmarkPicker | None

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
        self.open_actions.append(self._action("Open human from &photo…", self.open_photo, menu=menu))
        self.recent_menu = menu.addMenu("Open &recent")
        demo_menu = menu.addMenu("&Demo faces")
        for name in facecore.demo.DEMO_MESHES:
            role = "human" if name == "human" else "artistic"
            path = str(facecore.demo.demo_mesh_path(name))
            self.open_actions.append(
                self._action(
                    f"{name} ({role}, own topology)",
                    lambda role=role, path=path: self.open_face(role, path),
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
        self.undo_action = self._action("&Undo", self.undo, QtGui.QKeySequence.StandardKey.Undo, edit)
        self.redo_action = self._action("&Redo", self.redo, QtGui.QKeySequence.StandardKey.Redo, edit)
        self.redo_action.setShortcuts(
            [QtGui.QKeySequence.StandardKey.Redo, QtGui.QKeySequence("Ctrl+Shift+Z")]
        )
        self._refresh_history()
        self._refresh_recent()

    # --- loading faces ----------------------------------------------------------------------

    def open_face(self, role: str, path: str | None = None, landmarks: dict | None = None) -> bool:
        """Load a human or artistic face, from a dialog when no path is given.

        A mesh in the reference topology is used as it is; any other is registered, with the
        given landmarks, its sidecar, or landmarks placed in the picker when it has neither.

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
                self, f"Open {role} face", self.recent.folder(), MESH_FILTER
            )
            if not path:
                return False
        try:
            source = read_input(path, landmarks, require_landmarks=False)
        except Exception as error:  # an exception escaping a Qt slot aborts the process
            self._error(error)
            return False
        if source.needs_landmarks:
            return self._pick_landmarks(role, source)
        self._load({role: source})
        return True

    def open_photo(self, path: str | None = None) -> bool:
        """Make the human face from a photograph (``facecore.photo``), off the GUI thread.

        Returns
        -------
        bool
            False when nothing will change (cancelled, busy); True when the face is loading.
        """
        if self.busy:
            self.statusBar().showMessage("still loading the last face; wait or cancel it first")
            return False
        if path is None:
            path, _ = QtWidgets.QFileDialog.getOpenFileName(
                self, "Open human from photo", self.recent.folder(), PHOTO_FILTER
            )
            if not path:
                return False
        state = self.state

        def job(progress):
            from facecore.photo import face_from_photo

            if progress is not None:
                progress(0.05, "finding the face in the photo")
            made = face_from_photo(path, state.model)
            return made, state.load({"human": made.face}, None, progress)

        def done(result) -> None:
            made, loaded = result
            self._adopt(loaded, None, roles=["human"], session=False)
            notes = "; ".join(made.messages)
            self.statusBar().showMessage(
                f"made the human from {Path(path).name}" + (f" ({notes})" if notes else "")
            )

        self._run(job, done, "Reading the photo…")
        return True

    def _pick_landmarks(self, role: str, source) -> bool:
        from .picker import LandmarkPicker  # with trimesh, which the default start does without

        self.picker = LandmarkPicker(source.face, self.state.model.reference, source.path, self)

        def finished(result: int) -> None:
            picker, self.picker = self.picker, None
            picker.deleteLater()
            if result == QtWidgets.QDialog.DialogCode.Accepted:
                self._guarded(lambda: self._load({role: source.with_landmarks(dict(picker.landmarks))}))

        self.picker.finished.connect(finished)
        self.picker.open()
        return True

    def _load(self, inputs: dict, settings: dict | None = None) -> None:
        """Prepare the inputs (role → FaceInput or Face) and their blend off the GUI thread."""
        state = self.state

        def job(progress):
            return state.load(inputs, settings, progress)

        def done(loaded: Loaded) -> None:
            self._adopt(
                loaded,
                settings["threshold"] if settings else None,
                roles=list(inputs),
                session=bool(settings),
            )
            for role in inputs:
                source = state.sources[role]
                if source is not None:
                    self.recent.remember(role, source.path)
            self._refresh_recent()
            names = ", ".join(f"{role} {state.faces[role].face.name or 'face'}" for role in inputs)
            self.statusBar().showMessage(f"loaded {names}", 5000)

        self._run(job, done, "Loading…")

    def _refresh_recent(self) -> None:
        self.recent_menu.clear()
        entries = self.recent.entries()
        for role, path in entries:
            action = self.recent_menu.addAction(f"{Path(path).name}  ({role})")
            action.setToolTip(path)
            action.triggered.connect(
                lambda *_, role=role, path=path: self._guarded(lambda: self.open_face(role, path))
            )
        self.recent_menu.setEnabled(bool(entries))

    # --- sessions and export ----------------------------------------------------------------

    def save_session(self, path: str | None = None) -> Path | None:
        """Write the session to ``path`` (from a dialog when not given)."""
        if path is None:
            path, _ = QtWidgets.QFileDialog.getSaveFileName(
                self, "Save session", "session.embody.json", SESSION_FILTER
            )
            if not path:
                return None
        try:
            written = write_session(self.state.session(), path)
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
                self, "Open session", self.recent.folder(), SESSION_FILTER
            )
            if not path:
                return False
        try:
            session = read_session(path)
            demo = dict(zip(ROLES, facecore.demo_faces()))
            inputs = {
                role: demo[role] if source is None else read_input(source.path, source.landmarks)
                for role, source in (("human", session.human), ("artistic", session.artistic))
            }
        except Exception as error:
            self._error(error)
            return False
        settings = {"mode": session.mode, "human_hue": session.human_hue, "threshold": session.threshold}
        self._load(inputs, settings)
        return True

    def export_result(self, path: str | None = None) -> list[Path] | None:
        """Write the result at the current threshold (on the artist's own mesh where it has one):
        OBJ, or GLB with the expressions as morph targets."""
        if path is None:
            path, chosen = QtWidgets.QFileDialog.getSaveFileName(
                self, "Export result", "character.obj", EXPORT_FILTER
            )
            if not path:
                return None
            if not Path(path).suffix:
                path += GLB_SUFFIX if GLB_SUFFIX in chosen else ".obj"
        try:
            if Path(path).suffix.lower() == GLB_SUFFIX:
                # like the OBJ export, on this thread; the targets the pose uses when current
                self.posing.settle()
            written = self.state.export(path)
        except Exception as error:
            self._error(error)
            return None
        self.statusBar().showMessage(f"exported {', '.join(p.name for p in written)}")
        return written
