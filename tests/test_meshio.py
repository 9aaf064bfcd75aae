import os
from pathlib import Path

import numpy as np
import pytest
import trimesh

import facecore
from facecore.errors import MeshFileError, NonFiniteError, OutputError, TopologyError
from facecore.meshio import load_face, save_obj
from facecore.reference import require_reference_topology


def test_obj_round_trip_keeps_vertices_order_and_uvs(demo, tmp_path):
    artistic = facecore.Face(demo[1].vertices, demo[1].faces, demo[1].uv)
    written = save_obj(artistic, tmp_path / "cartoon.obj")
    assert written == [tmp_path / "cartoon.obj"]
    again = load_face(tmp_path / "cartoon.obj")
    assert np.allclose(again.vertices, artistic.vertices, atol=1e-8)
    assert np.array_equal(again.faces, artistic.faces)
    require_reference_topology(again)
    plain = trimesh.load(tmp_path / "cartoon.obj", process=False)
    assert np.allclose(plain.vertices, artistic.vertices, atol=1e-8)


def test_textured_export_writes_mtl_and_png_by_relative_name(demo, tmp_path):
    _, artistic = demo
    texture = np.zeros((64, 64, 3), np.uint8)
    texture[:32] = (200, 80, 40)
    textured = facecore.Face(artistic.vertices, artistic.faces, artistic.uv, texture)
    written = save_obj(textured, tmp_path / "skin.obj")
    assert {p.name for p in written} == {"skin.obj", "skin.mtl", "skin.png"}
    assert "mtllib skin.mtl" in (tmp_path / "skin.obj").read_text()
    assert "map_Kd skin.png" in (tmp_path / "skin.mtl").read_text()
    again = load_face(tmp_path / "skin.obj")
    assert again.texture is not None and again.texture.shape == (64, 64, 3)
    assert np.array_equal(again.texture, texture)
    assert np.allclose(again.uv, artistic.uv, atol=1e-6)
    assert oct(os.stat(tmp_path / "skin.obj").st_mode & 0o777) != oct(0o600)


def test_failed_export_leaves_nothing_behind(demo, tmp_path, monkeypatch):
    _, artistic = demo
    textured = facecore.Face(artistic.vertices, artistic.faces, artistic.uv, np.full((8, 8, 3), 90, np.uint8))
    calls = []
    real_replace = os.replace

    def failing_replace(source, target):
        calls.append(target)
        if len(calls) == 2:
            raise OSError(28, "No space left on device")
        real_replace(source, target)

    monkeypatch.setattr(os, "replace", failing_replace)
    with pytest.raises(OutputError, match="No space left"):
        save_obj(textured, tmp_path / "out.obj")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "target, message",
    [("missing/out.obj", "does not exist"), ("out.ply", "must end in .obj"), (".", "must end in .obj")],
)
def test_bad_export_paths_are_refused(demo, tmp_path, target, message):
    with pytest.raises(OutputError, match=message):
        save_obj(demo[0], tmp_path / target)


def test_unwritable_folder_is_refused(demo, tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        expected = "cannot write|not writable"
        with pytest.raises(OutputError, match=expected):
            save_obj(demo[0], (locked if not os.access(locked, os.W_OK) else Path("/proc")) / "out.obj")
    finally:
        locked.chmod(0o700)


def test_missing_empty_and_corrupt_files(tmp_path):
    with pytest.raises(MeshFileError, match="not found"):
        load_face(tmp_path / "absent.obj")
    (tmp_path / "empty.obj").write_bytes(b"")
    with pytest.raises(MeshFileError, match="empty"):
        load_face(tmp_path / "empty.obj")
    (tmp_path / "garbage.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 99\n\x00\x01")
    with pytest.raises(MeshFileError, match="garbage.ply"):
        load_face(tmp_path / "garbage.ply")
    (tmp_path / "words.obj").write_text("this is not a mesh\n")
    with pytest.raises(MeshFileError, match="not a triangle mesh"):
        load_face(tmp_path / "words.obj")
    (tmp_path / "face.txt").write_text("v 0 0 0\n")
    with pytest.raises(MeshFileError, match="unsupported file type"):
        load_face(tmp_path / "face.txt")
    with pytest.raises(MeshFileError, match="folder"):
        load_face(tmp_path)


def test_point_cloud_is_not_a_triangle_mesh(tmp_path):
    (tmp_path / "points.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    with pytest.raises(MeshFileError, match="not a triangle mesh"):
        load_face(tmp_path / "points.obj")


def test_non_finite_coordinates_are_refused(tmp_path):
    (tmp_path / "nan.obj").write_text("v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(NonFiniteError, match="nan.obj: 1 vertices"):
        load_face(tmp_path / "nan.obj")
    (tmp_path / "inf.obj").write_text("v 0 0 0\nv inf 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(NonFiniteError):
        load_face(tmp_path / "inf.obj")


def test_other_formats_load(demo, tmp_path):
    human, _ = demo
    mesh = trimesh.Trimesh(human.vertices, human.faces, process=False)
    for suffix in (".ply", ".stl", ".off", ".glb"):
        mesh.export(tmp_path / f"face{suffix}")
        face = load_face(tmp_path / f"face{suffix}")
        assert len(face.faces) == len(human.faces)
    assert np.array_equal(load_face(tmp_path / "face.ply").faces, human.faces)


def test_wrong_topology_asks_for_registration(tmp_path):
    trimesh.creation.icosphere(3).export(tmp_path / "sphere.obj")
    face = load_face(tmp_path / "sphere.obj")
    with pytest.raises(TopologyError, match="sphere.obj.*needs registration"):
        require_reference_topology(face, tmp_path / "sphere.obj")
