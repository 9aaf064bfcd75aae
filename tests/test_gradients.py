import numpy as np
import scipy.sparse.linalg as spla
from conftest import diagonal

from facecore.gradients import GeometryFeatures, RestFrames, gradient_operator, hat_gradients
from facecore.solve import PoissonSolver


def test_gradient_of_a_rest_face_is_identity(reference):
    rest = RestFrames.of(reference.vertices, reference.faces)
    assert np.allclose(rest.gradients(reference.vertices), np.eye(3), atol=1e-10)


def test_gradients_map_rest_edges_onto_face_edges(reference, held_out):
    rest = RestFrames.of(reference.vertices, reference.faces)
    gradients = rest.gradients(held_out.vertices)
    f = reference.faces
    rest_edges = reference.vertices[f[:, 1]] - reference.vertices[f[:, 0]]
    face_edges = held_out.vertices[f[:, 1]] - held_out.vertices[f[:, 0]]
    assert np.allclose(np.einsum("tij,tj->ti", gradients, rest_edges), face_edges, atol=1e-10)


def test_operator_of_linear_function_is_its_gradient(reference):
    operator = gradient_operator(reference.vertices, reference.faces)
    direction = np.array([0.3, -1.0, 2.0])
    gradients = (operator @ (reference.vertices @ direction)).reshape(-1, 3)
    _, areas = hat_gradients(reference.vertices, reference.faces)
    normals = np.cross(
        *(
            reference.vertices[reference.faces[:, k]] - reference.vertices[reference.faces[:, 0]]
            for k in (1, 2)
        )
    )
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    in_plane = direction - (normals @ direction)[:, None] * normals
    assert np.allclose(gradients, in_plane, atol=1e-9)
    assert np.all(areas > 0)


def test_average_and_every_dataset_face_reproduce_from_their_own_features(model, reference):
    from facecore.dataset import sample_humans

    faces = sample_humans(reference, model.n_faces)
    worst = 0.0
    for vertices in np.concatenate([model.average[None], faces]):
        rebuilt = model.reconstruct(model.features(vertices), vertices.mean(axis=0))
        worst = max(worst, np.abs(rebuilt - vertices).max() / diagonal(vertices))
    assert worst <= 1e-6


def test_degenerate_and_turned_over_triangles_give_no_nan(model, reference):
    vertices = model.average.copy()
    f = reference.faces
    vertices[f[10, 1]] = vertices[f[10, 0]]  # collapse a triangle's edge
    a, b, c = f[500]
    vertices[a] = vertices[b] + vertices[c] - vertices[a]  # fold a triangle over its edge
    features = model.features(vertices)
    assert np.isfinite(features.log_rotation).all() and np.isfinite(features.stretch).all()
    assert np.linalg.norm(features.log_rotation[500]) > np.pi / 2
    rebuilt = model.reconstruct(features, vertices.mean(axis=0))
    assert np.isfinite(rebuilt).all()
    repaired = model.repair(features)
    assert np.linalg.norm(repaired.log_rotation, axis=1).max() <= np.pi / 2


def test_prefactored_solve_matches_a_direct_sparse_solve(model, held_out):
    gradients = model.features(held_out.vertices).gradients()
    rhs = model.solver.right_hand_side(gradients).copy()
    operator = gradient_operator(model.average, model.reference.faces)
    import scipy.sparse as sp

    laplacian = (operator.T @ sp.diags(np.repeat(model.rest.areas, 3)) @ operator).tocsc()
    direct = np.zeros_like(rhs)
    direct[1:] = spla.spsolve(laplacian[1:, 1:], rhs[1:])
    assert np.allclose(model.solver.back_substitute(rhs), direct, atol=1e-9)


def test_superlu_and_cholespy_backends_agree(model, held_out):
    gradients = GeometryFeatures.of_gradients(model.rest.gradients(held_out.vertices)).gradients()
    slow = PoissonSolver(model.average, model.reference.faces, backend="superlu")
    centroid = held_out.vertices.mean(axis=0)
    assert np.allclose(slow.solve(gradients, centroid), model.solver.solve(gradients, centroid), atol=1e-9)
