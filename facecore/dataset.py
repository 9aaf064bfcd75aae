"""The human face dataset: faces sampled from the ICT identity model, or a folder of the user's own."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import DatasetError, EmbodyError
from .meshio import MESH_SUFFIXES, load_face
from .reference import Reference, require_reference_topology
from .uvlayout import reference_layout_texture

DATASET_SEED = 2014
HELD_OUT_SEED_BASE = 1_000_000
"""Held-out humans use seeds from here on; the dataset uses ``DATASET_SEED`` only."""


def identity_weights(count: int, seed: int = DATASET_SEED) -> np.ndarray:
    """ICT identity weights w_k ~ N(0, 1), (count, 100) float64, from ``default_rng(seed)``."""
    return np.random.default_rng(seed).standard_normal((count, 100))


def sample_humans(reference: Reference, count: int, seed: int = DATASET_SEED) -> np.ndarray:
    """Faces of the ICT identity model with random weights.

    Returns
    -------
    vertices : (count, 9409, 3) float64
    """
    return reference.identity_shapes(identity_weights(count, seed))


def held_out_human(reference: Reference, index: int) -> np.ndarray:
    """The ``index``-th held-out human (a seed the dataset never uses), (9409, 3) float64."""
    return sample_humans(reference, 1, HELD_OUT_SEED_BASE + index)[0]


def folder_faces(reference: Reference, folder: str | Path) -> tuple[np.ndarray, list[Path], list]:
    """Every mesh in a folder, each in the reference topology.

    Returns
    -------
    vertices : (N, 9409, 3) float64
    files : list of Path, in the order of ``vertices``
    textures : list of (H, W, 3) uint8 or None
        Each face's texture in the reference UV layout (from an image, or its vertex colours).

    Raises
    ------
    DatasetError
        The folder is missing, holds fewer than 3 meshes, or a mesh is unusable (the message
        names it).
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise DatasetError("folder not found", folder)
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in MESH_SUFFIXES)
    if len(files) < 3:
        raise DatasetError(f"holds {len(files)} meshes; a model needs at least 3", folder)
    faces, textures = [], []
    for file in files:
        try:
            face = load_face(file)
            require_reference_topology(face, file)
            textures.append(reference_layout_texture(face, reference))
        except EmbodyError as error:
            raise DatasetError(error.problem, file) from None
        faces.append(face.vertices)
    return np.stack(faces), files, textures
