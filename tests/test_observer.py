"""The network observer: dlib's face-recognition ResNet on renders of the faces (embody.recognition),
its answers (facecore.observer), and `embody evaluate --network`."""

import csv
import importlib.util
import json
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

import facecore
from facecore import evaluate, observer
from facecore.dataset import held_out_human
from facecore.demo import sculpt_alien, sculpt_goblin
from facecore.errors import DependencyError, NonFiniteError, ObserverError, ParameterError

QUESTIONNAIRES = 100
CHANCE = 1 / 3
NETWORK_MISSING = (
    importlib.util.find_spec("dlib") is None or importlib.util.find_spec("face_recognition_models") is None
)
needs_network = pytest.mark.skipif(
    NETWORK_MISSING,
    reason='dlib or face_recognition_models is not installed (pip install "embody[evaluate]")',
)


def run(*args):
    return subprocess.run([sys.executable, "-m", "embody", *map(str, args)], capture_output=True, text=True)


@pytest.fixture(scope="module")
def network(reference):
    if NETWORK_MISSING:
        pytest.skip('dlib or face_recognition_models is not installed (pip install "embody[evaluate]")')
    from embody.recognition import NetworkObserver

    with NetworkObserver(reference) as seer:
        yield seer


@pytest.fixture(scope="module")
def human_vertices(reference):
    """Eight held-out humans (8, n, 3)."""
    return np.stack([held_out_human(reference, i) for i in range(8)])


@pytest.fixture(scope="module")
def human_descriptors(network, human_vertices):
    return network.descriptors(human_vertices)


@pytest.fixture(scope="module")
def styles(reference, demo):
    """Three artistic faces in the reference topology: the demo cartoon, a goblin and an alien
    sculpted from the neutral face (with the cartoon's texture, so they have a colour too)."""
    cartoon = demo[1]

    def make(vertices, name):
        return facecore.Face(vertices, reference.faces, reference.uv, cartoon.texture, name=name)

    return [
        cartoon,
        make(sculpt_goblin(reference, reference.vertices), "goblin"),
        make(sculpt_alien(reference, reference.vertices), "alien"),
    ]


@needs_network
def test_the_same_face_gives_the_same_descriptor(network, human_vertices, human_descriptors):
    again = network.descriptors(human_vertices[[2, 0, 2]])
    assert again.shape == (3, 128) and again.dtype == np.float64
    assert np.array_equal(again[0], human_descriptors[2]) and np.array_equal(again[1], human_descriptors[0])
    assert np.array_equal(again[2], again[0])
    assert np.isfinite(human_descriptors).all() and np.all(np.linalg.norm(human_descriptors, axis=1) > 0.5)


@needs_network
def test_a_human_moved_and_scaled_is_nearest_itself(network, human_vertices, human_descriptors):
    # One fixed camera for every face: the chip's alignment on the 5 points absorbs the change.
    centre = human_vertices.mean(axis=1, keepdims=True)
    moved = (human_vertices - centre) * 1.03 + centre + [0.3, -0.2, 0.5]
    distances = observer.descriptor_distance(network.descriptors(moved)[:, None], human_descriptors[None])
    print("moved human to itself:", np.round(np.diag(distances), 3))
    assert np.array_equal(distances.argmin(axis=1), np.arange(len(human_vertices)))
    others = distances[~np.eye(len(distances), dtype=bool)]
    assert np.diag(distances).max() < 0.15 and others.min() > 0.3


@pytest.mark.slow
@needs_network
def test_the_steadied_predictor_shrinks_the_jitter_of_an_imperceptible_change(network, reference, demo):
    from embody.recognition import NetworkObserver

    rng = np.random.default_rng(0)
    faces = [demo[1].vertices, held_out_human(reference, 0)]
    # 1e-4 cm: no shape change the network should see, yet the predictor's points jump a pixel.
    nudged = [face + 1e-4 * rng.standard_normal(face.shape) for face in faces for _ in range(3)]
    originals = [face for face in faces for _ in range(3)]
    assert network.steady  # the default
    with NetworkObserver(reference, steady=False) as single:
        jitter = {
            name: np.linalg.norm(seer.descriptors(np.stack(nudged)) - seer.descriptors(np.stack(originals)), axis=1)
            for name, seer in (("single", single), ("steady", network))
        }
        again = single.descriptors(np.stack(faces[:1] * 2))
        assert np.array_equal(again[0], again[1])
        moved = np.linalg.norm(single.descriptor(faces[1]) - network.descriptor(faces[1]))
    print("jitter:", {name: np.round(j, 4) for name, j in jitter.items()})
    assert jitter["single"].mean() > 0.02
    assert jitter["steady"].mean() < 0.5 * jitter["single"].mean() and jitter["steady"].max() < 0.025
    assert moved < 0.1  # the same face, seen the same way: only the alignment's jitter differs


@needs_network
def test_the_five_points_land_on_the_eyes_and_nose(network, reference, demo, styles):
    from embody.recognition import CHIP_SIZE

    for face in [demo[0], *styles]:
        seen = network.look(face.vertices)
        assert seen["fit"] < 0.2, face.name  # mean distance from the landmarks, inter-ocular distances
        assert seen["chip"].shape == (CHIP_SIZE, CHIP_SIZE, 3)
        assert seen["image"].shape == (network.image_size, network.image_size, 3)
    textured = network.look(demo[0].vertices, demo[0].texture)
    grey = network.look(demo[0].vertices)
    assert not np.array_equal(textured["image"], grey["image"])
    assert textured["image"][..., 0].mean() > textured["image"][..., 2].mean()  # the skin, not grey
    timing = network.seconds_per_face()
    assert timing["total"] == pytest.approx(timing["render"] + timing["descriptor"])


@needs_network
def test_network_picks_the_humans_themselves(human_descriptors):
    rates = observer.network_recognition_rates(
        human_descriptors, human_descriptors[None], QUESTIONNAIRES, seed=1
    )
    assert rates.shape == (QUESTIONNAIRES, 1) and np.all(rates == 1.0)


@needs_network
def test_identical_candidates_give_chance(human_descriptors):
    same = np.broadcast_to(human_descriptors[0], (2,) + human_descriptors.shape)
    rates = observer.network_recognition_rates(human_descriptors, same, QUESTIONNAIRES, seed=2)
    trials = rates.size * len(human_descriptors)
    assert abs(rates.mean() - CHANCE) < 4 * np.sqrt(CHANCE * (1 - CHANCE) / trials)


@needs_network
def test_style_question_on_the_artistic_faces_themselves(network, styles):
    artistic = network.descriptors(np.stack([s.vertices for s in styles]))
    results = np.broadcast_to(artistic[None, :, None, None], (2, 3, 4, 5, 128))
    rates = observer.style_recognition_rates(results, artistic)
    assert rates.shape == (2, 3, 5) and np.all(rates == 1.0)
    # Shown the cartoon for every style, the network names the cartoon: right for it only.
    rates = observer.style_recognition_rates(np.broadcast_to(artistic[0], results.shape), artistic)
    assert np.all(rates[:, 0] == 1.0) and np.all(rates[:, 1:] == 0.0)


def test_the_network_answers_the_proportion_observers_trials(reference, monkeypatch):
    draws = []

    def recorded(*args):
        draws.append(draw_trials(*args))
        return draws[-1]

    draw_trials = observer.draw_trials
    monkeypatch.setattr(observer, "draw_trials", recorded)  # both observers' trials are drawn there
    rng = np.random.default_rng(3)
    features, descriptors = rng.random((6, 20)) + 1, rng.standard_normal((6, 16))
    results = descriptors + 0.3 * rng.standard_normal((2, 6, 16))
    proportion = observer.ProportionObserver.of_population(reference)
    observer.recognition_rates(proportion, features, np.stack([features, features]), 40, seed=7)
    rates = observer.network_recognition_rates(descriptors, results, 40, seed=7)
    assert len(draws) == 2 and np.array_equal(draws[0], draws[1])  # the same distractors
    shown = draws[1]
    assert shown.shape == (40, 2, 6, 3) and np.all(shown[..., 0] == np.arange(6))
    assert np.all(shown[..., 1] != shown[..., 2]) and np.all(shown[..., 1:] != shown[..., :1])
    # No ties among random descriptors: the pick is the nearest candidate.
    candidates = results[np.arange(2)[None, :, None, None], shown]
    nearest = np.linalg.norm(candidates - descriptors[:, None], axis=-1).argmin(axis=-1)
    assert np.array_equal(rates, (nearest == 0).mean(axis=-1))


def test_bad_descriptors_are_refused():
    with pytest.raises(ParameterError, match="non-finite"):
        observer.network_recognition_rates(np.full((4, 8), np.nan), np.zeros((1, 4, 8)))
    with pytest.raises(ParameterError, match="do not match"):
        observer.network_recognition_rates(np.zeros((4, 8)), np.zeros((1, 5, 8)))
    with pytest.raises(ParameterError, match="at least 3"):
        observer.network_recognition_rates(np.zeros((2, 8)), np.zeros((1, 2, 8)))


@needs_network
def test_a_face_outside_the_render_is_a_clear_error(network, reference):
    with pytest.raises(ObserverError, match="outside the network observer's"):
        network.descriptors((reference.vertices + [40.0, 0.0, 0.0])[None])
    with pytest.raises(ObserverError, match="outside the network observer's"):
        network.descriptor(reference.vertices * 100)  # in mm, not cm
    with pytest.raises(ObserverError, match="too small"):
        network.descriptor(reference.vertices * 0.01)  # in m
    with pytest.raises(NonFiniteError):
        network.descriptor(np.full_like(reference.vertices, np.nan))
    with pytest.raises(ParameterError, match="reference-topology"):
        network.descriptor(reference.vertices[:100])
    # Still usable afterwards.
    assert np.isfinite(network.descriptor(reference.vertices)).all()


def test_without_the_extra_the_network_observer_names_it(monkeypatch, tmp_path, capsys):
    from embody import recognition
    from embody.cli import main

    monkeypatch.setitem(sys.modules, "dlib", None)  # `import dlib` now raises ImportError
    with pytest.raises(DependencyError, match=r'pip install "embody\[evaluate\]"'):
        recognition.NetworkObserver()
    assert main(["evaluate", "--network", "--humans", "3", "-o", str(tmp_path / "report")]) == 1
    lines = capsys.readouterr().err.strip().splitlines()
    assert (
        len(lines) == 1
        and lines[0].startswith("embody: error: ")
        and 'pip install "embody[evaluate]"' in lines[0]
    )
    assert not (tmp_path / "report").exists()  # refused before any work


@pytest.fixture(scope="module")
def network_sweep(model, network, styles):
    humans = evaluate.held_out_humans(model, 3)  # 3 × 2 styles × every method × 3 t: about 0.1 s a face
    return evaluate.evaluate(
        model,
        humans,
        styles[:2],
        thresholds=(0.0, 0.4, 1.0),
        questionnaires=QUESTIONNAIRES,
        seed=0,
        network=network,
    )


@needs_network
@pytest.mark.slow
def test_evaluate_with_the_network_fills_its_fields(network_sweep):
    run = network_sweep
    methods, styles, humans, steps = len(run.methods), 2, 3, 3
    assert run.has_network
    assert run.network_results.shape == (methods, styles, humans, steps, 128)
    assert run.network_humans.shape == (humans, 128) and run.network_artistic.shape == (styles, 128)
    assert run.network_distance.shape == (methods, styles, humans, steps)
    assert run.network_recognition.shape == (methods, QUESTIONNAIRES, styles, steps)
    assert run.network_style_recognition.shape == (methods, styles, steps)
    assert (
        run.network_textured_distance is None and run.network_textured_recognition is None
    )  # no textured human
    # t = 1 is the artistic face itself for every method: distance 0, told by style, recognised at chance.
    assert np.abs(run.network_distance[..., -1]).max() < 1e-6
    assert np.all(run.network_style_recognition[..., -1] == 1.0)
    trials = QUESTIONNAIRES * styles * humans
    assert np.all(
        np.abs(run.network_recognition_rate()[..., -1].mean(axis=1) - CHANCE)
        < 4 * np.sqrt(CHANCE * (1 - CHANCE) / trials)
    )
    # t = 0 leans to the human: further from the artistic face, better recognised.
    assert np.all(run.network_style_distance()[:, 0] > run.network_style_distance()[:, -1] + 0.1)
    assert np.all(run.network_recognition_rate()[:, :, 0].mean(axis=1) > 0.8)
    assert run.network_observer["faces_described"] >= methods * styles * humans * steps + humans + styles


@needs_network
def test_equal_network_retention_meets_the_sweep_at_its_own_points(network_sweep):
    run = network_sweep
    distance = run.network_style_distance()
    for m in range(len(run.methods)):
        levels = distance[m, 1:2]
        equal = evaluate.equal_retention(run, levels, measure="network")
        assert equal.measure == "network"
        assert np.allclose(equal.network_recognition[m], run.network_recognition_rate()[m, :, 1:2])
        assert np.allclose(equal.recognition[m], run.recognition_rate()[m, :, 1:2])
        assert np.allclose(equal.geometry_distance[m], run.style_distance()[m, 1:2])
        assert np.allclose(equal.thresholds[m], run.thresholds[1:2])
    default = evaluate.equal_retention(run, measure="network")
    assert len(default.levels) == evaluate.EQUAL_RETENTION_LEVELS
    assert default.levels.max() <= distance.max(axis=1).min() + 1e-12
    geometric = evaluate.equal_retention(run)
    assert geometric.network_recognition.shape == (len(run.methods), QUESTIONNAIRES, len(geometric.levels))
    with pytest.raises(ParameterError, match="style measure"):
        evaluate.equal_retention(run, measure="texture")


@needs_network
def test_report_with_the_network_reads_back(network_sweep, tmp_path):
    run = network_sweep
    paths = evaluate.write_report(run, tmp_path / "report", command="embody evaluate --network (test)")
    data = json.loads(paths[0].read_text())
    ie = data["sweep"]["ie"]
    m = run.methods.index("ie")
    assert ie[0]["network_distance"] == pytest.approx(run.network_style_distance()[m, 0])
    assert ie[0]["network_recognition"]["mean"] == pytest.approx(
        run.network_recognition_rate()[m, :, 0].mean()
    )
    assert ie[-1]["network_style_recognition"] == 1.0
    assert data["network_observer"]["seconds_per_face"]["total"] > 0
    assert len(data["network_observer"]["descriptors"]["humans"]) == 3
    assert np.array(data["per_face"]["network_distance"]).shape == run.network_distance.shape
    assert np.array(data["per_questionnaire"]["network_recognition"]).shape == run.network_recognition.shape
    assert data["equal_network_retention"]["measure"] == "network"
    first = data["equal_network_retention"]["rows"]["ie"][0]
    assert {"network_distance", "geometry_distance", "recognition", "network_recognition", "t"} <= set(first)
    assert "network_recognition" in data["equal_retention"]["rows"]["ie"][0]
    rows = list(csv.DictReader(paths[1].open()))
    assert list(rows[0])[:10] == list(
        evaluate.CSV_COLUMNS[:10]
    )  # the proportion observer's columns stay first
    tables = {r["table"] for r in rows}
    assert tables == {"sweep", "equal_retention", "equal_network_retention"}
    sweep = next(r for r in rows if r["table"] == "sweep" and r["method"] == "ie" and r["style"] == "all")
    assert float(sweep["network_recognition_mean"]) == pytest.approx(
        ie[0]["network_recognition"]["mean"], abs=1e-6
    )
    equal = [r for r in rows if r["table"] == "equal_network_retention" and r["method"] == "ie"]
    assert [float(r["network_distance"]) for r in equal] == pytest.approx(
        [row["network_distance"] for row in data["equal_network_retention"]["rows"]["ie"]], rel=1e-5
    )
    image = Image.open(paths[2])
    assert image.format == "PNG" and image.size[1] > 900  # the network's row of panels below


@needs_network
@pytest.mark.slow
def test_evaluate_command_with_the_network(model_file, demo, tmp_path):
    facecore.save_obj(demo[1], tmp_path / "cartoon.obj")
    report = tmp_path / "report"
    result = run(
        "evaluate",
        "--network",
        "--humans",
        3,
        "--texture-humans",
        0,
        "--artistic",
        tmp_path / "cartoon.obj",
        "-t",
        1,
        0,
        "--questionnaires",
        10,
        "--model",
        model_file,
        "-o",
        report,
    )
    assert result.returncode == 0, result.stderr
    assert "the network observer's recognition at equal geometric style retention" in result.stdout
    assert "at equal network style distance" in result.stdout
    assert "trivial with one style" in result.stdout
    assert "ms descriptor per face" in result.stdout
    data = json.loads((report / "evaluation.json").read_text())
    assert data["network_observer"]["faces_described"] == 3 * len(facecore.MODES) * 2 + 3 + 1
    assert data["network_style_recognition"]["rates"] is None
    assert data["sweep"]["ie"][0]["network_style_recognition"] is None


@needs_network
@pytest.mark.slow
def test_textured_renders_of_textured_humans(model, network, styles):
    # Textured blends split two 1024² textures each (about 1.5 s): 3 humans × 2 styles × every method.
    humans = evaluate.held_out_humans(model, 3, textured=3)
    run = evaluate.evaluate(
        model, humans, styles[:2], thresholds=(0.0, 1.0), questionnaires=20, network=network
    )
    assert np.isfinite(run.network_textured_distance).all()
    assert run.network_textured_recognition.shape == run.network_recognition.shape
    linear = run.methods.index("linear")  # at t = 0 the human itself, texture and all: told apart
    assert np.all(run.network_textured_recognition[linear, ..., 0] == 1.0)
    assert run.network_textured_recognition[..., 0].mean() > 0.8
    assert np.abs(run.network_textured_distance[..., -1]).max() < 1e-6
