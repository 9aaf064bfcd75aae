"""`embody crowd` and facecore.crowd: characters equal to the library's blend, files that read
back, a contact sheet, one-line errors and nothing half-written."""

import dataclasses
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

import facecore
from embody.cli import main
from facecore.blend import IdentityBlend
from facecore.crowd import CrowdStyle, make_crowd, sampled_human, texture_tone
from facecore.demo import demo_mesh_path
from facecore.meshio import load_face

T = 0.3


def sheet_size(count, tile=(200, 240)):
    columns = math.ceil(math.sqrt(count))
    return (-(-count // columns) * tile[1], columns * tile[0])


def one_error_line(stderr):
    """The error line, after checking there is exactly one and no traceback (progress bars
    redraw with carriage returns on the same stream)."""
    lines = [
        line
        for chunk in stderr.splitlines()
        for line in chunk.split("\r")
        if line.startswith("embody: error:")
    ]
    assert len(lines) == 1, stderr
    assert "Traceback" not in stderr
    return lines[0]


@pytest.mark.parametrize("mode", ["imprint", "ie"])
def test_character_is_the_identity_blend(model, demo, mode):
    human, cartoon = demo
    assert np.array_equal(texture_tone(human.texture, model), model.texture.split(human.texture).tone)
    style = CrowdStyle(model, cartoon, mode)
    assert style.mode == mode
    for person in (human, sampled_human(model, 2)):
        blend = IdentityBlend(model, person, cartoon, mode=mode)
        for t in (0.0, T, 1.0):
            expected = blend.at(t)
            character = style.character(person, t)
            assert np.abs(character.vertices - expected.vertices).max() < 1e-9
            assert np.abs(character.texture.astype(int) - expected.texture).max() <= 1
    fast, slow = style.sampled_character(2, T), style.character(sampled_human(model, 2), T)
    assert np.array_equal(fast.vertices, slow.vertices) and np.array_equal(fast.texture, slow.texture)


def test_a_crowd_refuses_the_baselines(model, demo):
    from facecore.errors import ParameterError

    with pytest.raises(ParameterError, match="imprint, ie"):
        CrowdStyle(model, demo[1], "linear")


@pytest.fixture(scope="module")
def cartoon_style(model, demo):
    return CrowdStyle(model, demo[1])


@pytest.mark.slow
def test_crowd_command_writes_the_librarys_characters(model, model_file, cartoon_style, tmp_path, capsys):
    out = tmp_path / "crowd"
    assert (
        main(
            [
                "crowd",
                "--humans",
                "3",
                "-t",
                str(T),
                "--workers",
                "2",
                "--model",
                str(model_file),
                "-o",
                str(out),
            ]
        )
        == 0
    )
    report = capsys.readouterr().out
    assert "3 characters" in report and "on 2 processes" in report and "characters per second" in report
    names = sorted(path.name for path in out.iterdir())
    expected_names = [f"human-00{i}.{ext}" for i in range(3) for ext in ("mtl", "obj", "png")]
    assert names == sorted(expected_names + ["contact-sheet.png"])
    for index in range(3):
        stem = f"human-00{index}"
        expected = cartoon_style.character(sampled_human(model, index), T)
        mesh = trimesh.load(out / f"{stem}.obj", process=False)
        assert np.abs(np.asarray(mesh.vertices) - 0.01 * expected.vertices).max() < 1e-8, "written in metres"
        assert f"mtllib {stem}.mtl" in (out / f"{stem}.obj").read_text()
        assert f"map_Kd {stem}.png" in (out / f"{stem}.mtl").read_text()
        again = load_face(out / f"{stem}.obj")
        assert np.array_equal(again.texture, expected.texture)
        assert np.array_equal(again.faces, expected.faces)
    with Image.open(out / "contact-sheet.png") as sheet:
        assert sheet.size[::-1] == sheet_size(3)
        assert np.asarray(sheet.convert("RGB")).std() > 10


@pytest.mark.slow
def test_crowd_of_a_folder_of_meshes(model, model_file, cartoon_style, tmp_path, capsys):
    people = tmp_path / "people"
    people.mkdir()
    facecore.save_obj(sampled_human(model, 5), people / "ada.obj")
    plain = facecore.Face(sampled_human(model, 6).vertices, model.reference.faces, name="bo")
    facecore.save_obj(plain, people / "bo.obj")
    for suffix in (".ply", ".landmarks.json"):
        with demo_mesh_path("human").parent.joinpath(f"human{suffix}").open("rb") as source:
            (people / f"cy{suffix}").write_bytes(source.read())
    out = tmp_path / "crowd"
    assert (
        main(
            [
                "crowd",
                "--humans",
                str(people),
                "-t",
                str(T),
                "--workers",
                "2",
                "--model",
                str(model_file),
                "-o",
                str(out),
            ]
        )
        == 0
    )
    assert "3 characters" in capsys.readouterr().out
    assert {p.stem for p in out.glob("*.obj")} == {"ada", "bo", "cy"}
    registered = facecore.register(load_face(people / "cy.ply"), model, path=people / "cy.ply")
    for name, human in (("ada", load_face(people / "ada.obj")), ("bo", plain), ("cy", registered)):
        mesh = trimesh.load(out / f"{name}.obj", process=False)
        assert (
            np.abs(np.asarray(mesh.vertices) - 0.01 * cartoon_style.character(human, T).vertices).max() < 1e-8
        ), name


@pytest.mark.slow
def test_crowd_on_the_artists_own_mesh(model, own_cartoon, tmp_path):
    face, registration, _ = own_cartoon
    style = CrowdStyle(model, registration)
    seen = []

    def sheet(faces, titles):
        seen.append((faces, titles))
        return np.full((40, 60, 3), 128, np.uint8)

    result = make_crowd(model, style, 3, T, tmp_path / "own", workers=2, sheet=sheet)
    assert result.count == 3 and result.workers == 2 and result.characters_per_second > 0
    expected = IdentityBlend(model, sampled_human(model, 0), registration).at(T)
    assert np.abs(style.sampled_character(0, T).vertices - expected.vertices).max() < 1e-9
    for index, path in enumerate(result.characters):
        mesh = trimesh.load(path, process=False)
        assert len(mesh.vertices) == len(face.vertices)
        assert np.abs(np.asarray(mesh.vertices) - style.sampled_character(index, T).vertices).max() < 1e-6
    faces, titles = seen[0]
    assert [len(f.vertices) for f in faces] == [len(face.vertices)] * 3
    assert titles == [f"held-out human {i}" for i in range(3)]
    assert np.asarray(Image.open(result.sheet)).shape == (40, 60, 3)
    assert set(result.files) == set((tmp_path / "own").iterdir())


@pytest.fixture
def bad_inputs(tmp_path):
    (tmp_path / "empty").mkdir()
    (tmp_path / "a-file").write_text("not a folder")
    twins = tmp_path / "twins"
    twins.mkdir()
    for suffix in (".obj", ".ply"):
        trimesh.creation.icosphere(1).export(twins / f"same{suffix}")
    return tmp_path


@pytest.mark.parametrize(
    "humans, threshold, output, fragments",
    [
        ("0", T, "out", ["at least 1 human", "got 0"]),
        ("-4", T, "out", ["at least 1 human"]),
        ("{tmp}/nowhere", T, "out", ["nowhere", "folder not found"]),
        ("{tmp}/empty", T, "out", ["empty", "holds no mesh files"]),
        ("{tmp}/twins", T, "out", ["same", "would be written as same.obj"]),
        ("2", 1.5, "out", ["threshold", "1.5"]),
        ("2", -0.2, "out", ["threshold"]),
        ("2", T, "a-file", ["a-file", "is a file, not a folder"]),
        ("2", T, "missing/out", ["missing", "folder does not exist"]),
    ],
)
def test_bad_input_is_one_line_and_writes_nothing(
    bad_inputs, model_file, capsys, humans, threshold, output, fragments
):
    before = sorted(bad_inputs.rglob("*"))
    code = main(
        [
            "crowd",
            "--humans",
            humans.format(tmp=bad_inputs),
            "-t",
            str(threshold),
            "--model",
            str(model_file),
            "-o",
            str(bad_inputs / output),
        ]
    )
    assert code == 1
    line = one_error_line(capsys.readouterr().err)
    for fragment in fragments:
        assert fragment in line, line
    assert sorted(bad_inputs.rglob("*")) == before


def test_unwritable_output_folder(model_file, tmp_path, capsys):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        target, expected = locked / "out", "folder is not writable"
        if os.access(locked, os.W_OK):  # root writes anywhere; /proc refuses even root
            target, expected = Path("/proc/embody-crowd"), "cannot write"
        assert (
            main(["crowd", "--humans", "2", "-t", str(T), "--model", str(model_file), "-o", str(target)]) == 1
        )
        assert expected in one_error_line(capsys.readouterr().err)
        assert not target.exists()
    finally:
        locked.chmod(0o700)


@pytest.mark.slow
def test_a_failing_character_leaves_nothing_behind(model_file, model, tmp_path, capsys):
    people = tmp_path / "people"
    people.mkdir()
    for index in range(3):
        facecore.save_obj(sampled_human(model, index), people / f"p{index}.obj")
    trimesh.creation.icosphere(3).export(people / "z-sphere.obj")
    out = tmp_path / "crowd"
    code = main(
        [
            "crowd",
            "--humans",
            str(people),
            "-t",
            str(T),
            "--workers",
            "2",
            "--model",
            str(model_file),
            "-o",
            str(out),
        ]
    )
    assert code == 1
    assert "z-sphere.obj" in one_error_line(capsys.readouterr().err)
    assert not out.exists()
    existing = tmp_path / "kept"
    existing.mkdir()
    (existing / "notes.txt").write_text("mine")
    assert (
        main(
            [
                "crowd",
                "--humans",
                str(people),
                "-t",
                str(T),
                "--workers",
                "2",
                "--model",
                str(model_file),
                "-o",
                str(existing),
            ]
        )
        == 1
    )
    capsys.readouterr()
    assert [p.name for p in existing.iterdir()] == ["notes.txt"]
    assert sorted(p.name for p in people.iterdir()) == sorted(
        [f"p{i}.{ext}" for i in range(3) for ext in ("obj", "mtl", "png")] + ["z-sphere.obj"]
    )
    shutil.rmtree(people)


@pytest.mark.slow
def test_crowd_stays_in_process_where_forking_would_kill_the_workers(model_file, tmp_path):
    """Under GNU OpenMP numba terminates a child forked after a parallel kernel ran: the crowd
    must see that and make the characters itself instead of losing its workers."""
    script = f"""
import numba, facecore
from facecore.crowd import make_crowd
model = facecore.load_model({str(model_file)!r})
human, cartoon = facecore.demo_faces()
facecore.IdentityBlend(model, human, cartoon).at(0.5)
assert numba.threading_layer() == "omp"
result = make_crowd(model, cartoon, 2, 0.5, {str(tmp_path / "out")!r}, workers=2)
print(result.workers, result.count)
"""
    env = {**os.environ, "NUMBA_THREADING_LAYER": "omp"}
    done = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
        cwd=Path(__file__).resolve().parents[1],
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["1", "2"]


@pytest.mark.parametrize("isal", [True, False])
def test_character_textures_read_back_with_either_deflate(cartoon_style, model, monkeypatch, tmp_path, isal):
    from facecore import meshio

    if not isal:
        monkeypatch.setattr(meshio, "_fast_zlib", None)
    elif meshio._fast_zlib is None:
        pytest.skip("isal is not installed")
    character = cartoon_style.sampled_character(7, T)
    for level in (0, 1, 6):
        facecore.save_obj(character, tmp_path / f"c{level}.obj", png_level=level)
        with Image.open(tmp_path / f"c{level}.png") as image:
            assert np.array_equal(np.asarray(image.convert("RGB")), character.texture)


@pytest.mark.slow
def test_a_worker_that_dies_ends_the_crowd_with_an_error_and_nothing_left(
    model, cartoon_style, tmp_path, monkeypatch
):
    """A worker killed as the kernel's out-of-memory killer does (SIGKILL) is a WorkerError at
    once, not a crowd that waits for its character for ever; its staging folder goes."""
    import signal
    import time

    from facecore import crowd
    from facecore.errors import WorkerError

    parent = os.getpid()
    real_save = crowd.save_obj

    def dies_on_human_2(face, path, **kwargs):
        if os.getpid() != parent and path.stem == "human-002":
            os.kill(os.getpid(), signal.SIGKILL)
        return real_save(face, path, **kwargs)

    def hung(signum, frame):
        raise AssertionError("the crowd still waits for the dead worker")

    monkeypatch.setattr(crowd, "save_obj", dies_on_human_2)
    previous = signal.signal(signal.SIGALRM, hung)
    signal.alarm(120)
    try:
        started = time.perf_counter()
        with pytest.raises(
            WorkerError, match="killed by SIGKILL while making the character of held-out human 2"
        ):
            make_crowd(model, cartoon_style, 5, T, tmp_path / "new", workers=2)
        assert time.perf_counter() - started < 60
        assert not (tmp_path / "new").exists()
        kept = tmp_path / "kept"
        kept.mkdir()
        (kept / "notes.txt").write_text("mine")
        with pytest.raises(WorkerError):
            make_crowd(model, cartoon_style, 5, T, kept, workers=2)
        assert [p.name for p in kept.iterdir()] == ["notes.txt"]
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def test_a_killed_crowds_staging_folder_is_swept_by_the_next_crowd(model, cartoon_style, tmp_path):
    """A crowd killed with SIGKILL cannot remove its staging folder; the next crowd into the same
    folder does, once its process is gone and the folder untouched for STALE_SECONDS."""
    from facecore import meshio

    finished = subprocess.Popen(["true"])
    finished.wait()
    out = tmp_path / "crowd"
    staging = out / f".embody-{finished.pid}-x1y2z3.part"
    staging.mkdir(parents=True)
    (staging / "human-000.obj").write_bytes(b"a character of the killed crowd")
    old = staging.stat().st_mtime - 2 * meshio.STALE_SECONDS
    os.utime(staging, (old, old))
    result = make_crowd(model, cartoon_style, 2, T, out, workers=1)
    assert sorted(p.name for p in out.iterdir()) == sorted(p.name for p in result.files)


def test_a_write_error_names_the_output_not_the_staging_folder(model, cartoon_style, tmp_path, monkeypatch):
    """A character that cannot be written (here: the disk full) is reported where it was to go."""
    import facecore.crowd as crowd
    from facecore.errors import OutputError

    def full_disk(face, path, **options):
        raise OutputError("cannot write (No space left on device)", path)

    monkeypatch.setattr(crowd, "save_obj", full_disk)
    out = tmp_path / "crowd"
    with pytest.raises(OutputError) as caught:
        make_crowd(model, cartoon_style, 2, T, out, workers=1)
    assert caught.value.path.parent == out and ".part" not in str(caught.value)
    assert not out.exists()


def test_skins_filter_and_search_as_scipy_does():
    """A skin's smooth noise and its freckles' nearest spots are scipy.ndimage.gaussian_filter's
    and cKDTree.query's to the bit: the crowd makes its skins without importing either."""
    import scipy.ndimage as ndi
    from scipy.spatial import cKDTree

    from facecore.skin import _gaussian_filter, _nearest_spots

    rng = np.random.default_rng(5)
    for size, scale in [(256, 0.1), (256, 0.003), (256, 0.002), (1024, 0.002), (30, 2.0)]:
        field = rng.standard_normal((size, size))
        assert np.array_equal(_gaussian_filter(field, scale * size), ndi.gaussian_filter(field, scale * size))
    for _ in range(20):
        points = rng.normal(size=(int(rng.integers(50, 3000)), 3))
        spots = points[rng.choice(len(points), 40, replace=False)]
        bound = float(rng.uniform(0.05, 1.0))
        expected = cKDTree(spots).query(points, distance_upper_bound=bound)
        for ours, theirs in zip(_nearest_spots(points, spots, bound), expected):
            assert np.array_equal(ours, theirs)


def test_imprint_gains_from_the_nearest_landmark_as_before():
    """The imprint's nearest inner-face landmark distance is the loop of norms it replaced, to the bit."""
    from facecore.imprint import _nearest_distances

    rng = np.random.default_rng(6)
    points, marks = rng.normal(size=(5000, 3)), rng.normal(size=(51, 3))
    nearest = np.full(len(points), np.inf)
    for mark in marks:
        np.minimum(nearest, np.linalg.norm(points - mark, axis=1), out=nearest)
    assert np.array_equal(_nearest_distances(points, marks), nearest)


def _pyvista_crowd_sheet(faces, titles):
    """The contact sheet as render_crowd drew it with pyvista's plotter (its reference)."""
    import pyvista as pv

    from embody.render import BACKGROUND, _draw_titles, add_face

    columns = math.ceil(math.sqrt(len(faces)))
    rows = -(-len(faces) // columns)
    tile = (200, 240)
    lows = np.array([face.vertices.min(axis=0) for face in faces])
    highs = np.array([face.vertices.max(axis=0) for face in faces])
    extent = (highs - lows).max(axis=0)
    cell_w = 1.15 * max(extent[0], extent[1] * tile[0] / tile[1])
    cell_h = cell_w * tile[1] / tile[0]
    plotter = pv.Plotter(off_screen=True, window_size=(tile[0] * columns, tile[1] * rows), border=False)
    plotter.disable_anti_aliasing()
    plotter.set_background(BACKGROUND)
    for index, face in enumerate(faces):
        row, column = divmod(index, columns)
        cell = np.array([column * cell_w, -row * cell_h - 0.03 * cell_h, 0.0])
        centre = (lows[index] + highs[index]) / 2 * np.array([1.0, 1.0, 0.0])
        actor = add_face(plotter, face.with_vertices(face.vertices - centre + cell), name=f"face {index}")
        if actor.texture is not None:
            actor.texture.interpolate = True
            actor.texture.mipmap = True
    middle = np.array([(columns - 1) * cell_w / 2, -(rows - 1) * cell_h / 2, 0.0])
    plotter.enable_parallel_projection()
    plotter.camera.focal_point = middle
    plotter.camera.position = middle + np.array([0.0, 0.0, 10.0 * (extent.max() + 1.0)])
    plotter.camera.up = (0.0, 1.0, 0.0)
    plotter.camera.parallel_scale = rows * cell_h / 2
    plotter.reset_camera_clipping_range()
    image = plotter.screenshot(return_img=True)
    plotter.close()
    return _draw_titles(np.ascontiguousarray(image[..., :3]), titles, columns, tile)


@pytest.mark.slow
def test_the_contact_sheet_has_pyvistas_pixels(model, cartoon_style):
    """render_crowd draws with VTK's own classes in a process of its own, as pyvista's plotter
    drew it: the same pixels for textured characters, vertex colours, the flat skin and a mesh
    whose triangles are not all oriented alike."""
    from embody.render import render_crowd
    from facecore import crowd

    textured = [
        crowd._sheet_face(cartoon_style, crowd._preview(cartoon_style.sampled_character(i, T)))
        for i in range(4)
    ]
    colours = np.random.default_rng(7).integers(0, 256, (len(textured[0].vertices), 3), dtype=np.uint8)
    coloured = [facecore.Face(face.vertices, face.faces, vertex_colors=colours) for face in textured[:2]]
    flat = [facecore.Face(face.vertices, face.faces) for face in textured[:3]]
    flipped = textured[0].faces.copy()
    flipped[::7] = flipped[::7, ::-1]  # pyvista orients them again; the sheet must too
    unoriented = [dataclasses.replace(face, faces=flipped) for face in textured[:2]]
    for faces in (textured, coloured, flat, unoriented):
        titles = [f"character {i}" for i in range(len(faces))]
        assert np.array_equal(render_crowd(faces, titles), _pyvista_crowd_sheet(faces, titles))


@pytest.mark.slow
def test_the_sheet_reads_the_characters_as_they_are_made(model, cartoon_style, tmp_path):
    """The sheet is called before any character is made, with a sequence of all of them that
    fills as they are made: it reads them in any order, each the preview of the one written."""
    from facecore import crowd

    out = tmp_path / "crowd"
    seen = {}

    def sheet(faces, titles):
        seen["written before"] = sorted(path.name for path in out.rglob("*.obj"))
        seen["faces"] = {index: faces[index] for index in (3, 0, 2, 1)}
        return np.zeros((8, 8, 3), np.uint8)

    make_crowd(model, cartoon_style, 4, T, out, workers=2, sheet=sheet)
    assert seen["written before"] == []
    for index, face in seen["faces"].items():
        expected = crowd._sheet_face(cartoon_style, crowd._preview(cartoon_style.sampled_character(index, T)))
        assert np.array_equal(face.vertices, expected.vertices) and np.array_equal(
            face.texture, expected.texture
        )


def test_a_failing_sheet_stops_the_crowd_and_leaves_nothing(model, cartoon_style, tmp_path):
    def sheet(faces, titles):
        faces[1]
        raise RuntimeError("no sheet today")

    with pytest.raises(RuntimeError, match="no sheet today"):
        make_crowd(model, cartoon_style, 6, T, tmp_path / "crowd", workers=2, sheet=sheet)
    assert not (tmp_path / "crowd").exists()


@pytest.mark.slow
def test_the_crowd_command_starts_without_pyvista_or_scipys_image_modules(model_file, tmp_path):
    """``embody crowd`` imports neither pyvista's plotting (with matplotlib) nor scipy.ndimage,
    scipy.special or scipy.spatial: they cost it a second or more of its start (docs/crowd.md)."""
    script = f"""
import sys
from embody.cli import main
assert main(["crowd", "--humans", "3", "-t", "{T}", "--model", {str(model_file)!r}, "-o", {str(tmp_path / "c")!r}]) == 0
heavy = ("pyvista", "matplotlib", "scipy.ndimage", "scipy.special", "scipy.spatial")
print("imported:", *(name for name in heavy if name in sys.modules))
"""
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=300, cwd=tmp_path
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines()[-1] == "imported:", done.stdout
    assert (tmp_path / "c" / "contact-sheet.png").is_file()


def test_a_drawing_process_that_dies_is_a_worker_error(model, cartoon_style, tmp_path, monkeypatch):
    """The contact sheet's drawing process killed (or crashing in the GL driver) ends the crowd
    with a WorkerError, not a hang or a traceback, and leaves nothing behind."""
    from embody import render
    from facecore.errors import WorkerError

    monkeypatch.setattr(render, "_draw_crowd", lambda *args: os._exit(3))
    with pytest.raises(WorkerError, match="drawing process exited"):
        make_crowd(model, cartoon_style, 3, T, tmp_path / "crowd", workers=2, sheet=render.render_crowd)
    assert not (tmp_path / "crowd").exists()
