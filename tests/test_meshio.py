import os
from pathlib import Path

import numpy as np
import pytest
import trimesh

import facecore
from facecore import meshio
from facecore.errors import MeshFileError, MeshTooLargeError, NonFiniteError, OutputError, TopologyError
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
    (tmp_path / "garbage.ply").write_bytes(
        b"ply\nformat binary_little_endian 1.0\nelement vertex 99\n\x00\x01"
    )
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


# --- Files as artists make them: several materials, scene graphs, textures in odd places --------------

HEADS = Path(__file__).parent / "heads"


def _sample(texture, uv):
    """Nearest texel of ``texture`` at each UV (row 0 at v = 1)."""
    height, width = texture.shape[:2]
    x = np.clip(np.floor(uv[:, 0] * width).astype(int), 0, width - 1)
    y = np.clip(np.floor((1.0 - uv[:, 1]) * height).astype(int), 0, height - 1)
    return texture[y, x]


def _srgb_times(image, factor):
    """sRGB ``image`` times a linear glTF colour factor, back in sRGB (computed here the long way)."""
    linear = (
        np.where(image / 255 <= 0.04045, image / 255 / 12.92, ((image / 255 + 0.055) / 1.055) ** 2.4) * factor
    )
    srgb = np.where(linear <= 0.0031308, 12.92 * linear, 1.055 * linear ** (1 / 2.4) - 0.055)
    return np.round(255 * np.clip(srgb, 0, 1)).astype(np.uint8)


def _plane(x, count=5):
    """A count² grid of vertices at x … x + 1 in the z = 0 plane and its triangles."""
    u, v = np.meshgrid(np.linspace(0, 1, count), np.linspace(0, 1, count))
    vertices = np.column_stack([x + u.ravel(), v.ravel(), np.zeros(u.size)])
    cells = np.arange(count * count).reshape(count, count)[:-1, :-1].ravel()
    faces = np.concatenate(
        [
            np.column_stack([cells, cells + 1, cells + count + 1]),
            np.column_stack([cells, cells + count + 1, cells + count]),
        ]
    )
    return vertices, faces


def _write_obj(path, parts, mtllib="parts.mtl"):
    """An OBJ of one plane per part, ``parts`` a list of (material, uv or None); returns each
    part's (vertices, uv)."""
    lines = [f"mtllib {mtllib}"] if mtllib else []
    faces_lines, placed, v_count, vt_count = [], [], 0, 0
    for index, (material, uv) in enumerate(parts):
        vertices, faces = _plane(2.0 * index)
        lines += [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in vertices]
        if uv is not None:
            lines += [f"vt {u:.17g} {v:.17g}" for u, v in uv]
        faces_lines.append(f"usemtl {material}" if material else "")
        if uv is None:
            faces_lines += [f"f {a} {b} {c}" for a, b, c in faces + 1 + v_count]
        else:
            faces_lines += [
                f"f {a}/{a - v_count + vt_count} {b}/{b - v_count + vt_count} {c}/{c - v_count + vt_count}"
                for a, b, c in faces + 1 + v_count
            ]
            vt_count += len(uv)
        v_count += len(vertices)
        placed.append((vertices, uv))
    path.write_text("\n".join(lines + faces_lines) + "\n")
    return placed


def _texel_uvs(rng, image, count=25):
    """UVs at random texel centres of ``image``."""
    height, width = image.shape[:2]
    return np.column_stack(
        [(rng.integers(0, width, count) + 0.5) / width, 1.0 - (rng.integers(0, height, count) + 0.5) / height]
    )


def _save_png(path, image):
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(image).save(path)


def test_multi_material_obj_becomes_one_face_with_an_atlas(tmp_path):
    rng = np.random.default_rng(0)
    skin = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
    fins = rng.integers(0, 255, (16, 16, 3), dtype=np.uint8)
    _save_png(tmp_path / "skin.png", skin)
    _save_png(tmp_path / "fins.png", fins)
    (tmp_path / "parts.mtl").write_text(
        "newmtl face\nKd 0.8 0.8 0.8\nmap_Kd skin.png\nnewmtl back\nmap_Kd skin.png\n"
        "newmtl fins\nmap_Kd fins.png\nnewmtl hair\nKd 0.1 0.6 0.2\nnewmtl hat\nKd 0.9 0.2 0.1\n"
    )
    parts = _write_obj(
        tmp_path / "parts.obj",
        [
            ("face", _texel_uvs(rng, skin)),
            ("back", _texel_uvs(rng, skin)),
            ("fins", _texel_uvs(rng, fins)),
            ("hair", rng.random((25, 2))),
            ("hat", None),
        ],
    )
    face = load_face(tmp_path / "parts.obj")
    whole = trimesh.load(tmp_path / "parts.obj", process=False).to_mesh()
    assert np.array_equal(face.vertices, whole.vertices) and np.array_equal(face.faces, whole.faces)
    assert face.vertex_colors is None and face.texture is not None and max(face.texture.shape[:2]) <= 4096
    # the file's parts come back in trimesh's order; find each by its vertices
    for (vertices, uv), source in zip(parts, (skin, skin, fins, None, None)):
        rows = np.flatnonzero((np.abs(face.vertices[:, None] - vertices[None]).sum(axis=2) == 0).any(axis=1))
        order = np.abs(face.vertices[rows][:, None] - vertices[None]).sum(axis=2).argmin(axis=1)
        seen = _sample(face.texture, face.uv[rows])
        if source is not None:
            assert np.array_equal(seen, _sample(source, uv[order]))
        else:
            assert (seen == seen[0]).all()
    hair, hat = (face.vertices[:, 0] >= 6) & (face.vertices[:, 0] <= 7), face.vertices[:, 0] >= 8
    assert np.abs(_sample(face.texture, face.uv[hair]).astype(int) - [26, 153, 51]).max() <= 1
    assert np.abs(_sample(face.texture, face.uv[hat]).astype(int) - [230, 51, 26]).max() <= 1


def test_an_atlas_too_big_is_downscaled(tmp_path, monkeypatch):
    from facecore import meshio

    monkeypatch.setattr(meshio, "ATLAS_MAX", 64)
    quadrants = []
    for colours in (
        ((250, 0, 0), (0, 250, 0), (0, 0, 250), (250, 250, 0)),
        ((9, 9, 9), (99, 99, 99), (199, 0, 99), (0, 99, 199)),
    ):
        image = np.zeros((96, 96, 3), np.uint8)
        for (rows, columns), colour in zip(((0, 0), (0, 1), (1, 0), (1, 1)), colours):
            image[rows * 48 : (rows + 1) * 48, columns * 48 : (columns + 1) * 48] = colour
        quadrants.append((image, colours))
    _save_png(tmp_path / "a.png", quadrants[0][0])
    _save_png(tmp_path / "b.png", quadrants[1][0])
    (tmp_path / "parts.mtl").write_text("newmtl a\nmap_Kd a.png\nnewmtl b\nmap_Kd b.png\n")
    centres = np.tile([[0.25, 0.75], [0.75, 0.75], [0.25, 0.25], [0.75, 0.25]], (7, 1))[:25]
    _write_obj(tmp_path / "parts.obj", [("a", centres), ("b", centres)])
    face = load_face(tmp_path / "parts.obj")
    assert max(face.texture.shape[:2]) <= 64
    for index, (_, colours) in enumerate(quadrants):
        part = (face.vertices[:, 0] >= 2 * index) & (face.vertices[:, 0] <= 2 * index + 1)
        seen = _sample(face.texture, face.uv[part])
        expected = np.array(colours)[np.tile(np.arange(4), 7)[:25]]
        assert np.array_equal(seen, expected), index


def _glb_parts(path, rng):
    """A GLB of three primitives under transformed nodes: a texture times a colour factor, a
    texture of another size, and a colour only. Returns the expected sRGB of each."""
    from PIL import Image
    from trimesh.visual.material import PBRMaterial

    skin = rng.integers(0, 255, (32, 64, 3), dtype=np.uint8)
    fin = rng.integers(0, 255, (8, 8, 3), dtype=np.uint8)
    scene = trimesh.Scene()
    looks = []
    for index, (image, factor) in enumerate(
        ((skin, [0.5, 1.0, 0.8, 1.0]), (fin, None), (None, [0.2, 0.4, 0.9, 1.0]))
    ):
        vertices, faces = _plane(2.0 * index)
        uv = _texel_uvs(rng, image if image is not None else fin)
        material = PBRMaterial(
            baseColorTexture=None if image is None else Image.fromarray(image), baseColorFactor=factor
        )
        mesh = trimesh.Trimesh(
            vertices, faces, visual=trimesh.visual.TextureVisuals(uv=uv, material=material), process=False
        )
        turn = trimesh.transformations.rotation_matrix(0.3 * index + 0.2, [0, 1, 1], point=[1, 2, 3])
        turn[:3, 3] += [0.5, -1.0, 2.0 * index]
        scene.add_geometry(mesh, geom_name=f"part{index}", node_name=f"node{index}", transform=turn)
        stored = (
            np.round(np.array(factor if factor is not None else [1, 1, 1, 1]) * 255) / 255
        )  # glTF keeps it as uint8
        looks.append(
            (
                _srgb_times(image, stored[:3])
                if image is not None
                else _srgb_times(np.full((1, 1, 3), 255), stored[:3]),
                uv,
            )
        )
    scene.export(path)
    return looks


def test_glb_primitives_under_transformed_nodes(tmp_path):
    looks = _glb_parts(tmp_path / "parts.glb", np.random.default_rng(1))
    face = load_face(tmp_path / "parts.glb")
    scene = trimesh.load(tmp_path / "parts.glb", process=False)
    whole = scene.to_mesh()
    assert np.allclose(face.vertices, whole.vertices, rtol=0, atol=1e-12) and np.array_equal(
        face.faces, whole.faces
    )
    dumped = np.vstack([m.vertices for m in scene.dump()])
    assert np.array_equal(face.vertices, dumped)
    order = [
        int(mesh.metadata["name"][-1]) for mesh in scene.dump()
    ]  # the scene graph's order, not the file's
    for index, (expected, uv) in enumerate(looks):
        part = slice(25 * order.index(index), 25 * (order.index(index) + 1))
        seen = _sample(face.texture, face.uv[part]).astype(int)
        wanted = (
            _sample(expected, uv).astype(int)
            if expected.shape[0] > 1
            else np.broadcast_to(expected[0, 0], (25, 3))
        )
        assert np.abs(seen - wanted).max() <= 1, index


def test_glb_vertex_colours_without_a_texture(tmp_path):
    vertices, faces = _plane(0.0)
    linear = np.random.default_rng(2).integers(0, 255, (len(vertices), 3), dtype=np.uint8)
    mesh = trimesh.Trimesh(
        vertices, faces, vertex_colors=np.column_stack([linear, np.full(len(vertices), 255)]), process=False
    )
    mesh.export(tmp_path / "colours.glb")
    face = load_face(tmp_path / "colours.glb")
    assert face.texture is None and face.uv is None
    # COLOR_0 is linear (glTF); a Face's colours are sRGB
    srgb = np.where(
        linear / 255 <= 0.0031308, 12.92 * linear / 255, 1.055 * (linear / 255) ** (1 / 2.4) - 0.055
    )
    assert np.abs(face.vertex_colors.astype(int) - np.round(255 * srgb)).max() <= 1


def test_ply_vertex_colours_and_normals(tmp_path):
    mesh = trimesh.creation.icosphere(2)
    colours = np.random.default_rng(3).integers(0, 255, (len(mesh.vertices), 3), dtype=np.uint8)
    mesh.visual.vertex_colors = np.column_stack([colours, np.full(len(colours), 255)])
    normals = mesh.vertex_normals.copy()
    mesh.export(tmp_path / "ball.ply", vertex_normal=True)
    face = load_face(tmp_path / "ball.ply")
    assert np.array_equal(face.vertex_colors, colours)
    assert np.allclose(face.normals, normals, atol=1e-6)
    assert face.texture is None and face.uv is None


@pytest.mark.parametrize(
    "map_kd, where",
    [
        ("-s 1 1 1 -o 0 0 0 tex.png", "tex.png"),
        ("-blendu off -bm 0.5 -mm 0 1 tex.png", "tex.png"),
        ("/home/author/projects/heads/tex.png", "tex.png"),
        ("C:\\Users\\author\\Desktop\\heads\\tex.png", "tex.png"),
        ("TEX.PNG", "tex.png"),
        ("textures/tex.png", "textures/tex.png"),
        ("tex.png", "textures/tex.png"),
        ("..\\maps\\Tex.png", "textures/tex.png"),
        ("my skin.png", "my skin.png"),
    ],
)
def test_textures_are_found_where_artists_put_them(tmp_path, map_kd, where):
    image = np.random.default_rng(4).integers(0, 255, (8, 8, 3), dtype=np.uint8)
    _save_png(tmp_path / where, image)
    (tmp_path / "head.mtl").write_text(f"newmtl skin\nKd 1 1 1\nmap_Kd {map_kd}\n")
    _write_obj(
        tmp_path / "head.obj", [("skin", _texel_uvs(np.random.default_rng(5), image))], mtllib="head.mtl"
    )
    face = load_face(tmp_path / "head.obj")
    assert face.texture is not None and np.array_equal(face.texture, image)


def test_textures_are_named_relative_to_their_mtl(tmp_path):
    image = np.full((4, 4, 3), (10, 200, 30), np.uint8)
    image[0, 0] = 0
    _save_png(tmp_path / "materials" / "maps" / "skin.png", image)
    (tmp_path / "materials" / "Head.MTL").write_text("newmtl skin\nmap_Kd maps/skin.png\n")
    _write_obj(tmp_path / "head.obj", [("skin", np.full((25, 2), 0.5))], mtllib="materials\\head.mtl")
    assert np.array_equal(load_face(tmp_path / "head.obj").texture, image)


@pytest.mark.parametrize("missing", ["mtl", "image"])
def test_a_texture_that_cannot_be_found_leaves_the_face_uncoloured(tmp_path, missing):
    uv = np.random.default_rng(6).random((25, 2))
    if missing == "image":
        (tmp_path / "head.mtl").write_text("newmtl skin\nKd 0.8 0.8 0.8\nmap_Kd /elsewhere/gone.png\n")
    _write_obj(tmp_path / "head.obj", [("skin", uv)], mtllib="head.mtl")
    face = load_face(tmp_path / "head.obj")
    assert face.texture is None and face.vertex_colors is None
    assert len(face.vertices) == 25 and np.allclose(face.uv, uv)


def test_uvs_without_any_material_stay_uncoloured(tmp_path):
    uv = np.random.default_rng(7).random((25, 2))
    _write_obj(tmp_path / "bare.obj", [(None, uv)], mtllib=None)
    face = load_face(tmp_path / "bare.obj")
    assert face.texture is None and face.vertex_colors is None and np.allclose(face.uv, uv)
    # trimesh writes its 2×2 grey stand-in for such a mesh into the file: still no texture
    vertices, faces = _plane(0.0)
    plain = trimesh.Trimesh(vertices, faces, visual=trimesh.visual.TextureVisuals(uv=uv), process=False)
    for suffix in (".obj", ".glb"):
        plain.export(tmp_path / f"stand-in{suffix}")
        again = load_face(tmp_path / f"stand-in{suffix}")
        assert again.texture is None and again.vertex_colors is None and again.uv is not None, suffix


def test_parts_of_different_flat_colours_become_vertex_colours(tmp_path):
    (tmp_path / "parts.mtl").write_text("newmtl skin\nKd 0.9 0.7 0.6\nnewmtl hair\nKd 0.2 0.1 0.05\n")
    _write_obj(tmp_path / "parts.obj", [("skin", None), ("hair", None)])
    face = load_face(tmp_path / "parts.obj")
    assert face.texture is None
    colours = {tuple(c) for c in face.vertex_colors}
    assert colours == {(230, 178, 153), (51, 26, 13)}
    (tmp_path / "parts.mtl").write_text("newmtl skin\nKd 0.8 0.8 0.8\nnewmtl hair\nKd 0.8 0.8 0.8\n")
    assert load_face(tmp_path / "parts.obj").vertex_colors is None  # Blender's default for every material


# --- Exports that open right in Blender and game engines ----------------------------------------------


def _area_weighted(vertices, faces):
    corners = vertices[faces]
    cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    normals = np.zeros_like(vertices)
    np.add.at(normals, faces.ravel(), np.repeat(cross, 3, axis=0))
    return normals / np.linalg.norm(normals, axis=1, keepdims=True)


def _obj_lines(path, kind):
    return [line for line in path.read_text().splitlines() if line.startswith(kind + " ")]


def test_scale_multiplies_the_written_coordinates(demo, tmp_path):
    human, _ = demo
    save_obj(human, tmp_path / "metres.obj", scale=0.01)
    again = load_face(tmp_path / "metres.obj")
    assert np.allclose(again.vertices, human.vertices * 0.01, atol=1e-10)
    assert np.array_equal(again.faces, human.faces)
    with pytest.raises(facecore.ParameterError, match="scale"):
        save_obj(human, tmp_path / "bad.obj", scale=0.0)


@pytest.mark.parametrize("kind", ["textured", "plain", "coloured"])
def test_reference_topology_round_trips_with_normals(reference, tmp_path, kind):
    rng = np.random.default_rng(8)
    texture = rng.integers(0, 255, (32, 32, 3), dtype=np.uint8) if kind == "textured" else None
    colours = (
        rng.integers(0, 255, (len(reference.vertices), 3), dtype=np.uint8) if kind == "coloured" else None
    )
    face = facecore.Face(reference.vertices, reference.faces, reference.uv, texture, colours)
    save_obj(face, tmp_path / "out.obj")
    assert (
        len(_obj_lines(tmp_path / "out.obj", "vn")) == 9409
        and "\ns 1\n" in (tmp_path / "out.obj").read_text()
    )
    again = load_face(tmp_path / "out.obj")
    assert np.allclose(again.vertices, face.vertices, atol=1e-8) and np.array_equal(again.faces, face.faces)
    if kind == "textured":
        assert np.allclose(again.uv, reference.uv, atol=1e-9) and np.array_equal(again.texture, texture)
    if kind == "coloured":
        assert np.array_equal(again.vertex_colors, colours) and again.texture is None
    assert np.einsum("ij,ij->i", again.normals, _area_weighted(face.vertices, face.faces)).min() > 1 - 1e-5
    # trimesh's own reader gives the vertices back in order with either setting (a baked texture's
    # per-triangle UVs split every vertex unless the order is kept)
    for maintain_order in (True, False) if kind != "coloured" else (True,):
        plain = trimesh.load(tmp_path / "out.obj", process=False, maintain_order=maintain_order)
        assert len(plain.vertices) == 9409 and np.allclose(plain.vertices, face.vertices, atol=1e-8)
        assert np.array_equal(plain.faces, face.faces)


def test_vertex_colours_are_baked_into_a_material(reference, tmp_path):
    colours = np.clip(128 + 9 * reference.vertices, 0, 255).astype(np.uint8)
    face = facecore.Face(reference.vertices, reference.faces, vertex_colors=colours)
    written = save_obj(face, tmp_path / "painted.obj")
    assert [p.name for p in written] == ["painted.obj", "painted.mtl", "painted.png"]
    assert "map_Kd painted.png" in (tmp_path / "painted.mtl").read_text()
    assert len(_obj_lines(tmp_path / "painted.obj", "v")[0].split()) == 7  # the colours stay in the v lines
    baked = trimesh.load(tmp_path / "painted.obj", process=False)
    corner_colours = colours[reference.faces].reshape(-1, 3)
    seen = _sample(np.asarray(baked.visual.material.image.convert("RGB")), baked.visual.uv)
    # trimesh splits every corner (its own UV); each must see its vertex's colour
    assert len(baked.vertices) == corner_colours.shape[0]
    assert np.array_equal(seen[baked.faces.ravel()], corner_colours)


def test_seams_are_welded_and_hard_edges_kept(tmp_path):
    box = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
    split = box.vertices[box.faces].reshape(-1, 3)  # 36 vertices at 8 positions, as a file split per face
    faces = np.arange(36).reshape(-1, 3)
    soft = facecore.Face(split, faces)
    save_obj(soft, tmp_path / "soft.obj")
    assert (
        len(_obj_lines(tmp_path / "soft.obj", "v")) == 8 and len(_obj_lines(tmp_path / "soft.obj", "vn")) == 8
    )
    welded = load_face(tmp_path / "soft.obj")
    assert len(welded.vertices) == 8  # one normal per corner of the box, over all its triangles there
    assert (
        np.einsum("ij,ij->i", welded.normals, _area_weighted(welded.vertices, welded.faces)).min() > 1 - 1e-5
    )
    hard = facecore.Face(split, faces, normals=np.repeat(box.face_normals, 3, axis=0))
    save_obj(hard, tmp_path / "hard.obj")
    assert (
        len(_obj_lines(tmp_path / "hard.obj", "v")) == 8
        and len(_obj_lines(tmp_path / "hard.obj", "vn")) == 24
    )
    again = load_face(tmp_path / "hard.obj")
    assert len(again.vertices) == 24  # one per corner and direction
    assert np.allclose(np.abs(again.normals).max(axis=1), 1.0)
    # normals within 1° of each other count as one (a float32 round trip must not make edges hard)
    nearly = box.vertex_normals[box.faces].reshape(-1, 3) + np.random.default_rng(9).normal(0, 1e-3, (36, 3))
    save_obj(facecore.Face(split, faces, normals=nearly), tmp_path / "nearly.obj")
    assert len(_obj_lines(tmp_path / "nearly.obj", "vn")) == 8


def test_failed_baked_export_leaves_nothing_behind(reference, tmp_path, monkeypatch):
    face = facecore.Face(reference.vertices, reference.faces, vertex_colors=np.full((9409, 3), 90, np.uint8))
    real_replace = os.replace
    calls = []

    def failing_replace(source, target):
        calls.append(target)
        if len(calls) == 3:
            raise OSError(28, "No space left on device")
        real_replace(source, target)

    monkeypatch.setattr(os, "replace", failing_replace)
    with pytest.raises(OutputError, match="No space left"):
        save_obj(face, tmp_path / "out.obj")
    assert list(tmp_path.iterdir()) == []


# --- The artists' heads in tests/heads (see each SOURCE.md) -------------------------------------------


def _head_files():
    if not HEADS.is_dir():
        return [pytest.param(None, marks=pytest.mark.skip(reason=f"no artist heads in {HEADS}"))]
    files = sorted(
        p
        for folder in HEADS.iterdir()
        if folder.is_dir()
        for p in folder.iterdir()
        if p.suffix.lower() in (".obj", ".glb", ".gltf")
    )
    return [pytest.param(p, id=p.parent.name) for p in files]


def _file_images(path):
    """The texture images a head file names (an OBJ's map_Kd, a GLB's images)."""
    if path.suffix.lower() == ".obj":
        mtl = [
            line.split(None, 1)[1].strip()
            for line in path.read_text(errors="replace").splitlines()
            if line.startswith("mtllib ")
        ]
        names = [
            line.split(None, 1)[1].strip()
            for m in mtl
            if (path.parent / m).exists()
            for line in (path.parent / m).read_text(errors="replace").splitlines()
            if line.lower().startswith("map_kd ")
        ]
        return names
    scene = trimesh.load(path, process=False)
    return [
        g.visual.material.baseColorTexture
        for g in scene.geometry.values()
        if getattr(getattr(g.visual, "material", None), "baseColorTexture", None) is not None
    ]


@pytest.mark.parametrize("path", _head_files())
def test_artist_heads_load_in_their_own_frame_with_their_texture(path, tmp_path):
    from PIL import Image

    face = load_face(path)
    loaded = trimesh.load(path, process=False)
    whole = loaded.to_mesh() if isinstance(loaded, trimesh.Scene) else loaded
    assert np.allclose(face.vertices, whole.vertices, rtol=0, atol=1e-9), (
        "not the frame of the landmark sidecar"
    )
    assert np.array_equal(face.faces, whole.faces)
    images = _file_images(path)
    if images:
        assert face.texture is not None and face.uv is not None
        if len(images) == 1 and isinstance(images[0], str):
            source = np.asarray(Image.open(path.parent / images[0]).convert("RGB"))
            assert np.array_equal(face.texture, source)
    if isinstance(loaded, trimesh.Scene) and face.texture is not None:
        start = 0
        for mesh in loaded.dump():  # each part's colours, sampled in the atlas and in its own image
            part = slice(start, start + len(mesh.vertices))
            start += len(mesh.vertices)
            material = mesh.visual.material
            image = getattr(material, "baseColorTexture", None) or getattr(material, "image", None)
            factor = (
                np.ones(3)
                if getattr(material, "baseColorFactor", None) is None
                else material.baseColorFactor[:3] / 255
            )
            if image is not None:
                uv = mesh.visual.uv
                uv = np.where((uv < 0) | (uv > 1), uv % 1.0, uv)
                expected = _srgb_times(_sample(np.asarray(image.convert("RGB")), uv), factor)
            elif hasattr(material, "baseColorFactor"):
                expected = _srgb_times(np.full((1, 3), 255), factor)
            else:
                expected = np.asarray(material.diffuse[:3])[None]
            seen = _sample(face.texture, face.uv[part]).astype(int)
            assert (np.abs(seen - expected).max(axis=1) <= 1).mean() > 0.99, mesh.metadata["name"]
    written = save_obj(face, tmp_path / "export.obj")
    assert len(_obj_lines(written[0], "v")) == len(np.unique(face.vertices, axis=0))
    again = load_face(written[0])
    assert len(again.faces) == len(face.faces)
    if face.texture is not None:
        assert np.array_equal(again.texture, face.texture)
        # the same UV at every corner of every triangle, before and after
        assert np.abs(again.uv[again.faces] - face.uv[face.faces]).max() < 1e-9


# --- Hostile files and interrupted exports ------------------------------------------------------------


def test_a_symlink_loop_is_named_as_one(tmp_path):
    (tmp_path / "a.obj").symlink_to(tmp_path / "b.obj")
    (tmp_path / "b.obj").symlink_to(tmp_path / "a.obj")
    with pytest.raises(MeshFileError, match="a.obj: is a symlink loop"):
        load_face(tmp_path / "a.obj")
    (tmp_path / "dangling.obj").symlink_to(tmp_path / "gone.obj")
    with pytest.raises(MeshFileError, match="dangling.obj: file not found"):
        load_face(tmp_path / "dangling.obj")


@pytest.mark.parametrize("corner", ["0", "0/1", "1/0", "1//0", "-0"])
def test_an_obj_face_index_0_is_refused_with_its_line(tmp_path, corner):
    """OBJ counts from 1; trimesh would take 0 for -1, the last vertex, and read a wrong face."""
    (tmp_path / "zero.obj").write_text(f"v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1 2 3\nf 2 3 {corner}\n")
    with pytest.raises(MeshFileError, match="zero.obj: line 6: face index 0"):
        load_face(tmp_path / "zero.obj")
    vertices = "".join(f"v {k} {k * k} {k % 3}\n" for k in range(10))
    (tmp_path / "fine.obj").write_text(vertices + "f 1 2 3\nf -1 -2 -3\nf 10 1 2\n")
    assert load_face(tmp_path / "fine.obj").faces.shape == (3, 3)


def test_a_mesh_over_the_size_limit_is_refused_before_it_is_parsed(tmp_path, monkeypatch):
    """With the real limit, from what an OBJ and a PLY say of themselves, without parsing them."""
    (tmp_path / "huge.obj").write_bytes(b"v 0 0 0\n" * (meshio.MAX_VERTICES + 1) + b"f 1 2 3\n")
    with pytest.raises(
        MeshTooLargeError, match=f"huge.obj: has {meshio.MAX_VERTICES + 1:,} vertices.*decimate"
    ):
        load_face(tmp_path / "huge.obj")
    header = f"ply\nformat ascii 1.0\nelement vertex 100\nelement face {meshio.MAX_TRIANGLES + 1}\n"
    (tmp_path / "huge.ply").write_text(header + "property list uchar int vertex_indices\nend_header\n")
    with pytest.raises(MeshTooLargeError, match="huge.ply: has .* triangles"):
        load_face(tmp_path / "huge.ply")


@pytest.mark.parametrize("suffix", [".obj", ".glb", ".off"])
def test_a_mesh_over_the_size_limit_is_refused_in_any_format(tmp_path, monkeypatch, suffix):
    sphere = trimesh.creation.icosphere(4)  # 2,562 vertices, 5,120 triangles
    sphere.export(tmp_path / f"sphere{suffix}")
    assert len(load_face(tmp_path / f"sphere{suffix}").vertices) == 2562
    monkeypatch.setattr(meshio, "MAX_VERTICES", 2000)
    with pytest.raises(MeshTooLargeError, match=f"sphere{suffix}: has 2,562 vertices, more than the 2,000"):
        load_face(tmp_path / f"sphere{suffix}")


def _textured(demo, grey):
    _, artistic = demo
    return facecore.Face(artistic.vertices, artistic.faces, artistic.uv, np.full((8, 8, 3), grey, np.uint8))


@pytest.mark.parametrize("failing", [2, 3])
def test_a_failed_export_keeps_the_previous_export(demo, tmp_path, monkeypatch, failing):
    """The PNG's or the OBJ's rename fails after the MTL's (and the PNG's) went through: the
    files already replaced get their previous versions back, all three as they were."""
    written = save_obj(_textured(demo, 90), tmp_path / "out.obj")
    before = {path.name: path.read_bytes() for path in written}
    real_replace = os.replace
    calls = []

    def failing_replace(source, target):
        calls.append(target)
        if len(calls) == failing:
            raise OSError(28, "No space left on device")
        real_replace(source, target)

    monkeypatch.setattr(os, "replace", failing_replace)
    with pytest.raises(OutputError, match="No space left"):
        save_obj(_textured(demo, 200), tmp_path / "out.obj")
    assert {path.name: path.read_bytes() for path in tmp_path.iterdir()} == before
    assert load_face(tmp_path / "out.obj").texture[0, 0].tolist() == [90, 90, 90]


@pytest.mark.parametrize("length", [250, 255])
def test_a_file_name_of_any_legal_length_exports(demo, tmp_path, length):
    """The temporary names are short: a target name up to NAME_MAX (255 bytes) can be written."""
    target = tmp_path / ("a" * (length - 4) + ".obj")
    written = save_obj(_textured(demo, 90), target)
    assert [len(path.name.encode()) for path in written] == [length] * 3
    assert sorted(tmp_path.iterdir()) == sorted(written)
    assert load_face(target).texture[0, 0].tolist() == [90, 90, 90]


def _dead_pid() -> int:
    import subprocess

    finished = subprocess.Popen(["true"])
    finished.wait()
    return finished.pid


def test_stale_parts_of_a_killed_process_are_swept_by_the_next_export(demo, tmp_path):
    """Temporary files and folders a killed export left (its pid gone, untouched for
    STALE_SECONDS) go when the folder is next written to; a live process's, a fresh one and a
    user's own file stay."""
    dead = _dead_pid()
    old = os.stat(tmp_path).st_mtime - 2 * meshio.STALE_SECONDS
    stale_file = tmp_path / f".embody-{dead}-k3j2h1.part"
    stale_file.write_bytes(b"half an OBJ")
    stale_folder = tmp_path / f".embody-{dead}-x9y8z7.part"
    stale_folder.mkdir()
    (stale_folder / "human-000.obj").write_bytes(b"a character")
    live = tmp_path / f".embody-{os.getppid()}-aaaaaa.part"
    live.write_bytes(b"being written")
    fresh = tmp_path / f".embody-{dead}-bbbbbb.part"
    fresh.write_bytes(b"just written")
    mine = tmp_path / ".embody-notes.part"
    mine.write_bytes(b"the user's")
    for path in (stale_file, stale_folder, live, mine):
        os.utime(path, (old, old))
    written = save_obj(demo[0], tmp_path / "out.obj")
    assert sorted(tmp_path.iterdir()) == sorted([*written, live, fresh, mine])
