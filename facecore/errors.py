"""One error hierarchy for everything the core raises on purpose.

Every error names what it is about (a file, a parameter) and the problem, so the CLI can print
``str(error)`` as its one line and the app can show it in a dialog.
"""

from __future__ import annotations

from pathlib import Path


class EmbodyError(Exception):
    """Base of every error the core raises deliberately."""

    def __init__(self, problem: str, path: str | Path | None = None):
        self.problem = problem
        self.path = None if path is None else Path(path)
        super().__init__(f"{self.path}: {problem}" if self.path is not None else problem)


class InputError(EmbodyError):
    """An input (file, array or parameter) is unusable."""


class MeshFileError(InputError):
    """A mesh file is missing, empty, unreadable or not a triangle mesh."""


class MeshTooLargeError(MeshFileError):
    """A mesh has more vertices or triangles than embody handles (it needs decimating first)."""


class NonFiniteError(InputError):
    """Coordinates or colours contain NaN or infinity."""


class GeometryError(InputError):
    """A face's geometry is unusable: collapsed to a point, a line or a plane, or of a size no unit explains."""


class TopologyError(InputError):
    """A mesh is not in the reference topology (it needs registration first)."""


class ParameterError(InputError):
    """A parameter is out of its range (for example a threshold outside [0, 1])."""


class DatasetError(InputError):
    """A folder of faces cannot be used to build a model."""


class OutputError(EmbodyError):
    """A result cannot be written where it was asked to go."""


class ModelError(EmbodyError):
    """A face model (or its cache file) is invalid or does not match this version."""


class WorkerError(EmbodyError):
    """A worker process died before it finished its work (killed, for example for lack of memory)."""


class CancelledError(EmbodyError):
    """The user stopped a long operation (a registration, a model build) before it finished."""


class SessionError(InputError):
    """A saved session file is missing, corrupt or names inputs that cannot be found."""


class DependencyError(EmbodyError):
    """An optional dependency that a feature needs is not installed (the message names the extra)."""


class ObserverError(InputError):
    """The network observer cannot see a face: its landmarks, or the points it finds, lie outside the render."""


class CacheWarning(UserWarning):
    """The model cache cannot serve as it should: a cache file was unusable (it is rebuilt), or the
    cache folder cannot be written (so every start builds the model again)."""
