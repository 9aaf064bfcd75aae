"""Generated human skin textures in the reference UV layout (ICT-FaceKit has no albedo).

Each texture is drawn from a seed. Every texel is placed on the face's own surface (its 3D point
through the UV layout) and measured against the face's own 68 landmarks, so brows, lips, cheeks,
under-eye shadow and beard sit where they belong on every face. Colour is composed in CIELAB:
a base tone across the range of human skin, then additive changes per feature, then sRGB.
"""

from __future__ import annotations

import functools
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numba
import numpy as np
from skimage.color import lab2rgb, rgb2hsv

from .uvlayout import TexelMap, pad_outside

SKIN_GENERATOR = 3
"""Version of the generator: part of the model cache key, so a change rebuilds the model."""

OUTER_LIPS = list(range(48, 60))
LEFT_BROW, RIGHT_BROW = list(range(17, 22)), list(range(22, 27))
LEFT_EYE, RIGHT_EYE = list(range(36, 42)), list(range(42, 48))
JAW = list(range(2, 15))


@dataclass(frozen=True)
class SkinTraits:
    """The random traits of one generated texture (Lab units, centimetres)."""

    lightness: float
    chroma_a: float
    chroma_b: float
    cheek_redness: float
    nose_redness: float
    lip_darkening: float
    lip_redness: float
    brow_thickness: float
    brow_density: float
    brow_lift: float
    hair: tuple
    under_eye: float
    beard: float
    freckles: int
    pore_noise: float

    @classmethod
    def draw(cls, rng: np.random.Generator) -> SkinTraits:
        lightness = rng.uniform(32.0, 82.0)
        # Measured skin colour: darker skin is redder relative to its yellowness, not more saturated.
        return cls(
            lightness=lightness,
            chroma_a=rng.uniform(8.0, 13.0),
            chroma_b=rng.uniform(12.0, 20.0) * (0.55 + 0.45 * lightness / 82.0),
            cheek_redness=rng.uniform(0.0, 14.0),
            nose_redness=rng.uniform(0.0, 10.0),
            lip_darkening=rng.uniform(4.0, 22.0),
            lip_redness=rng.uniform(6.0, 24.0),
            brow_thickness=rng.uniform(0.22, 0.65),
            brow_density=rng.uniform(0.55, 0.95),
            brow_lift=rng.uniform(-0.35, 0.35),
            hair=(
                (rng.uniform(42.0, 58.0), rng.uniform(4.0, 8.0), rng.uniform(18.0, 28.0))
                if rng.random() < 0.15
                else (rng.uniform(12.0, 32.0), rng.uniform(2.0, 7.0), rng.uniform(4.0, 14.0))
            ),
            under_eye=rng.uniform(0.0, 12.0),
            beard=rng.uniform(0.3, 1.0) if rng.random() < 0.35 else 0.0,
            freckles=int(rng.integers(40, 220)) if rng.random() < 0.3 else 0,
            pore_noise=rng.uniform(0.4, 1.0),
        )


@numba.njit(cache=True, nogil=True)
def _segment_distance(points, polyline):
    """Distance (M,) from points (M, 3) to a polyline (P, 3)."""
    out = np.empty(points.shape[0])
    for m in range(points.shape[0]):
        best = np.inf
        for s in range(polyline.shape[0] - 1):
            d0 = polyline[s + 1, 0] - polyline[s, 0]
            d1 = polyline[s + 1, 1] - polyline[s, 1]
            d2 = polyline[s + 1, 2] - polyline[s, 2]
            p0 = points[m, 0] - polyline[s, 0]
            p1 = points[m, 1] - polyline[s, 1]
            p2 = points[m, 2] - polyline[s, 2]
            length2 = max(d0 * d0 + d1 * d1 + d2 * d2, 1e-12)
            along = min(max((p0 * d0 + p1 * d1 + p2 * d2) / length2, 0.0), 1.0)
            e0, e1, e2 = p0 - along * d0, p1 - along * d1, p2 - along * d2
            best = min(best, e0 * e0 + e1 * e1 + e2 * e2)
        out[m] = np.sqrt(best)
    return out


@numba.njit(cache=True, nogil=True)
def _nearest_spots(points, spots, bound):
    """Each point's nearest spot closer than ``bound``: the distances (inf where none is) and the
    spots' indices (``len(spots)`` there) of ``scipy.spatial.cKDTree(spots).query(points,
    distance_upper_bound=bound)``, bit for bit (its sum of squares, its strict bound, squared
    as it squares it), by brute force over the few thousand points of a freckled region and its
    at most 220 spots: 2 ms, where importing scipy.spatial cost each crowd worker 0.1 s."""
    distances = np.full(len(points), np.inf)
    nearest = np.full(len(points), len(spots))
    limit = bound * bound
    for i in range(len(points)):
        best = limit
        for j in range(len(spots)):
            d0, d1, d2 = spots[j, 0] - points[i, 0], spots[j, 1] - points[i, 1], spots[j, 2] - points[i, 2]
            square = d0 * d0 + d1 * d1 + d2 * d2
            if square < best:
                best, nearest[i] = square, j
        if nearest[i] < len(spots):
            distances[i] = np.sqrt(best)
    return distances, nearest


def _smoothstep(edge0: float, edge1: float, x: np.ndarray) -> np.ndarray:
    t = np.clip((x - edge0) / (edge1 - edge0), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def _blob(points: np.ndarray, centre: np.ndarray, radius: float) -> np.ndarray:
    offset = points - centre
    return np.exp(-np.einsum("ij,ij->i", offset, offset) / (2 * radius**2))


@numba.njit(cache=True, nogil=True)
def _correlate_rows(source, weights):
    """``scipy.ndimage.correlate1d(source, weights, axis=1, mode="reflect")`` of a symmetric
    kernel of odd length, (rows, n) float64: each output is scipy's sum in scipy's order (the
    centre, then each pair of taps from the farthest in), so equal to it bit for bit, with the
    taps summed over a whole row at a time (which vectorises)."""
    rows, n = source.shape
    half = len(weights) // 2
    out = np.empty((rows, n))
    line = np.empty(n + 2 * half)
    for r in range(rows):
        # The row extended by half-sample reflection (d c b a | a b c d | d c b a).
        line[half : half + n] = source[r]
        for j in range(half):
            for i in (half - 1 - j, half + n + j):
                m = (i - half) % (2 * n)
                line[i] = source[r, m if m < n else 2 * n - 1 - m]
        row = out[r]
        centre = line[half : half + n]
        for i in range(n):
            row[i] = centre[i] * weights[half]
        for k in range(half, 0, -1):
            left, right = line[half - k : half - k + n], line[half + k : half + k + n]
            for i in range(n):
                row[i] += (left[i] + right[i]) * weights[half - k]
    return out


def _gaussian_filter(image: np.ndarray, sigma: float) -> np.ndarray:
    """``scipy.ndimage.gaussian_filter(image, sigma)`` of a 2-D float64 image, equal to it bit for
    bit (its kernel, truncated at 4 sigma and normalised as it computes it, and its sums), in
    about half its time and without importing scipy.ndimage: with the scipy.special it pulls in,
    that import took 0.15–0.3 s of every crowd's first character (docs/crowd.md)."""
    radius = int(4.0 * float(sigma) + 0.5)
    taps = np.arange(-radius, radius + 1)
    weights = np.exp(-0.5 / (sigma * sigma) * taps**2)
    weights = np.ascontiguousarray((weights / weights.sum())[::-1])
    along_columns = _correlate_rows(np.ascontiguousarray(np.asarray(image, np.float64).T), weights)
    return _correlate_rows(np.ascontiguousarray(along_columns.T), weights)


def _noise(texel_map: TexelMap, rng: np.random.Generator, scale_uv: float) -> np.ndarray:
    """Smooth unit-variance noise at a feature size of ``scale_uv`` (fraction of the UV tile)."""
    field = _gaussian_filter(rng.standard_normal((texel_map.size, texel_map.size)), scale_uv * texel_map.size)
    field = field.ravel()[texel_map.texels]
    return (field - field.mean()) / max(field.std(), 1e-12)


def skin_colours(
    vertices: np.ndarray, landmarks: np.ndarray, texel_map: TexelMap, seed
) -> tuple[np.ndarray, SkinTraits]:
    """Generate one skin texture for a face, at the layout's masked texels.

    Parameters
    ----------
    vertices : (n, 3) float64
        The face, in the reference topology.
    landmarks : (68,) int
        Vertex index of each landmark.
    texel_map : TexelMap
        The reference UV layout at the output resolution.
    seed : int or sequence of int
        Anything ``numpy.random.default_rng`` takes.

    Returns
    -------
    colours : (M, 3) float64
        sRGB in [0, 1].
    traits : SkinTraits
    """
    from skimage.measure import points_in_poly  # imported by what makes skins, not at every start

    rng = np.random.default_rng(seed)
    traits = SkinTraits.draw(rng)
    points = texel_map.interpolate(vertices)
    marks = vertices[landmarks]
    eye_span = np.linalg.norm(marks[36] - marks[45])
    unit = eye_span / 9.0

    lightness = np.full(len(points), traits.lightness)
    chroma_a = np.full(len(points), traits.chroma_a)
    chroma_b = np.full(len(points), traits.chroma_b)

    # Regional tone: forehead, temples, cheeks, nose bridge and chin each a little lighter or darker.
    regions = [
        (marks[27] + np.array([0.0, 3.5 * unit, -1.0 * unit]), 3.5),
        (marks[0] + np.array([0.5 * unit, 2.0 * unit, 0.0]), 2.5),
        (marks[16] + np.array([-0.5 * unit, 2.0 * unit, 0.0]), 2.5),
        (marks[[3, 31]].mean(axis=0), 2.2),
        (marks[[13, 35]].mean(axis=0), 2.2),
        (marks[28], 1.5),
        (marks[8] + np.array([0.0, 0.8 * unit, 0.0]), 2.0),
    ]
    for centre, radius in regions:
        lightness += rng.normal(0.0, 2.5) * _blob(points, centre, radius * unit)
    lightness += 0.6 * _noise(texel_map, rng, 0.1) - 1.5 * _smoothstep(
        9.0 * unit, 3.0 * unit, marks[30][2] - points[:, 2]
    )
    for cheek in (marks[[2, 31, 40]].mean(axis=0), marks[[14, 35, 47]].mean(axis=0)):
        chroma_a += traits.cheek_redness * _blob(points, cheek, 1.6 * unit)
    chroma_a += traits.nose_redness * _blob(points, marks[30], 1.0 * unit)

    flat = points[:, :2]
    inside_lips = points_in_poly(flat, marks[OUTER_LIPS][:, :2]).astype(float)
    lip_edge = _segment_distance(points, marks[OUTER_LIPS + OUTER_LIPS[:1]])
    lips = np.where(inside_lips > 0, 1.0, np.exp(-((lip_edge / (0.12 * unit)) ** 2)))
    lips *= _smoothstep(2.5 * unit, 0.5 * unit, np.linalg.norm(points - marks[[48, 54]].mean(axis=0), axis=1))
    lightness -= traits.lip_darkening * lips
    chroma_a += traits.lip_redness * lips

    def toward_hair(weight):
        for channel, target in zip((lightness, chroma_a, chroma_b), traits.hair):
            channel += weight * (target - channel)

    lift = np.array([0.0, traits.brow_lift * unit, 0.0])
    brow_hair = np.clip(0.85 + 0.15 * _noise(texel_map, rng, 0.003), 0, 1)
    for brow in (LEFT_BROW, RIGHT_BROW):
        distance = _segment_distance(points, marks[brow] + lift)
        band = _smoothstep(traits.brow_thickness * unit, 0.35 * traits.brow_thickness * unit, distance)
        toward_hair(traits.brow_density * band * brow_hair)

    for eye in (LEFT_EYE, RIGHT_EYE):
        below = marks[eye].mean(axis=0) - np.array([0.0, 0.9 * unit, -0.2 * unit])
        shadow = _blob(points, below, 0.8 * unit)
        lightness -= traits.under_eye * shadow
        chroma_b -= 0.3 * traits.under_eye * shadow

    if traits.beard > 0:
        below_nose = _smoothstep(marks[33][1] + 0.1 * unit, marks[33][1] - 0.6 * unit, points[:, 1])
        near_jaw = _smoothstep(3.2 * unit, 1.0 * unit, _segment_distance(points, marks[JAW]))
        around_mouth = _smoothstep(
            2.8 * unit, 1.6 * unit, np.linalg.norm(points - marks[[48, 54, 57]].mean(axis=0), axis=1)
        )
        front = _smoothstep(marks[30][2] - 9.0 * unit, marks[30][2] - 5.0 * unit, points[:, 2])
        stubble = np.clip(0.7 + 0.3 * _noise(texel_map, rng, 0.002), 0, 1)
        region = below_nose * np.maximum(near_jaw, around_mouth) * front * (1 - lips) * stubble
        toward_hair(0.45 * traits.beard * region)

    if traits.freckles:
        centre = marks[[30, 31, 35]].mean(axis=0) + np.array([0, 0.6 * unit, 0])
        region = np.flatnonzero(_blob(points, centre, 2.6 * unit) > 0.35)
        if len(region):
            spots = points[rng.choice(region, size=min(traits.freckles, len(region)), replace=False)]
            radii = rng.uniform(0.06, 0.14, len(spots)) * unit
            distance, nearest = _nearest_spots(points[region], spots, 4 * radii.max())
            found = np.isfinite(distance)
            freckle = np.zeros(len(points))
            freckle[region[found]] = np.exp(-(distance[found] ** 2) / (2 * radii[nearest[found]] ** 2))
            lightness -= 7.0 * freckle
            chroma_a += 3.0 * freckle
            chroma_b += 6.0 * freckle

    lightness += traits.pore_noise * rng.standard_normal(len(points))
    lab = np.stack([np.clip(lightness, 5, 95), chroma_a, chroma_b], axis=1)
    return np.clip(lab2rgb(lab[:, None, :])[:, 0, :], 0.0, 1.0), traits


def skin_texture(
    vertices: np.ndarray, landmarks: np.ndarray, texel_map: TexelMap, seed
) -> tuple[np.ndarray, SkinTraits]:
    """:func:`skin_colours` as an sRGB image (size, size, 3) uint8, padded outside the layout."""
    colours, traits = skin_colours(vertices, landmarks, texel_map, seed)
    image = texel_map.to_image(np.round(colours * 255).astype(np.uint8))
    return pad_outside(image, texel_map.mask), traits


def texture_seed(index: int, base: int) -> tuple[int, int]:
    """The seed of dataset (or held-out) texture ``index``: its own stream, disjoint from the shapes'."""
    return (base, 7_000_000 + index)


@functools.lru_cache(maxsize=2)
def _work_map(resolution: int) -> TexelMap:
    from .reference import load_reference

    reference = load_reference()
    return TexelMap.of(reference.uv, reference.faces, resolution)


def _tones_of(job) -> np.ndarray:
    faces, seeds, resolution = job
    from .reference import load_reference

    landmarks = load_reference().landmarks
    work_map = _work_map(resolution)
    out = np.empty((len(faces), 2, work_map.count), np.float32)
    for k, (vertices, seed) in enumerate(zip(faces, seeds)):
        colours, _ = skin_colours(vertices, landmarks, work_map, seed)
        hsv = rgb2hsv(colours[:, None, :])[:, 0, :]
        out[k] = hsv[:, 1:].T
    return out


def dataset_tones(faces: np.ndarray, seeds: list, resolution: int, progress=None) -> np.ndarray:
    """S and V of a generated texture for every face, at the working resolution's masked texels.

    Runs on every core (threads: NumPy and the numba kernel release the GIL, and unlike
    processes they need no ``__main__`` guard in the caller): generation is the longest part of
    a model build.

    Returns
    -------
    tones : (N, 2, M) float32
    """
    workers = max(1, min(os.cpu_count() or 1, len(faces) // 8))
    chunk = 16
    jobs = [(faces[i : i + chunk], seeds[i : i + chunk], resolution) for i in range(0, len(faces), chunk)]
    if workers == 1:
        parts = []
        for done, job in enumerate(jobs):
            parts.append(_tones_of(job))
            if progress:
                progress((done + 1) / len(jobs))
        return np.concatenate(parts)
    with ThreadPoolExecutor(max_workers=workers) as pool:
        parts = []
        for done, part in enumerate(pool.map(_tones_of, jobs)):
            parts.append(part)
            if progress:
                progress((done + 1) / len(jobs))
    return np.concatenate(parts)
