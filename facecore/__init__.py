"""embody's core: put a human's identity into an artistic face, one threshold at a time.

Pure library (numpy, scipy, trimesh, scikit-image, numba); the app and the CLI build on it.

>>> import facecore
>>> model = facecore.load_model()                  # built and cached on first use
>>> human, artistic = facecore.demo_faces()
>>> blend = facecore.IdentityBlend(model, human, artistic)
>>> result = blend.at(0.4)                          # a Face
>>> facecore.save_obj(result, "character.obj")
>>> facecore.save_glb(result, "character.glb")      # glTF binary, in metres; targets= adds morph targets
>>> facecore.export_glb(blend, 0.4, "animatable.glb")  # with ARKit blendshapes and visemes
>>> goblin = facecore.prepare_file("goblin.ply", model)   # any topology, with its landmark sidecar
>>> style = facecore.Style(model, goblin)                  # prepared once for many humans
>>> facecore.IdentityBlend(model, human, style).at(0.4)    # on the goblin's own mesh
"""

__version__ = "0.2.0"

from . import jit  # noqa: F401  (numba's configuration, before any kernel runs)  isort: skip
from .blend import DEFAULT_MODE, MODES, IdentityBlend, Selection
from .demo import demo_faces
from .errors import (
    DatasetError,
    EmbodyError,
    InputError,
    MeshFileError,
    ModelError,
    NonFiniteError,
    OutputError,
    ParameterError,
    TopologyError,
)
from .frames import Frame
from .meshio import Face, load_face, save_obj
from .model import FaceModel, build_model, load_model, save_model
from .prepare import FaceInput, PreparedFace, prepare, prepare_file, read_input
from .reference import Reference, load_reference
from .registration import LandmarkError, Registration, RegistrationError, read_landmarks, register
from .style import Style

_ON_FIRST_USE = {
    "Expressions": "expressions",
    "ExpressionTransfer": "expressions",
    "export_glb": "expressions",
    "expressions_at": "expressions",
    "save_glb": "gltf",
    "expressions": "expressions",
    "gltf": "gltf",
}
"""Names imported on first use, with their module: the window opens before it needs them."""


def __getattr__(name: str):
    if name not in _ON_FIRST_USE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    from importlib import import_module

    module = import_module(f"{__name__}.{_ON_FIRST_USE[name]}")
    value = module if name == _ON_FIRST_USE[name] else getattr(module, name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_ON_FIRST_USE})


__all__ = [
    "DEFAULT_MODE",
    "MODES",
    "DatasetError",
    "EmbodyError",
    "ExpressionTransfer",
    "Expressions",
    "Face",
    "FaceInput",
    "FaceModel",
    "Frame",
    "IdentityBlend",
    "InputError",
    "LandmarkError",
    "MeshFileError",
    "ModelError",
    "NonFiniteError",
    "OutputError",
    "ParameterError",
    "PreparedFace",
    "Reference",
    "Registration",
    "RegistrationError",
    "Selection",
    "Style",
    "TopologyError",
    "build_model",
    "demo_faces",
    "export_glb",
    "expressions_at",
    "load_face",
    "load_model",
    "load_reference",
    "prepare",
    "prepare_file",
    "read_input",
    "read_landmarks",
    "register",
    "save_glb",
    "save_model",
    "save_obj",
]
