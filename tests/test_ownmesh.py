import numpy as np
import pytest
import trimesh

from facecore.blend import IdentityBlend
from facecore.errors import ParameterError

from conftest import diagonal


@pytest.fixture(scope="module")
def blend(model, demo, own_cartoon):
    _, registration, _ = own_cartoon
    return IdentityBlend(model, demo[0], registration)


def test_registered_cartoon_head_is_close_to_its_construction(own_cartoon):
    _, registration, cartoon = own_cartoon
    errors = np.linalg.norm(registration.face.vertices - cartoon, axis=1) / diagonal(cartoon)
    print(f"cartoon head with eyeballs: median {100 * np.median(errors):.3f} %, p95 {100 * np.percentile(errors, 95):.3f} %")
    assert np.median(errors) <= 0.005 and np.percentile(errors, 95) <= 0.03


def test_threshold_one_is_the_artist_mesh_itself(blend, own_cartoon):
    face, _, _ = own_cartoon
    result = blend.at(1.0)
    assert result.vertices.shape == face.vertices.shape
    assert np.array_equal(result.faces, face.faces)
    assert np.abs(result.vertices - face.vertices).max() <= 1e-6 * diagonal(face.vertices)


def test_lower_t_moves_the_face_without_flipping_or_tearing(blend, own_cartoon):
    face, _, _ = own_cartoon
    original = trimesh.Trimesh(face.vertices, face.faces, process=False)
    # The sculpt squeezed a few of the subdivided ICT nostril triangles into slivers (0.2 % of the
    # median area) that any non-uniform motion turns over; every real triangle must keep its side.
    real = original.area_faces > 0.01 * np.median(original.area_faces)
    for t in (0.4, 0.2):
        result = blend.at(t)
        moved = trimesh.Trimesh(result.vertices, result.faces, process=False)
        assert np.abs(result.vertices - face.vertices).max() > 0.1
        turned = np.einsum("ij,ij->i", original.face_normals, moved.face_normals) < 0
        print(f"t={t}: {turned.sum()} turned triangles, {(turned & real).sum()} of them not slivers")
        assert (turned & real).sum() == 0
        stretch = moved.edges_unique_length / original.edges_unique_length
        assert stretch.max() < 3.0 and stretch.min() > 0.3


def test_eyeballs_move_rigidly(blend, own_cartoon):
    face, _, _ = own_cartoon
    result = blend.at(0.0)
    eyeball = np.arange(len(face.vertices) - 642, len(face.vertices))
    motion = result.vertices[eyeball] - face.vertices[eyeball]
    assert np.abs(motion - motion.mean(axis=0)).max() < 1e-9
    assert np.linalg.norm(motion.mean(axis=0)) > 0.01


def test_own_mesh_needs_an_own_mesh(model, demo):
    with pytest.raises(ParameterError, match="no mesh of its own"):
        IdentityBlend(model, *demo).at(0.5, own_mesh=True)


def test_reference_topology_result_is_still_available(blend):
    assert blend.at(0.5, own_mesh=False).vertices.shape == (9409, 3)
