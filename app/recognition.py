"""The second observer of ``embody evaluate``: a real face-recognition network looking at renders.

A reference-topology face is rendered front-on by one off-screen plotter made once (its mesh's
points, normals and texels rewritten in place for every face): one fixed perspective camera and
one fixed directional light in the canonical frame (cm, Y up, looking along −Z at the face), one
grey material, or the face's own texture on its reference UVs. dlib then sees the render as it
would see a photo, except that no detector is asked where the face is (stylised faces defeat
detectors): the face's 68 known landmarks, projected through the camera, give the rectangle
dlib's frontal detector draws around a face (calibrated on renders of held-out humans, which the
detector does find); dlib's 5-point shape predictor finds the eye corners and the base of the
nose in it, run from 27 rectangles around that one and averaged (``steady``); dlib's chip
geometry for those points cuts the aligned 150² chip (padding 0.25) and dlib's ResNet
(``dlib_face_recognition_resnet_model_v1``) maps it to a 128-d descriptor, faces of one person
lying within about 0.6 of each other.

Only the 5-point predictor and the ResNet are used (both public domain / CC0, from the
``face_recognition_models`` package): not the 68-point predictor, whose training data is for
non-commercial use only, nor the CNN detector. dlib and the models are the ``evaluate`` extra:
``pip install "embody[evaluate]"``.
"""

from __future__ import annotations

import importlib.util
import time
from pathlib import Path

import numpy as np

import facecore
from facecore.errors import DependencyError, NonFiniteError, ObserverError, ParameterError
from facecore.gradients import VertexNormals
from facecore.uvlayout import TEXTURE_SIZE, resize_texture

from . import render as _egl_first  # noqa: F401  (chooses VTK's EGL window before pyvista is imported)

INSTALL_HINT = 'pip install "embody[evaluate]"'
MODEL_PACKAGE = "face_recognition_models"
SHAPE_PREDICTOR = "shape_predictor_5_face_landmarks.dat"
RECOGNITION_MODEL = "dlib_face_recognition_resnet_model_v1.dat"

IMAGE_SIZE = 320
"""Side of the square render, pixels: the face's detector box is about 140 pixels across."""
VIEW_ANGLE = 20.0
"""Vertical field of view, degrees: 35 cm of the scene at the face, a portrait lens at 1 m."""
CAMERA_DISTANCE = 100.0
"""cm from the reference landmarks' centroid, along +Z."""
LIGHT_DIRECTION = (-0.3, 0.4, 0.8)
"""Where the one directional light comes from (up, to the face's right, in front)."""
GREY = (0.72, 0.72, 0.72)
MATERIAL = {"ambient": 0.15, "diffuse": 0.85, "specular": 0.1, "specular_power": 20.0}
BACKGROUND = (0, 0, 0)
CHIP_SIZE = 150
CHIP_PADDING = 0.25
DETECTOR_BOX = {"left": -1.2, "right": 1.2, "top": -0.64, "bottom": 1.75}
"""The face rectangle, in inter-ocular distances from the midpoint of the eye centres (landmarks
36–41 and 42–47, image y down). Measured: dlib's frontal HOG detector on renders of the held-out
humans 0–19 drew its box at −1.21 ± 0.06 and 1.17 ± 0.05 across, −0.64 ± 0.04 and 1.75 ± 0.10
down (its bottom on the chin, landmark 8)."""
FIVE_POINT_LANDMARKS = (45, 42, 36, 39, 33)
"""The iBUG-68 landmark each of the 5-point predictor's points marks, in its order: one eye's
outer and inner corner, the other eye's inner and outer one, the base of the nose."""
EYES = (range(36, 42), range(42, 48))
STEADY_SHIFTS = (-1.5, 0.0, 1.5)
"""With ``steady``: the rectangle's shifts in pixels, each way, that the predictor is run from."""
STEADY_SIZES = (0.97, 1.0, 1.03)
"""With ``steady``: the rectangle's sizes, as fractions of the calibrated one."""
SUBPIXEL = 1024
"""dlib's Python API takes integer points only: the chip's geometry is found from points scaled
by this, then scaled back, to keep the mean points' fractions."""


def _model_folder() -> Path:
    """The folder of ``face_recognition_models``' .dat files, without importing the package (its
    ``__init__`` imports ``pkg_resources``, deprecated and absent from newer setuptools)."""
    spec = importlib.util.find_spec(MODEL_PACKAGE)
    if spec is None or not spec.submodule_search_locations:
        raise DependencyError(f"the network observer needs the {MODEL_PACKAGE} package: {INSTALL_HINT}")
    folder = Path(next(iter(spec.submodule_search_locations))) / "models"
    missing = [name for name in (SHAPE_PREDICTOR, RECOGNITION_MODEL) if not (folder / name).is_file()]
    if missing:
        raise DependencyError(
            f"{MODEL_PACKAGE} has no {', '.join(missing)} in {folder}: reinstall it ({INSTALL_HINT})"
        )
    return folder


def _dlib():
    try:
        import dlib
    except ImportError as error:
        raise DependencyError(f"the network observer needs dlib ({error}): {INSTALL_HINT}") from None
    return dlib


def check_available() -> Path:
    """Raise :class:`DependencyError` (naming the extra to install) unless dlib and the models are
    installed; returns the models' folder. Cheap: loads neither model."""
    _dlib()
    return _model_folder()


class NetworkObserver:
    """dlib's face-recognition ResNet looking at front-on renders of reference-topology faces.

    Made once per evaluation (it holds an off-screen render window and the two networks);
    ``close()`` it, or use it as a context manager. Not thread-safe.

    Parameters
    ----------
    reference : Reference, optional
        The topology of the faces it is shown (default: the shipped reference).
    image_size : int
        Side of the square render.
    steady : bool
        Run the predictor from 27 rectangles around the calibrated one (``STEADY_SHIFTS`` ×
        ``STEADY_SHIFTS`` × ``STEADY_SIZES``) and cut the chip at the mean of their points, to
        sub-pixel precision (the default). One predictor run is a regression-tree cascade,
        piecewise constant in the image: changes of 1e-4 cm move its points by a pixel and the
        descriptor by 0.03 (median; up to 0.05), about half the smallest level of network
        distance the evaluation reports. Steadied, 0.012 (up to 0.016), for 10 ms more a face.
        ``False`` is one predictor run and dlib's own chip, as results before 2026-12-24 were made.

    Attributes
    ----------
    timings : dict
        Seconds spent in ``render`` (drawing and reading back the image) and in ``descriptor``
        (projection, shape predictor, chip and network) over the ``faces`` described so far.
    fit : list of float
        For every face described: the mean distance of the 5 predicted points from the projected
        landmarks they stand for, in inter-ocular distances (how well the predictor found the eyes
        and nose; it is shown no landmark).

    Raises
    ------
    DependencyError
        dlib or ``face_recognition_models`` is not installed.
    """

    def __init__(
        self, reference: facecore.Reference | None = None, image_size: int = IMAGE_SIZE, steady: bool = True
    ):
        import pyvista as pv

        dlib = _dlib()
        folder = _model_folder()
        self._dlib = dlib
        self._predictor = dlib.shape_predictor(str(folder / SHAPE_PREDICTOR))
        self._network = dlib.face_recognition_model_v1(str(folder / RECOGNITION_MODEL))
        self.reference = reference if reference is not None else facecore.load_reference()
        self.image_size = int(image_size)
        self.steady = bool(steady)
        self.timings = {"render": 0.0, "descriptor": 0.0, "faces": 0}
        self.fit: list[float] = []
        ref = self.reference
        self._normals = VertexNormals(np.asarray(ref.faces), ref.n_vertices)
        cells = np.hstack([np.full((ref.n_faces, 1), 3, np.int64), ref.faces]).ravel()
        self.mesh = pv.PolyData(np.array(ref.vertices, np.float64), cells)
        self.mesh.point_data["Normals"] = self._normals(ref.vertices)
        self.mesh.point_data.active_normals_name = "Normals"
        self.mesh.active_texture_coordinates = np.asarray(ref.uv, np.float64)

        plotter = pv.Plotter(
            off_screen=True, window_size=(self.image_size, self.image_size), border=False, lighting="none"
        )
        self.plotter = plotter
        try:
            plotter.disable_anti_aliasing()
            plotter.set_background(BACKGROUND)
            self._grey = plotter.add_mesh(self.mesh, color=GREY, name="grey", **MATERIAL)
            self._texture_buffer, self._texture_image, self._texture_array, texture = _owned_texture(
                TEXTURE_SIZE
            )
            self._textured = plotter.add_mesh(self.mesh, texture=texture, name="textured", **MATERIAL)
            for actor in (self._grey, self._textured):
                actor.prop.interpolation = "gouraud"  # with our own normals, written in place
            self._textured.visibility = False
            marks = ref.vertices[ref.landmarks]
            centre = marks.mean(axis=0)
            plotter.camera.focal_point = tuple(centre)
            plotter.camera.position = tuple(centre + [0.0, 0.0, CAMERA_DISTANCE])
            plotter.camera.up = (0.0, 1.0, 0.0)
            plotter.camera.view_angle = VIEW_ANGLE
            plotter.camera.clipping_range = (CAMERA_DISTANCE / 2, CAMERA_DISTANCE * 1.5)
            direction = np.asarray(LIGHT_DIRECTION, np.float64)
            light = pv.Light(
                position=tuple(centre + CAMERA_DISTANCE * direction / np.linalg.norm(direction)),
                focal_point=tuple(centre),
                light_type="scene light",
                intensity=1.0,
            )
            plotter.add_light(light)
            self._projection = np.array(
                [
                    [
                        plotter.camera.GetCompositeProjectionTransformMatrix(1.0, -1.0, 1.0).GetElement(i, j)
                        for j in range(4)
                    ]
                    for i in range(4)
                ]
            )
            plotter.screenshot(return_img=True)  # the first render sets the window up
        except BaseException:
            plotter.close()
            raise

    def __enter__(self) -> NetworkObserver:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self.plotter is not None:
            self.plotter.close()
            self.plotter = None

    # ----- what it sees -------------------------------------------------------------------------

    def _check(self, vertices: np.ndarray) -> np.ndarray:
        vertices = np.asarray(vertices, np.float64)
        if vertices.shape != (self.reference.n_vertices, 3):
            raise ParameterError(
                f"the network observer sees reference-topology faces, vertices "
                f"({self.reference.n_vertices}, 3); got {vertices.shape}"
            )
        if not np.isfinite(vertices).all():
            raise NonFiniteError("a face shown to the network observer has non-finite coordinates")
        return vertices

    def project(self, points: np.ndarray) -> np.ndarray:
        """Image coordinates (k, 2) of world points (k, 3): x right, y down, pixel centres at
        integers (dlib's convention), through the fixed camera."""
        points = np.asarray(points, np.float64)
        clip = np.c_[points, np.ones(len(points))] @ self._projection.T
        ndc = clip[:, :2] / clip[:, 3:4]
        size = self.image_size
        return np.c_[(ndc[:, 0] + 1) * size / 2 - 0.5, (1 - ndc[:, 1]) * size / 2 - 0.5]

    def render(self, vertices: np.ndarray, texture: np.ndarray | None = None) -> np.ndarray:
        """The render (S, S, 3) uint8 of a face: grey, or with ``texture`` ((F, F, 3) uint8 in the
        reference UV layout, row 0 at v = 1; resized to 1024² if it is another size)."""
        if self.plotter is None:
            raise RuntimeError("the network observer is closed")
        vertices = self._check(vertices)
        self.mesh.points[:] = vertices
        self.mesh.point_data["Normals"][:] = self._normals(vertices)
        self.mesh.GetPoints().Modified()
        self.mesh.GetPointData().GetNormals().Modified()
        self.mesh.Modified()
        if texture is not None:
            texture = np.asarray(texture)
            if texture.ndim != 3 or texture.shape[2] < 3 or texture.dtype != np.uint8:
                raise ParameterError(f"a texture is (F, F, 3) uint8, got {texture.shape} {texture.dtype}")
            if texture.shape[:2] != self._texture_buffer.shape[:2]:
                texture = resize_texture(texture[..., :3], TEXTURE_SIZE)
            np.copyto(self._texture_buffer, texture[::-1, :, :3])
            self._texture_array.Modified()
            self._texture_image.Modified()
        self._grey.visibility = texture is None
        self._textured.visibility = texture is not None
        self.plotter.render()
        image = self.plotter.screenshot(return_img=True)
        return np.ascontiguousarray(image[..., :3])

    def face_box(self, vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The face rectangle (left, top, right, bottom) in pixels and the projected 68 landmarks
        (68, 2) of a face, as the detector would draw it (``DETECTOR_BOX``)."""
        vertices = self._check(vertices)
        points = self.project(vertices[self.reference.landmarks])
        eyes = [points[list(eye)].mean(axis=0) for eye in EYES]
        scale = float(np.linalg.norm(eyes[1] - eyes[0]))
        middle = (eyes[0] + eyes[1]) / 2
        box = np.array(
            [
                middle[0] + DETECTOR_BOX["left"] * scale,
                middle[1] + DETECTOR_BOX["top"] * scale,
                middle[0] + DETECTOR_BOX["right"] * scale,
                middle[1] + DETECTOR_BOX["bottom"] * scale,
            ]
        )
        return box, points

    def look(self, vertices: np.ndarray, texture: np.ndarray | None = None) -> dict:
        """Everything the observer sees of one face, for inspection: ``image`` (the render),
        ``box``, ``landmarks`` (68, 2 projected), ``points`` (5, 2 predicted), ``chip`` (150², the
        network's input), ``fit`` (see the attribute) and ``descriptor`` (128,)."""
        started = time.perf_counter()
        image = self.render(vertices, texture)
        rendered = time.perf_counter()
        seen = self._describe_image(np.asarray(vertices, np.float64), image)
        self.timings["render"] += rendered - started
        self.timings["descriptor"] += time.perf_counter() - rendered
        self.timings["faces"] += 1
        self.fit.append(seen["fit"])
        return {"image": image, **seen}

    def _describe_image(self, vertices: np.ndarray, image: np.ndarray) -> dict:
        dlib = self._dlib
        size = self.image_size
        box, landmarks = self.face_box(vertices)
        if not (np.all(landmarks >= 0) and np.all(landmarks <= size - 1)):
            raise ObserverError(
                f"the face's landmarks fall outside the network observer's {size}² render "
                f"(x {landmarks[:, 0].min():.0f} to {landmarks[:, 0].max():.0f}, "
                f"y {landmarks[:, 1].min():.0f} to {landmarks[:, 1].max():.0f}): is it in the "
                "canonical frame (cm, Y up, facing +Z)?"
            )
        if not box[2] - box[0] >= 8:
            raise ObserverError(
                f"the face's eyes are {box[2] - box[0]:.1f} pixels apart in the network "
                "observer's render: too small to see"
            )
        rectangles = self._rectangles(box) if self.steady else [box]
        points = np.mean([self._predicted(image, rectangle) for rectangle in rectangles], axis=0)
        if not (np.all(points >= 0) and np.all(points <= size - 1)):
            raise ObserverError(
                "the shape predictor put the eyes or nose outside the network observer's render"
            )
        chip = self._chip(image, box, points)
        descriptor = np.array(self._network.compute_face_descriptor(chip), np.float64)
        interocular = np.linalg.norm(np.subtract(*[landmarks[list(eye)].mean(axis=0) for eye in EYES]))
        fit = float(
            np.linalg.norm(points - landmarks[list(FIVE_POINT_LANDMARKS)], axis=1).mean() / interocular
        )
        return {
            "box": box,
            "landmarks": landmarks,
            "points": points,
            "chip": chip,
            "fit": fit,
            "descriptor": descriptor,
        }

    @staticmethod
    def _rectangles(box: np.ndarray) -> list[np.ndarray]:
        centre, half = (box[:2] + box[2:]) / 2, (box[2:] - box[:2]) / 2
        return [
            np.r_[centre + (dx, dy) - size * half, centre + (dx, dy) + size * half]
            for dx in STEADY_SHIFTS
            for dy in STEADY_SHIFTS
            for size in STEADY_SIZES
        ]

    def _predicted(self, image: np.ndarray, box: np.ndarray) -> np.ndarray:
        shape = self._predictor(image, self._dlib.rectangle(*(round(v) for v in box)))
        return np.array([[shape.part(i).x, shape.part(i).y] for i in range(shape.num_parts)], np.float64)

    def _chip(self, image: np.ndarray, box: np.ndarray, points: np.ndarray) -> np.ndarray:
        dlib = self._dlib
        if not self.steady:  # integer points: dlib's own chip
            shape = dlib.full_object_detection(
                dlib.rectangle(*(round(v) for v in box)), [dlib.point(round(x), round(y)) for x, y in points]
            )
            return np.asarray(dlib.get_face_chip(image, shape, size=CHIP_SIZE, padding=CHIP_PADDING))
        scaled = dlib.full_object_detection(
            dlib.rectangle(*(round(v * SUBPIXEL) for v in box)),
            [dlib.point(round(x * SUBPIXEL), round(y * SUBPIXEL)) for x, y in points],
        )
        details = dlib.get_face_chip_details(scaled, size=CHIP_SIZE, padding=CHIP_PADDING)
        corners = details.rect
        rectangle = dlib.drectangle(
            *(v / SUBPIXEL for v in (corners.left(), corners.top(), corners.right(), corners.bottom()))
        )
        chip = dlib.chip_details(rectangle, dlib.chip_dims(CHIP_SIZE, CHIP_SIZE), details.angle)
        return np.asarray(dlib.extract_image_chip(image, chip))

    def descriptor(self, vertices: np.ndarray, texture: np.ndarray | None = None) -> np.ndarray:
        """The 128-d descriptor (128,) float64 of one face (grey, or with its texture)."""
        return self.look(vertices, texture)["descriptor"]

    def descriptors(self, vertices: np.ndarray, textures=None) -> np.ndarray:
        """Descriptors (N, 128) float64 of faces (N, n, 3), grey, or textured with ``textures``
        ((N, F, F, 3) uint8 or a sequence of N textures). The same faces give the same
        descriptors, bit for bit.

        Raises
        ------
        ObserverError
            A face's landmarks, or the points the predictor finds, fall outside the render.
        """
        vertices = np.asarray(vertices, np.float64)
        if vertices.ndim != 3:
            raise ParameterError(f"descriptors takes a batch of faces (N, n, 3), got {vertices.shape}")
        if textures is not None and len(textures) != len(vertices):
            raise ParameterError(f"{len(vertices)} faces but {len(textures)} textures")
        out = np.empty((len(vertices), 128))
        for index, face in enumerate(vertices):
            out[index] = self.descriptor(face, None if textures is None else textures[index])
        return out

    def seconds_per_face(self) -> dict:
        """Mean seconds per face so far: ``render``, ``descriptor`` and their ``total``."""
        count = max(self.timings["faces"], 1)
        render, descriptor = self.timings["render"] / count, self.timings["descriptor"] / count
        return {"render": render, "descriptor": descriptor, "total": render + descriptor}

    def describe(self) -> dict:
        """The observer's definition as plain data (for the report)."""
        import dlib

        fit = np.asarray(self.fit)
        return {
            "network": "dlib face_recognition_model_v1 (dlib_face_recognition_resnet_model_v1.dat), "
            "128-d descriptors; the pick is the nearest (Euclidean) descriptor, ties at random",
            "dlib": dlib.__version__,
            "alignment": (
                f"{SHAPE_PREDICTOR} run from {len(STEADY_SHIFTS) ** 2 * len(STEADY_SIZES)} rectangles "
                f"(shifts {list(STEADY_SHIFTS)} px, sizes {list(STEADY_SIZES)}) around the rectangle of the "
                f"projected landmarks (no detector), the chip cut at their mean points to sub-pixel "
                f"precision, size {CHIP_SIZE}, padding {CHIP_PADDING}"
                if self.steady
                else f"{SHAPE_PREDICTOR} in the rectangle of the projected landmarks "
                f"(no detector), dlib.get_face_chip size {CHIP_SIZE}, padding {CHIP_PADDING}"
            ),
            "render": {
                "image_size": self.image_size,
                "camera": f"perspective, {VIEW_ANGLE:g} degree view, {CAMERA_DISTANCE:g} cm in front of the "
                "reference landmarks' centroid along +Z, Y up; the same for every face",
                "light": f"one directional light from {list(LIGHT_DIRECTION)}",
                "material": {"grey": list(GREY), **MATERIAL},
                "background": list(BACKGROUND),
                "anti_aliasing": False,
            },
            "detector_box": DETECTOR_BOX,
            "five_point_fit": None
            if not len(fit)
            else {"unit": "inter-ocular distance", "median": float(np.median(fit)), "max": float(fit.max())},
            "seconds_per_face": self.seconds_per_face(),
            "faces_described": self.timings["faces"],
        }


def _owned_texture(size: int):
    """A VTK texture reading a (size, size, 3) uint8 buffer of ours (bottom-up rows, as VTK
    wants), so a new face's texture is one copy; filtered and mipmapped (the face is shown at a
    sixth of the texture's size)."""
    from vtkmodules.util.numpy_support import numpy_to_vtk
    from vtkmodules.vtkCommonDataModel import vtkImageData
    from vtkmodules.vtkRenderingCore import vtkTexture

    buffer = np.zeros((size, size, 3), np.uint8)
    array = numpy_to_vtk(buffer.reshape(-1, 3), deep=0)
    image = vtkImageData()
    image.SetDimensions(size, size, 1)
    image.GetPointData().SetScalars(array)
    texture = vtkTexture()
    texture.SetInputData(image)
    texture.InterpolateOn()
    texture.MipmapOn()
    return buffer, image, array, texture
