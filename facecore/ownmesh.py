"""The result on the artist's own mesh: topology, UVs, eyes, hair and rig kept.

The blend happens in the reference topology; its displacement d = x̃ − x_c from the registered
artistic face is carried onto every vertex of the artist's mesh through sparse matrices built
once per artistic face:

- the displacement is first averaged over a fixed distance on the registered face (K, 1 % of its
  diagonal, within three rings), so it varies no faster than that anywhere;
- a vertex on the face region takes the displacement of its closest point on the registered face;
- a vertex beyond it (back of the head, ears, hair, horns) takes the displacement of its closest
  face point faded smoothly with distance;
- the whole field is then smoothed a few steps over the artist mesh's own edges, so nothing tears
  at the edge of the face region and no local roughness of the registration folds a triangle;
- a separate small part (an eyeball, a tooth) moves rigidly: every vertex of it takes the part's
  mean displacement;
- a triangle that still turns over is undone: its corners, and the ring around them while it
  stays turned, take their neighbours' mean displacement until it is upright.

Why K: the reference's lip corners, eye corners and nostrils are tiny triangles, and the blend
turns some of them over (14–31 of them at t = 0 on the demo cartoons, 159 on the goblin, where
the human's nose replaces a snout). Interpolated, that fold lands on the artist's own tiny
triangles there, and the smoothing over the artist's edges, which reaches a few edges, reaches
less than a millimetre where the triangles are that small: 10 triangles of the subdivided cartoon
head turned at t = 0. Averaged over a fixed distance first, none did; the goblin's field folds
over a larger area at t = 0 and 2–4 of its triangles still turned, which the last step undoes.

An update is ``S⁴ (P (K d))`` and a pass over the triangles (``tools/bench_own_mesh.py``: 8.8 ms
median for 49,910 vertices on the 2-core machine; eight smoothing steps without K took 13–14 ms
and left 10 triangles turned).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numba
import numpy as np
import scipy.sparse as sp

from .frames import Frame
from .gradients import face_normals, vertex_face_incidence
from .meshio import Face
from .registration import WELD_TOLERANCE, safe_barycentric, weld_by_position
from .texture import synthesise_at_taps

FADE_START = 0.01
FADE_END = 0.12
"""Fade of the displacement with distance from the registered face, as fractions of the face diagonal."""
AVERAGING_RADIUS = 0.01
AVERAGING_RINGS = 3
"""K: the displacement averaged within this fraction of the face diagonal and this many rings."""
SMOOTHING_STEPS = 4
UNFOLD_ROUNDS = 60
UNFOLD_GROWTH = 3
UNFOLD_MIN_AREA = 0.01
UNFOLD_MIN_QUALITY = 0.1
"""Slivers are not kept upright: triangles under 1 % of the median area (which a sculpt squeezed)
or of shape quality 4√3·area/Σ edge² under 0.1 (needles a decimation left) turn under almost any
motion, and undoing that smooths a wide area for nothing (2,080 vertices of the demo human)."""
RIGID_PART_SHARE = 0.05
"""Connected parts with fewer than this share of the vertices, mostly off the face, move rigidly."""


def _own_texture(mesh: Face, reference_uv: np.ndarray, weights: np.ndarray, work_size: int) -> OwnTexture:
    from .texture import to_hsv
    from .uvlayout import TexelMap, bilinear_taps_at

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
    source, target = values, scratch
    for _ in range(steps):
        for row in range(values.shape[0]):
            x = y = z = 0.0
            for k in range(indptr[row], indptr[row + 1]):
                w = data[k]
                j = indices[k]
                x += w * source[j, 0]
                y += w * source[j, 1]
                z += w * source[j, 2]
            target[row, 0] = x
            target[row, 1] = y
            target[row, 2] = z
        source, target = target, source
    if steps % 2:
        values[:] = scratch


@numba.njit(cache=True, inline="always")
def _turned(moved, rest, faces, rest_cross, t):
    a, b, c = faces[t, 0], faces[t, 1], faces[t, 2]
    u0 = rest[b, 0] + moved[b, 0] - rest[a, 0] - moved[a, 0]
    u1 = rest[b, 1] + moved[b, 1] - rest[a, 1] - moved[a, 1]
    u2 = rest[b, 2] + moved[b, 2] - rest[a, 2] - moved[a, 2]
    v0 = rest[c, 0] + moved[c, 0] - rest[a, 0] - moved[a, 0]
    v1 = rest[c, 1] + moved[c, 1] - rest[a, 1] - moved[a, 1]
    v2 = rest[c, 2] + moved[c, 2] - rest[a, 2] - moved[a, 2]
    return (
        (u1 * v2 - u2 * v1) * rest_cross[t, 0]
        + (u2 * v0 - u0 * v2) * rest_cross[t, 1]
        + (u0 * v1 - u1 * v0) * rest_cross[t, 2]
    ) <= 0.0


@numba.njit(cache=True)
def _unfold(
    moved, rest, faces, rest_cross, guarded, indptr, indices, data, face_indptr, face_indices, rounds
):
    """Undo turned triangles of ``rest + moved`` in place: their corners take the step matrix's
    mean of their neighbours' displacement, and while any stays turned the relaxed region grows by
    a ring every ``UNFOLD_GROWTH`` rounds. Only triangles touching a relaxed vertex can change, so
    after the first pass only those are checked. Returns how many guarded triangles are still turned."""
    count = moved.shape[0]
    relaxed = np.zeros(count, np.bool_)
    members = np.empty(count, np.int64)
    size = 0
    turned = 0
    for t in range(faces.shape[0]):
        if guarded[t] and _turned(moved, rest, faces, rest_cross, t):
            turned += 1
            for k in range(3):
                v = faces[t, k]
                if not relaxed[v]:
                    relaxed[v] = True
                    members[size] = v
                    size += 1
    if turned == 0:
        return 0
    checked = np.full(faces.shape[0], -1, np.int64)
    scratch = np.empty((count, 3))
    for round in range(rounds):
        for i in range(size):
            v = members[i]
            x = y = z = 0.0
            for k in range(indptr[v], indptr[v + 1]):
                j = indices[k]
                x += data[k] * moved[j, 0]
                y += data[k] * moved[j, 1]
                z += data[k] * moved[j, 2]
            scratch[v, 0] = x
            scratch[v, 1] = y
            scratch[v, 2] = z
        for i in range(size):
            v = members[i]
            moved[v, 0] = scratch[v, 0]
            moved[v, 1] = scratch[v, 1]
            moved[v, 2] = scratch[v, 2]
        turned = 0
        for i in range(size):
            v = members[i]
            for k in range(face_indptr[v], face_indptr[v + 1]):
                t = face_indices[k]
                if checked[t] != round:
                    checked[t] = round
                    if guarded[t] and _turned(moved, rest, faces, rest_cross, t):
                        turned += 1
        if turned == 0:
            return 0
        if round % UNFOLD_GROWTH == UNFOLD_GROWTH - 1:
            grown = size
            for i in range(size):
                v = members[i]
                for k in range(indptr[v], indptr[v + 1]):
                    n = indices[k]
                    if not relaxed[n]:
                        relaxed[n] = True
                        members[grown] = n
                        grown += 1
            size = grown
    return turned


def _averaging(vertices: np.ndarray, faces: np.ndarray, radius: float, rings: int) -> sp.csr_matrix:
    """Row-stochastic K: each vertex's mean over the vertices within ``rings`` edges and ``radius``,
    weighted (1 − r²/radius²)²; where the triangles are larger than the radius that is the vertex
    itself."""
    count = len(vertices)
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    step = sp.csr_matrix(
        (np.ones(2 * len(edges)), (np.r_[edges[:, 0], edges[:, 1]], np.r_[edges[:, 1], edges[:, 0]])),
        shape=(count, count),
    ) + sp.identity(count, format="csr")
    reach = step.copy()
    for _ in range(rings - 1):
        reach = reach @ step
    reach = reach.tocoo()
    squared = ((vertices[reach.row] - vertices[reach.col]) ** 2).sum(axis=1)
    weights = np.clip(1.0 - squared / radius**2, 0.0, None) ** 2
    matrix = sp.csr_matrix((weights, (reach.row, reach.col)), shape=(count, count))
    matrix.eliminate_zeros()
    return (sp.diags(1.0 / np.asarray(matrix.sum(axis=1)).ravel()) @ matrix).tocsr()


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
    averaging : (9409, 9409) sparse
        K, the displacement's average over ``AVERAGING_RADIUS`` on the registered face.
    matrix : (w, 9409) sparse
        Displacements of the artist's vertices from the averaged reference ones, before smoothing.
    smoothing : (w, w) sparse
        One smoothing step over the artist's edges (rigid parts held).
    part_rows : (parts, 9409) sparse, part_of : (w,) int64
        The mean displacement row of each rigid part, and each vertex's part (−1 for none).
    weights : (n_artist,) float64
        How much of the face displacement each vertex takes (1 on the face, fading to 0).
    triangles : (T, 3) int64, rest_cross : (T, 3) float64, guarded : (T,) bool
        The artist's triangles, their edge cross products, and which are large enough to be kept upright.
    vertex_faces : (w, T) sparse
        Each welded point's triangles.
    frame : Frame
        The artist mesh's own frame; everything above is canonical.
    welded : (n_artist,) int64, rest : (w, 3) float64
        Each vertex's welded point (seam copies share one) and the welded points, canonical.
        ``matrix``, ``smoothing``, ``part_of``, ``triangles`` and ``vertex_faces`` are over the
        welded points; ``weights`` and ``reference_uv`` over the artist's own vertices.
    """

    mesh: Face
    averaging: sp.csr_matrix
    matrix: sp.csr_matrix
    weights: np.ndarray
    reference_uv: np.ndarray
    smoothing: sp.csr_matrix
    part_rows: sp.csr_matrix
    part_of: np.ndarray
    triangles: np.ndarray
    rest_cross: np.ndarray
    guarded: np.ndarray
    vertex_faces: sp.csr_matrix
    texture: OwnTexture | None = None
    frame: Frame = field(default_factory=Frame)
    welded: np.ndarray | None = None
    rest: np.ndarray | None = None

    @classmethod
    def prepare(
        cls, mesh: Face, registered: Face, work_size: int | None = None, frame: Frame | None = None
    ) -> OwnMeshTransfer:
        """Build the transfer for an artist mesh and its registration to the reference.

        Parameters
        ----------
        mesh : Face
            The artist's own mesh, in its own units and frame.
        registered : Face
            The same face in the reference topology (``Registration.face``), canonical frame.
        work_size : int, optional
            The texture space's working resolution: with it, and an image texture on the artist
            mesh, the texture change is carried into the artist's own UV layout too.
        frame : Frame, optional
            The artist mesh's own frame (``Registration.frame``); the identity when not given.
        """
        import trimesh  # here, not at the top: the window's default start has no own mesh

        frame = frame if frame is not None else Frame()
        canonical = frame.to_canonical(mesh.vertices)
        diagonal = float(np.linalg.norm(registered.vertices.max(0) - registered.vertices.min(0)))
        # Everything is built on the mesh welded at its seams and expanded back at the end, so the
        # copies of a seam vertex move as one (no crack) and a seam is no border for the smoothing
        # or the parts.
        welded = weld_by_position(
            canonical, WELD_TOLERANCE * float(np.linalg.norm(np.ptp(canonical, axis=0)))
        )
        _, first = np.unique(welded, return_index=True)
        count = len(first)
        points = canonical[first]
        all_faces = welded[np.asarray(mesh.faces, np.int64)]
        proper = (
            (all_faces[:, 0] != all_faces[:, 1])
            & (all_faces[:, 1] != all_faces[:, 2])
            & (all_faces[:, 2] != all_faces[:, 0])
        )
        faces = all_faces[proper]

        surface = trimesh.Trimesh(registered.vertices, registered.faces, process=False)
        closest, distance, triangles = trimesh.proximity.closest_point(surface, points)
        bary = safe_barycentric(surface.triangles[triangles], closest)
        fade = np.clip((distance / diagonal - FADE_START) / (FADE_END - FADE_START), 0.0, 1.0)
        weights = 1.0 - fade * fade * (3.0 - 2.0 * fade)
        rows = np.repeat(np.arange(count), 3)
        corners = registered.faces[triangles]
        matrix = sp.csr_matrix(
            ((bary * weights[:, None]).ravel(), (rows, corners.ravel())),
            shape=(count, len(registered.vertices)),
        )

        labels = _components(faces, count)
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
        smoothing = _smoothing(faces, count, free)
        parts = np.unique(labels[rigid])
        part_rows = (
            sp.vstack([sp.csr_matrix(matrix[labels == label].mean(axis=0)) for label in parts]).tocsr()
            if len(parts)
            else sp.csr_matrix((0, len(registered.vertices)))
        )
        part_of = np.full(count, -1, np.int64)
        part_of[rigid] = np.searchsorted(parts, labels[rigid])
        matrix = sp.diags((~rigid).astype(float)) @ matrix
        matrix.eliminate_zeros()
        reference_uv = np.einsum("nk,nkc->nc", bary, registered.uv[corners])[welded]
        texture = None
        if work_size is not None and mesh.texture is not None and mesh.uv is not None:
            texture = _own_texture(mesh, reference_uv, weights[welded], work_size)
        averaging = _averaging(
            registered.vertices, registered.faces, AVERAGING_RADIUS * diagonal, AVERAGING_RINGS
        )
        corner_points = points[faces]
        rest_cross = face_normals(points, faces)
        areas = np.linalg.norm(rest_cross, axis=1)
        squares = (np.diff(corner_points, axis=1, append=corner_points[:, :1]) ** 2).sum(axis=(1, 2))
        quality = 2.0 * np.sqrt(3.0) * areas / np.maximum(squares, 1e-300)
        guarded = (areas > UNFOLD_MIN_AREA * np.median(areas)) & (quality > UNFOLD_MIN_QUALITY)
        vertex_faces = vertex_face_incidence(faces, count)
        return cls(
            mesh=mesh,
            averaging=averaging,
            matrix=matrix.tocsr(),
            weights=weights[welded],
            reference_uv=reference_uv,
            smoothing=smoothing,
            part_rows=part_rows,
            part_of=part_of,
            triangles=faces,
            rest_cross=rest_cross,
            guarded=guarded,
            vertex_faces=vertex_faces,
            texture=texture,
            frame=frame,
            welded=welded,
            rest=np.ascontiguousarray(points),
        )

    def texture_image(self, delta_s: np.ndarray, delta_v: np.ndarray, coefficients: np.ndarray) -> np.ndarray:
        """A new copy (H, W, 3) uint8 of the artist texture with the identity change
        (working-resolution images) added."""
        own = self.texture
        out = np.array(self.mesh.texture[..., :3], np.uint8, copy=True)
        flat = out.reshape(-1, 3)
        synthesise_at_taps(
            own.saturation,
            own.value,
            coefficients,
            own.texels,
            own.indices,
            own.weights,
            delta_s.ravel(),
            delta_v.ravel(),
            flat,
        )
        return out

    def carry(self, displacements: np.ndarray) -> np.ndarray:
        """Local displacements (k, 9409, 3), e.g. expression shapes, on the artist's vertices.

        Unlike :meth:`vertices`, nothing is averaged or smoothed: an expression is as local as a
        lid's edge, and the identity change's averaging would blur it away (four smoothing steps
        left the demo cartoon head's lid open at 29 % of its gap at eyeBlink = 1 against 18 %
        unsmoothed, and made 8 folds against 1). Rigid parts (eyeballs, teeth) move as one, with
        their region's mean.

        Returns
        -------
        displacements : (k, n_artist, 3) float64
            Canonical frame.
        """
        count = displacements.shape[0]
        columns = np.ascontiguousarray(displacements.transpose(1, 0, 2).reshape(displacements.shape[1], -1))
        moved = self.matrix @ columns
        rigid = self.part_of >= 0
        if rigid.any():
            moved[rigid] = (self.part_rows @ columns)[self.part_of[rigid]]
        return moved[self.welded].reshape(-1, count, 3).transpose(1, 0, 2)

    def vertices(self, displacement: np.ndarray) -> np.ndarray:
        """The artist mesh's vertices (n_artist, 3), in its own units and frame, for a canonical
        reference displacement (9409, 3)."""
        averaged = self.averaging @ displacement
        # Applied step by step: the product of the steps would fill the matrix in (4-ring rows).
        moved = np.ascontiguousarray(self.matrix @ averaged)
        rigid = self.part_of >= 0
        if rigid.any():
            moved[rigid] = (self.part_rows @ averaged)[self.part_of[rigid]]
        step = self.smoothing
        _smooth(step.indptr, step.indices, step.data, moved, np.empty_like(moved), SMOOTHING_STEPS)
        _unfold(
            moved,
            self.rest,
            self.triangles,
            self.rest_cross,
            self.guarded,
            step.indptr,
            step.indices,
            step.data,
            self.vertex_faces.indptr,
            self.vertex_faces.indices,
            UNFOLD_ROUNDS,
        )
        return self.mesh.vertices + self.frame.vectors_to_own(moved[self.welded])
