"""Shared fixtures: one small model per session, the shipped data, and a private cache folder."""

import numpy as np
import pytest

import facecore
from facecore.dataset import held_out_human
from facecore.model import build_model, save_model

TEST_FACES = 100


@pytest.fixture(scope="session", autouse=True)
def private_cache(tmp_path_factory):
    """Keep every test's model cache out of the user's cache folder."""
    folder = tmp_path_factory.mktemp("cache")
    patch = pytest.MonkeyPatch()
    patch.setenv("EMBODY_CACHE_DIR", str(folder))
    yield folder
    patch.undo()


@pytest.fixture(scope="session")
def reference():
    return facecore.load_reference()


@pytest.fixture(scope="session")
def model():
    """A model of 100 sampled humans (the smallest the spaces allow: K = 99)."""
    return build_model(TEST_FACES)


@pytest.fixture(scope="session")
def model_file(model, tmp_path_factory):
    return save_model(model, tmp_path_factory.mktemp("model") / "model.npz")


@pytest.fixture(scope="session")
def demo():
    return facecore.demo_faces()


@pytest.fixture(scope="session")
def held_out(reference):
    """A held-out sampled human as a Face (a seed the dataset never uses)."""
    return facecore.Face(held_out_human(reference, 3), reference.faces, reference.uv, name="held-out 3")


def diagonal(vertices):
    return float(np.linalg.norm(vertices.max(0) - vertices.min(0)))


def non_degenerate(vertices, faces):
    """Triangles that are not slivers: at least 1 % of the median area and of shape quality
    4√3·area/Σ edge² at least 0.1 (1 for an equilateral triangle)."""
    corners = vertices[faces]
    cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    squares = sum(((corners[:, (k + 1) % 3] - corners[:, k]) ** 2).sum(axis=1) for k in range(3))
    return (area >= 0.01 * np.median(area)) & (4 * np.sqrt(3) * area >= 0.1 * squares)


def turned_and_torn(face, result, weights):
    """Newly turned non-degenerate triangles of ``result`` against the artist mesh ``face``, and
    the least and most an edge where the face region fades (``weights`` between 0 and 1) stretched:
    a tear pulls such an edge long (without the smoothing over the artist's edges three of the four
    test heads reach 2.1–2.9× at t = 0); shrinking is the identity's own (big eyes going human)."""
    import trimesh

    before = trimesh.Trimesh(face.vertices, face.faces, process=False)
    after = trimesh.Trimesh(result.vertices, result.faces, process=False)
    turned = np.einsum("ij,ij->i", before.face_normals, after.face_normals) <= 0
    edges = before.edges_unique
    fading = (weights[edges].min(axis=1) < 0.999) & (weights[edges].max(axis=1) > 0.001)
    stretch = after.edges_unique_length[fading] / before.edges_unique_length[fading]
    return int((turned & non_degenerate(face.vertices, face.faces)).sum()), stretch.min(), stretch.max()


@pytest.fixture(scope="session")
def registered(model):
    """Every real test head (``tests/heads``) loaded and registered once: name → (face, registration)."""
    from real_heads import HEADS, head_path

    found = {}
    for name in HEADS:
        path = head_path(name)
        face = facecore.load_face(path)
        found[name] = face, facecore.register(face, model, path=path)
    return found


@pytest.fixture(scope="session")
def own_cartoon(reference):
    """The demo cartoon as an artist would bring it: its whole head (face, back of head, neck)
    re-triangulated, plus two eyeball spheres, with its 68 landmarks; and its registration."""
    from facecore.demo import cartoon_head, sculpt_cartoon
    from facecore.registration import register

    face, landmarks = cartoon_head(reference)
    registration = register(face, reference, landmarks=landmarks)
    return face, registration, sculpt_cartoon(reference)
