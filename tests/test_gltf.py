"""GLB export: the Khronos glTF-Validator's verdict, and the files read back by pygltflib, trimesh and
load_face, on the shipped cartoon (textured, with morph targets), a shipped vertex-coloured mesh and
real artist heads with UV seams and hard edges."""

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from real_heads import head_path

import facecore
from facecore.demo import demo_mesh_path
from facecore.errors import OutputError, ParameterError
from facecore.gltf import ROUGHNESS, ZERO_POSITION, save_glb
from facecore.meshio import _SRGB_TO_LINEAR, _srgb8, _weld

VALIDATOR = Path(__file__).resolve().parents[1] / "tools" / "validate_gltf.js"


def validate(path) -> dict:
    """The glTF-Validator's report on a file; skipped without node or the validator, except in CI."""

    def missing(reason):
        if os.environ.get("CI"):
            pytest.fail(f"{reason}; CI must run the validator (tools/test.sh installs it)")
        pytest.skip(reason)

    node = shutil.which("node")
    if node is None:
        missing("node is not installed")
    run = subprocess.run([node, str(VALIDATOR), str(path)], capture_output=True, text=True, timeout=120)
    if run.returncode == 2:
        missing(run.stderr.strip())
    return json.loads(run.stdout)


def assert_valid(path) -> dict:
    report = validate(path)
    issues = report["issues"]
    problems = [m for m in issues["messages"] if m["severity"] <= 1]  # 0 errors, 1 warnings
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, problems
    return report


def read(path):
    from pygltflib import GLTF2

    gltf = GLTF2.load(str(path))
    return gltf, gltf.binary_blob()


_DTYPES = {5126: np.float32, 5123: np.uint16, 5125: np.uint32}
_WIDTHS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3}


def accessor(gltf, blob, index) -> np.ndarray:
    """An accessor's values (count, k), sparse ones filled in over their zeros (or their base)."""

    def view(number, dtype, count, width, offset=0):
        start = (gltf.bufferViews[number].byteOffset or 0) + (offset or 0)
        return np.frombuffer(blob, dtype, count * width, start).reshape(count, width)

    a = gltf.accessors[index]
    dtype, width = _DTYPES[a.componentType], _WIDTHS[a.type]
    if a.bufferView is None:
        values = np.zeros((a.count, width), dtype)
    else:
        values = view(a.bufferView, dtype, a.count, width, a.byteOffset).copy()
    if a.sparse is not None:
        indices = a.sparse.indices
        where = view(
            indices.bufferView, _DTYPES[indices.componentType], a.sparse.count, 1, indices.byteOffset
        )
        values[where[:, 0]] = view(a.sparse.values.bufferView, dtype, a.sparse.count, width)
    return values


def local_bump(face, centre, radius, direction):
    """A smooth displacement of the vertices within ``radius`` of ``centre``, zero beyond it."""
    distance = np.linalg.norm(face.vertices - centre, axis=1) / radius
    weight = np.where(distance < 1, (1 - distance**2) ** 2, 0.0)
    return weight[:, None] * np.asarray(direction, np.float64)


@pytest.fixture(scope="module")
def cartoon(demo, reference):
    """The shipped cartoon (textured), with a local target on the jaw, a global one and a zero one."""
    face = demo[1]
    chin = face.vertices[reference.landmarks[8]]
    targets = {
        "jawOpen": local_bump(face, chin, 3.0, [0.0, -1.5, 0.3]),
        "puff": 0.05 * (face.vertices - face.vertices.mean(axis=0)),
        "tongueOut": np.zeros_like(face.vertices),
    }
    return face, targets


@pytest.fixture(scope="module")
def cartoon_glb(cartoon, tmp_path_factory):
    face, targets = cartoon
    return save_glb(face, tmp_path_factory.mktemp("glb") / "cartoon.glb", targets=targets)


def test_the_cartoon_with_targets_is_valid_gltf(cartoon_glb):
    report = assert_valid(cartoon_glb)
    info = report["info"]
    assert info["hasMorphTargets"] and info["hasTextures"]
    assert (info["totalVertexCount"], info["totalTriangleCount"]) == (9409, 18460)
    assert report["issues"]["numInfos"] == 0, report["issues"]["messages"]


def test_the_file_holds_the_face_in_metres(cartoon, cartoon_glb):
    face, _ = cartoon
    gltf, blob = read(cartoon_glb)
    assert len(gltf.meshes) == len(gltf.nodes) == 1 and gltf.scenes[gltf.scene].nodes == [0]
    (primitive,) = gltf.meshes[0].primitives
    positions = accessor(gltf, blob, primitive.attributes.POSITION)
    np.testing.assert_allclose(positions, 0.01 * face.vertices, atol=1e-7)
    bounds = gltf.accessors[primitive.attributes.POSITION]
    assert bounds.min == positions.min(axis=0).tolist() and bounds.max == positions.max(axis=0).tolist()
    diagonal = np.linalg.norm(np.subtract(bounds.max, bounds.min))
    assert diagonal == pytest.approx(0.01 * face.diagonal, rel=1e-6)
    np.testing.assert_array_equal(accessor(gltf, blob, primitive.indices).reshape(-1, 3), face.faces)
    uv = accessor(gltf, blob, primitive.attributes.TEXCOORD_0)
    np.testing.assert_allclose(uv, np.column_stack([face.uv[:, 0], 1 - face.uv[:, 1]]), atol=1e-7)
    normals = accessor(gltf, blob, primitive.attributes.NORMAL)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1, atol=1e-6)
    outward = np.einsum(
        "ij,ij->i", normals, facecore.gradients.VertexNormals(face.faces, 9409)(face.vertices)
    )
    assert outward.min() > 0.999  # area-weighted, as the OBJ writes them


def test_the_texture_is_an_embedded_png_in_a_rough_material(cartoon, cartoon_glb):
    import io

    from PIL import Image

    face, _ = cartoon
    gltf, blob = read(cartoon_glb)
    (material,) = gltf.materials
    pbr = material.pbrMetallicRoughness
    assert (pbr.metallicFactor, pbr.roughnessFactor) == (0.0, ROUGHNESS)
    image = gltf.images[gltf.textures[pbr.baseColorTexture.index].source]
    assert image.mimeType == "image/png" and image.uri is None
    view = gltf.bufferViews[image.bufferView]
    png = blob[view.byteOffset : view.byteOffset + view.byteLength]
    np.testing.assert_array_equal(np.asarray(Image.open(io.BytesIO(png)).convert("RGB")), face.texture)


def test_morph_targets_are_named_in_order_with_their_deltas(cartoon, cartoon_glb):
    face, targets = cartoon
    gltf, blob = read(cartoon_glb)
    mesh = gltf.meshes[0]
    (primitive,) = mesh.primitives
    assert mesh.extras["targetNames"] == list(targets)
    assert mesh.weights == [0.0] * len(targets) and len(primitive.targets) == len(targets)
    base = accessor(gltf, blob, primitive.attributes.POSITION)
    base_normals = accessor(gltf, blob, primitive.attributes.NORMAL)
    tolerance = ZERO_POSITION * 0.01 * face.diagonal + 1e-7
    for (name, delta), target in zip(targets.items(), primitive.targets):
        position = gltf.accessors[target["POSITION"]]
        written = accessor(gltf, blob, target["POSITION"])
        assert position.min == written.min(axis=0).tolist(), name
        assert position.max == written.max(axis=0).tolist(), name
        np.testing.assert_allclose(written, 0.01 * delta, atol=tolerance, err_msg=name)
        normals = base_normals + accessor(gltf, blob, target["NORMAL"])
        np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1, atol=1e-3, err_msg=name)
        moved = np.linalg.norm(delta, axis=1) > 0
        touched = np.zeros(len(delta), bool)
        touched[face.faces[moved[face.faces].any(axis=1)].ravel()] = True
        assert not np.abs(normals - base_normals)[~touched].any(), name  # only where a triangle moved
    # The local and the zero target are sparse, the global one dense (sparse would be larger).
    sparse = [gltf.accessors[t["POSITION"]].sparse for t in primitive.targets]
    assert sparse[0] is not None and sparse[0].count < 0.1 * len(base)
    assert sparse[1] is None
    assert (
        sparse[2] is not None
        and sparse[2].count == 1
        and not accessor(gltf, blob, primitive.targets[2]["POSITION"]).any()
    )
    assert (
        accessor(gltf, blob, primitive.targets[0]["POSITION"])[:, 1].min() < -0.014
    )  # the jaw moves down 1.5 cm


def test_trimesh_and_load_face_read_it_back(cartoon, cartoon_glb):
    import trimesh

    face, targets = cartoon
    scene = trimesh.load(cartoon_glb)
    (mesh,) = scene.geometry.values()
    assert len(mesh.vertices) == len(face.vertices) and len(mesh.faces) == len(face.faces)
    assert mesh.metadata["targetNames"] == list(targets)
    assert mesh.visual.material.baseColorTexture.size == face.texture.shape[1::-1]
    back = facecore.load_face(cartoon_glb)
    np.testing.assert_allclose(back.vertices * 100, face.vertices, atol=1e-4)
    np.testing.assert_array_equal(back.faces, face.faces)
    np.testing.assert_allclose(back.uv, face.uv, atol=1e-6)
    np.testing.assert_array_equal(back.texture, face.texture)


def test_a_vertex_coloured_face_carries_color_0(tmp_path):
    import trimesh

    face = facecore.load_face(demo_mesh_path("goblin"))
    assert face.vertex_colors is not None and face.texture is None
    path = save_glb(face, tmp_path / "goblin.glb", scale=1.0)
    assert_valid(path)
    gltf, blob = read(path)
    (primitive,) = gltf.meshes[0].primitives
    assert primitive.attributes.TEXCOORD_0 is None and not gltf.images
    assert gltf.materials[0].pbrMetallicRoughness.metallicFactor == 0.0
    linear = accessor(gltf, blob, primitive.attributes.COLOR_0)
    np.testing.assert_allclose(linear, _SRGB_TO_LINEAR[face.vertex_colors], atol=1e-7)
    np.testing.assert_array_equal(_srgb8(linear), face.vertex_colors)  # sRGB in the face, linear in the file
    (mesh,) = trimesh.load_scene(path, process=False).geometry.values()
    assert len(mesh.visual.vertex_attributes["color"]) == len(face.vertices)
    # embody reads its own export back with its colours (a texture visual's copy used to drop them).
    again = facecore.load_face(path)
    assert again.vertex_colors is not None
    np.testing.assert_array_equal(again.vertex_colors, face.vertex_colors)


@pytest.mark.parametrize("name", ["snoutx10k", "gsimone_suzanne"])
def test_artist_heads_with_seams_and_hard_edges_round_trip(name, tmp_path):
    """snoutx10k: a textured head whose UV seams split vertices (223 vertices at 175 positions);
    gsimone_suzanne: a glTF with its own flat-shaded normals (7,872 vertices at 2,012 positions)."""
    import trimesh

    face = facecore.load_face(head_path(name))
    target = {
        "bulge": local_bump(
            face, face.vertices.mean(axis=0), 0.3 * face.diagonal, [0, 0, 0.05 * face.diagonal]
        )
    }
    path = save_glb(face, tmp_path / f"{name}.glb", targets=target, scale=1.0)
    assert_valid(path)
    gltf, blob = read(path)
    (primitive,) = gltf.meshes[0].primitives
    normals = accessor(gltf, blob, primitive.attributes.NORMAL)
    position, group = _weld(face.vertices, face.normals)
    # Vertices of one group (one position, one direction in the file) share one normal: a seam
    # does not show. Where the file had a hard edge, the position keeps several.
    first = np.unique(group, return_index=True)[1]
    np.testing.assert_array_equal(normals, normals[first][group])
    directions = len(np.unique(np.column_stack([position, group]), axis=0))
    assert directions == len(first)
    if name == "gsimone_suzanne":
        assert len(first) > 3 * (position.max() + 1)  # flat shaded: a normal per face corner, kept
    else:
        assert len(first) == position.max() + 1 < len(face.vertices)  # seams welded
    scene = trimesh.load(path)
    (mesh,) = scene.geometry.values()
    assert len(mesh.vertices) == len(face.vertices) and mesh.metadata["targetNames"] == ["bulge"]
    back = facecore.load_face(path)
    np.testing.assert_allclose(back.vertices, face.vertices, atol=1e-6 * face.diagonal)
    np.testing.assert_array_equal(back.faces, face.faces)
    if face.texture is not None:
        np.testing.assert_array_equal(back.texture, face.texture)


def test_bad_paths_are_refused_naming_the_file(cartoon, tmp_path):
    face, _ = cartoon
    for path, problem in [
        (tmp_path / "face.obj", "must end in .glb"),
        (tmp_path / "missing" / "face.glb", "folder does not exist"),
    ]:
        with pytest.raises(OutputError, match=problem) as caught:
            save_glb(face, path)
        assert str(caught.value.path) in str(caught.value)
    (tmp_path / "folder.glb").mkdir()
    with pytest.raises(OutputError, match="is a folder"):
        save_glb(face, tmp_path / "folder.glb")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["folder.glb"]


def test_bad_targets_are_refused_naming_the_target(cartoon, tmp_path):
    face, _ = cartoon
    path = tmp_path / "face.glb"
    broken = np.zeros_like(face.vertices)
    broken[17, 1] = np.nan
    with pytest.raises(ParameterError, match="'eyeBlinkLeft' has NaN or infinite deltas at 1 vertices"):
        save_glb(face, path, targets={"jawOpen": np.zeros_like(face.vertices), "eyeBlinkLeft": broken})
    with pytest.raises(ParameterError, match=r"'mouthClose' has shape \(9408, 3\), not \(9409, 3\)"):
        save_glb(face, path, targets={"mouthClose": np.zeros((9408, 3))})
    with pytest.raises(ParameterError, match="scale"):
        save_glb(face, path, scale=0.0)
    assert not list(tmp_path.iterdir())


def test_a_failed_write_keeps_the_previous_file(cartoon, tmp_path, monkeypatch):
    face, targets = cartoon
    path = save_glb(face, tmp_path / "face.glb")
    before = path.read_bytes()

    def full_disk(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", full_disk)
    with pytest.raises(OutputError, match="No space left on device"):
        save_glb(face, path, targets=targets)
    monkeypatch.undo()
    with pytest.raises(ParameterError):
        save_glb(face, path, targets={"bad": np.full_like(face.vertices, np.inf)})
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["face.glb"]  # no partial file beside it
