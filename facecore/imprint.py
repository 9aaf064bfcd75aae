"""The imprint, embody's default blend (docs/method.md): the human's deformation from the average
face composed onto the artistic face's own gradients, each triangle taking the amount
a = min(1, (1 − t) · g) with a gain g highest around the eyes, brows, nose and mouth, after the
artistic gradient has given up h(t) · a of its part in the human space:
F̃ = exp(a ω) · (I + a (S − I)) · (F_c + h(t) · a · (F_c° − F_c)).

``ImprintStyle`` is what it needs of one artistic face, ``Imprint`` of one human into it; the
per-update work is one fused kernel (``rotations.imprint_gradients``).
"""

from __future__ import annotations

import numba
import numpy as np

from .gradients import GeometryFeatures
from .model import FaceModel
from .rotations import imprint_gradients

IMPRINT_GAIN = 10.0
"""How many times sooner than the head's outline the inner face takes the human's deformation."""
HUMANISE_SHARE = 0.5
"""How much of the artistic face's part in the human space a triangle gives up, at full amount,
as t leaves 1 (small changes)."""
HUMANISE_SHARE_AT_ZERO = 0.5
"""The same at t = 0. The share is constant as shipped: growing it to 1 at t = 0 was measured
and not kept (docs/method.md, "How it was chosen")."""
HUMANISE_POWER = 2.0
"""How the share grows between the two as t falls: h(t) = HUMANISE_SHARE + (HUMANISE_SHARE_AT_ZERO
− HUMANISE_SHARE) · (1 − t)^HUMANISE_POWER."""
IMPRINT_REACH = 0.2
"""Reach of the gain around the inner-face landmarks, in inter-ocular distances."""
INNER_FACE_LANDMARKS = slice(17, 68)
"""iBUG-68 brows, nose, eyes and mouth (the jaw line, 0–16, is the outline)."""


def imprint_gains(reference, average: np.ndarray, gain: float = IMPRINT_GAIN) -> np.ndarray:
    """Each triangle's imprint gain g = 1 + gain · exp(−(d / IMPRINT_REACH)²).

    Parameters
    ----------
    reference : Reference
    average : (n, 3) float64
        The model's average face.
    gain : float

    Returns
    -------
    gains : (T,) float64
        d is the distance of the triangle's centre on the average face from the nearest
        inner-face landmark, in inter-ocular distances.
    """
    marks = average[reference.landmarks]
    eyes = [marks[36:42].mean(axis=0), marks[42:48].mean(axis=0)]
    interocular = np.linalg.norm(eyes[0] - eyes[1])
    nearest = _nearest_distances(average[reference.faces].mean(axis=1), marks[INNER_FACE_LANDMARKS])
    return 1.0 + gain * np.exp(-((nearest / interocular / IMPRINT_REACH) ** 2))


def humanise_share(
    t: float,
    share: float | None = None,
    at_zero: float | None = None,
    power: float | None = None,
) -> float:
    """The humanising share h(t) = share + (at_zero − share) · (1 − t)^power, non-increasing in t.

    The arguments default to ``HUMANISE_SHARE``, ``HUMANISE_SHARE_AT_ZERO`` and ``HUMANISE_POWER``.
    """
    share = HUMANISE_SHARE if share is None else share
    at_zero = HUMANISE_SHARE_AT_ZERO if at_zero is None else at_zero
    power = HUMANISE_POWER if power is None else power
    return share + (at_zero - share) * (1.0 - t) ** power


@numba.njit(cache=True, nogil=True)
def _nearest_distances(points, marks):
    """Distance (n,) from each point (n, 3) to the nearest of ``marks`` (m, 3): the minimum over
    the marks of ``np.linalg.norm(points - mark, axis=1)``, bit for bit (the same sum of squares,
    and the square root of the least is the least root), in 5 ms instead of 50."""
    out = np.empty(len(points))
    for i in range(len(points)):
        best = np.inf
        for m in range(len(marks)):
            d0, d1, d2 = points[i, 0] - marks[m, 0], points[i, 1] - marks[m, 1], points[i, 2] - marks[m, 2]
            best = min(best, d0 * d0 + d1 * d1 + d2 * d2)
        out[i] = np.sqrt(best)
    return out


class ImprintStyle:
    """What the imprint needs of one artistic face, prepared once.

    Parameters
    ----------
    model : FaceModel
    features : GeometryFeatures
        The artistic face's features.

    Attributes
    ----------
    gains : (T,) float64
        ``imprint_gains``.
    gradients : (T, 3, 3) float64
        The artistic face's gradients F_c.
    span_rotation, span_stretch : (T, 3), (T, 6) float64
        The artistic features' part in the human space, relative to its mean (the projection's
        reconstruction).
    humanise_change : (T, 3, 3) float64
        The whole way from F_c to the humanised gradient F_c°, the artistic features less their
        part in the human space: Δ = F_c° − F_c (the kernel takes h(t) · a of it).
    """

    def __init__(self, model: FaceModel, features: GeometryFeatures):
        n = model.reference.n_faces
        span = {}
        for name, space in model.spaces.items():
            coefficients = space.project(features.space(name))
            span[name] = (coefficients.astype(np.float32) @ space.basis).astype(np.float64)
        self.span_rotation = span["logR"].reshape(n, 3)
        self.span_stretch = span["S"].reshape(n, 6)
        self.gains = imprint_gains(model.reference, model.average)
        self.gradients = features.gradients()
        humanised = GeometryFeatures(
            features.log_rotation - self.span_rotation, features.stretch - self.span_stretch
        )
        self.humanise_change = humanised.gradients() - self.gradients


class Imprint:
    """One human prepared for the imprint into one style: their deformation from the average face.

    Parameters
    ----------
    model : FaceModel
    vertices : (n, 3) float64
        The human, in the reference topology.
    style : ImprintStyle

    Attributes
    ----------
    share : tuple of float
        ``HUMANISE_SHARE``, ``HUMANISE_SHARE_AT_ZERO`` and ``HUMANISE_POWER`` when it was made.
    full_base, full_change : (T, 3, 3) float64
        The human's whole deformation M = exp(ω) S times F_c and times Δ: the product where a
        has reached 1 is ``full_base + h(t) · full_change``.
    """

    def __init__(self, model: FaceModel, vertices: np.ndarray, style: ImprintStyle):
        # The human's features repaired: a turned-over triangle's rotation near π, scaled by a,
        # would spin it through every angle on the way.
        human = model.identity_features(vertices)
        self.style = style
        self.rotation = np.ascontiguousarray(human.log_rotation)
        self.stretch = np.ascontiguousarray(human.stretch)
        self.share = (HUMANISE_SHARE, HUMANISE_SHARE_AT_ZERO, HUMANISE_POWER)
        whole = human.gradients()
        self.full_base = whole @ style.gradients
        self.full_change = whole @ style.humanise_change

    def gradients(self, t: float, out: np.ndarray) -> np.ndarray:
        """The result's gradients (T, 3, 3) at t, written into ``out``."""
        style = self.style
        return imprint_gradients(
            t,
            humanise_share(t, *self.share),
            self.rotation,
            self.stretch,
            style.gains,
            style.gradients,
            style.humanise_change,
            self.full_base,
            self.full_change,
            out,
        )


def imprint_texture_change(space, tone: np.ndarray) -> np.ndarray:
    """The imprint's full texture change: the human's tone deviation from the average, within the
    texture space (its components' precomputed Poisson solutions), (2, M) float32.

    The deviation outside the space (the skin's fine detail) is left out: with it the change
    reached ΔE 0.82 from the artistic face at t = 0, three times identity engineering's 0.23.
    """
    # In the images' float32: a float64 product would first copy all of them (99 × 2 × M) to
    # float64, 30 ms of a crowd character's 300.
    coefficients = space.project(tone).astype(space.images.dtype)
    return np.tensordot(coefficients, space.images, axes=1)
