"""The 68 iBUG landmarks by name, their left/right mirror partners, and where the next one probably is.

This is what a person placing landmarks by hand needs: a guided order (a few that fix the pose
first), a name per point, and a suggestion for each next point — its mirror partner reflected
across the face's plane of symmetry when that partner is placed, otherwise the reference
landmark carried over by the similarity fitted to the points placed so far. The reference face
is symmetric about its x = 0 plane, so that plane, carried over by the same similarity, is the
input face's plane of symmetry.
"""

from __future__ import annotations

import numpy as np
import trimesh

from .reference import Reference
from .registration import MIRRORED_LANDMARKS, similarity

MIN_FOR_SUGGESTIONS = 3

_REGIONS = (
    (range(0, 17), "jaw line"),
    (range(17, 22), "right eyebrow"),
    (range(22, 27), "left eyebrow"),
    (range(27, 31), "nose bridge"),
    (range(31, 36), "nose base"),
    (range(36, 42), "right eye"),
    (range(42, 48), "left eye"),
    (range(48, 60), "outer lip"),
    (range(60, 68), "inner lip"),
)
_SPECIAL = {
    8: "chin",
    30: "nose tip",
    33: "below the nose",
    36: "right eye, outer corner",
    39: "right eye, inner corner",
    42: "left eye, inner corner",
    45: "left eye, outer corner",
    48: "mouth, right corner",
    54: "mouth, left corner",
    51: "upper lip, top middle",
    57: "lower lip, bottom middle",
    27: "top of the nose bridge",
}
# "Right" and "left" are the person's own, as in the iBUG markup.
MIRROR = {index: int(mirrored) for index, mirrored in enumerate(MIRRORED_LANDMARKS) if mirrored != index}
"""Each landmark's left/right partner (registration's table; the midline has none)."""

MIDLINE = (8, 27, 28, 29, 30, 33, 51, 57, 62, 66)

# Eye corners, nose tip, mouth corners and chin first: eight points that fix pose and proportion
# and are enough to register, ordered so that the plane of symmetry is known (the outer eye corners,
# then the nose tip and chin) before the points that have a mirror partner are suggested.
KEY_LANDMARKS = (36, 45, 30, 8, 39, 42, 48, 54)
GUIDED_ORDER = KEY_LANDMARKS + tuple(i for i in range(68) if i not in KEY_LANDMARKS)


def landmark_name(index: int) -> str:
    """A human-readable name for iBUG-68 landmark ``index``."""
    if index in _SPECIAL:
        return _SPECIAL[index]
    for indices, region in _REGIONS:
        if index in indices:
            return f"{region}, point {indices.index(index) + 1} of {len(indices)}"
    raise ValueError(f"landmark index must be 0-67, got {index}")


def _symmetry_normal(placed: dict[int, np.ndarray], fallback: np.ndarray) -> np.ndarray:
    """The unit normal of the plane of symmetry, from the left/right pairs placed (else ``fallback``)."""
    pairs = [
        np.asarray(placed[a]) - np.asarray(placed[b])
        for a, b in MIRROR.items()
        if a < b and b in placed and a in placed
    ]
    if not pairs:
        return fallback
    across = np.array(pairs)
    across /= np.maximum(np.linalg.norm(across, axis=1, keepdims=True), 1e-300)
    across *= np.where(across @ fallback < 0, -1.0, 1.0)[:, None]
    normal = across.mean(axis=0)
    return normal / max(np.linalg.norm(normal), 1e-300)


def suggest_landmark(
    index: int,
    placed: dict[int, np.ndarray],
    reference: Reference,
    mesh: trimesh.Trimesh,
) -> np.ndarray | None:
    """Where landmark ``index`` probably is on ``mesh``, given the landmarks placed so far.

    Parameters
    ----------
    index : int
        The iBUG-68 landmark wanted.
    placed : dict of int to (3,) float64
        Landmarks placed so far, in the mesh's coordinates.
    reference : Reference
    mesh : trimesh.Trimesh
        The input mesh; the suggestion is snapped to its surface.

    Returns
    -------
    (3,) float64 or None
        ``None`` until at least three non-collinear landmarks are placed.
    """
    indices = np.array(sorted(placed))
    if len(indices) < MIN_FOR_SUGGESTIONS:
        return None
    points = np.array([placed[i] for i in indices], np.float64)
    anchors = reference.vertices[reference.landmarks[indices]]
    centred = anchors - anchors.mean(0)
    if np.linalg.svd(centred, compute_uv=False)[1] < 1e-6 * np.abs(centred).max():
        return None
    scale, rotation, translation = similarity(anchors, points)
    partner = MIRROR.get(index)
    if partner in placed:
        # The plane comes from the pairs and the midline points placed where there are any: an
        # artistic face's proportions (a snout, huge eyes) tilt and shift the similarity fit.
        normal = _symmetry_normal(placed, rotation[:, 0])
        midline = [placed[i] for i in MIDLINE if i in placed]
        centre = np.mean(midline, axis=0) if midline else translation
        point = np.asarray(placed[partner], np.float64)
        guess = point - 2.0 * ((point - centre) @ normal) * normal
    else:
        guess = scale * rotation @ reference.vertices[reference.landmarks[index]] + translation
    closest, _, _ = trimesh.proximity.closest_point(mesh, guess[None])
    return closest[0]
