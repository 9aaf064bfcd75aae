"""Expressions on every demo style and real test head: closure, crossings, folds and times.

``python tools/measure_expressions.py [--rounds 5] [--sheet docs/expressions.png]`` prints a
Markdown table (docs/expressions.md). Each style is blended with the demo human at t = 0.5; the
closed gap at full closure is given on the registered face the shapes are solved on and, for an
artist's mesh with openings of its own, on it; the crossing and folds are where the artist sees
them; the times are the median and p90 of ``--rounds`` transfers of all 53 shapes.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from real_heads import CREATURES, HUMANS, head_path  # noqa: E402

import facecore  # noqa: E402
from facecore.demo import demo_mesh_path  # noqa: E402
from facecore.expressions import creases, expressions_at, folded, transfer_for  # noqa: E402

SHEET_POSES = (
    ("neutral", {}),
    ("eyeBlink", {"eyeBlink_L": 1.0, "eyeBlink_R": 1.0}),
    ("jawOpen", {"jawOpen": 1.0}),
    ("jawOpen + mouthClose", {"jawOpen": 1.0, "mouthClose": 1.0}),
    ("mouthSmile", {"mouthSmile_L": 1.0, "mouthSmile_R": 1.0}),
    ("mouthPucker", {"mouthPucker": 1.0}),
    ("browInnerUp", {"browInnerUp_L": 1.0, "browInnerUp_R": 1.0}),
    ("viseme_aa", None),
)


def styles() -> list[tuple[str, Path | None]]:
    found = [("demo cartoon", None)]
    found += [(f"{name}.ply", demo_mesh_path(name)) for name in ("cartoon", "goblin", "alien")]
    found += [(name, head_path(name)) for name in CREATURES + HUMANS]
    return found


def percentile(values, q) -> float:
    return float(np.percentile(np.asarray(values) * 1000, q))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--threshold", type=float, default=0.5)
    parser.add_argument("--sheet", type=Path, help="also render a sheet of expressions on three styles")
    args = parser.parse_args(argv)
    model = facecore.load_model()
    human, cartoon = facecore.demo_faces()
    transfer = transfer_for(model)
    print(
        "| style | vertices | registered face: lids (L / R), lips | artist's mesh: lids (L / R), lips | "
        "deepest crossing | folds | 53 shapes, median / p90 |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|")
    sheet = []
    for name, path in styles():
        artistic = cartoon if path is None else facecore.prepare_file(path, model)
        blend = facecore.IdentityBlend(model, human, artistic)
        reference_vertices = blend.vertices_at(args.threshold)
        times = []
        for _ in range(args.rounds):
            started = time.perf_counter()
            expressions = expressions_at(blend, args.threshold)
            times.append(time.perf_counter() - started)
        shapes = transfer.transfer(reference_vertices, unfold=blend.own_mesh is None)
        registered = {c.opening: c for c in shapes.closure}
        own = {c.opening: c for c in expressions.closure} if blend.own_mesh is not None else None

        def ratios(closure):
            if closure is None:
                return "(the same face)"
            cells = [f"{100 * c.ratio:.1f} %" if c.closable else "none" for c in
                     (closure["eye_left"], closure["eye_right"], closure["lips"])]  # fmt: skip
            return f"{cells[0]} / {cells[1]}, {cells[2]}"

        result = blend.at(args.threshold)
        vertices = result.vertices
        if blend.own_mesh is not None:
            vertices = blend.own_mesh.frame.to_canonical(vertices)
        posed = vertices[None] + expressions.deltas
        close = expressions.names.index("mouthClose")
        posed[close] += expressions.deltas[expressions.names.index("jawOpen")]
        ignored = creases(vertices, result.faces)
        folds = int((folded(posed, result.faces) & ~ignored).sum())
        crossing = max(c.crossing for c in expressions.closure)
        print(
            f"| {name} | {len(vertices):,} | {ratios(registered)} | {ratios(own)} | "
            f"{crossing:.3f} cm | {folds} | {percentile(times, 50):.0f} / {percentile(times, 90):.0f} ms |"
        )
        if name in ("demo cartoon", "goblin.ply", "snoutx10k"):
            sheet.append((name, result.with_vertices(vertices), expressions))
    if args.sheet:
        render_sheet(sheet, args.sheet)
    return 0


def render_sheet(rows, path: Path) -> None:
    from embody.render import render_sheet as render
    from embody.render import save_png
    from facecore.arkit import VISEMES, ict_sources

    faces, titles = [], []
    for name, face, expressions in rows:
        for pose, weights in SHEET_POSES:
            if weights is None:
                weights = {}
                for arkit, weight in VISEMES[pose].items():
                    for source in ict_sources(arkit):
                        weights[source] = weights.get(source, 0.0) + weight
            faces.append(face.with_vertices(expressions.posed(face.vertices, weights)))
            titles.append(f"{name}: {pose}")
    save_png(render(faces, titles, columns=len(SHEET_POSES)), path)
    print(f"\nwrote {path}")


if __name__ == "__main__":
    sys.exit(main())
