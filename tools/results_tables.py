"""The tables of docs/results.md, from the reports `embody evaluate --network` writes.

    python tools/results_tables.py REPORT_DIR [REPORT_DIR ...] > tables.md

For each report: the equal-retention tables of all methods under both observers (the proportion
observer and the face-recognition network) against both style measures (geometric distance and
network distance), over all its styles; then, per style, the margin of the default mode over the
best baseline and over identity engineering at each level. The interpolation is
``facecore.evaluate.equal_retention``'s: each questionnaire's curve interpolated at levels spread
evenly up to the largest distance every method reaches.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from facecore.blend import DEFAULT_MODE, MODE_LABELS
from facecore.evaluate import EQUAL_RETENTION_LEVELS

OBSERVERS = (("recognition", "proportion observer"), ("network_recognition", "face-recognition network"))
MEASURES = (
    ("geometry_distance", "geometric distance", 100.0, "%"),
    ("network_distance", "network distance", 1.0, ""),
)
BASELINES = ("linear", "transfer")


def equal_levels(distance: np.ndarray, rates: np.ndarray, styles: list[int]):
    """Levels (L,) and each method's rates there (M, Q, L) over the chosen styles.

    distance : (M, S, H, T); rates : (M, Q, S, T)
    """
    mean_distance = distance[:, styles].mean(axis=(1, 2))
    mean_rates = rates[:, :, styles].mean(axis=2)
    levels = (
        mean_distance.max(axis=1).min() * np.arange(1, EQUAL_RETENTION_LEVELS + 1) / EQUAL_RETENTION_LEVELS
    )
    out = np.empty((len(distance), rates.shape[1], len(levels)))
    for m in range(len(distance)):
        order = np.argsort(mean_distance[m], kind="stable")
        x = mean_distance[m, order]
        for q in range(rates.shape[1]):
            out[m, q] = np.interp(levels, x, mean_rates[m, q, order])
    return levels, out


def report_tables(folder: Path) -> str:
    data = json.loads((folder / "evaluation.json").read_text())
    methods = list(data["methods"])
    styles = data["styles"]
    faces, questionnaires = data["per_face"], data["per_questionnaire"]
    lines = [
        f"### `{data['command']}`",
        "",
        f"{len(data['humans'])} humans × {len(styles)} styles ({', '.join(styles)}), "
        f"{data['questionnaires']} questionnaires; measured in {data['seconds'] / 60:.1f} min.",
        "",
    ]
    for rate_key, observer in OBSERVERS:
        rates = np.array(questionnaires[rate_key], dtype=float)
        for distance_key, measure, scale, unit in MEASURES:
            distance = np.array(faces[distance_key], dtype=float)
            levels, at = equal_levels(distance, rates, list(range(len(styles))))
            lines += [
                f"**{observer}, at equal {measure}**",
                "",
                f"| {measure} | " + " | ".join(MODE_LABELS[m] for m in methods) + " |",
                "|---:|" + "---:|" * len(methods),
            ]
            for i, level in enumerate(levels):
                cells = [
                    f"{100 * at[m, :, i].mean():.1f} ± {100 * at[m, :, i].std():.1f}"
                    for m in range(len(methods))
                ]
                best = max(range(len(methods)), key=lambda m: at[m, :, i].mean())
                cells[best] = f"**{cells[best]}**"
                lines.append(
                    f"| {scale * level:.3g}{' ' + unit if unit else ''} | " + " | ".join(cells) + " |"
                )
            lines.append("")
    distance = np.array(faces["geometry_distance"], dtype=float)
    delta_e = np.array(
        [
            [[[np.nan if v is None else v for v in row] for row in style] for style in method]
            for method in faces["texture_delta_e"]
        ],
        dtype=float,
    )
    if np.isfinite(delta_e).any():
        mean_distance = distance.mean(axis=(1, 2))
        levels = (
            mean_distance.max(axis=1).min()
            * np.arange(1, EQUAL_RETENTION_LEVELS + 1)
            / EQUAL_RETENTION_LEVELS
        )
        lines += [
            "**texture ΔE from the artistic face, at equal geometric distance** "
            f"({data['humans_with_texture_measured']} textured humans)",
            "",
            "| geometric distance | " + " | ".join(MODE_LABELS[m] for m in methods) + " |",
            "|---:|" + "---:|" * len(methods),
        ]
        curves = []
        for m in range(len(methods)):
            order = np.argsort(mean_distance[m], kind="stable")
            texture = np.nanmean(delta_e[m], axis=(0, 1))
            curves.append(np.interp(levels, mean_distance[m, order], texture[order]))
        for i, level in enumerate(levels):
            lines.append(
                f"| {100 * level:.3g} % | "
                + " | ".join(f"{curves[m][i]:.2f}" for m in range(len(methods)))
                + " |"
            )
        lines.append("")
    lines += [
        f"**Per style: {MODE_LABELS[DEFAULT_MODE]} minus the best baseline (and minus identity engineering), "
        "points, at the five equal-geometric-distance levels of that style**",
        "",
        "| style | proportion observer | network |",
        "|---|---|---|",
    ]
    index = {m: i for i, m in enumerate(methods)}
    for s, style in enumerate(styles):
        cells = []
        for rate_key, _ in OBSERVERS:
            _, at = equal_levels(distance, np.array(questionnaires[rate_key], dtype=float), [s])
            mean = 100 * at.mean(axis=1)
            best = np.max([mean[index[b]] for b in BASELINES], axis=0)
            cells.append(
                " / ".join(f"{d:+.1f}" for d in mean[index[DEFAULT_MODE]] - best)
                + " (IE: "
                + " / ".join(f"{d:+.0f}" for d in mean[index[DEFAULT_MODE]] - mean[index["ie"]])
                + ")"
            )
        lines.append(f"| {style} | " + " | ".join(cells) + " |")
    lines.append("")
    return "\n".join(lines)


def main(folders: list[str]) -> None:
    print("\n".join(report_tables(Path(folder)) for folder in folders))


if __name__ == "__main__":
    main(sys.argv[1:])
