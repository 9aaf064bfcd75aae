"""The landmark picker in a real window, driven by mouse clicks on a demo face of its own topology."""

import shutil

import numpy as np
import pytest

pytest.importorskip("PySide6")

import facecore
from embody.picker import LandmarkPicker
from facecore.demo import demo_mesh_path
from facecore.landmarks import KEY_LANDMARKS
from facecore.registration import read_landmarks, sidecar_landmarks, sidecar_path


def click(qtbot, view, point):
    from PySide6 import QtCore

    x, y = view.display_position(point)
    ratio = view.devicePixelRatioF()
    position = QtCore.QPoint(round(x / ratio), round(view.height() - y / ratio))
    qtbot.mouseClick(view, QtCore.Qt.MouseButton.LeftButton, pos=position)


@pytest.fixture
def cartoon_without_sidecar(tmp_path):
    source = demo_mesh_path("cartoon")
    target = tmp_path / "cartoon.ply"
    shutil.copy(source, target)
    return target, sidecar_landmarks(source)


@pytest.mark.slow
def test_clicks_on_the_mesh_write_a_sidecar_that_registers(qtbot, cartoon_without_sidecar, model):
    path, truth = cartoon_without_sidecar
    face = facecore.load_face(path)
    picker = LandmarkPicker(face, model.reference, path)
    qtbot.addWidget(picker)
    picker.show()
    qtbot.waitExposed(picker)
    picker.mesh_view.render()
    size = float(np.linalg.norm(np.ptp(face.vertices, axis=0)))
    try:
        assert not picker.finish_button.isEnabled()
        for index in KEY_LANDMARKS:
            assert picker.current == index
            click(qtbot, picker.mesh_view, truth[index])
            assert np.linalg.norm(picker.landmarks[index] - truth[index]) < 0.01 * size
        picker.skip()
        picker.undo()
        assert picker.current not in picker.landmarks
        picker.accept_suggestion()  # the ninth point, from the suggestion
        assert picker.finish_button.isEnabled()
        picker.finish_button.click()
    finally:
        picker.close()
    assert picker.result() == picker.DialogCode.Accepted
    written = read_landmarks(sidecar_path(path))
    assert set(written) == set(KEY_LANDMARKS) | {picker._history[-1][0]}
    registration = facecore.register(face, model, path=path)
    assert registration.converged
    assert np.median(registration.distances) < 0.01 * size


def test_undo_takes_back_the_last_click_and_finish_needs_eight_points(qtbot, cartoon_without_sidecar, model):
    path, truth = cartoon_without_sidecar
    face = facecore.load_face(path)
    picker = LandmarkPicker(face, model.reference, path)
    qtbot.addWidget(picker)
    try:
        for index in KEY_LANDMARKS[:3]:
            picker.place(truth[index])
        picker.undo()
        assert list(picker.landmarks) == list(KEY_LANDMARKS[:2])
        assert picker.current == KEY_LANDMARKS[2]
        picker.finish()
        assert not sidecar_path(path).exists()
    finally:
        picker.close()
