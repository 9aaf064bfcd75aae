"""The result on the artist's own mesh: topology, UVs, eyes, hair and rig kept.

The blend happens in the reference topology; its displacement d = x̃ − x_c from the registered
artistic face is carried onto every vertex of the artist's mesh through one sparse matrix built
once per artistic face:

- a vertex on the face region takes the displacement of its closest point on the registered face;
- a vertex beyond it (back of the head, ears, hair, horns) takes the displacement of its closest
  face point faded smoothly with distance;
- the whole field is then smoothed a few steps over the artist mesh's own edges, so nothing tears
  at the edge of the face region and no local roughness of the registration folds a triangle;
- a separate small part (an eyeball, a tooth) moves rigidly: every vertex of it takes the part's
  mean displacement.

An update is then ``P @ d``: about 1 ms for a 50k-vertex mesh.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import trimesh

from .meshio import Face
from .registration import safe_barycentric

FADE_START = 0.01
FADE_END = 0.12
"""Fade of the displacement with distance from the registered face, as fractions of the face diagonal."""
SMOOTHING_STEPS = 8
RIGID_PART_SHARE = 0.05
"""Connected parts with fewer than this share of the vertices, mostly off the face, move rigidly."""


def _components(faces: np.ndarray, count: int) -> np.ndarray:
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    graph = sp.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(count, count))
    return sp.csgraph.connected_components(graph, directed=False)[1]


def _smoothing(faces: np.ndarray, count: int, free: np.ndarray) -> sp.csr_matrix:
    """One Jacobi step of umbrella smoothing, moving only ``free`` vertices."""
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    edges = np.concatenate([edges, edges[:, ::-1]])
    adjacency = sp.csr_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(count, count))
    adjacency.data[:] = 1.0
    degree = np.asarray(adjacency.sum(axis=1)).ravel()
    average = sp.diags(1.0 / np.maximum(degree, 1)) @ adjacency
    keep = sp.diags((~free).astype(float))
    move = sp.diags(free.astype(float))
    return (keep + move @ average).tocsr()


@dataclass(frozen=True, eq=False)
class OwnMeshTransfer:
    """Carries reference-topology displacements onto one artist mesh.

    Attributes
    ----------
    mesh : Face
        The artist's own mesh.
    matrix : (n_artist, 9409) sparse
        Displacements of the artist's vertices from the reference's.
    weights : (n_artist,) float64
        How much of the face displacement each vertex takes (1 on the face, fading to 0).
    """

    mesh: Face
    matrix: sp.csr_matrix
    weights: np.ndarray

    @classmethod
    def prepare(cls, mesh: Face, registered: Face) -> "OwnMeshTransfer":
        """Build the transfer for an artist mesh and its registration to the reference.

        Parameters
        ----------
        mesh : Face
            The artist's own mesh.
        registered : Face
            The same face in the reference topology (``Registration.face``).
        """
        surface = trimesh.Trimesh(registered.vertices, registered.faces, process=False)
        closest, distance, triangles = trimesh.proximity.closest_point(surface, mesh.vertices)
        bary = safe_barycentric(surface.triangles[triangles], closest)
        diagonal = float(np.linalg.norm(registered.vertices.max(0) - registered.vertices.min(0)))
        fade = np.clip((distance / diagonal - FADE_START) / (FADE_END - FADE_START), 0.0, 1.0)
        weights = 1.0 - fade * fade * (3.0 - 2.0 * fade)
        count = len(mesh.vertices)
        rows = np.repeat(np.arange(count), 3)
        corners = registered.faces[triangles]
        matrix = sp.csr_matrix(((bary * weights[:, None]).ravel(), (rows, corners.ravel())),
                               shape=(count, len(registered.vertices)))

        labels = _components(np.asarray(mesh.faces), count)
        sizes = np.bincount(labels)
        rigid = np.zeros(count, bool)
        for label in np.flatnonzero(sizes < RIGID_PART_SHARE * count):
            members = labels == label
            if weights[members].mean() < 0.999 or sizes[label] < 0.2 * RIGID_PART_SHARE * count:
                rigid |= members
        # The whole field is smoothed, not only beyond the face: the identity change is smooth,
        # while the registered face can be locally rough (narrow concave places), and a rough
        # displacement would fold the artist's finer triangles over.
        free = ~rigid
        smoothing = _smoothing(np.asarray(mesh.faces), count, free)
        for _ in range(SMOOTHING_STEPS):
            matrix = smoothing @ matrix
        if rigid.any():
            matrix = matrix.tolil()
            for label in np.unique(labels[rigid]):
                members = np.flatnonzero(labels == label)
                unsmoothed = sp.csr_matrix(
                    ((bary[members] * weights[members, None]).ravel(), (np.repeat(np.arange(len(members)), 3),
                                                                         corners[members].ravel())),
                    shape=(len(members), len(registered.vertices)),
                )
                mean_row = sp.csr_matrix(unsmoothed.mean(axis=0))
                matrix[members] = sp.vstack([mean_row] * len(members))
            matrix = matrix.tocsr()
        matrix.eliminate_zeros()
        return cls(mesh=mesh, matrix=matrix.tocsr(), weights=weights)

    def vertices(self, displacement: np.ndarray) -> np.ndarray:
        """The artist mesh's vertices (n_artist, 3) for a reference displacement (9409, 3)."""
        return self.mesh.vertices + self.matrix @ displacement
