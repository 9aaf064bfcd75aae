"""Closing the artist's own lids and lips, where the artist's mesh has openings of its own.

The expressions are solved, lids and lips shut, on the registered face, and carried onto the
artist's mesh by a closest-point map. An artist's lids are not where the registered ones are,
though: a goblin's lids sit round eyeballs that bulge in front of the registered face, so the
carried blink slides them down behind the eyeball and leaves it showing. Where the artist's mesh
has an opening of its own around an eye or the mouth (a boundary loop there), each closing shape
is corrected on it: the opening's two margins are drawn together to the same contact gap as on
the registered face, the correction spread over each lid with a smooth falloff, and the lids are
kept outside the eyeballs (the rigid parts there, taken as spheres). Meshes whose eyes are painted
on (most low-poly game heads) have no opening to close and are left as carried.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg  # noqa: F401  (sp.linalg)
from scipy.sparse.csgraph import connected_components, depth_first_order

from .expressions import PairedMargins, arc_fractions, pair_margins
from .gradients import vertex_adjacency

NEAR_SHARE = 0.75
"""A boundary loop belongs to an opening when its vertices lie within this share of the
registered margin's width from the margin's centre."""

MIN_LOOP = 6
"""Fewest vertices near the opening a loop needs (fewer: a stray hole, not an eye or a mouth)."""

FALLOFF_SHARE = 0.35
"""How far a margin's correction spreads over its lid, as a share of the opening's width."""

CORRECTION_ROUNDS = 8
"""Rounds of the margins' correction (each takes up most of what the one before left)."""

EYEBALL_CLEARANCE = 1.03
"""Lid vertices are kept this far outside an eyeball's sphere, as a share of its radius."""


@dataclass(frozen=True)
class OwnOpening(PairedMargins):
    """One opening of the artist's mesh: its margins paired, and the lids they pull.

    Indices are of the artist mesh's welded points (``OwnMeshTransfer.rest``).

    Attributes
    ----------
    name : str
        ``eye_left``, ``eye_right`` or ``lips``.
    upper : (p,) int64
        Upper-margin points, corners left out.
    lower : (p, 2) int64, weights : (p, 2) float64
        The lower-margin segment each pairs with, and the point on it.
    direction : (p, 3) float64
        Unit opening direction of each pair on the neutral result.
    spread_upper, spread_lower : (w, p) sparse
        Each point's share of each pair's correction, for the upper and the lower lid: the
        correction itself on the margin, interpolated harmonically over the lid, fading to none
        ``FALLOFF_SHARE`` of the width away.
    eyeballs : tuple of (centre (3,), radius, members (k,) int64)
        Rigid parts at the opening, taken as spheres.
    """

    name: str
    upper: np.ndarray
    lower: np.ndarray
    weights: np.ndarray
    direction: np.ndarray
    spread_upper: sp.csr_matrix
    spread_lower: sp.csr_matrix
    eyeballs: tuple


def _boundary_loops(triangles: np.ndarray, count: int) -> list[np.ndarray]:
    """Each boundary loop's points, in order around it."""
    edges = np.sort(
        np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]]), axis=1
    )
    unique, counts = np.unique(edges, axis=0, return_counts=True)
    boundary = unique[counts == 1]
    if not len(boundary):
        return []
    graph = sp.coo_matrix((np.ones(len(boundary)), (boundary[:, 0], boundary[:, 1])), shape=(count, count))
    _, labels = connected_components(graph, directed=False)
    # One edge of each loop cut, so that a depth-first walk from its end runs once round the loop.
    _, first_edge = np.unique(labels[boundary[:, 0]], return_index=True)
    kept = np.ones(len(boundary), bool)
    kept[first_edge] = False
    cut = sp.coo_matrix((np.ones(kept.sum()), (boundary[kept, 0], boundary[kept, 1])), shape=(count, count))
    cut = (cut + cut.T).tocsr()
    return [depth_first_order(cut, start, directed=False)[0] for start in boundary[first_edge, 0]]


_TOPOLOGY: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _topology(own_mesh) -> tuple[list[np.ndarray], sp.csr_matrix]:
    """An artist mesh's boundary loops and vertex adjacency, found once per mesh (the result
    changes with every slider move; its topology does not)."""
    found = _TOPOLOGY.get(own_mesh)
    if found is None:
        count = len(own_mesh.rest)
        found = _TOPOLOGY[own_mesh] = (
            _boundary_loops(own_mesh.triangles, count),
            vertex_adjacency(own_mesh.triangles, count),
        )
    return found


def _spread(
    adjacency: sp.csr_matrix,
    points: np.ndarray,
    sources: np.ndarray,
    values: sp.csr_matrix,
    side: np.ndarray,
    radius: float,
) -> sp.csr_matrix:
    """(w, p) weights taking p pair corrections to every point: the harmonic interpolation over
    one lid (``side``) of the corrections at its margin (``sources``, ``values`` (s, p) giving each
    source's correction from the pairs'), fading to zero ``radius`` from the margin."""
    distance = np.linalg.norm(points[side][:, None] - points[sources][None], axis=-1).min(axis=1)
    free = side[(distance < radius) & ~np.isin(side, sources)]
    count = len(points)
    if len(free):
        laplacian = sp.diags(np.asarray(adjacency.sum(axis=1)).ravel()) - adjacency
        inner = laplacian[free][:, free].tocsc()
        inner = inner + sp.diags(np.full(len(free), 1e-9 * inner.diagonal().mean()))
        # Free points not on the lid's side, or beyond the fade, are held at 0 (boundary).
        coupling = -(laplacian[free][:, sources] @ values).toarray()
        harmonic = (
            sp.linalg.splu(inner).solve(coupling)
            if coupling.any()
            else np.zeros((len(free), values.shape[1]))
        )
    else:
        harmonic = np.zeros((0, values.shape[1]))
    rows = np.r_[np.repeat(sources, values.shape[1]), np.repeat(free, values.shape[1])]
    cols = np.r_[
        np.tile(np.arange(values.shape[1]), len(sources)), np.tile(np.arange(values.shape[1]), len(free))
    ]
    data = np.r_[values.toarray().ravel(), harmonic.ravel()]
    keep = np.abs(data) > 1e-6
    return sp.csr_matrix((data[keep], (rows[keep], cols[keep])), shape=(count, values.shape[1]))


def own_openings(
    own_mesh, points: np.ndarray, margins, reference_vertices: np.ndarray
) -> dict[str, OwnOpening]:
    """The openings of an artist's mesh, matched to the registered face's margins.

    Parameters
    ----------
    own_mesh : OwnMeshTransfer
    points : (w, 3) float64
        The artist mesh's welded points on the neutral result, canonical frame.
    margins : sequence of expressions.Margin
    reference_vertices : (9409, 3) float64
        The neutral result in the reference topology.

    Returns
    -------
    dict of str to OwnOpening
        Only the openings the artist's mesh has.
    """
    loops, adjacency = _topology(own_mesh)
    rigid = own_mesh.part_of >= 0
    found = {}
    for margin in margins:
        margin_points = reference_vertices[margin.upper]
        centre = margin_points.mean(axis=0)
        corners = reference_vertices[margin.corners]
        width = float(np.linalg.norm(corners[0] - corners[1]))
        near = [(int((np.linalg.norm(points[loop] - centre, axis=1) < NEAR_SHARE * width).sum()), k)
                for k, loop in enumerate(loops)]  # fmt: skip
        if not near or max(near)[0] < MIN_LOOP:
            continue
        loop = loops[max(near)[1]]
        ends = [int(np.argmin(np.linalg.norm(points[loop] - corner, axis=1))) for corner in corners]
        if ends[0] == ends[1]:
            continue
        rolled = np.roll(loop, -ends[0])
        split = (ends[1] - ends[0]) % len(loop)
        first, second = rolled[: split + 1], np.r_[rolled[split:], rolled[:1]]
        up = margin.direction.mean(axis=0)
        if points[first].mean(axis=0) @ up < points[second].mean(axis=0) @ up:
            first, second = second[::-1], first[::-1]
        # first runs from corner 0 to corner 1 along the upper margin; second back along the lower.
        upper = first[1:-1]
        if not len(upper):
            continue
        pairs, weights = pair_margins(first, second, points)
        lower = second[::-1]
        along, stops = arc_fractions(first, points)[1:-1], arc_fractions(lower, points)
        difference = points[upper] - (
            points[pairs[:, 0]] * weights[:, :1] + points[pairs[:, 1]] * weights[:, 1:]
        )
        length = np.linalg.norm(difference, axis=1, keepdims=True)
        direction = np.where(
            length > 1e-9 * width, difference / np.maximum(length, 1e-300), up / np.linalg.norm(up)
        )
        radius = FALLOFF_SHARE * width
        candidates = np.flatnonzero((np.linalg.norm(points - centre, axis=1) < width + radius) & ~rigid)
        # Each candidate follows the margin it is nearer: the upper lid the upper margin's pulls.
        to_upper = np.linalg.norm(points[candidates][:, None] - points[upper][None], axis=-1).min(axis=1)
        to_lower = np.linalg.norm(points[candidates][:, None] - points[lower][None], axis=-1).min(axis=1)
        upper_side, lower_side = candidates[to_upper <= to_lower], candidates[to_upper > to_lower]
        count = len(upper)
        upper_values = sp.identity(count, format="csr")
        # Each lower-margin point takes the correction of the pair nearest it along the margin.
        lower_inner = lower[1:-1]
        nearest_pair = np.abs(stops[1:-1][:, None] - along[None]).argmin(axis=1)
        lower_values = sp.csr_matrix(
            (np.ones(len(lower_inner)), (np.arange(len(lower_inner)), nearest_pair)),
            shape=(len(lower_inner), count),
        )
        spread_upper = _spread(adjacency, points, upper, upper_values, upper_side, radius)
        spread_lower = _spread(adjacency, points, lower_inner, lower_values, lower_side, radius)
        eyeballs = []
        if margin.name != "lips":
            for part in np.unique(own_mesh.part_of[rigid]):
                members = np.flatnonzero(own_mesh.part_of == part)
                ball = points[members].mean(axis=0)
                if np.linalg.norm(ball - centre) < width:
                    eyeballs.append(
                        (ball, float(np.median(np.linalg.norm(points[members] - ball, axis=1))), members)
                    )
        found[margin.name] = OwnOpening(
            margin.name, upper, pairs, weights, direction, spread_upper, spread_lower, tuple(eyeballs)
        )
    return found


def close_own(opening: OwnOpening, neutral: np.ndarray, posed: np.ndarray, gap_share: float) -> np.ndarray:
    """A closing shape corrected so that the opening shuts to ``gap_share`` of its neutral gap.

    Parameters
    ----------
    opening : OwnOpening
    neutral, posed : (w, 3) float64
        The welded points on the neutral result and in the carried closing shape.
    gap_share : float
        The contact gap left, as a share of each pair's neutral opening (for the lips, the opening
        with the jaw open is passed as ``neutral``).

    Returns
    -------
    posed : (w, 3) float64
        Corrected (a new array).
    """
    opened = np.maximum(opening.gap(neutral), 0.0)
    target = gap_share * opened[:, None] * opening.direction
    lower_rest = (
        neutral[opening.lower[:, 0]] * opening.weights[:, :1]
        + neutral[opening.lower[:, 1]] * opening.weights[:, 1:]
    )
    out = posed
    # The margins' points are moved through the spread, whose lower side is matched to the pairs
    # only nearest-point-wise: a few rounds take up what one leaves.
    for _ in range(CORRECTION_ROUNDS):
        correction = target - opening.differences(out)
        # The lid that moved takes the correction: a blink's upper lid, the jaw's lower lip.
        moved_upper = np.linalg.norm(posed[opening.upper] - neutral[opening.upper], axis=1)
        lower_points = (
            posed[opening.lower[:, 0]] * opening.weights[:, :1]
            + posed[opening.lower[:, 1]] * opening.weights[:, 1:]
        )
        moved_lower = np.linalg.norm(lower_points - lower_rest, axis=1)
        upper_share = (moved_upper + 1e-12) / (moved_upper + moved_lower + 2e-12)
        out = out + opening.spread_upper @ (correction * upper_share[:, None])
        out = out - opening.spread_lower @ (correction * (1.0 - upper_share)[:, None])
    for centre, radius, _ in opening.eyeballs:
        offset = out - centre
        distance = np.linalg.norm(offset, axis=1)
        moved = (opening.spread_upper.getnnz(axis=1) + opening.spread_lower.getnnz(axis=1)) > 0
        inside = moved & (distance < EYEBALL_CLEARANCE * radius)
        out[inside] = (
            centre + offset[inside] / np.maximum(distance[inside, None], 1e-300) * EYEBALL_CLEARANCE * radius
        )
    return out
