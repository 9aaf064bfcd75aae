"""What the window shows, without Qt: the two faces, the blend, the slider, the mode, the hue, their
undo history, and the expression pose.

The window draws a ``WindowState`` and forwards its controls to it; tests drive it directly. Work
that takes seconds (registering a mesh, a new blend) is split into a pure function that makes the
new parts (``prepare_faces``, ``WindowState.blend_for``), which the window runs off the GUI
thread, and a quick ``adopt`` that takes them in. The expressions follow the same split: the GUI
thread takes the result's vertices (``result_at``), a worker transfers the shapes (``make_targets``)
and ``adopt_targets`` takes them in if the result is still the one they were made for.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

import facecore
from facecore.arkit import ARKIT_NAMES, UNAVAILABLE, VISEME_NAMES
from facecore.blend import DEFAULT_MODE, MODES, check_amount, check_threshold
from facecore.errors import ParameterError
from facecore.frames import export_scale
from facecore.gltf import GLB_SUFFIX
from facecore.meshio import Face
from facecore.prepare import FaceInput, PreparedFace, blend_input, prepare, prepare_file
from facecore.registration import Registration
from facecore.style import Style

from .session import FaceSource, Session

if TYPE_CHECKING:
    from facecore.expressions import Expressions

ROLES = ("human", "artistic")
CONTROLS = ("threshold", "mode", "human_hue")
UNDO_LIMIT = 200
"""Undo steps kept; older ones are dropped (a whole drag is one step)."""
TARGET_NAMES = tuple(name for name in ARKIT_NAMES if name not in UNAVAILABLE) + VISEME_NAMES
"""The 66 morph targets a user can pose, by the names the exported GLB gives them."""


@dataclass(frozen=True)
class Step:
    """One undoable change of a control."""

    control: str
    old: object
    new: object

    @property
    def text(self) -> str:
        if self.control == "mode":
            return f"mode: {facecore.blend.MODE_LABELS[self.new]}"
        return f"{self.control.replace('_', ' ')} {self.new:.3f}"


@dataclass(frozen=True)
class Loaded:
    """Faces and a blend made off the GUI thread, for ``WindowState.adopt``."""

    faces: dict[str, PreparedFace]
    style: Style
    blend: facecore.IdentityBlend
    mode: str
    human_hue: float


@dataclass(frozen=True)
class ResultAt:
    """A blend's result at one threshold, taken on the GUI thread for ``expressions_at`` on a
    worker: it answers the two calls that function makes of a blend, so the worker never runs the
    blend itself, whose solves write into buffers the GUI thread's drag also writes into."""

    blend: facecore.IdentityBlend
    t: float
    reference_vertices: np.ndarray
    own_vertices: np.ndarray | None

    @property
    def model(self):
        return self.blend.model

    @property
    def own_mesh(self):
        return self.blend.own_mesh

    @property
    def artistic(self):
        return self.blend.artistic

    def vertices_at(self, _t: float) -> np.ndarray:
        return self.reference_vertices

    def own_vertices_at(self, _t: float) -> np.ndarray:
        return self.own_vertices

    @property
    def neutral(self) -> np.ndarray:
        """The result's vertices as the result viewport shows them (canonical frame)."""
        if self.own_vertices is None:
            return self.reference_vertices
        return self.blend.own_mesh.frame.to_canonical(self.own_vertices)


@dataclass(frozen=True)
class Targets:
    """A result's expressions and its 66 targets stacked in ``TARGET_NAMES`` order, (66, n, 3)."""

    blend: facecore.IdentityBlend
    t: float
    neutral: np.ndarray
    expressions: Expressions
    stack: np.ndarray


def make_targets(result: ResultAt) -> Targets:
    """Transfer every expression onto a result (0.1–0.3 s, more on a large own mesh: off the GUI
    thread). The transfer is imported here, on its first use: the window opens without it."""
    from facecore.expressions import character_targets, expressions_at

    expressions = expressions_at(result, result.t)
    targets = character_targets(expressions)
    stack = np.stack([targets[name] for name in TARGET_NAMES])
    return Targets(result.blend, result.t, result.neutral, expressions, stack)


def check_control(control: str, value):
    """A control's value, validated (the slider and hue in [0, 1], the mode one of ``MODES``)."""
    if control == "mode":
        if value not in MODES:
            raise ParameterError(f"mode must be one of {', '.join(MODES)}, got {value!r}")
        return value
    if control == "threshold":
        return check_threshold(value)
    if control == "human_hue":
        return check_amount(value)
    raise ParameterError(f"no control {control!r}")


def as_prepared(face, model) -> PreparedFace:
    """A face in any of the forms the window is given (PreparedFace, FaceInput, Face, Registration)."""
    if isinstance(face, PreparedFace):
        return face
    if isinstance(face, Registration):
        return PreparedFace(FaceInput(face.source), face)
    return prepare(face, model)


def prepare_faces(
    model, inputs: dict[str, FaceInput | Face], progress: Callable[[float, str], None] | None = None
) -> dict[str, PreparedFace]:
    """Prepare each role's input (registering own-topology meshes), with one progress over all."""
    prepared = {}
    for number, (role, source) in enumerate(inputs.items()):
        share = 1.0 / len(inputs)

        def staged(fraction, message, number=number, role=role, share=share):
            if progress is not None:
                progress((number + fraction) * share * 0.9, f"{role} face: {message}")

        staged(0.0, "preparing")
        prepared[role] = prepare(source, model, staged)
    return prepared


def opening_faces(human: str | None, artistic: str | None, model) -> tuple:
    """The faces to open the window on: files (registered when needed) or the embedded demo faces."""
    demo_human, demo_artistic = facecore.demo_faces()
    return tuple(
        demo if path is None else prepare_file(path, model)
        for path, demo in ((human, demo_human), (artistic, demo_artistic))
    )


def open_state(
    human: str | None, artistic: str | None, threshold: float, model_path: str | None
) -> Future[WindowState]:
    """The state the window opens on, made in a thread: the model from ``model_path`` or the cached
    default (which must exist: building it needs the GUI's progress dialog), the faces
    (``opening_faces``) and the first blend. They overlap loading Qt and VTK and building the
    window, which wait mostly on other things than Python (the X server, OpenGL, the linker)."""

    def make() -> WindowState:
        model = facecore.load_model(model_path)
        return WindowState(model, *opening_faces(human, artistic, model), threshold)

    executor = ThreadPoolExecutor(1, thread_name_prefix="embody-open")
    try:
        return executor.submit(make)
    finally:
        executor.shutdown(wait=False)


class WindowState:
    """The window's faces, blend and controls.

    Parameters
    ----------
    model : FaceModel
    human, artistic : PreparedFace, FaceInput or Face
    threshold : float
    mode : str
    human_hue : float
    sources : dict of role to FaceSource, optional
        The files the faces came from, with the landmarks used (``None``: a demo face).
    undo_limit : int
    """

    def __init__(
        self,
        model,
        human,
        artistic,
        threshold: float = 0.5,
        mode: str = DEFAULT_MODE,
        human_hue: float = 0.0,
        *,
        undo_limit: int = UNDO_LIMIT,
    ):
        self.model = model
        self.faces: dict[str, PreparedFace] = {
            role: as_prepared(face, model) for role, face in (("human", human), ("artistic", artistic))
        }
        faces = self.faces
        self.threshold = check_threshold(threshold)
        self.mode = check_control("mode", mode)
        self.human_hue = check_amount(human_hue)
        self.style = Style(model, blend_input(faces["artistic"]))
        self.blend = self.blend_for()
        self._done: deque[Step] = deque(maxlen=undo_limit)
        self._undone: list[Step] = []
        self._committed = {"threshold": self.threshold, "mode": self.mode, "human_hue": self.human_hue}
        self._weights = np.zeros(len(TARGET_NAMES))
        self.targets: Targets | None = None

    # --- the faces and the blend --------------------------------------------------------------

    @property
    def sources(self) -> dict[str, FaceSource | None]:
        return {
            role: None if face.path is None else FaceSource(face.path, face.input.landmarks)
            for role, face in self.faces.items()
        }

    def blend_for(
        self, mode: str | None = None, human_hue: float | None = None, faces=None, style=None
    ) -> facecore.IdentityBlend:
        """A blend of these faces (or ``faces``) in ``mode`` (seconds for an own mesh: run it off
        the GUI thread)."""
        faces = faces or self.faces
        return facecore.IdentityBlend(
            self.model,
            faces["human"],
            style or self.style,
            mode=self.mode if mode is None else mode,
            human_hue=self.human_hue if human_hue is None else human_hue,
        )

    def load(
        self, inputs: dict[str, FaceInput | Face], settings: dict | None = None, progress=None
    ) -> Loaded:
        """Prepare new faces for some roles and their blend (off the GUI thread), keeping the others."""
        settings = settings or {}
        faces = {**self.faces, **prepare_faces(self.model, inputs, progress)}
        if progress is not None:
            progress(0.92, "preparing the blend")
        style = Style(self.model, blend_input(faces["artistic"])) if "artistic" in inputs else self.style
        mode = check_control("mode", settings.get("mode", self.mode))
        hue = check_amount(settings.get("human_hue", self.human_hue))
        return Loaded(faces, style, self.blend_for(mode, hue, faces, style), mode, hue)

    def adopt(self, loaded: Loaded, threshold: float | None = None, *, reset_history: bool = False) -> None:
        """Take in what ``load`` or ``blend_for`` made; a session's values also start a new history."""
        self.faces, self.style, self.blend = loaded.faces, loaded.style, loaded.blend
        self.mode, self.human_hue = loaded.mode, loaded.human_hue
        if threshold is not None:
            self.threshold = check_threshold(threshold)
        if reset_history:
            self._committed = {"threshold": self.threshold, "mode": self.mode, "human_hue": self.human_hue}
            self._done.clear()
            self._undone.clear()

    # --- the controls and their history -------------------------------------------------------

    def set_hue(self, amount: float) -> None:
        self.blend.set_human_hue(amount)
        self.human_hue = check_amount(amount)

    def set_threshold(self, t: float) -> None:
        self.threshold = check_threshold(t)

    def commit(self, control: str, value) -> Step | None:
        """Record a finished change of a control as one undo step (a whole drag is one step)."""
        value = check_control(control, value)
        old = self._committed[control]
        self._committed[control] = value
        if old == value:
            return None
        step = Step(control, old, value)
        self._done.append(step)
        self._undone.clear()
        return step

    @property
    def history(self) -> list[Step]:
        """The undoable steps, oldest first (at most the undo limit)."""
        return list(self._done)

    @property
    def can_undo(self) -> bool:
        return bool(self._done)

    @property
    def can_redo(self) -> bool:
        return bool(self._undone)

    def undo(self) -> Step | None:
        """Take back the last step: the caller puts ``step.control`` to ``step.old``."""
        if not self._done:
            return None
        step = self._done.pop()
        self._undone.append(step)
        self._committed[step.control] = step.old
        return step

    def redo(self) -> Step | None:
        if not self._undone:
            return None
        step = self._undone.pop()
        self._done.append(step)
        self._committed[step.control] = step.new
        return step

    # --- the expression pose -------------------------------------------------------------------

    @property
    def weights(self) -> dict[str, float]:
        return dict(zip(TARGET_NAMES, self._weights.tolist()))

    def set_weight(self, name: str, weight: float) -> None:
        if name not in TARGET_NAMES:
            raise ParameterError(f"no expression target {name!r}")
        self._weights[TARGET_NAMES.index(name)] = check_amount(weight)

    def neutral(self) -> None:
        """Every weight back to 0."""
        self._weights[:] = 0.0

    @property
    def expressions_current(self) -> bool:
        """Whether the targets were made for the result at the slider (a hue changes only the
        colour, so they stay current through it)."""
        targets = self.targets
        return targets is not None and targets.blend is self.blend and targets.t == self.threshold

    def result_at(self) -> ResultAt:
        """The result at the slider, for ``make_targets`` (on the GUI thread: it runs the blend)."""
        blend, t = self.blend, self.threshold
        own = blend.own_vertices_at(t) if blend.own_mesh is not None else None
        return ResultAt(blend, t, blend.vertices_at(t), own)

    def adopt_targets(self, targets: Targets) -> bool:
        """Take in targets made off the GUI thread, unless the result has changed since."""
        own = self.blend.own_mesh
        count = len(own.mesh.vertices) if own is not None else self.model.reference.n_vertices
        if targets.blend is not self.blend or targets.t != self.threshold or targets.stack.shape[1] != count:
            return False
        self.targets = targets
        return True

    def pose_offset(self) -> np.ndarray | None:
        """Σ weight · target (n, 3), or None while the targets are not for the result at the slider."""
        if not self.expressions_current:
            return None
        # Elementwise, not a matrix product: BLAS's threads would keep spinning on the core that
        # the software renderer draws the frame on (a pose frame took 45 ms instead of 22).
        offset = np.zeros(self.targets.stack.shape[1:])
        for index in np.flatnonzero(self._weights):
            offset += self._weights[index] * self.targets.stack[index]
        return offset

    def posed_vertices(self) -> np.ndarray | None:
        """The result at the slider in the pose, or None while the expressions are not current."""
        offset = self.pose_offset()
        return None if offset is None else self.targets.neutral + offset

    def shown_vertices(self, t: float | None = None) -> np.ndarray:
        """The result's vertices at t, posed when the expressions are current for it."""
        vertices = self.result_vertices(t)
        offset = self.pose_offset() if t is None or t == self.threshold else None
        return vertices if offset is None else vertices + offset

    # --- what the viewports show and what is exported -----------------------------------------

    def shown(self, role: str) -> Face:
        """An input as its viewport shows it: the mesh as brought, in the canonical frame."""
        return self.faces[role].shown

    def result_vertices(self, t: float | None = None) -> np.ndarray:
        """The result's vertices in the canonical frame every viewport shares (on the artist's
        own mesh when it has one)."""
        t = self.threshold if t is None else t
        blend = self.blend
        if blend.own_mesh is not None:
            return blend.own_mesh.frame.to_canonical(blend.own_vertices_at(t))
        return blend.vertices_at(t)

    def result_texture(self, t: float | None = None):
        t = self.threshold if t is None else t
        blend = self.blend
        return blend.own_texture_at(t) if blend.own_mesh is not None else blend.texture_at(t)

    def result(self, t: float | None = None) -> Face:
        """The result face in the canonical frame, as the result viewport shows it."""
        return self.blend.in_canonical_frame(self.blend.at(self.threshold if t is None else t))

    def export(self, path) -> list[Path]:
        """Write the result at the slider: a ``.glb`` with its expressions as morph targets (in
        metres; the ones made already when they are current), else OBJ (in the artist's own units
        on their own mesh)."""
        if Path(path).suffix.lower() == GLB_SUFFIX:
            expressions = self.targets.expressions if self.expressions_current else None
            return [facecore.export_glb(self.blend, self.threshold, path, expressions=expressions)]
        scale = export_scale(self.blend.own_mesh is not None)
        return facecore.save_obj(self.blend.at(self.threshold), path, scale=scale)

    def session(self) -> Session:
        sources = self.sources
        return Session(sources["human"], sources["artistic"], self.threshold, self.mode, self.human_hue)
