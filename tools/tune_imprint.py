"""The measurements behind the imprint's design (docs/method.md, "How it was chosen"), on the tuning split.

Tuning split: held-out humans 30–41 (the evaluation reports on 0–29) and six styles: the
embedded demo cartoon, the demo goblin mesh, and four of the eight creature heads (snoutx10k,
lugaru_rabbit, gsimone_suzanne, panda3d_panda_classic). The demo cartoon and alien meshes and the
other four heads (frankie, lugaru_wolf, kivy_suzanne, panda3d_panda) are held out. Each variant is judged at equal geometric style retention by the evaluation's proportion
observer and, with the evaluate extra installed, by the face-recognition network (the same
three-alternative trials), beside the baselines, and, with the network, also at equal network
distance from the artistic face (the distance between the two renders' descriptors). The imprint's rows all have the shipped humanising share
and differ in the inner-face gain (``IMPRINT_GAIN``), constant or growing as t falls; the shipped
one is marked. The variants are the last ones measured (docs/method.md records earlier ones, such
as the humanising shares, and their tables; git log -- tools/tune_imprint.py has their code).

    python tools/tune_imprint.py            # about 15 minutes on 2 cores with the network
"""

from __future__ import annotations

import importlib.resources
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import facecore
from facecore import evaluate
from facecore import imprint as imprinting
from facecore.blend import IdentityBlend
from facecore.dataset import held_out_human
from facecore.demo import demo_mesh_path
from facecore.registration import canonical_face

TUNING_HUMANS = range(30, 42)
THRESHOLDS = np.array([0.0, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 1.0])


TUNING_HEADS = ("snoutx10k", "lugaru_rabbit", "gsimone_suzanne", "panda3d_panda_classic")
HELD_OUT_HUMANS = range(0, 12)
"""``--held-out``: the heads run's humans (the demo run has 0–29)."""
HELD_OUT_DEMO_MESHES = ("cartoon", "alien")
HELD_OUT_HEADS = ("frankie", "lugaru_wolf", "kivy_suzanne", "panda3d_panda")
SWEPT_GAINS = (10.0, 6.0, 4.0, 3.0, 2.0, 1.0)
HEADS = Path(__file__).resolve().parents[1] / "tests" / "heads"


def styles(model, held_out: bool = False) -> dict:
    """The two demo styles, then the four creature heads, of the tuning split (or of the
    held-out one: the demo cartoon and alien meshes and the other four heads)."""
    looks = {}
    if not held_out:
        looks["demo cartoon"] = canonical_face(facecore.demo_faces()[1], model.reference).vertices
    for name in HELD_OUT_DEMO_MESHES if held_out else ("goblin",):
        with importlib.resources.as_file(demo_mesh_path(name)) as path:
            looks[f"{name} mesh"] = facecore.prepare_file(path, model).face.vertices
    for name in HELD_OUT_HEADS if held_out else TUNING_HEADS:
        path = next(p for p in (HEADS / name).iterdir() if p.stem == name and p.suffix in (".obj", ".glb"))
        looks[name] = facecore.prepare_file(path, model).face.vertices
    return looks


def with_gain(gain: float, ramp: tuple[float, float] | None = None):
    """The imprint (shipped humanising share) with another inner-face gain: g = 1 + gain · w, w the
    shipped closeness to the inner-face landmarks. With ``ramp`` = (start, full) the gain itself
    grows as t falls, g(t) = 1 + gain · w · r(t), r rising linearly from 0 at t = start to 1 at
    t = full: uniform (transfer-like) small changes, the inner face first after them. a stays
    non-increasing in t, since r is."""

    def blend(model, human, artistic):
        saved = imprinting.imprint_gains
        imprinting.imprint_gains = lambda reference, average: saved(reference, average, gain)
        try:
            made = IdentityBlend(model, human, artistic)
        finally:
            imprinting.imprint_gains = saved
        if ramp is not None:
            made._imprint = RampedImprint(made._imprint, *ramp)
        return made.vertices_at

    return blend


class RampedImprint:
    """An ``Imprint`` whose gains grow as t falls (``with_gain``'s ramp)."""

    def __init__(self, imprint, start: float, full: float):
        self.imprint, self.start, self.full = imprint, start, full
        self.style = imprint.style
        self.extra = self.style.gains - 1.0

    def gradients(self, t: float, out: np.ndarray) -> np.ndarray:
        rise = float(np.clip((self.start - t) / (self.start - self.full), 0.0, 1.0))
        self.style.gains = 1.0 + rise * self.extra
        return self.imprint.gradients(t, out)


def variants(gains=SWEPT_GAINS, sweep_ends: bool = True) -> dict:
    """The imprint at each of ``gains`` (the shipped one marked), and with ``sweep_ends`` also at
    gain 0 and with the shipped gain ramped in."""
    shipped = imprinting.IMPRINT_GAIN
    table = {
        f"imprint, gain {gain:g}" + (" (shipped)" if gain == shipped else ""): with_gain(gain) for gain in gains
    }
    if sweep_ends:
        table["imprint, gain 0 (uniform)"] = with_gain(0.0)
        table[f"imprint, gain {shipped:g} ramped in from t = 0.9 to 0.6"] = with_gain(shipped, (0.9, 0.6))
    return table


def network_observer(reference, steady: bool):
    try:
        from embody.recognition import NetworkObserver

        return NetworkObserver(reference, steady=steady)
    except ImportError:
        return None


def main() -> None:
    import argparse

    from facecore.observer import network_recognition_rates

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--single-predictor",
        action="store_true",
        help="the network observer's predictor run once, as before 2026-12-24 (NetworkObserver(steady=False))",
    )
    parser.add_argument(
        "--held-out",
        action="store_true",
        help="judge on the held-out split instead (humans 0–11, the demo cartoon and alien meshes, "
        "frankie, lugaru_wolf, kivy_suzanne, panda3d_panda): to check a choice, never to make one",
    )
    parser.add_argument("--gains", type=float, nargs="+", help="only these gains (no gain 0 or ramp)")
    arguments = parser.parse_args()
    model = facecore.load_model()
    reference = model.reference
    observer = evaluate.ProportionObserver.of_population(reference)
    network = network_observer(reference, not arguments.single_predictor)
    humans = [
        held_out_human(reference, index) for index in (HELD_OUT_HUMANS if arguments.held_out else TUNING_HUMANS)
    ]
    human_features = evaluate.proportions(np.stack([h[reference.landmarks] for h in humans]))
    human_descriptors = network.descriptors(np.stack(humans)) if network else None
    looks = styles(model, arguments.held_out)
    style_descriptors = network.descriptors(np.stack(list(looks.values()))) if network else None
    methods = {
        "linear interpolation": "linear",
        "deformation transfer": "transfer",
        **(variants(arguments.gains, sweep_ends=False) if arguments.gains else variants()),
    }
    curves = {}
    for label, method in methods.items():
        shape = (len(looks), len(humans), len(THRESHOLDS))
        distance, marks = np.empty(shape), np.empty(shape + (68, 3))
        seen = np.full(shape, np.nan)
        results = np.empty(shape + (reference.n_vertices, 3))
        for s, artistic in enumerate(looks.values()):
            for h, human in enumerate(humans):
                faces = facecore.Face(human, reference.faces), facecore.Face(artistic, reference.faces)
                at = (
                    IdentityBlend(model, *faces, mode=method).vertices_at
                    if isinstance(method, str)
                    else method(model, *faces)
                )
                for k, t in enumerate(THRESHOLDS):
                    results[s, h, k] = at(t)
                    marks[s, h, k] = results[s, h, k][reference.landmarks]
                    distance[s, h, k] = evaluate.geometry_distance(results[s, h, k], artistic)
        features = evaluate.proportions(marks)
        rates = [
            np.stack(
                [
                    evaluate.recognition_rates(observer, human_features, features[:, :, k]).mean(axis=0)
                    for k in range(len(THRESHOLDS))
                ],
                axis=-1,
            )
        ]
        if network:
            descriptors = network.descriptors(results.reshape(-1, reference.n_vertices, 3)).reshape(
                shape + (-1,)
            )
            seen = np.linalg.norm(descriptors - style_descriptors[:, None, None], axis=-1)
            rates.append(
                np.stack(
                    [
                        network_recognition_rates(human_descriptors, descriptors[:, :, k]).mean(axis=0)
                        for k in range(len(THRESHOLDS))
                    ],
                    axis=-1,
                )
            )
        curves[label] = distance, seen, rates
        print(f"measured {label}", file=sys.stderr)
    observers = ["proportion observer"] + (["network"] if network else [])
    for group, chosen in (
        ("the held-out cartoon and alien meshes" if arguments.held_out else "the demo cartoon and goblin", [0, 1]),
        ("the four held-out creatures" if arguments.held_out else "the four tuning creatures", [2, 3, 4, 5]),
    ):
        measures = [("geometric distance", 0, lambda level: f"{100 * level:.2f} %")]
        if network:
            measures.append(("network distance", 1, lambda level: f"{level:.3f}"))
        for measure, m, shown in measures:
            means = {
                label: (curve[m][chosen].mean(axis=(0, 1)), [r[chosen].mean(axis=0) for r in curve[2]])
                for label, curve in curves.items()
            }
            top = min(d.max() for d, _ in means.values())
            levels = top * np.arange(1, 6) / 5
            for o, name in enumerate(observers):
                print(f"\n**{name}, {group}, at equal {measure}**\n")
                print("| variant | " + " | ".join(shown(level) for level in levels) + " |")
                print("|---|" + "---:|" * len(levels))
                for label, (distance, rates) in means.items():
                    order = np.argsort(distance, kind="stable")
                    row = np.interp(levels, distance[order], rates[o][order])
                    print(f"| {label} | " + " | ".join(f"{100 * r:.1f}" for r in row) + " |")


if __name__ == "__main__":
    main()
