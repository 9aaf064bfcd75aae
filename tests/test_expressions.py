"""Expressions: the ICT shapes transferred onto results, their closure and folds, ARKit's names, GLB."""

import logging
from pathlib import Path

import numpy as np
import pygltflib
import pytest
import trimesh
from real_heads import HEADS
from test_cli import assert_one_line_error, run
from test_gltf import validate

import facecore
from facecore.arkit import ARKIT_NAMES, VISEME_NAMES, VISEMES, arkit_targets
from facecore.demo import demo_mesh_path
from facecore.expressions import (
    CLOSING,
    character_targets,
    creases,
    expression_shapes,
    expressions_at,
    folded,
    margins,
    transfer_for,
)

LID_CLOSED = 0.15  # the bound: at eyeBlink = 1 the lid gap is at most 15 % of the open gap
OWN_CROSSING = 0.01  # on an artist's own mesh too, through at most 1 % of the opening


@pytest.fixture(scope="module")
def transfer(model):
    return transfer_for(model)


@pytest.fixture(scope="module")
def cartoon_blend(model, held_out, demo):
    return facecore.IdentityBlend(model, held_out, demo[1])


def assert_closes(expressions, name):
    assert len(expressions.closure) == 3, name
    for closure in expressions.closure:
        assert closure.closable, (name, closure)
        assert closure.ratio <= LID_CLOSED, (name, closure)
        # Neither margin goes through the other by more than a hundredth of the opening.
        assert closure.crossing <= 0.01 * closure.open_gap, (name, closure)


def assert_closes_without_folds(expressions, name):
    assert_closes(expressions, name)
    assert expressions.turned.sum() == 0, (name, dict(zip(expressions.names, expressions.turned)))


def test_the_transfer_gives_the_kit_its_own_shapes_back(transfer, reference):
    names, shapes = expression_shapes()
    expressions = transfer.transfer(reference.vertices, unfold=False)
    for k, name in enumerate(names):
        if name in CLOSING:
            continue  # solved again with the margins shut, where the kit leaves them ajar
        assert np.abs(expressions.deltas[k] - shapes[k]).max() < 1e-4, name  # cm: a micrometre


def test_eyes_and_lips_close_on_the_cartoon_where_copied_shapes_leave_them_open(
    transfer, cartoon_blend, reference
):
    names, shapes = expression_shapes()
    vertices = cartoon_blend.vertices_at(0.5)
    expressions = transfer.transfer(vertices)
    assert_closes_without_folds(expressions, "demo cartoon")
    # Copying the kit's displacements onto the cartoon's bigger eyes leaves them half open.
    for margin in margins():
        if margin.name == "lips":
            continue
        shape = names.index("eyeBlink_L" if margin.name == "eye_left" else "eyeBlink_R")
        opened = np.abs(margin.gap(vertices)).mean()
        copied = np.abs(margin.gap(vertices + shapes[shape])).mean()
        transferred = np.abs(margin.gap(vertices + expressions.deltas[shape])).mean()
        assert copied > 2 * LID_CLOSED * opened and transferred < LID_CLOSED * opened, margin.name
    # ARKit's mouthClose closes the lips only with the jaw open; alone it pushes them through.
    jaw, close = names.index("jawOpen"), names.index("mouthClose")
    lips = next(margin for margin in margins() if margin.name == "lips")
    assert np.abs(lips.gap(vertices + expressions.deltas[jaw])).mean() > 5 * np.abs(lips.gap(vertices)).mean()
    together = lips.gap(vertices + expressions.deltas[jaw] + expressions.deltas[close])
    assert np.abs(together).mean() < 0.05 * np.abs(lips.gap(vertices + expressions.deltas[jaw])).mean()


def test_shapes_are_shaped_to_the_face_and_leave_the_rest_still(transfer, cartoon_blend):
    names, shapes = expression_shapes()
    vertices = cartoon_blend.vertices_at(1.0)
    expressions = transfer.transfer(vertices)
    smile = names.index("mouthSmile_L")
    # Deformation transfer, not a copy: the cartoon's smile differs from the kit's...
    assert np.abs(expressions.deltas[smile] - shapes[smile]).max() > 0.05
    # ...and still moves only what the kit's smile moves.
    still = np.abs(shapes[smile]).max(axis=1) < 1e-6
    assert np.abs(expressions.deltas[smile][still]).max() < 0.1 * np.abs(expressions.deltas[smile]).max()
    assert np.linalg.norm(expressions.deltas[names.index("jawOpen")], axis=1).max() > 2.0  # cm


@pytest.mark.slow
def test_an_own_mesh_gets_the_shapes_on_its_own_vertices(model, held_out, own_cartoon):
    face, registration, _ = own_cartoon
    blend = facecore.IdentityBlend(model, held_out, registration)
    expressions = expressions_at(blend, 0.5)
    assert expressions.deltas.shape == (len(expressions.names), len(face.vertices), 3)
    assert expressions.turned.sum() == 0, dict(zip(expressions.names, expressions.turned))
    vertices = blend.own_mesh.frame.to_canonical(blend.own_vertices_at(0.5))
    posed = vertices[None] + expressions.deltas
    posed[expressions.names.index("mouthClose")] += expressions.delta("jawOpen")  # as ARKit uses it
    ignore = creases(vertices, face.faces)
    assert not (folded(posed, face.faces) & ~ignore).any()
    # The eyeballs are rigid parts: a blink moves each as one, if at all.
    blink = expressions.delta("eyeBlink_L")
    parts = blend.own_mesh.part_of[blend.own_mesh.welded]
    for part in np.unique(parts[parts >= 0]):
        moved = blink[parts == part]
        assert np.abs(moved - moved[0]).max() < 1e-9
    # The cartoon head has openings of its own: its own lids and lips shut, not only the registered ones.
    assert [c.opening for c in expressions.closure] == ["eye_right", "eye_left", "lips"]
    for closure in expressions.closure:
        assert closure.closable and closure.ratio <= LID_CLOSED, closure
        assert closure.crossing <= OWN_CROSSING * closure.open_gap, closure
    assert all(c.ratio <= LID_CLOSED for c in expressions.registered_closure)


def test_a_face_without_eye_or_mouth_openings_still_gets_expressions(transfer, cartoon_blend, caplog):
    vertices = np.array(cartoon_blend.vertices_at(1.0), copy=True)
    for margin in margins()[:2]:
        # Shut the eyes: each upper-margin vertex onto its paired lower point.
        lower = (
            vertices[margin.lower[:, 0]] * margin.weights[:, :1]
            + vertices[margin.lower[:, 1]] * margin.weights[:, 1:]
        )
        vertices[margin.upper] = lower
    shut = cartoon_blend.artistic.with_vertices(vertices)
    blend = facecore.IdentityBlend(cartoon_blend.model, cartoon_blend.human, shut)
    with caplog.at_level(logging.INFO, logger="facecore.expressions"):
        expressions = expressions_at(blend, 1.0)
    # The eyes have no opening to close; the lips, cut in the reference topology, open with the jaw.
    assert [(c.opening, c.closable) for c in expressions.closure] == [
        ("eye_right", False),
        ("eye_left", False),
        ("lips", True),
    ]
    assert expressions.closure[2].ratio <= LID_CLOSED
    assert np.isfinite(expressions.deltas).all()
    assert np.linalg.norm(expressions.delta("jawOpen"), axis=1).max() > 1.0
    assert "no eye_left opening" in caplog.text and "no eye_right opening" in caplog.text


@pytest.mark.slow
def test_eyes_and_lips_close_on_every_demo_style_and_real_head(model, held_out, registered):
    styles = {
        name: facecore.prepare_file(demo_mesh_path(name), model).registration
        for name in ("cartoon", "goblin", "alien")
    }
    styles.update({name: registration for name, (_, registration) in registered.items()})
    assert len(styles) == 3 + len(HEADS)
    for name, registration in styles.items():
        blend = facecore.IdentityBlend(model, held_out, registration)
        # Closure is measured on the registered face's margins; folds where the artist sees them,
        # on the artist's own mesh (the registered face of a creature is only its scaffold).
        expressions = transfer_for(model).transfer(blend.vertices_at(0.5), unfold=False)
        assert_closes(expressions, name)
        on_own_mesh = expressions_at(blend, 0.5)
        face = registration.source
        assert on_own_mesh.deltas.shape[1] == len(face.vertices), name
        assert on_own_mesh.turned.sum() == 0, (name, dict(zip(on_own_mesh.names, on_own_mesh.turned)))
        for closure in on_own_mesh.closure:
            if closure.closable:  # the mesh has an opening of its own there
                assert closure.ratio <= LID_CLOSED, (name, closure)
                assert closure.crossing <= OWN_CROSSING * closure.open_gap, (name, closure)
        vertices = blend.own_mesh.frame.to_canonical(blend.own_vertices_at(0.5))
        posed = vertices[None] + on_own_mesh.deltas
        posed[on_own_mesh.names.index("mouthClose")] += on_own_mesh.delta("jawOpen")
        assert not (folded(posed, face.faces) & ~creases(vertices, face.faces)).any(), name


def test_arkit_names_and_visemes(transfer, cartoon_blend):
    expressions = transfer.transfer(cartoon_blend.vertices_at(0.5))
    targets = character_targets(expressions)
    assert list(targets) == [name for name in ARKIT_NAMES if name != "tongueOut"] + list(VISEME_NAMES)
    assert len(ARKIT_NAMES) == 52 and len(VISEME_NAMES) == 15
    assert np.array_equal(targets["eyeBlinkLeft"], expressions.delta("eyeBlink_L"))
    assert np.array_equal(targets["jawLeft"], expressions.delta("jawLeft"))
    assert np.allclose(
        targets["browInnerUp"], expressions.delta("browInnerUp_L") + expressions.delta("browInnerUp_R")
    )
    assert np.allclose(
        targets["cheekPuff"], expressions.delta("cheekPuff_L") + expressions.delta("cheekPuff_R")
    )
    assert not targets["viseme_sil"].any()
    aa = sum(weight * targets[name] for name, weight in VISEMES["viseme_aa"].items())
    assert np.allclose(targets["viseme_aa"], aa)
    for viseme in VISEME_NAMES[1:]:
        assert np.abs(targets[viseme]).max() > 0.1, viseme  # every viseme moves the mouth
    assert list(arkit_targets(expressions.names, expressions.deltas, visemes=False)) == list(targets)[:51]


def check_glb(path, vertex_count):
    report = validate(path)
    assert report["issues"]["numErrors"] == 0, report["issues"]["messages"]
    gltf = pygltflib.GLTF2().load(str(path))
    names = gltf.meshes[0].extras["targetNames"]
    assert names[0] == "eyeBlinkLeft" and "jawOpen" in names and names[-1] == "viseme_U" and len(names) == 66
    assert len(gltf.meshes[0].primitives[0].targets) == 66
    assert gltf.accessors[gltf.meshes[0].primitives[0].attributes.POSITION].count == vertex_count
    mesh = trimesh.load(path, force="mesh", process=False)
    assert 0.1 < np.linalg.norm(np.ptp(mesh.vertices, axis=0)) < 1.0  # metres
    return names


def test_export_glb_writes_an_animatable_character(cartoon_blend, tmp_path):
    path = facecore.export_glb(cartoon_blend, 0.5, tmp_path / "character.glb")
    check_glb(path, 9409)
    with pytest.raises(facecore.OutputError, match="glb"):
        facecore.export_glb(cartoon_blend, 0.5, tmp_path / "character.obj")


@pytest.mark.slow
def test_export_glb_on_an_own_mesh(model, held_out, own_cartoon, tmp_path):
    face, registration, _ = own_cartoon
    blend = facecore.IdentityBlend(model, held_out, registration)
    path = facecore.export_glb(blend, 0.5, tmp_path / "own.glb")
    check_glb(path, len(face.vertices))


@pytest.mark.slow
def test_cli_blend_and_crowd_write_glb(model_file, tmp_path):
    result = run("blend", "--demo", "-t", 0.5, "--model", model_file, "-o", tmp_path / "out.glb")
    assert result.returncode == 0, result.stderr
    assert "51 ARKit blendshapes and 15 visemes" in result.stdout
    check_glb(tmp_path / "out.glb", 9409)
    assert_one_line_error(
        run("blend", "--demo", "-t", 0.5, "--model", model_file, "-o", tmp_path / "out.gltf"), ".obj or .glb"
    )
    crowd = run(
        "crowd", "--humans", 2, "-t", 0.4, "--format", "glb", "--model", model_file, "-o", tmp_path / "crowd"
    )
    assert crowd.returncode == 0, crowd.stderr
    assert sorted(p.name for p in (tmp_path / "crowd").iterdir()) == [
        "contact-sheet.png",
        "human-000.glb",
        "human-001.glb",
    ]
    check_glb(tmp_path / "crowd" / "human-001.glb", 9409)


def test_the_docs_viseme_table_is_the_one_shipped():
    page = (Path(__file__).resolve().parents[1] / "docs" / "expressions.md").read_text()
    rows = {line.split("|")[1].strip(): line.split("|")[2].strip() for line in page.splitlines()
            if line.startswith("| viseme_")}  # fmt: skip
    assert list(rows) == list(VISEME_NAMES)
    for viseme, cell in rows.items():
        weights = (
            {}
            if cell.startswith("(none")
            else {name: float(weight) for name, weight in (part.split() for part in cell.split(", "))}
        )
        assert weights == VISEMES[viseme], viseme
