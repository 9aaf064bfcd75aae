"""Time the result on the artist's own mesh at 50k vertices, and count what turns or tears.

The input: the demo cartoon's whole head (face, back of head, neck) subdivided once, plus two
eyeball spheres, 49,910 vertices, registered with its 68 landmarks; the human is the demo human.
For every slider position t in 0, 0.025, …, 1 (three passes) it times the own-mesh stage of an
update (``IdentityBlend.timings["own_mesh"]``), and at t = 0, 0.25, 0.5 it counts the artist's
non-degenerate triangles turned over and how far the edges where the face region fades stretch.

    python tools/bench_own_mesh.py [--model PATH]

Without ``--model`` it builds a 100-face model (about half a minute).
"""

import argparse

import numpy as np
import trimesh

import facecore
from facecore.demo import cartoon_head
from facecore.model import build_model, load_model


def turned_and_torn(face, result, weights):
    before = trimesh.Trimesh(face.vertices, face.faces, process=False)
    after = trimesh.Trimesh(result.vertices, result.faces, process=False)
    corners = face.vertices[face.faces]
    squares = sum(((corners[:, (k + 1) % 3] - corners[:, k]) ** 2).sum(axis=1) for k in range(3))
    area = before.area_faces
    solid = (area >= 0.01 * np.median(area)) & (4 * np.sqrt(3) * area >= 0.1 * squares)
    turned = np.einsum("ij,ij->i", before.face_normals, after.face_normals) <= 0
    edges = before.edges_unique
    fading = (weights[edges].min(axis=1) < 0.999) & (weights[edges].max(axis=1) > 0.001)
    stretch = after.edges_unique_length[fading] / before.edges_unique_length[fading]
    return int((turned & solid).sum()), int(turned.sum()), stretch.min(), stretch.max()


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", help="a saved model (.npz); default: build 100 faces")
    args = parser.parse_args()
    reference = facecore.load_reference()
    model = load_model(args.model) if args.model else build_model(100)
    face, landmarks = cartoon_head(reference, eye_detail=4)
    blend = facecore.IdentityBlend(
        model, facecore.demo_faces()[0], facecore.register(face, reference, landmarks=landmarks)
    )
    positions = np.linspace(0.0, 1.0, 41)
    blend.own_vertices_at(0.5)
    times = []
    for _ in range(3):
        for t in positions:
            blend.own_vertices_at(t)
            times.append(1e3 * blend.timings["own_mesh"])
    print(f"{len(face.vertices)} vertices, {len(face.faces)} triangles")
    print(
        f"own-mesh stage of an update: median {np.median(times):.2f} ms, p90 {np.percentile(times, 90):.2f} ms "
        f"({len(times)} updates)"
    )
    for t in (0.0, 0.25, 0.5):
        solid, every, least, most = turned_and_torn(face, blend.at(t), blend.own_mesh.weights)
        print(
            f"t={t}: {solid} non-degenerate triangles turned ({every} with slivers); edges where the face "
            f"region fades stretched {least:.2f}-{most:.2f}"
        )
    same = np.abs(blend.at(1.0).vertices - face.vertices).max() / np.linalg.norm(
        np.ptp(face.vertices, axis=0)
    )
    print(f"t=1: largest move {same:.1e} of the diagonal")


if __name__ == "__main__":
    main()
