"""The texture space: HSV tone gradients, their PCA with every component integrated once (the
Poisson solve), and the fixed-hue synthesis that keeps a slider update within milliseconds.

The identity is carried by the gradients of the S and V channels against the average human
texture (paper 3.2 and 5.2); H stays the artistic face's. Because the Poisson reconstruction is
linear, each PCA component is integrated once at model build, and an update only adds a few
precomputed images, upsamples the sum and converts to RGB with the hue fixed:

    channel_c = V · (1 − S · k_c(H)),   k_c(H) = clamp(min(m, 4 − m), 0, 1),  m = (n_c + H/60°) mod 6

with n = 5, 3, 1 for R, G, B (``FixedHueSynthesis``). The layout these images live in (texel maps,
resampling, padding) is ``uvlayout``'s.
"""

from __future__ import annotations

import functools
import threading
from dataclasses import dataclass

import numba
import numpy as np
import scipy.sparse as sp
from skimage.color import hsv2rgb, rgb2hsv

from .solve import CholeskyFactor
from .spaces import dot_rows
from .uvlayout import TEXTURE_SIZE, TexelMap, bilinear_taps, downsample, resize_texture

# The workqueue layer aborts the process when two threads launch parallel kernels at once (the
# app prepares faces in a worker thread while the GUI thread updates): they take turns.
_PARALLEL_KERNELS = threading.Lock()

FLAT_SKIN = np.array([222, 184, 160], np.uint8)
"""The flat default colour of a face without a texture."""
POISSON_REGULARISATION = 1e-9
"""ε of the Poisson system DᵀD + εI: small enough to leave the solution's gradients alone, it
fixes the constant of each UV island (to the island's mean of zero for a change)."""


@numba.njit(cache=True)
def _rgb_bytes_to_hsv(rgb, out):
    # float64 without fastmath, as scikit-image computes it: S and V come out bit-identical to
    # rgb2hsv's rounded to float32 (the crowd reads S and V from tables built that way).
    for i in range(rgb.shape[0]):
        r, g, b = rgb[i, 0] / 255.0, rgb[i, 1] / 255.0, rgb[i, 2] / 255.0
        high = max(r, g, b)
        delta = high - min(r, g, b)
        hue = 0.0
        if delta > 0:
            if high == r:
                hue = (g - b) / delta
            elif high == g:
                hue = 2.0 + (b - r) / delta
            else:
                hue = 4.0 + (r - g) / delta
            hue = (hue / 6.0) % 1.0
        out[i, 0] = hue
        out[i, 1] = delta / high if delta > 0 else 0.0
        out[i, 2] = high
    return out


def to_hsv(rgb: np.ndarray) -> np.ndarray:
    """sRGB uint8 (..., 3) to HSV float32 in [0, 1], in scikit-image's convention (``rgb2hsv``).

    A one-pass kernel: ``rgb2hsv`` works in float64 through several temporaries and takes about
    0.35 s per 1024² texture, which is most of the time opening a face.
    """
    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8:
        return rgb2hsv(rgb).astype(np.float32)
    flat = np.ascontiguousarray(rgb[..., :3]).reshape(-1, 3)
    return _rgb_bytes_to_hsv(flat, np.empty(flat.shape, np.float32)).reshape(rgb.shape[:-1] + (3,))


def to_rgb(hsv: np.ndarray) -> np.ndarray:
    """HSV in [0, 1] (..., 3) to sRGB uint8."""
    return np.clip(np.round(hsv2rgb(np.clip(hsv, 0, 1)) * 255), 0, 255).astype(np.uint8)


@numba.njit(cache=True)
def _hue_coefficients(hue, out):
    for i in range(hue.shape[0]):
        sector = hue[i] * np.float32(6.0)
        for c, offset in enumerate((np.float32(5.0), np.float32(3.0), np.float32(1.0))):
            m = offset + sector
            # For hues in [0, 1], m is in [1, 11]: m − 6 is exact there (Sterbenz), as mod is.
            if m >= np.float32(6.0) and m < np.float32(12.0):
                m -= np.float32(6.0)
            elif m < np.float32(0.0) or m >= np.float32(6.0):
                m = np.mod(m, np.float32(6.0))
            out[i, c] = min(max(min(m, np.float32(4.0) - m), np.float32(0.0)), np.float32(1.0))
    return out


def hue_coefficients(hue: np.ndarray) -> np.ndarray:
    """k_c(H) for R, G, B: (..., 3) float32, with each channel = V · (1 − S · k_c).

    One pass in a kernel: numpy's float32 ``mod`` and the temporaries took 0.1 s per 1024² hue,
    paid at every start and every change of the hue control.
    """
    hue = np.asarray(hue, np.float32)
    flat = np.ascontiguousarray(hue).reshape(-1)
    return _hue_coefficients(flat, np.empty((flat.size, 3), np.float32)).reshape(hue.shape + (3,))


def blend_hue(artistic: np.ndarray, human: np.ndarray, amount: float) -> np.ndarray:
    """Move hue (in turns, [0, 1)) toward the human's along the shorter arc by amount²."""
    difference = np.mod(np.asarray(human, np.float64) - artistic + 0.5, 1.0) - 0.5
    return np.mod(artistic + amount**2 * difference, 1.0).astype(np.float32)


class GradientDomain:
    """Image gradients over the masked texels of a working-resolution layout, and their inverse.

    The features of a channel are its forward differences along x and y wherever both texels
    are inside the mask. ``integrate`` solves the Poisson problem min ‖D f − g‖² (Neumann
    boundary, with a vanishing ε ‖f‖² term fixing each island's constant), factored on first use.

    Parameters
    ----------
    texel_map : TexelMap

    Attributes
    ----------
    edges : (E, 2) int64
        The two masked texels (indices into the map's texels) of each difference.
    difference : (E, M) sparse
        D.
    normal : (M, M) sparse
        DᵀD + εI, the Poisson system.
    """

    def __init__(self, texel_map: TexelMap):
        self.texel_map = texel_map
        size = texel_map.size
        index = np.full(size * size, -1, np.int64)
        index[texel_map.texels] = np.arange(texel_map.count)
        grid = index.reshape(size, size)
        pairs = []
        for a, b in ((grid[:, :-1], grid[:, 1:]), (grid[:-1, :], grid[1:, :])):
            valid = (a >= 0) & (b >= 0)
            pairs.append(np.stack([a[valid], b[valid]], axis=1))
        self.edges = np.concatenate(pairs)
        count = len(self.edges)
        rows = np.repeat(np.arange(count), 2)
        values = np.tile([-1.0, 1.0], count)
        self.difference = sp.csr_matrix((values, (rows, self.edges.ravel())), shape=(count, texel_map.count))
        self.normal = (
            self.difference.T @ self.difference + POISSON_REGULARISATION * sp.identity(texel_map.count)
        ).tocsr()
        self._transpose = self.difference.T.tocsr()

    @functools.cached_property
    def _factor(self) -> CholeskyFactor:
        # Only integration needs it (about a second at 256²); projecting needs ``normal`` alone.
        return CholeskyFactor(self.normal.tocsc())

    @property
    def n_edges(self) -> int:
        return len(self.edges)

    def gradients(self, values: np.ndarray) -> np.ndarray:
        """Differences (E,) or (E, C) of masked texel values (M,) or (M, C)."""
        return self.difference @ values

    def integrate(self, gradients: np.ndarray) -> np.ndarray:
        """Masked texel values (M, C) whose differences best match ``gradients`` (E, C)."""
        rhs = np.ascontiguousarray(
            self._transpose @ np.asarray(gradients, np.float64).reshape(self.n_edges, -1)
        )
        return self._factor.solve(rhs)


SYNTHESIS_LEVELS = 65535
"""S, V and H are held for the synthesis as fractions of this many levels (uint16): the update reads
6 bytes a texel instead of 20 (float32 S, V and three k_c). The rounding (at most 1/131070) moves
an output byte by one in 0.09 % of bytes (tests/test_texture.py prints it)."""


@numba.njit(cache=True)
def _to_levels(values, out):
    # One core: it runs once per blend, often in a worker thread beside the window's updates.
    top = np.float32(SYNTHESIS_LEVELS)
    for i in range(values.shape[0]):
        out[i] = np.uint16(min(max(values[i], np.float32(0.0)), np.float32(1.0)) * top + np.float32(0.5))
    return out


@numba.njit(cache=True)
def _scatter(change, texels, images):
    for c in range(2):
        for m in range(texels.shape[0]):
            images[c, texels[m]] = change[c, m]
    return images


@numba.njit(cache=True, fastmath=True)
def _upsample_rows(images, work, factor, weights, out):
    # Each working-resolution row of the change, interpolated along x to the full width once an
    # update, so the per-texel pass only interpolates along y between two contiguous rows. Between
    # the centres of texels i and i + 1 lie ``factor`` full columns with the same weights for every
    # i (``bilinear_taps``' fractions): no gathered taps. On one core: split over two, waking the
    # second cost more than it saved (0.53 ms median against 0.23 on the shared machine).
    start = factor // 2
    for j in range(work):
        for c in range(2):
            row = images[c, j * work : (j + 1) * work]
            target = out[c, j]
            for col in range(start):
                target[col] = row[0]
            for i in range(work - 1):
                a = row[i]
                step = row[i + 1] - a
                base = start + factor * i
                for k in range(factor):
                    target[base + k] = a + weights[k] * step
            for col in range(start + factor * (work - 1), target.shape[0]):
                target[col] = row[work - 1]
    return out


@numba.njit(cache=True, fastmath=True)
def _channel(m):
    # k_c for m = n_c + 6 H in [1, 11] (hue_coefficients' arithmetic, without its general mod).
    if m >= np.float32(6.0):
        m -= np.float32(6.0)
    return min(max(min(m, np.float32(4.0) - m), np.float32(0.0)), np.float32(1.0))


@numba.njit(cache=True, fastmath=True)
def _synthesise_row(s_row, v_row, h_row, s_a, s_b, v_a, v_b, fy, out):
    # Flat indices with the literal 3 keep the loop vectorised (a 2-D (F, 3) index is not).
    one, zero, byte, half = np.float32(1.0), np.float32(0.0), np.float32(255.0), np.float32(0.5)
    unit = np.float32(1.0 / SYNTHESIS_LEVELS)
    sextant = np.float32(6.0 / SYNTHESIS_LEVELS)
    for col in range(s_row.shape[0]):
        s = min(max(np.float32(s_row[col]) * unit + s_a[col] + fy * (s_b[col] - s_a[col]), zero), one)
        v = byte * min(max(np.float32(v_row[col]) * unit + v_a[col] + fy * (v_b[col] - v_a[col]), zero), one)
        sector = np.float32(h_row[col]) * sextant
        out[3 * col] = np.uint8(v * (one - s * _channel(np.float32(5.0) + sector)) + half)
        out[3 * col + 1] = np.uint8(v * (one - s * _channel(np.float32(3.0) + sector)) + half)
        out[3 * col + 2] = np.uint8(v * (one - s * _channel(np.float32(1.0) + sector)) + half)


@numba.njit(cache=True, fastmath=True, parallel=True)
def _synthesise(saturation, value, hue, rows, lo, hi, frac, out):
    full = saturation.shape[0]
    for row in numba.prange(full):
        ya, yb = lo[row], hi[row]
        start = 3 * full * row
        _synthesise_row(
            saturation[row],
            value[row],
            hue[row],
            rows[0, ya],
            rows[0, yb],
            rows[1, ya],
            rows[1, yb],
            frac[row],
            out[start : start + 3 * full],
        )
    return out


class FixedHueSynthesis:
    """A face's texture with an identity change in S and V and its hue held: set up once per face
    and hue, then written for each change (an update of the slider).

    The change, at the working resolution, is bilinearly upsampled to the full one and added to
    the face's S and V (clamped to [0, 1]); each channel is then V · (1 − S · k_c(H)).

    Parameters
    ----------
    saturation, value, hue : (F, F) float32
        The face's S, V and H at full resolution, in [0, 1] (H the one to keep: the artistic face's
        or one moved toward the human's). Held as uint16 levels (``SYNTHESIS_LEVELS``).
    work_map : TexelMap
        The layout at the working resolution W that changes are given in (F a multiple of W).
    """

    def __init__(self, saturation: np.ndarray, value: np.ndarray, hue: np.ndarray, work_map: TexelMap):
        full, work = saturation.shape[0], work_map.size
        if (
            saturation.shape != (full, full)
            or value.shape != saturation.shape
            or hue.shape != saturation.shape
        ):
            raise ValueError(
                f"S, V and H must be square and alike, got {saturation.shape}, {value.shape}, {hue.shape}"
            )
        if full % work:
            raise ValueError(f"the full resolution {full} is not a multiple of the working one {work}")
        self.work_map = work_map
        self.levels = [
            _to_levels(
                np.ascontiguousarray(channel, np.float32).reshape(-1), np.empty(full * full, np.uint16)
            ).reshape(full, full)
            for channel in (saturation, value, hue)
        ]
        self._taps = bilinear_taps(full, work)
        factor = full // work
        self._weights = np.ascontiguousarray(self._taps[2][factor // 2 : factor // 2 + factor])
        self._images = np.zeros((2, work * work), np.float32)
        self._rows = np.empty((2, work, full), np.float32)

    @property
    def size(self) -> int:
        return self.levels[0].shape[0]

    def __call__(self, change: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Write the texture with ``change`` into ``out`` and return it.

        Parameters
        ----------
        change : (2, M) float
            The change of S and V at the working layout's masked texels.
        out : (F, F, 3) uint8, C-contiguous

        Returns
        -------
        out
        """
        if out.shape != (self.size, self.size, 3) or out.dtype != np.uint8 or not out.flags.c_contiguous:
            raise ValueError(f"out must be a C-contiguous ({self.size}, {self.size}, 3) uint8 array")
        lo, hi, frac = self._taps
        work = self.work_map.size
        _scatter(np.asarray(change), self.work_map.texels, self._images)
        with _PARALLEL_KERNELS:
            _upsample_rows(self._images, work, self.size // work, self._weights, self._rows)
            _synthesise(*self.levels, self._rows, lo, hi, frac, out.reshape(-1))
        return out


@dataclass(frozen=True, eq=False)
class FaceTexture:
    """A face's texture split the way the texture space uses it.

    Attributes
    ----------
    hue, saturation, value : (F, F) float32
        HSV at full resolution (F = 1024), in [0, 1].
    tone : (2, M) float64
        S and V block-averaged to the working resolution, at its masked texels.
    """

    hue: np.ndarray
    saturation: np.ndarray
    value: np.ndarray
    tone: np.ndarray


def split_texture(texture: np.ndarray, work_map: TexelMap) -> FaceTexture:
    """HSV of an sRGB texture in the reference layout (resized to 1024² if needed), with its S
    and V block-averaged to the working resolution of ``work_map``."""
    image = resize_texture(np.asarray(texture, np.uint8)[..., :3], TEXTURE_SIZE)
    hsv = to_hsv(image)
    tone = np.stack([downsample(hsv[..., c], work_map.size).ravel()[work_map.texels] for c in (1, 2)])
    return FaceTexture(hsv[..., 0], hsv[..., 1], hsv[..., 2], tone)


@dataclass(frozen=True, eq=False)
class TextureSpace:
    """The PCA space of S and V gradients against the average texture, with every component
    already integrated back to texel values.

    Attributes
    ----------
    work_map : TexelMap
        The reference UV layout at the working resolution.
    average : (2, M) float32
        Per-texel mean S and V of the dataset (working resolution).
    eigenvalues : (K,) float64
    images : (K, 2, M) float32
        (DᵀD + εI)⁻¹Dᵀφ_i: component i integrated to S and V texel values (the Poisson solve,
        once), φ_i being the component in the gradient domain.
    """

    work_map: TexelMap
    average: np.ndarray
    eigenvalues: np.ndarray
    images: np.ndarray

    @property
    def n_components(self) -> int:
        return len(self.eigenvalues)

    @property
    def resolution(self) -> int:
        return self.work_map.size

    def split(self, texture: np.ndarray) -> FaceTexture:
        """HSV of an sRGB texture in the reference layout (resized to 1024² if needed)."""
        return split_texture(texture, self.work_map)

    def project(self, tone: np.ndarray) -> np.ndarray:
        """Coefficients (K,) float64 of a face's working-resolution tone (2, M).

        V_i = φ_iᵀ D (tone − average), which is imagesᵢᵀ (DᵀD + εI)(tone − average) since the
        images are (DᵀD + εI)⁻¹Dᵀφ_i (the dataset's mean gradient is D average, so no mean is
        subtracted in the gradient domain). Through the images, the projectors Dᵀφ_i need not be
        kept: half the texture space's bytes, for one sparse product per projection (6–12 ms here).
        """
        centred = np.asarray(tone, np.float64) - self.average
        weighted = np.ascontiguousarray((self.domain.normal @ centred.T).T)
        return dot_rows(self.images.reshape(self.n_components, -1), weighted.ravel())

    @functools.cached_property
    def domain(self) -> GradientDomain:
        """The gradients of the working layout (its Poisson solve factored on first use, about a second)."""
        return GradientDomain(self.work_map)

    def integrate(self, tone_difference: np.ndarray) -> np.ndarray:
        """The Poisson reconstruction (2, M) of the gradients of a tone difference (2, M)."""
        gradients = self.domain.gradients(np.asarray(tone_difference, np.float64).T)
        return self.domain.integrate(gradients).T

    def tone_image(self, tone: np.ndarray) -> np.ndarray:
        """Masked (2, M) tone values as (2, R, R) float32 images, zero outside the mask."""
        return np.stack([self.work_map.to_image(channel.astype(np.float32), 0.0) for channel in tone])


def fit_texture_space(tones: np.ndarray, work_map: TexelMap, n_components: int):
    """PCA of the dataset's S and V gradients, and each component integrated once.

    Parameters
    ----------
    tones : (N, 2, M) float32
        The dataset's S and V at the masked texels of ``work_map``.
    work_map : TexelMap
    n_components : int

    Returns
    -------
    space : TextureSpace
    gradient_space : PCASpace
        The space in the gradient domain itself (kept only by tests and measurements).
    domain : GradientDomain
    """
    from .spaces import fit_pca

    domain = GradientDomain(work_map)
    average = tones.mean(axis=0)
    features = np.concatenate(
        [domain.gradients((tones[:, channel] - average[channel]).T).T for channel in (0, 1)], axis=1
    )
    gradient_space = fit_pca(features, n_components)
    edges = domain.n_edges
    basis = gradient_space.basis.astype(np.float64)
    per_channel = [basis[:, channel * edges : (channel + 1) * edges] for channel in (0, 1)]
    images = np.stack([domain.integrate(part.T).T for part in per_channel], axis=1)
    space = TextureSpace(
        work_map=work_map,
        average=average.astype(np.float32),
        eigenvalues=gradient_space.eigenvalues,
        images=images.astype(np.float32),
    )
    return space, gradient_space, domain


@numba.njit(cache=True, fastmath=True, parallel=True)
def _synthesise_at_taps(saturation, value, coefficients, texels, indices, weights, delta_s, delta_v, out):
    one, zero, byte, half = np.float32(1.0), np.float32(0.0), np.float32(255.0), np.float32(0.5)
    for m in numba.prange(texels.shape[0]):
        texel = texels[m]
        ds = zero
        dv = zero
        for k in range(4):
            ds += weights[m, k] * delta_s[indices[m, k]]
            dv += weights[m, k] * delta_v[indices[m, k]]
        s = min(max(saturation[texel] + ds, zero), one)
        v = min(max(value[texel] + dv, zero), one)
        scale = byte * v
        for c in range(3):
            out[texel, c] = np.int32(scale * (one - s * coefficients[texel, c]) + half)
    return out


def synthesise_at_taps(saturation, value, coefficients, texels, indices, weights, delta_s, delta_v, out):
    """Fixed-hue synthesis in another UV layout: each listed texel adds the identity change
    sampled through its taps (weights already include any fade) to its own S and V.

    Parameters
    ----------
    saturation, value : (N,) float32
        The artist texture's S and V, flattened.
    coefficients : (N, 3) float32
        k_c(H) of the artist texture.
    texels : (M,) int64
        Flat indices of the texels the face region reaches.
    indices : (M, 4) int64, weights : (M, 4) float32
        Taps into the working-resolution change images.
    delta_s, delta_v : (W²,) float32
    out : (N, 3) uint8
        Holds the artist texture; the listed texels are overwritten.
    """
    with _PARALLEL_KERNELS:
        return _synthesise_at_taps(
            saturation, value, coefficients, texels, indices, weights, delta_s, delta_v, out
        )
