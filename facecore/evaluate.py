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
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from .blend import MODES, IdentityBlend, check_threshold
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
METHOD_LABELS = {"ie": "identity engineering", "linear": "linear interpolation", "transfer": "deformation transfer"}
TIE_TOLERANCE = 1e-12
LABELLED_THRESHOLDS = (0.0, 0.1, 0.3, 0.6)
LABEL_OFFSETS = {"ie": (5, -11), "linear": (4, -11), "transfer": (-16, 5)}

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


def population_landmarks(reference: Reference, count: int = POPULATION_FACES, seed: int = DATASET_SEED) -> np.ndarray:
    """Landmarks (count, 68, 3) float64 of the first ``count`` dataset humans (as ``sample_humans``)."""
    modes = reference.identity_modes[:, reference.landmarks].astype(np.float64)
    return reference.vertices[reference.landmarks] + np.einsum("nk,kij->nij", identity_weights(count, seed), modes)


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
    def of_population(cls, reference: Reference, count: int = POPULATION_FACES, weber: float = WEBER_FRACTION):
        """The observer whose norm is the first ``count`` faces of the default dataset (seed 2014)."""
        features = proportions(population_landmarks(reference, count))
        return cls(features.mean(axis=0), features.std(axis=0), float(weber),
                   f"the first {count} dataset humans (seed {DATASET_SEED})")

    def without_noise(self) -> "ProportionObserver":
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
            "proportions": [{"name": name, "landmark_pairs": [list(p) for p in group]} for name, group in PROPORTIONS],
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
    picks = observer.choose(np.broadcast_to(humans, shown.shape[:-1] + humans.shape[1:]),
                            trial_candidates(results, shown), rng)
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
        raise ParameterError(f"the number of humans must be at least {CANDIDATES} "
                             f"(a trial shows three different humans), got {humans}")
    if not 0 <= textured <= humans:
        raise ParameterError(f"the number of textured humans must be between 0 and the number of humans "
                             f"({humans}), got {textured}")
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
    done = 0.0
    for s, style in enumerate(styles):
        style_plain = _plain(style)
        style_lab = None
        if work_map is not None and _has_colour(style):
            from .texture import reference_layout_texture

            style_lab = texture_lab(reference_layout_texture(style, model.reference), work_map)
        for h, human in enumerate(humans):
            report(done / units, f"{style.name or f'style {s + 1}'}, human {h + 1}/{len(humans)}")
            for m, mode in enumerate(MODES):
                blend = IdentityBlend(model, _plain(human), style_plain, mode=mode)
                for k in order:
                    vertices = blend.vertices_at(thresholds[k])
                    marks[m, s, h, k] = vertices[landmarks]
                    distance[m, s, h, k] = geometry_distance(vertices, style.vertices)
                done += 1
                if style_lab is not None and textured[h]:
                    blend = IdentityBlend(model, human, style, mode=mode)
                    for k in order:
                        delta_e[m, s, h, k] = texture_delta_e(texture_lab(blend.texture_at(thresholds[k]), work_map),
                                                              style_lab)
                    done += 10
    report(1.0, "questionnaires")
    human_features = proportions(np.stack([h.vertices[landmarks] for h in humans]))
    features = proportions(marks)
    recognition = np.empty((len(MODES), questionnaires, len(styles), len(thresholds)))
    noiseless = np.empty_like(recognition)
    perfect = observer.without_noise()
    for m in range(len(MODES)):
        for k in range(len(thresholds)):
            results = features[m, :, :, k]
            recognition[m, :, :, k] = recognition_rates(observer, human_features, results, questionnaires, seed)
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
    )


@dataclass(frozen=True, eq=False)
class EqualRetention:
    """Each method's recognition interpolated at common levels of geometric style retention.

    Attributes
    ----------
    levels : (L,) float64
        Mean geometry distances from the artistic face, within the range every method reaches.
    thresholds : (M, L) float64
        The t at which each method reaches each level (interpolated).
    texture_delta_e : (M, L) float64
        Its mean texture ΔE there (NaN when not measured).
    recognition, recognition_noiseless : (M, Q, L) float64
        Each questionnaire's recognition rate there, interpolated along that questionnaire's curve.
    monotone : (M,) bool
        Whether the method's mean distance falls strictly as t rises (else the curve is taken
        in order of distance).
    """

    levels: np.ndarray
    thresholds: np.ndarray
    texture_delta_e: np.ndarray
    recognition: np.ndarray
    recognition_noiseless: np.ndarray
    monotone: np.ndarray


def equal_retention(evaluation: Evaluation, levels: Sequence[float] | None = None) -> EqualRetention:
    """Interpolate every method's curve at common geometric style-retention levels.

    Parameters
    ----------
    evaluation : Evaluation
    levels : sequence of float, optional
        Mean geometry distances; default ``EQUAL_RETENTION_LEVELS`` evenly spaced up to the
        largest distance that every method reaches (0, where every method gives the artistic
        face, is left out).
    """
    distance = evaluation.style_distance()
    if levels is None:
        levels = distance.max(axis=1).min() * np.arange(1, EQUAL_RETENTION_LEVELS + 1) / EQUAL_RETENTION_LEVELS
    levels = np.asarray(levels, np.float64)
    texture = evaluation.texture_difference()
    rates = evaluation.recognition_rate(), evaluation.recognition_rate(noiseless=True)
    methods = len(evaluation.methods)
    shape = (methods, len(levels))
    out_t, out_texture = np.empty(shape), np.empty(shape)
    out_rates = [np.empty((methods, evaluation.questionnaires, len(levels))) for _ in rates]
    monotone = np.empty(methods, bool)
    for m in range(methods):
        order = np.lexsort((-evaluation.thresholds, distance[m]))
        x = distance[m, order]
        monotone[m] = bool(np.all(np.diff(distance[m]) < 0))
        out_t[m] = np.interp(levels, x, evaluation.thresholds[order])
        out_texture[m] = np.interp(levels, x, texture[m, order])
        for source, target in zip(rates, out_rates):
            # Per questionnaire: the spread at a level is then the spread of real questionnaires.
            curves = source[m][:, order]
            target[m] = np.stack([np.interp(levels, x, curve) for curve in curves])
    return EqualRetention(levels, out_t, out_texture, out_rates[0], out_rates[1], monotone)


def _stats(rates: np.ndarray) -> dict:
    return {"mean": float(rates.mean()), "std": float(rates.std())}


def _round(array, digits: int = 6):
    return np.round(np.asarray(array, np.float64), digits).tolist()


def report_data(evaluation: Evaluation, equal: EqualRetention, command: str | None = None) -> dict:
    """Every number of an evaluation as plain data (what the JSON holds)."""
    distance = evaluation.style_distance()
    texture = evaluation.texture_difference()
    rates = evaluation.recognition_rate()
    noiseless = evaluation.recognition_rate(noiseless=True)
    sweep = {}
    for m, method in enumerate(evaluation.methods):
        rows = []
        for k, t in enumerate(evaluation.thresholds):
            rows.append({
                "t": float(t),
                "geometry_distance": float(distance[m, k]),
                "geometry_distance_by_style": dict(zip(evaluation.styles, _round(
                    evaluation.geometry_distance[m, :, :, k].mean(axis=1), 9))),
                "texture_delta_e": None if np.isnan(texture[m, k]) else float(texture[m, k]),
                "texture_delta_e_by_style": {
                    style: (None if not np.isfinite(values).any() else float(np.nanmean(values)))
                    for style, values in zip(evaluation.styles, evaluation.texture_delta_e[m, :, :, k])
                },
                "recognition": _stats(rates[m, :, k]),
                "recognition_by_style": {
                    style: _stats(evaluation.recognition[m, :, s, k]) for s, style in enumerate(evaluation.styles)
                },
                "recognition_noiseless": _stats(noiseless[m, :, k]),
            })
        sweep[method] = rows
    equal_rows = {
        method: [
            {
                "geometry_distance": float(level),
                "t": float(equal.thresholds[m, i]),
                "texture_delta_e": None if np.isnan(equal.texture_delta_e[m, i]) else float(equal.texture_delta_e[m, i]),
                "recognition": _stats(equal.recognition[m, :, i]),
                "recognition_noiseless": _stats(equal.recognition_noiseless[m, :, i]),
            }
            for i, level in enumerate(equal.levels)
        ]
        for m, method in enumerate(evaluation.methods)
    }
    return {
        "command": command,
        "seconds": evaluation.seconds,
        "methods": {method: METHOD_LABELS[method] for method in evaluation.methods},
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
        "equal_retention": {"monotone": dict(zip(evaluation.methods, equal.monotone.tolist())), "rows": equal_rows},
        "per_face": {
            "axes": "method, style, human, t",
            "geometry_distance": _round(evaluation.geometry_distance, 9),
            "texture_delta_e": [[[[None if np.isnan(v) else round(float(v), 6) for v in row] for row in style]
                                 for style in method] for method in evaluation.texture_delta_e],
        },
        "per_questionnaire": {
            "axes": "method, questionnaire, style, t",
            "recognition": _round(evaluation.recognition),
            "recognition_noiseless": _round(evaluation.recognition_noiseless),
        },
    }


CSV_COLUMNS = ("table", "method", "style", "t", "geometry_distance", "texture_delta_e",
               "recognition_mean", "recognition_std", "noiseless_mean", "noiseless_std")


def csv_rows(evaluation: Evaluation, equal: EqualRetention) -> list[dict]:
    """The sweep (overall and per style) and the equal-retention table as CSV rows."""
    rows = []
    distance, texture = evaluation.style_distance(), evaluation.texture_difference()
    rates, noiseless = evaluation.recognition_rate(), evaluation.recognition_rate(noiseless=True)

    def number(value):
        return "" if value is None or not np.isfinite(value) else f"{value:.6g}"

    for m, method in enumerate(evaluation.methods):
        for k, t in enumerate(evaluation.thresholds):
            rows.append(dict(zip(CSV_COLUMNS, ("sweep", method, "all", number(t), number(distance[m, k]),
                                               number(texture[m, k]), number(rates[m, :, k].mean()),
                                               number(rates[m, :, k].std()), number(noiseless[m, :, k].mean()),
                                               number(noiseless[m, :, k].std())))))
            for s, style in enumerate(evaluation.styles):
                measured = evaluation.texture_delta_e[m, s, :, k]
                style_texture = np.nanmean(measured) if np.isfinite(measured).any() else None
                by_style = evaluation.recognition[m, :, s, k]
                by_style_free = evaluation.recognition_noiseless[m, :, s, k]
                rows.append(dict(zip(CSV_COLUMNS, (
                    "sweep", method, style, number(t), number(evaluation.geometry_distance[m, s, :, k].mean()),
                    number(style_texture), number(by_style.mean()), number(by_style.std()),
                    number(by_style_free.mean()), number(by_style_free.std())))))
    for m, method in enumerate(evaluation.methods):
        for i, level in enumerate(equal.levels):
            rows.append(dict(zip(CSV_COLUMNS, (
                "equal_retention", method, "all", number(equal.thresholds[m, i]), number(level),
                number(equal.texture_delta_e[m, i]), number(equal.recognition[m, :, i].mean()),
                number(equal.recognition[m, :, i].std()), number(equal.recognition_noiseless[m, :, i].mean()),
                number(equal.recognition_noiseless[m, :, i].std())))))
    return rows


def plot(evaluation: Evaluation, equal: EqualRetention) -> bytes:
    """The report's figure as PNG bytes: recognition against geometric and texture style retention."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    colours = {"ie": "#1f77b4", "linear": "#ff7f0e", "transfer": "#2ca02c"}
    figure = Figure(figsize=(12, 5), dpi=110)
    FigureCanvasAgg(figure)
    axes = figure.subplots(1, 2, sharey=True)
    rates = 100 * evaluation.recognition_rate()
    distance = 100 * evaluation.style_distance()
    texture = evaluation.texture_difference()
    panels = ((axes[0], distance, "geometry: mean vertex distance from the artistic face (% of its diagonal)"),
              (axes[1], texture, f"texture: mean CIEDE2000 ΔE from the artistic face ({evaluation.texture_resolution}²)"))
    for ax, x_values, label in panels:
        for m, method in enumerate(evaluation.methods):
            # In order of t: a curve that doubles back in x (texture ΔE need not grow as t falls) shows it.
            x = x_values[m]
            if not np.isfinite(x).all():
                continue
            mean, std = rates[m].mean(axis=0), rates[m].std(axis=0)
            ax.fill_between(x, mean - std, mean + std, color=colours[method], alpha=0.15, linewidth=0)
            ax.plot(x, mean, "o-", color=colours[method], markersize=3.5, label=METHOD_LABELS[method])
            for k, t in enumerate(evaluation.thresholds):
                if t in LABELLED_THRESHOLDS:
                    ax.annotate(f"t={t:g}", (x[k], mean[k]), textcoords="offset points",
                                xytext=LABEL_OFFSETS[method], fontsize=7, color=colours[method])
        ax.axhline(100 / CANDIDATES, color="0.4", linestyle=":", linewidth=1, label="chance (1 in 3)")
        for method, rate in PAPER_RATES.items():
            ax.axhline(100 * rate, color=colours[method], linestyle="--", linewidth=0.8, alpha=0.7,
                       label=f"paper, {METHOD_LABELS[method]} (users' t)")
        ax.set_xlabel(label)
        ax.set_xlim(left=0)
        ax.grid(alpha=0.3)
    for level in 100 * equal.levels:
        axes[0].axvline(level, color="0.75", linewidth=0.6, zorder=0)
    axes[0].set_ylabel("recognition rate (%), mean ± std over questionnaires")
    axes[0].set_ylim(0, 100)
    axes[0].legend(loc="lower right", fontsize=8)
    figure.suptitle(
        f"Identity against style: {len(evaluation.humans)} held-out humans × {len(evaluation.styles)} styles, "
        f"{evaluation.questionnaires} three-alternative questionnaires (left: grey lines = equal-retention levels)",
        fontsize=10,
    )
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    return buffer.getvalue()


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


def write_report(evaluation: Evaluation, folder: str | Path, equal: EqualRetention | None = None,
                 command: str | None = None) -> list[Path]:
    """Write ``evaluation.json``, ``evaluation.csv`` and ``evaluation.png`` into ``folder``, atomically.

    Returns
    -------
    paths : list of Path
    """
    folder = check_report_folder(folder)
    equal = equal if equal is not None else equal_retention(evaluation)
    paths = [folder / name for name in REPORT_NAMES]
    text = json.dumps(report_data(evaluation, equal, command), indent=1)
    table = io.StringIO()
    writer = csv.DictWriter(table, fieldnames=CSV_COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(csv_rows(evaluation, equal))
    for path, content in zip(paths, (text.encode(), table.getvalue().encode(), plot(evaluation, equal))):
        with atomic_file(path) as stream:
            stream.write(content)
    return paths
