"""Time registration against trimesh's ``nricp_amberg`` on the same input and schedule, in one run.

The input: a held-out sampled human, its face area refined on every sixth triangle and on the
neighbours that closes (red-green, so the mesh stays one conforming surface; about 20k vertices),
vertex order shuffled, with its 68 landmarks; the truth is known (refinement keeps the original
vertices). Both methods start from the same similarity alignment and run the same number of
stages and iterations (``STIFFNESS_SCHEDULE`` × ``ITERATIONS_PER_STAGE``).

    python tools/bench_registration.py [REPEATS]
"""

import sys
import time

import numpy as np
import trimesh

import facecore
from facecore.dataset import held_out_human
from facecore.frames import similarity
from facecore.registration import ITERATIONS_PER_STAGE, STIFFNESS_SCHEDULE, register


def refine(vertices, faces, chosen):
    """Split the ``chosen`` triangles in four and close the refinement without T-junctions: a
    triangle with two or three split edges is split in four too, one with a single split edge in two."""
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    edges = mesh.edges_unique
    face_edges = mesh.faces_unique_edges  # edge k of a face is (corner k, corner k+1)
    split = np.zeros(len(edges), bool)
    split[face_edges[chosen].ravel()] = True
    while True:
        count = split[face_edges].sum(axis=1)
        grow = count == 2
        if not grow.any():
            break
        split[face_edges[grow].ravel()] = True
    middle = np.full(len(edges), -1)
    middle[split] = len(vertices) + np.arange(split.sum())
    out_vertices = np.vstack([vertices, vertices[edges[split]].mean(axis=1)])
    m = middle[face_edges]
    a, b, c = faces.T
    four = count == 3
    one = count == 1
    pieces = [faces[count == 0]]
    pieces += [
        np.c_[a, m[:, 0], m[:, 2]][four],
        np.c_[m[:, 0], b, m[:, 1]][four],
        np.c_[m[:, 2], m[:, 1], c][four],
        np.c_[m[:, 0], m[:, 1], m[:, 2]][four],
    ]
    for k in range(3):
        at = one & (m[:, k] >= 0)
        first, second, third = faces[:, k], faces[:, (k + 1) % 3], faces[:, (k + 2) % 3]
        pieces += [np.c_[first, m[:, k], third][at], np.c_[m[:, k], second, third][at]]
    return out_vertices, np.vstack(pieces)


def main(repeats):
    reference = facecore.load_reference()
    truth = held_out_human(reference, 5)
    vertices, faces = refine(truth, reference.faces, np.arange(0, reference.n_faces, 6))
    order = np.random.default_rng(1).permutation(len(vertices))
    face = facecore.Face(vertices[order], np.argsort(order)[faces], name="remeshed")
    landmarks = {i: truth[reference.landmarks[i]] for i in range(68)}
    diagonal = np.linalg.norm(truth.max(0) - truth.min(0))

    ours = []
    for _ in range(repeats):
        started = time.perf_counter()
        registration = register(face, reference, landmarks=landmarks)
        ours.append(time.perf_counter() - started)
    error = np.linalg.norm(registration.own_vertices - truth, axis=1) / diagonal

    target = trimesh.Trimesh(face.vertices, face.faces, process=False)
    indices = np.array(sorted(landmarks))
    scale, rotation, shift = similarity(
        reference.vertices[reference.landmarks[indices]], truth[reference.landmarks[indices]]
    )
    source = trimesh.Trimesh(scale * reference.vertices @ rotation.T + shift, reference.faces, process=False)
    steps = [[stiffness, 10.0, 0.5, ITERATIONS_PER_STAGE] for stiffness in STIFFNESS_SCHEDULE]
    started = time.perf_counter()
    amberg = trimesh.registration.nricp_amberg(
        source,
        target,
        source_landmarks=reference.landmarks[indices],
        target_positions=truth[reference.landmarks[indices]],
        steps=steps,
    )
    amberg_seconds = time.perf_counter() - started
    amberg_error = np.linalg.norm(amberg - truth, axis=1) / diagonal
    print(
        f"input: {len(face.vertices)} vertices, {len(face.faces)} triangles, 68 landmarks; "
        f"schedule {len(STIFFNESS_SCHEDULE)} stages x {ITERATIONS_PER_STAGE} iterations"
    )
    print(
        f"embody register: median {np.median(ours):.2f} s, p90 {np.percentile(ours, 90):.2f} s "
        f"(runs: {', '.join(f'{s:.2f}' for s in ours)}); "
        f"vertex error median {100 * np.median(error):.3f} %, p95 {100 * np.percentile(error, 95):.3f} %"
    )
    print(
        f"trimesh nricp_amberg: {amberg_seconds:.2f} s; vertex error median {100 * np.median(amberg_error):.3f} %, "
        f"p95 {100 * np.percentile(amberg_error, 95):.3f} %"
    )
    print(f"speed-up: {amberg_seconds / np.median(ours):.1f}x")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 3)
