"""One way to turn a file into a face ready to blend: load, check, find its landmarks, fix its
units and frame, and register it to the reference when it is not in the reference topology.

Two steps, because a caller with two inputs (the CLI, the window, a session) should refuse a bad
one before the slow work on the other, and before the model loads:

>>> source = read_input("goblin.obj")          # fast: the mesh, its sidecar, registration's checks
>>> face = prepare(source, model)              # slow for an own-topology mesh: the registration

The window, the CLI, the crowd, the evaluation and sessions all go through these two.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .meshio import Face, load_face
from .reference import is_reference_topology, load_reference
from .registration import (
    Registration,
    canonical_face,
    check_registrable,
    read_landmarks,
    register,
    sidecar_landmarks,
    sidecar_path,
)

Progress = Callable[[float, str], None]


@dataclass(frozen=True, eq=False)
class FaceInput:
    """A face as loaded and checked, not yet registered.

    Attributes
    ----------
    face : Face
        The mesh as the file holds it (its own units, axes and topology).
    path : Path or None
        The file (None for an embedded demo face).
    landmarks : dict of int to (3,) float64, or None
        The iBUG-68 landmarks registration will use, in the mesh's own coordinates: those given,
        else the sidecar's; None for a reference-topology face, or when none exist yet
        (``needs_landmarks``: the window's picker places them).
    """

    face: Face
    path: Path | None = None
    landmarks: dict[int, np.ndarray] | None = None

    @property
    def in_reference_topology(self) -> bool:
        return is_reference_topology(self.face.vertices, self.face.faces)

    @property
    def needs_landmarks(self) -> bool:
        """Whether registration still lacks landmarks (none given and no sidecar)."""
        return self.landmarks is None and not self.in_reference_topology

    def with_landmarks(self, landmarks: dict[int, np.ndarray]) -> FaceInput:
        """The same input with landmarks placed by hand, checked as a sidecar's would be."""
        check_registrable(self.face, load_reference(), landmarks=landmarks, path=self.path)
        return FaceInput(self.face, self.path, dict(landmarks))


@dataclass(frozen=True, eq=False)
class PreparedFace:
    """A face ready to blend.

    Attributes
    ----------
    input : FaceInput
        What it was made from.
    registration : Registration
        Its fit to the reference topology (for a reference-topology face, only its units and axes
        fixed); ``registration.face`` is the face in the canonical frame.
    """

    input: FaceInput
    registration: Registration

    @property
    def face(self) -> Face:
        """The face in the reference topology and the canonical frame (centimetres, Y up)."""
        return self.registration.face

    @property
    def own_mesh(self) -> bool:
        """Whether it came as a mesh of its own topology (results can go back onto it)."""
        return not self.input.in_reference_topology

    @property
    def path(self) -> Path | None:
        return self.input.path

    @property
    def shown(self) -> Face:
        """The mesh as the user brought it, in the canonical frame every viewport shares."""
        if self.own_mesh:
            source = self.registration.source
            return source.with_vertices(self.registration.frame.to_canonical(source.vertices))
        return self.face


def read_input(
    path: str | os.PathLike,
    landmarks: str | os.PathLike | dict | None = None,
    *,
    require_landmarks: bool = True,
) -> FaceInput:
    """Load a mesh file and run every check that does not need the model.

    Parameters
    ----------
    path : path
        A mesh (``meshio.MESH_SUFFIXES``).
    landmarks : path or dict, optional
        A landmark file, or landmarks as a dict; the sidecar ``NAME.landmarks.json`` beside the
        mesh when not given.
    require_landmarks : bool
        Refuse an own-topology mesh that has no landmarks (True, the CLI); False lets it through
        with ``needs_landmarks`` set, for a caller that places them (the window's picker).

    Raises
    ------
    MeshFileError, TopologyError, LandmarkError, RegistrationError
    """
    path = Path(path)
    face = load_face(path)
    if is_reference_topology(face.vertices, face.faces):
        return FaceInput(face, path)
    if isinstance(landmarks, (str, os.PathLike)):
        landmarks = read_landmarks(landmarks)
    elif landmarks is None and (require_landmarks or sidecar_path(path).exists()):
        landmarks = sidecar_landmarks(path)
    source = FaceInput(face, path, None if landmarks is None else dict(landmarks))
    if landmarks is not None:
        check_registrable(face, load_reference(), landmarks=landmarks, path=path)
    return source


def prepare(source: FaceInput | Face, model, progress: Progress | None = None) -> PreparedFace:
    """Make a checked input ready to blend: registered unless it is in the reference topology.

    Parameters
    ----------
    source : FaceInput or Face
        A Face is taken as an input without a file (a demo face, or one made in code).
    model : FaceModel or Reference
    progress : callable(fraction, message), optional
        Called through the registration's stages.

    Raises
    ------
    LandmarkError, RegistrationError, CancelledError (from ``progress``)
    """
    if isinstance(source, Face):
        source = FaceInput(source)
    reference = getattr(model, "reference", model)
    registration = register(
        source.face, reference, landmarks=source.landmarks, path=source.path, progress=progress
    )
    return PreparedFace(source, registration)


def prepare_file(
    path: str | os.PathLike,
    model,
    landmarks: str | os.PathLike | dict | None = None,
    progress: Progress | None = None,
) -> PreparedFace:
    """``prepare(read_input(path, landmarks), model, progress)``."""
    return prepare(read_input(path, landmarks), model, progress)


def blend_input(face: PreparedFace | Registration | Face):
    """What the blend takes of a face: its registration when it has a mesh of its own (results
    can go back onto it), else the face in the reference topology."""
    if isinstance(face, PreparedFace):
        return face.registration if face.own_mesh else face.face
    return face


def canonical(face: Face) -> Face:
    """A reference-topology face in the canonical frame."""
    return canonical_face(face, load_reference())
