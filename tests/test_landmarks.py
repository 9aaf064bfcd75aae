"""Landmark names, mirror partners and suggestions, on the shipped demo mesh of its own topology."""

import numpy as np
import pytest
import trimesh

import facecore
from facecore.demo import demo_mesh_path
from facecore.landmarks import GUIDED_ORDER, KEY_LANDMARKS, MIRROR, landmark_name, suggest_landmark
from facecore.registration import sidecar_landmarks


@pytest.fixture(scope="module")
def goblin():
    path = demo_mesh_path("goblin")
    face = facecore.load_face(path)
    return trimesh.Trimesh(face.vertices, face.faces, process=False), sidecar_landmarks(path)


def test_every_landmark_has_a_name_and_the_guided_order_covers_all_68_once():
    assert sorted(GUIDED_ORDER) == list(range(68))
    assert GUIDED_ORDER[: len(KEY_LANDMARKS)] == KEY_LANDMARKS
    assert len({landmark_name(i) for i in range(68)}) == 68
    with pytest.raises(ValueError):
        landmark_name(68)


def test_mirror_partners_are_symmetric_on_the_reference(reference):
    points = reference.vertices[reference.landmarks]
    for a, b in MIRROR.items():
        assert MIRROR[b] == a
        assert np.allclose(points[a] * [-1, 1, 1], points[b], atol=1e-3)


def test_no_suggestion_until_three_points(goblin, reference):
    mesh, truth = goblin
    assert suggest_landmark(45, {36: truth[36], 30: truth[30]}, reference, mesh) is None


def test_mirror_suggestion_lands_near_the_true_partner(goblin, reference):
    mesh, truth = goblin
    size = float(np.linalg.norm(np.ptp(mesh.vertices, axis=0)))
    placed = {i: truth[i] for i in (36, 45, 30, 8, 39, 48)}
    for index in (42, 54):
        guess = suggest_landmark(index, placed, reference, mesh)
        assert np.linalg.norm(guess - truth[index]) < 0.03 * size, index
        assert mesh.nearest.on_surface(guess[None])[1][0] < 1e-6 * size


def test_carried_over_suggestions_are_close_once_the_key_points_are_placed(goblin, reference):
    mesh, truth = goblin
    size = float(np.linalg.norm(np.ptp(mesh.vertices, axis=0)))
    placed = {i: truth[i] for i in KEY_LANDMARKS}
    errors = [
        np.linalg.norm(suggest_landmark(i, placed, reference, mesh) - truth[i]) / size
        for i in range(68)
        if i not in placed
    ]
    assert np.median(errors) < 0.05
