"""The network observer's answers: questions put to face descriptors, whoever computed them.

A face-recognition network maps a face (its render) to a descriptor, a point in a space where
faces of one person lie close together. Given the descriptors (``embody.recognition`` computes
them with dlib's ResNet; this module is pure numpy), the network answers the evaluation's
questions by nearness:

- **Identity** (``network_recognition_rates``): the paper's three-alternative questionnaire of
  ``facecore.evaluate.recognition_rates``, with the same seeded draw of distractors: shown a
  human and three results of one style, method and t (its own and two other humans'), the network
  picks the result whose descriptor is nearest (Euclidean) the human's, ties broken at random.
- **Style** (``style_recognition_rates``): shown a result and the K artistic faces, which one was it
  made from? The nearest artistic descriptor is the pick (chance 1/K; with one style the
  question is trivial).
- **Style distance** (``descriptor_distance``): d(result, artistic), the Euclidean distance of
  their descriptors, a style-retention measure in the network's eyes.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from .errors import ParameterError
from .evaluate import DEFAULT_QUESTIONNAIRES, draw_trials, pick_highest, trial_candidates


class Describer(Protocol):
    """What ``evaluate(..., network=)`` needs of a network observer (``embody.recognition.NetworkObserver``)."""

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

    The trials are those of ``evaluate.recognition_rates`` with the same seed (the same
    distractors, ``evaluate.draw_trials``); the network picks the candidate whose descriptor is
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
