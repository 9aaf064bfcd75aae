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

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Callable

import numpy as np
import scipy.sparse as sp

from .errors import InputError
from .gradients import VertexNormals, face_normals
from .meshio import Face, atomic_file
from .reference import Reference, is_reference_topology
from .solve import CholeskyFactor

if TYPE_CHECKING:
    import trimesh

MIN_LANDMARKS = 8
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
        Distance from each registered vertex to the input surface.
    landmark_errors : (L,) float64
        Distance of each given landmark's reference vertex from the landmark.
    converged : bool
    """

    face: Face
    source: Face
    triangles: np.ndarray
    barycentric: np.ndarray
    distances: np.ndarray
    landmark_errors: np.ndarray
    converged: bool

    @property
    def median_distance(self) -> float:
        return float(np.median(self.distances))


def sidecar_path(mesh_path: str | os.PathLike) -> Path:
    """``NAME.landmarks.json`` beside ``NAME.ext``."""
    path = Path(mesh_path)
    return path.with_name(f"{path.stem}.landmarks.json")


def read_landmarks(path: str | os.PathLike) -> dict[int, np.ndarray]:
    """Read a landmark sidecar: ``{"ibug68": {"<0-67>": [x, y, z], ...}}``.

    Raises
    ------
    LandmarkError
        Missing, not JSON, of the wrong shape, with indices outside 0–67 or non-finite points.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise LandmarkError("landmark file not found", path) from None
    except (OSError, ValueError) as error:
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
    landmarks = {}
    for key, value in points.items():
        try:
            index = int(key)
            point = np.asarray(value, np.float64)
        except (TypeError, ValueError):
            raise LandmarkError(f"landmark {key!r} is not an index with [x, y, z]", path) from None
        if not 0 <= index < 68 or point.shape != (3,):
            raise LandmarkError(f"landmark {key!r} must be an index 0-67 with [x, y, z]", path)
        if not np.isfinite(point).all():
            raise LandmarkError(f"landmark {index} has a non-finite coordinate", path)
        landmarks[index] = point
    return landmarks


def sidecar_landmarks(mesh_path: str | os.PathLike) -> dict[int, np.ndarray]:
    """The landmarks of the sidecar beside a mesh, with an error naming the mesh when there is none."""
    sidecar = sidecar_path(mesh_path)
    if not sidecar.exists():
        raise LandmarkError(
            f"not in the reference topology and no landmark file {sidecar.name} beside it; "
            f"registration needs at least {MIN_LANDMARKS} landmarks",
            mesh_path,
        )
    return read_landmarks(sidecar)


def write_landmarks(landmarks: dict[int, np.ndarray], path: str | os.PathLike) -> Path:
    """Write a landmark sidecar atomically."""
    path = Path(path)
    text = json.dumps({"ibug68": {str(k): [float(c) for c in v] for k, v in sorted(landmarks.items())}}, indent=1)
    with atomic_file(path) as stream:
        stream.write(text.encode())
    return path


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


def _check_landmarks(landmarks: dict[int, np.ndarray], surface: "_Surface", path) -> None:
    if len(landmarks) < MIN_LANDMARKS:
        raise LandmarkError(f"{len(landmarks)} landmarks given; registration needs at least {MIN_LANDMARKS}", path)
    points = np.array(list(landmarks.values()))
    centred = points - points.mean(axis=0)
    singular = np.linalg.svd(centred, compute_uv=False)
    if singular[0] <= 0 or singular[1] < 0.05 * singular[0]:
        raise LandmarkError("landmarks are (nearly) collinear; they cannot fix an orientation", path)
    _, distance, _ = surface.closest(points)
    far = np.flatnonzero(distance > 0.05 * surface.size)
    if len(far):
        names = ", ".join(str(list(landmarks)[i]) for i in far[:5])
        raise LandmarkError(f"landmarks {names} are off the surface (more than 5 % of its size away)", path)


LAYOUT_RESIDUAL = 0.5
NON_MANIFOLD_SHARE = 0.01
MAIN_PART_SHARE = 0.5
FOLDED_SHARE = 0.02


def _check_mesh(face: Face, path) -> trimesh.Trimesh:
    import trimesh

    mesh = trimesh.Trimesh(face.vertices, face.faces, process=False)
    if len(face.vertices) < 50 or len(face.faces) < 50:
        raise RegistrationError(f"mesh has only {len(face.vertices)} vertices; too small to be a face", path)
    areas = mesh.area_faces
    if not (areas > 0).any() or mesh.area <= 0:
        raise RegistrationError("mesh is degenerate (no triangle has an area)", path)
    edges = np.sort(mesh.edges, axis=1)
    _, counts = np.unique(edges[:, 0] * len(face.vertices) + edges[:, 1], return_counts=True)
    if (counts > 2).mean() > NON_MANIFOLD_SHARE:
        raise RegistrationError(
            f"mesh is non-manifold: {int((counts > 2).sum())} edges are shared by more than two triangles", path
        )
    labels = trimesh.graph.connected_component_labels(mesh.face_adjacency, node_count=len(mesh.faces))
    part_area = np.bincount(labels, weights=areas)
    if part_area.max() < MAIN_PART_SHARE * mesh.area:
        raise RegistrationError(
            f"mesh falls apart into {len(part_area)} pieces and none holds half its area; it needs one surface "
            "for the face (separate eyes, teeth or hair are fine)",
            path,
        )
    return mesh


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
        self.samples = np.concatenate([corners.mean(axis=1)[:, None], midpoints, corners], axis=1).reshape(-1, 3)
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

        self.reference = reference
        surface = trimesh.Trimesh(reference.vertices, reference.faces, process=False)
        edges = surface.edges_unique
        count = reference.n_vertices
        rows = np.concatenate([edges[:, 0], edges[:, 1], edges[:, 0], edges[:, 1]])
        cols = np.concatenate([edges[:, 1], edges[:, 0], edges[:, 0], edges[:, 1]])
        values = np.concatenate([-np.ones(2 * len(edges)), np.ones(2 * len(edges))])
        self.laplacian = sp.csr_matrix((values, (rows, cols)), shape=(count, count))
        self.smoothness = (self.laplacian.T @ self.laplacian).tocsr()
        self.edge_length = float(surface.edges_unique_length.mean())
        self.vertex_normals = VertexNormals(reference.faces, count)
        self.cores, self.protruding = _protrusions(reference)
        # The border of the face area has no input beyond it to be pulled by: a whole head's
        # scalp and neck would drag it outwards.
        border = np.zeros(count, bool)
        border[surface.edges[trimesh.grouping.group_rows(surface.edges_sorted, require_count=1)].ravel()] = True
        adjacency = abs(self.laplacian) - sp.diags(abs(self.laplacian).diagonal())
        for _ in range(BORDER_RINGS):
            border |= (adjacency @ border.astype(float)) > 0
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
                    current, current_normals, near_points, near_normals, self.protruding, COVER_EDGES * edge, reach
                )
                updated = start + system.solve(stiff, factor, start, current - start)
                step = float(np.sqrt(((updated - current) ** 2).sum(axis=1).mean()))
                current = updated
                if not np.isfinite(current).all() or step > size:
                    raise RegistrationError("the non-rigid fit diverged (a step larger than the mesh)")
            if progress:
                progress((stage + 1) / len(STIFFNESS_SCHEDULE), f"non-rigid fit, stage {stage + 1}")
        return current, step < 1e-3 * size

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
        use[use] &= np.einsum("ij,ij->i", point_normals[use], current_normals[nearest[use]]) > REJECT_ANGLE_COS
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
        return stiff @ u + (self.isotropic[:, None] + self.landmark_weights) * u + along[:, None] * self.normal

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
        corner = np.zeros(reference.n_vertices, np.int64)
        slot = np.zeros(reference.n_vertices, np.int64)
        corner[reference.faces.ravel()] = np.repeat(np.arange(reference.n_faces), 3)
        slot[reference.faces.ravel()] = np.tile(np.arange(3), reference.n_faces)
        barycentric = np.zeros((reference.n_vertices, 3))
        barycentric[np.arange(reference.n_vertices), slot] = 1.0
        return Registration(face, face, corner, barycentric, np.zeros(reference.n_vertices), np.zeros(0), True)

    mesh = _check_mesh(face, label)
    if landmarks is None:
        if path is None:
            raise LandmarkError("no landmarks given and no mesh path to find a sidecar beside", label)
        landmarks = sidecar_landmarks(path)
    surface = _Surface(mesh)
    _check_landmarks(landmarks, surface, label)
    indices = np.array(sorted(landmarks))
    points = np.array([landmarks[i] for i in indices])
    vertices = reference.landmarks[indices]
    scale, rotation, translation = similarity(reference.vertices[vertices], points)
    start = scale * reference.vertices @ rotation.T + translation
    _check_layout(start[vertices], points, indices, label)
    if progress:
        progress(0.05, "aligned to the landmarks")
    stages = (lambda fraction, message: progress(0.05 + 0.85 * fraction, message)) if progress else None
    fitted, converged = _fit_for(reference).fit(start, surface, vertices, points, scale, stages)
    _check_fit(start, fitted, reference.faces, label)
    closest, distance, nearest = surface.closest(fitted)
    barycentric = safe_barycentric(mesh.triangles[nearest], closest)
    near = distance < 0.02 * surface.size
    fitted = _snap_without_folds(fitted, closest, near, reference.faces)
    if progress:
        progress(0.95, "transferring the colour")
    # A vertex too far to be snapped still takes its colour from its nearest input triangle.
    texture = transfer_texture(face, mesh, nearest, barycentric)
    registered = Face(fitted, reference.faces, reference.uv, texture, name=face.name)
    errors = np.linalg.norm(fitted[vertices] - points, axis=1)
    return Registration(registered, face, np.where(near, nearest, -1), barycentric, np.where(near, 0.0, distance),
                        errors, converged)


def _check_layout(aligned: np.ndarray, points: np.ndarray, indices: np.ndarray, path) -> None:
    """Refuse landmarks that no scaled and turned face has: after the best similarity the demo
    faces' and held-out humans' landmarks are 4–17 % of their spread (RMS) from the reference's,
    mirrored ones 67–69 %, shuffled ones 98 %, ones placed on the back of the head 76–79 %."""
    residual = np.sqrt(((aligned - points) ** 2).sum(axis=1).mean())
    spread = np.sqrt(((points - points.mean(axis=0)) ** 2).sum(axis=1).mean())
    if residual > LAYOUT_RESIDUAL * spread:
        worst = indices[np.argsort(np.linalg.norm(aligned - points, axis=1))[::-1][:3]]
        raise LandmarkError(
            f"landmarks do not have a face's layout: after the best scale, rotation and shift they are "
            f"{100 * residual / spread:.0f} % of their spread from a face's (worst: {', '.join(map(str, worst))}); "
            "are they mirrored, in the wrong order or on the wrong features?",
            path,
        )


def _check_fit(start: np.ndarray, fitted: np.ndarray, faces: np.ndarray, path) -> None:
    """Refuse a fit that folded the face over: on a face it turns a handful of triangles in narrow
    concave places (at most 0.4 % on the demo faces and held-out humans); wrapped round something
    else (a sphere, a box, a torus with the landmarks on it), or pulled by landmarks on the wrong
    features, it turns 5–50 %."""
    turned = float((np.einsum("ij,ij->i", face_normals(start, faces), face_normals(fitted, faces)) <= 0).mean())
    if turned > FOLDED_SHARE:
        raise RegistrationError(
            f"the fit did not settle on a face: it turned {100 * turned:.0f} % of the reference's triangles over "
            "(is the mesh a face, with the landmarks on its features?)",
            path,
        )


def _snap_without_folds(fitted: np.ndarray, closest: np.ndarray, near: np.ndarray, faces: np.ndarray) -> np.ndarray:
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


def transfer_texture(face: Face, mesh: trimesh.Trimesh, triangles: np.ndarray, barycentric: np.ndarray) -> np.ndarray | None:
    """The input's colour in the reference UV layout (1024², padded), through the correspondence.

    Each reference vertex knows its point on the input (triangle, barycentric). Vertex colours
    are interpolated across reference triangles directly; an image texture is sampled at the
    input UV interpolated across each reference triangle, except where the three corners' input
    UVs lie on different sides of a seam of the input's layout, where each texel takes the UV of
    its nearest corner instead of a point between the charts.
    """
    from .texture import full_map, pad_outside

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
        colours = (
            (1 - fr) * ((1 - fc) * image[r0, c0] + fc * image[r0, c1]) + fr * ((1 - fc) * image[r1, c0] + fc * image[r1, c1])
        )
    elif face.vertex_colors is not None:
        per_vertex = np.einsum("nk,nkc->nc", barycentric, face.vertex_colors[corners][..., :3].astype(np.float32))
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
