"""Registration of any face mesh to the reference (paper Section 4, data preparation).

1. Landmarks: iBUG/Multi-PIE 68 points (any ≥ 8), from ``NAME.landmarks.json`` beside the mesh.
2. Similarity alignment (scale, rotation, translation) of the reference to them (Umeyama).
3. Non-rigid ICP of the reference face onto the input surface: the reference's displacement is
   kept smooth by a Laplacian term whose stiffness decreases stage by stage, landmarks pull their
   vertices, every other vertex is pulled onto the tangent plane of the closest compatible point
   of the input (rejected when too far or facing away, so hair, the back of the head, the neck and
   holes that the reference does not cover do not drag it), and input near the ears and the nose
   that nothing covers pulls the vertices there (``NonRigidFit``).

Why not ``trimesh.registration.nricp_amberg``: it rebuilds and re-solves its whole system every
iteration. Here what stays fixed through a stage — the stiffness and the landmark weights — is
factored once per stage and preconditions a few conjugate-gradient steps per iteration.

trimesh and SciPy's k-d tree are imported where a fit uses them: the window's default start
imports this module (for sidecars and sessions) but fits nothing, and they cost 0.6 s.
"""

from __future__ import annotations

import errno
import json
import os
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp

from .errors import InputError
from .frames import Frame, landmark_frame, similarity, units_frame
from .gradients import VertexNormals, face_normals, vertex_face_incidence
from .meshio import Face, atomic_file, check_mesh_size, first_occurrence_ids
from .reference import Reference, is_reference_topology
from .solve import CholeskyFactor

if TYPE_CHECKING:
    import trimesh

MIN_LANDMARKS = 8
LANDMARK_COUNT = 68
STIFFNESS_SCHEDULE = (50.0, 12.0, 3.0, 0.8)
ITERATIONS_PER_STAGE = 6
LANDMARK_WEIGHT = 10.0
REJECT_ANGLE_COS = 0.3
TANGENTIAL_WEIGHT = 0.1
"""How much sliding along the input costs against moving off it (point-to-plane ICP)."""
FREE_WEIGHT = 0.1
"""How firmly a vertex with no compatible input point is held where it is."""
CG_STEPS = 6
COVER_EDGES = 2.0
"""An input point farther than this many reference edges from every vertex is not covered."""
BORDER_RINGS = 2
EAR_CORE = 0.87
EAR_RADIUS = 0.55
NOSE_RADIUS = 0.22
"""The parts uncovered input points pull (``_protrusions``), as fractions of the reference's half-width."""


class LandmarkError(InputError):
    """Landmarks are missing, malformed, too few, off the surface or degenerate (collinear)."""


class RegistrationError(InputError):
    """A mesh cannot be registered: not a face-like surface, too small, or the fit diverged."""


@dataclass(frozen=True, eq=False)
class Registration:
    """A face registered to the reference topology.

    Attributes
    ----------
    face : Face
        The input in the reference topology (9,409 vertices), with its colour in the reference
        UV layout when it had one.
    source : Face
        The input as it was loaded.
    triangles : (9409,) int64
        For each reference vertex, the input triangle it landed on (−1 where it was not pulled).
    barycentric : (9409, 3) float64
        Its barycentric coordinates in that triangle.
    distances : (9409,) float64
        Distance from each fitted vertex to the input surface, before it was snapped onto it
        (canonical centimetres).
    landmark_errors : (L,) float64
        Distance of each given landmark's reference vertex from the landmark (canonical centimetres).
    converged : bool
    frame : Frame
        The input's own units and frame: ``face`` is in the canonical frame (the reference's:
        centimetres, Y up), ``source`` in its own; results on the artist's own mesh go back through it.
    turned : int
        Reference triangles the fit had turned over before the last pass undid them.
    """

    face: Face
    source: Face
    triangles: np.ndarray
    barycentric: np.ndarray
    distances: np.ndarray
    landmark_errors: np.ndarray
    converged: bool
    frame: Frame = field(default_factory=Frame)
    turned: int = 0

    @property
    def median_distance(self) -> float:
        """Median distance of the fit from the input, canonical centimetres."""
        return float(np.median(self.distances))

    @property
    def own_vertices(self) -> np.ndarray:
        """The registered vertices (9409, 3) in the input's own units and frame."""
        return self.frame.to_own(self.face.vertices)

    @property
    def relative_distance(self) -> float:
        """Median distance of the fit from the input, as a fraction of the registered face's diagonal."""
        return self.median_distance / max(self.face.diagonal, 1e-300)


def sidecar_path(mesh_path: str | os.PathLike) -> Path:
    """``NAME.landmarks.json`` beside ``NAME.ext``."""
    path = Path(mesh_path)
    return path.with_name(f"{path.stem}.landmarks.json")


def read_landmarks(path: str | os.PathLike) -> dict[int, np.ndarray]:
    """Read a landmark sidecar: ``{"ibug68": {"<0-67>": [x, y, z], ...}}``.

    Raises
    ------
    LandmarkError
        Missing (or a symlink loop), unreadable, not JSON, nested too deeply, of the wrong shape,
        with indices outside 0–67 or non-finite points.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise LandmarkError("landmark file not found", path) from None
    except RecursionError:
        raise LandmarkError("landmark file is not a sidecar: its JSON is too deeply nested", path) from None
    except OSError as error:
        if error.errno == errno.ELOOP:
            raise LandmarkError(
                "landmark file is a symlink loop (too many levels of symbolic links)", path
            ) from None
        raise LandmarkError(f"cannot read the landmark file ({error.strerror or error})", path) from None
    except ValueError as error:
        raise LandmarkError(f"landmark file is not valid JSON ({error})", path) from None
    return parse_landmarks(data, path)


def parse_landmarks(data, path=None) -> dict[int, np.ndarray]:
    """Landmarks from the parsed JSON of a sidecar, ``{"ibug68": {"<0-67>": [x, y, z], ...}}``.

    Raises
    ------
    LandmarkError
        Not of that shape, with indices outside 0–67 or non-finite points.
    """
    points = data.get("ibug68") if isinstance(data, dict) else None
    if not isinstance(points, dict):
        raise LandmarkError('landmark file needs an "ibug68" object of index: [x, y, z]', path)
    return check_landmarks(points, path)


_INDEX_TEXT = re.compile(r"[+-]?[0-9]+")


def _landmark_index(key, path) -> int:
    """An iBUG-68 index from a dict key: an int, or its decimal text (JSON keys are strings)."""
    integer = isinstance(key, (int, np.integer)) and not isinstance(key, (bool, np.bool_))
    if not (integer or (isinstance(key, str) and _INDEX_TEXT.fullmatch(key.strip()))):
        raise LandmarkError(f"landmark key {key!r} is not an iBUG-68 index (an integer 0-67)", path)
    index = int(key)
    if not 0 <= index < LANDMARK_COUNT:
        raise LandmarkError(f"landmark {key!r} must be an index 0-67", path)
    return index


def check_landmarks(landmarks, path=None) -> dict[int, np.ndarray]:
    """Validate landmarks given as a dict, from a sidecar or by a caller of :func:`register`.

    Parameters
    ----------
    landmarks : mapping of int (or its decimal text) to (3,) array-like
        iBUG-68 index (0–67) to point.
    path : path or str, optional
        What the landmarks belong to, for the message.

    Returns
    -------
    landmarks : dict of int to (3,) float64

    Raises
    ------
    LandmarkError
        Not a mapping, a key that is not an index 0–67 (a bool, a float, -1, 68), an index given
        twice (``3`` and ``"3"``), or a point that is not three finite numbers.
    """
    if not isinstance(landmarks, Mapping):
        raise LandmarkError(
            f"landmarks must be a dict of iBUG-68 index (0-67) to [x, y, z], not a {type(landmarks).__name__}",
            path,
        )
    checked: dict[int, np.ndarray] = {}
    for key, value in landmarks.items():
        index = _landmark_index(key, path)
        if index in checked:
            raise LandmarkError(f"landmark {index} is given twice", path)
        try:
            point = np.asarray(value, np.float64)
        except (TypeError, ValueError):
            point = None
        if point is None or point.shape != (3,):
            shown = repr(value) if len(repr(value)) <= 40 else repr(value)[:37] + "..."
            raise LandmarkError(
                f"landmark {index} must be a point [x, y, z] of three numbers, not {shown}", path
            )
        if not np.isfinite(point).all():
            raise LandmarkError(f"landmark {index} has a non-finite coordinate", path)
        checked[index] = point
    return checked


def sidecar_landmarks(mesh_path: str | os.PathLike) -> dict[int, np.ndarray]:
    """The landmarks of the sidecar beside a mesh, with an error naming the mesh when there is none."""
    sidecar = sidecar_path(mesh_path)
    if not sidecar.exists() and not sidecar.is_symlink():  # a broken link or loop: read_landmarks says which
        raise LandmarkError(
            f"not in the reference topology and no landmark file {sidecar.name} beside it; "
            f"registration needs at least {MIN_LANDMARKS} landmarks",
            mesh_path,
        )
    return read_landmarks(sidecar)


def write_landmarks(landmarks: dict[int, np.ndarray], path: str | os.PathLike) -> Path:
    """Write a landmark sidecar atomically."""
    path = Path(path)
    text = json.dumps(
        {"ibug68": {str(k): [float(c) for c in v] for k, v in sorted(landmarks.items())}}, indent=1
    )
    with atomic_file(path) as stream:
        stream.write(text.encode())
    return path


def _check_landmark_shape(landmarks: dict[int, np.ndarray], path) -> None:
    if len(landmarks) < MIN_LANDMARKS:
        raise LandmarkError(
            f"{len(landmarks)} landmarks given; registration needs at least {MIN_LANDMARKS}", path
        )
    points = np.array(list(landmarks.values()))
    centred = points - points.mean(axis=0)
    peak = np.abs(centred).max()
    if peak == 0:
        raise LandmarkError(f"all {len(points)} landmarks are at one point; they cannot fix a face", path)
    singular = np.linalg.svd(centred / peak, compute_uv=False)  # scaled: squares of 1e200 overflow
    if singular[1] < 0.05 * singular[0]:
        raise LandmarkError("landmarks are (nearly) collinear; they cannot fix an orientation", path)


def _check_landmarks_on(surface: _Surface, points: np.ndarray, indices: np.ndarray, path) -> None:
    _, distance, _ = surface.closest(points)
    far = np.flatnonzero(distance > 0.05 * surface.size)
    if len(far):
        names = ", ".join(str(indices[i]) for i in far[:5])
        worst = 100 * distance[far].max() / surface.size
        raise LandmarkError(
            f"landmarks {names} are off the surface (up to {worst:.1f} % of its size away, more than 5 %); "
            "the sidecar must be in the mesh file's own coordinates and units",
            path,
        )


LAYOUT_RESIDUAL = 0.75
NON_MANIFOLD_SHARE = 0.01
MAIN_PART_SHARE = 0.1
FOLDED_SHARE = 0.02
WELD_TOLERANCE = 1e-5
"""Vertices closer than this fraction of the diagonal are one point of the surface: game exporters
split every vertex on a UV seam or a material border into coincident copies."""


def weld_by_position(vertices: np.ndarray, tolerance: float) -> np.ndarray:
    """For each vertex the index of its welded point: coincident vertices (within ``tolerance``)
    share one, numbered in order of first appearance.

    Parameters
    ----------
    vertices : (n, 3) float64
    tolerance : float

    Returns
    -------
    index : (n,) int64
    """
    from scipy.spatial import cKDTree

    count = len(vertices)
    pairs = cKDTree(vertices).query_pairs(tolerance, output_type="ndarray")
    if not len(pairs):
        return np.arange(count, dtype=np.int64)
    graph = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(count, count))
    return first_occurrence_ids(sp.csgraph.connected_components(graph, directed=False)[1])


def _check_mesh(face: Face, path) -> np.ndarray:
    """Refuse what cannot be a face's surface; weld the seams and return each triangle's part
    (connected over welded edges), (m,) int64."""
    check_mesh_size(len(face.vertices), len(face.faces), path)
    if len(face.vertices) < 50 or len(face.faces) < 50:
        raise RegistrationError(f"mesh has only {len(face.vertices)} vertices; too small to be a face", path)
    corners = face.vertices[face.faces]
    areas = 0.5 * np.linalg.norm(
        np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1
    )
    if not (areas > 0).any():
        raise RegistrationError("mesh is degenerate (no triangle has an area)", path)
    # Non-manifold edges are counted before welding: welded, two layers that merely touch (a
    # lid on an eyeball, a collar on a neck) would count, and they do not hinder the fit.
    edges = np.sort(
        np.concatenate([face.faces[:, [0, 1]], face.faces[:, [1, 2]], face.faces[:, [2, 0]]]), axis=1
    )
    _, counts = np.unique(edges[:, 0] * len(face.vertices) + edges[:, 1], return_counts=True)
    if (counts > 2).mean() > NON_MANIFOLD_SHARE:
        raise RegistrationError(
            f"mesh is non-manifold: {int((counts > 2).sum())} edges are shared by more than two triangles",
            path,
        )
    welded = weld_by_position(face.vertices, WELD_TOLERANCE * face.diagonal)
    faces = welded[face.faces]
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    edges = edges[edges[:, 0] != edges[:, 1]]
    count = len(face.vertices)
    graph = sp.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(count, count))
    vertex_labels = sp.csgraph.connected_components(graph, directed=False)[1]
    labels = vertex_labels[faces[:, 0]]
    part_area = np.bincount(labels, weights=areas)
    if part_area.max() < MAIN_PART_SHARE * areas.sum():
        raise RegistrationError(
            f"mesh falls apart into {int((part_area > 0).sum())} pieces even with its seams welded, and none holds "
            f"{100 * MAIN_PART_SHARE:.0f} % of its area (the largest {100 * part_area.max() / areas.sum():.1f} %); "
            "it needs one surface for the face (separate eyes, teeth, hair or a hat are fine)",
            path,
        )
    return labels


def _face_triangles(parts: np.ndarray, surface: _Surface, points: np.ndarray) -> np.ndarray:
    """The triangles of the parts (``_check_mesh``) the landmarks lie on, which the fit is pulled
    to: a hat, hair cards or eyeballs apart from the face surface would otherwise catch it."""
    _, _, triangles = surface.closest(points)
    return np.flatnonzero(np.isin(parts, np.unique(parts[triangles])))


class _Surface:
    """The input surface as the fit queries it: points on it (vertices, edge midpoints, centroids)
    with their triangles' normals in a k-d tree, and closest points.

    Parameters
    ----------
    mesh : trimesh.Trimesh
    """

    def __init__(self, mesh: trimesh.Trimesh):
        from scipy.spatial import cKDTree

        self.mesh = mesh
        corners = mesh.vertices[mesh.faces]
        midpoints = 0.5 * (corners + np.roll(corners, -1, axis=1))
        self.samples = np.concatenate([corners.mean(axis=1)[:, None], midpoints, corners], axis=1).reshape(
            -1, 3
        )
        self.normals = np.repeat(mesh.face_normals, 7, axis=0)
        self.tree = cKDTree(self.samples)
        self.size = float(np.linalg.norm(mesh.bounds[1] - mesh.bounds[0]))

    def closest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Closest points on the surface (n, 3), their distances (n,) and triangles (n,) int64."""
        import trimesh

        closest, distance, triangles = trimesh.proximity.closest_point(self.mesh, points)
        return closest, distance, triangles.astype(np.int64)


class NonRigidFit:
    """Non-rigid ICP of the reference face onto one input surface, factored once per stage.

    Each iteration minimises, for the current correspondences, over the vertices x

        k ‖L (x − x₀)‖²  +  Σ_found (nᵢ·(xᵢ − qᵢ))² + ε ‖(I − nᵢnᵢᵀ)(xᵢ − xᵢ')‖²
                         +  Σ_free ε_f ‖xᵢ − xᵢ'‖²  +  Σ_pulled ‖xᵢ − rᵢ‖²  +  w Σ_landmarks ‖xᵢ − pᵢ‖²

    with x₀ the aligned reference, x' the current vertices, q and n the closest compatible input
    point and its normal, r the mean of the uncovered input points that pull a vertex (below) and
    p the landmarks. Its matrix changes with the correspondences, so it is solved by conjugate
    gradients preconditioned with the factor of ``k LᵀL + I + W``, which is fixed per stage: an
    iteration costs a few back-substitutions, not a factorisation.

    Why point-to-plane with a small tangential weight ε, not an isotropic pull to the projected
    point (one back-substitution per iteration, and what this fit did first): the isotropic pull
    holds every vertex where it is along the surface, so the sliding a stretched or shrunk region
    needs (a grown cranium, a long snout) advanced a fraction per iteration. With 24 iterations
    the sculpted demo faces' 95th percentile stayed at 1.8–2.7 % of the diagonal; 180 brought it
    to 1.2–1.5 %, and ε = 0.1 gets there in 24. A larger ε holds humans nearer the neutral's
    layout (0.3: 0.74 % instead of 0.89 % on the benchmark human) but leaves the sculpted faces
    and the ears unfinished (1.6–2.0 %).

    Why uncovered input pulls the ears and the nose: a fit that only pulls each reference vertex
    to its closest input point cannot find a thin flap that starts centimetres away; it lays the
    reference ear on the skin beside the input's. A held-out human whose ears sit 2 cm forward of
    the neutral's came out at 3.8 % of the diagonal at the 95th percentile, all of it on the ears;
    a goblin's snout is the same problem lengthways. So input points near the ears and the nose
    that no reference vertex covers pull their nearest vertex there. Only there: elsewhere the
    same pull drags the face onto horns, hair or glasses (measured on the cartoon with two horns
    on its forehead: pulled everywhere, its 95th percentile rose from 1.32 % to 1.59 %; pulled
    at the ears and nose only, it is 1.29 % with or without the horns).

    Parameters
    ----------
    reference : Reference
    """

    def __init__(self, reference: Reference):
        import trimesh
        from scipy.spatial import cKDTree

        self.reference = reference
        surface = trimesh.Trimesh(reference.vertices, reference.faces, process=False)
        edges = surface.edges_unique
        count = reference.n_vertices
        rows = np.concatenate([edges[:, 0], edges[:, 1], edges[:, 0], edges[:, 1]])
        cols = np.concatenate([edges[:, 1], edges[:, 0], edges[:, 0], edges[:, 1]])
        values = np.concatenate([-np.ones(2 * len(edges)), np.ones(2 * len(edges))])
        self.laplacian = sp.csr_matrix((values, (rows, cols)), shape=(count, count))
        self.smoothness = (self.laplacian.T @ self.laplacian).tocsr()
        self.adjacency = (abs(self.laplacian) - sp.diags(abs(self.laplacian).diagonal())).tocsr()
        self.incidence = vertex_face_incidence(reference.faces, count)
        width = np.ptp(reference.vertices[:, 0])
        inner_marks = cKDTree(reference.vertices[reference.landmarks[17:]])
        self.inner = inner_marks.query(reference.vertices)[0] < INNER_REACH * width
        self.ring_mean = (
            sp.diags(1.0 / np.asarray(self.adjacency.sum(axis=1)).ravel()) @ self.adjacency
        ).tocsr()
        self.edge_length = float(surface.edges_unique_length.mean())
        self.vertex_normals = VertexNormals(reference.faces, count)
        self.cores, self.protruding = _protrusions(reference)
        # The border of the face area has no input beyond it to be pulled by: a whole head's
        # scalp and neck would drag it outwards.
        border = np.zeros(count, bool)
        border[surface.edges[trimesh.grouping.group_rows(surface.edges_sorted, require_count=1)].ravel()] = (
            True
        )
        for _ in range(BORDER_RINGS):
            border |= (self.adjacency @ border.astype(float)) > 0
        self.protruding &= ~border

    def fit(
        self,
        start: np.ndarray,
        surface: _Surface,
        landmark_vertices: np.ndarray,
        landmark_points: np.ndarray,
        scale: float = 1.0,
        progress: Callable[[float, str], None] | None = None,
    ) -> tuple[np.ndarray, bool]:
        """Deform ``start`` (9409, 3), the reference aligned to the input with ``scale``, onto
        ``surface``; returns the vertices and whether the last iteration had settled."""
        samples, normals, tree, size = surface.samples, surface.normals, surface.tree, surface.size
        edge = self.edge_length * scale
        count = len(start)
        reaches = (0.2 * size, 0.08 * size)
        near_points, near_normals = self._near_protrusions(samples, normals, start, edge, reaches[1])
        weights = np.zeros(count)
        weights[landmark_vertices] = LANDMARK_WEIGHT
        landmarks = np.zeros((count, 3))
        landmarks[landmark_vertices] = landmark_points
        system = _PlaneSystem(weights, landmarks)
        current = start.copy()
        step = np.inf
        for stage, stiffness in enumerate(STIFFNESS_SCHEDULE):
            stiff = (stiffness * self.smoothness).tocsr()
            factor = CholeskyFactor((stiff + sp.identity(count) + sp.diags(weights)).tocsc())
            reach = reaches[0] if stage == 0 else reaches[1]
            for _ in range(ITERATIONS_PER_STAGE):
                current_normals = self.vertex_normals(current)
                system.correspond(current, current_normals, tree, samples, normals, reach)
                system.pull_uncovered(
                    current,
                    current_normals,
                    near_points,
                    near_normals,
                    self.protruding,
                    COVER_EDGES * edge,
                    reach,
                )
                updated = start + system.solve(stiff, factor, start, current - start)
                step = float(np.sqrt(((updated - current) ** 2).sum(axis=1).mean()))
                current = updated
                if not np.isfinite(current).all() or step > size:
                    raise RegistrationError("the non-rigid fit diverged (a step larger than the mesh)")
            if progress:
                progress((stage + 1) / len(STIFFNESS_SCHEDULE), f"non-rigid fit, stage {stage + 1}")
        return current, step < 1e-3 * size

    def untangle(self, start: np.ndarray, fitted: np.ndarray) -> tuple[np.ndarray, int, float]:
        """Undo the fit's folds (``folded_triangles``): the vertices of folded triangles take their
        neighbours' mean displacement, round after round, the relaxed region growing a ring every
        ``UNTANGLE_GROWTH`` rounds while any fold is left. A coarse or stylised input (a low-poly
        game head, closed lips, nostrils) folds the reference's fine triangles where closest points
        are not one-to-one; those folds say nothing of whether the input is a face.

        Returns the vertices (9409, 3), how many triangles were folded before, and the share
        still folded after."""
        faces = self.reference.faces
        folded = folded_triangles(fitted, faces, self.incidence, self.ring_mean)
        before = int(folded.sum())
        if not before:
            return fitted, 0, 0.0
        displacement = fitted - start
        region = np.zeros(len(start), bool)
        region[faces[folded].ravel()] = True
        for round in range(UNTANGLE_ROUNDS):
            relaxed = self.ring_mean @ displacement
            displacement[region] = relaxed[region]
            folded = folded_triangles(start + displacement, faces, self.incidence, self.ring_mean)
            if not folded.any():
                break
            region[faces[folded].ravel()] = True
            if round % UNTANGLE_GROWTH == UNTANGLE_GROWTH - 1:
                region |= (self.adjacency @ region.astype(float)) > 0
        return start + displacement, before, float(folded.mean())

    def _near_protrusions(self, samples, normals, start, edge, reach):
        """The input points within reach of the aligned reference's ears and nose, thinned to one
        per half reference edge (a dense input would otherwise cost a nearest-vertex query each)."""
        near = np.zeros(len(samples), bool)
        for core in self.cores:
            centre = start[core].mean(axis=0)
            radius = np.linalg.norm(start[core] - centre, axis=1).max() + reach
            near |= np.linalg.norm(samples - centre, axis=1) < radius
        index = np.flatnonzero(near)
        if not len(index):
            return samples[index], normals[index]
        cells = np.floor(samples[index] / (0.5 * edge)).astype(np.int64)
        cells -= cells.min(axis=0)
        span = cells.max(axis=0) + 1
        _, first = np.unique((cells[:, 0] * span[1] + cells[:, 1]) * span[2] + cells[:, 2], return_index=True)
        index = index[np.sort(first)]
        return samples[index], normals[index]


class _PlaneSystem:
    """The per-iteration data term of ``NonRigidFit`` — a target and a 3×3 weight
    ``isotropic·I + along·nnᵀ`` per vertex — with the landmarks, and the solve with them."""

    def __init__(self, landmark_weights: np.ndarray, landmarks: np.ndarray):
        count = len(landmark_weights)
        self.landmark_weights = landmark_weights[:, None]
        self.landmarks = landmarks
        self.target = np.zeros((count, 3))
        self.isotropic = np.zeros(count)
        self.along = np.zeros(count)
        self.normal = np.zeros((count, 3))

    def correspond(self, current, current_normals, tree, samples, normals, reach):
        """Point-to-plane to the closest input point facing the same way; a vertex with none is
        held loosely where it is (free to follow its neighbours)."""
        distance, nearest = tree.query(current, distance_upper_bound=reach)
        found = np.flatnonzero(np.isfinite(distance))
        index = nearest[found]
        facing = np.einsum("ij,ij->i", normals[index], current_normals[found]) > REJECT_ANGLE_COS
        found, index = found[facing], index[facing]
        self.target[:] = current
        self.isotropic[:] = FREE_WEIGHT
        self.along[:] = 0.0
        self.normal[:] = 0.0
        offset = np.einsum("ij,ij->i", current[found] - samples[index], normals[index])
        self.target[found] -= offset[:, None] * normals[index]
        self.isotropic[found] = TANGENTIAL_WEIGHT
        self.along[found] = 1.0 - TANGENTIAL_WEIGHT
        self.normal[found] = normals[index]

    def pull_uncovered(self, current, current_normals, points, point_normals, pullable, cover, reach):
        """Input points farther than ``cover`` from every reference vertex pull their nearest
        vertex when it is ``pullable`` and faces the same way; it goes to their mean."""
        from scipy.spatial import cKDTree

        if not len(points):
            return
        distance, nearest = cKDTree(current).query(points, distance_upper_bound=reach)
        use = np.isfinite(distance) & (distance > cover)
        use[use] &= pullable[nearest[use]]
        use[use] &= (
            np.einsum("ij,ij->i", point_normals[use], current_normals[nearest[use]]) > REJECT_ANGLE_COS
        )
        vertex = nearest[use]
        if not len(vertex):
            return
        counts = np.bincount(vertex, minlength=len(current))
        pulled = np.flatnonzero(counts)
        sums = np.stack([np.bincount(vertex, points[use, c], len(current)) for c in range(3)], axis=1)
        self.target[pulled] = sums[pulled] / counts[pulled, None]
        self.isotropic[pulled] = 1.0
        self.along[pulled] = 0.0

    def _apply(self, stiff, u):
        along = self.along * np.einsum("ij,ij->i", self.normal, u)
        return (
            stiff @ u + (self.isotropic[:, None] + self.landmark_weights) * u + along[:, None] * self.normal
        )

    def solve(self, stiff, factor, start, guess):
        """The displacement u from ``start`` minimising the energy, from ``guess``, by
        ``CG_STEPS`` preconditioned conjugate-gradient steps."""
        offset = self.target - start
        along = self.along * np.einsum("ij,ij->i", self.normal, offset)
        rhs = self.isotropic[:, None] * offset + along[:, None] * self.normal
        rhs += self.landmark_weights * (self.landmarks - start)
        u = guess.copy()
        residual = rhs - self._apply(stiff, u)
        z = factor.solve(np.ascontiguousarray(residual))
        direction = z.copy()
        rz = float((residual * z).sum())
        for _ in range(CG_STEPS):
            if rz <= 0.0:
                break
            product = self._apply(stiff, direction)
            alpha = rz / float((direction * product).sum())
            u += alpha * direction
            residual -= alpha * product
            z = factor.solve(np.ascontiguousarray(residual))
            rz, previous = float((residual * z).sum()), rz
            direction = z + (rz / previous) * direction
        return u


def _protrusions(reference: Reference) -> tuple[list[np.ndarray], np.ndarray]:
    """The parts of the reference that stick out, which an input may have much larger: each ear
    (its vertices beyond ``EAR_CORE`` of the half-width, and every vertex within ``EAR_RADIUS``
    of the half-width from their centre) and the nose (every vertex within ``NOSE_RADIUS`` of the
    half-width from its nine landmarks).

    Returns the vertices each part is found around, and the mask of all their vertices."""
    from scipy.spatial import cKDTree

    vertices = reference.vertices
    width = np.abs(vertices[:, 0]).max()
    cores, region = [], np.zeros(len(vertices), bool)
    for side in (-1.0, 1.0):
        core = np.flatnonzero(side * vertices[:, 0] > EAR_CORE * width)
        cores.append(core)
        region |= np.linalg.norm(vertices - vertices[core].mean(axis=0), axis=1) < EAR_RADIUS * width
    nose = reference.landmarks[27:36]
    cores.append(nose)
    region |= cKDTree(vertices[nose]).query(vertices)[0] < NOSE_RADIUS * width
    return cores, region


def safe_barycentric(triangles: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Barycentric coordinates (n, 3) of points in triangles (n, 3, 3), clipped to the triangle;
    a degenerate triangle gives its corner nearest to the point."""
    import trimesh

    with np.errstate(divide="ignore", invalid="ignore"):
        bary = trimesh.triangles.points_to_barycentric(triangles, points)
    bad = ~np.isfinite(bary).all(axis=1)
    if bad.any():
        nearest = np.argmin(np.linalg.norm(triangles[bad] - points[bad, None, :], axis=2), axis=1)
        bary[bad] = np.eye(3)[nearest]
    bary = np.clip(bary, 0.0, 1.0)
    return bary / bary.sum(axis=1, keepdims=True)


def register(
    face: Face,
    model,
    *,
    landmarks: dict[int, np.ndarray] | None = None,
    path: str | os.PathLike | None = None,
    progress: Callable[[float, str], None] | None = None,
) -> Registration:
    """Register a face mesh of any topology to the reference.

    Parameters
    ----------
    face : Face
    model : FaceModel or Reference
        What to register to (a model's reference face).
    landmarks : dict of int to (3,) array, optional
        iBUG-68 index to point, in the mesh's coordinates; read from the sidecar
        ``NAME.landmarks.json`` beside ``path`` when not given.
    path : path, optional
        Where the mesh came from (for the sidecar and for messages).
    progress : callable(fraction, message), optional

    Returns
    -------
    Registration

    Raises
    ------
    LandmarkError, RegistrationError
    """
    reference = getattr(model, "reference", model)
    label = path if path is not None else (face.name or None)
    if is_reference_topology(face.vertices, face.faces):
        return _passed_through(face, reference)
    import trimesh  # here, so a reference-topology face (the default start's) goes without it

    parts, indices, own_points = _fast_checks(face, reference, landmarks, path, label)
    vertices = reference.landmarks[indices]
    frame = landmark_frame(reference.vertices[vertices], own_points)
    points = frame.to_canonical(own_points)
    scale, rotation, translation = similarity(reference.vertices[vertices], points)
    start = scale * reference.vertices @ rotation.T + translation
    canonical = face.with_vertices(frame.to_canonical(face.vertices))
    whole = _Surface(trimesh.Trimesh(canonical.vertices, canonical.faces, process=False))
    _check_landmarks_on(whole, points, indices, label)
    kept = _face_triangles(parts, whole, points)
    mesh = trimesh.Trimesh(canonical.vertices, canonical.faces[kept], process=False)
    surface = _Surface(mesh)
    if progress:
        progress(0.05, f"aligned to the landmarks, read as {frame.describe()}")
    stages = (lambda fraction, message: progress(0.05 + 0.8 * fraction, message)) if progress else None
    fit = _fit_for(reference)
    fitted, converged = fit.fit(start, surface, vertices, points, scale, stages)
    if progress:
        progress(0.88, "undoing folds")
    fitted, turned, left = fit.untangle(start, fitted)
    closest, distance, nearest = surface.closest(fitted)
    _check_fit(
        left,
        float((distance[fit.inner] > UNCOVERED_DISTANCE * np.linalg.norm(np.ptp(fitted, axis=0))).mean()),
        label,
    )
    barycentric = safe_barycentric(mesh.triangles[nearest], closest)
    near = distance < 0.02 * surface.size
    fitted = _snap_without_folds(fitted, closest, near, reference.faces)
    if progress:
        progress(0.95, "transferring the colour")
    # A vertex too far to be snapped still takes its colour from its nearest input triangle.
    texture = transfer_texture(canonical, mesh, nearest, barycentric)
    registered = Face(fitted, reference.faces, reference.uv, texture, name=face.name)
    errors = np.linalg.norm(fitted[vertices] - points, axis=1)
    return Registration(
        registered,
        face,
        np.where(near, kept[nearest], -1),
        barycentric,
        distance,
        errors,
        converged,
        frame,
        turned,
    )


def check_registrable(face: Face, reference: Reference, *, landmarks=None, path=None) -> None:
    """The fast checks of ``register`` alone (the mesh, the landmarks, their layout), so a caller
    with two inputs can refuse either before the slow work on the other. A face in the reference
    topology passes.

    Raises
    ------
    LandmarkError, RegistrationError
    """
    if not is_reference_topology(face.vertices, face.faces):
        _fast_checks(face, reference, landmarks, path, path if path is not None else (face.name or None))


def _fast_checks(face: Face, reference: Reference, landmarks, path, label):
    """The mesh, the landmarks (from the sidecar beside ``path`` when not given) and their layout.

    Returns each triangle's part, the landmark indices (L,) and their points (L, 3) in the mesh's
    own frame. The layout is judged by a similarity, so the frame does not matter to it."""
    parts = _check_mesh(face, label)
    if landmarks is None:
        if path is None:
            raise LandmarkError("no landmarks given and no mesh path to find a sidecar beside", label)
        landmarks = sidecar_landmarks(path)
    else:
        landmarks = check_landmarks(landmarks, label)
    _check_landmark_shape(landmarks, label)
    indices = np.array(sorted(landmarks))
    points = np.array([landmarks[i] for i in indices])
    _check_layout(points, indices, reference.vertices[reference.landmarks[indices]], label)
    return parts, indices, points


def _passed_through(face: Face, reference: Reference) -> Registration:
    """A face in the reference topology: only its units and axes are fixed (``frames.units_frame``)."""
    frame = units_frame(reference.vertices, face.vertices)
    canonical = face if frame.is_identity else face.with_vertices(frame.to_canonical(face.vertices))
    corner = np.zeros(reference.n_vertices, np.int64)
    slot = np.zeros(reference.n_vertices, np.int64)
    corner[reference.faces.ravel()] = np.repeat(np.arange(reference.n_faces), 3)
    slot[reference.faces.ravel()] = np.tile(np.arange(3), reference.n_faces)
    barycentric = np.zeros((reference.n_vertices, 3))
    barycentric[np.arange(reference.n_vertices), slot] = 1.0
    return Registration(
        canonical, face, corner, barycentric, np.zeros(reference.n_vertices), np.zeros(0), True, frame
    )


def canonical_face(face: Face, reference: Reference) -> Face:
    """A reference-topology face in the canonical frame (itself when its units and axes are the reference's)."""
    return _passed_through(face, reference).face


# fmt: off
MIRRORED_LANDMARKS = np.array([
    16, 15, 14, 13, 12, 11, 10, 9, 8, 7, 6, 5, 4, 3, 2, 1, 0, 26, 25, 24, 23, 22, 21, 20, 19, 18, 17,
    27, 28, 29, 30, 35, 34, 33, 32, 31, 45, 44, 43, 42, 47, 46, 39, 38, 37, 36, 41, 40,
    54, 53, 52, 51, 50, 49, 48, 59, 58, 57, 56, 55, 64, 63, 62, 61, 60, 67, 66, 65])
# fmt: on
"""iBUG-68 index of each landmark's mirror image (left and right swapped)."""


def _layout_residual(reference_points: np.ndarray, points: np.ndarray) -> tuple[float, np.ndarray]:
    """RMS distance of ``points`` from the best similarity of ``reference_points``, over their
    spread, and how far each point is from it (L,)."""
    scale, rotation, shift = similarity(reference_points, points)
    misses = np.linalg.norm(scale * reference_points @ rotation.T + shift - points, axis=1)
    spread = np.sqrt(((points - points.mean(axis=0)) ** 2).sum(axis=1).mean())
    return float(np.sqrt((misses**2).mean()) / spread), misses


def _check_layout(points, indices, reference_points, path) -> None:
    """Refuse landmarks that no face has, creatures included.

    After the best similarity, human landmarks are 4–17 % of their spread (RMS) from the
    reference's and real creatures' (a goblin, a lizard) up to about 55 %, which is why a single
    residual cannot tell them from mirrored ones (67–69 %). Mirrored landmarks are told by their
    mirror image instead: the reference reflected through its plane of symmetry fits them better
    than the reference does, while it fits a face's, human or not, worse. Shuffled ones are 98 %
    from any face and landmarks on the back of a head 76–79 %."""
    residual, misses = _layout_residual(reference_points, points)
    reflected = reference_points * np.array([-1.0, 1.0, 1.0])
    mirrored, _ = _layout_residual(reflected, points)
    if mirrored < residual and len(np.intersect1d(indices, MIRRORED_LANDMARKS[indices])) > len(indices) // 2:
        raise LandmarkError(
            f"landmarks are mirrored: their left and right are swapped (the mirror image of a face fits them "
            f"{100 * mirrored:.0f} % of their spread away, a face {100 * residual:.0f} %); index 36 is the outer corner "
            "of the eye on the image's left as the face looks at you (the subject's right), 45 the other",
            path,
        )
    if residual > LAYOUT_RESIDUAL:
        worst = indices[np.argsort(misses)[::-1][:3]]
        raise LandmarkError(
            f"landmarks do not have a face's layout: after the best scale, rotation and shift they are "
            f"{100 * residual:.0f} % of their spread from a face's, more than {100 * LAYOUT_RESIDUAL:.0f} % "
            f"(worst: {', '.join(map(str, worst))}); are they in the wrong order or on the wrong features?",
            path,
        )


UNCOVERED_DISTANCE = 0.02
UNCOVERED_SHARE = 0.2
INNER_REACH = 0.08
"""The inner face: reference vertices within this fraction of its width of landmarks 17–67."""
UNTANGLE_ROUNDS = 120
UNTANGLE_GROWTH = 10
FOLD_RINGS = 1


def folded_triangles(
    vertices: np.ndarray, faces: np.ndarray, incidence: sp.csr_matrix, ring_mean: sp.csr_matrix
) -> np.ndarray:
    """Triangles folded over against the surface around them, (m,) bool.

    ``incidence`` is the (n, m) vertex–triangle incidence (``gradients.vertex_face_incidence``),
    ``ring_mean`` the (n, n) mean over each vertex's neighbours.

    A triangle is folded when its normal points away from the summed normals of the triangles
    around its corners, averaged ``FOLD_RINGS`` ring further. Unlike a comparison with the
    reference's own orientation this lets a creature's features turn as far as they like (eyes
    on the side of the head face sideways) and finds only where the surface crosses itself. A
    wider average is wrong too: with three rings the two sides of a thin flap (an ear, a
    goblin's snout) average out, and relaxing those false folds cost the goblin 0.4 points of
    its 95th-percentile error.
    """
    normals = face_normals(vertices, faces)
    around = incidence @ normals
    for _ in range(FOLD_RINGS):
        around = ring_mean @ around
    return np.einsum("ij,ij->i", normals, around[faces].sum(axis=1)) <= 0


def _check_fit(left: float, uncovered: float, path) -> None:
    """Refuse a fit that did not find a face's surface around the landmarks.

    Two signs: folds that relaxing could not undo (on a face, however coarse or stylised, none
    stay), and the inner face — the reference within ``INNER_REACH`` of the brow, eye, nose and
    mouth landmarks — left far from the input (``UNCOVERED_DISTANCE`` of the face's diagonal).
    Measured: 0–0.1 % of the inner face is that far on the demo faces and held-out humans, at most
    4.7 % on the real test heads (``tests/heads``: low-poly game creatures, Suzanne, scanned
    humans), 6 % on a sphere and 17 % on a box with the landmarks laid on them (ball and box heads
    are heads), 25 % on a torus whose hole is where the nose should be."""
    if left > FOLDED_SHARE:
        raise RegistrationError(
            f"the fit did not settle on a face: {100 * left:.1f} % of the reference's triangles stay folded over "
            f"(is the mesh a face, with the landmarks on its features?)",
            path,
        )
    if uncovered > UNCOVERED_SHARE:
        raise RegistrationError(
            f"the fit did not settle on a face: {100 * uncovered:.0f} % of the face around the landmarks stays more "
            f"than {100 * UNCOVERED_DISTANCE:.0f} % of its size from the mesh, more than {100 * UNCOVERED_SHARE:.0f} % "
            "(is the mesh a face, with the landmarks on its features?)",
            path,
        )


def _snap_without_folds(
    fitted: np.ndarray, closest: np.ndarray, near: np.ndarray, faces: np.ndarray
) -> np.ndarray:
    """Move vertices onto their closest surface points, except where that would fold a triangle
    over (closest points are not one-to-one in narrow concave places such as nostrils)."""
    before = face_normals(fitted, faces)
    snapped = near.copy()
    for _ in range(5):
        candidate = np.where(snapped[:, None], closest, fitted)
        folded = np.einsum("ij,ij->i", face_normals(candidate, faces), before) <= 0
        if not folded.any():
            return candidate
        snapped[faces[folded].ravel()] = False
    return np.where(snapped[:, None], closest, fitted)


def transfer_texture(
    face: Face, mesh: trimesh.Trimesh, triangles: np.ndarray, barycentric: np.ndarray
) -> np.ndarray | None:
    """The input's colour in the reference UV layout (1024², padded), through the correspondence.

    Each reference vertex knows its point on the input (triangle, barycentric). Vertex colours
    are interpolated across reference triangles directly; an image texture is sampled at the
    input UV interpolated across each reference triangle, except where the three corners' input
    UVs lie on different sides of a seam of the input's layout, where each texel takes the UV of
    its nearest corner instead of a point between the charts.
    """
    from .uvlayout import full_map, pad_outside

    layout = full_map()
    corners = mesh.faces[triangles]
    if face.texture is not None and face.uv is not None:
        uv = np.einsum("nk,nkc->nc", barycentric, face.uv[corners])
        tri_uv = uv[layout.faces]
        spread = np.linalg.norm(tri_uv - tri_uv.mean(axis=1, keepdims=True), axis=2).max(axis=1)
        seam = spread > max(8.0 * np.median(spread), 1e-6)
        weights = layout.bary.copy()
        on_seam = seam[layout.triangles]
        nearest = np.argmax(weights[on_seam], axis=1)
        weights[on_seam] = np.eye(3)[nearest]
        texel_uv = np.einsum("mk,mkc->mc", weights, tri_uv[layout.triangles])
        height, width = face.texture.shape[:2]
        rows = np.clip((1.0 - texel_uv[:, 1] % 1.0) * height - 0.5, 0, height - 1)
        cols = np.clip((texel_uv[:, 0] % 1.0) * width - 0.5, 0, width - 1)
        r0, c0 = np.floor(rows).astype(int), np.floor(cols).astype(int)
        r1, c1 = np.minimum(r0 + 1, height - 1), np.minimum(c0 + 1, width - 1)
        fr, fc = (rows - r0)[:, None], (cols - c0)[:, None]
        image = face.texture[..., :3].astype(np.float32)
        colours = (1 - fr) * ((1 - fc) * image[r0, c0] + fc * image[r0, c1]) + fr * (
            (1 - fc) * image[r1, c0] + fc * image[r1, c1]
        )
    elif face.vertex_colors is not None:
        per_vertex = np.einsum(
            "nk,nkc->nc", barycentric, face.vertex_colors[corners][..., :3].astype(np.float32)
        )
        colours = layout.interpolate(per_vertex)
    else:
        return None
    colours = np.clip(np.round(colours), 0, 255).astype(np.uint8)
    return pad_outside(layout.to_image(colours), layout.mask)


_FITS: dict[str, NonRigidFit] = {}


def _fit_for(reference: Reference) -> NonRigidFit:
    if reference.digest not in _FITS:
        _FITS[reference.digest] = NonRigidFit(reference)
    return _FITS[reference.digest]
