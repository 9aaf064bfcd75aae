import itertools

import numpy as np
import pytest
from skimage.color import hsv2rgb, rgb2hsv

import facecore
from facecore.blend import IdentityBlend
from facecore.dataset import HELD_OUT_SEED_BASE, held_out_human
from facecore.errors import ParameterError
from facecore.skin import skin_colours, skin_texture, texture_seed
from facecore.texture import (
    FixedHueSynthesis,
    GradientDomain,
    blend_hue,
    fit_texture_space,
    hue_coefficients,
    to_hsv,
)
from facecore.uvlayout import TexelMap, downsample, full_map, upsample


@pytest.fixture(scope="module")
def small_space(reference):
    """A texture space of 30 generated skins at 64², with its gradient-domain PCA kept."""
    work_map = TexelMap.of(reference.uv, reference.faces, 64)
    faces = reference.identity_shapes(np.random.default_rng(8).standard_normal((30, 100)))
    tones = []
    for index, vertices in enumerate(faces):
        colours, _ = skin_colours(vertices, reference.landmarks, work_map, (1, index))
        tones.append(rgb2hsv(colours[:, None, :])[:, 0, 1:].T)
    tones = np.array(tones, np.float32)
    space, gradient_space, domain = fit_texture_space(tones, work_map, 29)
    return space, gradient_space, domain, tones


def test_layout_covers_the_uv_tile_and_interpolates_exactly(reference):
    layout = TexelMap.of(reference.uv, reference.faces, 128)
    assert 0.9 < layout.mask.mean() < 1.0
    assert np.allclose(layout.bary.sum(axis=1), 1.0) and (layout.bary >= -1e-9).all()
    texel_uv = layout.interpolate(reference.uv)
    rows, cols = np.divmod(layout.texels, layout.size)
    assert np.allclose(texel_uv[:, 0], (cols + 0.5) / layout.size, atol=1e-9)
    assert np.allclose(texel_uv[:, 1], 1 - (rows + 0.5) / layout.size, atol=1e-9)


def test_fixed_hue_formula_is_hsv_to_rgb():
    hsv = np.random.default_rng(0).random((64, 64, 3))
    expected = hsv2rgb(hsv)
    formula = hsv[..., 2:3] * (1 - hsv[..., 1:2] * hue_coefficients(hsv[..., 0]))
    assert np.allclose(formula, expected, atol=1e-6)


def test_hue_coefficients_equal_the_float32_formula_at_every_hue():
    hue = np.concatenate(
        [np.random.default_rng(2).random(99_995), [0.0, 1 / 6, 0.5, np.nextafter(1, 0), 1.0, -0.25, 1.75]]
    )
    hue = hue.astype(np.float32)
    m = np.mod(np.array([5.0, 3.0, 1.0], np.float32) + hue[:, None] * np.float32(6.0), np.float32(6.0))
    expected = np.clip(np.minimum(m, np.float32(4.0) - m), np.float32(0.0), np.float32(1.0))
    got = hue_coefficients(hue.reshape(-1, 7))
    assert got.dtype == np.float32 and got.shape == (len(hue) // 7, 7, 3)
    assert np.array_equal(got.reshape(-1, 3), expected)


def test_synthesis_without_change_reproduces_the_texture(reference):
    rgb = np.random.default_rng(1).integers(0, 256, (128, 128, 3), dtype=np.uint8)
    hsv = to_hsv(rgb)
    work = TexelMap.of(reference.uv, reference.faces, 32)
    synthesis = FixedHueSynthesis(hsv[..., 1], hsv[..., 2], hsv[..., 0], work)
    out = synthesis(np.zeros((2, work.count)), np.empty_like(rgb))
    assert np.abs(out.astype(int) - rgb).max() <= 1


def test_synthesis_is_the_fixed_hue_formula_on_the_upsampled_change(reference, demo):
    work = TexelMap.of(reference.uv, reference.faces, 256)
    hsv = to_hsv(demo[1].texture)
    change = np.random.default_rng(4).normal(0.0, 0.05, (2, work.count))
    out = FixedHueSynthesis(hsv[..., 1], hsv[..., 2], hsv[..., 0], work)(
        change, np.empty((1024, 1024, 3), np.uint8)
    )
    delta = [upsample(work.to_image(channel.astype(np.float32))) for channel in change]
    saturation = np.clip(hsv[..., 1] + delta[0], 0, 1)[..., None]
    value = np.clip(hsv[..., 2] + delta[1], 0, 1)[..., None]
    expected = np.round(255 * value * (1 - saturation * hue_coefficients(hsv[..., 0])))
    difference = np.abs(out - expected)
    print(f"synthesis against the float64 formula: {100 * (difference > 0).mean():.2f} % of bytes off by one")
    assert difference.max() <= 1 and (difference > 0).mean() < 0.01


def test_hue_moves_the_shorter_way_by_the_square_of_the_amount():
    assert np.isclose(blend_hue(np.array(0.9), np.array(0.1), 1.0), 0.1)
    assert np.isclose(blend_hue(np.array(0.9), np.array(0.1), 0.5), 0.95)
    assert np.isclose(blend_hue(np.array(0.2), np.array(0.4), 0.0), 0.2)


def test_poisson_integration_inverts_the_gradient(reference):
    layout = TexelMap.of(reference.uv, reference.faces, 64)
    domain = GradientDomain(layout)
    rows, cols = np.divmod(layout.texels, layout.size)
    field = np.sin(rows / 9.0) + 0.01 * cols
    rebuilt = domain.integrate(domain.gradients(field)[:, None])[:, 0]
    assert np.abs((rebuilt - rebuilt.mean()) - (field - field.mean())).max() < 1e-4


def test_precomputed_basis_equals_direct_poisson_of_the_blended_field(small_space):
    space, gradient_space, domain, tones = small_space
    human, artistic = tones[0] + 0.02, tones[1]
    edges = domain.n_edges

    def gradient_features(tone):
        return np.concatenate([domain.gradients(tone[c] - space.average[c]) for c in (0, 1)])

    v_h, v_c = space.project(human), space.project(artistic)
    assert np.allclose(v_h, gradient_space.project(gradient_features(human)), atol=1e-4)
    chosen = np.argsort(-(v_h**2 / space.eigenvalues))[:7]
    blended = gradient_features(artistic) + (v_h - v_c)[chosen] @ gradient_space.basis[chosen].astype(
        np.float64
    )
    direct = np.stack([domain.integrate(blended[c * edges : (c + 1) * edges, None])[:, 0] for c in (0, 1)])
    direct -= np.stack(
        [
            domain.integrate(gradient_features(artistic)[c * edges : (c + 1) * edges, None])[:, 0]
            for c in (0, 1)
        ]
    )
    precomputed = np.einsum("k,kcm->cm", (v_h - v_c)[chosen], space.images[chosen].astype(np.float64))
    assert np.abs(direct - precomputed).max() <= 1 / 255


def test_dataset_textures_have_real_variety(model):
    eigenvalues = model.texture.eigenvalues
    share = eigenvalues[:10].sum() / eigenvalues.sum()
    print(f"first 10 texture components carry {100 * share:.1f} % of the variance")
    assert share < 0.95
    assert np.isfinite(model.texture.images).all()


@pytest.fixture(scope="module")
def textured_pair(model, demo):
    return IdentityBlend(model, *demo)


def test_threshold_one_gives_the_artistic_texture(textured_pair, demo):
    mask = full_map().mask
    texture = textured_pair.at(1.0).texture
    assert texture.shape == (1024, 1024, 3) and texture.dtype == np.uint8
    assert np.abs(texture.astype(int) - demo[1].texture.astype(int))[mask].max() <= 1


def test_hue_stays_the_artistic_hue_at_every_threshold(textured_pair, demo):
    mask = full_map().mask
    artistic = to_hsv(demo[1].texture)
    for t in (0.8, 0.4, 0.1, 0.0):
        result = to_hsv(textured_pair.texture_at(t))
        visible = mask & (result[..., 1] > 0.15) & (result[..., 2] > 0.15) & (artistic[..., 1] > 0.15)
        difference = np.abs(((result[..., 0] - artistic[..., 0]) + 0.5) % 1.0 - 0.5)[visible]
        assert visible.mean() > 0.5
        assert np.percentile(difference, 99) < 0.02, t


def test_texture_changes_toward_the_human_as_t_falls(textured_pair, demo):
    human_value = downsample(to_hsv(demo[0].texture)[..., 2], 256)
    changes = [np.abs(textured_pair.texture_change_at(t)).mean() for t in (1.0, 0.5, 0.2, 0.0)]
    assert changes[0] == 0 and all(a <= b + 1e-12 for a, b in itertools.pairwise(changes)) and changes[-1] > 0
    assert np.isfinite(human_value).all()


def test_human_hue_amount_moves_the_hue(model, demo):
    blend = IdentityBlend(model, *demo, human_hue=1.0)
    mask = full_map().mask
    human = to_hsv(demo[0].texture)
    result = to_hsv(blend.texture_at(0.0))
    visible = mask & (result[..., 1] > 0.2) & (result[..., 2] > 0.2) & (human[..., 1] > 0.2)
    difference = np.abs(((result[..., 0] - human[..., 0]) + 0.5) % 1.0 - 0.5)[visible]
    assert np.median(difference) < 0.02
    with pytest.raises(ParameterError):
        blend.set_human_hue(1.5)


@pytest.mark.slow
def test_held_out_texture_is_captured_by_its_projection(model, reference):
    space = model.texture
    layout = full_map()
    errors_full, errors_work = [], []
    for index in range(3):
        vertices = held_out_human(reference, index)
        texture, _ = skin_texture(
            vertices, reference.landmarks, layout, texture_seed(index, HELD_OUT_SEED_BASE)
        )
        split = space.split(texture)
        coefficients = space.project(split.tone)
        change = np.einsum("k,kcm->cm", coefficients, space.images.astype(np.float64))
        value = space.average[1] + change[1]
        truth = split.tone[1]
        value += (truth - value).mean()
        errors_work.append(np.abs(value - truth).mean())
        errors_full.append(
            np.abs(upsample(space.tone_image(value[None])[0]) - split.value)[layout.mask].mean()
        )
    print(
        f"held-out V error from projection: {255 * np.mean(errors_work):.2f}/255 at {space.resolution}², "
        f"{255 * np.mean(errors_full):.2f}/255 at 1024² (mean abs, {model.n_faces}-face model)"
    )
    assert np.mean(errors_work) <= 3 / 255
    assert np.mean(errors_full) <= 5 / 255


def test_generated_textures_are_valid_srgb_and_deterministic(reference):
    layout = TexelMap.of(reference.uv, reference.faces, 128)
    first, _traits = skin_texture(reference.vertices, reference.landmarks, layout, (5, 5))
    again, _ = skin_texture(reference.vertices, reference.landmarks, layout, (5, 5))
    other, _ = skin_texture(reference.vertices, reference.landmarks, layout, (5, 6))
    assert first.dtype == np.uint8 and first.shape == (128, 128, 3)
    assert np.array_equal(first, again) and not np.array_equal(first, other)
    assert first[~layout.mask].min() > 0  # padded with skin, not black


def test_untextured_faces_keep_a_flat_colour(model, demo, tmp_path):
    plain = [facecore.Face(face.vertices, face.faces, face.uv, name=face.name) for face in demo]
    blend = IdentityBlend(model, *plain)
    assert blend.spaces == ("logR", "S")
    result = blend.at(0.3)
    assert result.texture is None
    written = facecore.save_obj(result, tmp_path / "plain.obj")
    assert [p.suffix for p in written] == [".obj"]
    human_only = IdentityBlend(model, demo[0], plain[1])
    assert human_only.at(0.0).texture is None


def test_vertex_coloured_faces_take_part_in_the_texture_space(model, demo, reference):
    human, artistic = demo
    layout = full_map()
    colours = np.tile(np.array([150, 110, 90], np.uint8), (len(human.vertices), 1))
    brow = np.linalg.norm(human.vertices - human.vertices[reference.landmarks[19]], axis=1) < 1.0
    colours[brow] = (40, 30, 25)
    coloured = facecore.Face(human.vertices, human.faces, vertex_colors=colours, name="coloured")
    blend = IdentityBlend(model, coloured, artistic)
    assert blend.spaces == ("logR", "S", "tex")
    texture = blend.texture_at(0.0)
    assert texture.shape == (1024, 1024, 3)
    assert not np.array_equal(texture[layout.mask], demo[1].texture[layout.mask])


def test_hsv_kernel_matches_scikit_image(demo):
    from skimage.color import rgb2hsv

    from facecore.texture import to_hsv

    rng = np.random.default_rng(5)
    for image in (
        demo[1].texture[..., :3],
        rng.integers(0, 256, (64, 64, 3)).astype(np.uint8),
        np.full((4, 4, 3), 128, np.uint8),
        np.zeros((2, 2, 3), np.uint8),
    ):
        expected, got = rgb2hsv(image).astype(np.float32), to_hsv(image)
        assert got.dtype == np.float32 and got.shape == image.shape
        assert np.array_equal(expected, got)
