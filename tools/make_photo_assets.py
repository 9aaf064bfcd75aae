"""Write ``assets/photo_fit.npz``, what ``facecore.photo`` needs besides the MediaPipe models
(development tool, run once; takes about a minute).

- ``triangles`` (468,) int64, ``barycentric`` (468, 3) float64: where each MediaPipe face-mesh
  landmark sits on the reference face. Made from MediaPipe's canonical face mesh (the 468-vertex
  mesh the landmarker's points are the vertices of, ``tests/heads/mediapipe_canonical``, with its
  iBUG-68 sidecar): the mesh is registered to the reference (``facecore.register``), and each of
  its vertices is given the closest point of the registered reference surface, as a triangle
  and barycentric coordinates. Then the points are calibrated to where the landmarker actually
  puts them: 24 of the dataset's humans (``DATASET_SEED``, none of the held-out ones the benchmark
  uses) are rendered with their skins, frontal and at ±20° yaw (``embody.render.render_portrait``);
  each landmark found is cast back through the known camera onto the true face, and the offset
  of that hit from the landmark's point (in the face's frame, hits farther than 2 cm dropped) is
  averaged over the 72 renders; each point moves by its mean offset and back onto the reference
  surface. The landmarker's points were 0.48 cm from the canonical mesh's on average.
- ``distance`` (468,) float64: how far each canonical vertex was from the registered reference (cm).
- ``offset`` (468, 3) float64: the calibration's mean offset of each landmark (cm).
- ``mirror`` (9409,) int64: each reference vertex's mirror partner (the nearest vertex to its
  reflection in x = 0), for filling the side of a face the photo does not show.
- ``skin`` (256, 256, 3) uint8: the average of 64 generated skins (``facecore.skin``, the
  dataset's first 64 humans and texture seeds) in the reference UV layout, padded outside it:
  the colour of what neither the photo nor its mirror shows.

Run: ``python tools/make_photo_assets.py``.
"""

from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from facecore.dataset import DATASET_SEED, sample_humans
from facecore.photo import FIT_ASSET
from facecore.prepare import prepare_file
from facecore.reference import load_reference
from facecore.skin import skin_colours, skin_texture, texture_seed
from facecore.uvlayout import TexelMap, pad_outside

ROOT = Path(__file__).resolve().parents[1]
CANONICAL = ROOT / "tests/heads/mediapipe_canonical/mediapipe_canonical.obj"
SKIN_SIZE = 256
SKINS = 64
CALIBRATION_HUMANS = 24
SIZE = 512
CORRECTION_HUMANS = 200
"""Further dataset humans (after the calibration's), rendered at each of ``YAWS``, to learn the
correction of the fitted weights from."""
CORRECTION_RIDGE = 3.0
YAWS = (0.0, 20.0, -20.0)


def correspondence(reference):
    registration = prepare_file(CANONICAL, reference).registration
    canonical = registration.frame.to_canonical(registration.source.vertices)
    surface = trimesh.Trimesh(registration.face.vertices, reference.faces, process=False)
    closest, distance, triangles = trimesh.proximity.closest_point(surface, canonical)
    corners = registration.face.vertices[reference.faces[triangles]]
    barycentric = trimesh.triangles.points_to_barycentric(corners, closest)
    return triangles.astype(np.int64), barycentric, distance


def calibrated(reference, triangles, barycentric):
    """The correspondence moved by the landmarker's mean offsets on renders (see the module's notes)."""
    from embody.render import PORTRAIT_VIEW_ANGLE, render_portrait
    from facecore.photo_landmarks import detect_faces, face_landmarks
    from facecore.uvlayout import full_map

    corners = lambda vertices: vertices[reference.faces[triangles]]  # noqa: E731
    weights = np.random.default_rng(DATASET_SEED).standard_normal((CALIBRATION_HUMANS, 100))
    offsets = []
    for index, w in enumerate(weights):
        face = reference.identity_shapes(w[None])[0]
        head = reference.identity_shapes(w[None], head=True)[0]
        texture, _ = skin_texture(face, reference.landmarks, full_map(), texture_seed(index, DATASET_SEED))
        points = np.einsum("lk,lkd->ld", barycentric, corners(face))
        centre = face[reference.landmarks].mean(axis=0)
        height = float(np.ptp(face[reference.landmarks][:, 1])) / 0.75
        distance = height / 0.55 / (2 * np.tan(np.radians(PORTRAIT_VIEW_ANGLE) / 2))
        focal = (SIZE / 2) / np.tan(np.radians(PORTRAIT_VIEW_ANGLE) / 2)
        for yaw in YAWS:
            image = render_portrait(face, texture, yaw=yaw, size=SIZE, head=head)
            found, _ = face_landmarks(image, detect_faces(image)[0])
            angle = np.radians(yaw)
            turn = np.array(
                [[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]]
            )
            mesh = trimesh.Trimesh((face - centre) @ turn.T, reference.faces, process=False)
            rays = np.c_[
                (found[:, 0] - SIZE / 2) / focal, -(found[:, 1] - SIZE / 2) / focal, -np.ones(len(found))
            ]
            origins = np.tile([0.0, 0.0, distance], (len(found), 1))
            hits, ray, _ = mesh.ray.intersects_location(origins, rays, multiple_hits=False)
            offset = np.full((len(found), 3), np.nan)
            offset[ray] = hits @ turn + centre - points[ray]
            offset[np.linalg.norm(offset, axis=1) > 2.0] = np.nan
            offsets.append(offset)
    offsets = np.array(offsets).reshape(CALIBRATION_HUMANS, len(YAWS), -1, 3)
    surface = trimesh.Trimesh(reference.vertices, reference.faces, process=False)
    start = np.einsum("lk,lkd->ld", barycentric, corners(reference.vertices))

    def moved(offset):
        mean = np.nan_to_num(np.nanmean(offset, axis=0))
        closest, _, triangles = trimesh.proximity.closest_point(surface, start + mean)
        weights = trimesh.triangles.points_to_barycentric(
            reference.vertices[reference.faces[triangles]], closest
        )
        return triangles.astype(np.int64), weights, mean

    # one correspondence over all poses, and one per pose (the landmarker's offsets depend on the yaw)
    every = moved(offsets.reshape(-1, *offsets.shape[2:]))
    each = [moved(offsets[:, k]) for k in range(len(YAWS))]
    return every, each


def _render(reference, weights, index, yaw):
    from embody.render import render_portrait
    from facecore.uvlayout import full_map

    face = reference.identity_shapes(weights[None])[0]
    head = reference.identity_shapes(weights[None], head=True)[0]
    texture, _ = skin_texture(face, reference.landmarks, full_map(), texture_seed(index, DATASET_SEED))
    return render_portrait(face, texture, yaw=yaw, size=SIZE, head=head)


def correction(reference):
    """The ridge regression of the true identity weights on the fitted ones (see the module's
    notes), from ``CORRECTION_HUMANS`` dataset humans after the calibration's, each at ``YAWS``,
    fitted with the just-written correspondence (``correct=False``)."""
    from facecore.photo import fit_landmarks, landmark_model
    from facecore.photo_landmarks import detect_faces, face_landmarks

    landmark_model.cache_clear()
    model = landmark_model()
    every = np.random.default_rng(DATASET_SEED).standard_normal((CALIBRATION_HUMANS + CORRECTION_HUMANS, 100))
    fitted, truth = [], []
    for index in range(CALIBRATION_HUMANS, len(every)):
        for yaw in YAWS:
            image = _render(reference, every[index], index, yaw)
            faces = detect_faces(image)
            if not faces:
                continue
            found, _ = face_landmarks(image, faces[0])
            fitted.append(fit_landmarks(found[:, :2], (SIZE, SIZE), model=model, correct=False)[0])
            truth.append(every[index])
    fitted, truth = np.array(fitted), np.array(truth)
    normal = fitted.T @ fitted + CORRECTION_RIDGE * np.eye(fitted.shape[1])
    return np.linalg.solve(normal, fitted.T @ truth), len(fitted)


def average_skin(reference):
    layout = TexelMap.of(reference.uv, reference.faces, SKIN_SIZE)
    faces = sample_humans(reference, SKINS, DATASET_SEED)
    total = np.zeros((layout.count, 3))
    for index, vertices in enumerate(faces):
        total += skin_colours(vertices, reference.landmarks, layout, texture_seed(index, DATASET_SEED))[0]
    image = layout.to_image(np.round(255 * total / SKINS).astype(np.uint8))
    return pad_outside(image, layout.mask)


if __name__ == "__main__":
    reference = load_reference()
    triangles, barycentric, distance = correspondence(reference)
    (triangles, barycentric, offset), each = calibrated(reference, triangles, barycentric)
    mirrored = reference.vertices * np.array([-1.0, 1.0, 1.0])
    _, mirror = cKDTree(reference.vertices).query(mirrored)
    target = ROOT / "assets" / FIT_ASSET
    arrays = dict(
        triangles=triangles,
        barycentric=barycentric,
        distance=distance,
        offset=offset,
        yaws=np.array(YAWS),
        yaw_triangles=np.array([t for t, _, _ in each]),
        yaw_barycentric=np.array([b for _, b, _ in each]),
        mirror=mirror.astype(np.int64),
        skin=average_skin(reference),
    )
    np.savez_compressed(target, **arrays)  # the correspondence the correction is learnt through
    arrays["correction"], renders = correction(reference)
    np.savez_compressed(target, **arrays)
    print(f"correction learnt from {renders} renders")
    print(
        f"wrote {target} ({target.stat().st_size / 1e3:.0f} kB); canonical vertices from the registered "
        f"reference: median {np.median(distance):.3f} cm, max {distance.max():.3f} cm; the landmarker's mean "
        f"offset from them {np.linalg.norm(offset, axis=1).mean():.3f} cm"
    )
