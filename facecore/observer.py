"""The observers: who answers the evaluation's three-alternative questionnaire, and how.

A questionnaire (``draw_trials``) is one trial per human per style: shown the human and three
results of one method, style and t (its own and two other humans'), the observer picks the one it
takes for that human, the highest score winning and ties broken at random (``pick_highest``). Both
observers answer the same seeded trials, so their rates are paired. Pure numpy.

- **The proportion observer** (``ProportionObserver``, ``recognition_rates``), fixed before any
  result (docs/results.md, "The observers"): it codes faces by 20 landmark proportions relative to a norm
  (norm-based coding, as caricature research does), sees them with a 3 % perceptual noise, and
  picks the candidate whose deviation from the candidates' mean points most nearly the way the
  human's deviation from the human norm does.
- **The network observer**: a face-recognition network maps a face (its render) to a descriptor,
  a point in a space where faces of one person lie close together. Given the descriptors
  (``embody.recognition`` computes them with dlib's ResNet), it answers by nearness:

  - *Identity* (``network_recognition_rates``): the proportion observer's trials; the network
    picks the result whose descriptor is nearest (Euclidean) the human's.
  - *Style* (``style_recognition_rates``): shown a result and the K artistic faces, which one was
    it made from? The nearest artistic descriptor is the pick (chance 1/K; with one style the
    question is trivial).
  - *Style distance* (``descriptor_distance``): d(result, artistic), the Euclidean distance of
    their descriptors, a style-retention measure in the network's eyes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from .dataset import DATASET_SEED, identity_weights
from .errors import ParameterError
from .reference import Reference

CANDIDATES = 3
DEFAULT_QUESTIONNAIRES = 200
TIE_TOLERANCE = 1e-12


def check_humans(count: int) -> None:
    """Validate the number of humans of a questionnaire: at least 3 (a trial shows three)."""
    if count < CANDIDATES:
        raise ParameterError(
            f"the number of humans must be at least {CANDIDATES} "
            f"(a trial shows three different humans), got {count}"
        )


def check_questionnaires(count: int) -> None:
    """Validate the number of questionnaires: at least one."""
    if count < 1:
        raise ParameterError(f"the number of questionnaires must be at least 1, got {count}")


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
    check_humans(count)
    check_questionnaires(questionnaires)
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
    """The automatic three-alternative observer (docs/results.md, "The observers": defined before any result).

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


class Describer(Protocol):
    """What ``sweep.evaluate(..., network=)`` needs of a network observer (``embody.recognition.NetworkObserver``)."""

    def descriptors(self, vertices: np.ndarray, textures=None) -> np.ndarray:
        """Descriptors (N, D) float64 of reference-topology faces (N, n, 3), optionally textured
        (N textures (F, F, 3) uint8 in the reference UV layout)."""

    def describe(self) -> dict:
        """Its definition as plain data (for the report)."""


def descriptor_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean distance along the last axis of two broadcastable descriptor arrays (..., D)."""
    return np.linalg.norm(np.asarray(a, np.float64) - np.asarray(b, np.float64), axis=-1)


def nearest(target: np.ndarray, candidates: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Which candidate is nearest the target, per trial.

    Parameters
    ----------
    target : (..., D) float64
    candidates : (..., C, D) float64
    rng : numpy.random.Generator
        Breaks ties (distances within 1e-12).

    Returns
    -------
    picks : (...) int64
    """
    return pick_highest(-descriptor_distance(np.asarray(target)[..., None, :], candidates), rng)


def _check_descriptors(array: np.ndarray, what: str, ndim: int) -> np.ndarray:
    array = np.asarray(array, np.float64)
    if array.ndim != ndim:
        raise ParameterError(f"{what} must have {ndim} axes, got shape {array.shape}")
    if not np.isfinite(array).all():
        raise ParameterError(f"{what} contain non-finite values (a face that was not described?)")
    return array


def network_recognition_rates(
    humans: np.ndarray,
    results: np.ndarray,
    questionnaires: int = DEFAULT_QUESTIONNAIRES,
    seed: int = 0,
) -> np.ndarray:
    """Recognition rates of the network over seeded three-alternative questionnaires.

    The trials are those of ``recognition_rates`` with the same seed (the same distractors,
    ``draw_trials``); the network picks the candidate whose descriptor is
    nearest the human's.

    Parameters
    ----------
    humans : (H, D) float64
        The humans' descriptors (H ≥ 3).
    results : (S, H, D) float64
        The descriptors of each style's result for each human.
    questionnaires, seed : int

    Returns
    -------
    rates : (Q, S) float64
        Fraction of each questionnaire's trials of each style answered correctly.
    """
    humans = _check_descriptors(humans, "human descriptors", 2)
    results = _check_descriptors(results, "result descriptors", 3)
    if results.shape[1:] != humans.shape:
        raise ParameterError(f"result descriptors {results.shape} do not match the humans' {humans.shape}")
    rng = np.random.default_rng(seed)
    shown = draw_trials(humans.shape[0], results.shape[0], questionnaires, rng)
    picks = nearest(
        np.broadcast_to(humans, shown.shape[:-1] + humans.shape[1:]), trial_candidates(results, shown), rng
    )
    return (picks == 0).mean(axis=-1)


def style_recognition_rates(results: np.ndarray, artistic: np.ndarray, seed: int = 0) -> np.ndarray:
    """The K-alternative style question: which of the artistic faces was each result made from?

    Parameters
    ----------
    results : (M, S, H, T, D) float64
        Descriptors of each method's result of each style for each human at each t.
    artistic : (S, D) float64
        The artistic faces' descriptors: every trial's candidates (K = S).
    seed : int
        For the tie-breaks.

    Returns
    -------
    rates : (M, S, T) float64
        Fraction of each style's results (over the humans) whose nearest artistic descriptor is
        that style's. 1 for a single style (the question is then trivial).
    """
    results = _check_descriptors(results, "result descriptors", 5)
    artistic = _check_descriptors(artistic, "artistic descriptors", 2)
    if results.shape[1] != artistic.shape[0] or results.shape[-1] != artistic.shape[1]:
        raise ParameterError(
            f"result descriptors {results.shape} do not match the artistic faces' {artistic.shape}"
        )
    rng = np.random.default_rng(seed)
    distances = descriptor_distance(results[..., None, :], artistic)  # (M, S, H, T, K)
    picks = pick_highest(-distances, rng)
    own = np.arange(artistic.shape[0])[None, :, None, None]
    return (picks == own).mean(axis=2)
