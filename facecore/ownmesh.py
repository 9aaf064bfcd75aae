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

An update is then ``S⁸ (P d)``, one sparse product per step: a few ms for a 50k-vertex mesh.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import scipy.sparse as sp
import trimesh

from .meshio import Face
from .registration import safe_barycentric
from .texture import synthesise_at_taps

FADE_START = 0.01
FADE_END = 0.12
"""Fade of the displacement with distance from the registered face, as fractions of the face diagonal."""
SMOOTHING_STEPS = 8
RIGID_PART_SHARE = 0.05
"""Connected parts with fewer than this share of the vertices, mostly off the face, move rigidly."""


def _own_texture(mesh: Face, reference_uv: np.ndarray, weights: np.ndarray, work_size: int) -> OwnTexture:
    from .texture import TexelMap, bilinear_taps_at, to_hsv

    image = np.asarray(mesh.texture)[..., :3]
    height, width = image.shape[:2]
    layout = TexelMap.of(mesh.uv, np.asarray(mesh.faces), max(height, width))
    if (height, width) != (layout.size, layout.size):
        rows, cols = np.divmod(layout.texels, layout.size)
        keep = (rows < height) & (cols < width)
        texels = rows[keep] * width + cols[keep]
        corners, bary = layout.faces[layout.triangles[keep]], layout.bary[keep]
    else:
        texels, corners, bary = layout.texels, layout.faces[layout.triangles], layout.bary
    fade = np.einsum("mk,mk->m", bary, weights[corners])
    reach = fade > 1e-4
    uv = np.einsum("mk,mkc->mc", bary[reach], reference_uv[corners[reach]])
    indices, taps = bilinear_taps_at(uv, work_size)
    hsv = to_hsv(image).reshape(-1, 3)
    return OwnTexture(
        hue=hsv[:, 0].copy(),
        saturation=hsv[:, 1].copy(),
        value=hsv[:, 2].copy(),
        texels=texels[reach].astype(np.int64),
        indices=indices,
        weights=(taps * fade[reach, None]).astype(np.float32),
    )


@numba.njit(cache=True)
def _smooth(indptr, indices, data, values, scratch, steps):
    """``values = step^steps @ values`` in place, for a CSR step matrix and (n, 3) values."""
    for _ in range(steps):
        for row in range(values.shape[0]):
            x = y = z = 0.0
            for k in range(indptr[row], indptr[row + 1]):
                w = data[k]
                j = indices[k]
                x += w * values[j, 0]
                y += w * values[j, 1]
                z += w * values[j, 2]
            scratch[row, 0] = x
            scratch[row, 1] = y
            scratch[row, 2] = z
        values[:] = scratch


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
class OwnTexture:
    """Where each texel of the artist's own texture reads the identity change.

    Attributes
    ----------
    hsv : FaceTexture-like split of the artist texture (hue, saturation, value at its own size)
    texels : (M,) int64
        Flat indices of the texels within reach of the face region.
    indices : (M, 4) int64, weights : (M, 4) float32
        Bilinear taps into the working-resolution change images, times the fade.
    """

    hue: np.ndarray
    saturation: np.ndarray
    value: np.ndarray
    texels: np.ndarray
    indices: np.ndarray
    weights: np.ndarray


@dataclass(frozen=True, eq=False)
class OwnMeshTransfer:
    """Carries reference-topology displacements onto one artist mesh.

    Attributes
    ----------
    mesh : Face
        The artist's own mesh.
    matrix : (n_artist, 9409) sparse
        Displacements of the artist's vertices from the reference's, before smoothing.
    smoothing : (n_artist, n_artist) sparse
        One smoothing step over the artist's edges (rigid parts held).
    part_rows : (parts, 9409) sparse, part_of : (n_artist,) int64
        The mean displacement row of each rigid part, and each vertex's part (−1 for none).
    weights : (n_artist,) float64
        How much of the face displacement each vertex takes (1 on the face, fading to 0).
    """

    mesh: Face
    matrix: sp.csr_matrix
    weights: np.ndarray
    reference_uv: np.ndarray
    smoothing: sp.csr_matrix
    part_rows: sp.csr_matrix
    part_of: np.ndarray
    texture: OwnTexture | None = None

    @classmethod
    def prepare(cls, mesh: Face, registered: Face, work_size: int | None = None) -> "OwnMeshTransfer":
        """Build the transfer for an artist mesh and its registration to the reference.

        Parameters
        ----------
        mesh : Face
            The artist's own mesh.
        registered : Face
            The same face in the reference topology (``Registration.face``).
        work_size : int, optional
            The texture space's working resolution: with it, and an image texture on the artist
            mesh, the texture change is carried into the artist's own UV layout too.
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
        parts = np.unique(labels[rigid])
        part_rows = sp.vstack([sp.csr_matrix(matrix[labels == label].mean(axis=0)) for label in parts]).tocsr() \
            if len(parts) else sp.csr_matrix((0, len(registered.vertices)))
        part_of = np.full(count, -1, np.int64)
        part_of[rigid] = np.searchsorted(parts, labels[rigid])
        matrix = sp.diags((~rigid).astype(float)) @ matrix
        matrix.eliminate_zeros()
        reference_uv = np.einsum("nk,nkc->nc", bary, registered.uv[corners])
        texture = None
        if work_size is not None and mesh.texture is not None and mesh.uv is not None:
            texture = _own_texture(mesh, reference_uv, weights, work_size)
        return cls(mesh=mesh, matrix=matrix.tocsr(), weights=weights, reference_uv=reference_uv,
                   smoothing=smoothing, part_rows=part_rows, part_of=part_of, texture=texture)

    def texture_image(self, delta_s: np.ndarray, delta_v: np.ndarray, coefficients: np.ndarray, out: np.ndarray):
        """The artist texture with the identity change (working-resolution images) added, in ``out``."""
        own = self.texture
        flat = out.reshape(-1, 3)
        synthesise_at_taps(own.saturation, own.value, coefficients, own.texels, own.indices, own.weights,
                           delta_s.ravel(), delta_v.ravel(), flat)
        return out

    def vertices(self, displacement: np.ndarray) -> np.ndarray:
        """The artist mesh's vertices (n_artist, 3) for a reference displacement (9409, 3)."""
        # Applied step by step: the product of the steps would fill the matrix in (8-ring rows).
        moved = np.ascontiguousarray(self.matrix @ displacement)
        rigid = self.part_of >= 0
        if rigid.any():
            moved[rigid] = (self.part_rows @ displacement)[self.part_of[rigid]]
        step = self.smoothing
        _smooth(step.indptr, step.indices, step.data, moved, np.empty_like(moved), SMOOTHING_STEPS)
        return self.mesh.vertices + moved
