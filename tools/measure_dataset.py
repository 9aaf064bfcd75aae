"""Measure how well the geometry spaces capture held-out humans (docs/method.md: "Dataset size", "Turned-over triangles").

For each dataset size and each way of building the spaces, 20 held-out humans (seeds the dataset
never uses) are projected; reported are the relative residual of their feature vectors outside
the subspace (in the area-weighted metric the reconstruction minimises, and unweighted), and the
RMS vertex error of reconstructing them from their projection, as % of the face diagonal.

    python tools/measure_dataset.py [N ...]        (default: 100 200 400)
"""

import json
import sys
import time

import numpy as np
from threadpoolctl import threadpool_limits

from facecore.dataset import held_out_human
from facecore.gradients import GeometryFeatures
from facecore.model import build_model
from facecore.reference import load_reference

HELD_OUT = 20
VARIANTS = (("uniform", "keep"), ("area", "keep"), ("uniform", "repair"), ("area", "repair"))


def measure(model, humans):
    area = model.rest.areas / model.rest.areas.mean()
    rows = {
        "weighted_residual": {"logR": [], "S": []},
        "plain_residual": {"logR": [], "S": []},
        "vertex_rms": [],
    }
    for truth in humans:
        raw = model.features(truth)
        used = model.identity_features(truth)
        projected = {}
        for name, width in (("logR", 3), ("S", 6)):
            space = model.spaces[name]
            x = raw.space(name)
            fit = space.reconstruct(space.project(used.space(name)))
            metric = np.repeat(area, width)
            rows["weighted_residual"][name].append(
                float(np.sqrt((metric * (x - fit) ** 2).sum() / (metric * (x - space.mean) ** 2).sum()))
            )
            rows["plain_residual"][name].append(
                float(np.linalg.norm(x - fit) / np.linalg.norm(x - space.mean))
            )
            projected[name] = fit.reshape(-1, width)
        rebuilt = model.reconstruct(GeometryFeatures(projected["logR"], projected["S"]), truth.mean(axis=0))
        diagonal = np.linalg.norm(truth.max(0) - truth.min(0))
        rows["vertex_rms"].append(float(np.sqrt(((rebuilt - truth) ** 2).sum(1).mean()) / diagonal * 100))
    return rows


def main(sizes):
    reference = load_reference()
    humans = [held_out_human(reference, index) for index in range(HELD_OUT)]
    results = []
    with threadpool_limits(limits=2):
        for n_faces in sizes:
            for weighting, turned_over in VARIANTS:
                started = time.perf_counter()
                model = build_model(n_faces, weighting=weighting, turned_over=turned_over)
                seconds = time.perf_counter() - started
                rows = measure(model, humans)
                result = {
                    "faces": n_faces,
                    "weighting": weighting,
                    "turned_over": turned_over,
                    "build_s": seconds,
                    "weighted_residual_logR": float(np.median(rows["weighted_residual"]["logR"])),
                    "weighted_residual_S": float(np.median(rows["weighted_residual"]["S"])),
                    "plain_residual_logR": float(np.median(rows["plain_residual"]["logR"])),
                    "plain_residual_S": float(np.median(rows["plain_residual"]["S"])),
                    "vertex_rms_pct_median": float(np.median(rows["vertex_rms"])),
                    "vertex_rms_pct_max": float(np.max(rows["vertex_rms"])),
                }
                results.append(result)
                print(
                    f"N={n_faces:4d} {weighting:7s} {turned_over:6s} build {seconds:5.1f}s | residual (area-weighted) "
                    f"logR {result['weighted_residual_logR']:.3f} S {result['weighted_residual_S']:.3f} | "
                    f"(unweighted) logR {result['plain_residual_logR']:.3f} S {result['plain_residual_S']:.3f} | "
                    f"vertex RMS {result['vertex_rms_pct_median']:.3f}% (max {result['vertex_rms_pct_max']:.3f}%)",
                    flush=True,
                )
    print(json.dumps(results))


if __name__ == "__main__":
    main([int(n) for n in sys.argv[1:]] or [100, 200, 400])
