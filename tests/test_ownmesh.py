import numpy as np
import pytest
import trimesh
from conftest import diagonal, turned_and_torn

from facecore.blend import IdentityBlend
from facecore.errors import ParameterError


@pytest.fixture(scope="module")
def blend(model, demo, own_cartoon):
    _, registration, _ = own_cartoon
    return IdentityBlend(model, demo[0], registration)


def test_registered_cartoon_head_is_close_to_its_construction(own_cartoon):
    _, registration, cartoon = own_cartoon
    errors = np.linalg.norm(registration.own_vertices - cartoon, axis=1) / diagonal(cartoon)
    print(
        f"cartoon head with eyeballs: median {100 * np.median(errors):.3f} %, p95 {100 * np.percentile(errors, 95):.3f} %"
    )
    assert np.median(errors) <= 0.005 and np.percentile(errors, 95) <= 0.015


def test_threshold_one_is_the_artist_mesh_itself(blend, own_cartoon):
    face, _, _ = own_cartoon
    result = blend.at(1.0)
    assert result.vertices.shape == face.vertices.shape
    assert np.array_equal(result.faces, face.faces)
    assert np.abs(result.vertices - face.vertices).max() <= 1e-6 * diagonal(face.vertices)


@pytest.mark.parametrize("t", [0.0, 0.25, 0.5])
def test_lower_t_moves_the_face_without_turning_or_tearing(blend, own_cartoon, t):
    face, _, _ = own_cartoon
    result = blend.at(t)
    assert np.abs(result.vertices - face.vertices).max() > 0.1
    turned, least, most = turned_and_torn(face, result, blend.own_mesh.weights)
    print(
        f"t={t}: {turned} turned non-degenerate triangles; edges at the edge of the face region "
        f"stretched {least:.2f}-{most:.2f}"
    )
    assert turned == 0
    assert most < 2.0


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


@pytest.fixture(scope="module")
def textured_own(reference, demo):
    """The demo cartoon re-meshed with a UV layout of its own (the reference chart turned a quarter)
    and its texture turned to match, registered."""
    import facecore
    from facecore.registration import register

    _, cartoon = demo
    vertices, faces = trimesh.remesh.subdivide(cartoon.vertices, cartoon.faces)
    uv = trimesh.remesh.subdivide(np.c_[cartoon.uv, np.zeros(len(cartoon.uv))], cartoon.faces)[0][:, :2]
    turned_uv = np.stack([uv[:, 1], 1.0 - uv[:, 0]], axis=1)
    turned_texture = np.ascontiguousarray(np.rot90(cartoon.texture, k=1))
    face = facecore.Face(vertices, faces, turned_uv, turned_texture, name="cartoon-own-uv.obj")
    marks = cartoon.vertices[reference.landmarks]
    return face, register(face, reference, landmarks={i: marks[i] for i in range(68)})


def test_texture_change_reaches_the_artists_own_layout(model, demo, textured_own):
    from facecore.texture import to_hsv

    face, registration = textured_own
    # IE's change darkens the demo cartoon's skin as a whole, which makes the sign test below sharp;
    # the mapping into the artist's layout is the same for every mode.
    blend = IdentityBlend(model, demo[0], registration, mode="ie")
    assert blend.own_mesh.texture is not None
    same = blend.at(1.0).texture
    assert np.abs(same.astype(int) - face.texture.astype(int)).max() <= 1
    changed = blend.at(0.0).texture
    difference = np.abs(changed.astype(int) - face.texture.astype(int)).sum(axis=2)
    reference_result = blend.at(0.0, own_mesh=False).texture
    reference_start = blend.at(1.0, own_mesh=False).texture
    reference_difference = np.abs(reference_result.astype(int) - reference_start.astype(int)).sum(axis=2)
    # The same share of the texture changes in the artist's layout as in the reference layout.
    assert 0.5 < (difference > 1).mean() / (reference_difference > 1).mean() < 2.0
    before, after = to_hsv(face.texture), to_hsv(changed)
    visible = (difference > 3) & (before[..., 1] > 0.15) & (after[..., 1] > 0.15) & (after[..., 2] > 0.15)
    hue_shift = np.abs(((after[..., 0] - before[..., 0]) + 0.5) % 1.0 - 0.5)[visible]
    assert np.percentile(hue_shift, 99) < 0.02
    own_change = (after[..., 2] - before[..., 2])[visible].mean()
    reference_change = (to_hsv(reference_result)[..., 2] - to_hsv(reference_start)[..., 2]).mean()
    assert np.sign(own_change) == np.sign(reference_change)
