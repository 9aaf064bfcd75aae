"""The window's state without Qt: faces, blend, controls, a bounded undo history, sessions."""

import numpy as np
import pytest

import facecore
from embody.state import WindowState
from facecore.demo import demo_mesh_path
from facecore.errors import ParameterError
from facecore.prepare import prepare_file, read_input


@pytest.fixture
def state(model, demo):
    return WindowState(model, *demo, threshold=0.5)


def test_the_state_starts_on_the_default_mode_with_no_history(state):
    assert state.mode == facecore.DEFAULT_MODE == state.blend.mode
    assert state.history == [] and not state.can_undo and not state.can_redo
    assert state.sources == {"human": None, "artistic": None}


def test_a_drag_is_one_step_and_undo_redo_walk_the_history(state):
    for t in (0.45, 0.4, 0.3):
        state.set_threshold(t)
    step = state.commit("threshold", 0.3)
    assert (step.old, step.new) == (0.5, 0.3)
    assert state.commit("threshold", 0.3) is None  # no change, no step
    state.commit("human_hue", 0.25)
    assert [s.control for s in state.history] == ["threshold", "human_hue"]
    undone = state.undo()
    assert (undone.control, undone.old) == ("human_hue", 0.0) and state.can_redo
    assert state.redo().new == 0.25
    assert state.undo().control == "human_hue" and state.undo().control == "threshold"
    assert state.undo() is None


def test_the_undo_history_is_bounded(model, demo):
    state = WindowState(model, *demo, undo_limit=50)
    for step in range(5000):
        state.commit("threshold", (step % 997) / 997 + 1e-4)
    assert len(state.history) == 50
    assert state.history[-1].new == pytest.approx((4999 % 997) / 997 + 1e-4)


def test_a_new_step_after_undo_drops_the_redo(state):
    state.commit("threshold", 0.2)
    state.undo()
    state.commit("threshold", 0.7)
    assert not state.can_redo and [s.new for s in state.history] == [0.7]


def test_bad_control_values_are_refused(state):
    with pytest.raises(ParameterError, match="mode"):
        state.commit("mode", "morph")
    with pytest.raises(ParameterError):
        state.commit("threshold", 1.5)
    with pytest.raises(ParameterError, match="no control"):
        state.commit("zoom", 1.0)


def test_a_mode_change_is_made_apart_and_adopted(state):
    state.set_threshold(0.2)
    before = state.result_vertices()
    loaded = state.load({}, {"mode": "linear"})
    assert state.mode == facecore.DEFAULT_MODE  # nothing changes until adopted
    state.adopt(loaded)
    assert state.mode == "linear" == state.blend.mode
    assert np.abs(state.result_vertices() - before).max() > 0.01
    assert state.blend.style is loaded.style


def test_a_new_human_keeps_the_style(state, model, tmp_path, reference, demo):
    from facecore.dataset import held_out_human

    other = facecore.Face(held_out_human(reference, 4), reference.faces, reference.uv, demo[0].texture)
    facecore.save_obj(other, tmp_path / "four.obj")
    loaded = state.load({"human": read_input(tmp_path / "four.obj")})
    assert loaded.style is state.style
    state.adopt(loaded)
    assert state.sources["human"].path == tmp_path / "four.obj"
    assert np.allclose(state.shown("human").vertices, other.vertices, atol=1e-6)


def test_an_own_mesh_result_is_on_that_mesh_in_the_canonical_frame(model, demo):
    goblin = prepare_file(demo_mesh_path("goblin"), model)
    state = WindowState(model, demo[0], goblin, threshold=1.0)
    source = goblin.registration.source
    assert state.result_vertices().shape == source.vertices.shape
    # at t = 1 the result is the artist's mesh itself, shown where its input is shown
    assert np.allclose(state.result_vertices(), state.shown("artistic").vertices, atol=1e-6)
    assert state.sources["artistic"].landmarks is not None


def test_export_writes_the_result_at_the_slider_in_metres(state, tmp_path):
    state.set_threshold(0.25)
    written = state.export(tmp_path / "c.obj")
    assert {p.name for p in written} == {"c.obj", "c.mtl", "c.png"}
    again = facecore.load_face(tmp_path / "c.obj")
    assert np.allclose(again.vertices, 0.01 * state.blend.vertices_at(0.25), atol=1e-8)


def test_a_session_round_trip_keeps_the_controls(state, tmp_path):
    from embody.session import read_session, write_session

    state.set_threshold(0.375)
    state.adopt(state.load({}, {"mode": "ie", "human_hue": 0.5}))
    session = read_session(write_session(state.session(), tmp_path / "s.embody.json"))
    assert (session.threshold, session.mode, session.human_hue) == (0.375, "ie", 0.5)
    assert session.human is None and session.artistic is None


def test_the_pose_adds_the_weighted_targets_only_while_they_are_current(state):
    from embody.state import TARGET_NAMES, make_targets

    assert len(TARGET_NAMES) == 66 and state.posed_vertices() is None
    targets = make_targets(state.result_at())
    assert state.adopt_targets(targets) and state.expressions_current
    state.set_weight("jawOpen", 0.5)
    state.set_weight("viseme_aa", 0.25)
    aa = targets.stack[TARGET_NAMES.index("viseme_aa")]
    expected = state.result_vertices() + 0.5 * targets.expressions.delta("jawOpen") + 0.25 * aa
    assert np.allclose(state.posed_vertices(), expected) and np.allclose(state.shown_vertices(), expected)
    state.set_threshold(0.3)
    assert not state.expressions_current and state.posed_vertices() is None
    assert np.array_equal(state.shown_vertices(), state.result_vertices(0.3)), "neutral while stale"
    assert not state.adopt_targets(targets), "made for t = 0.5"
    state.neutral()
    assert not any(state.weights.values())
    with pytest.raises(ParameterError, match="tongueOut"):
        state.set_weight("tongueOut", 1.0)
    with pytest.raises(ParameterError):
        state.set_weight("jawOpen", 2.0)


def test_a_glb_export_reuses_the_current_expressions(state, tmp_path, monkeypatch):
    import pygltflib

    from embody.state import make_targets

    assert state.adopt_targets(make_targets(state.result_at()))

    def not_again(*_):
        raise AssertionError("the expressions were made again")

    monkeypatch.setattr(facecore.expressions, "expressions_at", not_again)
    (written,) = state.export(tmp_path / "c.glb")
    names = pygltflib.GLTF2().load(str(written)).meshes[0].extras["targetNames"]
    assert len(names) == 66 and names[0] == "eyeBlinkLeft" and names[-1] == "viseme_U"
