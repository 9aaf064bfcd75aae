"""A photo projected into the reference UV layout, the rest filled without seams.

Every texel of the 1024² layout near the landmarks (``REGION_CM``) is placed on the fitted face in
the camera's frame (through its triangle and barycentric coordinates) and projected into the photo.
It takes the photo's colour where the surface faces the camera (``FACING``) and is not hidden
(a depth buffer of the fitted face, drawn at the photo's scale); else, where its mirror partner
(the texel's point on the reflected side of the face, ``mirror`` in ``assets/photo_fit.npz``) is
seen, the photo's colour there. Both weights are soft (the facing angle through a smoothstep, the
seen mask blurred), so no edge of either shows. What neither covers (the sides and back of the
face, the neck, the region far from the landmarks) is the average generated skin (``facecore.skin``)
plus the photo's colour difference to it, carried out from where the photo is seen by normalised
convolution at several scales: a membrane-like fill whose colour meets the photo's at every edge.
"""

from __future__ import annotations

import functools

import numba
import numpy as np

from .gradients import VertexNormals
from .reference import load_reference
from .uvlayout import TEXTURE_SIZE, _interpolate, full_map, upsample

FACING = (0.2, 0.55)
"""cos of the angle between a surface's normal and the way to the camera: below the first the
photo is not used there, above the second fully (the photo's colour at grazing angles is smeared
and mixed with the background)."""
REGION_CM = (1.0, 2.5)
"""Distance from the nearest landmark on the reference face, cm: within the first the photo is
used, beyond the second not (the fit is a guess there, and the photo shows hair or background)."""
DEPTH_TOLERANCE_CM = 0.4
"""How far behind the depth buffer's surface a texel may lie and still be seen."""
BUFFER_SIDE = 384
"""Longest side, pixels, the depth buffer is drawn at (coarser than a large photo's face)."""
SEEN_BLUR = 3.0
"""Blur, in texels, of the seen masks (soft edges where the nose hides the cheek)."""
FILL_SIZE = 128
FILL_SCALES = (1.0, 2.0, 4.0, 8.0, 16.0, 32.0)
"""Gaussian widths, in texels of the FILL_SIZE² grid, of the fill's normalised convolutions."""


@numba.njit(cache=True)
def _depth_buffer(points, faces, width, height, buffer):
    for t in range(faces.shape[0]):
        a, b, c = faces[t, 0], faces[t, 1], faces[t, 2]
        x0, y0, z0 = points[a, 0], points[a, 1], points[a, 2]
        x1, y1, z1 = points[b, 0], points[b, 1], points[b, 2]
        x2, y2, z2 = points[c, 0], points[c, 1], points[c, 2]
        det = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if det == 0.0:
            continue
        col_lo = max(0, int(np.floor(min(x0, x1, x2))))
        col_hi = min(width - 1, int(np.ceil(max(x0, x1, x2))))
        row_lo = max(0, int(np.floor(min(y0, y1, y2))))
        row_hi = min(height - 1, int(np.ceil(max(y0, y1, y2))))
        for row in range(row_lo, row_hi + 1):
            for col in range(col_lo, col_hi + 1):
                px, py = col + 0.5, row + 0.5
                b1 = ((px - x0) * (y2 - y0) - (x2 - x0) * (py - y0)) / det
                b2 = ((x1 - x0) * (py - y0) - (px - x0) * (y1 - y0)) / det
                b0 = 1.0 - b1 - b2
                if b0 >= -1e-6 and b1 >= -1e-6 and b2 >= -1e-6:
                    z = b0 * z0 + b1 * z1 + b2 * z2
                    if z < buffer[row, col]:
                        buffer[row, col] = z


def _smoothstep(edge0: float, edge1: float, x: np.ndarray) -> np.ndarray:
    t = np.clip((x - edge0) / (edge1 - edge0), 0.0, 1.0)
    return t * t * (3 - 2 * t)


@functools.cache
def _texel_region() -> tuple[np.ndarray, np.ndarray]:
    """The masked texels near the landmarks (their indices into the layout's masked texels) and
    the weight of the photo at each, from the reference face."""
    from scipy.spatial import cKDTree

    from .photo import landmark_model

    reference = load_reference()
    model = landmark_model()
    distance, _ = cKDTree(model.mean).query(reference.vertices)
    weight = _smoothstep(REGION_CM[1], REGION_CM[0], distance)
    layout = full_map()
    at_texels = layout.interpolate(weight[:, None])[:, 0]
    active = np.flatnonzero(at_texels > 0)
    return active, at_texels[active]


@functools.cache
def _normals() -> VertexNormals:
    reference = load_reference()
    return VertexNormals(reference.faces, reference.n_vertices)


@numba.njit(cache=True)
def _bilinear(image, pixels, out):
    height, width = image.shape[0], image.shape[1]
    for k in range(pixels.shape[0]):
        x = min(max(pixels[k, 0] - 0.5, 0.0), width - 1.0)
        y = min(max(pixels[k, 1] - 0.5, 0.0), height - 1.0)
        x0, y0 = int(x), int(y)
        x1, y1 = min(x0 + 1, width - 1), min(y0 + 1, height - 1)
        fx, fy = x - x0, y - y0
        for c in range(3):
            top = image[y0, x0, c] + fx * (image[y0, x1, c] - image[y0, x0, c])
            bottom = image[y1, x0, c] + fx * (image[y1, x1, c] - image[y1, x0, c])
            out[k, c] = top + fy * (bottom - top)


def _sample(image: np.ndarray, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear samples (k, 3) float32 of an (H, W, 3) image at pixel positions (k, 2), and
    whether each position is inside it."""
    height, width = image.shape[:2]
    inside = (pixels[:, 0] >= 0) & (pixels[:, 0] <= width) & (pixels[:, 1] >= 0) & (pixels[:, 1] <= height)
    colours = np.empty((len(pixels), 3), np.float32)
    _bilinear(image, np.ascontiguousarray(pixels), colours)
    return colours, inside


def _seen(points, normals, camera, buffer, buffer_scale) -> np.ndarray:
    """How much each point (k, 3, camera frame) with its normal is seen: facing × not hidden."""
    distance = np.linalg.norm(points, axis=1)
    facing = _smoothstep(FACING[0], FACING[1], -np.einsum("kd,kd->k", normals, points) / distance)
    pixels = camera.focal * points[:, :2] / points[:, 2:3] + camera.centre
    rows = np.clip((pixels[:, 1] * buffer_scale).astype(np.int64), 0, buffer.shape[0] - 1)
    cols = np.clip((pixels[:, 0] * buffer_scale).astype(np.int64), 0, buffer.shape[1] - 1)
    visible = points[:, 2] <= buffer[rows, cols] + DEPTH_TOLERANCE_CM
    return facing * visible, pixels


def _blurred(values: np.ndarray, texels: np.ndarray, sigma: float) -> np.ndarray:
    import scipy.ndimage as ndi

    image = np.zeros(TEXTURE_SIZE * TEXTURE_SIZE, np.float32)
    image[texels] = values
    return ndi.gaussian_filter(image.reshape(TEXTURE_SIZE, TEXTURE_SIZE), sigma, truncate=2.5).ravel()[texels]


@functools.cache
def _fill_blocks() -> np.ndarray:
    """The FILL_SIZE² block each region texel falls in."""
    texels = full_map().texels[_texel_region()[0]]
    block = TEXTURE_SIZE // FILL_SIZE
    return (texels // TEXTURE_SIZE // block) * FILL_SIZE + (texels % TEXTURE_SIZE) // block


@functools.cache
def _skin(model) -> np.ndarray:
    """The model's average skin upsampled to (1024², 3) float32 (once per model)."""
    return np.stack(
        [upsample(model.skin[..., c].astype(np.float32), TEXTURE_SIZE) for c in range(3)], axis=2
    ).reshape(-1, 3)


def _fill_offset(difference: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """The photo's colour difference to the average skin (k, 3) at the region's texels, weighted
    by how much each is seen (k,), carried everywhere: (1024², 3) float32."""
    import scipy.ndimage as ndi

    blocks = _fill_blocks()
    count = FILL_SIZE * FILL_SIZE
    w = np.bincount(blocks, weight, count).reshape(FILL_SIZE, FILL_SIZE)
    wd = [
        np.bincount(blocks, weight * difference[:, c], count).reshape(FILL_SIZE, FILL_SIZE) for c in range(3)
    ]
    numerator = [np.zeros_like(w) for _ in range(3)]
    denominator = np.zeros_like(w)
    for sigma in FILL_SCALES:  # a few scales: the finest decide near the photo, the coarsest far from it
        for c in range(3):
            numerator[c] += ndi.gaussian_filter(wd[c], sigma, mode="nearest")
        denominator += ndi.gaussian_filter(w, sigma, mode="nearest")
    if denominator.max() <= 1e-9:
        return np.zeros((TEXTURE_SIZE * TEXTURE_SIZE, 3), np.float32)
    offset = [(n / np.maximum(denominator, 1e-9)).astype(np.float32) for n in numerator]
    return np.stack([upsample(o, TEXTURE_SIZE) for o in offset], axis=2).reshape(-1, 3)


def photo_texture(image: np.ndarray, vertices: np.ndarray, camera, model) -> np.ndarray:
    """The photo's colours on a fitted face, as a 1024² texture in the reference UV layout.

    Parameters
    ----------
    image : (H, W, 3) uint8
    vertices : (9409, 3) float64
        The fitted face, canonical frame.
    camera : photo.Camera
        Its fitted pose and camera.
    model : photo.LandmarkModel
        For the mirror partners and the average skin.

    Returns
    -------
    texture : (1024, 1024, 3) uint8
    """
    reference = load_reference()
    layout = full_map()
    posed = camera.to_camera(vertices)
    normals = _normals()(vertices) @ camera.rotation.T

    pixels = camera.focal * posed[:, :2] / posed[:, 2:3] + camera.centre
    low, high = pixels.min(axis=0), pixels.max(axis=0)
    buffer_scale = min(1.0, BUFFER_SIDE / max(float((high - low).max()), 1.0))
    height, width = image.shape[:2]
    buffer = np.full((int(np.ceil(height * buffer_scale)), int(np.ceil(width * buffer_scale))), np.inf)
    scaled = np.c_[pixels * buffer_scale, posed[:, 2]]
    _depth_buffer(scaled, np.asarray(reference.faces, np.int64), buffer.shape[1], buffer.shape[0], buffer)

    active, region = _texel_region()
    bary = np.ascontiguousarray(layout.bary[active])
    corners = np.ascontiguousarray(layout.corners[active])
    texels = layout.texels[active]
    photo = np.ascontiguousarray(image, np.float32)
    colours, weights = [], []
    for partner in (np.arange(len(vertices)), model.mirror):  # the texel's own point, then its mirror
        points = _interpolate(bary, corners, np.ascontiguousarray(posed[partner]))
        point_normals = _interpolate(bary, corners, np.ascontiguousarray(normals[partner]))
        seen, where = _seen(points, point_normals, camera, buffer, buffer_scale)
        colour, inside = _sample(photo, where)
        seen = np.where(inside, seen, 0.0).astype(np.float32)
        # blurred, then never above what it was: soft edges inside the seen part, none outside it
        weights.append(np.minimum(seen, _blurred(seen, texels, SEEN_BLUR)) * region)
        colours.append(colour)
    own, mirrored = weights
    observed_weight = own + (1 - own) * mirrored
    observed = (own[:, None] * colours[0] + ((1 - own) * mirrored)[:, None] * colours[1]) / np.maximum(
        observed_weight, 1e-6
    )[:, None]

    fill = _skin(model) + _fill_offset(observed - _skin(model)[texels], observed_weight)
    fill[texels] = observed_weight[:, None] * observed + (1 - observed_weight)[:, None] * fill[texels]
    return np.clip(np.round(fill), 0, 255).astype(np.uint8).reshape(TEXTURE_SIZE, TEXTURE_SIZE, 3)
