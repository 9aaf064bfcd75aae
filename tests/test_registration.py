import json
import subprocess
import sys

import numpy as np
import pytest
import trimesh
from conftest import diagonal

import facecore
from facecore.dataset import held_out_human
from facecore.errors import MeshTooLargeError
from facecore.meshio import MAX_VERTICES
from facecore.registration import (
    LandmarkError,
    RegistrationError,
    check_landmarks,
    read_landmarks,
    register,
    sidecar_landmarks,
    sidecar_path,
    similarity,
    write_landmarks,
)
from facecore.skin import skin_texture
from facecore.uvlayout import full_map


@pytest.fixture(scope="module")
def remeshed(reference):
    """A held-out human subdivided (4× the triangles), vertex order shuffled, with a known texture.

    Subdivision keeps the original vertices, so the true position of every reference vertex is known.
    """
    truth = held_out_human(reference, 4)
    vertices, faces = trimesh.remesh.subdivide(truth, reference.faces)
    uv = trimesh.remesh.subdivide(np.c_[reference.uv, np.zeros(len(reference.uv))], reference.faces)[0][:, :2]
    order = np.random.default_rng(0).permutation(len(vertices))
    inverse = np.argsort(order)
    texture, _ = skin_texture(truth, reference.landmarks, full_map(), (3, 3))
    face = facecore.Face(vertices[order], inverse[faces], uv[order], texture, name="remeshed.obj")
    landmarks = {i: truth[reference.landmarks[i]] for i in range(68)}
    return face, truth, landmarks, texture


@pytest.fixture(scope="module")
def registered68(remeshed, reference):
    face, _, landmarks, _ = remeshed
    return register(face, reference, landmarks=landmarks)


def relative_errors(registration, truth):
    return np.linalg.norm(registration.own_vertices - truth, axis=1) / diagonal(truth)


def test_reference_topology_passes_through_unchanged(demo, reference):
    human, _ = demo
    registration = register(human, reference)
    assert registration.face is human and registration.converged
    assert np.array_equal(registration.face.vertices, human.vertices)


@pytest.mark.slow
def test_remeshed_human_with_68_landmarks(remeshed, registered68):
    face, truth, _, _ = remeshed
    errors = relative_errors(registered68, truth)
    print(
        f"68 landmarks, {len(face.vertices)} vertices: median {100 * np.median(errors):.3f} %, "
        f"p95 {100 * np.percentile(errors, 95):.3f} % of the diagonal"
    )
    assert np.median(errors) <= 0.005 and np.percentile(errors, 95) <= 0.015
    assert registered68.face.vertices.shape == (9409, 3)


@pytest.mark.slow
def test_remeshed_human_with_8_landmarks(remeshed, reference):
    face, truth, landmarks, _ = remeshed
    chosen = [0, 8, 16, 30, 36, 45, 48, 54]
    registration = register(face, reference, landmarks={i: landmarks[i] for i in chosen})
    errors = relative_errors(registration, truth)
    print(f"8 landmarks: median {100 * np.median(errors):.3f} % of the diagonal")
    assert np.median(errors) <= 0.01


def test_texture_transfers_through_the_remesh(remeshed, registered68):
    texture = remeshed[3]
    mask = full_map().mask
    error = np.abs(registered68.face.texture.astype(int) - texture.astype(int))[mask].mean()
    print(f"texture transfer mean abs error {error:.2f}/255")
    assert error <= 4


def test_similarity_recovers_a_known_transform():
    rng = np.random.default_rng(4)
    source = rng.standard_normal((20, 3))
    rotation = trimesh.transformations.random_rotation_matrix(rng.random(3))[:3, :3]
    scale, found, shift = similarity(source, 2.5 * source @ rotation.T + [1, 2, 3])
    assert np.isclose(scale, 2.5) and np.allclose(found, rotation) and np.allclose(shift, [1, 2, 3])


def test_sidecar_is_found_beside_the_mesh(low_poly, reference, tmp_path):
    face, truth, landmarks = low_poly
    mesh_path = tmp_path / "scan.obj"
    write_landmarks({i: landmarks[i] for i in range(0, 68, 3)}, sidecar_path(mesh_path))
    assert sidecar_path(mesh_path).name == "scan.landmarks.json"
    registration = register(face, reference, path=mesh_path)
    assert np.median(relative_errors(registration, truth)) <= 0.02


@pytest.mark.parametrize(
    "content, message",
    [
        ("{not json", "not valid JSON"),
        ('{"points": {}}', '"ibug68"'),
        ('{"ibug68": {"70": [0, 0, 0]}}', "index 0-67"),
        ('{"ibug68": {"3": [0, "x", 0]}}', "three numbers"),
        ('{"ibug68": {"3": [0, NaN, 0]}}', "non-finite"),
    ],
)
def test_malformed_sidecars_are_refused(tmp_path, content, message):
    (tmp_path / "bad.landmarks.json").write_text(content)
    with pytest.raises(LandmarkError, match=message):
        read_landmarks(tmp_path / "bad.landmarks.json")


def test_bad_landmark_layouts_are_refused(remeshed, reference):
    face, truth, landmarks, _ = remeshed
    with pytest.raises(LandmarkError, match="at least 8"):
        register(face, reference, landmarks={i: landmarks[i] for i in range(5)})
    line = {i: truth[reference.landmarks[27]] + [0, -0.3 * i, 0] for i in range(8)}
    with pytest.raises(LandmarkError, match="collinear"):
        register(face, reference, landmarks=line)
    off = dict(landmarks)
    off[30] = landmarks[30] + [0, 0, 20.0]
    with pytest.raises(LandmarkError, match="30.*off the surface"):
        register(face, reference, landmarks=off)
    with pytest.raises(LandmarkError, match="no landmark"):
        register(face, reference, path="/nowhere/scan.obj")


# iBUG-68 index of each landmark's mirror image (left and right swapped).
MIRRORED = [
    16,
    15,
    14,
    13,
    12,
    11,
    10,
    9,
    8,
    7,
    6,
    5,
    4,
    3,
    2,
    1,
    0,
    26,
    25,
    24,
    23,
    22,
    21,
    20,
    19,
    18,
    17,
    27,
    28,
    29,
    30,
    35,
    34,
    33,
    32,
    31,
    45,
    44,
    43,
    42,
    47,
    46,
    39,
    38,
    37,
    36,
    41,
    40,
    54,
    53,
    52,
    51,
    50,
    49,
    48,
    59,
    58,
    57,
    56,
    55,
    64,
    63,
    62,
    61,
    60,
    67,
    66,
    65,
]


def test_landmarks_on_the_wrong_features_are_refused(remeshed, reference):
    face, _, landmarks, _ = remeshed
    mirrored = {i: landmarks[MIRRORED[i]] for i in landmarks}
    with pytest.raises(LandmarkError, match="landmarks are mirrored"):
        register(face, reference, landmarks=mirrored)
    order = np.random.default_rng(5).permutation(68)
    shuffled = {i: landmarks[order[i]] for i in landmarks}
    with pytest.raises(LandmarkError, match="face's layout"):
        register(face, reference, landmarks=shuffled)


def test_a_fit_that_does_not_find_a_face_is_refused(remeshed, reference):
    """A torus passes every check on its own (one manifold surface, the landmarks on it and not
    collinear, a face's layout); wrapping the face round it folds it over."""
    _, _, landmarks, _ = remeshed
    points = np.array([landmarks[i] for i in range(68)])
    torus = trimesh.creation.torus(10.0, 4.0, 64, 32).apply_translation(points.mean(axis=0) - [0, 0, 6.0])
    on_torus, _, _ = trimesh.proximity.closest_point(torus, points)
    with pytest.raises(
        RegistrationError, match="did not settle on a face: [0-9]+ % of the face around the landmarks"
    ):
        register(
            facecore.Face(torus.vertices, torus.faces, name="torus.obj"),
            reference,
            landmarks=dict(enumerate(on_torus)),
        )


def test_tiny_and_degenerate_meshes_are_refused(reference):
    tiny = trimesh.creation.box()
    with pytest.raises(RegistrationError, match="too small"):
        register(facecore.Face(tiny.vertices, tiny.faces, name="box.obj"), reference, landmarks={})
    flat = np.zeros((100, 3))
    faces = np.stack([np.arange(98), np.arange(1, 99), np.arange(2, 100)], axis=1)
    with pytest.raises(RegistrationError, match="degenerate"):
        register(facecore.Face(flat, faces, name="flat.obj"), reference, landmarks={})


@pytest.mark.slow
def test_register_command_writes_the_reference_topology(remeshed, tmp_path):
    face, _, landmarks, _ = remeshed
    facecore.save_obj(face, tmp_path / "scan.obj")
    write_landmarks(landmarks, tmp_path / "scan.landmarks.json")
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "embody",
            "register",
            str(tmp_path / "scan.obj"),
            "-o",
            str(tmp_path / "registered.obj"),
        ],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stderr
    assert "converged" in result.stdout
    registered = facecore.load_face(tmp_path / "registered.obj")
    facecore.reference.require_reference_topology(registered)
    assert registered.texture is not None
    json.loads((tmp_path / "scan.landmarks.json").read_text())


@pytest.mark.slow
def test_holes_and_a_whole_scalp_do_not_derail_the_fit(remeshed, reference):
    face, truth, landmarks, _ = remeshed
    mesh = trimesh.Trimesh(face.vertices, face.faces, process=False)
    cheek = truth[reference.landmarks[[2, 31, 40]]].mean(axis=0)
    keep = np.linalg.norm(mesh.triangles_center - cheek, axis=1) > 1.5
    holed = facecore.Face(face.vertices, face.faces[keep], name="holed.obj")
    registration = register(holed, reference, landmarks=landmarks)
    errors = relative_errors(registration, truth)
    print(f"with a 3 cm hole in the cheek: median {100 * np.median(errors):.3f} %")
    assert np.median(errors) <= 0.005


@pytest.fixture(scope="module")
def low_poly(reference):
    """A held-out human decimated to 900 triangles, with its 68 landmarks."""
    truth = held_out_human(reference, 6)
    low = trimesh.Trimesh(truth, reference.faces, process=False).simplify_quadric_decimation(face_count=900)
    landmarks = {i: truth[reference.landmarks[i]] for i in range(68)}
    return facecore.Face(np.asarray(low.vertices), np.asarray(low.faces), name="low.obj"), truth, landmarks


def test_low_poly_mesh_registers(low_poly, reference):
    face, truth, landmarks = low_poly
    errors = relative_errors(register(face, reference, landmarks=landmarks), truth)
    print(f"low-poly ({len(face.vertices)} vertices): median {100 * np.median(errors):.3f} %")
    assert len(face.vertices) < 600 and np.median(errors) <= 0.02


def test_fragmented_and_non_manifold_meshes_are_refused(reference):
    rng = np.random.default_rng(2)
    soup = trimesh.util.concatenate(
        [
            trimesh.creation.icosphere(1, radius=0.3).apply_translation(rng.normal(size=3) * 5)
            for _ in range(30)
        ]
    )
    with pytest.raises(RegistrationError, match="falls apart"):
        register(facecore.Face(soup.vertices, soup.faces, name="soup.obj"), reference, landmarks={})
    # Two extra fins on every edge of a closed box: each edge is shared by four triangles.
    box = trimesh.creation.box().subdivide().subdivide()
    edges = box.edges_unique
    first_tips = np.arange(len(edges)) + len(box.vertices)
    second_tips = first_tips + len(edges)
    midpoints = box.vertices[edges].mean(axis=1)
    vertices = np.vstack([box.vertices, midpoints + 0.3, midpoints + 0.6])
    faces = np.vstack([box.faces, np.c_[edges, first_tips], np.c_[edges, second_tips]])
    with pytest.raises(RegistrationError, match="non-manifold"):
        register(facecore.Face(vertices, faces, name="fins.obj"), reference, landmarks={})


def _with_key(landmarks, old, new):
    return {(new if key == old else key): value for key, value in landmarks.items()}


def _with_point(landmarks, index, point):
    return {**landmarks, index: point}


BAD_LANDMARKS = {
    "minus one": (lambda m: _with_key(m, 67, -1), "landmark -1 must be an index 0-67"),
    "68": (lambda m: _with_key(m, 67, 68), "landmark 68 must be an index 0-67"),
    "bool key": (lambda m: _with_key(m, 1, True), "landmark key True is not an iBUG-68 index"),
    "float key": (lambda m: _with_key(m, 3, 3.5), "landmark key 3.5 is not an iBUG-68 index"),
    "word key": (lambda m: _with_key(m, 3, "nose"), "landmark key 'nose' is not an iBUG-68 index"),
    "twice": (lambda m: {**m, "3": m[3]}, "landmark 3 is given twice"),
    "2-vector": (lambda m: _with_point(m, 30, [1.0, 2.0]), "landmark 30 must be a point .* three numbers"),
    "words": (lambda m: _with_point(m, 30, ["a", "b", "c"]), "landmark 30 must be a point"),
    "none": (lambda m: _with_point(m, 30, None), "landmark 30 must be a point"),
    "nan": (lambda m: _with_point(m, 30, [0.0, np.nan, 0.0]), "landmark 30 has a non-finite"),
    "too few": (lambda m: {i: m[i] for i in range(5)}, "5 landmarks given; registration needs at least 8"),
    "one point": (lambda m: {i: [1.0, 2.0, 3.0] for i in range(20)}, "all 20 landmarks are at one point"),
    "a list": (lambda m: list(m.values()), "landmarks must be a dict .* not a list"),
}


@pytest.mark.parametrize("kind", BAD_LANDMARKS)
def test_landmarks_given_to_register_are_validated(low_poly, reference, kind):
    """Landmarks passed as a dict get the sidecar's checks, with typed errors naming the mesh,
    instead of an IndexError, a LinAlgError, a TypeError or -1 read as landmark 67."""
    face, _, landmarks = low_poly
    change, message = BAD_LANDMARKS[kind]
    with pytest.raises(LandmarkError, match=f"low.obj: {message}"):
        register(face, reference, landmarks=change(landmarks))


def test_landmark_keys_may_be_ints_or_their_text(low_poly):
    _, _, landmarks = low_poly
    as_text = check_landmarks({str(k): list(v) for k, v in landmarks.items()})
    as_numpy = check_landmarks({np.int64(k): v for k, v in landmarks.items()})
    assert sorted(as_text) == sorted(as_numpy) == list(range(68))
    assert all(np.array_equal(as_text[k], landmarks[k]) for k in landmarks)


def test_a_deeply_nested_or_looping_sidecar_is_refused_naming_it(tmp_path):
    deep = tmp_path / "deep.landmarks.json"
    deep.write_text('{"ibug68": ' + "[" * 100_000 + "]" * 100_000 + "}")
    with pytest.raises(LandmarkError, match="deep.landmarks.json: .*too deeply nested"):
        read_landmarks(deep)
    with pytest.raises(LandmarkError, match="deep.landmarks.json: .*too deeply nested"):
        sidecar_landmarks(tmp_path / "deep.obj")
    (tmp_path / "loop.landmarks.json").symlink_to(tmp_path / "loop.landmarks.json")
    with pytest.raises(LandmarkError, match="loop.landmarks.json: .*symlink loop"):
        sidecar_landmarks(tmp_path / "loop.obj")


def test_a_mesh_over_the_size_limit_is_refused_before_registering(reference):
    """A Face made in memory meets the same limit as a file (the real one, cheaply: nothing is fitted)."""
    vertices = np.random.default_rng(0).normal(size=(MAX_VERTICES + 1, 3))
    faces = np.arange(300).reshape(-1, 3)
    with pytest.raises(MeshTooLargeError, match="big.obj: has 500,001 vertices.*decimate"):
        register(facecore.Face(vertices, faces, name="big.obj"), reference, landmarks={})
