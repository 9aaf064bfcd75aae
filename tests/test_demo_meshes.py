"""The shipped demo faces in topologies of their own register and blend cleanly."""

import importlib.resources

import numpy as np
import pytest
import trimesh

import facecore
from facecore.demo import DEMO_MESHES, demo_mesh_path
from facecore.registration import register

from conftest import diagonal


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
    errors = np.linalg.norm(registration.face.vertices - truth, axis=1) / diagonal(truth)
    print(f"{name}: {len(face.vertices)} vertices; median {100 * np.median(errors):.3f} %, "
          f"p95 {100 * np.percentile(errors, 95):.3f} % of the diagonal")
    assert np.median(errors) <= 0.005 and np.percentile(errors, 95) <= 0.015
    assert registration.face.texture is not None


def test_blend_on_the_demo_mesh_keeps_every_real_triangle_up(registered, model, demo):
    name, face, registration, _ = registered
    if name == "human":
        pytest.skip("the human is the identity, not a style")
    blend = facecore.IdentityBlend(model, demo[0], registration)
    original = trimesh.Trimesh(face.vertices, face.faces, process=False)
    real = original.area_faces > 0.01 * np.median(original.area_faces)
    result = blend.at(0.5)
    moved = trimesh.Trimesh(result.vertices, result.faces, process=False)
    turned = np.einsum("ij,ij->i", original.face_normals, moved.face_normals) < 0
    print(f"{name} at t=0.5: {turned.sum()} turned triangles, {(turned & real).sum()} not slivers; "
          f"smallest area ratio {(moved.area_faces / np.maximum(original.area_faces, 1e-30)).min():.3f}")
    assert (turned & real).sum() == 0
    assert np.abs(blend.at(1.0).vertices - face.vertices).max() <= 1e-6 * diagonal(face.vertices)
