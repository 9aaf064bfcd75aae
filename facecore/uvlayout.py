"""The reference UV layout as texels: which triangle each texel centre hits, resampling between
resolutions and layouts, and padding outside the layout.

Textures live in the reference UV layout (UV tile [0, 1]², image row 0 at v = 1), 1024² sRGB;
the texture space (``texture``) works on the same layout at a coarser working resolution.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numba
import numpy as np

TEXTURE_SIZE = 1024


@numba.njit(cache=True)
def _rasterise(pixel_uv, faces, size, triangle, bary):
    for t in range(faces.shape[0]):
        x0, y0 = pixel_uv[faces[t, 0], 0], pixel_uv[faces[t, 0], 1]
        x1, y1 = pixel_uv[faces[t, 1], 0], pixel_uv[faces[t, 1], 1]
        x2, y2 = pixel_uv[faces[t, 2], 0], pixel_uv[faces[t, 2], 1]
        det = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if det == 0.0:
            continue
        col_lo = max(0, int(np.floor(min(x0, x1, x2))))
        col_hi = min(size - 1, int(np.ceil(max(x0, x1, x2))))
        row_lo = max(0, int(np.floor(min(y0, y1, y2))))
        row_hi = min(size - 1, int(np.ceil(max(y0, y1, y2))))
        for row in range(row_lo, row_hi + 1):
            for col in range(col_lo, col_hi + 1):
                b1 = ((col - x0) * (y2 - y0) - (x2 - x0) * (row - y0)) / det
                b2 = ((x1 - x0) * (row - y0) - (col - x0) * (y1 - y0)) / det
                b0 = 1.0 - b1 - b2
                if b0 >= -1e-9 and b1 >= -1e-9 and b2 >= -1e-9 and triangle[row, col] < 0:
                    triangle[row, col] = t
                    bary[row, col, 0] = b0
                    bary[row, col, 1] = b1
                    bary[row, col, 2] = b2


@numba.njit(cache=True)
def _interpolate(bary, corners, values):
    # The sums of an einsum over the three corners, in the same order, without its (M, 3, C)
    # gather of the corner values: measured 6× faster, and equal to it bit for bit.
    out = np.empty((bary.shape[0], values.shape[1]))
    for m in range(bary.shape[0]):
        a, b, c = corners[m, 0], corners[m, 1], corners[m, 2]
        for k in range(values.shape[1]):
            out[m, k] = bary[m, 0] * values[a, k] + bary[m, 1] * values[b, k] + bary[m, 2] * values[c, k]
    return out


@dataclass(frozen=True, eq=False)
class TexelMap:
    """Which triangle, at which barycentric coordinates, each texel centre of the UV layout hits.

    Attributes
    ----------
    size : int
        The image is ``size × size``.
    mask : (size, size) bool
        Texels inside the layout.
    texels : (M,) int64
        Flat indices of the masked texels, row-major.
    triangles : (M,) int64
    bary : (M, 3) float64
    faces : (T, 3) int64
    """

    size: int
    mask: np.ndarray
    texels: np.ndarray
    triangles: np.ndarray
    bary: np.ndarray
    faces: np.ndarray

    @classmethod
    def of(cls, uv: np.ndarray, faces: np.ndarray, size: int) -> TexelMap:
        """Rasterise a UV layout (n, 2) with triangles (T, 3) at ``size × size``."""
        pixel_uv = np.empty_like(np.asarray(uv, np.float64))
        pixel_uv[:, 0] = uv[:, 0] * size - 0.5
        pixel_uv[:, 1] = (1.0 - uv[:, 1]) * size - 0.5
        triangle = np.full((size, size), -1, np.int64)
        bary = np.zeros((size, size, 3))
        _rasterise(pixel_uv, np.asarray(faces, np.int64), size, triangle, bary)
        mask = triangle >= 0
        texels = np.flatnonzero(mask)
        return cls(size, mask, texels, triangle.ravel()[texels], bary.reshape(-1, 3)[texels], faces)

    @property
    def count(self) -> int:
        return len(self.texels)

    @functools.cached_property
    def corners(self) -> np.ndarray:
        """The vertex indices (M, 3) of each masked texel's triangle."""
        return np.ascontiguousarray(np.asarray(self.faces, np.int64)[self.triangles])

    def interpolate(self, values: np.ndarray) -> np.ndarray:
        """Per-vertex values (n, C) at every masked texel, (M, C) float64."""
        return _interpolate(self.bary, self.corners, np.ascontiguousarray(values, np.float64))

    def to_image(self, values: np.ndarray, fill=0.0) -> np.ndarray:
        """Masked texel values (M, C) as an image (size, size, C), ``fill`` outside the mask."""
        values = np.asarray(values)
        image = np.empty((self.size * self.size,) + values.shape[1:], values.dtype)
        image[...] = fill
        image[self.texels] = values
        return image.reshape((self.size, self.size) + values.shape[1:])


def pad_outside(image: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Fill texels outside ``mask`` with the nearest texel inside it, so filtering at UV borders
    and seams never picks up the background."""
    import scipy.ndimage as ndi  # here: a start on the demo faces pads nothing, and it costs 0.15 s

    _, (rows, cols) = ndi.distance_transform_edt(~mask, return_indices=True)
    return image[rows, cols]


def resize_texture(image: np.ndarray, size: int) -> np.ndarray:
    """An RGB image resized to ``size × size`` by area averaging (down) or bilinear (up)."""
    if image.shape[:2] == (size, size):
        return np.asarray(image)
    from skimage.transform import resize  # after the common case: its import costs 0.14 s

    scaled = resize(image, (size, size), order=1, anti_aliasing=image.shape[0] > size, preserve_range=True)
    return np.clip(np.round(scaled), 0, 255).astype(np.uint8)


def downsample(channel: np.ndarray, size: int) -> np.ndarray:
    """A (S, S) channel block-averaged to (size, size); S must be a multiple of size."""
    factor = channel.shape[0] // size
    return channel.reshape(size, factor, size, factor).mean(axis=(1, 3))


@functools.lru_cache(maxsize=4)
def bilinear_taps(full: int, work: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each full-resolution index: the two working-resolution neighbours and the weight of the second."""
    position = (np.arange(full) + 0.5) * (work / full) - 0.5
    low = np.floor(position).astype(np.int64)
    weight = np.where(low < 0, 0.0, np.where(low >= work - 1, 0.0, position - low))
    return np.clip(low, 0, work - 1), np.clip(low + 1, 0, work - 1), weight.astype(np.float32)


def upsample(image: np.ndarray, size: int = TEXTURE_SIZE) -> np.ndarray:
    """A (W, W) channel bilinearly upsampled to (size, size), with the taps the synthesis uses."""
    lo, hi, frac = bilinear_taps(size, image.shape[0])
    rows = image[lo] + frac[:, None] * (image[hi] - image[lo])
    return rows[:, lo] + frac[None, :] * (rows[:, hi] - rows[:, lo])


@functools.lru_cache(maxsize=1)
def full_map() -> TexelMap:
    """The reference UV layout at full texture resolution (rasterised once per process)."""
    from .reference import load_reference

    reference = load_reference()
    return TexelMap.of(reference.uv, reference.faces, TEXTURE_SIZE)


def reference_layout_texture(face, reference) -> np.ndarray | None:
    """A reference-topology face's colour as a 1024² sRGB texture in the reference UV layout.

    From its image texture (resampled through its own UVs when they differ from the
    reference's) or from its vertex colours; ``None`` for a face with neither.
    """
    if face.texture is not None and face.uv is not None and np.allclose(face.uv, reference.uv, atol=1e-6):
        return resize_texture(face.texture[..., :3], TEXTURE_SIZE)
    layout = full_map()
    if face.texture is not None and face.uv is not None:
        import scipy.ndimage as ndi

        uv = layout.interpolate(face.uv)
        height, width = face.texture.shape[:2]
        rows = (1.0 - uv[:, 1]) * height - 0.5
        cols = uv[:, 0] * width - 0.5
        sampled = np.stack(
            [
                ndi.map_coordinates(
                    face.texture[..., c].astype(np.float32), [rows, cols], order=1, mode="nearest"
                )
                for c in range(3)
            ],
            axis=1,
        )
        colours = np.clip(np.round(sampled), 0, 255).astype(np.uint8)
    elif face.vertex_colors is not None:
        colours = np.clip(np.round(layout.interpolate(face.vertex_colors[:, :3])), 0, 255).astype(np.uint8)
    else:
        return None
    return pad_outside(layout.to_image(colours), layout.mask)


def bilinear_taps_at(uv: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """The 4 texels (flat indices) and weights that bilinearly sample a size² image at each UV.

    Parameters
    ----------
    uv : (M, 2) float64
    size : int

    Returns
    -------
    indices : (M, 4) int64
    weights : (M, 4) float32
    """
    x = np.clip(uv[:, 0] * size - 0.5, 0, size - 1)
    y = np.clip((1.0 - uv[:, 1]) * size - 0.5, 0, size - 1)
    x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    x1, y1 = np.minimum(x0 + 1, size - 1), np.minimum(y0 + 1, size - 1)
    fx, fy = x - x0, y - y0
    indices = np.stack([y0 * size + x0, y0 * size + x1, y1 * size + x0, y1 * size + x1], axis=1)
    weights = np.stack([(1 - fy) * (1 - fx), (1 - fy) * fx, fy * (1 - fx), fy * fx], axis=1)
    return indices, weights.astype(np.float32)
