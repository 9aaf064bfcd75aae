"""Contact sheet of the real test heads before and after: each head as the artist made it, then
with a held-out human's identity at t = 0.5 and t = 0 on the artist's own mesh, and the human.

    python tools/heads_sheet.py -o docs/heads.png [--human 0] [--per-row 2] [NAME ...]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from real_heads import HEADS, head_path  # noqa: E402

import facecore  # noqa: E402
from embody.render import render_sheet, save_png  # noqa: E402
from facecore import evaluate  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*")
    parser.add_argument("-o", "--output", type=Path, required=True)
    parser.add_argument("--human", type=int, default=0, help="held-out human index")
    parser.add_argument("--mode", default=None)
    parser.add_argument("--per-row", type=int, default=2, help="heads per row of the sheet")
    args = parser.parse_args(argv)
    model = facecore.load_model()
    count = max(args.human + 1, 3)
    human = evaluate.held_out_humans(model, count, textured=count)[args.human]
    faces, titles = [], []
    kwargs = {} if args.mode is None else {"mode": args.mode}
    for name in args.names or HEADS:
        path = head_path(name)
        registration = facecore.register(facecore.load_face(path), model, path=path)
        blend = facecore.IdentityBlend(model, human, registration, **kwargs)
        canonical = registration.frame.to_canonical
        for t in (1.0, 0.5, 0.0):
            result = blend.at(t)
            faces.append(result.with_vertices(canonical(result.vertices)))
            titles.append(f"{name} ({registration.frame.describe()})" if t == 1.0 else f"t = {t:g}")
        faces.append(human)
        titles.append(human.name)
    save_png(render_sheet(faces, titles, columns=4 * args.per_row, tile=(200, 230)), args.output)
    print(f"wrote {args.output} ({len(faces) // 4} heads)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
