import json
import shutil
import subprocess
import sys

import numpy as np
import pytest
import trimesh

import facecore
from facecore.blend import IdentityBlend


def run(*args, env=None):
    return subprocess.run(
        [sys.executable, "-m", "embody", *map(str, args)], capture_output=True, text=True, env=env
    )


def assert_one_line_error(result, *fragments):
    assert result.returncode == 1, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("embody: error: ")
    assert "Traceback" not in result.stderr
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


def test_console_script_is_installed():
    assert shutil.which("embody") is not None


@pytest.mark.slow
def test_blend_demo_writes_the_same_face_as_the_api(model, model_file, demo, tmp_path):
    result = run("blend", "--demo", "-t", 0.5, "--model", model_file, "-o", tmp_path / "out.obj")
    assert result.returncode == 0, result.stderr
    assert "wrote" in result.stdout
    assert "in m " in result.stdout
    mesh = trimesh.load(tmp_path / "out.obj", process=False)
    expected = IdentityBlend(model, *demo).at(0.5)
    assert np.abs(mesh.vertices - 0.01 * expected.vertices).max() < 1e-8, "written in metres"
    assert (tmp_path / "out.mtl").exists() and (tmp_path / "out.png").exists()
    again = facecore.load_face(tmp_path / "out.obj")
    assert np.array_equal(again.texture, expected.texture)
    centimetres = run(
        "blend", "--demo", "-t", 0.5, "--model", model_file, "--units", "cm", "-o", tmp_path / "cm.obj"
    )
    assert centimetres.returncode == 0, centimetres.stderr
    assert np.abs(trimesh.load(tmp_path / "cm.obj", process=False).vertices - expected.vertices).max() < 1e-6


@pytest.mark.slow
def test_blend_files_in_the_reference_topology(model_file, demo, tmp_path):
    human, artistic = demo
    facecore.save_obj(human, tmp_path / "human.obj")
    facecore.save_obj(artistic, tmp_path / "artistic.obj")
    for mode in ("ie", "linear", "transfer"):
        result = run(
            "blend",
            "--human",
            tmp_path / "human.obj",
            "--artistic",
            tmp_path / "artistic.obj",
            "-t",
            0.3,
            "--mode",
            mode,
            "--model",
            model_file,
            "-o",
            tmp_path / f"{mode}.obj",
        )
        assert result.returncode == 0, result.stderr
        assert facecore.load_face(tmp_path / f"{mode}.obj").vertices.shape == (9409, 3)


@pytest.fixture
def bad_files(tmp_path):
    (tmp_path / "empty.obj").write_text("")
    (tmp_path / "corrupt.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2\n")
    (tmp_path / "nan.obj").write_text("v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n")
    (tmp_path / "points.obj").write_text("v 0 0 0\nv 1 0 0\n")
    trimesh.creation.icosphere(2).export(tmp_path / "sphere.obj")
    return tmp_path


@pytest.mark.parametrize(
    "name, fragment",
    [
        ("absent.obj", "file not found"),
        ("empty.obj", "file is empty"),
        ("corrupt.ply", "corrupt.ply"),
        ("nan.obj", "NaN or infinite"),
        ("points.obj", "not a triangle mesh"),
        ("sphere.obj", "no landmark file sphere.landmarks.json"),
    ],
)
def test_bad_input_files_give_one_line(bad_files, model_file, name, fragment):
    result = run(
        "blend",
        "--human",
        bad_files / name,
        "--demo",
        "-t",
        0.5,
        "--model",
        model_file,
        "-o",
        bad_files / "out.obj",
    )
    assert_one_line_error(result, name, fragment)
    assert not (bad_files / "out.obj").exists()


@pytest.mark.parametrize("value", ["1.5", "-0.1", "nan"])
def test_threshold_out_of_range(tmp_path, value):
    assert_one_line_error(run("blend", "--demo", "-t", value, "-o", tmp_path / "o.obj"), "threshold")


def test_blend_makes_a_missing_output_folder(model_file, tmp_path):
    target = tmp_path / "new" / "deeper" / "o.obj"
    result = run("blend", "--demo", "-t", 0.5, "--model", model_file, "-o", target)
    assert result.returncode == 0, result.stderr
    assert len(facecore.load_face(target).vertices) == 9409


def test_unwritable_output(tmp_path):
    (tmp_path / "file").write_text("not a folder")
    assert_one_line_error(
        run("blend", "--demo", "-t", 0.5, "-o", tmp_path / "file" / "o.obj"), "cannot make the folder"
    )
    assert_one_line_error(run("blend", "--demo", "-t", 0.5, "-o", tmp_path / "o.stl"), "must end in .obj")


def test_blend_without_inputs_says_what_to_give(tmp_path):
    assert_one_line_error(run("blend", "-t", 0.5, "-o", tmp_path / "o.obj"), "--human", "--demo")


def test_corrupt_model_file_is_an_error_not_a_crash(tmp_path):
    (tmp_path / "model.npz").write_bytes(b"PK\x03\x04 broken")
    assert_one_line_error(
        run("blend", "--demo", "-t", 0.5, "--model", tmp_path / "model.npz", "-o", tmp_path / "o.obj"),
        "model.npz",
        "corrupt",
    )


@pytest.mark.slow
def test_build_model_from_a_folder(reference, tmp_path):
    folder = tmp_path / "people"
    folder.mkdir()
    for index, vertices in enumerate(
        reference.identity_shapes(np.random.default_rng(5).standard_normal((6, 100)))
    ):
        facecore.save_obj(facecore.Face(vertices, reference.faces), folder / f"p{index}.obj")
    result = run("build-model", "--from", folder, "-o", tmp_path / "mine.npz")
    assert result.returncode == 0, result.stderr
    assert facecore.load_model(tmp_path / "mine.npz").n_faces == 6
    assert_one_line_error(run("build-model", "--from", tmp_path / "nowhere"), "folder not found")


@pytest.mark.slow
def test_bench_json_reports_every_stage(model_file):
    result = run("bench", "--json", "--rounds", 1, "--build-faces", "--model", model_file)
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert set(report["sweep_stages"]) == {"selection", "pca", "rotations", "rhs", "solve"}
    assert set(report["full_update"]["sweep_stages"]) == {
        "selection",
        "pca",
        "rotations",
        "rhs",
        "solve",
        "texture",
    }
    assert report["full_update"]["texture_size"] == [1024, 1024]
    for key in ("sweep", "jumps", "bare_back_substitution", "plain_reference_sweep"):
        assert report[key]["n"] == 200 and report[key]["median_ms"] > 0
    assert report["plain_agreement_cm"] < 1e-6
    assert report["model"]["memory_mb"] > 0 and report["model"]["cache_load"]["median_ms"] > 0


def test_window_without_a_display_is_one_line(tmp_path):
    import os

    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "QT_QPA_PLATFORM")}
    assert_one_line_error(run(env=env), "needs a display")
    assert_one_line_error(run("screenshot", "-o", tmp_path / "w.png", env=env), "needs a display")


def test_version_prints_the_installed_version():
    from importlib.metadata import version

    result = run("--version")
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == f"embody {version('embody')}"


@pytest.mark.parametrize(
    "kind, scale, fragment",
    [("flat", [1.0, 1.0, 0.0], "it is flat"), ("huge", [1e30, 1e30, 1e30], "its size fits no unit")],
)
def test_a_degenerate_or_absurd_face_in_the_reference_topology_is_one_line(
    reference, model_file, tmp_path, kind, scale, fragment
):
    facecore.save_obj(facecore.Face(reference.vertices * scale, reference.faces), tmp_path / f"{kind}.obj")
    result = run(
        "blend",
        "--human",
        tmp_path / f"{kind}.obj",
        "--demo",
        "-t",
        0.5,
        "--model",
        model_file,
        "-o",
        tmp_path / "out.obj",
    )
    assert_one_line_error(result, f"{kind}.obj", fragment)
    assert not (tmp_path / "out.obj").exists()


def test_a_mesh_over_the_size_limit_is_one_line(tmp_path):
    from facecore.meshio import MAX_VERTICES

    (tmp_path / "scan.obj").write_bytes(b"v 0 0 0\n" * (MAX_VERTICES + 1) + b"f 1 2 3\n")
    result = run("blend", "--human", tmp_path / "scan.obj", "--demo", "-t", 0.5, "-o", tmp_path / "out.obj")
    assert_one_line_error(result, "scan.obj", "500,001 vertices", "decimate")


PAUSED_EXPORT = """
import os, sys, time
real_replace = os.replace

pauses = [True]

def paused(source, target):
    real_replace(source, target)
    if str(target).endswith(".mtl") and pauses:  # the MTL is replaced, the PNG and the OBJ are not yet
        pauses.pop()
        print("paused", flush=True)
        time.sleep(60)

os.replace = paused
from embody.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.slow
def test_sigterm_during_an_export_keeps_the_previous_one_and_leaves_no_parts(model_file, demo, tmp_path):
    """SIGTERM in the middle of the renames: the CLI stops as on Ctrl-C, through the export's
    cleanup, so the previous export is whole again and no temporary file is left."""
    import signal

    previous = facecore.save_obj(demo[0], tmp_path / "out.obj")
    before = {path.name: path.read_bytes() for path in previous}
    command = ["blend", "--demo", "-t", "0.5", "--model", str(model_file), "-o", str(tmp_path / "out.obj")]
    child = subprocess.Popen(
        [sys.executable, "-c", PAUSED_EXPORT, *command],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert child.stdout.readline().strip() == "paused", child.stderr.read()
        child.send_signal(signal.SIGTERM)
        _, stderr = child.communicate(timeout=60)
    finally:
        child.kill()
    assert child.returncode == 128 + signal.SIGTERM, stderr
    assert stderr.strip().splitlines() == ["embody: terminated"]
    assert {path.name: path.read_bytes() for path in tmp_path.iterdir()} == before


def test_save_png_turns_a_failed_write_into_an_output_error(tmp_path):
    from embody.render import save_png

    (tmp_path / "sheet.png").mkdir()
    with pytest.raises(facecore.OutputError, match="sheet.png: cannot write"):
        save_png(np.zeros((4, 4, 3), np.uint8), tmp_path / "sheet.png")
    assert [p.name for p in tmp_path.iterdir()] == ["sheet.png"]
    assert save_png(np.zeros((4, 4, 3), np.uint8), tmp_path / "other.png").stat().st_size > 0


@pytest.mark.slow
def test_blend_onto_an_own_mesh_writes_what_the_readme_says(model_file, tmp_path):
    """README, "Own-mesh results": the artist's vertices in number and order, their triangles,
    their own units; vertex colours kept as vertex colours and baked into the PNG."""
    from facecore.demo import demo_mesh_path

    goblin = facecore.load_face(demo_mesh_path("goblin"))
    target = tmp_path / "goblin.obj"
    result = run(
        "blend",
        "--demo",
        "--artistic",
        demo_mesh_path("goblin"),
        "-t",
        1,
        "--model",
        model_file,
        "-o",
        target,
    )
    assert result.returncode == 0, result.stderr
    assert {p.name for p in tmp_path.iterdir()} == {"goblin.obj", "goblin.mtl", "goblin.png"}
    back = facecore.load_face(target)
    assert back.vertices.shape == goblin.vertices.shape and np.array_equal(back.faces, goblin.faces)
    assert np.allclose(back.vertices, goblin.vertices, atol=1e-6)  # t = 1: the artist's mesh, own units
    assert np.abs(back.vertex_colors[:, :3].astype(int) - goblin.vertex_colors[:, :3].astype(int)).max() <= 1
    assert "map_Kd goblin.png" in (tmp_path / "goblin.mtl").read_text()
