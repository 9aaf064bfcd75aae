"""The report of an evaluation: every number as JSON (``report_data``), the tables as CSV
(``csv_rows``) and the figure (``plot``), written atomically into one folder (``write_report``);
and how the methods are named and coloured for people.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from .blend import MODE_LABELS
from .errors import OutputError
from .meshio import atomic_file
from .observer import CANDIDATES
from .sweep import EqualRetention, Evaluation, equal_retention

PAPER_RATES = {"ie": 0.885, "linear": 0.621}
"""The paper's recognition rates (Section 6): identity engineering and linear interpolation."""
REPORT_NAMES = ("evaluation.json", "evaluation.csv", "evaluation.png")
METHOD_LABELS = MODE_LABELS
LABELLED_THRESHOLDS = (0.0, 0.1, 0.3, 0.6)
LABEL_OFFSETS = {"imprint": (-20, 6), "ie": (5, -11), "linear": (4, -11), "transfer": (6, -4)}
DEFAULT_LABEL_OFFSET = (4, -11)
METHOD_COLOURS = {"imprint": "#d62728", "ie": "#1f77b4", "linear": "#ff7f0e", "transfer": "#2ca02c"}
SPARE_COLOURS = ("#9467bd", "#8c564b", "#e377c2", "#17becf")
"""Colours of methods without one in ``METHOD_COLOURS`` (by their index in ``MODES``)."""


def _stats(rates: np.ndarray) -> dict:
    return {"mean": float(rates.mean()), "std": float(rates.std())}


def _round(array, digits: int = 6):
    return np.round(np.asarray(array, np.float64), digits).tolist()


def _finite(value) -> float | None:
    """A float, or None for NaN (JSON has no NaN)."""
    return None if value is None or not np.isfinite(value) else float(value)


def _nan_mean(values: np.ndarray) -> float | None:
    values = np.asarray(values, np.float64)
    return float(np.nanmean(values)) if np.isfinite(values).any() else None


def _nested(array: np.ndarray, digits: int = 6):
    """A NaN-holding array as nested lists with None for NaN."""
    rounded = np.round(np.asarray(array, np.float64), digits)
    return np.where(np.isfinite(rounded), rounded, None).tolist()


def method_label(method: str) -> str:
    """A method's name for people: ``METHOD_LABELS``, or the mode's own name for a mode without one."""
    return METHOD_LABELS.get(method, method)


def method_colour(method: str, index: int) -> str:
    """A method's colour in the plot: ``METHOD_COLOURS``, or a spare one by its index for another."""
    return METHOD_COLOURS.get(method, SPARE_COLOURS[index % len(SPARE_COLOURS)])


def _network_sweep_row(evaluation: Evaluation, m: int, k: int) -> dict:
    """The network observer's numbers of one method at one t (for the JSON's sweep)."""
    distance = evaluation.network_distance[m, :, :, k]
    recognition = evaluation.network_recognition[m, :, :, k]
    styles = evaluation.styles
    row = {
        "network_distance": float(distance.mean()),
        "network_distance_by_style": dict(zip(styles, _round(distance.mean(axis=1), 9))),
        "network_recognition": _stats(recognition.mean(axis=1)),
        "network_recognition_by_style": {style: _stats(recognition[:, s]) for s, style in enumerate(styles)},
        "network_style_recognition": None,
        "network_style_recognition_by_style": None,
        "network_textured_distance": None,
        "network_textured_recognition": None,
    }
    if evaluation.network_style_recognition is not None:
        by_style = evaluation.network_style_recognition[m, :, k]
        row["network_style_recognition"] = float(by_style.mean())
        row["network_style_recognition_by_style"] = dict(zip(styles, _round(by_style)))
    if evaluation.network_textured_distance is not None:
        row["network_textured_distance"] = _nan_mean(evaluation.network_textured_distance[m, :, :, k])
    if evaluation.network_textured_recognition is not None:
        rates = evaluation.network_textured_recognition[m, :, :, k]
        measured = np.isfinite(rates).all(axis=0)
        row["network_textured_recognition"] = _stats(rates[:, measured].mean(axis=1))
    return row


def _equal_rows(evaluation: Evaluation, equal: EqualRetention) -> dict:
    """An equal-retention table as plain data: per method, one row per level."""
    rows = {}
    for m, method in enumerate(evaluation.methods):
        rows[method] = []
        for i, level in enumerate(equal.levels):
            row = {
                f"{equal.measure}_distance": float(level),
                "t": float(equal.thresholds[m, i]),
                "texture_delta_e": _finite(equal.texture_delta_e[m, i]),
                "recognition": _stats(equal.recognition[m, :, i]),
                "recognition_noiseless": _stats(equal.recognition_noiseless[m, :, i]),
            }
            if equal.measure != "geometry" and equal.geometry_distance is not None:
                row["geometry_distance"] = float(equal.geometry_distance[m, i])
            if equal.network_recognition is not None:
                if equal.measure != "network":
                    row["network_distance"] = float(equal.network_distance[m, i])
                row["network_recognition"] = _stats(equal.network_recognition[m, :, i])
            rows[method].append(row)
    return {
        "measure": equal.measure,
        "monotone": dict(zip(evaluation.methods, equal.monotone.tolist())),
        "rows": rows,
    }


def report_data(
    evaluation: Evaluation,
    equal: EqualRetention,
    command: str | None = None,
    equal_network: EqualRetention | None = None,
) -> dict:
    """Every number of an evaluation as plain data (what the JSON holds).

    ``equal`` is the equal-retention table at geometric distance; ``equal_network`` the one at
    network distance (default: computed, for an evaluation with the network observer).
    """
    if equal_network is None and evaluation.has_network:
        equal_network = equal_retention(evaluation, measure="network")
    distance = evaluation.style_distance()
    texture = evaluation.texture_difference()
    rates = evaluation.recognition_rate()
    noiseless = evaluation.recognition_rate(noiseless=True)
    sweep = {}
    for m, method in enumerate(evaluation.methods):
        rows = []
        for k, t in enumerate(evaluation.thresholds):
            row = {
                "t": float(t),
                "geometry_distance": float(distance[m, k]),
                "geometry_distance_by_style": dict(
                    zip(evaluation.styles, _round(evaluation.geometry_distance[m, :, :, k].mean(axis=1), 9))
                ),
                "texture_delta_e": _finite(texture[m, k]),
                "texture_delta_e_by_style": {
                    style: _nan_mean(values)
                    for style, values in zip(evaluation.styles, evaluation.texture_delta_e[m, :, :, k])
                },
                "recognition": _stats(rates[m, :, k]),
                "recognition_by_style": {
                    style: _stats(evaluation.recognition[m, :, s, k])
                    for s, style in enumerate(evaluation.styles)
                },
                "recognition_noiseless": _stats(noiseless[m, :, k]),
            }
            if evaluation.has_network:
                row.update(_network_sweep_row(evaluation, m, k))
            rows.append(row)
        sweep[method] = rows
    equal_table = _equal_rows(evaluation, equal)
    data = {
        "command": command,
        "seconds": evaluation.seconds,
        "methods": {method: method_label(method) for method in evaluation.methods},
        "styles": list(evaluation.styles),
        "humans": list(evaluation.humans),
        "humans_with_texture_measured": evaluation.textured_humans,
        "thresholds": evaluation.thresholds.tolist(),
        "questionnaires": evaluation.questionnaires,
        "trials_per_questionnaire": len(evaluation.styles) * len(evaluation.humans),
        "seed": evaluation.seed,
        "chance": 1.0 / CANDIDATES,
        "paper": PAPER_RATES,
        "style_retention": {
            "geometry": "mean vertex distance from the artistic face / its bounding-box diagonal",
            "texture": "mean CIEDE2000 delta E over the face-area texels, both textures block-averaged "
            f"to {evaluation.texture_resolution} x {evaluation.texture_resolution}",
        },
        "observer": evaluation.observer.describe(),
        "sweep": sweep,
        "equal_retention": {"monotone": equal_table["monotone"], "rows": equal_table["rows"]},
        "per_face": {
            "axes": "method, style, human, t",
            "geometry_distance": _round(evaluation.geometry_distance, 9),
            "texture_delta_e": _nested(evaluation.texture_delta_e),
        },
        "per_questionnaire": {
            "axes": "method, questionnaire, style, t",
            "recognition": _round(evaluation.recognition),
            "recognition_noiseless": _round(evaluation.recognition_noiseless),
        },
        "network_observer": None,
    }
    if not evaluation.has_network:
        return data
    styles = len(evaluation.styles)
    data["style_retention"]["network"] = (
        "Euclidean distance between the descriptors of the result's and the artistic face's renders (grey)"
    )
    data["network_observer"] = {
        **evaluation.network_observer,
        "identity_question": "the same three-alternative trials as the proportion observer's (same seed, same "
        "distractors); the pick is the candidate whose descriptor is nearest the human's",
        "style_question": f"which of the {styles} artistic faces a result was made from: the nearest artistic "
        f"descriptor (chance 1/{styles})" + ("; trivial with one style, not reported" if styles < 2 else ""),
        "textured": "the humans with a texture and the styles with a colour are also rendered textured; their "
        "recognition is among the textured humans only (at least 3), with trials of its own",
        "descriptors": {
            "humans": _round(evaluation.network_humans, 8),
            "artistic": _round(evaluation.network_artistic, 8),
        },
    }
    data["equal_network_retention"] = _equal_rows(evaluation, equal_network)
    data["per_face"]["network_distance"] = _round(evaluation.network_distance, 9)
    data["per_face"]["network_textured_distance"] = (
        None
        if evaluation.network_textured_distance is None
        else _nested(evaluation.network_textured_distance, 9)
    )
    data["per_questionnaire"]["network_recognition"] = _round(evaluation.network_recognition)
    data["per_questionnaire"]["network_textured_recognition"] = (
        None
        if evaluation.network_textured_recognition is None
        else _nested(evaluation.network_textured_recognition)
    )
    data["network_style_recognition"] = {
        "axes": "method, style, t",
        "chance": 1.0 / styles,
        "rates": None
        if evaluation.network_style_recognition is None
        else _round(evaluation.network_style_recognition),
    }
    return data


CSV_COLUMNS = (
    "table",
    "method",
    "style",
    "t",
    "geometry_distance",
    "texture_delta_e",
    "recognition_mean",
    "recognition_std",
    "noiseless_mean",
    "noiseless_std",
    "network_distance",
    "network_recognition_mean",
    "network_recognition_std",
    "network_style_recognition",
    "network_textured_distance",
    "network_textured_recognition_mean",
    "network_textured_recognition_std",
)
"""The CSV's columns: the first ten are the proportion observer's (as they always were); the
``network_`` ones are empty for an evaluation without the network observer."""


def _number(value) -> str:
    return "" if value is None or not np.isfinite(value) else f"{value:.6g}"


def _mean_std(rates) -> tuple[str, str]:
    if rates is None:
        return "", ""
    rates = np.asarray(rates, np.float64)
    return _number(rates.mean()), _number(rates.std())


def csv_rows(
    evaluation: Evaluation, equal: EqualRetention, equal_network: EqualRetention | None = None
) -> list[dict]:
    """The sweep (overall and per style) and the equal-retention tables as CSV rows.

    Tables: ``sweep``; ``equal_retention`` (at equal geometric distance); and with the network
    observer ``equal_network_retention`` (at equal network distance, default computed).
    """
    if equal_network is None and evaluation.has_network:
        equal_network = equal_retention(evaluation, measure="network")
    rows = []
    distance, texture = evaluation.style_distance(), evaluation.texture_difference()
    rates, noiseless = evaluation.recognition_rate(), evaluation.recognition_rate(noiseless=True)
    network = evaluation.has_network

    def network_cells(m: int, k: int, s: int | None) -> tuple:
        if not network:
            return ("",) * 7
        pick = slice(None) if s is None else s
        recognition = evaluation.network_recognition[m, :, pick, k]
        if s is None:
            recognition = recognition.mean(axis=1)
        style = evaluation.network_style_recognition
        textured_distance = textured_rates = None
        if evaluation.network_textured_distance is not None:
            textured_distance = _nan_mean(evaluation.network_textured_distance[m, pick, :, k])
        if evaluation.network_textured_recognition is not None:
            values = evaluation.network_textured_recognition[m, :, pick, k]
            values = values[:, np.isfinite(values).all(axis=0)].mean(axis=1) if s is None else values
            textured_rates = values if np.isfinite(values).all() and values.size else None
        return (
            _number(evaluation.network_distance[m, pick, :, k].mean()),
            *_mean_std(recognition),
            "" if style is None else _number(style[m, pick, k].mean()),
            _number(textured_distance),
            *_mean_std(textured_rates),
        )

    for m, method in enumerate(evaluation.methods):
        for k, t in enumerate(evaluation.thresholds):
            rows.append(
                dict(
                    zip(
                        CSV_COLUMNS,
                        (
                            "sweep",
                            method,
                            "all",
                            _number(t),
                            _number(distance[m, k]),
                            _number(texture[m, k]),
                            *_mean_std(rates[m, :, k]),
                            *_mean_std(noiseless[m, :, k]),
                            *network_cells(m, k, None),
                        ),
                    )
                )
            )
            for s, style in enumerate(evaluation.styles):
                rows.append(
                    dict(
                        zip(
                            CSV_COLUMNS,
                            (
                                "sweep",
                                method,
                                style,
                                _number(t),
                                _number(evaluation.geometry_distance[m, s, :, k].mean()),
                                _number(_nan_mean(evaluation.texture_delta_e[m, s, :, k])),
                                *_mean_std(evaluation.recognition[m, :, s, k]),
                                *_mean_std(evaluation.recognition_noiseless[m, :, s, k]),
                                *network_cells(m, k, s),
                            ),
                        )
                    )
                )
    for table, levels in (("equal_retention", equal), ("equal_network_retention", equal_network)):
        if levels is None:
            continue
        for m, method in enumerate(evaluation.methods):
            for i in range(len(levels.levels)):
                network_rates = (
                    None if levels.network_recognition is None else levels.network_recognition[m, :, i]
                )
                rows.append(
                    dict(
                        zip(
                            CSV_COLUMNS,
                            (
                                table,
                                method,
                                "all",
                                _number(levels.thresholds[m, i]),
                                _number(levels.geometry_distance[m, i]),
                                _number(levels.texture_delta_e[m, i]),
                                *_mean_std(levels.recognition[m, :, i]),
                                *_mean_std(levels.recognition_noiseless[m, :, i]),
                                ""
                                if levels.network_distance is None
                                else _number(levels.network_distance[m, i]),
                                *_mean_std(network_rates),
                                "",
                                "",
                                "",
                                "",
                            ),
                        )
                    )
                )
    return rows


def _curves(ax, evaluation: Evaluation, x_values: np.ndarray, rates: np.ndarray, paper: bool = True) -> None:
    """One panel: each method's mean ± std rate (M, Q, T) (in %) against x (M, T), in order of t."""
    for m, method in enumerate(evaluation.methods):
        # In order of t: a curve that doubles back in x (texture ΔE need not grow as t falls) shows it.
        x = x_values[m]
        if not np.isfinite(x).all():
            continue
        colour = method_colour(method, m)
        mean, std = rates[m].mean(axis=0), rates[m].std(axis=0)
        ax.fill_between(x, mean - std, mean + std, color=colour, alpha=0.15, linewidth=0)
        ax.plot(x, mean, "o-", color=colour, markersize=3.5, label=method_label(method))
        for k, t in enumerate(evaluation.thresholds):
            if t in LABELLED_THRESHOLDS:
                ax.annotate(
                    f"t={t:g}",
                    (x[k], mean[k]),
                    textcoords="offset points",
                    xytext=LABEL_OFFSETS.get(method, DEFAULT_LABEL_OFFSET),
                    fontsize=7,
                    color=colour,
                )
    ax.axhline(100 / CANDIDATES, color="0.4", linestyle=":", linewidth=1, label="chance (1 in 3)")
    if paper:
        for method, rate in PAPER_RATES.items():
            ax.axhline(
                100 * rate,
                color=method_colour(method, 0),
                linestyle="--",
                linewidth=0.8,
                alpha=0.7,
                label=f"paper, {method_label(method)} (users' t)",
            )
    ax.set_xlim(left=0)
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)


def plot(evaluation: Evaluation, equal: EqualRetention, equal_network: EqualRetention | None = None) -> bytes:
    """The report's figure as PNG bytes: recognition against geometric and texture style retention;
    with the network observer a second row of its recognition, and both observers against the
    network's style distance too."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    network = evaluation.has_network
    if network and equal_network is None:
        equal_network = equal_retention(evaluation, measure="network")
    figure = Figure(figsize=(17, 10) if network else (12, 5), dpi=110)
    FigureCanvasAgg(figure)
    grid = (
        figure.subplots(2, 3, squeeze=False) if network else figure.subplots(1, 2, sharey=True, squeeze=False)
    )
    rates = 100 * evaluation.recognition_rate()
    geometry = 100 * evaluation.style_distance()
    geometry_label = "geometry: mean vertex distance from the artistic face (% of its diagonal)"
    texture_label = f"texture: mean CIEDE2000 ΔE from the artistic face ({evaluation.texture_resolution}²)"
    if not network:
        panels = [
            (grid[0, 0], geometry, rates, geometry_label, equal),
            (grid[0, 1], evaluation.texture_difference(), rates, texture_label, None),
        ]
    else:
        distance = evaluation.network_style_distance()
        network_rates = 100 * evaluation.network_recognition_rate()
        network_label = "network: mean descriptor distance from the artistic face"
        panels = [
            (grid[0, 0], geometry, rates, geometry_label, equal),
            (grid[0, 1], distance, rates, network_label, equal_network),
            (grid[0, 2], evaluation.texture_difference(), rates, texture_label, None),
            (grid[1, 0], geometry, network_rates, geometry_label, equal),
            (grid[1, 1], distance, network_rates, network_label, equal_network),
        ]
    for ax, x_values, y_values, label, levels in panels:
        _curves(ax, evaluation, x_values, y_values)
        ax.set_xlabel(label)
        if levels is not None:
            scale = 100 if levels.measure == "geometry" else 1
            for level in scale * levels.levels:
                ax.axvline(level, color="0.75", linewidth=0.6, zorder=0)
    grid[0, 0].set_ylabel(
        "proportion observer: recognition (%), mean ± std"
        if network
        else "recognition rate (%), mean ± std over questionnaires"
    )
    grid[0, 0].legend(loc="lower right", fontsize=8)
    if network:
        grid[1, 0].set_ylabel("network observer: recognition (%), mean ± std")
        _style_panel(grid[1, 2], evaluation)
    figure.suptitle(
        f"Identity against style: {len(evaluation.humans)} held-out humans × {len(evaluation.styles)} styles, "
        f"{evaluation.questionnaires} three-alternative questionnaires "
        f"(grey lines = equal-retention levels{'; top: the proportion observer, bottom: the network' if network else ''})",
        fontsize=10,
    )
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    return buffer.getvalue()


def _style_panel(ax, evaluation: Evaluation) -> None:
    """The network's style question (which artistic face was this made from?) against t."""
    styles = len(evaluation.styles)
    ax.set_xlabel("t")
    ax.set_ylabel(f"network: the result's style told among {styles} (%)")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 105)
    ax.grid(alpha=0.3)
    rates = evaluation.network_style_rate()
    if rates is None:
        ax.text(
            0.5,
            0.5,
            "one style: the style question is trivial",
            ha="center",
            va="center",
            transform=ax.transAxes,
        )
        return
    for m, method in enumerate(evaluation.methods):
        ax.plot(
            evaluation.thresholds,
            100 * rates[m],
            "o-",
            color=method_colour(method, m),
            markersize=3.5,
            label=method_label(method),
        )
    ax.axhline(100 / styles, color="0.4", linestyle=":", linewidth=1, label=f"chance (1 in {styles})")
    ax.legend(loc="lower right", fontsize=8)


def check_report_folder(folder: str | Path) -> Path:
    """Validate (and create) the report folder before any work is done for it.

    Raises
    ------
    OutputError
        It is a file, cannot be created, or is not writable.
    """
    import os

    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise OutputError("is a file, not a folder", folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise OutputError(f"cannot create the folder ({error.strerror})", folder) from None
    if not os.access(folder, os.W_OK):
        raise OutputError("folder is not writable", folder)
    return folder


def write_report(
    evaluation: Evaluation,
    folder: str | Path,
    equal: EqualRetention | None = None,
    command: str | None = None,
    equal_network: EqualRetention | None = None,
) -> list[Path]:
    """Write ``evaluation.json``, ``evaluation.csv`` and ``evaluation.png`` into ``folder``, atomically.

    ``equal`` and ``equal_network`` are the equal-retention tables at geometric and at network
    distance (computed when not given; the second only with the network observer).

    Returns
    -------
    paths : list of Path
    """
    folder = check_report_folder(folder)
    equal = equal if equal is not None else equal_retention(evaluation)
    if equal_network is None and evaluation.has_network:
        equal_network = equal_retention(evaluation, measure="network")
    paths = [folder / name for name in REPORT_NAMES]
    text = json.dumps(report_data(evaluation, equal, command, equal_network), indent=1)
    table = io.StringIO()
    writer = csv.DictWriter(table, fieldnames=CSV_COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(csv_rows(evaluation, equal, equal_network))
    figure = plot(evaluation, equal, equal_network)
    for path, content in zip(paths, (text.encode(), table.getvalue().encode(), figure)):
        with atomic_file(path) as stream:
            stream.write(content)
    return paths
