"""Evaluation: how much of the artistic style each method keeps, and how recognisable the human stays.

For held-out humans and a few artistic faces, every method (``MODES``) is swept over thresholds t.
**Style retention** is the result's distance from the artistic face (geometry: mean vertex
distance over the bounding-box diagonal; texture: mean CIEDE2000 ΔE over the face-area texels at
the model's working texture resolution). **Identity** is the recognition rate of a fixed automatic
observer in the paper's three-alternative questionnaire (README, "Results"): it codes faces by 20
landmark proportions relative to a norm (norm-based coding, as caricature research does), sees
them with a 3 % perceptual noise, and picks the candidate whose deviation from the candidates'
mean points most nearly the way the human's deviation from the human norm does.

Methods are compared at equal style retention (``equal_retention``), not at equal t: the same t
means different things to different methods.
"""

from __future__ import annotations

import csv
import io
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .blend import MODE_LABELS, MODES, IdentityBlend, check_threshold
from .dataset import DATASET_SEED, HELD_OUT_SEED_BASE, held_out_human, identity_weights
from .errors import OutputError, ParameterError
from .meshio import Face, atomic_file
from .reference import Reference
from .registration import Registration

PROPORTIONS: tuple[tuple[str, tuple[tuple[int, int], ...]], ...] = (
    ("eye width", ((36, 39), (42, 45))),
    ("eye height", ((37, 41), (38, 40), (43, 47), (44, 46))),
    ("inner eye distance", ((39, 42),)),
    ("brow to eye", ((19, 37), (24, 44))),
    ("brow length", ((17, 21), (22, 26))),
    ("brow gap", ((21, 22),)),
    ("nose width", ((31, 35),)),
    ("nose length", ((27, 33),)),
    ("nose tip height", ((30, 33),)),
    ("philtrum", ((33, 51),)),
    ("mouth width", ((48, 54),)),
    ("upper lip height", ((51, 62),)),
    ("lower lip height", ((66, 57),)),
    ("chin height", ((57, 8),)),
    ("face height", ((27, 8),)),
    ("lower face height", ((33, 8),)),
    ("face width at temples", ((0, 16),)),
    ("face width at cheeks", ((1, 15),)),
    ("face width at jaw", ((4, 12),)),
    ("face width at chin", ((6, 10),)),
)
"""The observer's proportions: iBUG-68 landmark pairs whose 3D distances (averaged where there are
several, left and right) are divided by the inter-ocular distance."""

EYES = (range(36, 42), range(42, 48))
WEBER_FRACTION = 0.03
"""Relative perceptual noise on every proportion, per look: a round Weber fraction for lengths."""
POPULATION_FACES = 400
CANDIDATES = 3
DEFAULT_THRESHOLDS = (0.0, 0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 1.0)
DEFAULT_QUESTIONNAIRES = 200
DEFAULT_HUMANS = 30
DEFAULT_TEXTURE_HUMANS = 3
EQUAL_RETENTION_LEVELS = 5
PAPER_RATES = {"ie": 0.885, "linear": 0.621}
"""The paper's recognition rates (Section 6): identity engineering and linear interpolation."""
REPORT_NAMES = ("evaluation.json", "evaluation.csv", "evaluation.png")
METHOD_LABELS = MODE_LABELS
TIE_TOLERANCE = 1e-12
LABELLED_THRESHOLDS = (0.0, 0.1, 0.3, 0.6)
LABEL_OFFSETS = {"imprint": (-20, 6), "ie": (5, -11), "linear": (4, -11), "transfer": (6, -4)}
DEFAULT_LABEL_OFFSET = (4, -11)
METHOD_COLOURS = {"imprint": "#d62728", "ie": "#1f77b4", "linear": "#ff7f0e", "transfer": "#2ca02c"}
SPARE_COLOURS = ("#9467bd", "#8c564b", "#e377c2", "#17becf")
"""Colours of methods without one in ``METHOD_COLOURS`` (by their index in ``MODES``)."""
NETWORK_FACE_UNITS = 1.5
"""Progress units (geometry blends of one human and style over the sweep) per face the network
observer describes: a sweep of 15 thresholds blends in about 0.07 s, a face is described in about 0.1 s."""

Progress = Callable[[float, str], None]


def _pair_table() -> tuple[np.ndarray, np.ndarray]:
    """All landmark pairs (P, 2) and the (K, P) matrix averaging them into the proportions."""
    pairs = np.array([pair for _, group in PROPORTIONS for pair in group])
    averaging = np.zeros((len(PROPORTIONS), len(pairs)))
    column = 0
    for row, (_, group) in enumerate(PROPORTIONS):
        averaging[row, column : column + len(group)] = 1.0 / len(group)
        column += len(group)
    return pairs, averaging


def proportions(points: np.ndarray) -> np.ndarray:
    """The observer's facial proportions of faces given by their 68 landmarks.

    Parameters
    ----------
    points : (..., 68, 3) float64
        iBUG-68 landmark positions (a reference-topology face's ``vertices[reference.landmarks]``).

    Returns
    -------
    features : (..., K) float64
        ``PROPORTIONS`` in order (K = 20), each divided by the distance between the eye centres.
    """
    points = np.asarray(points, np.float64)
    pairs, averaging = _pair_table()
    distances = np.linalg.norm(points[..., pairs[:, 0], :] - points[..., pairs[:, 1], :], axis=-1)
    centres = [points[..., list(eye), :].mean(axis=-2) for eye in EYES]
    interocular = np.linalg.norm(centres[0] - centres[1], axis=-1)
    return (distances @ averaging.T) / interocular[..., None]


def population_landmarks(
    reference: Reference, count: int = POPULATION_FACES, seed: int = DATASET_SEED
) -> np.ndarray:
    """Landmarks (count, 68, 3) float64 of the first ``count`` dataset humans (as ``sample_humans``)."""
    modes = reference.identity_modes[:, reference.landmarks].astype(np.float64)
    return reference.vertices[reference.landmarks] + np.einsum(
        "nk,kij->nij", identity_weights(count, seed), modes
    )


def _cosine(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cosine similarity along the last axis; 0 where either vector is zero."""
    norms = np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1)
    dots = np.einsum("...k,...k->...", a, b)
    return np.divide(dots, norms, out=np.zeros(np.broadcast_shapes(dots.shape, norms.shape)), where=norms > 0)


@dataclass(frozen=True, eq=False)
class ProportionObserver:
    """The automatic three-alternative observer (README, "Results": defined before any result).

    Attributes
    ----------
    mean, scale : (K,) float64
        Mean and standard deviation of the proportions over the human population.
    weber : float
        Relative perceptual noise per proportion and look (0: the noise-free observer).
    population : str
        What the norm was computed from.
    """

    mean: np.ndarray
    scale: np.ndarray
    weber: float = WEBER_FRACTION
    population: str = ""

    @classmethod
    def of_population(
        cls, reference: Reference, count: int = POPULATION_FACES, weber: float = WEBER_FRACTION
    ):
        """The observer whose norm is the first ``count`` faces of the default dataset (seed 2014)."""
        features = proportions(population_landmarks(reference, count))
        return cls(
            features.mean(axis=0),
            features.std(axis=0),
            float(weber),
            f"the first {count} dataset humans (seed {DATASET_SEED})",
        )

    def without_noise(self) -> ProportionObserver:
        """The same observer with perfect perception (the brief's literal definition; for reference)."""
        return ProportionObserver(self.mean, self.scale, 0.0, self.population)

    def look(self, features: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Proportions (..., K) as one look perceives them: each times (1 + weber · N(0, 1))."""
        features = np.asarray(features, np.float64)
        if self.weber == 0:
            return features
        return features * (1.0 + self.weber * rng.standard_normal(features.shape))

    def choose(self, human: np.ndarray, candidates: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Which candidate each trial's observer picks as the human.

        Parameters
        ----------
        human : (..., K) float64
            Proportions of the human of each trial.
        candidates : (..., 3, K) float64
            Proportions of the trial's three candidates.
        rng : numpy.random.Generator
            For the perceptual noise and for breaking ties.

        Returns
        -------
        picks : (...) int64
            Index of the chosen candidate: the one of highest cosine between its deviation from
            the candidates' mean and the human's deviation from the population mean, ties (within
            1e-12) broken uniformly at random.
        """
        seen_human = (self.look(human, rng) - self.mean) / self.scale
        seen = self.look(candidates, rng)
        deviations = (seen - seen.mean(axis=-2, keepdims=True)) / self.scale
        return pick_highest(_cosine(seen_human[..., None, :], deviations), rng)

    def describe(self) -> dict:
        """The definition as plain data (for the report)."""
        return {
            "coding": "norm-based: the human's deviation from the population mean against each candidate's "
            "deviation from the three candidates' mean, standardised by the population's spread; "
            "the pick is the highest cosine similarity, ties at random",
            "proportions": [
                {"name": name, "landmark_pairs": [list(p) for p in group]} for name, group in PROPORTIONS
            ],
            "normaliser": "inter-ocular distance (centres of landmarks 36-41 and 42-47)",
            "weber_fraction": self.weber,
            "population": self.population,
            "population_mean": self.mean.tolist(),
            "population_std": self.scale.tolist(),
        }


def recognition_rates(
    observer: ProportionObserver,
    humans: np.ndarray,
    results: np.ndarray,
    questionnaires: int = DEFAULT_QUESTIONNAIRES,
    seed: int = 0,
) -> np.ndarray:
    """Recognition rates of the observer over seeded questionnaires.

    A questionnaire is one trial per human per style: the human, and the results of that style
    for it and for two other humans drawn at random. The same seed gives the same distractors,
    noise and tie-breaks, so methods and thresholds judged with one seed are paired.

    Parameters
    ----------
    humans : (H, K) float64
        The humans' proportions (H ≥ 3).
    results : (S, H, K) float64
        The proportions of each style's result for each human.
    questionnaires : int
    seed : int

    Returns
    -------
    rates : (Q, S) float64
        Fraction of each questionnaire's trials of each style answered correctly.
    """
    humans = np.asarray(humans, np.float64)
    results = np.asarray(results, np.float64)
    rng = np.random.default_rng(seed)
    shown = draw_trials(humans.shape[0], results.shape[0], questionnaires, rng)
    picks = observer.choose(
        np.broadcast_to(humans, shown.shape[:-1] + humans.shape[1:]), trial_candidates(results, shown), rng
    )
    return (picks == 0).mean(axis=-1)


def draw_trials(count: int, styles: int, questionnaires: int, rng: np.random.Generator) -> np.ndarray:
    """The humans every trial of every questionnaire shows: each human's own result and those of
    two other humans drawn at random (the questionnaires' one draw, shared by every observer).

    Parameters
    ----------
    count : int
        Humans H (at least 3).
    styles, questionnaires : int
    rng : numpy.random.Generator
        A fresh ``default_rng(seed)``: the same seed gives the same distractors.

    Returns
    -------
    shown : (Q, S, H, 3) int64
        Indices of the humans whose results are the candidates, the trial's own human first.
    """
    check_counts(count, questionnaires=questionnaires)
    shape = (questionnaires, styles, count)
    # Two distinct distractors among the other humans: draw from H − 1 and H − 2 slots and shift.
    first = rng.integers(0, count - 1, shape)
    second = rng.integers(0, count - 2, shape)
    second += second >= first
    others = np.stack([first, second], axis=-1)
    own = np.arange(count)
    others += others >= own[:, None]
    return np.concatenate([np.broadcast_to(own[:, None], shape + (1,)), others], axis=-1)


def trial_candidates(results: np.ndarray, shown: np.ndarray) -> np.ndarray:
    """The candidates (Q, S, H, 3, ...) of every trial: ``results`` (S, H, ...) at ``draw_trials``' indices."""
    return results[np.arange(results.shape[0])[None, :, None, None], shown]


def pick_highest(scores: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Index (...) of the highest of ``scores`` (..., C) along the last axis, ties (within
    ``TIE_TOLERANCE``) broken uniformly at random (every observer's rule)."""
    tied = scores >= scores.max(axis=-1, keepdims=True) - TIE_TOLERANCE
    return np.where(tied, rng.random(scores.shape), -1.0).argmax(axis=-1)


def geometry_distance(vertices: np.ndarray, artistic: np.ndarray) -> np.ndarray:
    """Mean vertex distance of results from the artistic face over its bounding-box diagonal.

    Parameters
    ----------
    vertices : (..., n, 3) float64
    artistic : (n, 3) float64

    Returns
    -------
    distance : (...) float64
    """
    diagonal = np.linalg.norm(artistic.max(axis=0) - artistic.min(axis=0))
    return np.linalg.norm(np.asarray(vertices) - artistic, axis=-1).mean(axis=-1) / diagonal


def texture_lab(texture: np.ndarray, work_map) -> np.ndarray:
    """CIELAB (M, 3) float64 of an sRGB texture in the reference layout at a working layout's texels.

    Parameters
    ----------
    texture : (F, F, 3) uint8
        F a multiple of ``work_map.size``; block-averaged (in sRGB) to the working resolution.
    work_map : TexelMap
    """
    from skimage.color import rgb2lab

    size = work_map.size
    factor = texture.shape[0] // size
    # Integer block sums, rows then columns: exact, and several times faster than a float mean
    # over the two strided axes at once.
    rows = np.asarray(texture[..., :3]).reshape(size, factor, -1).sum(axis=1, dtype=np.uint32)
    sums = rows.reshape(size, size, factor, 3).sum(axis=2).reshape(-1, 3)[work_map.texels]
    return rgb2lab((sums / (255.0 * factor * factor))[None])[0]


def texture_delta_e(lab: np.ndarray, artistic_lab: np.ndarray) -> float:
    """Mean CIEDE2000 ΔE between two (M, 3) CIELAB texel sets."""
    from skimage.color import deltaE_ciede2000

    return float(deltaE_ciede2000(lab, artistic_lab).mean())


def check_counts(humans: int, textured: int = 0, questionnaires: int = 1) -> None:
    """Validate the sizes of an evaluation: at least 3 humans, 0 to all of them textured, a questionnaire."""
    if humans < CANDIDATES:
        raise ParameterError(
            f"the number of humans must be at least {CANDIDATES} "
            f"(a trial shows three different humans), got {humans}"
        )
    if not 0 <= textured <= humans:
        raise ParameterError(
            f"the number of textured humans must be between 0 and the number of humans "
            f"({humans}), got {textured}"
        )
    if questionnaires < 1:
        raise ParameterError(f"the number of questionnaires must be at least 1, got {questionnaires}")


def held_out_humans(model, count: int, textured: int = 0) -> list[Face]:
    """The first ``count`` held-out humans (seeds the model never uses) as reference-topology faces.

    The first ``textured`` of them get their generated skin (``skin.skin_texture`` with the
    held-out texture seeds, as the demo human), generated at the model's working texture
    resolution (all the texture space reads of a human) and upsampled bilinearly to 1024²;
    with a model without a texture space none has one.
    """
    from .skin import skin_texture, texture_seed
    from .texture import TEXTURE_SIZE, resize_texture

    check_counts(count, textured)
    reference = model.reference
    faces = []
    for index in range(count):
        vertices = held_out_human(reference, index)
        texture = None
        if index < textured and model.texture is not None:
            seed = texture_seed(index, HELD_OUT_SEED_BASE)
            texture, _ = skin_texture(vertices, reference.landmarks, model.texture.work_map, seed)
            # Upsampled once here rather than by every blend that reads it.
            texture = resize_texture(texture, TEXTURE_SIZE)
        faces.append(Face(vertices, reference.faces, reference.uv, texture, name=f"held-out {index}"))
    return faces


def check_thresholds(thresholds: Sequence[float]) -> np.ndarray:
    """Distinct thresholds in [0, 1], (T,) float64 ascending; at least two for a curve."""
    values = np.unique([check_threshold(t) for t in thresholds])
    if len(values) < 2:
        raise ParameterError(f"a sweep needs at least two different thresholds, got {len(values)}")
    return values


@dataclass(frozen=True, eq=False)
class Evaluation:
    """Every measurement of one evaluation run.

    Attributes
    ----------
    methods : tuple of str
        ``MODES``, in the order of the arrays' first axis (M).
    thresholds : (T,) float64
        Ascending.
    styles, humans : tuple of str
        Names of the S artistic faces and H humans.
    geometry_distance : (M, S, H, T) float64
        ``geometry_distance`` of each result.
    texture_delta_e : (M, S, H, T) float64
        Mean ΔE of each result's texture from the artistic face's; NaN where not measured
        (a human or artistic face without colour).
    recognition, recognition_noiseless : (M, Q, S, T) float64
        Recognition rate of each questionnaire, per style, by the observer and by its noise-free
        version.
    observer : ProportionObserver
    questionnaires, seed : int
    seconds : float
        Wall-clock time of the measurement.
    texture_resolution : int or None
        Working resolution at which ΔE was computed.
    network_observer : dict or None
        The network observer's definition (``describe()``); None (and every ``network_`` field
        None) when the evaluation ran without one.
    network_humans : (H, D) float64
        Descriptors of the humans' grey renders.
    network_artistic : (S, D) float64
        Descriptors of the artistic faces' grey renders.
    network_results : (M, S, H, T, D) float64
        Descriptors of every result's grey render.
    network_distance : (M, S, H, T) float64
        The network's style distance: d(result, artistic face), Euclidean between descriptors.
    network_recognition : (M, Q, S, T) float64
        The network's recognition rate in each questionnaire (the same trials as ``recognition``).
    network_style_recognition : (M, S, T) float64 or None
        Fraction of each style's results (over the humans) that the network tells were made from
        that style, of all S (``observer.style_recognition_rates``); None with one style (trivial).
    network_textured_distance : (M, S, H, T) float64 or None
        d(result, artistic face) between textured renders; NaN where not measured (a human or
        artistic face without colour); None when the textured renders were not made.
    network_textured_recognition : (M, Q, S, T) float64 or None
        The network's recognition of textured renders among the textured humans only (their own
        seeded trials); NaN for styles without colour; None with fewer than 3 textured humans.
    """

    methods: tuple
    thresholds: np.ndarray
    styles: tuple
    humans: tuple
    geometry_distance: np.ndarray
    texture_delta_e: np.ndarray
    recognition: np.ndarray
    recognition_noiseless: np.ndarray
    observer: ProportionObserver
    questionnaires: int
    seed: int
    seconds: float
    texture_resolution: int | None
    network_observer: dict | None = None
    network_humans: np.ndarray | None = None
    network_artistic: np.ndarray | None = None
    network_results: np.ndarray | None = None
    network_distance: np.ndarray | None = None
    network_recognition: np.ndarray | None = None
    network_style_recognition: np.ndarray | None = None
    network_textured_distance: np.ndarray | None = None
    network_textured_recognition: np.ndarray | None = None

    @property
    def has_network(self) -> bool:
        """Whether the network observer judged this evaluation too."""
        return self.network_observer is not None

    def network_style_distance(self) -> np.ndarray:
        """Mean network distance (M, T) from the artistic faces over styles and humans."""
        return self._network("network_distance").mean(axis=(1, 2))

    def network_recognition_rate(self) -> np.ndarray:
        """The network's recognition rate (M, Q, T) of each questionnaire over all styles."""
        return self._network("network_recognition").mean(axis=2)

    def network_style_rate(self) -> np.ndarray | None:
        """The network's style K-AFC rate (M, T) over all styles and humans; None with one style."""
        self._network("network_distance")
        rates = self.network_style_recognition
        return None if rates is None else rates.mean(axis=1)

    def _network(self, name: str) -> np.ndarray:
        value = getattr(self, name)
        if value is None:
            raise ParameterError("this evaluation ran without the network observer")
        return value

    def style_distance(self) -> np.ndarray:
        """Mean geometry distance (M, T) over styles and humans."""
        return self.geometry_distance.mean(axis=(1, 2))

    def texture_difference(self) -> np.ndarray:
        """Mean ΔE (M, T) over the measured results (NaN if none was measured)."""
        measured = np.isfinite(self.texture_delta_e)
        total = np.where(measured, self.texture_delta_e, 0.0).sum(axis=(1, 2))
        count = measured.sum(axis=(1, 2))
        return np.divide(total, count, out=np.full(total.shape, np.nan), where=count > 0)

    def recognition_rate(self, noiseless: bool = False) -> np.ndarray:
        """Recognition rate (M, Q, T) of each questionnaire over all styles."""
        return (self.recognition_noiseless if noiseless else self.recognition).mean(axis=2)

    @property
    def textured_humans(self) -> int:
        """How many humans had their texture measured (in at least one style)."""
        return int(np.isfinite(self.texture_delta_e).any(axis=(0, 1, 3)).sum())


def _plain(face) -> Face:
    """The geometry of a face only: without colour the blend skips the texture space, whose
    construction (two 1024² HSV splits) would cost ten times the geometry's; the geometry result
    does not depend on it (scores are normalised per space)."""
    return Face(face.vertices, face.faces, face.uv, name=face.name)


def _unique_names(names: list[str]) -> tuple:
    """Names made distinct (the report keys styles by name) by numbering repeats."""
    seen: dict[str, int] = {}
    unique = []
    for name in names:
        seen[name] = seen.get(name, 0) + 1
        unique.append(name if seen[name] == 1 else f"{name} ({seen[name]})")
    return tuple(unique)


def _has_colour(face) -> bool:
    return face.texture is not None or face.vertex_colors is not None


def evaluate(
    model,
    humans: Sequence[Face],
    artistic: Sequence,
    *,
    thresholds: Sequence[float] = DEFAULT_THRESHOLDS,
    questionnaires: int = DEFAULT_QUESTIONNAIRES,
    seed: int = 0,
    observer: ProportionObserver | None = None,
    network=None,
    progress: Progress | None = None,
) -> Evaluation:
    """Sweep every method over the thresholds for every human and artistic face, and judge it.

    Parameters
    ----------
    model : FaceModel
    humans : sequence of Face
        At least 3, in the reference topology. Those with a colour also have their texture's
        retention measured (the geometry and the identity are measured for all).
    artistic : sequence of Face or Registration
        The styles, in the reference topology or registered to it.
    thresholds : sequence of float
        At least two distinct values in [0, 1].
    questionnaires : int
    seed : int
        Of the questionnaires (the same for every method and threshold).
    observer : ProportionObserver, optional
        Default: ``ProportionObserver.of_population(model.reference)``.
    network : observer.Describer, optional
        A second, network observer (``embody.recognition.NetworkObserver``): an object whose
        ``descriptors(vertices (N, n, 3), textures=None)`` returns (N, D) descriptors and whose
        ``describe()`` returns its definition. Every result, human and artistic face is then
        described (grey; and textured for the humans and styles with a colour), and the
        ``network_`` fields are filled in (``observer`` module).
    progress : callable(fraction, message), optional

    Returns
    -------
    Evaluation
    """
    started = time.perf_counter()
    check_counts(len(humans), questionnaires=questionnaires)
    if not artistic:
        raise ParameterError("give at least one artistic face")
    thresholds = check_thresholds(thresholds)
    styles = [a.face if isinstance(a, Registration) else a for a in artistic]
    observer = observer if observer is not None else ProportionObserver.of_population(model.reference)
    report = progress or (lambda fraction, message: None)
    landmarks = model.reference.landmarks
    work_map = model.texture.work_map if model.texture is not None else None
    shape = (len(MODES), len(styles), len(humans), len(thresholds))
    distance = np.empty(shape)
    delta_e = np.full(shape, np.nan)
    marks = np.empty(shape + (len(landmarks), 3))
    # Descending t lets identity engineering add components incrementally, as a slider does.
    order = np.argsort(-thresholds)
    textured = [_has_colour(h) for h in humans]
    # A textured blend costs about ten geometry blends (its construction splits two 1024² textures).
    units = len(styles) * len(humans) * len(MODES) * (1 + 10 * np.mean(textured))
    seen = None
    if network is not None:
        seen = _NetworkSweep(network, model.reference, humans, styles, shape, textures=work_map is not None)
    if seen is not None:
        # Each face the network is shown (render, chip, ResNet) costs about 1.5 geometry blends.
        units += (
            NETWORK_FACE_UNITS * len(MODES) * len(styles) * len(thresholds) * (len(humans) + sum(textured))
        )
        report(0.0, "the network observer: humans and artistic faces")
        seen.describe_inputs()
    done = 0.0
    for s, style in enumerate(styles):
        style_plain = _plain(style)
        style_lab = None
        if work_map is not None and _has_colour(style):
            style_lab = texture_lab(
                seen.style_textures[s] if seen is not None else _reference_texture(style, model), work_map
            )
        for h, human in enumerate(humans):
            report(done / units, f"{style.name or f'style {s + 1}'}, human {h + 1}/{len(humans)}")
            for m, mode in enumerate(MODES):
                blend = IdentityBlend(model, _plain(human), style_plain, mode=mode)
                batch = np.empty((len(thresholds),) + style.vertices.shape) if seen is not None else None
                for k in order:
                    vertices = blend.vertices_at(thresholds[k])
                    marks[m, s, h, k] = vertices[landmarks]
                    distance[m, s, h, k] = geometry_distance(vertices, style.vertices)
                    if batch is not None:
                        batch[k] = vertices
                done += 1
                if seen is not None:
                    seen.describe_results(m, s, h, batch)
                    done += NETWORK_FACE_UNITS * len(thresholds)
                if style_lab is not None and textured[h]:
                    blend = IdentityBlend(model, human, style, mode=mode)
                    for k in order:
                        texture = blend.texture_at(thresholds[k])
                        delta_e[m, s, h, k] = texture_delta_e(texture_lab(texture, work_map), style_lab)
                        if seen is not None and seen.textured_style(s):
                            # The textured blend's geometry is the plain one's (tested).
                            seen.describe_textured_result(m, s, h, k, batch[k], texture)
                    done += 10
                    if seen is not None and seen.textured_style(s):
                        done += NETWORK_FACE_UNITS * len(thresholds)
    report(1.0, "questionnaires")
    human_features = proportions(np.stack([h.vertices[landmarks] for h in humans]))
    features = proportions(marks)
    recognition = np.empty((len(MODES), questionnaires, len(styles), len(thresholds)))
    noiseless = np.empty_like(recognition)
    perfect = observer.without_noise()
    for m in range(len(MODES)):
        for k in range(len(thresholds)):
            results = features[m, :, :, k]
            recognition[m, :, :, k] = recognition_rates(
                observer, human_features, results, questionnaires, seed
            )
            noiseless[m, :, :, k] = recognition_rates(perfect, human_features, results, questionnaires, seed)
    return Evaluation(
        methods=MODES,
        thresholds=thresholds,
        styles=_unique_names([style.name or f"style {s + 1}" for s, style in enumerate(styles)]),
        humans=tuple(h.name or f"human {i + 1}" for i, h in enumerate(humans)),
        geometry_distance=distance,
        texture_delta_e=delta_e,
        recognition=recognition,
        recognition_noiseless=noiseless,
        observer=observer,
        questionnaires=questionnaires,
        seed=seed,
        seconds=time.perf_counter() - started,
        texture_resolution=None if work_map is None else work_map.size,
        **(seen.judge(questionnaires, seed) if seen is not None else {}),
    )


def _reference_texture(face, model):
    from .texture import reference_layout_texture

    return reference_layout_texture(face, model.reference)


class _NetworkSweep:
    """The network observer's part of a sweep: the descriptors it collects, and its answers."""

    def __init__(self, network, reference, humans, styles, shape, textures: bool):
        from .texture import reference_layout_texture

        self.network = network
        # Textured results are made with a model that has a texture space, for a human and a style with a colour.
        self.textures = textures and any(map(_has_colour, humans)) and any(map(_has_colour, styles))
        self.humans, self.styles = humans, styles
        self.shape = shape
        self.style_textures = [
            reference_layout_texture(style, reference) if _has_colour(style) else None for style in styles
        ]
        self.human_textures = [
            reference_layout_texture(human, reference) if _has_colour(human) else None for human in humans
        ]
        self.results = None
        self.textured_results = None

    def describe_inputs(self) -> None:
        self.human_descriptors = self.network.descriptors(np.stack([h.vertices for h in self.humans]))
        self.artistic_descriptors = self.network.descriptors(np.stack([s.vertices for s in self.styles]))
        size = self.human_descriptors.shape[1]
        self.results = np.empty(self.shape + (size,))
        self.textured_humans = np.full((len(self.humans), size), np.nan)
        self.textured_artistic = np.full((len(self.styles), size), np.nan)
        for index, texture in enumerate(self.human_textures if self.textures else ()):
            if texture is not None:
                self.textured_humans[index] = self.network.descriptors(
                    self.humans[index].vertices[None], [texture]
                )[0]
        for index, texture in enumerate(self.style_textures if self.textures else ()):
            if texture is not None:
                self.textured_artistic[index] = self.network.descriptors(
                    self.styles[index].vertices[None], [texture]
                )[0]
        if self.textures:
            self.textured_results = np.full(self.results.shape, np.nan)

    def textured_style(self, s: int) -> bool:
        return self.textured_results is not None and self.style_textures[s] is not None

    def describe_results(self, m: int, s: int, h: int, vertices: np.ndarray) -> None:
        self.results[m, s, h] = self.network.descriptors(vertices)

    def describe_textured_result(self, m: int, s: int, h: int, k: int, vertices: np.ndarray, texture) -> None:
        self.textured_results[m, s, h, k] = self.network.descriptors(vertices[None], [texture])[0]

    def judge(self, questionnaires: int, seed: int) -> dict:
        """The ``network_`` fields of the Evaluation."""
        from .observer import descriptor_distance, network_recognition_rates, style_recognition_rates

        methods, styles, _, steps = self.shape
        recognition = np.empty((methods, questionnaires, styles, steps))
        for m in range(methods):
            for k in range(steps):
                recognition[m, :, :, k] = network_recognition_rates(
                    self.human_descriptors, self.results[m, :, :, k], questionnaires, seed
                )
        fields = {
            "network_observer": self.network.describe() if hasattr(self.network, "describe") else {},
            "network_humans": self.human_descriptors,
            "network_artistic": self.artistic_descriptors,
            "network_results": self.results,
            "network_distance": descriptor_distance(
                self.results, self.artistic_descriptors[None, :, None, None]
            ),
            "network_recognition": recognition,
            "network_style_recognition": (
                style_recognition_rates(self.results, self.artistic_descriptors, seed) if styles > 1 else None
            ),
        }
        if self.textured_results is not None:
            fields["network_textured_distance"] = descriptor_distance(
                self.textured_results, self.textured_artistic[None, :, None, None]
            )
            humans = np.flatnonzero(np.isfinite(self.textured_humans).all(axis=1))
            coloured = np.flatnonzero(np.isfinite(self.textured_artistic).all(axis=1))
            if len(humans) >= CANDIDATES and len(coloured):
                rates = np.full((methods, questionnaires, styles, steps), np.nan)
                for m in range(methods):
                    for k in range(steps):
                        results = self.textured_results[m][np.ix_(coloured, humans)][:, :, k]
                        rates[m][:, coloured, k] = network_recognition_rates(
                            self.textured_humans[humans], results, questionnaires, seed
                        )
                fields["network_textured_recognition"] = rates
        return fields


STYLE_MEASURES = ("geometry", "network")
"""What ``equal_retention`` can hold equal: the geometric distance from the artistic face, or the
network's descriptor distance from it."""


@dataclass(frozen=True, eq=False)
class EqualRetention:
    """Each method's recognition interpolated at common levels of one style-retention measure.

    Attributes
    ----------
    measure : str
        ``"geometry"`` (mean geometry distance from the artistic face) or ``"network"`` (mean
        network descriptor distance from it).
    levels : (L,) float64
        Mean distances in that measure, within the range every method reaches.
    thresholds : (M, L) float64
        The t at which each method reaches each level (interpolated).
    texture_delta_e : (M, L) float64
        Its mean texture ΔE there (NaN when not measured).
    recognition, recognition_noiseless : (M, Q, L) float64
        Each questionnaire's recognition rate there, interpolated along that questionnaire's curve.
    monotone : (M,) bool
        Whether the method's mean distance falls strictly as t rises (else the curve is taken
        in order of distance).
    geometry_distance : (M, L) float64
        The mean geometry distance there (the levels themselves for the geometric measure).
    network_distance : (M, L) float64 or None
        The mean network distance there; None without the network observer.
    network_recognition : (M, Q, L) float64 or None
        The network's recognition rate there, per questionnaire; None without it.
    """

    levels: np.ndarray
    thresholds: np.ndarray
    texture_delta_e: np.ndarray
    recognition: np.ndarray
    recognition_noiseless: np.ndarray
    monotone: np.ndarray
    measure: str = "geometry"
    geometry_distance: np.ndarray | None = None
    network_distance: np.ndarray | None = None
    network_recognition: np.ndarray | None = None


def equal_retention(
    evaluation: Evaluation, levels: Sequence[float] | None = None, measure: str = "geometry"
) -> EqualRetention:
    """Interpolate every method's curve at common style-retention levels.

    Parameters
    ----------
    evaluation : Evaluation
    levels : sequence of float, optional
        Mean distances in the measure; default ``EQUAL_RETENTION_LEVELS`` evenly spaced up to
        the largest distance that every method reaches (0, where every method gives the
        artistic face, is left out).
    measure : str
        ``"geometry"`` (default) or ``"network"`` (needs an evaluation with the network observer).
    """
    if measure not in STYLE_MEASURES:
        raise ParameterError(f"the style measure must be one of {', '.join(STYLE_MEASURES)}, got {measure!r}")
    network = evaluation.has_network
    if measure == "network" and not network:
        raise ParameterError(
            "equal retention at network distance needs an evaluation with the network observer"
        )
    geometry = evaluation.style_distance()
    distance = geometry if measure == "geometry" else evaluation.network_style_distance()
    if levels is None:
        levels = (
            distance.max(axis=1).min() * np.arange(1, EQUAL_RETENTION_LEVELS + 1) / EQUAL_RETENTION_LEVELS
        )
    levels = np.asarray(levels, np.float64)
    curves = {
        "thresholds": evaluation.thresholds,
        "texture_delta_e": evaluation.texture_difference(),
        "geometry_distance": geometry,
    }
    rates = {
        "recognition": evaluation.recognition_rate(),
        "recognition_noiseless": evaluation.recognition_rate(noiseless=True),
    }
    if network:
        curves["network_distance"] = evaluation.network_style_distance()
        rates["network_recognition"] = evaluation.network_recognition_rate()
    methods = len(evaluation.methods)
    out = {name: np.empty((methods, len(levels))) for name in curves}
    out.update({name: np.empty((methods, evaluation.questionnaires, len(levels))) for name in rates})
    monotone = np.empty(methods, bool)
    for m in range(methods):
        order = np.lexsort((-evaluation.thresholds, distance[m]))
        x = distance[m, order]
        monotone[m] = bool(np.all(np.diff(distance[m]) < 0))
        for name, curve in curves.items():
            out[name][m] = np.interp(levels, x, (curve if curve.ndim == 1 else curve[m])[order])
        for name, source in rates.items():
            # Per questionnaire: the spread at a level is then the spread of real questionnaires.
            out[name][m] = np.stack(
                [np.interp(levels, x, questionnaire) for questionnaire in source[m][:, order]]
            )
    out[f"{measure}_distance"][:] = levels  # exactly, not through interpolation
    return EqualRetention(levels=levels, monotone=monotone, measure=measure, **out)


def _stats(rates: np.ndarray) -> dict:
    return {"mean": float(rates.mean()), "std": float(rates.std())}


def _round(array, digits: int = 6):
    return np.round(np.asarray(array, np.float64), digits).tolist()


def _finite(value) -> float | None:
    """A float, or None for NaN (JSON has no NaN)."""
    return None if value is None or not np.isfinite(value) else float(value)


def _nan_mean(values: np.ndarray) -> float | None:
    values = np.asarray(values, np.float64)
    return float(np.nanmean(values)) if np.isfinite(values).any() else None


def _nested(array: np.ndarray, digits: int = 6):
    """A NaN-holding array as nested lists with None for NaN."""
    rounded = np.round(np.asarray(array, np.float64), digits)
    return np.where(np.isfinite(rounded), rounded, None).tolist()


def method_label(method: str) -> str:
    """A method's name for people: ``METHOD_LABELS``, or the mode's own name for a mode without one."""
    return METHOD_LABELS.get(method, method)


def method_colour(method: str, index: int) -> str:
    """A method's colour in the plot: ``METHOD_COLOURS``, or a spare one by its index for another."""
    return METHOD_COLOURS.get(method, SPARE_COLOURS[index % len(SPARE_COLOURS)])


def _network_sweep_row(evaluation: Evaluation, m: int, k: int) -> dict:
    """The network observer's numbers of one method at one t (for the JSON's sweep)."""
    distance = evaluation.network_distance[m, :, :, k]
    recognition = evaluation.network_recognition[m, :, :, k]
    styles = evaluation.styles
    row = {
        "network_distance": float(distance.mean()),
        "network_distance_by_style": dict(zip(styles, _round(distance.mean(axis=1), 9))),
        "network_recognition": _stats(recognition.mean(axis=1)),
        "network_recognition_by_style": {style: _stats(recognition[:, s]) for s, style in enumerate(styles)},
        "network_style_recognition": None,
        "network_style_recognition_by_style": None,
        "network_textured_distance": None,
        "network_textured_recognition": None,
    }
    if evaluation.network_style_recognition is not None:
        by_style = evaluation.network_style_recognition[m, :, k]
        row["network_style_recognition"] = float(by_style.mean())
        row["network_style_recognition_by_style"] = dict(zip(styles, _round(by_style)))
    if evaluation.network_textured_distance is not None:
        row["network_textured_distance"] = _nan_mean(evaluation.network_textured_distance[m, :, :, k])
    if evaluation.network_textured_recognition is not None:
        rates = evaluation.network_textured_recognition[m, :, :, k]
        measured = np.isfinite(rates).all(axis=0)
        row["network_textured_recognition"] = _stats(rates[:, measured].mean(axis=1))
    return row


def _equal_rows(evaluation: Evaluation, equal: EqualRetention) -> dict:
    """An equal-retention table as plain data: per method, one row per level."""
    rows = {}
    for m, method in enumerate(evaluation.methods):
        rows[method] = []
        for i, level in enumerate(equal.levels):
            row = {
                f"{equal.measure}_distance": float(level),
                "t": float(equal.thresholds[m, i]),
                "texture_delta_e": _finite(equal.texture_delta_e[m, i]),
                "recognition": _stats(equal.recognition[m, :, i]),
                "recognition_noiseless": _stats(equal.recognition_noiseless[m, :, i]),
            }
            if equal.measure != "geometry" and equal.geometry_distance is not None:
                row["geometry_distance"] = float(equal.geometry_distance[m, i])
            if equal.network_recognition is not None:
                if equal.measure != "network":
                    row["network_distance"] = float(equal.network_distance[m, i])
                row["network_recognition"] = _stats(equal.network_recognition[m, :, i])
            rows[method].append(row)
    return {
        "measure": equal.measure,
        "monotone": dict(zip(evaluation.methods, equal.monotone.tolist())),
        "rows": rows,
    }


def report_data(
    evaluation: Evaluation,
    equal: EqualRetention,
    command: str | None = None,
    equal_network: EqualRetention | None = None,
) -> dict:
    """Every number of an evaluation as plain data (what the JSON holds).

    ``equal`` is the equal-retention table at geometric distance; ``equal_network`` the one at
    network distance (default: computed, for an evaluation with the network observer).
    """
    if equal_network is None and evaluation.has_network:
        equal_network = equal_retention(evaluation, measure="network")
    distance = evaluation.style_distance()
    texture = evaluation.texture_difference()
    rates = evaluation.recognition_rate()
    noiseless = evaluation.recognition_rate(noiseless=True)
    sweep = {}
    for m, method in enumerate(evaluation.methods):
        rows = []
        for k, t in enumerate(evaluation.thresholds):
            row = {
                "t": float(t),
                "geometry_distance": float(distance[m, k]),
                "geometry_distance_by_style": dict(
                    zip(evaluation.styles, _round(evaluation.geometry_distance[m, :, :, k].mean(axis=1), 9))
                ),
                "texture_delta_e": _finite(texture[m, k]),
                "texture_delta_e_by_style": {
                    style: _nan_mean(values)
                    for style, values in zip(evaluation.styles, evaluation.texture_delta_e[m, :, :, k])
                },
                "recognition": _stats(rates[m, :, k]),
                "recognition_by_style": {
                    style: _stats(evaluation.recognition[m, :, s, k])
                    for s, style in enumerate(evaluation.styles)
                },
                "recognition_noiseless": _stats(noiseless[m, :, k]),
            }
            if evaluation.has_network:
                row.update(_network_sweep_row(evaluation, m, k))
            rows.append(row)
        sweep[method] = rows
    equal_table = _equal_rows(evaluation, equal)
    data = {
        "command": command,
        "seconds": evaluation.seconds,
        "methods": {method: method_label(method) for method in evaluation.methods},
        "styles": list(evaluation.styles),
        "humans": list(evaluation.humans),
        "humans_with_texture_measured": evaluation.textured_humans,
        "thresholds": evaluation.thresholds.tolist(),
        "questionnaires": evaluation.questionnaires,
        "trials_per_questionnaire": len(evaluation.styles) * len(evaluation.humans),
        "seed": evaluation.seed,
        "chance": 1.0 / CANDIDATES,
        "paper": PAPER_RATES,
        "style_retention": {
            "geometry": "mean vertex distance from the artistic face / its bounding-box diagonal",
            "texture": "mean CIEDE2000 delta E over the face-area texels, both textures block-averaged "
            f"to {evaluation.texture_resolution} x {evaluation.texture_resolution}",
        },
        "observer": evaluation.observer.describe(),
        "sweep": sweep,
        "equal_retention": {"monotone": equal_table["monotone"], "rows": equal_table["rows"]},
        "per_face": {
            "axes": "method, style, human, t",
            "geometry_distance": _round(evaluation.geometry_distance, 9),
            "texture_delta_e": _nested(evaluation.texture_delta_e),
        },
        "per_questionnaire": {
            "axes": "method, questionnaire, style, t",
            "recognition": _round(evaluation.recognition),
            "recognition_noiseless": _round(evaluation.recognition_noiseless),
        },
        "network_observer": None,
    }
    if not evaluation.has_network:
        return data
    styles = len(evaluation.styles)
    data["style_retention"]["network"] = (
        "Euclidean distance between the descriptors of the result's and the artistic face's renders (grey)"
    )
    data["network_observer"] = {
        **evaluation.network_observer,
        "identity_question": "the same three-alternative trials as the proportion observer's (same seed, same "
        "distractors); the pick is the candidate whose descriptor is nearest the human's",
        "style_question": f"which of the {styles} artistic faces a result was made from: the nearest artistic "
        f"descriptor (chance 1/{styles})" + ("; trivial with one style, not reported" if styles < 2 else ""),
        "textured": "the humans with a texture and the styles with a colour are also rendered textured; their "
        "recognition is among the textured humans only (at least 3), with trials of its own",
        "descriptors": {
            "humans": _round(evaluation.network_humans, 8),
            "artistic": _round(evaluation.network_artistic, 8),
        },
    }
    data["equal_network_retention"] = _equal_rows(evaluation, equal_network)
    data["per_face"]["network_distance"] = _round(evaluation.network_distance, 9)
    data["per_face"]["network_textured_distance"] = (
        None
        if evaluation.network_textured_distance is None
        else _nested(evaluation.network_textured_distance, 9)
    )
    data["per_questionnaire"]["network_recognition"] = _round(evaluation.network_recognition)
    data["per_questionnaire"]["network_textured_recognition"] = (
        None
        if evaluation.network_textured_recognition is None
        else _nested(evaluation.network_textured_recognition)
    )
    data["network_style_recognition"] = {
        "axes": "method, style, t",
        "chance": 1.0 / styles,
        "rates": None
        if evaluation.network_style_recognition is None
        else _round(evaluation.network_style_recognition),
    }
    return data


CSV_COLUMNS = (
    "table",
    "method",
    "style",
    "t",
    "geometry_distance",
    "texture_delta_e",
    "recognition_mean",
    "recognition_std",
    "noiseless_mean",
    "noiseless_std",
    "network_distance",
    "network_recognition_mean",
    "network_recognition_std",
    "network_style_recognition",
    "network_textured_distance",
    "network_textured_recognition_mean",
    "network_textured_recognition_std",
)
"""The CSV's columns: the first ten are the proportion observer's (as they always were); the
``network_`` ones are empty for an evaluation without the network observer."""


def _number(value) -> str:
    return "" if value is None or not np.isfinite(value) else f"{value:.6g}"


def _mean_std(rates) -> tuple[str, str]:
    if rates is None:
        return "", ""
    rates = np.asarray(rates, np.float64)
    return _number(rates.mean()), _number(rates.std())


def csv_rows(
    evaluation: Evaluation, equal: EqualRetention, equal_network: EqualRetention | None = None
) -> list[dict]:
    """The sweep (overall and per style) and the equal-retention tables as CSV rows.

    Tables: ``sweep``; ``equal_retention`` (at equal geometric distance); and with the network
    observer ``equal_network_retention`` (at equal network distance, default computed).
    """
    if equal_network is None and evaluation.has_network:
        equal_network = equal_retention(evaluation, measure="network")
    rows = []
    distance, texture = evaluation.style_distance(), evaluation.texture_difference()
    rates, noiseless = evaluation.recognition_rate(), evaluation.recognition_rate(noiseless=True)
    network = evaluation.has_network

    def network_cells(m: int, k: int, s: int | None) -> tuple:
        if not network:
            return ("",) * 7
        pick = slice(None) if s is None else s
        recognition = evaluation.network_recognition[m, :, pick, k]
        if s is None:
            recognition = recognition.mean(axis=1)
        style = evaluation.network_style_recognition
        textured_distance = textured_rates = None
        if evaluation.network_textured_distance is not None:
            textured_distance = _nan_mean(evaluation.network_textured_distance[m, pick, :, k])
        if evaluation.network_textured_recognition is not None:
            values = evaluation.network_textured_recognition[m, :, pick, k]
            values = values[:, np.isfinite(values).all(axis=0)].mean(axis=1) if s is None else values
            textured_rates = values if np.isfinite(values).all() and values.size else None
        return (
            _number(evaluation.network_distance[m, pick, :, k].mean()),
            *_mean_std(recognition),
            "" if style is None else _number(style[m, pick, k].mean()),
            _number(textured_distance),
            *_mean_std(textured_rates),
        )

    for m, method in enumerate(evaluation.methods):
        for k, t in enumerate(evaluation.thresholds):
            rows.append(
                dict(
                    zip(
                        CSV_COLUMNS,
                        (
                            "sweep",
                            method,
                            "all",
                            _number(t),
                            _number(distance[m, k]),
                            _number(texture[m, k]),
                            *_mean_std(rates[m, :, k]),
                            *_mean_std(noiseless[m, :, k]),
                            *network_cells(m, k, None),
                        ),
                    )
                )
            )
            for s, style in enumerate(evaluation.styles):
                rows.append(
                    dict(
                        zip(
                            CSV_COLUMNS,
                            (
                                "sweep",
                                method,
                                style,
                                _number(t),
                                _number(evaluation.geometry_distance[m, s, :, k].mean()),
                                _number(_nan_mean(evaluation.texture_delta_e[m, s, :, k])),
                                *_mean_std(evaluation.recognition[m, :, s, k]),
                                *_mean_std(evaluation.recognition_noiseless[m, :, s, k]),
                                *network_cells(m, k, s),
                            ),
                        )
                    )
                )
    for table, levels in (("equal_retention", equal), ("equal_network_retention", equal_network)):
        if levels is None:
            continue
        for m, method in enumerate(evaluation.methods):
            for i in range(len(levels.levels)):
                network_rates = (
                    None if levels.network_recognition is None else levels.network_recognition[m, :, i]
                )
                rows.append(
                    dict(
                        zip(
                            CSV_COLUMNS,
                            (
                                table,
                                method,
                                "all",
                                _number(levels.thresholds[m, i]),
                                _number(levels.geometry_distance[m, i]),
                                _number(levels.texture_delta_e[m, i]),
                                *_mean_std(levels.recognition[m, :, i]),
                                *_mean_std(levels.recognition_noiseless[m, :, i]),
                                ""
                                if levels.network_distance is None
                                else _number(levels.network_distance[m, i]),
                                *_mean_std(network_rates),
                                "",
                                "",
                                "",
                                "",
                            ),
                        )
                    )
                )
    return rows


def _curves(ax, evaluation: Evaluation, x_values: np.ndarray, rates: np.ndarray, paper: bool = True) -> None:
    """One panel: each method's mean ± std rate (M, Q, T) (in %) against x (M, T), in order of t."""
    for m, method in enumerate(evaluation.methods):
        # In order of t: a curve that doubles back in x (texture ΔE need not grow as t falls) shows it.
        x = x_values[m]
        if not np.isfinite(x).all():
            continue
        colour = method_colour(method, m)
        mean, std = rates[m].mean(axis=0), rates[m].std(axis=0)
        ax.fill_between(x, mean - std, mean + std, color=colour, alpha=0.15, linewidth=0)
        ax.plot(x, mean, "o-", color=colour, markersize=3.5, label=method_label(method))
        for k, t in enumerate(evaluation.thresholds):
            if t in LABELLED_THRESHOLDS:
                ax.annotate(
                    f"t={t:g}",
                    (x[k], mean[k]),
                    textcoords="offset points",
                    xytext=LABEL_OFFSETS.get(method, DEFAULT_LABEL_OFFSET),
                    fontsize=7,
                    color=colour,
                )
    ax.axhline(100 / CANDIDATES, color="0.4", linestyle=":", linewidth=1, label="chance (1 in 3)")
    if paper:
        for method, rate in PAPER_RATES.items():
            ax.axhline(
                100 * rate,
                color=method_colour(method, 0),
                linestyle="--",
                linewidth=0.8,
                alpha=0.7,
                label=f"paper, {method_label(method)} (users' t)",
            )
    ax.set_xlim(left=0)
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)


def plot(evaluation: Evaluation, equal: EqualRetention, equal_network: EqualRetention | None = None) -> bytes:
    """The report's figure as PNG bytes: recognition against geometric and texture style retention;
    with the network observer a second row of its recognition, and both observers against the
    network's style distance too."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    network = evaluation.has_network
    if network and equal_network is None:
        equal_network = equal_retention(evaluation, measure="network")
    figure = Figure(figsize=(17, 10) if network else (12, 5), dpi=110)
    FigureCanvasAgg(figure)
    grid = (
        figure.subplots(2, 3, squeeze=False) if network else figure.subplots(1, 2, sharey=True, squeeze=False)
    )
    rates = 100 * evaluation.recognition_rate()
    geometry = 100 * evaluation.style_distance()
    geometry_label = "geometry: mean vertex distance from the artistic face (% of its diagonal)"
    texture_label = f"texture: mean CIEDE2000 ΔE from the artistic face ({evaluation.texture_resolution}²)"
    if not network:
        panels = [
            (grid[0, 0], geometry, rates, geometry_label, equal),
            (grid[0, 1], evaluation.texture_difference(), rates, texture_label, None),
        ]
    else:
        distance = evaluation.network_style_distance()
        network_rates = 100 * evaluation.network_recognition_rate()
        network_label = "network: mean descriptor distance from the artistic face"
        panels = [
            (grid[0, 0], geometry, rates, geometry_label, equal),
            (grid[0, 1], distance, rates, network_label, equal_network),
            (grid[0, 2], evaluation.texture_difference(), rates, texture_label, None),
            (grid[1, 0], geometry, network_rates, geometry_label, equal),
            (grid[1, 1], distance, network_rates, network_label, equal_network),
        ]
    for ax, x_values, y_values, label, levels in panels:
        _curves(ax, evaluation, x_values, y_values)
        ax.set_xlabel(label)
        if levels is not None:
            scale = 100 if levels.measure == "geometry" else 1
            for level in scale * levels.levels:
                ax.axvline(level, color="0.75", linewidth=0.6, zorder=0)
    grid[0, 0].set_ylabel(
        "proportion observer: recognition (%), mean ± std"
        if network
        else "recognition rate (%), mean ± std over questionnaires"
    )
    grid[0, 0].legend(loc="lower right", fontsize=8)
    if network:
        grid[1, 0].set_ylabel("network observer: recognition (%), mean ± std")
        _style_panel(grid[1, 2], evaluation)
    figure.suptitle(
        f"Identity against style: {len(evaluation.humans)} held-out humans × {len(evaluation.styles)} styles, "
        f"{evaluation.questionnaires} three-alternative questionnaires "
        f"(grey lines = equal-retention levels{'; top: the proportion observer, bottom: the network' if network else ''})",
        fontsize=10,
    )
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    return buffer.getvalue()


def _style_panel(ax, evaluation: Evaluation) -> None:
    """The network's style question (which artistic face was this made from?) against t."""
    styles = len(evaluation.styles)
    ax.set_xlabel("t")
    ax.set_ylabel(f"network: the result's style told among {styles} (%)")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 105)
    ax.grid(alpha=0.3)
    rates = evaluation.network_style_rate()
    if rates is None:
        ax.text(
            0.5,
            0.5,
            "one style: the style question is trivial",
            ha="center",
            va="center",
            transform=ax.transAxes,
        )
        return
    for m, method in enumerate(evaluation.methods):
        ax.plot(
            evaluation.thresholds,
            100 * rates[m],
            "o-",
            color=method_colour(method, m),
            markersize=3.5,
            label=method_label(method),
        )
    ax.axhline(100 / styles, color="0.4", linestyle=":", linewidth=1, label=f"chance (1 in {styles})")
    ax.legend(loc="lower right", fontsize=8)


def check_report_folder(folder: str | Path) -> Path:
    """Validate (and create) the report folder before any work is done for it.

    Raises
    ------
    OutputError
        It is a file, cannot be created, or is not writable.
    """
    import os

    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise OutputError("is a file, not a folder", folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise OutputError(f"cannot create the folder ({error.strerror})", folder) from None
    if not os.access(folder, os.W_OK):
        raise OutputError("folder is not writable", folder)
    return folder


def write_report(
    evaluation: Evaluation,
    folder: str | Path,
    equal: EqualRetention | None = None,
    command: str | None = None,
    equal_network: EqualRetention | None = None,
) -> list[Path]:
    """Write ``evaluation.json``, ``evaluation.csv`` and ``evaluation.png`` into ``folder``, atomically.

    ``equal`` and ``equal_network`` are the equal-retention tables at geometric and at network
    distance (computed when not given; the second only with the network observer).

    Returns
    -------
    paths : list of Path
    """
    folder = check_report_folder(folder)
    equal = equal if equal is not None else equal_retention(evaluation)
    if equal_network is None and evaluation.has_network:
        equal_network = equal_retention(evaluation, measure="network")
    paths = [folder / name for name in REPORT_NAMES]
    text = json.dumps(report_data(evaluation, equal, command, equal_network), indent=1)
    table = io.StringIO()
    writer = csv.DictWriter(table, fieldnames=CSV_COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(csv_rows(evaluation, equal, equal_network))
    figure = plot(evaluation, equal, equal_network)
    for path, content in zip(paths, (text.encode(), table.getvalue().encode(), figure)):
        with atomic_file(path) as stream:
            stream.write(content)
    return paths
