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


def sculpt_cartoon(reference: Reference, vertices: np.ndarray | None = None) -> np.ndarray:
    """A big-eyed, tiny-nosed, long-chinned cartoon sculpted from the neutral face (or from the
    given vertices, such as the whole head, with the same deformation), (n, 3) float64."""
    rest = reference.vertices if vertices is None else vertices
    landmarks = reference.vertices[reference.landmarks]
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


def sculpt_goblin(reference: Reference, vertices: np.ndarray) -> np.ndarray:
    """A long-nosed, pointy-chinned, big-eared goblin sculpted from (head) vertices, (n, 3) float64."""
    rest = vertices
    marks = reference.vertices[reference.landmarks]
    out = rest.copy()
    weight = _falloff(rest, marks[30], 4.0)
    out += weight[:, None] * np.array([0.0, -1.5, 4.5])
    weight = _falloff(rest, marks[30] + np.array([0, 0, 1.0]), 2.5)
    out += weight[:, None] * np.array([0.0, -1.2, 2.4])
    chin = marks[8]
    weight = _falloff(rest, chin, 5.0)
    out += weight[:, None] * np.array([0.0, -2.2, 1.8])
    for side in (-1.0, 1.0):
        ear = np.array([side * 7.6, 1.0, 2.0])
        weight = _falloff(rest, ear, 4.0)
        out += weight[:, None] * (
            (rest - ear) * np.array([0.9, 0.6, 0.2]) + np.array([side * 1.6, 1.8, -0.5])
        )
    brow = marks[[19, 24]].mean(axis=0)
    weight = _falloff(rest, brow, 5.0)
    out += weight[:, None] * np.array([0.0, -0.3, 0.9])
    return out


def sculpt_alien(reference: Reference, vertices: np.ndarray) -> np.ndarray:
    """A huge-craniumed, narrow-chinned, big-eyed alien sculpted from (head) vertices, (n, 3) float64."""
    rest = vertices
    marks = reference.vertices[reference.landmarks]
    out = rest.copy()
    crown = marks[27] + np.array([0.0, 9.0, -6.0])
    weight = _falloff(rest, crown, 14.0)
    out += 0.35 * weight[:, None] * (rest - crown) * np.array([1.0, 1.2, 1.0])
    for eye in EYE_LANDMARKS:
        centre = marks[list(eye)].mean(axis=0)
        weight = _falloff(rest, centre, 4.5)
        out += 0.7 * weight[:, None] * (rest - centre) * np.array([1.2, 0.8, 0.1])
    jaw = marks[8] + np.array([0.0, 2.0, -3.0])
    weight = _falloff(rest, jaw, 9.0)
    out += -0.3 * weight[:, None] * (rest - jaw) * np.array([1.0, 0.2, 0.3])
    nose = marks[30]
    weight = _falloff(rest, nose, 3.0)
    out += weight[:, None] * np.array([0.0, 0.0, -1.2])
    return out


def make_demo_faces(reference: Reference) -> tuple[np.ndarray, np.ndarray]:
    """The demo human (a held-out sample) and the sculpted cartoon, each (9409, 3) float64."""
    from .dataset import held_out_human

    return held_out_human(reference, DEMO_HUMAN_INDEX), sculpt_cartoon(reference)


def make_demo_textures(
    reference: Reference, human: np.ndarray, cartoon: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """1024² textures of the demo faces: the human's a held-out generated skin, the cartoon's a
    smooth pastel-green skin with rosy cheeks and lips and dark brows, in its own colours."""
    from .dataset import HELD_OUT_SEED_BASE
    from .skin import skin_texture, texture_seed
    from .texture import to_hsv, to_rgb
    from .uvlayout import full_map, pad_outside

    layout = full_map()
    human_texture, _ = skin_texture(
        human, reference.landmarks, layout, texture_seed(DEMO_HUMAN_INDEX, HELD_OUT_SEED_BASE)
    )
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


DEMO_MESHES = ("cartoon", "goblin", "alien", "human")


def cartoon_head(reference: Reference, eye_detail: int = 3) -> tuple[Face, dict[int, np.ndarray]]:
    """The demo cartoon as an artist would bring it: its whole head (face, back of head, neck)
    subdivided once, plus two eyeball spheres (icospheres of ``eye_detail`` subdivisions), with
    its 68 landmarks. Its correspondence to the reference is known by construction."""
    import trimesh

    cartoon = sculpt_cartoon(reference)
    head = reference.head_vertices.copy()
    head[: len(cartoon)] = cartoon
    vertices, faces = trimesh.remesh.subdivide(head, np.concatenate([reference.faces, reference.head_faces]))
    parts = [trimesh.Trimesh(vertices, faces, process=False)]
    marks = cartoon[reference.landmarks]
    for eye in EYE_LANDMARKS:
        ball = trimesh.creation.icosphere(eye_detail, radius=1.3)
        ball.apply_translation(marks[list(eye)].mean(axis=0) - [0, 0, 1.2])
        parts.append(ball)
    mesh = trimesh.util.concatenate(parts)
    face = Face(np.asarray(mesh.vertices), np.asarray(mesh.faces), name="cartoon-head.obj")
    return face, {i: marks[i] for i in range(68)}


def demo_mesh_path(name: str):
    """The shipped demo face ``name`` (one of ``DEMO_MESHES``) in a topology of its own, as a PLY
    with vertex colours and its ``.landmarks.json`` sidecar beside it."""
    from .reference import asset_path

    if name not in DEMO_MESHES:
        raise ValueError(f"no demo mesh {name!r}; there are {', '.join(DEMO_MESHES)}")
    return asset_path(f"demo_meshes/{name}.ply")
