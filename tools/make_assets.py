"""Build the product's shipped face data from the ICT-FaceKit subset.

Development tool, run once by a developer: ``python tools/make_assets.py [ICT_DIR]``.
The product itself never reads ``ICT_DIR``; it reads ``assets/ict_face.npz`` and
``assets/ict_expressions.npz``.
"""

import re
import shutil
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
FACE_VERTICES = 9409
FACE_QUADS = 9230
HEAD_QUADS_END = 11144
MODEL_VERTICES = 11248


def parse_obj(path):
    positions, uvs, faces = [], [], []
    with open(path) as handle:
        for line in handle:
            if line.startswith("v "):
                positions.append(line.split()[1:4])
            elif line.startswith("vt "):
                uvs.append(line.split()[1:3])
            elif line.startswith("f "):
                faces.append(
                    [tuple(int(i) - 1 for i in corner.split("/")[:2]) for corner in line.split()[1:]]
                )
    return np.array(positions, float), np.array(uvs, float), faces


def landmark_indices(readme):
    text = readme.read_text()
    block = text.split("Multi-PIE 68 point facial landmarks indices:")[1]
    numbers = [int(n) for n in re.findall(r"\d+", block.split("![")[0])]
    if len(numbers) != 68:
        raise SystemExit(f"expected 68 landmark indices in {readme}, found {len(numbers)}")
    return np.array(numbers, np.int32)


def main(ict_dir):
    ict_dir = Path(ict_dir)
    positions, uvs, faces = parse_obj(ict_dir / "generic_neutral_mesh.obj")
    face_quads = np.array([[v for v, _ in quad] for quad in faces[:FACE_QUADS]], np.int32)
    face_quad_uvs = np.array([[t for _, t in quad] for quad in faces[:FACE_QUADS]], np.int32)
    head_quads = np.array([[v for v, _ in quad] for quad in faces[FACE_QUADS:HEAD_QUADS_END]], np.int32)
    if face_quads.max() >= FACE_VERTICES or head_quads.max() >= MODEL_VERTICES:
        raise SystemExit("unexpected vertex ranges in the ICT mesh")

    vertex_uv = np.full((FACE_VERTICES, 2), np.nan)
    vertex_uv[face_quads.ravel()] = uvs[face_quad_uvs.ravel()]
    if np.isnan(vertex_uv).any():
        raise SystemExit("a face vertex has no UV")

    shapes = np.load(ict_dir / "shapes.npz")
    neutral = shapes["neutral"].astype(np.float32)
    if np.abs(neutral - positions[:MODEL_VERTICES]).max() > 1e-5:
        raise SystemExit("shapes.npz neutral does not match the OBJ")

    out = ROOT / "assets"
    np.savez_compressed(
        out / "ict_face.npz",
        neutral=neutral,
        identity=shapes["identity"].astype(np.float32),
        face_quads=face_quads,
        head_quads=head_quads,
        uv=vertex_uv.astype(np.float32),
        landmarks=landmark_indices(ict_dir / "README.md"),
    )
    # The expressions are a file of their own: ict_face.npz's fingerprint keys every model cache,
    # and the expressions do not change the model.
    np.savez_compressed(
        out / "ict_expressions.npz",
        names=np.array([str(name) for name in shapes["expression_names"]]),
        deltas=shapes["expression"][:, :FACE_VERTICES].astype(np.float32),
    )
    shutil.copyfile(ict_dir / "LICENSE", out / "ICT-FaceKit-LICENSE.txt")
    shutil.copyfile(ict_dir / "CREDITS.md", out / "ICT-FaceKit-CREDITS.md")
    for name in ("ict_face.npz", "ict_expressions.npz"):
        print(f"wrote {out / name} ({(out / name).stat().st_size / 1e6:.1f} MB)")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else ROOT.parent / "shared" / "ict-facekit")
