"""A human face from one photograph, offline: landmarks, a fit of the ICT identity model, a texture.

``face_from_photo`` finds the face (``photo_landmarks``: MediaPipe's detector and 468-point
landmarker through LiteRT), fits the ICT identity modes, the head pose and a pinhole camera to the
landmarks (:func:`fit_landmarks`), and projects the photo into the reference UV layout where the
fitted face is seen (``photo_texture``). The result is a reference-topology face in the canonical
frame (cm, Y up, facing +Z), to blend at once.

Each landmark is a fixed point of the reference surface (a triangle and barycentric coordinates,
``assets/photo_fit.npz``, made by ``tools/make_photo_assets.py`` from MediaPipe's canonical mesh
registered to the reference), so its 3-D position is linear in the identity weights. The fit
alternates two steps, a few times each:

- **identity, pose fixed**: the pinhole's reprojection error ``f (r_a·X + T_a) − (u_a − c_a)
  (r_3·X + T_z)``, divided by the current depth, is linear in the point ``X`` and so in the
  weights; with the weights' N(0, 1) prior as ridge term it is one 100 × 100 solve;
- **pose and focal length, identity fixed**: Gauss–Newton on the rotation, the translation and
  the log focal length (held loosely near a portrait lens's by a prior), 7 unknowns.

Where the landmarker puts a point depends on the pose, so the correspondence is also calibrated
at 0° and ±20° yaw, and each identity solve uses it interpolated at the current fitted yaw
(:meth:`LandmarkModel.at_yaw`). The landmarker's errors lean towards its own mean face, so the
weights the fit ends with are not its own: they are a linear regression learnt on renders of
dataset humans from the landmarker's inner activations on its crop (``photo_landmarks.face_mesh``;
they keep shape its landmarks lose, :meth:`LandmarkModel.regressed`), unless they are implausible
(``REGRESSION_NORM``, ``REGRESSION_RESIDUAL``: a smile); the pose is refined for that face.
Without those features (landmarks alone given), the fitted weights are mapped by a learnt linear
correction instead (``LandmarkModel.correction``).
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field

import numpy as np

from .errors import InputError
from .meshio import Face
from .photo_landmarks import (
    MIN_FACE_PIXELS,
    MIN_PRESENCE,
    PhotoError,
    detect_faces,
    face_mesh,
    read_image,
)
from .reference import FACE_VERTEX_COUNT, Reference, asset_path, load_reference

FIT_ASSET = "photo_fit.npz"
NOISE_CM = 0.6
"""Landmark noise, cm on the face, that the identity prior is weighed against: smaller trusts the
landmarks more (tuned on renders of held-out humans, docs/photo.md)."""
FOCAL_PRIOR = 2.0
"""The focal length a photo is assumed taken with, in multiples of its longer side (a portrait
lens: 50 mm on a 35 mm camera's long side), and the log-spread allowed about it."""
FOCAL_SPREAD = 0.7
ITERATIONS = 4
REGRESSION_NORM = 12.0
"""Largest norm of the learnt regression's weights that is believed (on the 1,800 training renders
they are at most 10.3, 13.4 out of fold, and 2 in 1,800 exceed this; 100 N(0, 1) weights have a
norm of about 10). Both real photos of docs/photo.md are far beyond it (85–89)."""
REGRESSION_RESIDUAL = 2.5
"""Largest ratio of the regression's reprojection residual to the corrected fit's that is believed.
A right face sits farther from the landmarks than the fit does, as they lean towards the
landmarker's mean face: on the training renders, out of fold, the ratio's median is 1.27 and 99 %
are under 2.4."""
POSE_STEPS = 3
FLIP = np.diag([1.0, -1.0, -1.0])
"""Canonical frame (Y up, face looking along +Z) to camera frame (x right, y down, looking along +z)."""


@dataclass(frozen=True)
class Camera:
    """A pinhole camera: image = focal · (x, y) / z + centre, in the camera frame (x right,
    y down, z away from the camera), pixels as in ``photo_landmarks``.

    Attributes
    ----------
    rotation : (3, 3) float64
        Canonical face frame to camera frame (the head pose composed with ``FLIP``).
    translation : (3,) float64
        cm.
    focal : float
        pixels.
    centre : (2,) float64
        pixels (the image centre).
    """

    rotation: np.ndarray
    translation: np.ndarray
    focal: float
    centre: np.ndarray

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """Canonical points (n, 3) in the camera frame (n, 3)."""
        return points @ self.rotation.T + self.translation

    def project(self, points: np.ndarray) -> np.ndarray:
        """Canonical points (n, 3) to image pixels (n, 2)."""
        inside = self.to_camera(points)
        return self.focal * inside[:, :2] / inside[:, 2:3] + self.centre

    @property
    def head_rotation(self) -> np.ndarray:
        """The head's rotation (3, 3) in the canonical frame (identity: facing the camera)."""
        return FLIP @ self.rotation

    @property
    def yaw_pitch_roll(self) -> tuple[float, float, float]:
        """The head's yaw (turned to its left is positive), pitch (up) and roll, degrees."""
        r = self.head_rotation
        yaw = np.degrees(np.arctan2(r[0, 2], r[2, 2]))
        pitch = np.degrees(np.arcsin(np.clip(-r[1, 2], -1, 1)))
        roll = np.degrees(np.arctan2(r[1, 0], r[1, 1]))
        return float(yaw), float(pitch), float(roll)


@dataclass(frozen=True, eq=False)
class PhotoFace:
    """A face made from a photograph.

    Attributes
    ----------
    face : Face
        Reference topology, canonical frame (cm), with its texture (1024² sRGB, reference UVs).
    camera : Camera
        The fitted head pose and pinhole camera: ``camera.project(face.vertices)`` lands on the photo.
    coefficients : (100,) float64
        The ICT identity weights.
    landmarks : (468, 3) float64
        What the landmarker found: x, y in the photo's pixels (as worked at) and a relative depth.
    box : (4,) float64
        The chosen face's detection box (left, top, right, bottom), pixels as worked at.
    image : (H, W, 3) uint8
        The photo as worked at (downscaled when it was larger than ``photo_landmarks.MAX_SIDE``).
    residual : float
        RMS reprojection error of the landmarks, as a fraction of the eye-to-mouth distance.
    features : (3456,) float32
        The landmarker's inner features on its crop (``photo_landmarks.face_mesh``).
    messages : tuple of str
        What the user should know ("3 faces found; took the largest", a downscale).
    timings : dict of str to float
        Seconds spent reading, finding landmarks, fitting and texturing.
    """

    face: Face
    camera: Camera
    coefficients: np.ndarray
    landmarks: np.ndarray
    box: np.ndarray
    image: np.ndarray
    residual: float
    features: np.ndarray
    messages: tuple[str, ...] = ()
    timings: dict = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class LandmarkModel:
    """The 468 landmarks as linear functions of the identity weights.

    Attributes
    ----------
    mean : (468, 3) float64
        Landmarks on the reference face.
    basis : (468, 3, 100) float64
        Their displacement per unit weight.
    triangles : (468,) int64
    barycentric : (468, 3) float64
    mirror : (9409,) int64
        Each reference vertex's mirror partner.
    skin : (256, 256, 3) uint8
        The average generated skin in the reference UV layout.
    yaws : (k,) float64
        The head yaws (degrees, increasing) the landmarks were also calibrated at, one by one.
    yaw_mean : (k, 468, 3) float64
    yaw_basis : (k, 468, 3, 100) float64
        ``mean`` and ``basis`` as calibrated at each of ``yaws`` (see :meth:`at_yaw`).
    correction : (100, 100) float64
        The learnt linear map from the fitted identity weights to the true ones (row vector on the
        left): the landmarker's errors are not independent noise but lean towards its own mean
        face, and this undoes the part of that a linear map can.
    regression : (3456, 100) float64
    regression_offset : (100,) float64
        The learnt ridge regression of the true identity weights on the landmarker's inner
        features (row vector on the left), see :meth:`regressed`.
    """

    mean: np.ndarray
    basis: np.ndarray
    triangles: np.ndarray
    barycentric: np.ndarray
    mirror: np.ndarray
    skin: np.ndarray
    yaws: np.ndarray | None = None
    yaw_mean: np.ndarray | None = None
    yaw_basis: np.ndarray | None = None
    correction: np.ndarray | None = None
    regression: np.ndarray | None = None
    regression_offset: np.ndarray | None = None

    def regressed(self, features: np.ndarray) -> np.ndarray:
        """The identity weights (100,) the learnt regression gives for the landmarker's inner
        features (3456,) on its crop (``photo_landmarks.face_mesh``). The crop is levelled and
        scaled to the face by the landmarks, so they see the face at one size and roll."""
        return np.asarray(features, np.float64) @ self.regression + self.regression_offset

    def at_yaw(self, yaw: float) -> tuple[np.ndarray, np.ndarray]:
        """The landmarks' mean (468, 3) and basis (468, 3, 100) where the landmarker puts them on
        a head turned by ``yaw`` degrees: linear between the calibrated yaws, the nearest one
        beyond them (the landmarker's offsets from the surface points change with the pose)."""
        if self.yaws is None:
            return self.mean, self.basis
        upper = int(np.clip(np.searchsorted(self.yaws, yaw), 1, len(self.yaws) - 1))
        lower = upper - 1
        t = float(np.clip((yaw - self.yaws[lower]) / (self.yaws[upper] - self.yaws[lower]), 0.0, 1.0))
        mean = (1 - t) * self.yaw_mean[lower] + t * self.yaw_mean[upper]
        basis = (1 - t) * self.yaw_basis[lower] + t * self.yaw_basis[upper]
        return mean, basis

    def points(self, vertices: np.ndarray) -> np.ndarray:
        """The landmarks (468, 3) on a reference-topology face (9409, 3)."""
        reference = load_reference()
        corners = vertices[reference.faces[self.triangles]]
        return np.einsum("lk,lkd->ld", self.barycentric, corners)


@functools.cache
def landmark_model() -> LandmarkModel:
    """The shipped correspondence as a linear model (made once per process)."""
    reference = load_reference()
    with np.load(asset_path(FIT_ASSET).open("rb")) as data:
        triangles, barycentric = data["triangles"], data["barycentric"]
        mirror, skin = data["mirror"], data["skin"]
        posed = (
            [data[key] for key in ("yaws", "yaw_triangles", "yaw_barycentric")] if "yaws" in data else None
        )
        correction = data.get("correction")
        regression = [
            np.asarray(data[key], np.float64) if key in data else None
            for key in ("regression", "regression_offset")
        ]
    modes = reference.identity_modes[:, :FACE_VERTEX_COUNT]

    def linear(triangles, barycentric):
        corners = reference.faces[triangles]
        basis = np.einsum("lk,mlkd->ldm", barycentric, modes[:, corners].astype(np.float64))
        mean = np.einsum("lk,lkd->ld", barycentric, reference.vertices[corners])
        return mean, basis

    mean, basis = linear(triangles, barycentric)
    yaws = yaw_mean = yaw_basis = None
    if posed is not None:
        order = np.argsort(posed[0])
        yaws = np.asarray(posed[0], np.float64)[order]
        each = [linear(posed[1][k], posed[2][k]) for k in order]
        yaw_mean = np.array([m for m, _ in each])
        yaw_basis = np.array([b for _, b in each])
    return LandmarkModel(
        mean, basis, triangles, barycentric, mirror, skin, yaws, yaw_mean, yaw_basis, correction, *regression
    )


def _initial_camera(points: np.ndarray, image_points: np.ndarray, focal: float, centre: np.ndarray) -> Camera:
    """A weak-perspective start: the affine map of the 3-D landmarks onto the 2-D ones, its rows
    made a scaled rotation, and the depth that gives that scale at the prior's focal length."""
    middle = points.mean(axis=0)
    target = image_points.mean(axis=0)
    affine, *_ = np.linalg.lstsq(points - middle, image_points - target, rcond=None)
    rows = affine.T
    scale = np.linalg.norm(rows, axis=1).mean()
    first = rows[0] / np.linalg.norm(rows[0])
    second = rows[1] - (rows[1] @ first) * first
    second /= np.linalg.norm(second)
    rotation = np.stack([first, second, np.cross(first, second)])
    depth = focal / scale
    translation = np.r_[(target - centre) * depth / focal, depth] - rotation @ middle
    return Camera(rotation, translation, focal, centre)


def _rotation(vector: np.ndarray) -> np.ndarray:
    """The rotation (3, 3) by a rotation vector (3,) (Rodrigues' formula)."""
    angle = float(np.linalg.norm(vector))
    if angle < 1e-12:
        return np.eye(3)
    x, y, z = vector / angle
    cross = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + np.sin(angle) * cross + (1 - np.cos(angle)) * cross @ cross


def _pose_residuals(camera: Camera, points: np.ndarray, image_points: np.ndarray, prior) -> np.ndarray:
    weight, focal = prior
    error = (camera.project(points) - image_points).ravel()
    return np.r_[error, weight * (np.log(camera.focal) - np.log(focal))]


def _refine_pose(camera: Camera, points: np.ndarray, image_points: np.ndarray, prior) -> Camera:
    """Gauss–Newton steps on rotation (a rotation vector about the current one), translation and
    log focal length, with forward-difference Jacobians (7 extra projections of 468 points)."""

    def moved(step):
        turn = _rotation(step[:3])
        return Camera(
            turn @ camera.rotation,
            camera.translation + step[3:6],
            camera.focal * np.exp(step[6]),
            camera.centre,
        )

    for _ in range(POSE_STEPS):
        base = _pose_residuals(camera, points, image_points, prior)
        scale = np.r_[np.full(3, 1e-5), np.full(3, 1e-4 * camera.translation[2]), 1e-5]
        jacobian = np.empty((len(base), 7))
        for k in range(7):  # the seven unknowns, not the landmarks
            step = np.zeros(7)
            step[k] = scale[k]
            jacobian[:, k] = (_pose_residuals(moved(step), points, image_points, prior) - base) / scale[k]
        normal = jacobian.T @ jacobian
        update = np.linalg.solve(normal + 1e-9 * np.trace(normal) * np.eye(7), -jacobian.T @ base)
        trial = moved(update)
        if np.sum(_pose_residuals(trial, points, image_points, prior) ** 2) >= np.sum(base**2):
            break
        camera = trial
    return camera


def _solve_identity(
    camera: Camera,
    model: tuple[np.ndarray, np.ndarray],
    points: np.ndarray,
    image_points: np.ndarray,
    noise_cm: float,
) -> np.ndarray:
    """The ridge solve for the identity weights with the pose fixed (see the module's notes);
    ``model`` is the landmarks' mean (468, 3) and basis (468, 3, 100); ``points`` (468, 3), the
    current fit's landmarks, give the depths the errors are divided by."""
    mean, basis = model
    rotation, translation = camera.rotation, camera.translation
    offset = image_points - camera.centre  # (468, 2)
    # the reprojection error of point X along image axis a: (g_a · X + h_a) / depth
    g = camera.focal * rotation[None, :2, :] - offset[:, :, None] * rotation[None, None, 2, :]  # (468, 2, 3)
    h = camera.focal * translation[None, :2] - offset * translation[2]  # (468, 2)
    weight = 1.0 / camera.to_camera(points)[:, 2:3]
    jacobian = (np.matmul(g, basis) * weight[:, :, None]).reshape(-1, basis.shape[2])
    constant = ((np.einsum("lad,ld->la", g, mean) + h) * weight).ravel()
    noise = noise_cm * camera.focal / translation[2]  # in pixels at the face's depth
    normal = jacobian.T @ jacobian / noise**2 + np.eye(jacobian.shape[1])
    return np.linalg.solve(normal, -jacobian.T @ constant / noise**2)


def fit_landmarks(
    image_points: np.ndarray,
    image_size: tuple[int, int],
    *,
    features: np.ndarray | None = None,
    model: LandmarkModel | None = None,
    noise_cm: float = NOISE_CM,
    iterations: int = ITERATIONS,
    correct: bool = True,
) -> tuple[np.ndarray, Camera, float]:
    """Fit the identity weights, head pose and focal length to 2-D landmarks.

    Parameters
    ----------
    image_points : (468, 2) or (468, 3) float64
        MediaPipe face-mesh landmarks, image pixels (a third column, the landmarker's depths, is
        not used).
    image_size : (width, height)
    features : (3456,) float32, optional
        The landmarker's inner features on its crop (``photo_landmarks.face_mesh``); then the
        weights come from the model's learnt ``regression``.
    model : LandmarkModel, optional
        The shipped correspondence by default.
    noise_cm : float
        The landmark noise the N(0, 1) prior is weighed against (``NOISE_CM``).
    iterations : int
        Alternations of the identity solve and the pose update.
    correct : bool
        End with the learnt weights: the model's ``regression`` of the ``features``, unless its
        weights' norm exceeds ``REGRESSION_NORM`` or it lands ``REGRESSION_RESIDUAL`` times
        farther from the landmarks than the alternative; else (and without features) the
        model's ``correction`` of the fitted weights. The pose is refined once more for them.

    Returns
    -------
    coefficients : (100,) float64
    camera : Camera
    residual : float
        RMS reprojection error, pixels.
    """
    model = model if model is not None else landmark_model()
    image_points = np.asarray(image_points, np.float64)[:, :2]
    centre = np.asarray(image_size, np.float64) / 2
    focal = FOCAL_PRIOR * max(image_size)
    # One log-unit of focal length costs as much as 1 / SPREAD pixels at every landmark, so the
    # landmarks move the focal length only as far as they can tell it (little, for a small face).
    prior = (np.sqrt(len(image_points)) / FOCAL_SPREAD, focal)
    camera = _initial_camera(model.mean, image_points, focal, centre)
    coefficients = np.zeros(model.basis.shape[2])
    points = model.mean
    for _ in range(iterations):
        camera = _refine_pose(camera, points, image_points, prior)
        posed = model.at_yaw(camera.yaw_pitch_roll[0])
        points = posed[0] + posed[1] @ coefficients
        coefficients = _solve_identity(camera, posed, points, image_points, noise_cm)
        points = posed[0] + posed[1] @ coefficients
    if correct and model.correction is not None:
        coefficients = coefficients @ model.correction
    posed = model.at_yaw(camera.yaw_pitch_roll[0])

    def ended(weights):
        points = posed[0] + posed[1] @ weights
        moved = _refine_pose(camera, points, image_points, prior)
        residual = float(np.sqrt(np.mean(np.sum((moved.project(points) - image_points) ** 2, axis=1))))
        return weights, moved, residual

    fitted = ended(coefficients)
    if correct and model.regression is not None and features is not None:
        # The regression only knows faces like its training renders' (no expression, one light):
        # where it lands far out in the prior or far off the landmarks, the fit's weights are kept.
        regressed = model.regressed(features)
        if np.linalg.norm(regressed) <= REGRESSION_NORM:
            end = ended(regressed)
            if end[2] <= REGRESSION_RESIDUAL * fitted[2]:
                return end
    return fitted


def aligned_error(fitted: np.ndarray, truth: np.ndarray) -> float:
    """Mean vertex distance (cm) of a fitted face from the true one after the similarity
    (rotation, translation, scale) that best aligns it (Umeyama): a photo fixes neither the
    face's place nor its size, so neither counts as error.

    Parameters
    ----------
    fitted, truth : (n, 3) float64
    """
    a = fitted - fitted.mean(axis=0)
    b = truth - truth.mean(axis=0)
    u, singular, vt = np.linalg.svd(a.T @ b)
    sign = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    rotation = u @ sign @ vt
    scale = float((singular * np.diag(sign)).sum() / (a**2).sum())
    return float(np.linalg.norm(scale * a @ rotation - b, axis=1).mean())


def _choose(detections, image_scale: float, label) -> tuple[object, list[str]]:
    if not detections:
        raise PhotoError("no face found in the photo", label)
    messages = []
    if len(detections) > 1:
        messages.append(f"{len(detections)} faces found; took the largest")
    chosen = detections[0]
    width = chosen.width / image_scale
    if width < MIN_FACE_PIXELS:
        raise PhotoError(
            f"the face is {width:.0f} pixels across; at least {MIN_FACE_PIXELS} are needed "
            "(use a larger or closer photo)",
            label,
        )
    return chosen, messages


def face_from_photo(image, model=None, *, name: str | None = None) -> PhotoFace:
    """A reference-topology human face, with its texture, from one photograph.

    Parameters
    ----------
    image : path, bytes or (H, W, 3) uint8 array
    model : FaceModel or Reference, optional
        Whose reference face to fit (the shipped one by default).
    name : str, optional
        The face's name (the file's stem by default).

    Returns
    -------
    PhotoFace

    Raises
    ------
    PhotoError
        Unreadable or not an image, no face found, or the face under ``MIN_FACE_PIXELS``.
    DependencyError
        The ``photo`` extra (LiteRT) is not installed.
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):  # 100 × 100 solves: a second BLAS thread costs 20× on a busy machine
        return _face_from_photo(image, model, name)


def _face_from_photo(image, model, name) -> PhotoFace:
    from .photo_texture import photo_texture

    reference: Reference = getattr(model, "reference", model) or load_reference()
    started = time.perf_counter()
    is_path = not isinstance(image, (np.ndarray, bytes))
    label = image if is_path else None
    pixels, size = read_image(image)
    messages = []
    image_scale = pixels.shape[1] / size[0]
    if image_scale < 1:
        messages.append(f"downscaled from {size[0]} × {size[1]} to {pixels.shape[1]} × {pixels.shape[0]}")
    read = time.perf_counter()
    chosen, more = _choose(detect_faces(pixels), image_scale, label)
    messages = more + messages
    landmarks, presence, features = face_mesh(pixels, chosen)
    if presence < MIN_PRESENCE:
        raise PhotoError(f"no face found in the photo (the landmarker's confidence is {presence:.2f})", label)
    found = time.perf_counter()
    shape = (pixels.shape[1], pixels.shape[0])
    coefficients, camera, residual = fit_landmarks(landmarks, shape, features=features)
    vertices = reference.identity_shapes(coefficients[None])[0]
    fitted = time.perf_counter()
    texture = photo_texture(pixels, vertices, camera, landmark_model())
    textured = time.perf_counter()
    marks = landmarks[:, :2]
    scale = np.linalg.norm((marks[33] + marks[263]) / 2 - (marks[61] + marks[291]) / 2)
    if name is None:
        name = getattr(label, "stem", None) or (str(label) if label else "photo")
        name = str(name).rsplit("/", 1)[-1].rsplit(".", 1)[0]
    face = Face(vertices, reference.faces, reference.uv, texture, name=name)
    return PhotoFace(
        face,
        camera,
        coefficients,
        landmarks,
        chosen.box,
        pixels,
        residual / max(scale, 1e-9),
        features,
        tuple(messages),
        {
            "read": read - started,
            "landmarks": found - read,
            "fit": fitted - found,
            "texture": textured - fitted,
        },
    )


__all__ = [
    "Camera",
    "InputError",
    "PhotoError",
    "PhotoFace",
    "face_from_photo",
    "fit_landmarks",
    "landmark_model",
]
