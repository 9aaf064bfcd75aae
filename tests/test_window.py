"""The window in a real X display (pytest-xvfb starts Xvfb; Mesa renders)."""

import numpy as np
import pytest

pytest.importorskip("pyvistaqt")

from app.window import SLIDER_STEPS, EmbodyWindow  # noqa: E402


@pytest.fixture
def window(qtbot, model, demo):
    human, artistic = demo
    win = EmbodyWindow(model, human, artistic, threshold=0.5)
    qtbot.addWidget(win)
    win.show()
    qtbot.waitExposed(win)
    yield win
    win.close()


def test_window_has_three_viewports_and_a_slider(window):
    assert [view.title for view in window.views] == ["human (identity)", "result", "artistic (style)"]
    assert window.slider.maximum() == SLIDER_STEPS
    assert window.threshold == pytest.approx(0.5)


def test_moving_the_slider_changes_only_the_result(window, qtbot, demo):
    human, artistic = demo
    before = np.array(window.result_view.mesh.points)
    texture_before = window.result_view.texture_buffer.copy()
    human_before = np.array(window.human_view.mesh.points)
    window.slider.setValue(0)
    qtbot.waitUntil(lambda: window._pending is None)
    after = np.array(window.result_view.mesh.points)
    assert np.abs(after - before).max() > 0.05
    assert np.array_equal(window.result_view.texture_buffer[::-1], window.blend.texture_at(0.0))
    assert np.array_equal(window.artistic_view.texture_buffer[::-1], artistic.texture)
    assert np.allclose(after, window.blend.vertices_at(0.0))
    assert np.array_equal(np.array(window.human_view.mesh.points), human_before)
    assert np.allclose(window.artistic_view.mesh.points, artistic.vertices)
    assert not np.array_equal(window.result_view.texture_buffer, texture_before)
    assert "transferred: logR 99/99, S 99/99, tex 99/99" in window.statusBar().currentMessage()


def test_window_renders_the_faces(window, qtbot):
    window.result_view.render()
    image = window.grab().toImage()
    pixels = np.array([[image.pixelColor(x, y).red() for x in range(0, image.width(), 8)]
                       for y in range(0, image.height(), 8)])
    assert pixels.std() > 10


def test_screenshot_command_writes_the_window_with_its_3d_content(model_file, tmp_path):
    import subprocess
    import sys

    from PIL import Image

    target = tmp_path / "window.png"
    result = subprocess.run([sys.executable, "-m", "app.cli", "screenshot", "-o", str(target), "-t", "0.3",
                             "--model", str(model_file)], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    image = np.asarray(Image.open(target).convert("RGB"))
    assert image.shape[0] > 300 and image.shape[1] > 900
    skin_green = (image[..., 1] > image[..., 0] + 20) & (image[..., 1] > 120)
    assert skin_green.mean() > 0.05  # the cartoon's green skin is rendered, not an empty window
