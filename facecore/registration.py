"""Registration of any face mesh to the reference (paper Section 4, data preparation).

1. Landmarks: iBUG/Multi-PIE 68 points (any ≥ 8), from ``NAME.landmarks.json`` beside the mesh.
2. Similarity alignment (scale, rotation, translation) of the reference to them (Umeyama).
3. Non-rigid ICP of the reference face onto the input surface: the reference's displacement is
   kept smooth by a Laplacian term whose stiffness decreases stage by stage, landmarks pull their
   vertices, and every other vertex is pulled to the closest compatible point of the input
   (point-to-plane, rejected when too far or facing away, so hair, ears, neck and holes that the
   reference does not cover do not drag it).

Why not ``trimesh.registration.nricp_amberg``: it rebuilds and re-solves its whole system every
iteration. Here the system of a stage — stiffness, unit data weights, landmark weights — is fixed,
so it is factored once per stage and an iteration only rebuilds the right-hand side from the new
closest points; a rejected vertex is pulled to where it already is instead of being dropped.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import scipy.sparse as sp
import trimesh
from scipy.spatial import cKDTree

from .errors import InputError
from .meshio import Face, atomic_file
from .reference import Reference, is_reference_topology
from .solve import CholeskyFactor

MIN_LANDMARKS = 8
STIFFNESS_SCHEDULE = (50.0, 20.0, 8.0, 3.0, 1.0, 0.4)
ITERATIONS_PER_STAGE = 4
LANDMARK_WEIGHT = 10.0
REJECT_ANGLE_COS = 0.3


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


def _check_landmarks(landmarks: dict[int, np.ndarray], mesh: trimesh.Trimesh, path) -> None:
    if len(landmarks) < MIN_LANDMARKS:
        raise LandmarkError(f"{len(landmarks)} landmarks given; registration needs at least {MIN_LANDMARKS}", path)
    points = np.array(list(landmarks.values()))
    centred = points - points.mean(axis=0)
    singular = np.linalg.svd(centred, compute_uv=False)
    if singular[0] <= 0 or singular[1] < 0.05 * singular[0]:
        raise LandmarkError("landmarks are (nearly) collinear; they cannot fix an orientation", path)
    size = float(np.linalg.norm(mesh.bounds[1] - mesh.bounds[0]))
    _, distance, _ = trimesh.proximity.closest_point(mesh, points)
    far = np.flatnonzero(distance > 0.05 * size)
    if len(far):
        names = ", ".join(str(list(landmarks)[i]) for i in far[:5])
        raise LandmarkError(f"landmarks {names} are off the surface (more than 5 % of its size away)", path)


NON_MANIFOLD_SHARE = 0.01
MAIN_PART_SHARE = 0.5


def _check_mesh(face: Face, path) -> trimesh.Trimesh:
    mesh = trimesh.Trimesh(face.vertices, face.faces, process=False)
    if len(face.vertices) < 50 or len(face.faces) < 50:
        raise RegistrationError(f"mesh has only {len(face.vertices)} vertices; too small to be a face", path)
    areas = mesh.area_faces
    if not (areas > 0).any() or mesh.area <= 0:
        raise RegistrationError("mesh is degenerate (no triangle has an area)", path)
    edges = np.sort(mesh.edges, axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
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


def _surface_samples(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points on the input (vertices, edge midpoints, centroids) with their normals and triangles."""
    faces = mesh.faces
    corners = mesh.vertices[faces]
    points = [corners.mean(axis=1)]
    triangles = [np.arange(len(faces))]
    for i, j in ((0, 1), (1, 2), (2, 0)):
        points.append(0.5 * (corners[:, i] + corners[:, j]))
        triangles.append(np.arange(len(faces)))
    for k in range(3):
        points.append(corners[:, k])
        triangles.append(np.arange(len(faces)))
    triangles = np.concatenate(triangles)
    return np.concatenate(points), mesh.face_normals[triangles], triangles


class NonRigidFit:
    """Non-rigid ICP of the reference face onto one input surface, factored once per stage.

    Parameters
    ----------
    reference : Reference
    """

    def __init__(self, reference: Reference):
        self.reference = reference
        edges = trimesh.Trimesh(reference.vertices, reference.faces, process=False).edges_unique
        count = reference.n_vertices
        rows = np.concatenate([edges[:, 0], edges[:, 1], edges[:, 0], edges[:, 1]])
        cols = np.concatenate([edges[:, 1], edges[:, 0], edges[:, 0], edges[:, 1]])
        values = np.concatenate([-np.ones(2 * len(edges)), np.ones(2 * len(edges))])
        self.laplacian = sp.csr_matrix((values, (rows, cols)), shape=(count, count))
        self.smoothness = (self.laplacian.T @ self.laplacian).tocsr()

    def fit(
        self,
        start: np.ndarray,
        mesh: trimesh.Trimesh,
        landmark_vertices: np.ndarray,
        landmark_points: np.ndarray,
        progress: Callable[[float, str], None] | None = None,
    ) -> tuple[np.ndarray, bool]:
        """Deform ``start`` (9409, 3) onto ``mesh``; returns the vertices and whether it converged."""
        samples, normals, _ = _surface_samples(mesh)
        tree = cKDTree(samples)
        size = float(np.linalg.norm(mesh.bounds[1] - mesh.bounds[0]))
        count = len(start)
        selector = sp.csr_matrix(
            (np.full(len(landmark_vertices), LANDMARK_WEIGHT), (landmark_vertices, landmark_vertices)),
            shape=(count, count),
        )
        current = start.copy()
        normals_now = trimesh.Trimesh(current, self.reference.faces, process=False).vertex_normals
        step = np.inf
        for stage, stiffness in enumerate(STIFFNESS_SCHEDULE):
            factor = CholeskyFactor((stiffness * self.smoothness + sp.identity(count) + selector).tocsc())
            reach = size * (0.2 if stage == 0 else 0.08)
            for _ in range(ITERATIONS_PER_STAGE):
                target = self._targets(current, normals_now, tree, samples, normals, reach)
                rhs = target - start
                rhs[landmark_vertices] += LANDMARK_WEIGHT * (landmark_points - start[landmark_vertices])
                updated = start + factor.solve(np.ascontiguousarray(rhs))
                step = float(np.sqrt(((updated - current) ** 2).sum(axis=1).mean()))
                current = updated
                if not np.isfinite(current).all() or step > size:
                    raise RegistrationError("the non-rigid fit diverged")
                normals_now = trimesh.Trimesh(current, self.reference.faces, process=False).vertex_normals
            if progress:
                progress((stage + 1) / len(STIFFNESS_SCHEDULE), f"non-rigid fit, stage {stage + 1}")
        return current, step < 1e-3 * size

    @staticmethod
    def _targets(current, current_normals, tree, samples, normals, reach):
        """Point-to-plane targets on the input; a vertex with no compatible point stays put."""
        distance, nearest = tree.query(current, distance_upper_bound=reach)
        target = current.copy()
        found = np.flatnonzero(np.isfinite(distance))
        index = nearest[found]
        facing = np.einsum("ij,ij->i", normals[index], current_normals[found]) > REJECT_ANGLE_COS
        found, index = found[facing], index[facing]
        offset = np.einsum("ij,ij->i", current[found] - samples[index], normals[index])
        target[found] = current[found] - offset[:, None] * normals[index]
        return target


def _barycentric(mesh: trimesh.Trimesh, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    closest, distance, triangles = trimesh.proximity.closest_point(mesh, points)
    return closest, distance, triangles.astype(np.int64), safe_barycentric(mesh.triangles[triangles], closest)


def safe_barycentric(triangles: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Barycentric coordinates (n, 3) of points in triangles (n, 3, 3), clipped to the triangle;
    a degenerate triangle gives its corner nearest to the point."""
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
    _check_landmarks(landmarks, mesh, label)
    indices = np.array(sorted(landmarks))
    points = np.array([landmarks[i] for i in indices])
    vertices = reference.landmarks[indices]
    scale, rotation, translation = similarity(reference.vertices[vertices], points)
    start = scale * reference.vertices @ rotation.T + translation
    if progress:
        progress(0.05, "aligned to the landmarks")
    fitted, converged = _fit_for(reference).fit(start, mesh, vertices, points, progress)
    closest, distance, triangles, barycentric = _barycentric(mesh, fitted)
    size = float(np.linalg.norm(mesh.bounds[1] - mesh.bounds[0]))
    near = distance < 0.02 * size
    fitted = _snap_without_folds(fitted, closest, near, reference.faces)
    triangles = np.where(near, triangles, -1)
    if progress:
        progress(0.95, "transferring the colour")
    texture = transfer_texture(face, mesh, _barycentric_triangles(triangles, mesh, fitted), barycentric)
    registered = Face(fitted, reference.faces, reference.uv, texture, name=face.name)
    errors = np.linalg.norm(fitted[vertices] - points, axis=1)
    return Registration(registered, face, triangles, barycentric, np.where(near, 0.0, distance), errors, converged)


def _snap_without_folds(fitted: np.ndarray, closest: np.ndarray, near: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Move vertices onto their closest surface points, except where that would fold a triangle
    over (closest points are not one-to-one in narrow concave places such as nostrils)."""
    def normals(vertices):
        return np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]])

    before = normals(fitted)
    snapped = near.copy()
    for _ in range(5):
        candidate = np.where(snapped[:, None], closest, fitted)
        folded = np.einsum("ij,ij->i", normals(candidate), before) <= 0
        if not folded.any():
            return candidate
        snapped[faces[folded].ravel()] = False
    return np.where(snapped[:, None], closest, fitted)


def _barycentric_triangles(triangles: np.ndarray, mesh: trimesh.Trimesh, fitted: np.ndarray) -> np.ndarray:
    """Every vertex's input triangle, including the far ones (their nearest, for colour only)."""
    if (triangles >= 0).all():
        return triangles
    _, _, nearest = trimesh.proximity.closest_point(mesh, fitted[triangles < 0])
    out = triangles.copy()
    out[triangles < 0] = nearest
    return out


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
