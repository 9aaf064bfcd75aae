"""embody.session: a saved session reads back as written, and a hostile file is a SessionError that
names it and its problem (the window shows that one line in its dialog)."""

import json

import numpy as np
import pytest

import facecore
from embody.session import FaceSource, Session, read_session, write_session
from facecore.errors import GeometryError, SessionError


def _session_file(path, **values):
    data = {"embody_session": 1, "human": None, "artistic": None, "threshold": 0.4, "mode": "imprint"}
    path.write_text(json.dumps({**data, **values}))
    return path


def test_a_session_reads_back_as_written(demo, tmp_path):
    facecore.save_obj(demo[0], tmp_path / "anna.obj")
    landmarks = {36: np.array([1.0, 2.0, 3.0]), 45: np.array([4.0, 5.0, 6.0])}
    session = Session(FaceSource(tmp_path / "anna.obj", landmarks), None, 0.7, "ie", 0.25)
    again = read_session(write_session(session, tmp_path / "work.embody.json"))
    assert again.human.path == tmp_path / "anna.obj" and again.artistic is None
    assert sorted(again.human.landmarks) == [36, 45]
    assert np.array_equal(again.human.landmarks[45], landmarks[45])
    assert (again.threshold, again.mode, again.human_hue) == (0.7, "ie", 0.25)


def test_a_session_name_of_any_legal_length_is_written(tmp_path):
    """The temporary file beside it has a short name, so a 255-byte session name works."""
    path = tmp_path / ("s" * (255 - len(".embody.json")) + ".embody.json")
    assert read_session(write_session(Session(None, None, 0.5, "ie", 0.0), path)).mode == "ie"
    assert [p.name for p in tmp_path.iterdir()] == [path.name]


def test_deeply_nested_json_is_refused_naming_the_file(tmp_path):
    """json raises RecursionError on it, which named no file."""
    path = tmp_path / "deep.embody.json"
    path.write_text('{"embody_session": 1, "human": ' + "[" * 100_000 + "]" * 100_000 + "}")
    with pytest.raises(SessionError, match="deep.embody.json: .*too deeply nested"):
        read_session(path)


@pytest.mark.parametrize(
    "values, message",
    [
        ({"threshold": "0.7"}, '"threshold" must be a number, not "0.7"'),
        ({"threshold": True}, '"threshold" must be a number, not true'),
        ({"human_hue": "0"}, '"human_hue" must be a number, not "0"'),
        ({"human_hue": False}, '"human_hue" must be a number, not false'),
        ({"threshold": None}, '"threshold" must be a number, not null'),
        ({"embody_session": True}, "not an embody session"),
        ({"mode": ["ie"]}, "mode must be one of"),
    ],
)
def test_values_of_the_wrong_type_are_refused_naming_the_key(tmp_path, values, message):
    """A bool is an int to Python and "0.7" converts to a float: neither may pass as a number."""
    path = _session_file(tmp_path / "typed.embody.json", **values)
    with pytest.raises(SessionError, match=f"typed.embody.json: {message}"):
        read_session(path)


def test_bad_inline_landmarks_are_refused_naming_the_session(demo, tmp_path):
    facecore.save_obj(demo[0], tmp_path / "anna.obj")
    entry = {"path": "anna.obj", "landmarks": {"ibug68": {"-1": [0, 0, 0]}}}
    path = _session_file(tmp_path / "marks.embody.json", human=entry)
    with pytest.raises(SessionError, match="marks.embody.json: landmark '-1' must be an index 0-67"):
        read_session(path)


def test_a_symlink_loop_is_named_as_one(tmp_path):
    (tmp_path / "loop.embody.json").symlink_to(tmp_path / "loop.embody.json")
    with pytest.raises(SessionError, match="loop.embody.json: .*symlink loop"):
        read_session(tmp_path / "loop.embody.json")


def test_a_session_naming_a_degenerate_face_fails_to_open(reference, tmp_path):
    """The session names a face in the reference topology flattened onto a plane: opening it (the
    session, then its faces, as the window does) fails naming the face file and the problem."""
    flat = facecore.Face(reference.vertices * [1.0, 1.0, 0.0], reference.faces)
    facecore.save_obj(flat, tmp_path / "flat.obj")
    path = _session_file(tmp_path / "flat.embody.json", human={"path": "flat.obj"})
    session = read_session(path)
    with pytest.raises(GeometryError, match="flat.obj: it is flat"):
        facecore.load_face(session.human.path)
