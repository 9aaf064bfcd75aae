"""Measure every real test head (``tests/heads``): registration and the blend on the artist's mesh.

Per head: vertices, landmarks, registration time, folds relaxed, fit distance; as the artistic
face, the blend with held-out humans at t = 1, 0.5 and 0 on its own mesh (newly turned
non-degenerate triangles against the artist mesh, the widest seam crack, the size ratio) and the
likeness at t = 0 (the evaluation observer's 3-AFC rate over the held-out humans, and whether the
result stays closer to the creature than to the human).

    python tools/measure_heads.py [--humans 30] [--json heads.json] [NAME ...]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from real_heads import HEADS, head_path, likeness, seam_crack, turned_triangles  # noqa: E402

import facecore  # noqa: E402
from facecore import evaluate  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*")
    parser.add_argument("--humans", type=int, default=30)
    parser.add_argument("--mode", default=None)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    model = facecore.load_model()
    humans = evaluate.held_out_humans(model, args.humans)
    rows = []
    for name in args.names or HEADS:
        path = head_path(name)
        face = facecore.load_face(path)
        started = time.perf_counter()
        registration = facecore.register(face, model, path=path)
        seconds = time.perf_counter() - started
        row = {
            "name": name,
            "vertices": len(face.vertices),
            "triangles": len(face.faces),
            "landmarks": len(facecore.read_landmarks(facecore.registration.sidecar_path(path))),
            "frame": registration.frame.describe(),
            "register_s": round(seconds, 2),
            "folds_relaxed": registration.turned,
            "fit_distance_pct": round(100 * registration.relative_distance, 3),
        }
        kwargs = {} if args.mode is None else {"mode": args.mode}
        blend = facecore.IdentityBlend(model, humans[0], registration, **kwargs)
        for t in (1.0, 0.5, 0.0):
            own = blend.at(t).vertices
            row[f"t{t:g}"] = {
                "turned": turned_triangles(face, own),
                "crack_pct": round(100 * seam_crack(face, own), 5),
                "size_ratio": round(float(np.linalg.norm(np.ptp(own, axis=0)) / face.diagonal), 4),
            }
        rates, to_creature, to_human = likeness(model, registration, humans, **kwargs)
        row["likeness_pct"] = round(100 * float(rates.mean()), 1)
        row["likeness_std"] = round(100 * float(rates.std()), 1)
        row["closer_to_creature"] = int((to_creature < to_human).sum())
        rows.append(row)
        print(json.dumps(row), flush=True)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
