import os
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import diagonal

import facecore
import facecore.model
from facecore.dataset import DATASET_SEED, HELD_OUT_SEED_BASE, held_out_human, sample_humans
from facecore.errors import CacheWarning, DatasetError, ModelError
from facecore.meshio import save_obj
from facecore.model import (
    MODEL_FORMAT,
    cache_path,
    default_cache_dir,
    default_model_path,
    load_model,
    read_model,
    save_model,
    triangle_laplacian,
    widen_half,
)


def test_average_is_the_mean_of_the_dataset_not_the_neutral(model, reference):
    faces = sample_humans(reference, model.n_faces, DATASET_SEED)
    assert np.allclose(model.average, faces.mean(axis=0))
    assert np.abs(model.average - reference.vertices).max() > 0.01


def test_triangle_laplacian_joins_the_triangles_trimesh_finds_adjacent(reference):
    import trimesh

    laplacian = triangle_laplacian(reference.faces)
    pairs = trimesh.graph.face_adjacency(reference.faces)
    off_diagonal = laplacian.tolil()
    off_diagonal.setdiag(0)
    rows, cols = off_diagonal.tocsr().nonzero()
    assert {tuple(pair) for pair in np.sort(np.stack([rows, cols], 1), 1)} == {
        tuple(pair) for pair in np.sort(pairs, 1)
    }
    assert np.allclose(laplacian.sum(axis=1), 0)
    assert laplacian.diagonal().max() == 3


def test_held_out_seeds_are_disjoint_from_the_dataset(reference):
    assert HELD_OUT_SEED_BASE > DATASET_SEED
    dataset = sample_humans(reference, 100)
    held = held_out_human(reference, 0)
    assert np.abs(dataset - held).max(axis=(1, 2)).min() > 0.1


def test_held_out_human_reconstructs_from_its_projection(model, reference):
    errors = []
    for index in range(5):
        truth = held_out_human(reference, index)
        features = model.repair(model.features(truth))
        projected = facecore.gradients.GeometryFeatures(
            *(
                model.spaces[name]
                .reconstruct(model.spaces[name].project(features.space(name)))
                .reshape(-1, width)
                for name, width in (("logR", 3), ("S", 6))
            )
        )
        rebuilt = model.reconstruct(projected, truth.mean(axis=0))
        errors.append(np.sqrt(((rebuilt - truth) ** 2).sum(axis=1).mean()) / diagonal(truth))
    print(
        f"held-out RMS vertex error from projection: {100 * np.median(errors):.3f} % of the diagonal "
        f"(max {100 * max(errors):.3f} %, {model.n_faces}-face model)"
    )
    assert max(errors) <= 0.005


def test_spaces_have_99_components_with_descending_variance(model):
    for name, width in (("logR", 3), ("S", 6)):
        space = model.spaces[name]
        assert space.basis.shape == (99, width * model.reference.n_faces)
        assert space.basis.dtype == np.float32
        assert np.all(np.diff(space.eigenvalues) <= 0) and space.eigenvalues[-1] > 0


def test_saved_model_reads_back_identically(model, model_file):
    again = read_model(model_file, expected_key=model.key)
    for name in model.spaces:
        assert np.array_equal(again.spaces[name].basis, model.spaces[name].basis)
        assert np.array_equal(again.spaces[name].mean, model.spaces[name].mean)
    assert np.array_equal(again.average, model.average)
    assert again.n_faces == model.n_faces


def test_model_file_has_no_pickled_objects(model_file):
    with np.load(model_file, allow_pickle=False) as data:
        assert all(data[name].dtype != object for name in data.files)


def test_stale_model_is_refused(model_file):
    with pytest.raises(ModelError, match="stale"):
        read_model(model_file, expected_key="0" * 64)


def test_corrupt_model_is_refused(model_file, tmp_path):
    damaged = tmp_path / "damaged.npz"
    data = bytearray(model_file.read_bytes())
    middle = len(data) // 2
    data[middle : middle + 64] = bytes(64)
    damaged.write_bytes(bytes(data))
    with pytest.raises(ModelError, match="corrupt"):
        read_model(damaged)
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(model_file.read_bytes()[:1000])
    with pytest.raises(ModelError, match="corrupt"):
        read_model(truncated)
    with pytest.raises(ModelError, match="not found"):
        read_model(tmp_path / "absent.npz")


@pytest.mark.slow
def test_cache_is_used_then_rebuilt_when_corrupt(model, private_cache):
    target = cache_path(model.key, model.source)
    assert default_model_path(model.n_faces) == target
    save_model(model, target)
    loaded = load_model(n_faces=model.n_faces)
    assert np.array_equal(loaded.spaces["S"].basis, model.spaces["S"].basis)
    target.write_bytes(b"not a zip file at all")
    rebuilt = load_model(n_faces=model.n_faces)
    assert np.allclose(rebuilt.spaces["S"].eigenvalues, model.spaces["S"].eigenvalues)
    assert read_model(target, expected_key=model.key).n_faces == model.n_faces


def test_build_from_a_folder_of_user_meshes(reference, tmp_path):
    weights = np.random.default_rng(77).standard_normal((12, 100))
    for index, vertices in enumerate(reference.identity_shapes(weights)):
        save_obj(facecore.Face(vertices, reference.faces), tmp_path / f"person{index:02d}.obj")
    model = facecore.build_model(faces_dir=tmp_path)
    assert model.n_faces == 12
    assert model.spaces["logR"].n_components == 11
    assert str(tmp_path.resolve()) in model.source
    held = held_out_human(reference, 0)
    assert np.isfinite(model.features(held).log_rotation).all()


def test_build_from_a_bad_folder_names_the_problem(reference, tmp_path):
    with pytest.raises(DatasetError, match="folder not found"):
        facecore.build_model(faces_dir=tmp_path / "absent")
    with pytest.raises(DatasetError, match="at least 3"):
        facecore.build_model(faces_dir=tmp_path)
    for index in range(3):
        save_obj(facecore.Face(reference.vertices, reference.faces), tmp_path / f"f{index}.obj")
    (tmp_path / "f1.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(DatasetError, match="f1.obj.*reference topology"):
        facecore.build_model(faces_dir=tmp_path)


def test_model_memory_is_within_budget(model):
    assert model.memory_bytes < 150e6


def test_build_from_a_folder_of_textured_meshes(reference, tmp_path):
    from facecore.skin import skin_texture
    from facecore.uvlayout import TexelMap

    layout = TexelMap.of(reference.uv, reference.faces, 256)
    weights = np.random.default_rng(78).standard_normal((6, 100))
    for index, vertices in enumerate(reference.identity_shapes(weights)):
        texture, _ = skin_texture(vertices, reference.landmarks, layout, (9, index))
        save_obj(facecore.Face(vertices, reference.faces, reference.uv, texture), tmp_path / f"p{index}.obj")
    model = facecore.build_model(faces_dir=tmp_path)
    assert model.texture is not None and model.texture.n_components == 5
    assert np.isfinite(model.texture.images).all()


def test_model_file_is_within_its_size_bound(model, model_file):
    # The test model has the default's dimensions: 99 components in every space, a 256² texture.
    assert model.spaces["S"].n_components == 99 and model.texture.resolution == 256
    assert model_file.stat().st_size <= 60e6


def test_half_precision_widens_exactly():
    half = np.arange(2**16, dtype=np.uint16).view(np.float16)
    finite = np.isfinite(half)
    widened = widen_half(half.reshape(256, 256)).ravel()
    assert widened.dtype == np.float32
    assert np.array_equal(widened[finite], half[finite].astype(np.float32))
    assert np.array_equal(np.signbit(widened[finite]), np.signbit(half[finite]))
    assert np.array_equal(np.isnan(widened), np.isnan(half)) and np.array_equal(
        np.isinf(widened), np.isinf(half)
    )


def test_a_built_model_is_already_at_its_stored_precision(model):
    for space in model.spaces.values():
        assert np.array_equal(space.basis.astype(np.float16).astype(np.float32), space.basis)
        assert np.array_equal(space.mean.astype(np.float32).astype(np.float64), space.mean)
    assert np.array_equal(model.texture.images.astype(np.float16).astype(np.float32), model.texture.images)


@pytest.fixture
def cache_folder(model, tmp_path, monkeypatch):
    """An empty cache folder whose builds return the session's model at once."""
    monkeypatch.setenv("EMBODY_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(facecore.model, "build_model", lambda *args, **kwargs: model)
    return tmp_path


def test_an_unusable_cache_file_is_rebuilt_with_a_warning(model, cache_folder):
    target = cache_path(model.key, model.source)
    target.write_bytes(b"not a zip file at all")
    messages = []
    with pytest.warns(CacheWarning, match="unusable") as record:
        load_model(n_faces=model.n_faces, progress=lambda fraction, message: messages.append(message))
    assert len(record) == 1 and str(target) in str(record[0].message)
    assert "unusable" in messages[0]
    assert read_model(target, expected_key=model.key).n_faces == model.n_faces


def test_saving_into_the_cache_removes_the_files_it_supersedes(model, cache_folder):
    import hashlib

    mine = hashlib.sha256(model.source.encode()).hexdigest()[:8]
    other_source = hashlib.sha256(b"400 humans sampled from the ICT identity model (seed 0)").hexdigest()[:8]
    superseded = [
        cache_folder / "model-v2-41ff82783a9e24bc1b14.npz",  # an older format
        cache_folder / f"model-v{MODEL_FORMAT}-{'0' * 20}.npz",  # this format, before sources were named
        cache_folder / f"model-v{MODEL_FORMAT}-{mine}-{'2' * 20}.npz",  # the same humans, other code
    ]
    others = [
        cache_folder / "notes.txt",
        cache_folder / f"model-v{MODEL_FORMAT}-unfinished.npz.part",
        cache_folder / f"model-v{MODEL_FORMAT}.npz",
        cache_folder / f"model-v{MODEL_FORMAT}-{other_source}-{'3' * 20}.npz",  # another model: kept
    ]
    newer = cache_folder / f"model-v{MODEL_FORMAT}-{mine}-{'1' * 20}.npz"  # saved by another process since
    for path in superseded + others + [newer]:
        path.write_bytes(b"x")
    for path in superseded + others:
        os.utime(path, (time.time() - 3600,) * 2)
    os.utime(newer, (time.time() + 3600,) * 2)
    with warnings.catch_warnings():
        warnings.simplefilter("error", CacheWarning)
        load_model(n_faces=model.n_faces)
    assert cache_path(model.key, model.source).exists()
    assert not any(path.exists() for path in superseded)
    assert all(path.exists() for path in others + [newer])


def test_an_unwritable_cache_folder_is_warned_about_once_before_the_build(model, tmp_path, monkeypatch):
    blocker = tmp_path / "a file"
    blocker.write_text("")
    folder = blocker / "cache"  # cannot be made (tests run as root, whom permissions do not stop)
    monkeypatch.setenv("EMBODY_CACHE_DIR", str(folder))
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        warned_before_build = []
        monkeypatch.setattr(
            facecore.model,
            "build_model",
            lambda *args, **kwargs: warned_before_build.append(len(record)) or model,
        )
        assert load_model(n_faces=model.n_faces) is model
    assert warned_before_build == [1] and len(record) == 1
    assert record[0].category is CacheWarning
    text = str(record[0].message)
    assert str(folder) in text and "EMBODY_CACHE_DIR" in text and "every start" in text


def test_cache_folder_from_the_environment_is_expanded(monkeypatch):
    monkeypatch.setenv("EMBODY_CACHE_DIR", "~/embody-cache")
    assert default_cache_dir() == Path.home() / "embody-cache"
    monkeypatch.setenv("EMBODY_CACHE_DIR", "")
    assert default_cache_dir() != Path.cwd()
