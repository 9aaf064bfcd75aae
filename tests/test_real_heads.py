"""Heads made by other people (``tests/heads``): game creatures, Suzanne, pandas, scanned and game
humans, in their own units, axes, topology (low-poly, split at UV seams) and materials."""

import numpy as np
import pytest
from real_heads import CREATURES, HEADS, likeness, seam_crack, turned_triangles

import facecore
from facecore import evaluate

pytestmark = [
    pytest.mark.skipif(not HEADS, reason="the real test heads are not in tests/heads"),
    pytest.mark.slow,
]


def test_every_head_registers_without_folds_in_its_own_units(registered):
    for name, (_face, registration) in registered.items():
        assert registration.face.vertices.shape == (9409, 3), name
        assert registration.relative_distance < 0.01, name
        # The canonical face is at the reference's size whatever the file's units.
        span = np.ptp(registration.face.vertices, axis=0)
        assert 10.0 < span.max() < 60.0, (name, span, registration.frame.describe())


@pytest.mark.parametrize("name", HEADS)
def test_a_head_as_the_artistic_face(name, registered, model, held_out):
    face, registration = registered[name]
    blend = facecore.IdentityBlend(model, held_out, registration)
    assert np.abs(blend.at(1.0).vertices - face.vertices).max() <= 1e-9 * face.diagonal, (
        "t = 1 is the artist's mesh"
    )
    for t in (0.5, 0.0):
        result = blend.at(t)
        assert result.faces is face.faces and result.uv is face.uv
        assert (result.texture is None) == (face.texture is None)
        turned = turned_triangles(face, result.vertices)
        assert turned <= max(2, 0.005 * len(face.faces)), (name, t, turned)
        assert seam_crack(face, result.vertices) < 1e-9, (name, t)
        size = np.linalg.norm(np.ptp(result.vertices, axis=0)) / face.diagonal
        assert 0.8 < size < 1.25, (name, t, size)


@pytest.mark.slow
@pytest.mark.parametrize("name", CREATURES)
def test_the_person_is_recognisable_in_the_creature(name, registered, model):
    """At t = 0 the observer of ``embody evaluate`` picks the right human among three in at
    least 80 % of the trials, while the results stay nearer the creature than the human: on
    average, and for at least 80 % of the humans (``tools/measure_heads.py`` finds 26 of 30 for
    the helmeted snout, whose face is mostly mask, and 29–30 for the others)."""
    if name not in registered:
        pytest.skip(f"{name} is not in tests/heads")
    _, registration = registered[name]
    rates, to_creature, to_human = likeness(model, registration, evaluate.held_out_humans(model, 20))
    print(f"{name}: recognised in {100 * rates.mean():.1f} ± {100 * rates.std():.1f} % of the trials")
    assert rates.mean() >= 0.8
    assert to_creature.mean() < to_human.mean()
    assert (to_creature < to_human).mean() >= 0.8


def render(face, frame, size=(320, 320)):
    import pyvista as pv

    from embody.render import add_face

    plotter = pv.Plotter(off_screen=True, window_size=size)
    try:
        plotter.set_background("black")
        add_face(plotter, face.with_vertices(frame.to_canonical(face.vertices)))
        plotter.view_xy()
        plotter.enable_parallel_projection()
        return plotter.screenshot(return_img=True).astype(np.float64)
    finally:
        plotter.close()


@pytest.mark.parametrize(
    "name", [n for n in HEADS if n in ("frankie", "panda3d_panda_classic", "menpo3d_james", "lugaru_wolf")]
)
def test_colours_survive_the_blend_and_the_export(name, registered, model, held_out, tmp_path):
    """Load → blend at t = 1 → export → load: renders the same as the input (mean per-pixel
    difference at most 2/255), textures and materials kept."""
    face, registration = registered[name]
    assert face.texture is not None, f"{name} lost its texture on load"
    result = facecore.IdentityBlend(model, held_out, registration).at(1.0)
    facecore.save_obj(result, tmp_path / "out.obj")
    again = facecore.load_face(tmp_path / "out.obj")
    before, after = render(face, registration.frame), render(again, registration.frame)
    assert (before.max(axis=2) > 0).mean() > 0.1, "the head is in view"
    assert np.abs(before - after).mean() <= 2.0, np.abs(before - after).mean()
