"""Units and frames: where a mesh's own coordinates sit against the reference's.

Every face is blended in the **canonical frame**, the reference's: centimetres, Y up, facing +Z.
Artists' meshes come in metres, decimetres, millimetres or inches, Y-up or Z-up; a mesh is mapped
into the canonical frame on the way in and its results back on the way out, so nobody rescales
by hand and the same head gives the same character in any unit.

- A mesh registered through its landmarks takes the **full similarity** that best lays the
  reference's landmarks onto them (Umeyama): scale, rotation and shift. Its fit and blend then
  run at the reference's own size and pose, which makes them exactly independent of the units
  and frame (the fit's pull, stiffness and reach are all relative to the reference face).
- A mesh already in the reference topology keeps its size and pose, only its **units and axes**
  are fixed: the similarity to the reference vertex by vertex, its scale snapped to the nearest
  unit (``UNITS``) and its rotation to the nearest of the 24 axis-aligned frames. A centimetre,
  Y-up face is then passed through untouched, and the size of a sampled person, part of who they
  are, is kept.

The frame maps canonical points c to the mesh's own points p by ``p = scale · R c + shift``.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from .errors import ParameterError

UNITS = {"m": 0.01, "dm": 0.1, "in": 1 / 2.54, "cm": 1.0, "mm": 10.0}
"""Own units per centimetre: a length of 1 cm is this many units of the mesh's own."""
EXPORT_UNITS = ("m", "cm")


def export_scale(on_own_mesh: bool, units: str = "m") -> float:
    """The scale to write a result with (``meshio.save_obj``): a result on the artist's own mesh is
    in the artist's units and frame already; one in the reference topology is canonical, written
    in ``units`` (metres by default: true size, as Blender and game engines read OBJ)."""
    if units not in EXPORT_UNITS:
        raise ParameterError(f"units must be one of {', '.join(EXPORT_UNITS)}, got {units!r}")
    return 1.0 if on_own_mesh else UNITS[units]


def _axis_rotations() -> np.ndarray:
    """The 24 rotations (det +1) that map coordinate axes onto coordinate axes, (24, 3, 3)."""
    found = []
    for order in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            matrix = np.zeros((3, 3))
            matrix[range(3), order] = signs
            if np.linalg.det(matrix) > 0:
                found.append(matrix)
    return np.array(found)


AXIS_ROTATIONS = _axis_rotations()


@dataclass(frozen=True, eq=False)
class Frame:
    """A mesh's own frame: ``own = scale · canonical @ rotation.T + shift``.

    Attributes
    ----------
    scale : float
        Own units per centimetre of the canonical frame.
    rotation : (3, 3) float64
        Rotation (det +1) from the canonical axes to the mesh's own.
    shift : (3,) float64
    """

    scale: float = 1.0
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    shift: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def is_identity(self) -> bool:
        return self.scale == 1.0 and np.array_equal(self.rotation, np.eye(3)) and not self.shift.any()

    @property
    def unit(self) -> str:
        """The name of the unit in ``UNITS`` nearest the frame's scale (for messages)."""
        names = list(UNITS)
        return names[int(np.argmin([abs(np.log(self.scale / UNITS[name])) for name in names]))]

    @property
    def up(self) -> str:
        """Which of the mesh's own axes (``"+Y"``, ``"+Z"``, …) the canonical up (+Y) is nearest."""
        column = self.rotation[:, 1]
        axis = int(np.argmax(np.abs(column)))
        return f"{'+' if column[axis] > 0 else '-'}{'XYZ'[axis]}"

    def to_canonical(self, points: np.ndarray) -> np.ndarray:
        """Own points (n, 3) into the canonical frame, (n, 3) float64."""
        if self.is_identity:
            return np.asarray(points, np.float64)
        return (np.asarray(points, np.float64) - self.shift) @ self.rotation / self.scale

    def to_own(self, points: np.ndarray) -> np.ndarray:
        """Canonical points (n, 3) into the mesh's own frame, (n, 3) float64."""
        if self.is_identity:
            return np.asarray(points, np.float64)
        return self.scale * np.asarray(points, np.float64) @ self.rotation.T + self.shift

    def vectors_to_own(self, vectors: np.ndarray) -> np.ndarray:
        """Canonical displacements (n, 3) into the mesh's own frame (no shift), (n, 3) float64."""
        if self.is_identity:
            return np.asarray(vectors, np.float64)
        return self.scale * np.asarray(vectors, np.float64) @ self.rotation.T

    def describe(self) -> str:
        """The units and up axis in words, e.g. ``"m, Z up"``."""
        return f"{self.unit}, {self.up[1]} up" if self.up[0] == "+" else f"{self.unit}, {self.up} up"


def similarity(source: np.ndarray, target: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares scale s, rotation R (det +1) and translation t with s R source + t ≈ target (Umeyama).

    Parameters
    ----------
    source, target : (L, 3) float64

    Returns
    -------
    scale : float
    rotation : (3, 3) float64
    translation : (3,) float64
    """
    source_mean, target_mean = source.mean(axis=0), target.mean(axis=0)
    a, b = source - source_mean, target - target_mean
    u, sigma, vt = np.linalg.svd(b.T @ a / len(a))
    sign = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt)) or 1.0])
    rotation = u @ sign @ vt
    scale = float(np.trace(np.diag(sigma) @ sign) / max((a**2).sum() / len(a), 1e-300))
    return scale, rotation, target_mean - scale * rotation @ source_mean


def landmark_frame(reference_points: np.ndarray, points: np.ndarray) -> Frame:
    """The full similarity laying the reference's landmarks (L, 3) onto a mesh's (L, 3)."""
    scale, rotation, shift = similarity(
        np.asarray(reference_points, np.float64), np.asarray(points, np.float64)
    )
    return Frame(scale, rotation, shift)


def units_frame(reference_vertices: np.ndarray, vertices: np.ndarray) -> Frame:
    """The units and axes of a mesh in the reference topology: the vertex-by-vertex similarity to
    the reference with its scale snapped to the nearest of ``UNITS`` and its rotation to the
    nearest axis-aligned frame; no shift. A centimetre, Y-up face gets the identity exactly."""
    scale, rotation, _ = similarity(
        np.asarray(reference_vertices, np.float64), np.asarray(vertices, np.float64)
    )
    if not np.isfinite(scale) or scale <= 0:
        return Frame()
    unit = min(UNITS.values(), key=lambda value: abs(np.log(scale / value)))
    axes = AXIS_ROTATIONS[int(np.argmax(np.einsum("kij,ij->k", AXIS_ROTATIONS, rotation)))]
    return Frame(float(unit), axes.copy(), np.zeros(3))
