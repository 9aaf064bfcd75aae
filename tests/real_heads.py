"""The real test heads: artist-made meshes from Debian game data and PyPI/npm packages, in their
own units, topology and materials, each with a hand-made landmark sidecar (``tests/heads/NAME``;
sources and licences in each folder's SOURCE.md, rebuilt by ``tools/heads_debian.py`` and
``tools/heads_registry.py``)."""

from pathlib import Path

FOLDER = Path(__file__).parent / "heads"
SUFFIXES = (".glb", ".gltf", ".obj", ".ply")
CREATURES = (
    "frankie",
    "snoutx10k",
    "lugaru_rabbit",
    "lugaru_wolf",
    "kivy_suzanne",
    "gsimone_suzanne",
    "panda3d_panda",
    "panda3d_panda_classic",
)
HUMANS = ("ufoai_soldier_m01", "ufoai_soldier_f09", "mediapipe_canonical", "menpo3d_james", "tvb_face")


def head_path(name: str) -> Path:
    """The mesh file of a test head."""
    for suffix in SUFFIXES:
        path = FOLDER / name / f"{name}{suffix}"
        if path.exists():
            return path
    raise FileNotFoundError(f"no mesh for test head {name} in {FOLDER / name}")


HEADS = tuple(name for name in CREATURES + HUMANS if (FOLDER / name / f"{name}.landmarks.json").exists())


def turned_triangles(face, vertices) -> int:
    """Non-degenerate triangles of the artist mesh ``face`` that ``vertices`` turn over."""
    import numpy as np
    from conftest import non_degenerate

    from facecore.gradients import face_normals

    flipped = (
        np.einsum("ij,ij->i", face_normals(face.vertices, face.faces), face_normals(vertices, face.faces))
        <= 0
    )
    return int((flipped & non_degenerate(face.vertices, face.faces)).sum())


def seam_crack(face, vertices) -> float:
    """How far ``vertices`` moved apart copies of one point of the artist mesh (at a UV seam or a
    material border), at most, over its diagonal."""
    import numpy as np

    from facecore.registration import WELD_TOLERANCE, weld_by_position

    welded = weld_by_position(face.vertices, WELD_TOLERANCE * face.diagonal)
    order = np.argsort(welded, kind="stable")
    first = np.r_[0, np.flatnonzero(np.diff(welded[order])) + 1]
    leader = np.repeat(order[first], np.diff(np.r_[first, len(order)]))
    moved = vertices - face.vertices
    return float(np.linalg.norm(moved[order] - moved[leader], axis=1).max() / face.diagonal)


def likeness(model, registration, humans, **blend_options):
    """The people in a head at t = 0: the evaluation observer's 3-AFC rates over its seeded
    questionnaires, (Q,), and each result's mean vertex distance from the head and from its
    human (centred), (H,) each."""
    import numpy as np

    import facecore
    from facecore import evaluate

    marks = model.reference.landmarks
    results = np.array(
        [
            facecore.IdentityBlend(model, human, registration, **blend_options).vertices_at(0.0)
            for human in humans
        ]
    )
    observer = evaluate.ProportionObserver.of_population(model.reference)
    truth = np.array([evaluate.proportions(human.vertices[marks]) for human in humans])
    rates = evaluate.recognition_rates(
        observer, truth, np.array([[evaluate.proportions(r[marks]) for r in results]])
    )
    to_head = np.linalg.norm(results - registration.face.vertices, axis=2).mean(axis=1)
    to_human = np.array(
        [
            np.linalg.norm((r - r.mean(0)) - (h.vertices - h.vertices.mean(0)), axis=1).mean()
            for r, h in zip(results, humans)
        ]
    )
    return rates[:, 0], to_head, to_human
