import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from facecore.rotations import (
    compose_gradients,
    exp_rotations,
    log_rotations,
    polar_decompose,
    symmetric_to_matrix,
)


@pytest.fixture
def gradients():
    rng = np.random.default_rng(5)
    rotations = Rotation.random(500, random_state=6).as_matrix()
    stretch = np.eye(3) + 0.2 * rng.standard_normal((500, 3, 3))
    stretch = 0.5 * (stretch + stretch.transpose(0, 2, 1)) + np.eye(3)
    return rotations @ stretch


def test_polar_factors_multiply_back_and_are_proper(gradients):
    rotations, stretches = polar_decompose(gradients)
    assert np.allclose(rotations @ symmetric_to_matrix(stretches), gradients, atol=1e-12)
    assert np.allclose(np.linalg.det(rotations), 1.0, atol=1e-12)
    assert np.allclose(rotations.transpose(0, 2, 1) @ rotations, np.eye(3), atol=1e-12)


def test_polar_rotation_matches_numpy_svd(gradients):
    u, _, vt = np.linalg.svd(gradients)
    proper = np.linalg.det(u @ vt) > 0
    rotations, _ = polar_decompose(gradients)
    assert proper.sum() > 400
    assert np.allclose(rotations[proper], (u @ vt)[proper], atol=1e-10)


def test_reflections_fold_their_sign_into_the_stretch():
    reflected = np.array(
        [np.diag([1.0, 1.0, -1.0]), np.diag([-2.0, 1.0, 1.0]) @ Rotation.from_rotvec([0, 0.3, 0]).as_matrix()]
    )
    rotations, stretches = polar_decompose(reflected)
    assert np.isfinite(rotations).all() and np.isfinite(stretches).all()
    assert np.allclose(np.linalg.det(rotations), 1.0)
    assert np.allclose(rotations @ symmetric_to_matrix(stretches), reflected, atol=1e-12)
    assert (np.linalg.eigvalsh(symmetric_to_matrix(stretches)) < 0).any(axis=1).all()


def test_degenerate_gradients_give_finite_factors():
    degenerate = np.array([np.zeros((3, 3)), np.diag([1.0, 1.0, 0.0]), np.outer([1.0, 2, 3], [0.5, 0, 1])])
    rotations, stretches = polar_decompose(degenerate)
    assert np.isfinite(rotations).all() and np.isfinite(stretches).all()
    assert np.allclose(np.linalg.det(rotations), 1.0)
    assert np.allclose(rotations @ symmetric_to_matrix(stretches), degenerate, atol=1e-12)


def test_log_matches_scipy_and_is_stable_near_zero_and_pi():
    rng = np.random.default_rng(1)
    axes = rng.standard_normal((2000, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate(
        [np.logspace(-14, -1, 700), rng.uniform(0.1, 3.0, 600), np.pi - np.logspace(-13, -1, 700)]
    )
    rotations = Rotation.from_rotvec(axes * angles[:, None]).as_matrix()
    logs = log_rotations(rotations)
    assert np.isfinite(logs).all()
    assert np.allclose(np.linalg.norm(logs, axis=1), angles, atol=1e-7)
    assert np.allclose(exp_rotations(logs), rotations, atol=1e-12)
    away_from_pi = angles < 3.0
    assert np.allclose(
        logs[away_from_pi], Rotation.from_matrix(rotations[away_from_pi]).as_rotvec(), atol=1e-12
    )


def test_exact_half_turns_have_finite_logs():
    half_turns = np.array(
        [np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])]
    )
    logs = log_rotations(half_turns)
    assert np.allclose(np.linalg.norm(logs, axis=1), np.pi)
    assert np.allclose(exp_rotations(logs), half_turns, atol=1e-12)


def test_exp_matches_scipy_across_the_series_boundary():
    rng = np.random.default_rng(2)
    vectors = rng.standard_normal((3000, 3)) * np.repeat([1e-9, 0.1, 0.49, 0.51, 2.0, 3.1], 500)[:, None]
    assert np.allclose(exp_rotations(vectors), Rotation.from_rotvec(vectors).as_matrix(), atol=1e-14)


def test_compose_is_exp_times_stretch(gradients):
    rotations, stretches = polar_decompose(gradients)
    out = np.empty_like(gradients)
    compose_gradients(log_rotations(rotations), stretches, out)
    assert np.allclose(out, gradients, atol=1e-12)
