"""The evaluation: the fixed observer's three-alternative questionnaire, style retention, and the command."""

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import facecore
from facecore import evaluate
from facecore.dataset import held_out_human

QUESTIONNAIRES = 200
CHANCE = 1 / 3


def chance_tolerance(trials: int) -> float:
    """Four binomial standard deviations of a hit rate at chance over ``trials`` independent trials."""
    return 4 * np.sqrt(CHANCE * (1 - CHANCE) / trials)


def run(*args):
    return subprocess.run([sys.executable, "-m", "embody", *map(str, args)], capture_output=True, text=True)


def assert_one_line_error(result, *fragments):
    assert result.returncode == 1, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("embody: error: "), result.stderr
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


@pytest.fixture(scope="module")
def observer(reference):
    return evaluate.ProportionObserver.of_population(reference)


@pytest.fixture(scope="module")
def humans(reference):
    """Proportions (30, K) of held-out humans."""
    marks = np.stack([held_out_human(reference, i)[reference.landmarks] for i in range(30)])
    return evaluate.proportions(marks)


def test_proportions_ignore_where_and_how_big_a_face_is(reference):
    points = reference.vertices[reference.landmarks]
    features = evaluate.proportions(points)
    assert features.shape == (len(evaluate.PROPORTIONS),) and np.all(features > 0)
    assert np.allclose(evaluate.proportions(2.5 * points + [3.0, -1.0, 7.0]), features)


def test_population_norm_is_the_dataset_humans(reference, observer):
    from facecore.dataset import sample_humans

    faces = sample_humans(reference, 5)
    assert np.allclose(evaluate.population_landmarks(reference, 5), faces[:, reference.landmarks])
    assert np.all(observer.scale > 0) and np.all(np.isfinite(observer.mean))


@pytest.mark.parametrize("noise", [True, False], ids=["observer", "noise-free"])
def test_observer_picks_the_humans_themselves_far_above_chance(observer, humans, noise):
    judge = observer if noise else observer.without_noise()
    rates = evaluate.recognition_rates(judge, humans, humans[None], QUESTIONNAIRES, seed=1)
    print(
        f"humans themselves ({'with' if noise else 'without'} noise): {100 * rates.mean():.1f} ± {100 * rates.std():.1f} %"
    )
    assert rates.shape == (QUESTIONNAIRES, 1)
    assert rates.mean() > 0.8


@pytest.mark.parametrize("noise", [True, False], ids=["observer", "noise-free"])
def test_identical_candidates_give_chance(observer, humans, noise):
    judge = observer if noise else observer.without_noise()
    same = np.broadcast_to(humans[0], (2,) + humans.shape)
    rates = evaluate.recognition_rates(judge, humans, same, QUESTIONNAIRES, seed=2)
    trials = rates.size * len(humans)
    assert abs(rates.mean() - CHANCE) < chance_tolerance(trials), (rates.mean(), chance_tolerance(trials))


@pytest.fixture(scope="module")
def sweep(model, demo):
    humans = evaluate.held_out_humans(model, 10, textured=1)
    return evaluate.evaluate(
        model, humans, [demo[1]], thresholds=(0.0, 0.1, 0.3, 0.6, 1.0), questionnaires=QUESTIONNAIRES, seed=0
    )


def test_recognition_rises_as_t_falls_for_identity_engineering(sweep):
    rates = sweep.recognition_rate()[sweep.methods.index("ie")].mean(axis=0)
    print(
        "identity engineering, t = "
        + ", ".join(f"{t:g}: {100 * r:.1f} %" for t, r in zip(sweep.thresholds, rates))
    )
    trials = QUESTIONNAIRES * len(sweep.humans)
    assert np.all(np.diff(rates) <= chance_tolerance(trials))  # t ascends, so rates fall
    assert rates[0] - rates[-1] > 0.4
    distance = sweep.style_distance()[sweep.methods.index("ie")]
    assert np.all(np.diff(distance) < 0)


def test_at_t_1_every_method_gives_the_artistic_face_at_chance(sweep):
    assert sweep.thresholds[-1] == 1.0
    assert np.abs(sweep.geometry_distance[..., -1]).max() < 1e-9
    assert np.nanmax(sweep.texture_delta_e[..., -1]) < 0.1
    trials = QUESTIONNAIRES * len(sweep.humans)
    for method, rates in zip(sweep.methods, sweep.recognition_rate()[..., -1]):
        assert abs(rates.mean() - CHANCE) < chance_tolerance(trials), method


def test_texture_retention_is_measured_for_textured_humans_only(sweep):
    measured = np.isfinite(sweep.texture_delta_e)
    assert measured[:, :, 0].all() and not measured[:, :, 1:].any()
    assert sweep.textured_humans == 1
    assert np.all(sweep.texture_delta_e[:, 0, 0, 0] > sweep.texture_delta_e[:, 0, 0, -1])


def test_geometry_without_texture_is_the_textured_blend_geometry(model, demo, reference):
    # evaluate() blends untextured copies for the geometry (the texture's split is the costly part).
    human = evaluate.held_out_humans(model, 3, textured=1)[0]
    textured = facecore.IdentityBlend(model, human, demo[1])
    plain = facecore.IdentityBlend(
        model,
        facecore.Face(human.vertices, reference.faces, reference.uv),
        facecore.Face(demo[1].vertices, reference.faces, reference.uv),
    )
    assert "tex" in textured.spaces and "tex" not in plain.spaces
    for t in (0.05, 0.3):
        assert np.abs(textured.vertices_at(t) - plain.vertices_at(t)).max() < 1e-9


def test_equal_retention_meets_the_sweep_at_its_own_points(sweep):
    distance = sweep.style_distance()
    rates = sweep.recognition_rate()
    for m in range(len(sweep.methods)):
        levels = distance[m, 1:-1]
        equal = evaluate.equal_retention(sweep, levels)
        assert np.allclose(equal.recognition[m], rates[m, :, 1:-1])
        assert np.allclose(equal.thresholds[m], sweep.thresholds[1:-1])
    default = evaluate.equal_retention(sweep)
    assert len(default.levels) == evaluate.EQUAL_RETENTION_LEVELS
    assert default.levels.max() <= distance.max(axis=1).min() + 1e-12


def test_report_reads_back(sweep, tmp_path):
    paths = evaluate.write_report(sweep, tmp_path / "report", command="embody evaluate (test)")
    assert [p.name for p in paths] == list(evaluate.REPORT_NAMES)
    image = Image.open(paths[2])
    assert image.format == "PNG" and image.size[0] > 600
    data = json.loads(paths[0].read_text())
    assert set(data["sweep"]) == set(facecore.MODES) and data["command"] == "embody evaluate (test)"
    ie = data["sweep"]["ie"]
    m = sweep.methods.index("ie")
    assert [row["t"] for row in ie] == sweep.thresholds.tolist()
    assert ie[0]["recognition"]["mean"] == pytest.approx(sweep.recognition_rate()[m, :, 0].mean())
    assert ie[0]["texture_delta_e"] == pytest.approx(np.nanmean(sweep.texture_delta_e[m, :, :, 0]))
    assert data["humans_with_texture_measured"] == 1
    assert np.array(data["per_questionnaire"]["recognition"]).shape == sweep.recognition.shape
    rows = list(csv.DictReader(paths[1].open()))
    methods = len(sweep.methods)
    assert (
        len([r for r in rows if r["table"] == "sweep"]) == methods * len(sweep.thresholds) * 2
    )  # × t × (all, style)
    assert (
        len([r for r in rows if r["table"] == "equal_retention"]) == methods * evaluate.EQUAL_RETENTION_LEVELS
    )
    assert {r["table"] for r in rows} == {"sweep", "equal_retention"}  # no network table without the network
    assert list(rows[0]) == list(evaluate.CSV_COLUMNS) and all(r["network_distance"] == "" for r in rows)
    assert data["network_observer"] is None and not sweep.has_network and sweep.network_recognition is None
    first = next(r for r in rows if r["table"] == "sweep" and r["method"] == "ie" and r["style"] == "all")
    assert float(first["recognition_mean"]) == pytest.approx(ie[0]["recognition"]["mean"], abs=1e-6)
    assert float(first["texture_delta_e"]) == pytest.approx(ie[0]["texture_delta_e"], rel=1e-5)
    assert not list((tmp_path / "report").glob(".*.part"))


@pytest.mark.slow
def test_evaluate_command_writes_a_report(model_file, demo, tmp_path):
    facecore.save_obj(demo[1], tmp_path / "cartoon.obj")
    report = tmp_path / "report"
    result = run(
        "evaluate",
        "--humans",
        3,
        "--texture-humans",
        0,
        "--artistic",
        tmp_path / "cartoon.obj",
        "-t",
        1,
        0.3,
        0,
        "--questionnaires",
        10,
        "--model",
        model_file,
        "-o",
        report,
    )
    assert result.returncode == 0, result.stderr
    assert "wrote" in result.stdout
    assert Image.open(report / "evaluation.png").format == "PNG"
    data = json.loads((report / "evaluation.json").read_text())
    assert [row["t"] for row in data["sweep"]["linear"]] == [0.0, 0.3, 1.0]
    assert data["sweep"]["linear"][0]["texture_delta_e"] is None and data["questionnaires"] == 10
    assert data["command"].startswith("embody evaluate --humans 3")
    rows = list(csv.DictReader((report / "evaluation.csv").open()))
    assert {r["method"] for r in rows} == set(facecore.MODES)


@pytest.mark.parametrize(
    "args, fragments",
    [
        (["--humans", "0"], ["number of humans must be at least 3", "got 0"]),
        (["--humans", "5", "--texture-humans", "6"], ["textured humans"]),
        (["--questionnaires", "0"], ["questionnaires"]),
        (["-t", "0.5", "1.5"], ["threshold must be in [0, 1]"]),
        (["-t", "0.5"], ["at least two different thresholds"]),
        (["--artistic", "absent.obj"], ["absent.obj", "file not found"]),
    ],
)
def test_evaluate_bad_input_gives_one_line(tmp_path, capsys, args, fragments):
    from embody.cli import main

    args = [str(tmp_path / a) if a.endswith(".obj") else a for a in args]
    assert main(["evaluate", *args, "-o", str(tmp_path / "report")]) == 1
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("embody: error: "), lines
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


def test_evaluate_refuses_a_file_as_report_folder(tmp_path):
    (tmp_path / "report").write_text("")
    assert_one_line_error(run("evaluate", "-o", tmp_path / "report"), "report", "not a folder")


PINNED = Path(__file__).parent / "data" / "evaluation_pinned.csv"
PINNED_COLUMNS = ("geometry_distance", "texture_delta_e", "recognition_mean", "noiseless_mean")


@pytest.mark.slow
def test_a_small_evaluation_gives_the_pinned_numbers(model_file, tmp_path):
    """The evaluation is seeded, so a run gives the numbers pinned in tests/data (one style, the
    demo goblin mesh, registered: so registration is pinned too); and when a change
    to the pipeline moves them, this fails, as a reminder that the docs' numbers (docs/results.md,
    made by the commands shown there) must be made again. After such a change, pin the new
    numbers with ``EMBODY_PIN=1 pytest tests/test_evaluate.py -k pinned``."""
    from facecore.demo import demo_mesh_path

    report = tmp_path / "report"
    result = run(
        "evaluate", "--humans", 4, "--texture-humans", 1, "-t", 1, 0.8, 0.5, 0.2, 0,
        "--questionnaires", 20, "--artistic", demo_mesh_path("goblin"), "--model", model_file, "-o", report,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    with (report / "evaluation.csv").open() as stream:
        rows = [
            {key: row[key] for key in ("table", "method", "style", "t", *PINNED_COLUMNS)}
            for row in csv.DictReader(stream)
        ]
    if os.environ.get("EMBODY_PIN"):
        PINNED.parent.mkdir(exist_ok=True)
        with PINNED.open("w", newline="") as stream:
            writer = csv.DictWriter(stream, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
    with PINNED.open() as stream:
        pinned = list(csv.DictReader(stream))
    assert [(r["table"], r["method"], r["style"]) for r in rows] == [
        (r["table"], r["method"], r["style"]) for r in pinned
    ]

    def values(table, key):
        return np.array([float(r[key]) if r[key] else np.nan for r in table])

    np.testing.assert_allclose(values(rows, "t"), values(pinned, "t"), rtol=1e-4, atol=1e-6)
    for key in PINNED_COLUMNS:
        # A seeded trial near a tie may flip on another CPU (1.25 points of a style's mean); distances
        # move continuously, so they are what a change of the pipeline shows in first.
        tolerance = {"atol": 0.03} if "mean" in key else {"rtol": 1e-3, "atol": 1e-6}
        np.testing.assert_allclose(values(rows, key), values(pinned, key), err_msg=key, **tolerance)
