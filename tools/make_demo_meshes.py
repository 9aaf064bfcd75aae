"""Write the demo faces that come in topologies of their own to ``assets/`` (development tool).

Three artistic heads (cartoon, goblin, alien) and one human: the whole ICT head sculpted, then
re-meshed by quadric decimation to a topology of its own, with eyeballs as separate parts for the
artistic ones, vertex colours, and a landmark sidecar. The true position of every reference
vertex is known by construction (the sculpted face), which the tests use.
"""

from pathlib import Path

import numpy as np
import trimesh

from facecore.dataset import HELD_OUT_SEED_BASE, held_out_human
from facecore.demo import EYE_LANDMARKS, sculpt_alien, sculpt_cartoon, sculpt_goblin
from facecore.reference import load_reference
from facecore.registration import write_landmarks
from facecore.skin import skin_texture, texture_seed
from facecore.texture import to_hsv, to_rgb
from facecore.uvlayout import TexelMap

FOLDER = Path(__file__).resolve().parents[1] / "assets" / "demo_meshes"
STYLES = {
    # name: (sculpt, target triangles, hue, saturation scale, value lift)
    "cartoon": (sculpt_cartoon, 14000, 0.36, 0.5, 0.5),
    "goblin": (sculpt_goblin, 9000, 0.22, 0.9, 0.2),
    "alien": (sculpt_alien, 20000, 0.68, 0.35, 0.45),
}


def head_mesh(reference, vertices):
    return trimesh.Trimesh(vertices, np.concatenate([reference.faces, reference.head_faces]), process=False)


def face_colours(reference, face_vertices, seed, hue=None, saturation=1.0, lift=0.0):
    layout = TexelMap.of(reference.uv, reference.faces, 256)
    texture, _ = skin_texture(face_vertices, reference.landmarks, layout, seed)
    hsv = to_hsv(texture).astype(np.float64)
    if hue is not None:
        hsv[..., 0] = hue
        hsv[..., 1] = np.clip(hsv[..., 1] * saturation + 0.1, 0, 1)
        hsv[..., 2] = np.clip(lift + (1 - lift) * hsv[..., 2], 0, 1)
    image = to_rgb(hsv)
    rows = np.clip(((1 - reference.uv[:, 1]) * 256).astype(int), 0, 255)
    cols = np.clip((reference.uv[:, 0] * 256).astype(int), 0, 255)
    return image[rows, cols]


def finish(reference, sculpted_head, colours_face, triangles, eyes, name):
    head = head_mesh(reference, sculpted_head)
    colours = np.vstack(
        [colours_face, np.tile(np.median(colours_face, axis=0), (len(sculpted_head) - 9409, 1))]
    )
    low = head.simplify_quadric_decimation(face_count=triangles)
    _, nearest = trimesh.proximity.ProximityQuery(head).vertex(low.vertices)
    parts = [
        trimesh.Trimesh(
            low.vertices, low.faces, vertex_colors=colours[nearest].astype(np.uint8), process=False
        )
    ]
    if eyes:
        marks = sculpted_head[reference.landmarks]
        for eye in EYE_LANDMARKS:
            corners = marks[list(eye)]
            radius = 0.42 * np.linalg.norm(corners[0] - corners[3])
            ball = trimesh.creation.icosphere(2, radius=radius)
            ball.apply_translation(corners.mean(axis=0) - [0, 0, 0.6 * radius])
            ball.visual.vertex_colors = np.tile([240, 240, 235, 255], (len(ball.vertices), 1))
            parts.append(ball)
    mesh = trimesh.util.concatenate(parts)
    mesh.export(FOLDER / f"{name}.ply")
    marks = sculpted_head[reference.landmarks]
    write_landmarks({i: marks[i] for i in range(68)}, FOLDER / f"{name}.landmarks.json")
    np.save(FOLDER / f"{name}.truth.npy", sculpted_head[:9409].astype(np.float32))
    print(f"{name}: {len(mesh.vertices)} vertices, {len(mesh.faces)} triangles")


def main():
    reference = load_reference()
    FOLDER.mkdir(exist_ok=True)
    (FOLDER / "__init__.py").write_text(
        '"""Demo faces in topologies of their own (made by tools/make_demo_meshes.py)."""\n'
    )
    for index, (name, (sculpt, triangles, hue, saturation, lift)) in enumerate(STYLES.items()):
        head = sculpt(reference, reference.head_vertices.copy())
        colours = face_colours(reference, head[:9409], (4242, index), hue, saturation, lift)
        finish(reference, head, colours, triangles, True, name)
    human_index = 11
    human = reference.identity_shapes(
        np.random.default_rng(HELD_OUT_SEED_BASE + human_index).standard_normal((1, 100)), head=True
    )[0]
    assert np.allclose(human[:9409], held_out_human(reference, human_index))
    colours = face_colours(reference, human[:9409], texture_seed(human_index, HELD_OUT_SEED_BASE))
    finish(reference, human, colours, 16000, False, "human")


if __name__ == "__main__":
    main()
