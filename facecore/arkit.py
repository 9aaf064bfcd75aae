"""ARKit's 52 blendshape names and the 15 Oculus visemes, made from ICT-FaceKit's shapes.

ICT-FaceKit names its shapes as ARKit does, with ``_L``/``_R`` for the subject's left and right,
and splits two of ARKit's (browInnerUp, cheekPuff) in halves; it has no tongue. The visemes are
weighted sums of the ARKit shapes (``VISEMES``, documented in docs/expressions.md), the way
avatar tools drive lip sync from a face rigged for tracking.
"""

from __future__ import annotations

import numpy as np

ARKIT_NAMES = (
    "eyeBlinkLeft", "eyeLookDownLeft", "eyeLookInLeft", "eyeLookOutLeft", "eyeLookUpLeft",
    "eyeSquintLeft", "eyeWideLeft", "eyeBlinkRight", "eyeLookDownRight", "eyeLookInRight",
    "eyeLookOutRight", "eyeLookUpRight", "eyeSquintRight", "eyeWideRight",
    "jawForward", "jawLeft", "jawRight", "jawOpen",
    "mouthClose", "mouthFunnel", "mouthPucker", "mouthLeft", "mouthRight",
    "mouthSmileLeft", "mouthSmileRight", "mouthFrownLeft", "mouthFrownRight",
    "mouthDimpleLeft", "mouthDimpleRight", "mouthStretchLeft", "mouthStretchRight",
    "mouthRollLower", "mouthRollUpper", "mouthShrugLower", "mouthShrugUpper",
    "mouthPressLeft", "mouthPressRight", "mouthLowerDownLeft", "mouthLowerDownRight",
    "mouthUpperUpLeft", "mouthUpperUpRight",
    "browDownLeft", "browDownRight", "browInnerUp", "browOuterUpLeft", "browOuterUpRight",
    "cheekPuff", "cheekSquintLeft", "cheekSquintRight", "noseSneerLeft", "noseSneerRight",
    "tongueOut",
)  # fmt: skip
"""ARKit's 52 blendshape locations, in Apple's order."""

UNAVAILABLE = ("tongueOut",)
"""ARKit shapes ICT-FaceKit has no data for (the face area has no tongue)."""

VISEME_NAMES = (
    "viseme_sil", "viseme_PP", "viseme_FF", "viseme_TH", "viseme_DD", "viseme_kk", "viseme_CH",
    "viseme_SS", "viseme_nn", "viseme_RR", "viseme_aa", "viseme_E", "viseme_I", "viseme_O", "viseme_U",
)  # fmt: skip
"""The 15 Oculus (Meta) visemes, by the names avatar tools give their morph targets."""

VISEMES: dict[str, dict[str, float]] = {
    "viseme_sil": {},
    "viseme_PP": {"mouthPressLeft": 0.5, "mouthPressRight": 0.5, "mouthRollLower": 0.3, "mouthRollUpper": 0.2},
    "viseme_FF": {"mouthRollLower": 0.6, "mouthUpperUpLeft": 0.3, "mouthUpperUpRight": 0.3, "jawOpen": 0.08},
    "viseme_TH": {"jawOpen": 0.2, "mouthLowerDownLeft": 0.2, "mouthLowerDownRight": 0.2, "mouthRollLower": 0.2},
    "viseme_DD": {"jawOpen": 0.25, "mouthStretchLeft": 0.25, "mouthStretchRight": 0.25},
    "viseme_kk": {"jawOpen": 0.3, "mouthStretchLeft": 0.35, "mouthStretchRight": 0.35},
    "viseme_CH": {"jawOpen": 0.2, "mouthFunnel": 0.6, "mouthUpperUpLeft": 0.2, "mouthUpperUpRight": 0.2},
    "viseme_SS": {"jawOpen": 0.1, "mouthStretchLeft": 0.45, "mouthStretchRight": 0.45, "mouthSmileLeft": 0.15,
                  "mouthSmileRight": 0.15},
    "viseme_nn": {"jawOpen": 0.2, "mouthStretchLeft": 0.2, "mouthStretchRight": 0.2, "mouthUpperUpLeft": 0.1,
                  "mouthUpperUpRight": 0.1},
    "viseme_RR": {"jawOpen": 0.2, "mouthFunnel": 0.4, "mouthPucker": 0.3},
    "viseme_aa": {"jawOpen": 0.6, "mouthLowerDownLeft": 0.2, "mouthLowerDownRight": 0.2},
    "viseme_E": {"jawOpen": 0.35, "mouthStretchLeft": 0.4, "mouthStretchRight": 0.4, "mouthSmileLeft": 0.2,
                 "mouthSmileRight": 0.2},
    "viseme_I": {"jawOpen": 0.25, "mouthStretchLeft": 0.5, "mouthStretchRight": 0.5, "mouthSmileLeft": 0.3,
                 "mouthSmileRight": 0.3},
    "viseme_O": {"jawOpen": 0.45, "mouthFunnel": 0.6, "mouthPucker": 0.2},
    "viseme_U": {"jawOpen": 0.15, "mouthPucker": 0.8, "mouthFunnel": 0.3},
}  # fmt: skip
"""Each viseme's weights on ARKit shapes. viseme_sil is the neutral face (a zero target, so that
lip-sync drivers find every name)."""


SIDEWAYS = ("jawLeft", "jawRight", "mouthLeft", "mouthRight")
"""ARKit shapes that move the whole jaw or mouth to one side: one ICT shape each, not a half."""


def ict_sources(name: str) -> tuple[str, ...]:
    """The ICT shapes an ARKit shape is the sum of: one, or both halves of a split one."""
    if name in SIDEWAYS:
        return (name,)
    for side, suffix in (("Left", "_L"), ("Right", "_R")):
        if name.endswith(side):
            return (name[: -len(side)] + suffix,)
    if name in ("browInnerUp", "cheekPuff"):
        return (name + "_L", name + "_R")
    return (name,)


def arkit_targets(names, deltas: np.ndarray, visemes: bool = True) -> dict[str, np.ndarray]:
    """Morph targets by ARKit name (and viseme name), from ICT-named shapes.

    Parameters
    ----------
    names : sequence of str
        ICT names of ``deltas``' shapes (``Expressions.names``).
    deltas : (k, n, 3) float64
        Each shape's displacement at weight 1.
    visemes : bool
        Add the 15 visemes after the ARKit shapes.

    Returns
    -------
    targets : dict of str to (n, 3) float64
        ARKit's shapes in Apple's order (tongueOut left out), then the visemes.
    """
    index = {name: k for k, name in enumerate(names)}
    targets = {}
    for name in ARKIT_NAMES:
        if name in UNAVAILABLE:
            continue
        targets[name] = sum(deltas[index[source]] for source in ict_sources(name))
    if visemes:
        zero = np.zeros_like(deltas[0])
        for viseme in VISEME_NAMES:
            targets[viseme] = sum(
                (weight * targets[name] for name, weight in VISEMES[viseme].items()), start=zero.copy()
            )
    return targets
