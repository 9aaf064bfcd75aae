"""Time registration against trimesh's ``nricp_amberg`` on the same input and schedule, in one run.

The input: a held-out sampled human, its face area subdivided on every fourth triangle (about 20k
vertices), vertex order shuffled, with its 68 landmarks; the truth is known (subdivision keeps the
original vertices). Both methods start from the same similarity alignment and run the same number
of stages and iterations (``STIFFNESS_SCHEDULE`` × ``ITERATIONS_PER_STAGE``).

    python tools/bench_registration.py [REPEATS]
"""

import sys
import time

import numpy as np
import trimesh

import facecore
from facecore.dataset import held_out_human
from facecore.registration import ITERATIONS_PER_STAGE, STIFFNESS_SCHEDULE, register, similarity


def main(repeats):
    reference = facecore.load_reference()
    truth = held_out_human(reference, 5)
    vertices, faces = trimesh.remesh.subdivide(truth, reference.faces, face_index=np.arange(0, reference.n_faces, 4))
    order = np.random.default_rng(1).permutation(len(vertices))
    face = facecore.Face(vertices[order], np.argsort(order)[faces], name="remeshed")
    landmarks = {i: truth[reference.landmarks[i]] for i in range(68)}
    diagonal = np.linalg.norm(truth.max(0) - truth.min(0))

    ours = []
    for _ in range(repeats):
        started = time.perf_counter()
        registration = register(face, reference, landmarks=landmarks)
        ours.append(time.perf_counter() - started)
    error = np.linalg.norm(registration.face.vertices - truth, axis=1) / diagonal

    target = trimesh.Trimesh(face.vertices, face.faces, process=False)
    indices = np.array(sorted(landmarks))
    scale, rotation, shift = similarity(reference.vertices[reference.landmarks[indices]], truth[reference.landmarks[indices]])
    source = trimesh.Trimesh(scale * reference.vertices @ rotation.T + shift, reference.faces, process=False)
    steps = [[stiffness, 10.0, 0.5, ITERATIONS_PER_STAGE] for stiffness in STIFFNESS_SCHEDULE]
    started = time.perf_counter()
    amberg = trimesh.registration.nricp_amberg(
        source, target, source_landmarks=reference.landmarks[indices], target_positions=truth[reference.landmarks[indices]],
        steps=steps,
    )
    amberg_seconds = time.perf_counter() - started
    amberg_error = np.linalg.norm(amberg - truth, axis=1) / diagonal
    print(f"input: {len(face.vertices)} vertices, {len(face.faces)} triangles, 68 landmarks; "
          f"schedule {len(STIFFNESS_SCHEDULE)} stages x {ITERATIONS_PER_STAGE} iterations")
    print(f"embody register: median {np.median(ours):.2f} s (runs: {', '.join(f'{s:.2f}' for s in ours)}); "
          f"vertex error median {100 * np.median(error):.3f} %, p95 {100 * np.percentile(error, 95):.3f} %")
    print(f"trimesh nricp_amberg: {amberg_seconds:.2f} s; vertex error median {100 * np.median(amberg_error):.3f} %, "
          f"p95 {100 * np.percentile(amberg_error, 95):.3f} %")
    print(f"speed-up: {amberg_seconds / np.median(ours):.1f}x")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 3)
