import numpy as np
import pytest

import facecore
from facecore.errors import GeometryError, NonFiniteError
from facecore.reference import (
    FACE_TRIANGLE_COUNT,
    FACE_VERTEX_COUNT,
    asset_path,
    is_reference_topology,
    require_reference_topology,
    split_quads,
)


def test_shipped_reference_has_the_spec_topology(reference):
    assert reference.vertices.shape == (FACE_VERTEX_COUNT, 3)
    assert reference.faces.shape == (FACE_TRIANGLE_COUNT, 3)
    assert reference.faces.min() == 0 and reference.faces.max() == FACE_VERTEX_COUNT - 1
    assert reference.uv.shape == (FACE_VERTEX_COUNT, 2)
    assert ((reference.uv > 0) & (reference.uv < 1)).all()
    assert reference.identity_modes.shape == (100, 11248, 3)
    assert np.allclose(reference.head_vertices[:FACE_VERTEX_COUNT], reference.vertices)


def test_landmarks_are_the_kits_68_face_vertices(reference):
    assert reference.landmarks.shape == (68,)
    assert reference.landmarks[:3].tolist() == [1225, 1888, 1052]
    assert (reference.landmarks < FACE_VERTEX_COUNT).all()
    nose_tip, chin = reference.vertices[reference.landmarks[30]], reference.vertices[reference.landmarks[8]]
    assert nose_tip[2] > chin[2] and nose_tip[1] > chin[1]


def test_license_and_credit_ship_with_the_data():
    assert "MIT License" in asset_path("ICT-FaceKit-LICENSE.txt").read_text()
    assert "Bladin" in asset_path("ICT-FaceKit-CREDITS.md").read_text()


def test_quads_split_along_one_diagonal_and_keep_orientation():
    triangles = split_quads(np.array([[0, 1, 2, 3]]))
    assert triangles.tolist() == [[0, 1, 2], [0, 2, 3]]


def test_topology_check_ignores_triangle_order_but_not_vertices(reference):
    shuffled = np.roll(reference.faces[np.random.default_rng(0).permutation(FACE_TRIANGLE_COUNT)], 1, axis=1)
    assert is_reference_topology(reference.vertices, shuffled)
    flipped = reference.faces.copy()
    flipped[0] = flipped[0, ::-1]
    assert not is_reference_topology(reference.vertices, flipped)
    assert not is_reference_topology(reference.vertices[:-1], reference.faces)


def test_identity_model_with_zero_weights_is_the_neutral(reference):
    assert np.allclose(reference.identity_shapes(np.zeros((1, 100)))[0], reference.vertices)


def test_facecore_imports_from_a_source_tree_without_an_install():
    """From the repository root, ``import facecore`` finds the shipped data in ``assets/``
    (no editable-install finder, no ``facecore/assets`` folder)."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    code = (
        "import sys\n"
        "sys.meta_path[:] = [f for f in sys.meta_path if 'editable' not in repr(f).lower()]\n"
        "import facecore\n"
        "print(facecore.__file__)\n"
        "print(facecore.load_reference().n_vertices)\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stderr
    where, vertices = result.stdout.split()
    assert Path(where).resolve().parent == root / "facecore"
    assert vertices == "9409"


def write_reference_obj(path, vertices, faces):
    """An OBJ of the reference topology written vertex by vertex, as any exporter would (the
    library's writer welds coincident vertices, which a collapsed face is made of)."""
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in vertices] + [
        f"f {a} {b} {c}" for a, b, c in faces + 1
    ]
    path.write_text("\n".join(lines) + "\n")
    return path


def collapsed_half(vertices):
    """Half the vertices moved onto one point: most triangles lose their area."""
    collapsed = vertices.copy()
    collapsed[: len(vertices) // 2] = vertices[0]
    return collapsed


DEGENERATE = {
    "point": (lambda v: np.zeros_like(v) + [1.0, 2.0, 3.0], "all 9409 vertices are at one point"),
    "line": (lambda v: v * [1.0, 0.0, 0.0] + [0.0, 5.0, 0.0], "on a line"),
    "plane": (lambda v: v * [1.0, 1.0, 0.0], "flat: its vertices lie in a plane"),
    "half collapsed": (collapsed_half, "triangles have no area"),
    "1e30": (lambda v: v * 1e30, "its size fits no unit: 1e\\+30 times"),
    "micrometres": (lambda v: v * 1e-6, "its size fits no unit"),
}


@pytest.mark.parametrize("kind", DEGENERATE)
def test_degenerate_and_absurd_reference_faces_are_refused(reference, tmp_path, kind):
    """Collapsed or absurdly sized faces in the reference topology are refused by the one check
    both ways in share: reading the file and handing a face to a blend."""
    change, message = DEGENERATE[kind]
    vertices = change(np.array(reference.vertices))
    face = facecore.Face(vertices, reference.faces, name=f"{kind}.obj")
    with pytest.raises(GeometryError, match=f"{kind}.obj: .*{message}"):
        require_reference_topology(face)
    path = write_reference_obj(tmp_path / f"{kind}.obj", vertices, reference.faces)
    with pytest.raises(GeometryError, match=f"{kind}.obj: .*{message}"):
        facecore.load_face(path)


def test_plausible_units_and_real_faces_pass_the_geometry_check(reference, demo, held_out):
    for face in [*demo, held_out]:
        require_reference_topology(face)
    for scale in (0.01, 1 / 2.54, 10.0, 3.0, 0.004):  # m, in, mm, a giant, a figurine in m
        require_reference_topology(facecore.Face(reference.vertices * scale, reference.faces))
    nan = np.array(reference.vertices)
    nan[5, 1] = np.nan
    with pytest.raises(NonFiniteError):
        require_reference_topology(facecore.Face(nan, reference.faces, name="nan.obj"))
