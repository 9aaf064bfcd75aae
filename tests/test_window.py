"""The window in a real X display (pytest-xvfb starts Xvfb; Mesa renders)."""

import numpy as np
import pytest

pytest.importorskip("PySide6")

from embody.window import SLIDER_STEPS, EmbodyWindow


@pytest.fixture
def settings(tmp_path):
    from PySide6 import QtCore

    return QtCore.QSettings(str(tmp_path / "settings.ini"), QtCore.QSettings.Format.IniFormat)


@pytest.fixture
def window(qtbot, model, demo, settings):
    human, artistic = demo
    win = EmbodyWindow(model, human, artistic, threshold=0.5, settings=settings)
    qtbot.addWidget(win)
    win.show()
    qtbot.waitExposed(win)
    yield win
    win.close()
    assert not win.busy
    assert all(view._closed for view in win.views), "a viewport's render window outlived the window"


@pytest.fixture(autouse=True)
def no_windows_left_behind():
    """Every test closes what it opened: no visible window afterwards."""
    from PySide6 import QtWidgets

    yield
    visible = [
        w for w in QtWidgets.QApplication.topLevelWidgets() if w.isVisible() and isinstance(w, EmbodyWindow)
    ]
    assert not visible


def wait_loaded(window, qtbot, timeout=60_000):
    qtbot.waitUntil(lambda: not window.busy, timeout=timeout)


def test_window_has_three_viewports_and_a_slider(window):
    assert [view.title for view in window.views] == ["human (identity)", "result", "artistic (style)"]
    assert window.slider.maximum() == SLIDER_STEPS
    assert window.threshold == pytest.approx(0.5)


def test_moving_the_slider_changes_only_the_result(window, qtbot, demo):
    _human, artistic = demo
    before = np.array(window.result_view.points)
    texture_before = window.result_view.texture_buffer.copy()
    human_before = np.array(window.human_view.points)
    window.slider.setValue(0)
    qtbot.waitUntil(lambda: window._pending is None)
    after = np.array(window.result_view.points)
    assert np.abs(after - before).max() > 0.05
    assert np.array_equal(window.result_view.texture_buffer[::-1], window.blend.texture_at(0.0))
    assert np.array_equal(window.artistic_view.texture_buffer[::-1], artistic.texture)
    assert np.allclose(after, window.blend.vertices_at(0.0))
    assert np.array_equal(np.array(window.human_view.points), human_before)
    assert np.allclose(window.artistic_view.points, artistic.vertices)
    assert not np.array_equal(window.result_view.texture_buffer, texture_before)
    assert "inner face 100 %, outline 100 %" in window.statusBar().currentMessage()


def test_window_renders_the_faces(window, qtbot):
    from embody.start import window_pixels

    for view in window.views:
        frame = view.image()
        assert frame[..., 0].std() > 10, f"the {view.title} viewport is blank"
    assert window_pixels(window)[::8, ::8, 0].std() > 10


def test_turning_one_view_turns_and_redraws_them_all(window, qtbot):
    """The views share one camera; a drag in one re-renders the other two."""
    from PySide6 import QtCore

    rendered = []
    for view in window.views:
        view.ren_win.AddObserver("EndEvent", lambda *_, view=view: rendered.append(view))
    camera = window.result_view.renderer.GetActiveCamera()
    before = camera.GetPosition()
    view = window.human_view
    middle = QtCore.QPoint(view.width() // 2, view.height() // 2)
    qtbot.mousePress(view, QtCore.Qt.MouseButton.LeftButton, pos=middle)
    qtbot.mouseMove(view, middle + QtCore.QPoint(60, 0))
    qtbot.mouseRelease(view, QtCore.Qt.MouseButton.LeftButton, pos=middle + QtCore.QPoint(60, 0))
    assert camera.GetPosition() != before
    assert all(v.renderer.GetActiveCamera() is camera for v in window.views)
    assert {window.result_view, window.artistic_view} <= set(rendered)


def test_what_the_screen_shows_is_what_the_window_renders(window, qtbot):
    """VTK presents each viewport in its own native window: the X screen shows those frames, and
    ``window_pixels`` (the screenshot) is the same picture."""
    import time

    from PySide6 import QtGui, QtWidgets

    from embody.start import window_pixels

    window.slider.setValue(300)
    for _ in range(10):
        QtWidgets.QApplication.processEvents()
        time.sleep(0.02)
    ours = window_pixels(window)
    image = window.screen().grabWindow(0).toImage().convertToFormat(QtGui.QImage.Format.Format_RGB888)
    screen = np.frombuffer(image.constBits(), np.uint8).reshape(image.height(), image.bytesPerLine())
    screen = screen[:, : image.width() * 3].reshape(image.height(), image.width(), 3)
    box = window.geometry()
    shown = screen[box.y() : box.y() + box.height(), box.x() : box.x() + box.width()]
    assert shown.shape == ours.shape
    assert np.array_equal(shown, ours)


@pytest.mark.slow
def test_screenshot_command_writes_the_window_with_its_3d_content(model_file, tmp_path):
    import subprocess
    import sys

    from PIL import Image

    target = tmp_path / "window.png"
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "embody",
            "screenshot",
            "-o",
            str(target),
            "-t",
            "0.3",
            "--model",
            str(model_file),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    image = np.asarray(Image.open(target).convert("RGB"))
    assert image.shape[0] > 300 and image.shape[1] > 900
    skin_green = (image[..., 1] > image[..., 0] + 20) & (image[..., 1] > 120)
    assert skin_green.mean() > 0.05  # the cartoon's green skin is rendered, not an empty window


def test_embody_with_no_command_opens_the_window_and_times_its_opening(model_file, tmp_path):
    """The default start, through the console entry, in a fresh process: the window opens on the
    demo faces, every viewport draws, the start leaves out what it needs only later, and the exit
    frees everything cholespy's bindings would report as leaked."""
    import os
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from embody.cli import entry\n"
        f"sys.argv = ['embody', '--model', {str(model_file)!r}, '--time-open']\n"
        "code = entry()\n"
        "import gc\n"
        "later = ('trimesh', 'scipy.spatial', 'scipy.ndimage', 'skimage.transform', 'cffi', 'embody.picker', 'pyvista', 'pyvistaqt', 'matplotlib')\n"
        "print('later', sorted(m for m in later if m in sys.modules))\n"
        "print('gc', gc.isenabled(), gc.get_freeze_count() > 100_000)\n"
        "sys.exit(code)\n"
    )
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "cache")}
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env
    )
    assert result.returncode == 0, result.stderr
    assert "leaked" not in result.stderr, result.stderr
    # Qt keeps its caches under the application's name, not the script's ("-c" here); Mesa keeps
    # the shaders it compiled for VTK's windows under its own
    assert {path.name for path in (tmp_path / "cache").iterdir()} <= {"embody", "mesa_shader_cache"}
    lines = dict(line.split(" ", 1) for line in result.stdout.splitlines())
    assert 0 < float(lines["window-open-seconds"]) < 300
    assert lines["later"] == "[]"
    assert lines["gc"] == "True True"


def test_opening_a_corrupt_file_shows_an_error_and_keeps_the_face(window, tmp_path, monkeypatch):
    from PySide6 import QtWidgets

    shown = []
    monkeypatch.setattr(QtWidgets.QMessageBox, "critical", lambda parent, title, text: shown.append(text))
    (tmp_path / "broken.obj").write_text("v 0 0 0\nf 1 2 3 4\n")
    before = np.array(window.human_view.points)
    monkeypatch.setattr(
        QtWidgets.QFileDialog, "getOpenFileName", lambda *a, **k: (str(tmp_path / "broken.obj"), "")
    )
    assert window.open_face("human") is False
    assert shown and "broken.obj" in shown[0]
    assert np.array_equal(np.array(window.human_view.points), before)


def test_open_and_export_through_the_dialog_code_paths(window, qtbot, tmp_path, monkeypatch, demo, reference):
    from PySide6 import QtWidgets

    import facecore
    from facecore.dataset import held_out_human

    other = facecore.Face(
        held_out_human(reference, 9), reference.faces, reference.uv, demo[0].texture, name="other"
    )
    facecore.save_obj(other, tmp_path / "other.obj")
    monkeypatch.setattr(
        QtWidgets.QFileDialog, "getOpenFileName", lambda *a, **k: (str(tmp_path / "other.obj"), "")
    )
    assert window.open_face("human") is True
    wait_loaded(window, qtbot)
    assert np.allclose(window.human_view.points, other.vertices, atol=1e-6)
    monkeypatch.setattr(
        QtWidgets.QFileDialog, "getSaveFileName", lambda *a, **k: (str(tmp_path / "out.obj"), "")
    )
    written = window.export_result()
    assert {p.name for p in written} == {"out.obj", "out.mtl", "out.png"}
    assert "map_Kd out.png" in (tmp_path / "out.mtl").read_text()
    again = facecore.load_face(tmp_path / "out.obj")
    assert np.allclose(again.vertices, 0.01 * window.blend.at(window.threshold).vertices, atol=1e-8), (
        "in metres"
    )


def wait_expressions(window, qtbot, timeout=60_000):
    qtbot.waitUntil(lambda: window.state.expressions_current, timeout=timeout)


def test_the_jaw_slider_poses_the_result_by_the_transferred_delta(window, qtbot):
    import facecore
    from embody.state import TARGET_NAMES

    wait_expressions(window, qtbot)
    assert "ready" in window.posing.status.text()
    neutral = np.array(window.result_view.points)
    window.posing.sliders["jawOpen"].setValue(70)
    jaw = facecore.expressions_at(window.blend, 0.5).delta("jawOpen")
    assert np.abs(0.7 * jaw).max() > 0.2
    assert np.allclose(window.result_view.points, neutral + 0.7 * jaw, atol=1e-6)
    assert window.posing.table.item(TARGET_NAMES.index("jawOpen"), 1).data(0) == pytest.approx(0.7)
    assert window.posing.table.rowCount() == 66
    window.posing.sliders["mouthSmileLeft"].setValue(50)
    weights = window.state.weights
    assert weights["mouthSmileLeft"] == weights["mouthSmileRight"] == 0.5
    window.posing.neutral_button.click()
    assert not any(window.state.weights.values()) and window.posing.sliders["jawOpen"].value() == 0
    assert np.allclose(window.result_view.points, neutral, atol=1e-9)


def test_changing_t_recomputes_the_expressions_and_poses_the_new_result(window, qtbot):
    import facecore

    wait_expressions(window, qtbot)
    window.posing.sliders["jawOpen"].setValue(70)
    window.slider.setValue(200)
    qtbot.waitUntil(lambda: window._pending is None)
    assert not window.state.expressions_current and "updating" in window.posing.status.text()
    assert np.allclose(window.result_view.points, window.blend.vertices_at(0.2)), "neutral while stale"
    wait_expressions(window, qtbot)
    expected = facecore.expressions_at(window.blend, 0.2)
    assert np.allclose(window.state.targets.expressions.deltas, expected.deltas, atol=1e-9)
    posed = window.blend.vertices_at(0.2) + 0.7 * expected.delta("jawOpen")
    assert np.allclose(window.result_view.points, posed, atol=1e-6)


def test_export_offers_glb_and_writes_the_66_targets(window, qtbot, tmp_path, monkeypatch):
    import pygltflib
    from PySide6 import QtWidgets

    import facecore

    offered = []

    def dialog(*args, **kwargs):
        offered.append(args[3])
        return str(tmp_path / "face"), "glTF binary (*.glb)"

    monkeypatch.setattr(QtWidgets.QFileDialog, "getSaveFileName", dialog)
    (written,) = window.export_result()
    assert written == tmp_path / "face.glb" and offered == ["OBJ (*.obj);;glTF binary (*.glb)"]
    names = pygltflib.GLTF2().load(str(written)).meshes[0].extras["targetNames"]
    assert len(names) == 66 and {"eyeBlinkLeft", "viseme_aa"} <= set(names)
    assert window.state.expressions_current, "the export made them for the pose too"

    def not_again(*_):
        raise AssertionError("the expressions were made again")

    monkeypatch.setattr(facecore.expressions, "expressions_at", not_again)
    shown = []
    monkeypatch.setattr(QtWidgets.QMessageBox, "critical", lambda parent, title, text: shown.append(text))
    before = np.array(window.result_view.points)
    assert window.export_result(str(tmp_path / "missing" / "face.glb")) is None
    assert shown and "missing" in shown[0]
    assert np.array_equal(window.result_view.points, before) and window.state.expressions_current


def choose_mode(window, mode: str, qtbot=None) -> None:
    """Pick a mode in the box; its blend is made off the GUI thread, so wait for it."""
    window.mode_box.setCurrentIndex(window.mode_box.findData(mode))
    if qtbot is not None:
        wait_loaded(window, qtbot)


def test_the_imprint_is_the_first_mode_and_the_default(window):
    assert window.mode_box.itemData(0) == "imprint" == window.mode == window.blend.mode
    assert [window.mode_box.itemData(i) for i in range(window.mode_box.count())] == [
        "imprint",
        "ie",
        "linear",
        "transfer",
    ]


def test_mode_switch_changes_the_result(window, qtbot):
    window.slider.setValue(300)
    qtbot.waitUntil(lambda: window._pending is None)
    engineered = np.array(window.result_view.points)
    choose_mode(window, "linear", qtbot)
    qtbot.waitUntil(lambda: window._pending is None)
    assert window.blend.mode == "linear"
    assert np.abs(np.array(window.result_view.points) - engineered).max() > 0.01


def test_save_session_then_reopen_gives_the_same_result(
    window, qtbot, tmp_path, model, demo, settings, reference
):
    import facecore
    from facecore.dataset import held_out_human

    other = facecore.Face(
        held_out_human(reference, 5), reference.faces, reference.uv, demo[0].texture, name="five"
    )
    facecore.save_obj(other, tmp_path / "five.obj")
    assert window.open_face("human", str(tmp_path / "five.obj"))
    wait_loaded(window, qtbot)
    choose_mode(window, "transfer", qtbot)
    window.slider.setValue(321)
    qtbot.waitUntil(lambda: window._pending is None)
    expected = np.array(window.result_view.points)
    saved = window.save_session(str(tmp_path / "work.embody.json"))
    assert saved.exists()

    human, artistic = demo
    fresh = EmbodyWindow(model, human, artistic, threshold=0.9, settings=settings)
    qtbot.addWidget(fresh)
    fresh.show()
    try:
        assert fresh.open_session(str(saved))
        wait_loaded(fresh, qtbot)
        assert fresh.threshold == pytest.approx(0.321)
        assert fresh.mode == "transfer" and fresh.mode_box.currentData() == "transfer"
        assert np.allclose(np.array(fresh.human_view.points), other.vertices, atol=1e-5)
        assert np.allclose(np.array(fresh.result_view.points), expected, atol=1e-6)
    finally:
        fresh.close()


def test_a_corrupt_session_shows_an_error_and_changes_nothing(window, tmp_path, monkeypatch):
    from PySide6 import QtWidgets

    shown = []
    monkeypatch.setattr(QtWidgets.QMessageBox, "critical", lambda parent, title, text: shown.append(text))
    (tmp_path / "bad.embody.json").write_text('{"embody_session": 1, "threshold": 7}')
    before = np.array(window.result_view.points)
    assert window.open_session(str(tmp_path / "bad.embody.json")) is False
    assert shown and "bad.embody.json" in shown[0] and "threshold" in shown[0]
    assert np.array_equal(np.array(window.result_view.points), before)


def test_undo_and_redo_slider_and_mode_changes(window, qtbot):
    start = np.array(window.result_view.points)
    window.slider.setValue(100)
    choose_mode(window, "linear", qtbot)
    qtbot.waitUntil(lambda: window._pending is None)
    assert [step.control for step in window.state.history] == ["threshold", "mode"]
    assert window.undo_action.text() == "&Undo mode: linear interpolation"
    window.undo_action.trigger()
    wait_loaded(window, qtbot)
    qtbot.waitUntil(lambda: window._pending is None)
    assert window.mode == "imprint" == window.blend.mode and window.threshold == pytest.approx(0.1)
    window.undo_action.trigger()
    qtbot.waitUntil(lambda: window._pending is None)
    assert window.threshold == pytest.approx(0.5)
    assert np.allclose(np.array(window.result_view.points), start, atol=1e-9)
    assert not window.undo_action.isEnabled()
    window.redo_action.trigger()
    window.redo_action.trigger()
    wait_loaded(window, qtbot)
    qtbot.waitUntil(lambda: window._pending is None)
    assert window.mode == "linear" == window.blend.mode and window.threshold == pytest.approx(0.1)


def test_a_whole_drag_is_one_undo_step(window, qtbot):
    window.slider.setSliderDown(True)
    for value in (480, 400, 300, 200):
        window.slider.setValue(value)
    window.slider.setSliderDown(False)
    window.slider.sliderReleased.emit()
    qtbot.waitUntil(lambda: window._pending is None)
    assert len(window.state.history) == 1
    window.undo()
    assert window.threshold == pytest.approx(0.5)


def test_dropping_a_mesh_on_the_human_view_opens_it_and_it_becomes_recent(
    window, qtbot, tmp_path, demo, reference
):
    from PySide6 import QtCore, QtGui

    import facecore
    from facecore.dataset import held_out_human

    other = facecore.Face(held_out_human(reference, 7), reference.faces, reference.uv, demo[0].texture)
    facecore.save_obj(other, tmp_path / "seven.obj")
    mime = QtCore.QMimeData()
    mime.setUrls([QtCore.QUrl.fromLocalFile(str(tmp_path / "seven.obj"))])
    position = QtCore.QPointF(50, 50)
    drop = QtGui.QDropEvent(
        position,
        QtCore.Qt.DropAction.CopyAction,
        mime,
        QtCore.Qt.MouseButton.NoButton,
        QtCore.Qt.KeyboardModifier.NoModifier,
    )
    window.human_view.dropEvent(drop)
    wait_loaded(window, qtbot)
    assert np.allclose(np.array(window.human_view.points), other.vertices, atol=1e-6)
    assert window.recent.entries()[0] == ("human", str((tmp_path / "seven.obj").resolve()))
    assert window.recent_menu.actions()[0].text().startswith("seven.obj")


@pytest.mark.slow
def test_an_own_topology_face_registers_in_the_background_and_poses(window, qtbot):
    """The panel on the goblin's own mesh: the pose set before it loads waits for its expressions
    (the reference topology's are never laid on it), then poses it by its own transferred delta."""
    import facecore
    from facecore.demo import demo_mesh_path

    wait_expressions(window, qtbot)
    window.posing.sliders["jawOpen"].setValue(70)
    assert window.open_face("artistic", str(demo_mesh_path("goblin")))
    assert window.busy
    wait_loaded(window, qtbot, timeout=120_000)
    assert window.blend.own_mesh is not None
    count = len(window.state.faces["artistic"].registration.source.vertices)
    assert len(window.result_view.points) == count
    assert window.state.sources["artistic"].landmarks is not None
    wait_expressions(window, qtbot)
    assert window.state.targets.stack.shape[1] == count
    jaw = facecore.expressions_at(window.blend, 0.5).delta("jawOpen")
    neutral = window.state.result_vertices()
    assert np.allclose(window.result_view.points, neutral + 0.7 * jaw, atol=1e-6)
    assert np.abs(0.7 * jaw).max() > 0.2


def test_cancelling_a_registration_keeps_what_was_loaded(window, qtbot):
    from facecore.demo import demo_mesh_path

    before = np.array(window.artistic_view.points)
    assert window.open_face("artistic", str(demo_mesh_path("alien")))
    window.cancel_loading()
    wait_loaded(window, qtbot, timeout=120_000)
    assert np.array_equal(np.array(window.artistic_view.points), before)
    assert "cancelled" in window.statusBar().currentMessage()


SESSION_SCRIPT = """
import sys
import facecore
from embody.window import EmbodyWindow
from embody.start import application

app = application()
model = facecore.load_model(sys.argv[1])
human, artistic = facecore.demo_faces()
window = EmbodyWindow(model, human, artistic, 0.5)
window.show()
for value in range(500, 0, -50):
    window.slider.setValue(value)
    app.processEvents()
window.open_face("human", sys.argv[3])
while window.busy:
    app.processEvents()
window.slider.setValue(200)
app.processEvents()
window.export_result(sys.argv[2])
window.close()
print("closed cleanly")
"""


@pytest.mark.slow
def test_a_whole_session_exits_cleanly_three_times_in_a_row(model, model_file, tmp_path, reference, demo):
    import subprocess
    import sys

    import facecore
    from facecore.dataset import held_out_human

    other = facecore.Face(held_out_human(reference, 11), reference.faces, reference.uv, demo[0].texture)
    facecore.save_obj(other, tmp_path / "other.obj")
    for run in range(3):
        target = tmp_path / f"run{run}.obj"
        result = subprocess.run(
            [sys.executable, "-c", SESSION_SCRIPT, str(model_file), str(target), str(tmp_path / "other.obj")],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert result.returncode == 0, f"run {run}: exit {result.returncode}\n{result.stderr[-2000:]}"
        assert "closed cleanly" in result.stdout
        assert target.with_suffix(".png").exists()
    expected = facecore.IdentityBlend(model, other, demo[1]).vertices_at(0.2)
    assert np.allclose(facecore.load_face(target).vertices, 0.01 * expected, atol=1e-7), "exported in metres"


def test_every_step_of_a_drag_shows_the_whole_result(window, qtbot):
    """Geometry and texture at each step while the slider is held, not only after the release."""
    window.slider.setSliderDown(True)
    try:
        for value in (50, 80):
            window.slider.setValue(value)
            qtbot.waitUntil(lambda: window._pending is None)
            t = value / SLIDER_STEPS
            assert np.allclose(window.result_view.points, window.blend.vertices_at(t))
            assert np.array_equal(window.result_view.texture_buffer[::-1], window.blend.texture_at(t))
    finally:
        window.slider.setSliderDown(False)


def test_the_first_start_model_build_can_be_cancelled_and_reports_to_the_terminal(
    qtbot, tmp_path, monkeypatch
):
    """The first start builds the model behind a dialog with Cancel; the terminal sees the same
    progress, and a cancelled build leaves nothing in the cache."""
    from PySide6 import QtCore, QtWidgets

    from embody.start import _model_with_progress, application
    from facecore.errors import CancelledError

    monkeypatch.setenv("EMBODY_CACHE_DIR", str(tmp_path))
    seen = []

    def cancel_the_dialog():
        dialogs = [
            w for w in QtWidgets.QApplication.topLevelWidgets() if isinstance(w, QtWidgets.QProgressDialog)
        ]
        for dialog in dialogs:
            assert dialog.findChild(QtWidgets.QPushButton).text() == "Cancel"
            dialog.cancel()
        if not dialogs:
            QtCore.QTimer.singleShot(50, cancel_the_dialog)

    QtCore.QTimer.singleShot(50, cancel_the_dialog)
    with pytest.raises(CancelledError, match="cancelled"):
        _model_with_progress(application(), lambda fraction, message: seen.append(message))
    assert seen, "the terminal saw no progress"
    assert not list(tmp_path.iterdir())


def test_open_human_from_photo_makes_the_human_and_a_bad_photo_keeps_it(window, qtbot, tmp_path, monkeypatch):
    import importlib.util
    import os

    from PySide6 import QtWidgets

    if importlib.util.find_spec("ai_edge_litert") is None:
        if os.environ.get("CI"):
            pytest.fail("CI must test the photo menu (tools/test.sh installs the photo extra)")
        pytest.skip('the photo extra is not installed (pip install "embody[photo]")')
    from matplotlib import cbook

    with cbook.get_sample_data("grace_hopper.jpg") as stream:
        photo = stream.name
    action = next(a for a in window.open_actions if "photo" in a.text())
    human_before = np.array(window.human_view.points)
    monkeypatch.setattr(QtWidgets.QFileDialog, "getOpenFileName", lambda *args, **kwargs: (photo, ""))
    action.trigger()
    wait_loaded(window, qtbot)
    qtbot.waitUntil(lambda: window._pending is None)
    made = np.array(window.human_view.points)
    assert made.shape == human_before.shape and np.abs(made - human_before).max() > 0.1
    assert "grace_hopper.jpg" in window.statusBar().currentMessage()
    # A photo with no face in it: one dialog naming the file, and the human made stays.
    from PIL import Image
    from skimage import data

    cat = tmp_path / "chelsea.png"
    Image.fromarray(data.chelsea()).save(cat)
    shown = []
    monkeypatch.setattr(QtWidgets.QMessageBox, "critical", lambda parent, title, text: shown.append(text))
    assert window.open_photo(str(cat))
    wait_loaded(window, qtbot)
    assert len(shown) == 1 and "chelsea.png" in shown[0]
    assert np.array_equal(np.array(window.human_view.points), made)


@pytest.mark.slow
def test_the_bare_toolkit_window_draws_the_shown_meshes_without_the_core(window, tmp_path):
    """The opening benchmark's floor: the window's three meshes, written as the bench writes them,
    open in a fresh process through Qt and VTK alone, and none of the library is imported."""
    import subprocess
    import sys

    from embody.latency import write_floor_faces

    faces = tmp_path / "faces.npz"
    write_floor_faces(window, faces)
    with np.load(faces) as arrays:
        np.testing.assert_array_equal(arrays["result_vertices"], window.state.result().vertices)
        assert arrays["artistic_texture"].shape == (1024, 1024, 3)
    code = (
        "import sys\n"
        "from embody.bare_window import main\n"
        f"code = main({str(faces)!r})\n"
        "print('core', sorted(m for m in ('facecore', 'numba', 'scipy') if m in sys.modules))\n"
        "sys.exit(code)\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    lines = dict(line.split(" ", 1) for line in result.stdout.splitlines())
    assert 0 < float(lines["bare-window-open-seconds"]) < 120
    assert lines["core"] == "[]"
