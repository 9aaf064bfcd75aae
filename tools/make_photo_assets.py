"""Write ``assets/photo_fit.npz``, what ``facecore.photo`` needs besides the MediaPipe models
(development tool, run once; about 45 minutes on 2 cores, most of it rendering 1,800 portraits).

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
- ``correction`` (100, 100) float64: a ridge regression (``CORRECTION_RIDGE``) of the true
  identity weights on the fitted ones (``fit_landmarks(correct=False)``), over the first
  ``CORRECTION_HUMANS`` training humans at each of ``YAWS``: what the fit uses without features.
- ``regression`` (3456, 100) float32, ``regression_offset`` (100,): the learnt regression the
  fit ends with. ``REGRESSION_HUMANS`` dataset humans after the calibration's are rendered at
  each of ``YAWS``; the landmarker's inner features on its second crop
  (``facecore.photo_landmarks.face_mesh``: two activation maps, pooled) are standardised and the
  true weights ridge-regressed on them. The ridge is chosen by 5-fold cross-validation grouped by
  human (never one human in training and validation) on the mean aligned vertex error. The
  out-of-fold weights also give the spread of the ratio ``facecore.photo.REGRESSION_RESIDUAL``
  bounds (printed, not stored).
- ``distance`` (468,) float64: how far each canonical vertex was from the registered reference (cm).
- ``offset`` (468, 3) float64: the calibration's mean offset of each landmark (cm).
- ``mirror`` (9409,) int64: each reference vertex's mirror partner (the nearest vertex to its
  reflection in x = 0), for filling the side of a face the photo does not show.
- ``skin`` (256, 256, 3) uint8: the average of 64 generated skins (``facecore.skin``, the
  dataset's first 64 humans and texture seeds) in the reference UV layout, padded outside it:
  the colour of what neither the photo nor its mirror shows.

Run: ``xvfb-run -a python tools/make_photo_assets.py [--landmarks CACHE.npz]``. With
``--landmarks``, the training renders' landmarks (human, yaw, landmarks, truth, features) are read from the
file if it exists, else found and written there, so the regressions can be learnt again without
rendering.
"""

import argparse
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
REGRESSION_HUMANS = 600
"""Dataset humans (after the calibration's; the correction's first ones among them) the regression
is learnt from, each rendered at ``YAWS``."""
RIDGES = (10.0, 30.0, 100.0, 300.0, 1000.0, 3000.0)
"""The regression's ridge strengths tried (on standardised features), the best chosen by grouped
cross-validation."""
FOLDS = 5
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


def training_landmarks(reference, cache=None):
    """The landmarker's output on ``REGRESSION_HUMANS`` dataset humans after the calibration's, each
    rendered at ``YAWS``: human index (n,), yaw (n,), landmarks (n, 468, 3), true weights (n, 100),
    inner features (n, 3456) float32; read from / written to ``cache`` if given."""
    from facecore.photo_landmarks import detect_faces, face_mesh

    keys = ("human", "yaw", "landmarks", "truth", "features")
    if cache is not None and Path(cache).exists():
        with np.load(cache) as data:
            return tuple(data[key] for key in keys)
    every = np.random.default_rng(DATASET_SEED).standard_normal((CALIBRATION_HUMANS + REGRESSION_HUMANS, 100))
    rows = []
    for index in range(CALIBRATION_HUMANS, len(every)):
        for yaw in YAWS:
            image = _render(reference, every[index], index, yaw)
            faces = detect_faces(image)
            if faces:
                landmarks, _, features = face_mesh(image, faces[0])
                rows.append((index, yaw, landmarks, every[index], features))
    found = tuple(np.array(column) for column in zip(*rows))
    if cache is not None:
        np.savez(cache, **dict(zip(keys, found)))
    return found


def correction(human, landmarks, truth):
    """The ridge regression of the true identity weights on the fitted ones (see the module's
    notes), from the first ``CORRECTION_HUMANS`` training humans, fitted with the just-written
    correspondence (``correct=False``)."""
    from facecore.photo import fit_landmarks, landmark_model

    landmark_model.cache_clear()
    model = landmark_model()
    chosen = human < CALIBRATION_HUMANS + CORRECTION_HUMANS
    fitted = np.array(
        [
            fit_landmarks(found[:, :2], (SIZE, SIZE), model=model, correct=False)[0]
            for found in landmarks[chosen]
        ]
    )
    truth = truth[chosen]
    normal = fitted.T @ fitted + CORRECTION_RIDGE * np.eye(fitted.shape[1])
    return np.linalg.solve(normal, fitted.T @ truth), len(fitted)


def _ridge(features, truth, ridge):
    """Ridge regression with an intercept: (coefficients, offset) with truth ≈ features @ B + offset."""
    middle, mean = features.mean(axis=0), truth.mean(axis=0)
    centred = features - middle
    # more features than renders: solve in the renders' space
    dual = np.linalg.solve(centred @ centred.T + ridge * np.eye(len(centred)), truth - mean)
    coefficients = centred.T @ dual
    return coefficients, mean - middle @ coefficients


def regression(reference, human, features, truth):
    """The regression of the true weights on the landmarker's inner features (see the module's
    notes): coefficients (standardisation folded in), offset, the ridge chosen, its
    cross-validated ratio to the average face, the largest norm of its weights on the training
    renders, and its out-of-fold weights (n, 100) at that ridge."""
    from facecore.photo import aligned_error

    features = features.astype(np.float64)
    # a feature that never varies (a channel the activation always clips) carries nothing
    spread = features.std(axis=0)
    spread[spread < 1e-8] = np.inf
    standard = features / spread
    humans = np.unique(human)
    fold_of = dict(zip(humans, np.random.default_rng(0).permutation(len(humans)) % FOLDS))
    fold = np.array([fold_of[h] for h in human])
    shapes = lambda weights: reference.identity_shapes(weights)  # noqa: E731
    true_faces = shapes(truth)
    diagonal = np.linalg.norm(np.ptp(true_faces, axis=1), axis=1)
    average = np.mean([aligned_error(reference.vertices, t) for t in true_faces] / diagonal)
    scores, held_out = [], []
    for ridge in RIDGES:
        predicted = np.empty_like(truth)
        for k in range(FOLDS):
            train, test = fold != k, fold == k
            coefficients, offset = _ridge(standard[train], truth[train], ridge)
            predicted[test] = standard[test] @ coefficients + offset
        error = np.mean([aligned_error(p, t) for p, t in zip(shapes(predicted), true_faces)] / diagonal)
        scores.append(error / average)
        held_out.append(predicted)
        print(f"regression ridge {ridge:g}: cross-validated ratio to the average face {error / average:.3f}")
    best = int(np.argmin(scores))
    coefficients, offset = _ridge(standard, truth, RIDGES[best])
    reach = float(np.linalg.norm(standard @ coefficients + offset, axis=1).max())
    coefficients = (coefficients / spread[:, None]).astype(np.float32)
    return coefficients, offset, RIDGES[best], scores[best], reach, held_out[best]


def residual_ratios(landmarks, weights):
    """On the training renders (n, 468, 3), the ratio ``REGRESSION_RESIDUAL`` bounds: the
    reprojection residual of given regression weights (n, 100) over the corrected fit's, both as
    ``fit_landmarks`` ends them, with the just-written assets. (n,)"""
    import dataclasses
    from unittest import mock

    from facecore import photo

    photo.landmark_model.cache_clear()
    model = photo.landmark_model()
    # each render's weights passed as its features through an identity regression, never turned down
    modes = weights.shape[1]
    identity = dataclasses.replace(model, regression=np.eye(modes), regression_offset=np.zeros(modes))
    size = (SIZE, SIZE)
    with mock.patch.multiple(photo, REGRESSION_NORM=np.inf, REGRESSION_RESIDUAL=np.inf):
        return np.array(
            [
                photo.fit_landmarks(found, size, model=identity, features=w)[2]
                / photo.fit_landmarks(found, size, model=model)[2]
                for found, w in zip(landmarks, weights)
            ]
        )


def average_skin(reference):
    layout = TexelMap.of(reference.uv, reference.faces, SKIN_SIZE)
    faces = sample_humans(reference, SKINS, DATASET_SEED)
    total = np.zeros((layout.count, 3))
    for index, vertices in enumerate(faces):
        total += skin_colours(vertices, reference.landmarks, layout, texture_seed(index, DATASET_SEED))[0]
    image = layout.to_image(np.round(255 * total / SKINS).astype(np.uint8))
    return pad_outside(image, layout.mask)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--landmarks", help="cache of the training renders' landmarks (.npz)")
    arguments = parser.parse_args()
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
    human, _, landmarks, truth, features = training_landmarks(reference, arguments.landmarks)
    arrays["correction"], renders = correction(human, landmarks, truth)
    print(f"correction learnt from {renders} renders")
    coefficients, intercept, ridge, score, reach, held_out = regression(reference, human, features, truth)
    arrays.update(regression=coefficients, regression_offset=intercept)
    np.savez_compressed(target, **arrays)
    ratios = residual_ratios(landmarks, held_out)
    norms = np.linalg.norm(held_out, axis=1)
    print(
        f"out of fold: weights' norm at most {norms.max():.1f}; residual over the fit's: median "
        f"{np.median(ratios):.2f}, 99th percentile {np.percentile(ratios, 99):.2f}"
    )
    print(
        f"regression learnt from {len(human)} renders of {len(np.unique(human))} humans, ridge {ridge:g} "
        f"(cross-validated ratio {score:.3f}); its weights' norm on them at most {reach:.1f}"
    )
    print(
        f"wrote {target} ({target.stat().st_size / 1e3:.0f} kB); canonical vertices from the registered "
        f"reference: median {np.median(distance):.3f} cm, max {distance.max():.3f} cm; the landmarker's mean "
        f"offset from them {np.linalg.norm(offset, axis=1).mean():.3f} cm"
    )
