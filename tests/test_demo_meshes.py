"""The shipped demo faces in topologies of their own register and blend cleanly."""

import importlib.resources

import numpy as np
import pytest
from conftest import diagonal, turned_and_torn

import facecore
from facecore.demo import DEMO_MESHES, demo_mesh_path
from facecore.registration import register


@pytest.fixture(scope="module", params=DEMO_MESHES)
def registered(request, reference):
    path = demo_mesh_path(request.param)
    with importlib.resources.as_file(path) as file:
        face = facecore.load_face(file)
        registration = register(face, reference, path=file)
        truth = np.load(file.with_name(f"{request.param}.truth.npy")).astype(np.float64)
    return request.param, face, registration, truth


def test_demo_mesh_has_its_own_topology_and_registers(registered):
    name, face, registration, truth = registered
    assert len(face.vertices) != 9409 and face.vertex_colors is not None
    errors = np.linalg.norm(registration.own_vertices - truth, axis=1) / diagonal(truth)
    print(
        f"{name}: {len(face.vertices)} vertices; median {100 * np.median(errors):.3f} %, "
        f"p95 {100 * np.percentile(errors, 95):.3f} % of the diagonal"
    )
    assert np.median(errors) <= 0.005 and np.percentile(errors, 95) <= 0.015
    assert registration.face.texture is not None


def test_blend_on_the_demo_mesh_keeps_every_real_triangle_up(registered, model, demo):
    name, face, registration, _ = registered
    if name == "human":
        pytest.skip("the human is the identity, not a style")
    blend = facecore.IdentityBlend(model, demo[0], registration)
    for t in (0.0, 0.25, 0.5):
        turned, least, most = turned_and_torn(face, blend.at(t), blend.own_mesh.weights)
        print(
            f"{name} at t={t}: {turned} turned non-degenerate triangles; edges at the edge of the face "
            f"region stretched {least:.2f}-{most:.2f}"
        )
        assert turned == 0
        assert most < 2.0
    assert np.abs(blend.at(1.0).vertices - face.vertices).max() <= 1e-6 * diagonal(face.vertices)
