"""The reference face: the ICT-FaceKit neutral face area that every space, input and result shares.

The shipped data lives in ``facecore.assets`` (the ``assets/`` folder of the source tree) and is
read through :mod:`importlib.resources`, so an installed wheel works from any folder; run from a
source tree without an install, the ``assets/`` folder beside the package is read instead.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.resources
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import GeometryError, NonFiniteError, TopologyError
from .frames import UNITS

FACE_VERTEX_COUNT = 9409
FACE_TRIANGLE_COUNT = 18460
SIZE_RANGE = (min(UNITS.values()) / 10, max(UNITS.values()) * 10)
"""Sizes a face in the reference topology may have, as multiples of the reference face's (which is
in centimetres): ten times beyond the smallest and the largest unit a face is read in (m, mm). A
face outside it is in no unit anyone models in (coordinates of 1e30, a face micrometres across)."""
MIN_THICKNESS = 0.05
"""Least extent of a face across its second and third principal axes, as a fraction of its extent
along the first: the shipped, demo and sampled faces have 0.75–0.94; below it the face is collapsed
onto a line or a plane."""
MAX_COLLAPSED_SHARE = 0.1
"""Largest share of triangles without area a face may have (the shipped and sampled faces have none)."""
ASSET_PACKAGE = "facecore.assets"
ICT_ASSET = "ict_face.npz"


@functools.cache
def asset_folder():
    """The shipped assets: the installed ``facecore.assets``, or a source tree's ``assets/``."""
    try:
        return importlib.resources.files(ASSET_PACKAGE)
    except ModuleNotFoundError:
        return Path(__file__).resolve().parents[1] / "assets"


def asset_path(name: str):
    """A traversable for a shipped asset file (``name`` may hold a sub-folder, ``a/b.ply``)."""
    return asset_folder().joinpath(*name.split("/"))


def split_quads(quads: np.ndarray) -> np.ndarray:
    """Split quads (a, b, c, d) along the a–c diagonal, as trimesh does.

    Parameters
    ----------
    quads : (q, 4) int

    Returns
    -------
    triangles : (2q, 3) int64
        The first triangle of each quad, then the second, interleaved quad by quad.
    """
    quads = np.asarray(quads, np.int64)
    return np.stack([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]], axis=1).reshape(-1, 3)


@dataclass(frozen=True, eq=False)
class Reference:
    """The reference topology and the ICT identity model it comes with.

    Attributes
    ----------
    vertices : (9409, 3) float64
        ICT neutral face area, centimetres.
    faces : (18460, 3) int64
        Triangles of the face area (each ICT quad split along a fixed diagonal).
    uv : (9409, 2) float64
        The kit's texture coordinates, UV tile [0, 1]².
    landmarks : (68,) int64
        Vertex index of each iBUG/Multi-PIE 68 landmark.
    head_vertices : (11248, 3) float64
        Face area followed by the back of the head and neck (for display).
    head_faces : (3828, 3) int64
        Triangles of the back of the head and neck, indexing ``head_vertices``.
    digest : str
        Fingerprint of the shipped data (SHA-256 over its members' names, sizes and CRC-32s),
        part of every model cache key.
    """

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    landmarks: np.ndarray
    head_vertices: np.ndarray
    head_faces: np.ndarray
    digest: str

    @property
    def identity_modes(self) -> np.ndarray:
        """The ICT PCA identity modes (100, 11248, 3) float32, displacements for N(0, 1) weights."""
        return _identity_modes()

    @property
    def n_vertices(self) -> int:
        return self.vertices.shape[0]

    @property
    def n_faces(self) -> int:
        return self.faces.shape[0]

    def identity_shapes(self, weights: np.ndarray, *, head: bool = False) -> np.ndarray:
        """Faces of the ICT identity model for a batch of weight vectors.

        Parameters
        ----------
        weights : (N, 100) float64
        head : bool
            Return all 11,248 vertices instead of the 9,409 of the face area.

        Returns
        -------
        vertices : (N, 9409 or 11248, 3) float64
        """
        weights = np.atleast_2d(np.asarray(weights, np.float64))
        count = self.head_vertices.shape[0] if head else self.n_vertices
        modes = self.identity_modes[:, :count].reshape(self.identity_modes.shape[0], -1)
        base = (self.head_vertices if head else self.vertices).reshape(-1)
        return (base + weights @ modes.astype(np.float64)).reshape(len(weights), count, 3)


def _fingerprint(stream) -> str:
    with zipfile.ZipFile(stream) as archive:
        members = sorted((info.filename, info.file_size, info.CRC) for info in archive.infolist())
    return hashlib.sha256(repr(members).encode()).hexdigest()


@functools.lru_cache(maxsize=1)
def _identity_modes() -> np.ndarray:
    with np.load(asset_path(ICT_ASSET).open("rb")) as data:
        modes = data["identity"]
    modes.setflags(write=False)
    return modes


@functools.lru_cache(maxsize=1)
def load_reference() -> Reference:
    """The shipped reference face (loaded once per process; the identity modes on first use)."""
    with asset_path(ICT_ASSET).open("rb") as stream:
        digest = _fingerprint(stream)
    with np.load(asset_path(ICT_ASSET).open("rb")) as data:
        neutral = data["neutral"].astype(np.float64)
        uv = data["uv"].astype(np.float64)
        reference = Reference(
            vertices=neutral[:FACE_VERTEX_COUNT].copy(),
            faces=split_quads(data["face_quads"]),
            uv=uv,
            landmarks=data["landmarks"].astype(np.int64),
            head_vertices=neutral,
            head_faces=split_quads(data["head_quads"]),
            digest=digest,
        )
    for array in (reference.vertices, reference.faces, reference.uv, reference.landmarks):
        array.setflags(write=False)
    return reference


def _canonical_triangles(faces: np.ndarray) -> np.ndarray:
    faces = np.asarray(faces, np.int64)
    shift = np.argmin(faces, axis=1)
    rolled = np.stack([faces[np.arange(len(faces)), (shift + k) % 3] for k in range(3)], axis=1)
    return rolled[np.lexsort(rolled.T[::-1])]


@functools.lru_cache(maxsize=1)
def _canonical_reference_triangles() -> np.ndarray:
    return _canonical_triangles(load_reference().faces)


def is_reference_topology(vertices: np.ndarray, faces: np.ndarray) -> bool:
    """Whether a mesh has the reference's vertices and triangles (in any triangle order)."""
    if len(vertices) != FACE_VERTEX_COUNT or len(faces) != FACE_TRIANGLE_COUNT:
        return False
    return bool(np.array_equal(_canonical_triangles(faces), _canonical_reference_triangles()))


@functools.lru_cache(maxsize=1)
def _reference_size() -> float:
    vertices = load_reference().vertices
    return float(np.sqrt(((vertices - vertices.mean(axis=0)) ** 2).sum(axis=1).mean()))


def check_reference_geometry(vertices: np.ndarray, path=None) -> None:
    """Refuse a face in the reference topology whose geometry no blend can use.

    Every reference-topology face goes through here: :func:`meshio.load_face` checks each file
    in the topology, :func:`require_reference_topology` each face given to a blend or a crowd.

    Parameters
    ----------
    vertices : (9409, 3) float64
    path : path or str, optional
        What the face is (a file), for the message.

    Raises
    ------
    NonFiniteError
        A coordinate is NaN or infinite.
    GeometryError
        The vertices are all at one point, on a line or in a plane, a tenth or more of the
        triangles have no area, or the face's size is outside ``SIZE_RANGE``.
    """
    vertices = np.asarray(vertices, np.float64)
    if not np.isfinite(vertices).all():
        raise NonFiniteError("vertices have NaN or infinite coordinates", path)
    # Scaled to at most 1 first: the squares of coordinates near 1e308 would overflow.
    peak = float(np.abs(vertices).max())
    unit = vertices / peak if peak > 0 else vertices
    centred = unit - unit.mean(axis=0)
    spread = float(np.sqrt((centred**2).sum(axis=1).mean()))
    if spread <= 1e-13:  # identical vertices leave rounding noise of about 1e-16 after the mean
        raise GeometryError(f"all {len(vertices)} vertices are at one point; the face is degenerate", path)
    # Extents along the principal axes, largest first: square roots of the covariance's eigenvalues.
    axes = np.sqrt(np.maximum(np.linalg.eigvalsh(centred.T @ centred), 0.0))[::-1]
    if axes[1] < MIN_THICKNESS * axes[0]:
        raise GeometryError("its vertices lie on a line; the face is degenerate", path)
    if axes[2] < MIN_THICKNESS * axes[0]:
        raise GeometryError(
            f"it is flat: its vertices lie in a plane (depth {100 * axes[2] / axes[0]:.1f} % of its width); "
            "the face is degenerate",
            path,
        )
    size = spread * peak / _reference_size()
    if not SIZE_RANGE[0] <= size <= SIZE_RANGE[1]:
        raise GeometryError(
            f"its size fits no unit: {size:.3g} times the reference face's, which is in centimetres "
            f"(a face in metres is about 0.01 times, in millimetres 10 times; {SIZE_RANGE[0]:g}–{SIZE_RANGE[1]:g} "
            "is accepted)",
            path,
        )
    # Squared double areas, written out: np.cross over the 18,460 triangles takes three times as long.
    faces = load_reference().faces
    first = centred[faces[:, 0]]
    e1, e2 = centred[faces[:, 1]] - first, centred[faces[:, 2]] - first
    squared = (
        (e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1]) ** 2
        + (e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2]) ** 2
        + (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]) ** 2
    )
    collapsed = int((squared <= (1e-12 * spread**2) ** 2).sum())
    if collapsed > MAX_COLLAPSED_SHARE * len(faces):
        raise GeometryError(
            f"{collapsed} of its {len(faces)} triangles have no area; the face is degenerate", path
        )


def require_reference_topology(face, path=None) -> None:
    """Raise unless ``face`` is in the reference topology with a usable geometry.

    Raises
    ------
    TopologyError
        Not the reference's vertices and triangles.
    NonFiniteError, GeometryError
        See :func:`check_reference_geometry`.
    """
    label = path if path is not None else (face.name or None)
    if not is_reference_topology(face.vertices, face.faces):
        raise TopologyError(
            f"mesh has {len(face.vertices)} vertices and {len(face.faces)} triangles, not the reference "
            f"topology ({FACE_VERTEX_COUNT} vertices, {FACE_TRIANGLE_COUNT} triangles); "
            "it needs registration to the reference face first",
            label,
        )
    check_reference_geometry(face.vertices, label)
