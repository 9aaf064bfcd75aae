"""The numbers and pictures of docs/photo.md: ``embody photo``'s accuracy on renders of held-out
humans, its speed, and the side-by-side pictures of the two real photos.

- Accuracy: held-out humans 0–19 (``facecore.dataset``, seeds the dataset and the landmark
  calibration never use) with their generated skins, rendered off-screen 512² through a 25°
  perspective camera (``embody.render.render_portrait``), frontal and at ±20° yaw, each fitted by
  ``face_from_photo``. The fit is similarity-aligned to the truth (``facecore.photo.aligned_error``)
  and its mean vertex error reported as a percentage of the true face's diagonal, and as a ratio
  to the error of the average face (the ICT neutral, aligned the same way).
- With dlib installed (``embody[evaluate]``), the face-recognition network's distance between
  each render and a render of its fit (with the fitted texture, in the fitted pose's yaw).
- Speed: ``face_from_photo`` on the astronaut and Grace Hopper, 10 times each after one warm-up.
- Pictures: photo | fitted face rendered grey | fitted face with its texture, in docs/.

Run: ``xvfb-run -a python tools/measure_photo.py`` (about 3 minutes on 2 cores).
"""

import sys
import time
from pathlib import Path

import numpy as np
from PIL import Image

import facecore
from embody.render import render_portrait, save_png
from facecore.dataset import HELD_OUT_SEED_BASE, identity_weights
from facecore.photo import aligned_error, face_from_photo, landmark_model
from facecore.skin import skin_texture, texture_seed
from facecore.uvlayout import full_map

ROOT = Path(__file__).resolve().parents[1]
HUMANS = 20
YAWS = (0.0, 20.0, -20.0)
INNER_CM = 1.0
"""The inner face: the vertices within this of a landmark's point on the reference (6,205 of 9,409;
no neck, ears or back of the jaw), aligned and measured on their own."""


def _network():
    try:
        from embody.recognition import RECOGNITION_MODEL, SHAPE_PREDICTOR, _dlib, _model_folder

        dlib = _dlib()
        folder = _model_folder()
    except Exception:
        return None
    detector = dlib.get_frontal_face_detector()
    predictor = dlib.shape_predictor(str(folder / SHAPE_PREDICTOR))
    network = dlib.face_recognition_model_v1(str(folder / RECOGNITION_MODEL))

    def describe(image):
        boxes = detector(image, 1)
        if not boxes:
            return None
        box = max(boxes, key=lambda b: b.width())
        chip = dlib.get_face_chip(image, predictor(image, box), size=150, padding=0.25)
        return np.array(network.compute_face_descriptor(chip))

    return describe


def accuracy(reference):
    from scipy.spatial import cKDTree

    describe = _network()
    inner = cKDTree(landmark_model().mean).query(reference.vertices)[0] < INNER_CM
    rows = []
    for index in range(HUMANS):
        weights = identity_weights(1, HELD_OUT_SEED_BASE + index)
        truth = reference.identity_shapes(weights)[0]
        head = reference.identity_shapes(weights, head=True)[0]
        texture, _ = skin_texture(
            truth, reference.landmarks, full_map(), texture_seed(index, HELD_OUT_SEED_BASE)
        )
        diagonal = np.linalg.norm(np.ptp(truth, axis=0))
        average = aligned_error(reference.vertices, truth) / diagonal
        average_inner = aligned_error(reference.vertices[inner], truth[inner]) / diagonal
        for yaw in YAWS:
            image = render_portrait(truth, texture, yaw=yaw, head=head)
            made = face_from_photo(image)
            error = aligned_error(made.face.vertices, truth) / diagonal
            error_inner = aligned_error(made.face.vertices[inner], truth[inner]) / diagonal
            distance = np.nan
            if describe is not None:
                fitted_head = reference.identity_shapes(made.coefficients[None], head=True)[0]
                again = render_portrait(made.face.vertices, made.face.texture, yaw=yaw, head=fitted_head)
                seen, fitted = describe(image), describe(again)
                if seen is not None and fitted is not None:
                    distance = float(np.linalg.norm(seen - fitted))
            rows.append((index, yaw, error, average, distance, error_inner, average_inner))
            print(
                f"human {index:2d} yaw {yaw:+.0f}°: {100 * error:.2f} % (average face {100 * average:.2f} %), "
                f"network distance {distance:.3f}",
                file=sys.stderr,
                flush=True,
            )
    return np.array(rows)


def speed(photos):
    times = []
    for photo in photos:
        face_from_photo(photo)
        for _ in range(10):
            started = time.perf_counter()
            face_from_photo(photo)
            times.append(time.perf_counter() - started)
    return np.array(times)


def picture(photo, name, reference):
    made = face_from_photo(photo)
    yaw = made.camera.yaw_pitch_roll[0]
    head = reference.identity_shapes(made.coefficients[None], head=True)[0]
    grey = render_portrait(made.face.vertices, None, yaw=yaw, head=head, size=400)
    textured = render_portrait(made.face.vertices, made.face.texture, yaw=yaw, head=head, size=400)
    shown = np.asarray(
        Image.fromarray(made.image).resize((round(400 * made.image.shape[1] / made.image.shape[0]), 400))
    )
    sheet = np.concatenate([shown, grey, textured], axis=1)
    return save_png(sheet, ROOT / "docs" / f"photo-{name}.png"), made


if __name__ == "__main__":
    from matplotlib import cbook
    from skimage import data

    reference = facecore.load_reference()
    with cbook.get_sample_data("grace_hopper.jpg") as stream:
        hopper = stream.name
    for name, photo in (("astronaut", data.astronaut()), ("hopper", hopper)):
        path, made = picture(photo, name, reference)
        # which path the fit took: the feature regression, or (implausible there) the landmarks' own
        regressed = landmark_model().regressed(made.features)
        taken = np.allclose(made.coefficients, regressed)
        print(
            f"{path}: residual {100 * made.residual:.1f} %, pose {np.round(made.camera.yaw_pitch_roll, 1)}, "
            f"regression's norm {np.linalg.norm(regressed):.1f} (taken: {taken}), "
            f"weights' norm {np.linalg.norm(made.coefficients):.1f}"
        )
    times = speed([data.astronaut(), hopper])
    print(
        f"\nspeed over {len(times)} fits: median {np.median(times):.3f} s, p90 {np.percentile(times, 90):.3f} s\n"
    )
    rows = accuracy(reference)
    print(
        "| pose | mean vertex error (% of diagonal) | worst | average face | ratio | network distance (median) "
        "| inner face | average face, inner | ratio, inner |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for yaw in (*YAWS, None):
        part = rows if yaw is None else rows[rows[:, 1] == yaw]
        label = "all" if yaw is None else f"{yaw:+.0f}°"
        print(
            f"| {label} | {100 * part[:, 2].mean():.2f} | {100 * part[:, 2].max():.2f} | {100 * part[:, 3].mean():.2f} "
            f"| {part[:, 2].mean() / part[:, 3].mean():.2f} | {np.nanmedian(part[:, 4]):.3f} "
            f"| {100 * part[:, 5].mean():.2f} | {100 * part[:, 6].mean():.2f} | {part[:, 5].mean() / part[:, 6].mean():.2f} |"
        )
