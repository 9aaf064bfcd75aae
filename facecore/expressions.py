"""Expressions: ICT-FaceKit's 53 expression shapes carried onto any result by deformation transfer.

Sumner and Popović's deformation transfer, in the gradient space the blend already works in: each
source expression is a per-triangle deformation S_e of the ICT neutral face (``RestFrames`` of the
neutral, the gradients of neutral + shape); on a result x, whose own gradients relative to the
average face are F_x, the expression's gradients are S_e · F_x, and the prefactored Poisson system
turns them back into positions. A snout or huge eyes then get expressions shaped to them, where
copying the displacements would not.

Deformation transfer keeps the lids' and lips' turning but not where they meet: a cartoon's eye
twice as tall as a human's half-closes at eyeBlink = 1. The closing shapes (eyeBlink, and jawOpen
+ mouthClose for the lips) are therefore solved once more with the lid and lip margins pulled
together by a stiff penalty, a second Cholesky factor of the same system made once per model.
"""

from __future__ import annotations

import atexit
import functools
import itertools
import logging
import time
import weakref
from dataclasses import dataclass, replace
from pathlib import Path

import numba
import numpy as np
import scipy.sparse as sp

from .arkit import arkit_targets
from .errors import ParameterError
from .gradients import RestFrames, face_normals, gradient_operator, vertex_adjacency, vertex_face_incidence
from .reference import FACE_VERTEX_COUNT, asset_path, load_reference
from .solve import CholeskyFactor

log = logging.getLogger(__name__)

EXPRESSIONS_ASSET = "ict_expressions.npz"

MARGINS = {
    "eye_right": ((36, 37, 38, 39), (39, 40, 41, 36)),
    "eye_left": ((42, 43, 44, 45), (45, 46, 47, 42)),
    "lips": ((60, 61, 62, 63, 64), (64, 65, 66, 67, 60)),
}
"""Each closing opening's upper and lower margin, as chains of iBUG landmarks (0-based) the margin
runs through on the reference mesh."""

CLOSING = {"eyeBlink_R": ("eye_right",), "eyeBlink_L": ("eye_left",), "mouthClose": ("lips",)}
"""The shapes that close an opening, and which. mouthClose closes the lips together with jawOpen,
as ARKit defines it: its delta is taken from jawOpen + mouthClose, less jawOpen's."""

CONTACT_WEIGHT = 1e4
"""The margin penalty's weight, relative to the system's mean diagonal: stiff enough to close the
lids to a few per cent of their opening, soft enough to leave the factor well conditioned."""

UNFOLD_ROUNDS = 30
"""Most relaxation rounds spent unfolding a shape (each widens the relaxed region by a ring)."""

RELAX_STEPS = 8
"""Relaxation steps in each round."""

UNFOLD_PASSES = 6
"""Most passes of the relaxation, each followed by a check of the whole face."""

SLIVER_SHARE = 0.05
"""Triangles under this share of the median area are slivers, left out of the fold count. The ICT
mesh has a few at each corner of the mouth (1/20 to 1/60 of the median), where the lips' outer
and inner surfaces meet: folded on the kit's own neutral face and in its own shapes, they are too
small to see, and their facing is noise."""

FOLD_COSINE = -0.2
"""A triangle is folded when the cosine of its normal with the summed normals at its corners is
under this: clearly facing away from its neighbours."""

CREASE_COSINE = 0.2
"""Triangles whose cosine is under this on the neutral face sit on a sharp crease (a lid's edge,
where the surface turns into the socket; a lip's corner): a slight move turns them past
``FOLD_COSINE`` without any fold, so they are not counted (see :func:`creases`)."""

CONTACT_GAP = 0.03
"""The gap a closing shape leaves, as a share of the opening's (the lips' with the jaw open): the
margins meet without quite touching, so the triangles at the corners, squeezed between them, keep
their facing instead of folding through."""

OPEN_SHARE = 0.05
"""An opening whose neutral gap is under this share of its width is taken as closed already (a
creature without eye or mouth openings): it is held as it is, not pulled shut."""


@functools.lru_cache(maxsize=1)
def expression_shapes() -> tuple[tuple[str, ...], np.ndarray]:
    """ICT-FaceKit's expression shapes on the reference face area.

    Returns
    -------
    names : tuple of str
        The 53 ICT names (ARKit's, with ``_L``/``_R`` for the subject's left and right).
    deltas : (53, 9409, 3) float32
        Displacements from the ICT neutral face, centimetres (read-only).
    """
    with np.load(asset_path(EXPRESSIONS_ASSET).open("rb")) as data:
        names = tuple(str(name) for name in data["names"])
        deltas = data["deltas"]
    deltas.setflags(write=False)
    return names, deltas


class PairedMargins:
    """An opening's two margins, paired: each of ``upper`` (p,) with the point ``weights`` (p, 2)
    along the segment ``lower`` (p, 2), apart along ``direction`` (p, 3) when open."""

    upper: np.ndarray
    lower: np.ndarray
    weights: np.ndarray
    direction: np.ndarray

    def differences(self, vertices: np.ndarray) -> np.ndarray:
        """Upper minus paired lower point, (..., p, 3), for vertices (..., n, 3)."""
        lower = (
            vertices[..., self.lower[:, 0], :] * self.weights[:, :1]
            + vertices[..., self.lower[:, 1], :] * self.weights[:, 1:]
        )
        return vertices[..., self.upper, :] - lower

    def gap(self, vertices: np.ndarray) -> np.ndarray:
        """Signed gap of each pair along its opening direction, (..., p)."""
        return np.einsum("...pc,pc->...p", self.differences(vertices), self.direction)


@dataclass(frozen=True)
class Margin(PairedMargins):
    """One opening's margins: each upper-margin vertex paired with a point on the lower margin.

    Attributes
    ----------
    name : str
    upper : (p,) int64
        Upper-margin vertices (corners left out).
    lower : (p, 2) int64, weights : (p, 2) float64
        The lower-margin segment each pairs with, and the point on it.
    direction : (p, 3) float64
        Unit opening direction of each pair (upper minus lower on the open ICT face), along which a
        crossing is measured.
    width : float
        Corner to corner on the ICT neutral, centimetres.
    corners : (2,) int64
        The corner vertices, where the upper margin starts and ends.
    """

    name: str
    upper: np.ndarray
    lower: np.ndarray
    weights: np.ndarray
    direction: np.ndarray
    width: float
    corners: np.ndarray


def _edge_graph(vertices: np.ndarray, faces: np.ndarray) -> sp.csr_matrix:
    """The mesh's edges weighted by their lengths, (n, n) symmetric."""
    graph = vertex_adjacency(faces, len(vertices)).tocoo()
    lengths = np.linalg.norm(vertices[graph.row] - vertices[graph.col], axis=1)
    return sp.csr_matrix((lengths, (graph.row, graph.col)), shape=graph.shape)


def _chain(graph: sp.csr_matrix, landmarks: np.ndarray, chain: tuple[int, ...]) -> np.ndarray:
    """The shortest edge path through the landmarks of a chain, in order."""
    from scipy.sparse.csgraph import dijkstra

    path = [int(landmarks[chain[0]])]
    for start, end in itertools.pairwise(chain):
        _, previous = dijkstra(graph, indices=landmarks[start], return_predecessors=True)
        leg = [int(landmarks[end])]
        while leg[-1] != landmarks[start]:
            leg.append(int(previous[leg[-1]]))
        path += leg[::-1][1:]
    return np.array(path, np.int64)


def arc_fractions(path: np.ndarray, points: np.ndarray) -> np.ndarray:
    """How far along a path (k,) of point indices each of its points is, 0 to 1, (k,) float64."""
    lengths = np.linalg.norm(np.diff(points[path], axis=0), axis=1)
    return np.r_[0.0, np.cumsum(lengths)] / max(lengths.sum(), 1e-300)


def pair_margins(upper: np.ndarray, lower: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The point of the lower margin as far along it, corner to corner, as each upper vertex is
    along the upper margin.

    Parameters
    ----------
    upper : (k,) int64
        The upper margin from the first corner to the second, corners included.
    lower : (m,) int64
        The lower margin from the second corner back to the first.
    points : (n, 3) float64

    Returns
    -------
    segments : (k - 2, 2) int64, weights : (k - 2, 2) float64
        For each upper vertex but the corners, the lower segment and the point on it.
    """
    lower = lower[::-1]
    along = arc_fractions(upper, points)[1:-1]
    stops = arc_fractions(lower, points)
    segment = np.clip(np.searchsorted(stops, along) - 1, 0, len(lower) - 2)
    share = (along - stops[segment]) / np.maximum(stops[segment + 1] - stops[segment], 1e-300)
    return np.stack([lower[segment], lower[segment + 1]], axis=1), np.stack([1.0 - share, share], axis=1)


@functools.lru_cache(maxsize=1)
def margins() -> tuple[Margin, ...]:
    """The eyes' and the lips' margins on the reference topology."""
    reference = load_reference()
    names, deltas = expression_shapes()
    neutral = reference.vertices
    graph = _edge_graph(neutral, reference.faces)
    # The lips touch on the neutral face: their opening direction is read with the jaw open.
    opened = neutral + deltas[names.index("jawOpen")]
    found = []
    for name, (upper_chain, lower_chain) in MARGINS.items():
        upper = _chain(graph, reference.landmarks, upper_chain)
        lower = _chain(graph, reference.landmarks, lower_chain)
        segments, weights = pair_margins(upper, lower, neutral)
        upper = upper[1:-1]
        shape = opened if name == "lips" else neutral
        corners = reference.landmarks[[upper_chain[0], upper_chain[-1]]]
        margin = Margin(name, upper, segments, weights, np.zeros((len(upper), 3)), 0.0, corners)
        difference = margin.differences(shape)
        direction = difference / np.linalg.norm(difference, axis=1, keepdims=True)
        width = float(np.linalg.norm(neutral[corners[0]] - neutral[corners[1]]))
        found.append(Margin(name, upper, segments, weights, direction, width, corners))
    return tuple(found)


@dataclass(frozen=True)
class Closure:
    """How far one opening closes on its closing shape.

    Attributes
    ----------
    opening : str
        ``eye_left``, ``eye_right`` or ``lips``.
    shape : str
        The closing shape (for the lips, jawOpen + mouthClose).
    open_gap : float
        Mean gap of the open face (for the lips, with the jaw open), in the face's units.
    closed_gap : float
        Mean absolute gap at weight 1.
    crossing : float
        Deepest crossing (one margin through the other) beyond the face's own on its neutral
        face, 0 when none.
    closable : bool
        False when the face has no opening there (its neutral gap is all but zero).
    """

    opening: str
    shape: str
    open_gap: float
    closed_gap: float
    crossing: float
    closable: bool

    @property
    def ratio(self) -> float:
        """Closed over open gap (0 when the opening is not closable)."""
        return self.closed_gap / self.open_gap if self.closable and self.open_gap > 0 else 0.0


@dataclass(frozen=True)
class Expressions:
    """A face's expression shapes.

    Attributes
    ----------
    names : tuple of str
        ICT names, in the kit's order.
    deltas : (53, n, 3) float64
        Displacement of each shape at weight 1 from the neutral face.
    closure : tuple of Closure
        The eyes' and the lips' closure on their closing shapes.
    turned : (53,) int64
        Triangles each shape folds over at weight 1 that were not folded on the neutral face (see
        :func:`folded`; mouthClose's with the jaw open), slivers left out.
    seconds : float
        Time the transfer took.
    registered_closure : tuple of Closure
        On an artist's own mesh: the closure on the registered face, the shapes were solved on.
    """

    names: tuple[str, ...]
    deltas: np.ndarray
    closure: tuple[Closure, ...]
    turned: np.ndarray
    seconds: float
    registered_closure: tuple[Closure, ...] = ()

    def delta(self, name: str) -> np.ndarray:
        """One shape's displacement (n, 3)."""
        if name not in self.names:
            raise ParameterError(f"unknown expression {name!r}")
        return self.deltas[self.names.index(name)]

    def carried(self, own_mesh, vertices: np.ndarray, reference_vertices: np.ndarray) -> Expressions:
        """The same shapes on an artist's own mesh: closed on its own openings, unfolded there.

        Parameters
        ----------
        own_mesh : OwnMeshTransfer
        vertices : (n_artist, 3) float64
            The result on the artist's mesh, canonical frame.
        reference_vertices : (9409, 3) float64
            The same result in the reference topology (the one the shapes were transferred on).

        Returns
        -------
        Expressions
            ``closure`` measured on the artist's own openings (an opening the artist's mesh does
            not have is reported not closable); ``registered_closure`` keeps the registered face's.
        """
        from .closure import close_own, own_openings

        started = time.perf_counter()
        vertices = np.asarray(vertices, np.float64)
        faces = np.asarray(own_mesh.mesh.faces, np.int64)
        posed = vertices[None] + own_mesh.carry(self.deltas)
        jaw, close = self.names.index("jawOpen"), self.names.index("mouthClose")
        posed[close] += posed[jaw] - vertices
        first = np.unique(own_mesh.welded, return_index=True)[1]
        neutral = vertices[first]
        openings = own_openings(own_mesh, neutral, margins(), reference_vertices)
        closure = []
        for shape, names in CLOSING.items():
            k = self.names.index(shape)
            for name in names:
                opening = openings.get(name)
                if opening is None:
                    closure.append(Closure(name, _closure_label(shape), 0.0, 0.0, 0.0, False))
                    continue
                opened = posed[jaw][first] if name == "lips" else neutral
                shut = close_own(opening, opened, posed[k][first], CONTACT_GAP)
                posed[k] = shut[own_mesh.welded]
                closure.append(_closure(opening, name, _closure_label(shape), neutral, opened, shut))
        ignore = creases(vertices, faces)
        turned = _unfolder_for(own_mesh).unfold(vertices, posed, ignore)
        deltas = posed - vertices[None]
        deltas[close] -= deltas[jaw]
        return replace(
            self,
            deltas=deltas,
            turned=turned,
            closure=tuple(closure),
            registered_closure=self.closure,
            seconds=self.seconds + time.perf_counter() - started,
        )

    def posed(self, vertices: np.ndarray, weights: dict[str, float]) -> np.ndarray:
        """The face (n, 3) with the named shapes at the given weights added."""
        out = np.array(vertices, np.float64, copy=True)
        for name, weight in weights.items():
            if weight:
                out += weight * self.delta(name)
        return out


def _closure_label(shape: str) -> str:
    return "jawOpen + mouthClose" if shape == "mouthClose" else shape


def _closure(margin, opening: str, label: str, neutral, opened, shut) -> Closure:
    """How far a margin (``Margin`` or ``closure.OwnOpening``) shut: ``opened`` is the open face
    (the jaw open, for the lips), ``neutral`` the face whose own crossing is not counted."""
    gap = margin.gap(shut)
    own_crossing = np.maximum(-margin.gap(neutral), 0.0)
    return Closure(
        opening,
        label,
        float(np.abs(margin.gap(opened)).mean()),
        float(np.abs(gap).mean()),
        float(np.maximum(-gap - own_crossing, 0.0).max()),
        True,
    )


@numba.njit(cache=True, fastmath=True)
def _change_rows(change, base, rows):
    """rows[3t + d, 3k + c] = ((S_k − I) F_t)[c, d]: every shape's gradient change, laid out as the
    gradient operator's rows (one column per shape and coordinate)."""
    for t in range(base.shape[0]):
        for k in range(change.shape[0]):
            for c in range(3):
                for d in range(3):
                    rows[3 * t + d, 3 * k + c] = (
                        change[k, t, c, 0] * base[t, 0, d]
                        + change[k, t, c, 1] * base[t, 1, d]
                        + change[k, t, c, 2] * base[t, 2, d]
                    )
    return rows


@numba.njit(cache=True, inline="always")
def _normal(points, a, b, c):
    u0, u1, u2 = points[b, 0] - points[a, 0], points[b, 1] - points[a, 1], points[b, 2] - points[a, 2]
    w0, w1, w2 = points[c, 0] - points[a, 0], points[c, 1] - points[a, 1], points[c, 2] - points[a, 2]
    return u1 * w2 - u2 * w1, u2 * w0 - u0 * w2, u0 * w1 - u1 * w0


@numba.njit(cache=True, fastmath=True)
def _fold_mask(points, faces, normals, around, below, out):
    """out[t] = the cosine of triangle t's normal with the summed normals at its corners is under ``below``."""
    around[:] = 0.0
    for t in range(faces.shape[0]):
        n0, n1, n2 = _normal(points, faces[t, 0], faces[t, 1], faces[t, 2])
        normals[t, 0], normals[t, 1], normals[t, 2] = n0, n1, n2
        for corner in range(3):
            v = faces[t, corner]
            around[v, 0] += n0
            around[v, 1] += n1
            around[v, 2] += n2
    for t in range(faces.shape[0]):
        s0, s1, s2 = 0.0, 0.0, 0.0
        for corner in range(3):
            v = faces[t, corner]
            s0 += around[v, 0]
            s1 += around[v, 1]
            s2 += around[v, 2]
        out[t] = _cosine(normals[t, 0], normals[t, 1], normals[t, 2], s0, s1, s2) < below
    return out


@numba.njit(cache=True, inline="always")
def _cosine(a0, a1, a2, b0, b1, b2):
    length = np.sqrt((a0 * a0 + a1 * a1 + a2 * a2) * (b0 * b0 + b1 * b1 + b2 * b2))
    return (a0 * b0 + a1 * b1 + a2 * b2) / length if length > 0.0 else 1.0


def creases(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Triangles (T,) bool not counted as folds on a face: those on sharp creases
    (``CREASE_COSINE``) or folded already, and slivers (``SLIVER_SHARE``)."""
    return folded(vertices[None], faces, CREASE_COSINE)[0] | slivers(vertices, faces)


def slivers(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Triangles (T,) bool far smaller than the face's typical one (``SLIVER_SHARE``)."""
    areas = np.linalg.norm(face_normals(vertices, faces), axis=1)
    return areas < SLIVER_SHARE * np.median(areas)


def folded(points: np.ndarray, faces: np.ndarray, below: float = FOLD_COSINE) -> np.ndarray:
    """Which triangles are folded over, (k, T) bool, in each of k faces (k, n, 3).

    A triangle is folded when it faces away from the summed normals at its own corners
    (the cosine of the two under ``below``, ``FOLD_COSINE`` by default): a lip rolling in turns its
    triangles far from their neutral direction without folding them, while a fold faces against
    its neighbours.
    """
    points = np.ascontiguousarray(points, np.float64)
    faces = np.ascontiguousarray(faces, np.int64)
    normals, around = np.empty((len(faces), 3)), np.empty((points.shape[1], 3))
    out = np.empty((len(points), len(faces)), np.bool_)
    for k in range(len(points)):
        _fold_mask(points[k], faces, normals, around, below, out[k])
    return out


@numba.njit(cache=True, fastmath=True)
def _facing(points, faces, t, face_indptr, face_indices):
    """The cosine of triangle t's normal with the summed normals at its own corners."""
    a, b, c = faces[t, 0], faces[t, 1], faces[t, 2]
    n0, n1, n2 = _normal(points, a, b, c)
    s0, s1, s2 = 0.0, 0.0, 0.0
    for corner in range(3):
        v = faces[t, corner]
        for j in range(face_indptr[v], face_indptr[v + 1]):
            f = face_indices[j]
            m0, m1, m2 = _normal(points, faces[f, 0], faces[f, 1], faces[f, 2])
            s0 += m0
            s1 += m1
            s2 += m2
    return _cosine(n0, n1, n2, s0, s1, s2)


@numba.njit(cache=True)
def _unfold_shape(
    base, posed, faces, folds, ignore, face_indptr, face_indices, indptr, indices, rounds, steps
):
    """Relax one shape's displacement around its folds, a ring wider each round, until none is
    left; ``folds`` (T,) bool comes in as found and goes out as left. Returns the count left."""
    n = base.shape[0]
    region = np.zeros(n, np.bool_)
    grown = np.zeros(n, np.bool_)
    displacement = posed - base
    relaxed = displacement.copy()
    left = 0
    for t in range(faces.shape[0]):
        if folds[t]:
            left += 1
    for _ in range(rounds):
        if left == 0:
            break
        for t in range(faces.shape[0]):
            if folds[t]:
                for corner in range(3):
                    region[faces[t, corner]] = True
        grown[:] = region
        for v in range(n):
            if region[v]:
                for j in range(indptr[v], indptr[v + 1]):
                    grown[indices[j]] = True
        region[:] = grown
        for _ in range(steps):
            for v in range(n):
                if region[v]:
                    count = indptr[v + 1] - indptr[v]
                    for c in range(3):
                        total = 0.0
                        for j in range(indptr[v], indptr[v + 1]):
                            total += displacement[indices[j], c]
                        relaxed[v, c] = total / count
            for v in range(n):
                if region[v]:
                    for c in range(3):
                        displacement[v, c] = relaxed[v, c]
                        posed[v, c] = base[v, c] + relaxed[v, c]
        left = 0
        for v in range(n):
            if region[v]:
                for j in range(face_indptr[v], face_indptr[v + 1]):
                    t = face_indices[j]
                    folds[t] = (
                        not ignore[t] and _facing(posed, faces, t, face_indptr, face_indices) < FOLD_COSINE
                    )
        for t in range(faces.shape[0]):
            if folds[t]:
                left += 1
    return left


class Unfolder:
    """Relaxes displaced shapes out of the folds they make, on one topology.

    The ICT shapes themselves fold a few triangles at the mouth's corners and the lids, a
    transfer carries such folds over, and carrying shapes onto an artist's coarser mesh makes
    more. Around each fold the displacement is relaxed toward its neighbours' mean, a ring wider
    each round (``UNFOLD_ROUNDS`` of ``RELAX_STEPS`` steps), until it unfolds.

    Parameters
    ----------
    faces : (T, 3) int64
    count : int
        Vertices.
    """

    def __init__(self, faces: np.ndarray, count: int):
        self.faces = np.ascontiguousarray(faces, np.int64)
        adjacency = vertex_adjacency(self.faces, count)
        incidence = vertex_face_incidence(self.faces, count)
        self.neighbours = adjacency.indptr.astype(np.int64), adjacency.indices.astype(np.int64)
        self.incidence = incidence.indptr.astype(np.int64), incidence.indices.astype(np.int64)

    def unfold(self, base: np.ndarray, posed: np.ndarray, ignore: np.ndarray) -> np.ndarray:
        """Unfold shapes in place.

        Parameters
        ----------
        base : (n, 3) float64
            The neutral face.
        posed : (k, n, 3) float64
            Each shape at weight 1; relaxed in place.
        ignore : (T,) bool
            Triangles not to count (folded on the neutral face already, or slivers).

        Returns
        -------
        folds : (k,) int64
            Folds left in each shape.
        """
        base = np.ascontiguousarray(base, np.float64)
        ignore = np.ascontiguousarray(ignore, np.bool_)
        folds = folded(posed, self.faces) & ~ignore
        left = folds.sum(axis=1)
        for k in np.flatnonzero(left):
            shape = np.ascontiguousarray(posed[k])
            # The relaxation rechecks only the triangles at the vertices it moved, while their
            # neighbours' facing moved too: the whole face is checked again after each pass.
            for _ in range(UNFOLD_PASSES):
                _unfold_shape(
                    base, shape, self.faces, folds[k], ignore, *self.incidence, *self.neighbours,
                    UNFOLD_ROUNDS, RELAX_STEPS,
                )  # fmt: skip
                folds[k] = folded(shape[None], self.faces)[0] & ~ignore
                left[k] = folds[k].sum()
                if not left[k]:
                    break
            posed[k] = shape
        return left


class ExpressionTransfer:
    """Deformation transfer of the ICT expressions onto faces in the reference topology.

    Made once per model: the source deformations, the gradient operator and a second factor of
    the Poisson system with the margins' contact penalty. :meth:`transfer` then costs one
    multi-column back-substitution for all 53 shapes, and one more for the closing ones.

    Parameters
    ----------
    model : FaceModel
        Its average face is the rest face of every gradient, as in the blend.
    """

    def __init__(self, model):
        reference = load_reference()
        self.names, shapes = expression_shapes()
        neutral = reference.vertices
        source = RestFrames.of(neutral, reference.faces)
        jaw, close = self.names.index("jawOpen"), self.names.index("mouthClose")
        # Shape k's deformation of the neutral face; mouthClose's is taken with the jaw open.
        targets = neutral[None] + shapes.astype(np.float64)
        targets[close] += shapes[jaw]
        self.change = np.stack([source.gradients(target) for target in targets]) - np.eye(3)
        self.faces = reference.faces
        self._rows = np.empty((3 * len(self.faces), 3 * len(self.names)))
        self.rest = model.rest
        self.static = np.abs(shapes).max(axis=2) < 1e-4
        self.static[close] &= self.static[jaw]
        operator = gradient_operator(model.average, reference.faces)
        self.weighted_transpose = (operator.T @ sp.diags(np.repeat(model.rest.areas, 3))).tocsr()
        laplacian = (self.weighted_transpose @ operator).tocsc()
        self.factor = CholeskyFactor(laplacian[1:, 1:])
        self.margins = margins()
        self.unfolder = Unfolder(self.faces, FACE_VERTEX_COUNT)
        self.contact = self._contact_rows()
        weight = CONTACT_WEIGHT * float(laplacian.diagonal().mean())
        self.contact_weight = weight
        contact = self.contact[:, 1:]
        self.contact_factor = CholeskyFactor(laplacian[1:, 1:] + weight * (contact.T @ contact))

    def _contact_rows(self) -> sp.csr_matrix:
        """(pairs, n) rows taking positions to each margin pair's upper-minus-lower difference."""
        rows, cols, values, start = [], [], [], 0
        for margin in self.margins:
            count = len(margin.upper)
            index = start + np.arange(count)
            rows += [index, index, index]
            cols += [margin.upper, margin.lower[:, 0], margin.lower[:, 1]]
            values += [np.ones(count), -margin.weights[:, 0], -margin.weights[:, 1]]
            start += count
        return sp.csr_matrix(
            (np.concatenate(values), (np.concatenate(rows), np.concatenate(cols))),
            shape=(start, FACE_VERTEX_COUNT),
        )

    def _right_hand_sides(self, base: np.ndarray) -> np.ndarray:
        """Gᵀ A (S_e F_x − F_x) for every shape, as columns (n, 3k)."""
        return self.weighted_transpose @ _change_rows(self.change, base, self._rows)

    def _solve(self, factor: CholeskyFactor, rhs: np.ndarray) -> np.ndarray:
        columns = rhs.shape[1] // 3
        solution = np.zeros((FACE_VERTEX_COUNT, rhs.shape[1]))
        solution[1:] = factor.solve(np.ascontiguousarray(rhs[1:]))
        return solution.reshape(FACE_VERTEX_COUNT, columns, 3).transpose(1, 0, 2)

    def _anchored(self, deltas: np.ndarray, indices: np.ndarray) -> np.ndarray:
        """Deltas moved so the vertices the source shape leaves still stay still on average."""
        still = self.static[indices].astype(np.float64)
        still[still.sum(axis=1) == 0] = 1.0
        deltas -= np.einsum("kn,knc->kc", still, deltas)[:, None] / still.sum(axis=1)[:, None, None]
        return deltas

    def transfer(self, vertices: np.ndarray, unfold: bool = True) -> Expressions:
        """Every expression shape on one face.

        Parameters
        ----------
        vertices : (9409, 3) float64
            A face in the reference topology (a blend's result, canonical frame).
        unfold : bool
            Relax the shapes out of the folds they make here (``Unfolder``); off when they are
            carried onto an artist's mesh, which is unfolded instead.

        Returns
        -------
        Expressions
        """
        started = time.perf_counter()
        vertices = np.asarray(vertices, np.float64)
        base = self.rest.gradients(vertices)
        rhs = self._right_hand_sides(base)
        deltas = self._anchored(self._solve(self.factor, rhs), np.arange(len(self.names)))
        closure = self._close(vertices, rhs, deltas)
        jaw, close = self.names.index("jawOpen"), self.names.index("mouthClose")
        # mouthClose is solved and unfolded with the jaw open; ARKit's shape is what it adds to jawOpen.
        posed = vertices[None] + deltas
        rest_folded = creases(vertices, self.faces)
        turned = (
            self.unfolder.unfold(vertices, posed, rest_folded) if unfold else np.zeros(len(posed), np.int64)
        )
        deltas = posed - vertices[None]
        deltas[close] -= deltas[jaw]
        return Expressions(self.names, deltas, closure, turned, time.perf_counter() - started)

    def _close(self, vertices: np.ndarray, rhs: np.ndarray, deltas: np.ndarray) -> tuple[Closure, ...]:
        """Solve the closing shapes again with their margins pulled shut (in place in ``deltas``)."""
        jaw = self.names.index("jawOpen")
        shut = [self.names.index(name) for name in CLOSING]
        openings = {margin.name: margin for margin in self.margins}
        opened_lips = vertices + deltas[jaw]
        scale = _scale(vertices)
        closable = {
            margin.name: float(np.abs(margin.gap(opened_lips if margin.name == "lips" else vertices)).mean())
            > OPEN_SHARE * margin.width * scale
            for margin in self.margins
        }
        targets = []
        for index, name in zip(shut, CLOSING):
            # Every pair keeps the difference the plain transfer gave it, but the closing ones.
            target = []
            for margin in self.margins:
                difference = margin.differences(vertices + deltas[index])
                if margin.name in CLOSING[name] and closable[margin.name]:
                    opening = margin.gap(vertices if margin.name != "lips" else opened_lips)
                    # Along the opening only, and never through: a pair already crossed (a lip
                    # corner shaped unlike the kit's) is shut to contact, not held crossed.
                    difference = CONTACT_GAP * np.maximum(opening, 0.0)[:, None] * margin.direction
                target.append(difference)
            targets.append(np.vstack(target) - self.contact @ vertices)
        contact_rhs = np.concatenate(
            [
                rhs[:, 3 * index : 3 * index + 3] + self.contact_weight * (self.contact.T @ target)
                for index, target in zip(shut, targets)
            ],
            axis=1,
        )
        deltas[shut] = self._anchored(self._solve(self.contact_factor, contact_rhs), np.array(shut))
        report = []
        for index, name in zip(shut, CLOSING):
            for opening in CLOSING[name]:
                opened = opened_lips if opening == "lips" else vertices
                closure = _closure(
                    openings[opening],
                    opening,
                    _closure_label(name),
                    vertices,
                    opened,
                    vertices + deltas[index],
                )
                report.append(replace(closure, closable=closable[opening]))
        return tuple(report)


def _scale(vertices: np.ndarray) -> float:
    """The face's size relative to the reference, so margin widths (cm on ICT) fit any face."""
    reference = load_reference().vertices
    return float(np.linalg.norm(np.ptp(vertices, axis=0)) / np.linalg.norm(np.ptp(reference, axis=0)))


_UNFOLDERS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _unfolder_for(own_mesh) -> Unfolder:
    """The unfolder of an artist's mesh, made once per mesh (its topology outlives every result)."""
    unfolder = _UNFOLDERS.get(own_mesh)
    if unfolder is None:
        mesh = own_mesh.mesh
        unfolder = _UNFOLDERS[own_mesh] = Unfolder(np.asarray(mesh.faces, np.int64), len(mesh.vertices))
    return unfolder


_TRANSFERS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
# Freed before the interpreter tears its modules down: a live model (the window's) would keep its
# transfer, and cholespy's bindings report factors still alive then as leaks.
atexit.register(_TRANSFERS.clear)


def transfer_for(model) -> ExpressionTransfer:
    """The model's expression transfer, made once per model (0.3–0.7 s) and kept while it lives."""
    transfer = _TRANSFERS.get(model)
    if transfer is None:
        transfer = _TRANSFERS[model] = ExpressionTransfer(model)
    return transfer


def expressions_at(blend, t: float) -> Expressions:
    """Every expression shape of a blend's result at threshold t.

    On the artist's own mesh when the blend has one: the shapes are transferred in the reference
    topology and carried onto the artist's vertices.

    Returns
    -------
    Expressions
        Deltas in the canonical frame (centimetres), for the result's vertices there.
    """
    own = blend.own_mesh
    reference = blend.vertices_at(t)
    expressions = transfer_for(blend.model).transfer(reference, unfold=own is None)
    where = "the registered face"
    if own is not None:
        expressions = expressions.carried(own, own.frame.to_canonical(blend.own_vertices_at(t)), reference)
        where = "the artist's mesh"
    for closure in expressions.closure:
        if not closure.closable:
            log.info(
                "%s: no %s opening on %s to close; held as it is", blend.artistic.name, closure.opening, where
            )
        else:
            log.info(
                "%s: %s on %s closes to %.0f %% of its opening on %s (deepest crossing %.3g cm)",
                blend.artistic.name, closure.opening, where, 100 * closure.ratio, closure.shape, closure.crossing,
            )  # fmt: skip
    return expressions


def character_targets(expressions: Expressions, visemes: bool = True) -> dict[str, np.ndarray]:
    """A result's morph targets by ARKit name, then the visemes (``arkit.arkit_targets``)."""
    return arkit_targets(expressions.names, expressions.deltas, visemes=visemes)


def export_glb(blend, t: float, path, expressions: Expressions | None = None) -> Path:
    """Write a blend's result at threshold t as an animatable GLB.

    The mesh (on the artist's own mesh when the blend has one) in metres, in the canonical frame
    (+Y up, facing +Z, as glTF wants), with its texture, and ARKit's blendshapes and the visemes
    as named morph targets.

    Parameters
    ----------
    blend : IdentityBlend
    t : float
    path : str or path-like
        A ``.glb`` file.
    expressions : Expressions, optional
        The result's shapes, when they have been made already (``expressions_at(blend, t)``).

    Returns
    -------
    Path
        The file written.
    """
    from .gltf import check_glb_path  # pygltflib only for an export

    path = check_glb_path(path)
    result = blend.in_canonical_frame(blend.at(t))
    return save_character(result, expressions if expressions is not None else expressions_at(blend, t), path)


def save_character(result, expressions: Expressions, path, png_level: int | None = None) -> Path:
    """Write a result (a Face in the canonical frame, centimetres) and its expression shapes as a
    GLB with ARKit blendshapes and visemes, in metres (``png_level`` as for ``save_glb``)."""
    if expressions.deltas.shape[1] != len(result.vertices):
        raise ParameterError(
            f"the expressions are for {expressions.deltas.shape[1]} vertices, the result has {len(result.vertices)}"
        )
    from .gltf import save_glb

    levels = {} if png_level is None else {"png_level": png_level}
    return save_glb(result, path, targets=character_targets(expressions), scale=0.01, **levels)
