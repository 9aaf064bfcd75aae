"""Exports opened in real Blender: ``bpy`` from PyPI in a venv of its own, made on first use.

bpy 5.0.1 is Blender 5.0 as a Python module; its one Linux wheel is for CPython 3.11
(``Requires-Python ==3.11.*``, cp311 manylinux_2_28), the Python this project runs on. The venv is
built once in the user's cache folder (``$XDG_CACHE_HOME/embody-test/bpy-venv``, 0.97 GB; 20–25 s
on the machine this was written on, mostly the wheel's download) under a temporary name and renamed
into place when bpy imports, so an interrupted install is not mistaken for a ready one.
Without a network the test is skipped, saying why.
"""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import facecore
from facecore.meshio import load_face, save_obj

pytestmark = pytest.mark.slow

BPY_VERSION = "5.0.1"

INSPECT = r'''
import json, sys
import bpy
import numpy as np


def normal_spread(mesh):
    """Largest angle (degrees) between a corner's normal and the mean of its vertex's corners:
    about 0 where the mesh is smooth, 55 at a cube's hard corner."""
    corner_vertex = np.empty(len(mesh.loops), np.int64)
    mesh.loops.foreach_get("vertex_index", corner_vertex)
    normals = np.empty(3 * len(mesh.loops))
    mesh.corner_normals.foreach_get("vector", normals)
    normals = normals.reshape(-1, 3)
    mean = np.zeros((len(mesh.vertices), 3))
    np.add.at(mean, corner_vertex, normals)
    mean /= np.linalg.norm(mean, axis=1, keepdims=True)
    cosine = np.clip((normals * mean[corner_vertex]).sum(axis=1), -1.0, 1.0)
    return float(np.degrees(np.arccos(cosine)).max())

report = {}
for path in sys.argv[1:]:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.obj_import(filepath=path)
    meshes = [o for o in bpy.context.scene.objects if o.type == "MESH"]
    bpy.context.view_layer.update()
    materials = []
    for o in meshes:
        for slot in o.material_slots:
            material = slot.material
            links = material.node_tree.links if material and material.use_nodes else []
            base = [l.from_node for l in links if l.to_node.type == "BSDF_PRINCIPLED" and l.to_socket.name == "Base Color"]
            images = [n.image for n in base if n.type == "TEX_IMAGE" and n.image is not None]
            materials.append({
                "name": material.name if material else None,
                "base_color_image": [list(i.size) for i in images],
                "base_color_attribute": any(n.type in ("VERTEX_COLOR", "ATTRIBUTE") for n in base),
            })
    report[path] = {
        "objects": len(meshes),
        "dimensions": [list(o.dimensions) for o in meshes],
        "vertices": sum(len(o.data.vertices) for o in meshes),
        "polygons": sum(len(o.data.polygons) for o in meshes),
        "smooth": all(p.use_smooth for o in meshes for p in o.data.polygons),
        "custom_normals": all(o.data.has_custom_normals for o in meshes),
        "normal_spread": max(normal_spread(o.data) for o in meshes),
        "color_attributes": [a.name for o in meshes for a in o.data.color_attributes],
        "materials": materials,
    }
print("REPORT " + json.dumps(report))
'''


def _cache_folder() -> Path:
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "embody-test"


def _venv_python(venv: Path) -> Path:
    return venv / "bin" / "python"


def _imports_bpy(python: Path) -> bool:
    probe = subprocess.run(
        [python, "-c", "import bpy; print(bpy.app.version_string)"],
        check=False,
        capture_output=True,
        timeout=300,
    )
    return probe.returncode == 0


@pytest.fixture(scope="module")
def blender_python() -> Path:
    """The python of a venv with bpy, made on first use."""
    venv = _cache_folder() / "bpy-venv"
    if (venv / "READY").exists() and _imports_bpy(_venv_python(venv)):
        return _venv_python(venv)
    if sys.version_info[:2] != (3, 11):
        pytest.skip(f"bpy {BPY_VERSION} has wheels for CPython 3.11 only, this is {sys.version.split()[0]}")
    venv.parent.mkdir(parents=True, exist_ok=True)
    building = venv.with_name(f"bpy-venv.building-{os.getpid()}")
    shutil.rmtree(building, ignore_errors=True)
    try:
        subprocess.run([sys.executable, "-m", "venv", building], check=True, capture_output=True)
        install = subprocess.run(
            [
                _venv_python(building),
                "-m",
                "pip",
                "install",
                "--disable-pip-version-check",
                "-q",
                f"bpy=={BPY_VERSION}",
            ],
            check=False,
            capture_output=True,
            text=True,
            timeout=3600,
        )
        if install.returncode != 0:
            pytest.skip(f"cannot install bpy=={BPY_VERSION} from PyPI here: {install.stderr.strip()[-400:]}")
        if not _imports_bpy(_venv_python(building)):
            pytest.skip(f"bpy=={BPY_VERSION} installed but does not import here (missing system libraries?)")
        (building / "READY").write_text(BPY_VERSION + "\n")
        shutil.rmtree(venv, ignore_errors=True)
        building.rename(venv)  # `python -m …` in a venv works after a move: sys.prefix follows the executable
    finally:
        shutil.rmtree(building, ignore_errors=True)
    return _venv_python(venv)


def _seamed_head(tmp_path):
    """A sphere of two materials (skin texture, flat-coloured cap) whose halves meet along a ring of
    coincident vertices, as an artist's multi-material OBJ does; loaded through load_face."""
    import trimesh

    sphere = trimesh.creation.uv_sphere(radius=12.0, count=[16, 24])
    vertices, faces = sphere.vertices, sphere.faces
    cap = vertices[faces].mean(axis=1)[:, 2] > 4.0
    lines = ["mtllib head.mtl"]
    lines += [f"v {x:.8f} {y:.8f} {z:.8f}" for x, y, z in vertices]
    uv = 0.5 + 0.5 * vertices[:, :2] / 12.0
    lines += [f"vt {u:.8f} {v:.8f}" for u, v in uv]
    for name, chosen in (("skin", ~cap), ("cap", cap)):
        lines.append(f"usemtl {name}")
        lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in faces[chosen] + 1]
    (tmp_path / "head.obj").write_text("\n".join(lines) + "\n")
    (tmp_path / "head.mtl").write_text(
        "newmtl skin\nKd 0.8 0.8 0.8\nmap_Kd skin.png\nnewmtl cap\nKd 0.2 0.3 0.9\n"
    )
    from PIL import Image

    Image.fromarray(np.random.default_rng(3).integers(0, 255, (32, 32, 3), dtype=np.uint8)).save(
        tmp_path / "skin.png"
    )
    return load_face(tmp_path / "head.obj")


def _hard_cube():
    """A cube as a file with hard edges has it: a vertex per triangle corner, each with its face's normal."""
    import trimesh

    box = trimesh.creation.box(extents=(10.0, 10.0, 10.0))
    vertices = box.vertices[box.faces].reshape(-1, 3)
    normals = np.repeat(box.face_normals, 3, axis=0)
    return facecore.Face(vertices, np.arange(len(vertices)).reshape(-1, 3), name="cube", normals=normals)


def test_exports_open_in_blender_as_one_smooth_coloured_mesh(blender_python, reference, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    rng = np.random.default_rng(0)
    texture = rng.integers(0, 255, (256, 256, 3), dtype=np.uint8)
    textured = facecore.Face(reference.vertices, reference.faces, reference.uv, texture, name="reference")
    colours = np.clip(128 + 8 * reference.vertices, 0, 255).astype(np.uint8)
    coloured = facecore.Face(reference.vertices, reference.faces, vertex_colors=colours, name="coloured")
    seamed = _seamed_head(tmp_path)
    distinct = len(np.unique(seamed.vertices, axis=0))
    assert distinct < len(seamed.vertices)  # the file's parts do split the ring
    save_obj(textured, out / "reference.obj", scale=0.01)
    save_obj(coloured, out / "coloured.obj")
    save_obj(seamed, out / "seamed.obj")
    save_obj(_hard_cube(), out / "cube.obj")
    names = ("reference", "coloured", "seamed", "cube")
    run = subprocess.run(
        [blender_python, "-c", INSPECT, *(str(out / f"{n}.obj") for n in names)],
        check=False,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stderr[-2000:]
    line = next(line for line in run.stdout.splitlines() if line.startswith("REPORT "))
    report = {Path(path).stem: value for path, value in json.loads(line[len("REPORT ") :]).items()}

    for name, vertices in zip(names, (9409, 9409, distinct)):
        seen = report[name]
        assert seen["objects"] == 1, (name, seen)
        assert seen["vertices"] == vertices, (name, seen["vertices"])
        assert seen["smooth"] and seen["custom_normals"], (name, seen)
        assert len(seen["materials"]) == 1 and seen["materials"][0]["base_color_image"], (
            name,
            seen["materials"],
        )
    size = np.array(report["reference"]["dimensions"][0])
    assert (0.1 <= size.max() <= 0.5) and size.min() > 0.05, size  # a head in metres
    assert report["reference"]["materials"][0]["base_color_image"] == [[256, 256]]
    assert report["coloured"]["color_attributes"], report["coloured"]  # the v-line colours come in too
    assert report["seamed"]["polygons"] == len(seamed.faces)
    for name in ("reference", "coloured", "seamed"):
        assert report[name]["normal_spread"] < 0.5, (name, report[name]["normal_spread"])  # seams do not show
    cube = report["cube"]
    assert (
        cube["vertices"] == 8 and cube["custom_normals"] and cube["normal_spread"] > 50
    )  # the hard edges stay
    assert cube["materials"] == []
