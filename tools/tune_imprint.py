"""The measurements behind the imprint's design (docs/method.md, "The imprint"), on the tuning split.

Tuning split: held-out humans 30–41 (the evaluation reports on 0–29) and two styles, the embedded
demo cartoon and the demo goblin mesh (the evaluation's other styles and the real heads are held
out). Each variant is judged by the evaluation's proportion observer at equal geometric style
retention, beside deformation transfer, the best baseline.

    python tools/tune_imprint.py            # about 2 minutes on 2 cores
"""

from __future__ import annotations

import importlib.resources
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import facecore  # noqa: E402
from facecore import evaluate  # noqa: E402
from facecore.blend import IdentityBlend, imprint_gains, normalised_scores  # noqa: E402
from facecore.dataset import held_out_human  # noqa: E402
from facecore.demo import demo_mesh_path  # noqa: E402
from facecore.gradients import GeometryFeatures  # noqa: E402
from facecore.registration import canonical_face  # noqa: E402

TUNING_HUMANS = range(30, 42)
IDENTITY = np.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0])


def styles(model):
    cartoon = canonical_face(facecore.demo_faces()[1], model.reference)
    with importlib.resources.as_file(demo_mesh_path("goblin")) as path:
        goblin = facecore.register(facecore.load_face(path), model, path=path).face
    return {"demo cartoon": cartoon.vertices, "goblin mesh": goblin.vertices}


class Pair:
    """One human and one style: the pieces every variant reads."""

    def __init__(self, model, human, artistic):
        self.model, self.artistic = model, artistic
        self.features = model.features(artistic)
        self.gradients = self.features.gradients()
        self.human = model.identity_features(human)
        self.raw_human = model.features(human)
        self.coefficients = {name: space.project(self.human.space(name)) for name, space in model.spaces.items()}
        self.centroid = artistic.mean(axis=0)

    def deviation(self, name, amounts):
        space = self.model.spaces[name]
        return (amounts * self.coefficients[name]).astype(np.float32) @ space.basis

    def added(self, amounts, per_triangle=None):
        """Artistic features plus the human's coefficients times amounts (per component or per triangle)."""
        n = self.model.reference.n_faces
        if per_triangle is None:
            rotation = self.features.log_rotation + self.deviation("logR", amounts["logR"]).reshape(n, 3)
            stretch = self.features.stretch + self.deviation("S", amounts["S"]).reshape(n, 6)
        else:
            rotation = self.features.log_rotation + per_triangle[:, None] * self.deviation("logR", 1.0).reshape(n, 3)
            stretch = self.features.stretch + per_triangle[:, None] * self.deviation("S", 1.0).reshape(n, 6)
        return self.model.solver.solve(GeometryFeatures(rotation, stretch).gradients(), self.centroid)

    def composed(self, per_triangle):
        a = per_triangle[:, None]
        scaled = GeometryFeatures(a * self.human.log_rotation, IDENTITY + a * (self.human.stretch - IDENTITY))
        return self.model.solver.solve(scaled.gradients() @ self.gradients, self.centroid)


def variants(model):
    gains = {(kappa, reach): _gains(model, kappa, reach) for kappa, reach in
             ((3, 0.2), (6, 0.2), (10, 0.1), (10, 0.2), (10, 0.3), (20, 0.2), (30, 0.2))}

    def uniform(pair, t):
        return pair.added({name: 1.0 - t for name in model.spaces})

    def by_score(width):
        def blend(pair, t):
            amounts = {}
            for name, space in model.spaces.items():
                score = np.sqrt(normalised_scores(pair.coefficients[name], space.eigenvalues))
                level = t * (1 + width) - width
                amounts[name] = np.clip((score - level) / width, 0.0, 1.0)
            return pair.added(amounts)
        return blend

    def regional_added(key):
        return lambda pair, t: pair.added(None, np.minimum(1.0, (1.0 - t) * gains[key]))

    def regional_composed(key):
        return lambda pair, t: pair.composed(np.minimum(1.0, (1.0 - t) * gains[key]))

    table = {
        "add the deviation, all components x (1 - t)": uniform,
        "add by uniqueness score, soft width 0.1": by_score(0.1),
        "add by uniqueness score, soft width 1": by_score(1.0),
        "add, inner face first (gain 10, reach 0.2)": regional_added((10, 0.2)),
    }
    for key in gains:
        table[f"compose, inner face first (gain {key[0]}, reach {key[1]})"] = regional_composed(key)
    return table


def _gains(model, kappa, reach):
    from facecore import blend

    saved = blend.IMPRINT_GAIN, blend.IMPRINT_REACH
    blend.IMPRINT_GAIN, blend.IMPRINT_REACH = kappa, reach
    try:
        return imprint_gains(model.reference, model.average)
    finally:
        blend.IMPRINT_GAIN, blend.IMPRINT_REACH = saved


def main() -> None:
    model = facecore.load_model()
    reference = model.reference
    observer = evaluate.ProportionObserver.of_population(reference)
    thresholds = np.array(evaluate.DEFAULT_THRESHOLDS)
    humans = [held_out_human(reference, index) for index in TUNING_HUMANS]
    human_features = evaluate.proportions(np.stack([h[reference.landmarks] for h in humans]))
    looks = styles(model)
    methods = {"deformation transfer (baseline)": "transfer", "imprint (as shipped)": "imprint", **variants(model)}
    curves = {}
    for label, method in methods.items():
        distance = np.empty((len(looks), len(humans), len(thresholds)))
        marks = np.empty(distance.shape + (68, 3))
        for s, artistic in enumerate(looks.values()):
            for h, human in enumerate(humans):
                if isinstance(method, str):
                    blend = IdentityBlend(model, facecore.Face(human, reference.faces),
                                          facecore.Face(artistic, reference.faces), mode=method)
                    at = blend.vertices_at
                else:
                    pair = Pair(model, human, artistic)
                    at = lambda t, pair=pair, method=method: method(pair, t)  # noqa: E731
                for k, t in enumerate(thresholds):
                    vertices = at(t)
                    marks[s, h, k] = vertices[reference.landmarks]
                    distance[s, h, k] = evaluate.geometry_distance(vertices, artistic)
        features = evaluate.proportions(marks)
        rates = np.stack([evaluate.recognition_rates(observer, human_features, features[:, :, k]).mean(axis=(0, 1))
                          for k in range(len(thresholds))])
        curves[label] = distance.mean(axis=(0, 1)), rates
        print(f"measured {label}", file=sys.stderr)
    top = min(d.max() for d, _ in curves.values())
    levels = top * np.arange(1, 6) / 5
    print("| variant | " + " | ".join(f"{100 * level:.2f} %" for level in levels) + " |")
    print("|---|" + "---:|" * len(levels))
    for label, (distance, rates) in curves.items():
        order = np.argsort(distance)
        row = np.interp(levels, distance[order], rates[order])
        print(f"| {label} | " + " | ".join(f"{100 * r:.1f}" for r in row) + " |")


if __name__ == "__main__":
    main()
