"""embody photo: a human face from one photograph (facecore.photo), on real photos, a render of a
held-out human and bad input. Needs the photo extra (LiteRT): skipped without it, except in CI."""

import importlib.util
import io
import os

import numpy as np
import pytest

import facecore

if importlib.util.find_spec("ai_edge_litert") is None:
    reason = 'the photo extra is not installed (pip install "embody[photo]")'
    if os.environ.get("CI"):
        pytest.fail(f"{reason}; CI must test embody photo (tools/test.sh installs it)", pytrace=False)
    pytest.skip(reason, allow_module_level=True)

from facecore.photo import PhotoError, aligned_error, face_from_photo
from facecore.photo_landmarks import MAX_SIDE, MIN_FACE_PIXELS


@pytest.fixture(scope="module")
def astronaut():
    from skimage import data

    return data.astronaut()


@pytest.fixture(scope="module")
def hopper_path():
    from matplotlib import cbook

    with cbook.get_sample_data("grace_hopper.jpg") as stream:
        return stream.name


def _check_made(made, reference):
    face = made.face
    assert face.vertices.shape == (reference.n_vertices, 3) and np.isfinite(face.vertices).all()
    assert np.array_equal(face.faces, reference.faces)
    assert face.texture.shape == (1024, 1024, 3) and face.texture.dtype == np.uint8
    # the coefficients are plausible under the N(0, 1) prior (100 modes: |w| about 10)
    assert np.linalg.norm(made.coefficients) < 20
    # the fitted face lands on the landmarks found (the learnt correction moves it off them a little:
    # the astronaut's smile, 5.4 % before it, is 8.3 % after)
    assert made.residual < 0.09


@pytest.mark.parametrize("which", ["astronaut", "hopper"])
def test_real_photos_fit(which, astronaut, hopper_path, reference):
    made = face_from_photo(astronaut if which == "astronaut" else hopper_path)
    _check_made(made, reference)
    yaw, _, roll = made.camera.yaw_pitch_roll
    assert abs(yaw) < 10 and abs(roll) < 10  # both look into the camera
    # the texture's face region holds the photo's skin, not the average skin's flat tone
    middle = made.face.texture[380:620, 380:640].reshape(-1, 3).astype(float)
    assert middle.std(axis=0).mean() > 8
    assert made.messages == ()


def test_rendered_held_out_human_fits(reference):
    from embody.render import render_portrait
    from facecore.dataset import HELD_OUT_SEED_BASE, identity_weights
    from facecore.skin import skin_texture, texture_seed
    from facecore.uvlayout import full_map

    weights = identity_weights(1, HELD_OUT_SEED_BASE + 5)
    truth = reference.identity_shapes(weights)[0]
    texture, _ = skin_texture(truth, reference.landmarks, full_map(), texture_seed(5, HELD_OUT_SEED_BASE))
    image = render_portrait(truth, texture, yaw=20.0, head=reference.identity_shapes(weights, head=True)[0])
    made = face_from_photo(image)
    diagonal = np.linalg.norm(np.ptp(truth, axis=0))
    error = aligned_error(made.face.vertices, truth) / diagonal
    assert error < 0.012, f"{100 * error:.2f} % of the diagonal"
    assert 12 < made.camera.yaw_pitch_roll[0] < 28


def test_inner_features_leave_the_landmarks_as_they_were(astronaut):
    """The landmarker's inner maps are read as extra outputs of the same run: its landmarks and
    presence are bit for bit those of the shipped model, and the features are the maps pooled."""
    from facecore.photo_landmarks import (
        FEATURE_CELLS,
        LANDMARKER,
        _crop,
        _Network,
        _networks,
        detect_faces,
        face_landmarks,
        face_mesh,
    )

    crop, _ = _crop(astronaut, np.array([250.0, 120.0]), 220.0, 0.1)
    plain, extended = _Network(LANDMARKER)(crop), _networks()[1](crop)
    assert len(plain) == 2 and len(extended) == 4
    assert all(np.array_equal(a, b) for a, b in zip(plain, extended))
    assert [m.shape for m in extended[2:]] == [(48, 48, 32), (24, 24, 64)]
    detection = detect_faces(astronaut)[0]
    landmarks, presence, features = face_mesh(astronaut, detection)
    assert np.array_equal(face_landmarks(astronaut, detection)[0], landmarks) and presence > 0.9
    assert features.shape == (FEATURE_CELLS**2 * (32 + 64),) and features.dtype == np.float32
    assert np.isfinite(features).all() and features.std() > 0


@pytest.mark.slow
def test_learnt_regression_ends_the_fit(reference):
    """The fit's weights are the learnt regression of the landmarker's inner features, and on
    renders of held-out humans it beats the 2-D path (the fitted weights' linear correction)."""
    from embody.render import render_portrait
    from facecore.dataset import HELD_OUT_SEED_BASE, identity_weights
    from facecore.photo import fit_landmarks, landmark_model
    from facecore.skin import skin_texture, texture_seed
    from facecore.uvlayout import full_map

    model = landmark_model()
    assert model.regression.shape == (3456, 100)
    regressed, corrected = [], []
    for index, yaw in ((3, 0.0), (7, -20.0), (11, 20.0)):
        weights = identity_weights(1, HELD_OUT_SEED_BASE + index)
        truth = reference.identity_shapes(weights)[0]
        texture, _ = skin_texture(
            truth, reference.landmarks, full_map(), texture_seed(index, HELD_OUT_SEED_BASE)
        )
        head = reference.identity_shapes(weights, head=True)[0]
        made = face_from_photo(render_portrait(truth, texture, yaw=yaw, head=head))
        assert np.allclose(made.coefficients, model.regressed(made.features))
        two_d, _, _ = fit_landmarks(made.landmarks[:, :2], made.image.shape[1::-1])
        diagonal = np.linalg.norm(np.ptp(truth, axis=0))
        regressed.append(aligned_error(made.face.vertices, truth) / diagonal)
        corrected.append(aligned_error(reference.identity_shapes(two_d[None])[0], truth) / diagonal)
    assert np.mean(regressed) < np.mean(corrected), (regressed, corrected)


def test_no_face(reference):
    from skimage import data

    with pytest.raises(PhotoError, match="no face found"):
        face_from_photo(data.chelsea())


def test_several_faces_take_the_largest(astronaut, reference):
    from PIL import Image

    small = np.asarray(Image.fromarray(astronaut).resize((340, 340)))
    canvas = np.full((512, 512 + 340, 3), 200, np.uint8)
    canvas[:, :512] = astronaut
    canvas[86:426, 512:] = small
    made = face_from_photo(canvas)
    assert "2 faces found; took the largest" in made.messages
    assert made.box[2] < 512  # the astronaut on the left, not her smaller copy


def test_small_face_is_refused(astronaut):
    from PIL import Image

    small = np.asarray(Image.fromarray(astronaut).resize((300, 300)))  # a face of about 62 px
    with pytest.raises(PhotoError, match=f"at least {MIN_FACE_PIXELS} are needed"):
        face_from_photo(small)


def test_corrupt_and_not_images(astronaut, tmp_path):
    from PIL import Image

    stream = io.BytesIO()
    Image.fromarray(astronaut).save(stream, format="PNG")
    truncated = tmp_path / "truncated.png"
    truncated.write_bytes(stream.getvalue()[:20000])
    with pytest.raises(PhotoError, match="corrupt or truncated"):
        face_from_photo(truncated)
    text = tmp_path / "notes.jpg"
    text.write_text("not a picture\n")
    with pytest.raises(PhotoError, match="not an image"):
        face_from_photo(text)
    with pytest.raises(PhotoError, match="file not found"):
        face_from_photo(tmp_path / "missing.png")
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(PhotoError, match="empty"):
        face_from_photo(tmp_path / "empty.png")


def test_huge_image_is_downscaled(astronaut, reference):
    huge = np.repeat(np.repeat(astronaut, 6, axis=0), 6, axis=1)  # 3072²
    made = face_from_photo(huge)
    assert made.image.shape[:2] == (MAX_SIDE, MAX_SIDE)
    assert any(m.startswith("downscaled from 3072 × 3072") for m in made.messages)
    _check_made(made, reference)


def test_cli_writes_a_human_that_blends(astronaut, model_file, tmp_path, capsys):
    from PIL import Image

    from embody.cli import main

    photo = tmp_path / "astronaut.png"
    Image.fromarray(astronaut).save(photo)
    out = tmp_path / "made" / "human.obj"
    assert main(["photo", str(photo), "-o", str(out)]) == 0
    assert sorted(p.name for p in out.parent.iterdir()) == ["human.mtl", "human.obj", "human.png"]
    face = facecore.load_face(out)
    assert facecore.reference.is_reference_topology(face.vertices, face.faces)
    assert face.texture is not None and face.texture.shape[:2] == (1024, 1024)
    blended = tmp_path / "x.obj"
    blend = ["blend", "--human", str(out), "--demo", "-t", "0.5", "--model", str(model_file)]
    assert main([*blend, "-o", str(blended)]) == 0
    assert blended.exists()


@pytest.mark.parametrize("kind", ["cat", "text"])
def test_cli_bad_photo_writes_nothing(kind, tmp_path, capsys):
    from PIL import Image
    from skimage import data

    from embody.cli import main

    photo = tmp_path / "input.png"
    if kind == "cat":
        Image.fromarray(data.chelsea()).save(photo)
    else:
        photo.write_text("hello")
    out = tmp_path / "human.obj"
    assert main(["photo", str(photo), "-o", str(out)]) == 1
    error = capsys.readouterr().err.strip()
    assert error.startswith("embody: error: ") and str(photo) in error and "\n" not in error
    assert sorted(p.name for p in tmp_path.iterdir()) == ["input.png"]
