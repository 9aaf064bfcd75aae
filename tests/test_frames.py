"""Units and frames: the same head in m, dm, cm, mm or inches, Y-up or Z-up, gives the same character."""

import numpy as np
import pytest
from conftest import diagonal

import facecore
from facecore.demo import demo_mesh_path
from facecore.frames import AXIS_ROTATIONS, UNITS, Frame, units_frame
from facecore.registration import read_landmarks, sidecar_path

Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
"""Y-up to Z-up: the face's up (+Y) becomes +Z, its front (+Z) becomes −Y."""
TRANSFORMS = {
    "m": (0.01, np.eye(3)),
    "dm": (0.1, np.eye(3)),
    "mm": (10.0, np.eye(3)),
    "in": (1 / 2.54, np.eye(3)),
    "cm, Z up": (1.0, Z_UP),
    "m, Z up": (0.01, Z_UP),
}


def transformed(face, scale, rotation, landmarks=None):
    moved = face.with_vertices(scale * face.vertices @ rotation.T)
    if landmarks is None:
        return moved
    return moved, {i: scale * rotation @ p for i, p in landmarks.items()}


def test_axis_rotations_are_the_24_proper_ones():
    assert len(AXIS_ROTATIONS) == 24
    assert np.allclose(np.linalg.det(AXIS_ROTATIONS), 1.0)
    assert len({m.tobytes() for m in AXIS_ROTATIONS}) == 24


def test_a_centimetre_y_up_face_is_passed_through_untouched(demo, reference):
    human, _ = demo
    assert units_frame(reference.vertices, human.vertices).is_identity
    assert facecore.registration.canonical_face(human, reference) is human


@pytest.mark.parametrize("name", list(TRANSFORMS))
def test_units_and_axes_of_a_reference_topology_face_are_found(name, demo, reference):
    scale, rotation = TRANSFORMS[name]
    frame = units_frame(reference.vertices, transformed(demo[0], scale, rotation).vertices)
    assert frame.scale == pytest.approx(scale) and np.array_equal(frame.rotation, rotation)
    assert frame.describe() == name + ("" if "up" in name else ", Y up")


@pytest.mark.parametrize("name", list(TRANSFORMS))
def test_a_human_in_other_units_gives_the_same_character(name, model, demo, held_out):
    _, artistic = demo
    expected = facecore.IdentityBlend(model, held_out, artistic).at(0.2).vertices
    scale, rotation = TRANSFORMS[name]
    result = facecore.IdentityBlend(model, transformed(held_out, scale, rotation), artistic).at(0.2).vertices
    assert np.abs(result - expected).max() <= 1e-3 * diagonal(expected)


@pytest.fixture(scope="module")
def cartoon_mesh():
    path = demo_mesh_path("cartoon")
    return facecore.load_face(path), read_landmarks(sidecar_path(path))


@pytest.fixture(scope="module")
def cartoon_in_cm(model, held_out, cartoon_mesh):
    face, landmarks = cartoon_mesh
    registration = facecore.register(face, model, landmarks=landmarks)
    return registration, facecore.IdentityBlend(model, held_out, registration).at(0.0).vertices


@pytest.mark.slow
@pytest.mark.parametrize("name", list(TRANSFORMS))
def test_an_artist_mesh_in_other_units_gives_the_same_character_in_its_own(
    name, model, held_out, cartoon_mesh, cartoon_in_cm
):
    face, landmarks = cartoon_mesh
    registration_cm, expected = cartoon_in_cm
    scale, rotation = TRANSFORMS[name]
    moved, moved_landmarks = transformed(face, scale, rotation, landmarks)
    registration = facecore.register(moved, model, landmarks=moved_landmarks)
    assert registration.frame.unit == name.split(",")[0]
    assert (
        np.abs(registration.face.vertices - registration_cm.face.vertices).max()
        <= 1e-3 * registration_cm.face.diagonal
    )
    result = facecore.IdentityBlend(model, held_out, registration).at(0.0).vertices
    undone = (result @ rotation) / scale
    assert np.abs(undone - expected).max() <= 1e-3 * diagonal(expected)
    assert np.abs(
        facecore.IdentityBlend(model, held_out, registration).at(1.0).vertices - moved.vertices
    ).max() <= 1e-9 * diagonal(moved.vertices)


def test_frame_round_trips_points():
    rng = np.random.default_rng(1)
    frame = Frame(UNITS["in"], AXIS_ROTATIONS[7], np.array([1.0, -2.0, 3.0]))
    points = rng.normal(size=(50, 3))
    assert np.allclose(frame.to_canonical(frame.to_own(points)), points)
    assert np.allclose(frame.to_own(points) - frame.to_own(np.zeros((1, 3))), frame.vectors_to_own(points))
