"""Per-triangle deformation gradients and the triangle gradient operator, and the triangle
normals and vertex–triangle incidence that the registration, the own-mesh transfer and the
viewports share.

Encoding (Sumner & Popović 2004): each triangle gets a fourth direction, its normal scaled by
1/√|e1 × e2|, and the deformation gradient of a face relative to a rest face is

    F = [e1' e2' n'] [e1 e2 n]⁻¹,

so F maps the rest triangle's edges onto the face's. Reconstruction uses the equivalent
gradient-operator form (``solve``): the gradient of the hat functions on the rest triangle maps
vertex positions to ∇x, and for a face's own F the solve returns that face exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .rotations import SYMMETRIC_INDEX, compose_gradients, log_rotations, polar_decompose


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Each triangle's normal scaled by twice its area, (T, 3): (p1 − p0) × (p2 − p0)."""
    corners = vertices[faces]
    return np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])


def vertex_face_incidence(faces: np.ndarray, n_vertices: int) -> sp.csr_matrix:
    """The (n, T) matrix with a 1 where vertex v is a corner of triangle t."""
    faces = np.asarray(faces)
    return sp.csr_matrix(
        (np.ones(faces.size), (faces.ravel(), np.repeat(np.arange(len(faces)), 3))),
        shape=(n_vertices, len(faces)),
    )


def vertex_adjacency(faces: np.ndarray, n_vertices: int) -> sp.csr_matrix:
    """The (n, n) symmetric matrix with a 1 where two vertices share an edge."""
    faces = np.asarray(faces)
    edges = sp.coo_matrix(
        (np.ones(faces.size), (faces.ravel(), np.roll(faces, 1, axis=1).ravel())),
        shape=(n_vertices, n_vertices),
    )
    return ((edges + edges.T) > 0).astype(np.float64).tocsr()


class VertexNormals:
    """Area-weighted unit vertex normals of a fixed topology, one sparse product per update.

    Parameters
    ----------
    faces : (T, 3) int64
    n_vertices : int
    """

    def __init__(self, faces: np.ndarray, n_vertices: int):
        self.faces = np.asarray(faces)
        self.incidence = vertex_face_incidence(self.faces, n_vertices)

    def __call__(self, vertices: np.ndarray) -> np.ndarray:
        """Unit normals (n, 3) float64 at ``vertices`` (n, 3); zero where every triangle collapsed."""
        normals = self.incidence @ face_normals(vertices, self.faces)
        return normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)


def _edge_frames(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p0, p1, p2 = (vertices[faces[:, k]] for k in range(3))
    e1, e2 = p1 - p0, p2 - p0
    normal = np.cross(e1, e2)
    double_area = np.linalg.norm(normal, axis=1)
    # A collapsed triangle gets a zero fourth direction instead of 0/0.
    scaled_normal = normal / np.sqrt(np.maximum(double_area, 1e-300))[:, None]
    return np.stack([e1, e2, scaled_normal], axis=2), double_area


@dataclass(frozen=True, eq=False)
class RestFrames:
    """What deformation gradients relative to one rest face need, computed once.

    Attributes
    ----------
    faces : (T, 3) int64
    inverse : (T, 3, 3) float64
        [e1 e2 n]⁻¹ of each rest triangle.
    areas : (T,) float64
    """

    faces: np.ndarray
    inverse: np.ndarray
    areas: np.ndarray

    @classmethod
    def of(cls, vertices: np.ndarray, faces: np.ndarray) -> RestFrames:
        frames, double_area = _edge_frames(np.asarray(vertices, np.float64), faces)
        if (double_area <= 1e-12 * double_area.max()).any():
            raise ValueError("the rest face has degenerate triangles")
        return cls(faces=faces, inverse=np.linalg.inv(frames), areas=0.5 * double_area)

    def gradients(self, vertices: np.ndarray) -> np.ndarray:
        """Deformation gradients of a face (same topology) relative to the rest face.

        Parameters
        ----------
        vertices : (n, 3) float64

        Returns
        -------
        gradients : (T, 3, 3) float64
        """
        frames, _ = _edge_frames(np.asarray(vertices, np.float64), self.faces)
        return frames @ self.inverse


@dataclass(frozen=True, eq=False)
class GeometryFeatures:
    """A face's geometry in the two feature spaces.

    Attributes
    ----------
    log_rotation : (T, 3) float64
        Axis-angle log of the rotation factor of each triangle's deformation gradient.
    stretch : (T, 6) float64
        The symmetric factor's entries xx, yy, zz, xy, xz, yz.
    """

    log_rotation: np.ndarray
    stretch: np.ndarray

    @classmethod
    def of_gradients(cls, gradients: np.ndarray) -> GeometryFeatures:
        """Polar-decompose gradients F = R S and take log R."""
        rotations, stretches = polar_decompose(np.ascontiguousarray(gradients, np.float64))
        return cls(log_rotation=log_rotations(rotations), stretch=stretches)

    def gradients(self) -> np.ndarray:
        """F = exp(log R) · S, (T, 3, 3) float64."""
        out = np.empty((self.log_rotation.shape[0], 3, 3))
        return compose_gradients(
            np.ascontiguousarray(self.log_rotation), np.ascontiguousarray(self.stretch), out
        )

    def space(self, name: str) -> np.ndarray:
        """The flat feature vector of one space ('logR' (3T,) or 'S' (6T,))."""
        return (self.log_rotation if name == "logR" else self.stretch).reshape(-1)


IDENTITY_STRETCH = np.array([1.0 if i == j else 0.0 for i, j in SYMMETRIC_INDEX])


def hat_gradients(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gradients of the three hat functions on each triangle.

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (T, 3) int64

    Returns
    -------
    gradients : (T, 3, 3) float64
        ``gradients[t, :, k]`` is ∇φ of corner k, a vector in the triangle's plane.
    areas : (T,) float64
    """
    p = [vertices[faces[:, k]] for k in range(3)]
    normal = np.cross(p[1] - p[0], p[2] - p[0])
    double_area = np.linalg.norm(normal, axis=1)
    unit = normal / double_area[:, None]
    columns = [np.cross(unit, p[(k + 2) % 3] - p[(k + 1) % 3]) / double_area[:, None] for k in range(3)]
    return np.stack(columns, axis=2), 0.5 * double_area


def gradient_operator(vertices: np.ndarray, faces: np.ndarray) -> sp.csr_matrix:
    """The (3T, n) sparse operator taking per-vertex values to per-triangle gradients.

    Row 3t + d holds component d of ∇ on triangle t.
    """
    grads, _ = hat_gradients(vertices, faces)
    count = faces.shape[0]
    rows = np.repeat(np.arange(3 * count).reshape(count, 3, 1), 3, axis=2)
    cols = np.repeat(faces[:, None, :], 3, axis=1)
    return sp.csr_matrix((grads.ravel(), (rows.ravel(), cols.ravel())), shape=(3 * count, len(vertices)))
