import numpy as np
import pytest
from conftest import diagonal

import facecore
from facecore.blend import DEFAULT_MODE, MODES, IdentityBlend, normalised_scores
from facecore.errors import ParameterError, TopologyError
from facecore.gradients import GeometryFeatures
from facecore.imprint import imprint_gains


@pytest.fixture(scope="module")
def blend(model, demo):
    human, artistic = demo
    return IdentityBlend(model, human, artistic, mode="ie")


@pytest.fixture(scope="module")
def imprint(model, demo):
    return IdentityBlend(model, *demo)


def test_the_default_mode_is_the_imprint_and_listed_first(imprint):
    assert DEFAULT_MODE == facecore.DEFAULT_MODE == imprint.mode == MODES[0] == "imprint"
    assert set(MODES) == {"imprint", "ie", "linear", "transfer"}


@pytest.mark.parametrize("mode", MODES)
def test_every_mode_gives_the_artistic_face_at_threshold_one(model, demo, mode):
    _, artistic = demo
    result = IdentityBlend(model, *demo, mode=mode).at(1.0)
    assert np.abs(result.vertices - artistic.vertices).max() <= 1e-6 * diagonal(artistic.vertices)


def test_threshold_one_returns_the_artistic_face(blend, demo):
    _, artistic = demo
    result = blend.at(1.0)
    assert np.abs(result.vertices - artistic.vertices).max() <= 1e-6 * diagonal(artistic.vertices)
    assert np.array_equal(result.faces, artistic.faces)
    assert blend.selection(1.0).transferred == {"logR": 0, "S": 0, "tex": 0}


def test_threshold_zero_with_the_same_face_returns_it(model, demo):
    _, artistic = demo
    same = IdentityBlend(model, artistic, artistic, mode="ie")
    assert np.abs(same.at(0.0).vertices - artistic.vertices).max() <= 1e-6 * diagonal(artistic.vertices)


def test_threshold_zero_takes_every_coefficient_from_the_human(blend):
    assert blend.selection(0.0).transferred == {"logR": 99, "S": 99, "tex": 99}


def test_lowering_t_only_adds_coefficients_and_moves_toward_the_human(blend, model):
    previous_taken = set()
    distances = []
    human_projection = {name: blend.coefficients[name][0] for name in ("logR", "S")}
    for t in np.linspace(1.0, 0.0, 41):
        taken = set(np.flatnonzero(blend.scores > t))
        assert previous_taken <= taken
        previous_taken = taken
        features = blend.features_at(t)
        distance = sum(
            np.linalg.norm(model.spaces[name].project(features.space(name)) - human_projection[name])
            for name in human_projection
        )
        distances.append(distance)
    assert np.all(np.diff(distances) <= 1e-9)
    assert distances[-1] < 1e-6 * distances[0]


def test_incremental_update_equals_full_recomputation(blend, demo):
    rng = np.random.default_rng(11)
    scale = diagonal(demo[1].vertices)
    for t in np.concatenate([np.linspace(1, 0, 30), rng.uniform(0, 1, 30), [0.0, 1.0, 0.37]]):
        incremental = blend.features_at(t)
        full = blend.full_features(t)
        assert np.abs(incremental.log_rotation - full.log_rotation).max() <= 1e-9
        assert np.abs(incremental.stretch - full.stretch).max() <= 1e-9
        vertices = blend.vertices_at(t)
        direct = blend.model.reconstruct(full, blend.centroid)
        assert np.abs(vertices - direct).max() <= 1e-6 * scale


def test_result_keeps_the_artistic_residue(blend, model, demo):
    _, _artistic = demo
    residue = model.spaces["S"].residual(blend.artistic_features.space("S"))
    result = blend.features_at(0.0)
    assert np.allclose(model.spaces["S"].residual(result.space("S")), residue, atol=1e-6)


def test_scores_are_normalised_per_space():
    scores = normalised_scores(np.array([1.0, -3.0, 0.5]), np.array([1.0, 1.0, 0.25]))
    assert np.allclose(scores, [1 / 9, 1.0, 1 / 9])
    assert np.array_equal(normalised_scores(np.zeros(3), np.ones(3)), np.zeros(3))


def test_linear_mode_ends_are_the_two_inputs(model, demo):
    human, artistic = demo
    linear = IdentityBlend(model, human, artistic, mode="linear")
    assert np.abs(linear.at(1.0).vertices - artistic.vertices).max() <= 1e-6 * diagonal(artistic.vertices)
    assert np.abs(
        linear.at(0.0).vertices - (human.vertices - human.vertices.mean(0) + artistic.vertices.mean(0))
    ).max() <= 1e-6 * diagonal(human.vertices)


def test_transfer_mode_with_the_average_human_gives_the_artistic_face(model, demo, reference):
    _, artistic = demo
    average = facecore.Face(model.average, reference.faces, reference.uv)
    transfer = IdentityBlend(model, average, artistic, mode="transfer")
    for t in (0.0, 0.5, 1.0):
        assert np.abs(transfer.at(t).vertices - artistic.vertices).max() <= 1e-6 * diagonal(artistic.vertices)


def test_transfer_mode_applies_the_human_change_on_the_artistic_face(model, demo):
    human, artistic = demo
    transfer = IdentityBlend(model, human, artistic, mode="transfer")
    moved = transfer.at(0.0).vertices
    assert np.abs(moved - artistic.vertices).max() > 0.1
    expected = GeometryFeatures.of_gradients(
        transfer.human_features.gradients() @ transfer.artistic_features.gradients()
    )
    assert np.allclose(moved, model.reconstruct(expected, transfer.centroid), atol=1e-9)


def test_imprint_gains_are_highest_on_the_inner_face(model, reference):
    gains = imprint_gains(reference, model.average)
    assert gains.shape == (reference.n_faces,) and gains.min() >= 1.0
    centres = model.average[reference.faces].mean(axis=1)
    nose_tip, chin = model.average[reference.landmarks[30]], model.average[reference.landmarks[8]]
    assert gains[np.argmin(np.linalg.norm(centres - nose_tip, axis=1))] > 10.0
    assert gains[np.argmin(np.linalg.norm(centres - chin, axis=1))] < 2.0
    areas = model.rest.areas
    assert areas[gains < 1.1].sum() > 0.5 * areas.sum()  # the head outside the features


def test_imprint_kernel_composes_the_scaled_human_change_onto_the_humanised_artistic_gradient(imprint, model):
    from facecore.imprint import humanise_share

    style, human = imprint.style.imprint, model.identity_features(imprint.human.vertices)
    identity = np.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0])
    artistic = imprint.artistic_features
    humanised = GeometryFeatures(
        artistic.log_rotation - style.span_rotation, artistic.stretch - style.span_stretch
    )
    out = np.empty((model.reference.n_faces, 3, 3))
    for t in (1.0, 0.93, 0.7, 0.0):
        a = np.minimum(1.0, (1 - t) * style.gains)[:, None]
        scaled = GeometryFeatures(a * human.log_rotation, identity + a * (human.stretch - identity))
        base = artistic.gradients() + humanise_share(t) * a[:, :, None] * (
            humanised.gradients() - artistic.gradients()
        )
        assert np.allclose(imprint._imprint.gradients(t, out), scaled.gradients() @ base, atol=1e-12)


def test_imprint_humanising_share_grows_as_t_falls():
    """The share of the artistic face's part in the human space given up: HUMANISE_SHARE as t
    leaves 1, HUMANISE_SHARE_AT_ZERO at t = 0, never falling as t falls (so the share times a
    stays monotonic in t); with a larger share at 0 it grows."""
    from facecore.imprint import HUMANISE_SHARE, HUMANISE_SHARE_AT_ZERO, humanise_share

    assert humanise_share(1.0) == HUMANISE_SHARE
    assert humanise_share(0.0) == HUMANISE_SHARE_AT_ZERO >= HUMANISE_SHARE
    ts = np.linspace(1.0, 0.0, 41)
    assert np.all(np.diff([humanise_share(t) for t in ts]) >= 0)
    growing = np.array([humanise_share(t, 0.5, 1.0, 2.0) for t in ts])
    assert growing[0] == 0.5 and growing[-1] == 1.0 and np.all(np.diff(growing) > 0)
    assert humanise_share(0.9, 0.5, 1.0, 2.0) < 0.51  # small changes keep the half share


def test_imprint_gives_up_only_the_artistic_part_in_the_human_space(imprint, model):
    """At b = 1 the artistic face keeps its residue and takes the human space's mean."""
    style = imprint.style.imprint
    for name, span in (("logR", style.span_rotation), ("S", style.span_stretch)):
        space = model.spaces[name]
        artistic = imprint.artistic_features.space(name)
        humanised = artistic - span.ravel()
        assert np.abs(space.project(humanised)).max() < 1e-3 * np.abs(space.project(artistic)).max()
        assert np.allclose(space.residual(humanised), space.residual(artistic), atol=1e-6)


def test_imprint_moves_monotonically_toward_the_human_inner_face_first(imprint, model, reference, demo):
    _, artistic = demo
    full = imprint.vertices_at(0.0)
    inner = np.unique(reference.faces[imprint.style.imprint.gains > 5.0])
    towards, away, inner_share = [], [], []
    for t in np.linspace(1.0, 0.0, 21):
        vertices = imprint.vertices_at(t)
        towards.append(np.linalg.norm(vertices - full, axis=1).mean())
        away.append(np.linalg.norm(vertices - artistic.vertices, axis=1).mean())
        moved = np.linalg.norm(vertices - artistic.vertices, axis=1)
        inner_share.append(
            moved[inner].mean() / max(np.linalg.norm(full - artistic.vertices, axis=1)[inner].mean(), 1e-12)
        )
    assert np.all(np.diff(towards) < 0) and np.all(np.diff(away) > 0)
    # At t = 0.9 the inner face has moved most of its way (0.69), the face as a whole far less (0.39).
    assert inner_share[2] > 0.6 and inner_share[2] > 1.5 * (away[2] / away[-1])


def test_imprint_keeps_the_artistic_residue_where_linear_interpolation_replaces_it(model, demo):
    """The imprint composes onto the artistic face and gives up only its part in the human space;
    what changes its residue is the human's own deformation outside the space and the solve. With
    the default model, at t = 0, the share of the residue's norm changed after the solve is (S,
    log R): imprint 0.43, 0.68; identity engineering 0.26, 0.61; transfer 0.59, 0.63; linear
    interpolation, which replaces it, 1.06, 1.11."""
    changed = {}
    for mode in ("imprint", "linear"):
        blend = IdentityBlend(model, *demo, mode=mode)
        result = model.features(blend.vertices_at(0.0))
        changed[mode] = {}
        for name, space in model.spaces.items():
            residue = space.residual(blend.artistic_features.space(name))
            changed[mode][name] = np.linalg.norm(
                space.residual(result.space(name)) - residue
            ) / np.linalg.norm(residue)
    for name in model.spaces:
        assert changed["imprint"][name] < 0.8 * changed["linear"][name]


def test_imprint_texture_is_the_human_tone_change_scaled(model, demo):
    blend = IdentityBlend(model, *demo)
    full = blend.texture_change_at(0.0).copy()
    assert np.allclose(blend.texture_change_at(0.25), 0.75 * full)
    assert not blend.texture_change_at(1.0).any()


@pytest.mark.parametrize("t", [-0.01, 1.01, float("nan"), "half"])
def test_threshold_outside_range_is_refused(blend, t):
    with pytest.raises(ParameterError, match="threshold"):
        blend.at(t)


def test_unknown_mode_and_wrong_topology_are_refused(model, demo, reference):
    with pytest.raises(ParameterError, match="mode"):
        IdentityBlend(model, *demo, mode="cubic")
    other = facecore.Face(reference.vertices[:100], reference.faces[:50], name="tiny.obj")
    with pytest.raises(TopologyError, match="tiny.obj.*registration"):
        IdentityBlend(model, other, demo[1])


def test_timings_cover_every_stage(blend):
    blend.at(0.3)
    assert set(blend.timings) == {"selection", "pca", "rotations", "rhs", "solve", "texture"}
    assert all(seconds >= 0 for seconds in blend.timings.values())


def test_every_mode_describes_what_it_takes(model, demo, blend, imprint):
    assert blend.describe(0.0) == "transferred: logR 99/99, S 99/99, tex 99/99"
    assert imprint.describe(1.0) == "human's change taken: inner face 0 %, outline 0 %"
    assert imprint.describe(0.95) == "human's change taken: inner face 55 %, outline 5 %"
    assert (
        IdentityBlend(model, *demo, mode="linear").describe(0.25)
        == "linear interpolation: 75 % of the way to the human"
    )
