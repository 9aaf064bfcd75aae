"""The embedded demo faces: a held-out sampled human and a sculpted cartoon, both in the reference topology.

``sculpt_cartoon`` makes the artistic face from the ICT neutral face with smooth region
deformations placed at the landmarks: big eyes, a tiny nose, a long chin and a round, wide
cranium. ``tools/make_demo_faces.py`` runs it once and ships the result in ``assets/``.
"""

from __future__ import annotations

import functools

import numpy as np

from .meshio import Face
from .reference import Reference, asset_path, load_reference

DEMO_HUMAN_INDEX = 7
DEMO_ASSET = "demo_faces.npz"
DEMO_TEXTURES = ("demo_human.png", "demo_cartoon.png")
CARTOON_HUE = 0.36
"""The cartoon's skin hue, in turns: a pastel green."""

EYE_LANDMARKS = (range(36, 42), range(42, 48))
NOSE_LANDMARKS = range(27, 36)
CHIN_LANDMARKS = range(6, 11)


def _falloff(vertices: np.ndarray, centre: np.ndarray, radius: float) -> np.ndarray:
    """Smooth weight 1 at ``centre`` falling to 0 at ``radius`` (C¹, compact support)."""
    distance = np.linalg.norm(vertices - centre, axis=1) / radius
    return np.clip(1 - distance**2, 0, None) ** 2


def sculpt_cartoon(reference: Reference) -> np.ndarray:
    """A big-eyed, tiny-nosed, long-chinned cartoon sculpted from the neutral face, (9409, 3) float64."""
    rest = reference.vertices
    landmarks = rest[reference.landmarks]
    out = rest.copy()
    for eye in EYE_LANDMARKS:
        centre = landmarks[list(eye)].mean(axis=0)
        weight = _falloff(rest, centre, 5.5)
        out += 0.5 * weight[:, None] * (rest - centre) * np.array([1.0, 1.0, 0.2])
    nose_centre = landmarks[30] - np.array([0, 0.8, 2.0])
    weight = _falloff(rest, nose_centre, 5.0)
    out += -0.45 * weight[:, None] * (rest - nose_centre)
    chin = landmarks[list(CHIN_LANDMARKS)].mean(axis=0)
    weight = _falloff(rest, chin, 7.0)
    out += weight[:, None] * np.array([0.0, -2.6, 0.9])
    brow = landmarks[27] + np.array([0, 6.0, -4.0])
    weight = _falloff(rest, brow, 11.0)
    out += 0.12 * weight[:, None] * (rest - brow) * np.array([1.0, 1.0, 0.4])
    return out


def make_demo_faces(reference: Reference) -> tuple[np.ndarray, np.ndarray]:
    """The demo human (a held-out sample) and the sculpted cartoon, each (9409, 3) float64."""
    from .dataset import held_out_human

    return held_out_human(reference, DEMO_HUMAN_INDEX), sculpt_cartoon(reference)


def make_demo_textures(reference: Reference, human: np.ndarray, cartoon: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """1024² textures of the demo faces: the human's a held-out generated skin, the cartoon's a
    smooth pastel-green skin with rosy cheeks and lips and dark brows, in its own colours."""
    from .dataset import HELD_OUT_SEED_BASE
    from .skin import skin_texture, texture_seed
    from .texture import full_map, pad_outside, to_hsv, to_rgb

    layout = full_map()
    human_texture, _ = skin_texture(human, reference.landmarks, layout, texture_seed(DEMO_HUMAN_INDEX, HELD_OUT_SEED_BASE))
    base, _ = skin_texture(cartoon, reference.landmarks, layout, (DEMO_HUMAN_INDEX, 4242))
    hsv = to_hsv(base).astype(np.float64)
    reddish = np.clip(1.0 - np.abs(((hsv[..., 0] + 0.5) % 1.0) - 0.5) / 0.08, 0, 1) * (hsv[..., 1] > 0.45)
    hsv[..., 0] = (CARTOON_HUE - 0.36 * reddish) % 1.0
    hsv[..., 1] = np.clip(0.45 * hsv[..., 1] + 0.12, 0, 1)
    hsv[..., 2] = np.clip(0.55 + 0.45 * hsv[..., 2], 0, 1)
    cartoon_texture = pad_outside(to_rgb(hsv), layout.mask)
    return human_texture, cartoon_texture


@functools.lru_cache(maxsize=1)
def _demo_arrays() -> tuple[np.ndarray, np.ndarray]:
    with np.load(asset_path(DEMO_ASSET).open("rb")) as data:
        return data["human"].astype(np.float64), data["artistic"].astype(np.float64)


@functools.lru_cache(maxsize=1)
def _demo_textures() -> tuple[np.ndarray, np.ndarray]:
    from PIL import Image

    textures = []
    for name in DEMO_TEXTURES:
        with asset_path(name).open("rb") as stream:
            textures.append(np.asarray(Image.open(stream).convert("RGB"), dtype=np.uint8))
    return tuple(textures)


def demo_faces() -> tuple[Face, Face]:
    """The embedded default faces ``(human, artistic)``, textured, in the reference topology."""
    reference = load_reference()
    human, artistic = _demo_arrays()
    human_texture, artistic_texture = _demo_textures()
    make = functools.partial(Face, faces=reference.faces, uv=reference.uv)
    return (
        make(vertices=human.copy(), texture=human_texture, name="demo human"),
        make(vertices=artistic.copy(), texture=artistic_texture, name="demo cartoon"),
    )
