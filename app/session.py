"""A saved session: which faces are loaded (and their landmarks), the slider, the mode, the hue.

The file is small JSON, written atomically::

    {"embody_session": 1,
     "human": {"path": "faces/anna.ply", "landmarks": {"ibug68": {"36": [x, y, z], ...}}},
     "artistic": null,
     "threshold": 0.4, "mode": "imprint", "human_hue": 0.0}

A face of ``null`` is the embedded demo face. Paths are stored relative to the session file's
folder (so a project folder can move) and absolute as a fallback. Landmarks are stored inline, so
a session reopens the same registration even if the sidecar has changed or is gone.
"""

from __future__ import annotations

import errno
import json
import numbers
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from facecore.blend import DEFAULT_MODE, MODES, check_amount, check_threshold
from facecore.errors import EmbodyError, SessionError
from facecore.meshio import atomic_file
from facecore.registration import LandmarkError, parse_landmarks

FORMAT = 1
SESSION_FILTER = "embody session (*.embody.json *.json);;All files (*)"


@dataclass(frozen=True)
class FaceSource:
    """Where a loaded face came from: its file and the landmarks it was registered with (if any)."""

    path: Path
    landmarks: dict[int, np.ndarray] | None = None


@dataclass(frozen=True)
class Session:
    """Everything needed to reopen the window as it was; ``None`` faces are the demo faces."""

    human: FaceSource | None
    artistic: FaceSource | None
    threshold: float
    mode: str
    human_hue: float


def _face_entry(source: FaceSource | None, folder: Path):
    if source is None:
        return None
    absolute = source.path.resolve()
    try:
        relative = os.path.relpath(absolute, folder)
    except ValueError:  # another drive on Windows
        relative = str(absolute)
    entry = {"path": relative, "absolute": str(absolute)}
    if source.landmarks is not None:
        entry["landmarks"] = {
            "ibug68": {str(k): [float(c) for c in v] for k, v in sorted(source.landmarks.items())}
        }
    return entry


def write_session(session: Session, path: str | os.PathLike) -> Path:
    """Write ``session`` to ``path`` atomically; returns the path."""
    path = Path(path)
    folder = path.resolve().parent
    data = {
        "embody_session": FORMAT,
        "human": _face_entry(session.human, folder),
        "artistic": _face_entry(session.artistic, folder),
        "threshold": session.threshold,
        "mode": session.mode,
        "human_hue": session.human_hue,
    }
    try:
        with atomic_file(path) as stream:
            stream.write(json.dumps(data, indent=1).encode())
    except EmbodyError:
        raise
    except OSError as error:
        raise SessionError(f"cannot write the session ({error.strerror or error})", path) from None
    return path


def _landmarks(entry, path: Path) -> dict[int, np.ndarray] | None:
    if entry is None:
        return None
    try:
        return parse_landmarks(entry, path)
    except LandmarkError as error:
        raise SessionError(error.problem, path) from None


def _face_source(entry, role: str, folder: Path, path: Path) -> FaceSource | None:
    if entry is None:
        return None
    if not isinstance(entry, dict) or not isinstance(entry.get("path"), str):
        raise SessionError(f'the {role} face needs a "path"', path)
    candidates = [folder / entry["path"]]
    if isinstance(entry.get("absolute"), str):
        candidates.append(Path(entry["absolute"]))
    found = next((c for c in candidates if c.is_file()), None)
    if found is None:
        raise SessionError(f"the {role} face {entry['path']} is not there any more", path)
    return FaceSource(found, _landmarks(entry.get("landmarks"), path))


def _is_number(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _number(data: dict, key: str, default: float, path: Path) -> float:
    """The number at ``key``; text such as ``"0.7"`` and bools are refused, not converted."""
    value = data.get(key, default)
    if not _is_number(value):
        raise SessionError(f'"{key}" must be a number, not {json.dumps(value)[:40]}', path)
    return value


def read_session(path: str | os.PathLike) -> Session:
    """Read a session file.

    Raises
    ------
    SessionError
        Missing (or a symlink loop), not JSON, nested too deeply, not a session, a value of the
        wrong type (a number written as text, a bool) or out of range, or a face file that is gone.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise SessionError("session file not found", path) from None
    except RecursionError:
        raise SessionError("not a session file: its JSON is too deeply nested", path) from None
    except OSError as error:
        if error.errno == errno.ELOOP:
            raise SessionError(
                "session file is a symlink loop (too many levels of symbolic links)", path
            ) from None
        raise SessionError(f"cannot read the session file ({error.strerror or error})", path) from None
    except (UnicodeDecodeError, ValueError) as error:
        raise SessionError(f"not a session file ({error})", path) from None
    # A bool is an int to Python (true == 1): the format and the numbers refuse it by type.
    if (
        not isinstance(data, dict)
        or not _is_number(data.get("embody_session"))
        or data["embody_session"] != FORMAT
    ):
        raise SessionError(f"not an embody session (format {FORMAT})", path)
    mode = data.get("mode", DEFAULT_MODE)
    if not isinstance(mode, str) or mode not in MODES:
        raise SessionError(f"mode must be one of {', '.join(MODES)}, got {mode!r}", path)
    try:
        threshold = check_threshold(_number(data, "threshold", 0.5, path))
        hue = check_amount(_number(data, "human_hue", 0.0, path))
    except EmbodyError as error:
        raise SessionError(error.problem, path) from None
    folder = path.resolve().parent
    return Session(
        _face_source(data.get("human"), "human", folder, path),
        _face_source(data.get("artistic"), "artistic", folder, path),
        threshold,
        mode,
        hue,
    )
