"""Faces and their 468 dense landmarks in a photograph, offline: MediaPipe's models through LiteRT.

The models are MediaPipe's (Apache-2.0), shipped in ``assets/mediapipe`` (their source and licence
in ``assets/mediapipe/SOURCE.md``): the full-range BlazeFace detector
(``face_detection_full_range.tflite``, faces from about 2 % of the picture up) and the face mesh
landmarker (``face_landmark.tflite``, 468 points with a depth). They run on the CPU through
``ai-edge-litert``'s interpreter (the ``photo`` extra); nothing is fetched at run time. What the
MediaPipe graphs do around the networks (anchors, box decoding, weighted suppression, the rotated
crop from the eyes, the second crop from the first landmarks) is done here in numpy, after the
graphs ``face_detection_full_range.pbtxt`` and ``face_landmark_front_cpu.pbtxt``.

Image coordinates are pixels, x right and y down, pixel centres at integers + 0.5 (x = 0 is the
left edge of the first column).
"""

from __future__ import annotations

import functools
import io
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import DependencyError, InputError

INSTALL_HINT = 'pip install "embody[photo]"'
DETECTOR = "mediapipe/face_detection_full_range.tflite"
LANDMARKER = "mediapipe/face_landmark.tflite"
DETECTOR_SIZE = 192
LANDMARKER_SIZE = 192
MIN_DETECTION_SCORE = 0.6
"""The full-range graph's threshold on the detector's score."""
SUPPRESSION_OVERLAP = 0.3
"""Intersection over union above which two detections are one face (the graph's weighted NMS)."""
MIN_FACE_PIXELS = 80
"""Least width of a face's detected box, in the photo's own pixels: below it the texture would be
a blur and the landmarks a guess."""
MIN_PRESENCE = 0.5
"""Least face-presence probability the landmarker gives its crop."""
MAX_SIDE = 2048
"""Longest side a photo is worked at; a larger one is downscaled first (the face's landmarks need
no more, and a 50-megapixel phone picture would cost seconds to resample)."""
MAX_PIXELS = 150_000_000
"""Most pixels an image file may declare; beyond it the file is refused before it is decoded
(below Pillow's own decompression-bomb limit, so the message is ours)."""
ROI_SCALE = 1.5
"""The landmarker's crop side as a multiple of the face box's longer side (the graph's)."""
RIGHT_EYE, LEFT_EYE = 0, 1
"""Detector keypoints of the subject's right eye (image left) and left eye."""
MESH_RIGHT_EYE, MESH_LEFT_EYE = 33, 263
"""Mesh landmarks the second crop is levelled by (outer eye corners, as the graph's)."""
FEATURE_TENSORS = ("p_re_lu_6", "p_re_lu_9")
"""The landmarker's inner activation maps (48² × 32 and 24² × 64, after its second and third
stages) that ``facecore.photo``'s learnt regression reads instead of the landmarks: they keep
shape the landmarks lose (those lean towards the landmarker's mean face)."""
FEATURE_CELLS = 6
"""Each feature map is average-pooled to this many cells a side (6² × (32 + 64): 3,456 features)."""


class PhotoError(InputError):
    """A photograph cannot be used: unreadable, not an image, no face in it, or the face too small."""


@dataclass(frozen=True)
class Detection:
    """One face the detector found.

    Attributes
    ----------
    box : (4,) float64
        left, top, right, bottom in image pixels.
    keypoints : (6, 2) float64
        Right eye, left eye, nose tip, mouth, right ear tragion, left ear tragion (image pixels).
    score : float
    """

    box: np.ndarray
    keypoints: np.ndarray
    score: float

    @property
    def width(self) -> float:
        return float(self.box[2] - self.box[0])


def read_image(image, name: str | os.PathLike | None = None) -> tuple[np.ndarray, tuple[int, int]]:
    """A photograph as (H, W, 3) uint8 sRGB, from a path, bytes or an array, with its own size.

    Alpha is dropped, grey is spread to three channels, EXIF orientation is applied, and a photo
    whose longer side exceeds ``MAX_SIDE`` is downscaled to it (area-averaged).

    Returns
    -------
    image : (H, W, 3) uint8
    size : (width, height) of the photo as given, before any downscaling

    Raises
    ------
    PhotoError
        The file is missing, empty, not an image, truncated, or declares more than ``MAX_PIXELS``.
    """
    from PIL import Image, ImageOps, UnidentifiedImageError

    if isinstance(image, np.ndarray):
        array = np.asarray(image)
        if array.ndim == 2:
            array = np.repeat(array[..., None], 3, axis=2)
        if array.ndim != 3 or array.shape[2] not in (3, 4) or min(array.shape[:2]) < 1:
            raise PhotoError(f"an image is (H, W, 3) or (H, W, 4); got {array.shape}", name)
        if array.dtype != np.uint8:
            if not np.isfinite(array).all():
                raise PhotoError("the image has non-finite values", name)
            scale = 255.0 if array.dtype.kind == "f" and array.max() <= 1.0 else 1.0
            array = np.clip(np.round(array * scale), 0, 255).astype(np.uint8)
        array = array[..., :3]
        size = (array.shape[1], array.shape[0])
        if max(array.shape[:2]) <= MAX_SIDE:
            return np.ascontiguousarray(array), size
        picture = Image.fromarray(np.ascontiguousarray(array))
    else:
        path = Path(image) if not isinstance(image, bytes) else None
        label = name if name is not None else path
        if path is not None:
            if not path.is_file():
                raise PhotoError("file not found" if not path.exists() else "is not a file", path)
            if path.stat().st_size == 0:
                raise PhotoError("the file is empty", path)
        try:
            picture = Image.open(path if path is not None else io.BytesIO(image))
            if picture.width * picture.height > MAX_PIXELS:
                raise PhotoError(
                    f"the image declares {picture.width} × {picture.height} pixels; at most "
                    f"{MAX_PIXELS // 1_000_000} megapixels are read",
                    label,
                )
            size = picture.size
            # JPEG decodes at 1/2, 1/4 or 1/8 for a fraction of the time when that is still large enough.
            picture.draft("RGB", (MAX_SIDE, MAX_SIDE))
            drafted = picture.size
            picture = ImageOps.exif_transpose(picture)
            if picture.size != drafted:  # turned a quarter by its EXIF orientation
                size = size[::-1]
            picture = picture.convert("RGB")
        except PhotoError:
            raise
        except (UnidentifiedImageError, Image.DecompressionBombError):
            raise PhotoError("is not an image embody can read (PNG, JPEG, WebP, TIFF, BMP…)", label) from None
        except (OSError, ValueError, SyntaxError) as error:
            raise PhotoError(f"the image is corrupt or truncated ({error})", label) from None
        if max(picture.size) <= MAX_SIDE:
            return np.asarray(picture), size
    factor = MAX_SIDE / max(picture.size)
    shape = (max(1, round(picture.width * factor)), max(1, round(picture.height * factor)))
    return np.asarray(picture.convert("RGB").resize(shape, Image.Resampling.BOX)), size


def _interpreter_class():
    try:
        from ai_edge_litert.interpreter import Interpreter
    except ImportError:
        raise DependencyError(
            f"reading a face from a photo needs LiteRT (the photo extra): {INSTALL_HINT}"
        ) from None
    return Interpreter


def _with_outputs(content: bytes, names: tuple[str, ...]) -> bytes:
    """A TFLite model (flatbuffer bytes) with the tensors ``names`` added to its outputs, after its
    own: the interpreter keeps no intermediate tensor otherwise (its delegate fuses them away),
    and the network is run once for both."""
    import flatbuffers
    from ai_edge_litert import schema_py_generated as schema

    model = schema.ModelT.InitFromPackedBuf(bytearray(content), 0)
    graph = model.subgraphs[0]
    index = {tensor.name.decode(): k for k, tensor in enumerate(graph.tensors)}
    graph.outputs = [*graph.outputs, *(index[name] for name in names)]
    builder = flatbuffers.Builder(len(content) + 1024)
    builder.Finish(model.Pack(builder), file_identifier=b"TFL3")
    return bytes(builder.Output())


class _Network:
    """One TFLite model with its input and output tensors (one thread: two run side by side in
    the crowd's processes, and a 192² network gains little from a second core), and any of its
    inner tensors named in ``extra`` as further outputs."""

    def __init__(self, asset: str, extra: tuple[str, ...] = ()):
        from .reference import asset_path

        interpreter_class = _interpreter_class()
        content = asset_path(asset).read_bytes()
        if extra:
            content = _with_outputs(content, extra)
        self.interpreter = interpreter_class(model_content=content, num_threads=1)
        self.interpreter.allocate_tensors()
        self.input = self.interpreter.get_input_details()[0]["index"]
        self.outputs = [d["index"] for d in self.interpreter.get_output_details()]

    def __call__(self, tensor: np.ndarray) -> list[np.ndarray]:
        self.interpreter.set_tensor(self.input, tensor[None].astype(np.float32))
        self.interpreter.invoke()
        return [self.interpreter.get_tensor(i)[0] for i in self.outputs]


@functools.cache
def _networks() -> tuple[_Network, _Network]:
    return _Network(DETECTOR), _Network(LANDMARKER, FEATURE_TENSORS)


@functools.cache
def _anchors() -> np.ndarray:
    """The full-range detector's anchor centres (2304, 2), one per cell of its 48² grid (stride 4)."""
    cells = DETECTOR_SIZE // 4
    centre = (np.arange(cells) + 0.5) / cells
    y, x = np.meshgrid(centre, centre, indexing="ij")
    return np.stack([x.ravel(), y.ravel()], axis=1)


def _letterbox(image: np.ndarray, size: int) -> tuple[np.ndarray, float, np.ndarray]:
    """The image fitted into a size² square (aspect kept, black bars), [0, 1] float32, with the
    scale and offset that map its pixels back: ``image = (square - offset) / scale``."""
    from PIL import Image

    height, width = image.shape[:2]
    scale = size / max(height, width)
    shape = (max(1, round(width * scale)), max(1, round(height * scale)))
    resized = np.asarray(Image.fromarray(image).resize(shape, Image.Resampling.BILINEAR, reducing_gap=2.0))
    square = np.zeros((size, size, 3), np.float32)
    offset = np.array([(size - shape[0]) // 2, (size - shape[1]) // 2])
    square[offset[1] : offset[1] + shape[1], offset[0] : offset[0] + shape[0]] = resized / 255.0
    return square, scale, offset.astype(np.float64)


def _overlap(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    left = np.maximum(box[0], boxes[:, 0])
    top = np.maximum(box[1], boxes[:, 1])
    right = np.minimum(box[2], boxes[:, 2])
    bottom = np.minimum(box[3], boxes[:, 3])
    inter = np.clip(right - left, 0, None) * np.clip(bottom - top, 0, None)
    area = lambda b: (b[..., 2] - b[..., 0]) * (b[..., 3] - b[..., 1])  # noqa: E731
    return inter / np.maximum(area(box) + area(boxes) - inter, 1e-12)


def detect_faces(image: np.ndarray) -> list[Detection]:
    """Every face the detector finds in an (H, W, 3) uint8 image, largest first.

    Boxes that overlap by more than ``SUPPRESSION_OVERLAP`` are merged, weighted by score, as
    MediaPipe's weighted non-maximum suppression does.
    """
    detector, _ = _networks()
    square, scale, offset = _letterbox(image, DETECTOR_SIZE)
    raw, logits = detector(square * 2.0 - 1.0)
    scores = 1.0 / (1.0 + np.exp(-np.clip(logits[:, 0], -100, 100)))
    keep = np.flatnonzero(scores >= MIN_DETECTION_SCORE)
    if len(keep) == 0:
        return []
    anchors = _anchors()[keep]
    raw = raw[keep].astype(np.float64) / DETECTOR_SIZE
    centre = anchors + raw[:, :2]
    half = raw[:, 2:4] / 2
    boxes = np.concatenate([centre - half, centre + half], axis=1)
    keypoints = anchors[:, None, :] + raw[:, 4:16].reshape(-1, 6, 2)
    order = list(np.argsort(-scores[keep]))
    found = []
    while order:
        overlaps = _overlap(boxes[order[0]], boxes[order])
        group = [order[i] for i in np.flatnonzero(overlaps > SUPPRESSION_OVERLAP)]
        weights = scores[keep][group][:, None]
        box = (boxes[group] * weights).sum(0) / weights.sum()
        points = (keypoints[group] * weights[:, :, None]).sum(0) / weights.sum()
        order = [i for i in order if i not in group]
        # back from the letterboxed square's [0, 1] to the image's pixels
        to_image = lambda p: (p * DETECTOR_SIZE - offset) / scale  # noqa: E731
        box = np.concatenate([to_image(box[:2]), to_image(box[2:])])
        found.append(Detection(box, to_image(points), float(scores[keep][group].max())))
    return sorted(found, key=lambda d: -d.width)


def _crop(image: np.ndarray, centre: np.ndarray, side: float, angle: float) -> tuple[np.ndarray, np.ndarray]:
    """The rotated square crop the landmarker sees (192², [0, 1] float32) and its 2×3 affine map
    from crop pixels to image pixels."""
    from PIL import Image

    cos, sin = np.cos(angle), np.sin(angle)
    unit = side / LANDMARKER_SIZE
    # image = A @ (crop - size / 2) + centre, with A the rotation by ``angle`` scaled to the side
    linear = unit * np.array([[cos, -sin], [sin, cos]])
    translation = centre - linear @ np.full(2, LANDMARKER_SIZE / 2)
    affine = np.c_[linear, translation]
    # PIL maps output pixel centres (x + 0.5) through ``affine`` on pixel-edge coordinates as we do.
    crop = Image.fromarray(image).transform(
        (LANDMARKER_SIZE, LANDMARKER_SIZE),
        Image.Transform.AFFINE,
        tuple(affine.ravel()),
        resample=Image.Resampling.BILINEAR,
    )
    return np.asarray(crop, np.float32) / 255.0, affine


def _landmarks_in(
    image: np.ndarray, centre: np.ndarray, side: float, angle: float
) -> tuple[np.ndarray, float, np.ndarray]:
    _, landmarker = _networks()
    crop, affine = _crop(image, centre, side, angle)
    raw, presence, *inner = landmarker(crop)
    points = raw.reshape(-1, 3).astype(np.float64)
    xy = points[:, :2] @ affine[:, :2].T + affine[:, 2]
    # depth in the crop's pixels, as x and y are (the network's scale), then in the image's
    depth = points[:, 2] * side / LANDMARKER_SIZE
    probability = float(1.0 / (1.0 + np.exp(-float(presence.ravel()[0]))))
    return np.c_[xy, depth], probability, np.concatenate([_pooled(m) for m in inner])


def _pooled(feature_map: np.ndarray) -> np.ndarray:
    """An (n, n, c) activation map average-pooled to ``FEATURE_CELLS``² cells, flattened (row,
    column, channel order): (FEATURE_CELLS² · c,) float32."""
    size, channels = feature_map.shape[0] // FEATURE_CELLS, feature_map.shape[2]
    cells = feature_map.reshape(FEATURE_CELLS, size, FEATURE_CELLS, size, channels)
    return cells.mean(axis=(1, 3)).ravel()


def _level_angle(right: np.ndarray, left: np.ndarray) -> float:
    return float(np.arctan2(left[1] - right[1], left[0] - right[0]))


def face_landmarks(image: np.ndarray, detection: Detection) -> tuple[np.ndarray, float]:
    """The 468 mesh landmarks (468, 3) float64 of a detected face: x, y in image pixels and a
    relative depth in pixels (larger is farther), with the landmarker's presence probability
    (:func:`face_mesh` without the inner features)."""
    landmarks, presence, _ = face_mesh(image, detection)
    return landmarks, presence


def face_mesh(image: np.ndarray, detection: Detection) -> tuple[np.ndarray, float, np.ndarray]:
    """The 468 mesh landmarks of a detected face, the landmarker's presence probability, and its
    inner features on the same crop.

    The first crop comes from the detection (levelled by the eyes, 1.5 × the box); the second
    from the first pass's landmarks, as the graph tracks a face from frame to frame, which
    centres and levels the face better than the detector's coarse box.

    Returns
    -------
    landmarks : (468, 3) float64
        x, y in image pixels and a relative depth in pixels (larger is farther).
    presence : float
    features : (3456,) float32
        The ``FEATURE_TENSORS`` on the second crop, each pooled (:func:`_pooled`), one after the
        other.
    """
    box, points = detection.box, detection.keypoints
    centre = (box[:2] + box[2:]) / 2
    side = ROI_SCALE * max(box[2] - box[0], box[3] - box[1])
    landmarks, _, _ = _landmarks_in(image, centre, side, _level_angle(points[RIGHT_EYE], points[LEFT_EYE]))
    angle = _level_angle(landmarks[MESH_RIGHT_EYE, :2], landmarks[MESH_LEFT_EYE, :2])
    # the landmarks' bounding box in the levelled frame, as the graph's rect from landmarks
    cos, sin = np.cos(angle), np.sin(angle)
    level = landmarks[:, :2] @ np.array([[cos, -sin], [sin, cos]])
    low, high = level.min(axis=0), level.max(axis=0)
    centre = np.array([[cos, -sin], [sin, cos]]) @ ((low + high) / 2)
    side = ROI_SCALE * float((high - low).max())
    return _landmarks_in(image, centre, side, angle)
