"""Evaluation: how much of the artistic style each method keeps, and how recognisable the human stays.

For held-out humans and a few artistic faces, every method (``MODES``) is swept over thresholds t.
**Style retention** is the result's distance from the artistic face (geometry and texture);
**identity** is the recognition rate of a fixed automatic observer in the paper's
three-alternative questionnaire (docs/results.md, "The observers"), and optionally of a face-recognition
network. Methods are compared at equal style retention (``equal_retention``), not at equal t.

This module is the public entry, the names the CLI, the tools and the docs use; each lives in
the module of its concept:

- ``observer``: the questionnaire's trials and both observers' answers to them;
- ``sweep``: running every method over humans × styles × t (``evaluate``, ``Evaluation``) and
  the comparison at equal style retention (``equal_retention``, ``EqualRetention``);
- ``report``: the JSON, the CSV and the plot (``write_report``).
"""

from .observer import (
    DEFAULT_QUESTIONNAIRES,
    PROPORTIONS,
    ProportionObserver,
    draw_trials,
    population_landmarks,
    proportions,
    recognition_rates,
)
from .report import (
    CSV_COLUMNS,
    REPORT_NAMES,
    check_report_folder,
    csv_rows,
    method_label,
    plot,
    report_data,
    write_report,
)
from .sweep import (
    DEFAULT_HUMANS,
    DEFAULT_TEXTURE_HUMANS,
    DEFAULT_THRESHOLDS,
    EQUAL_RETENTION_LEVELS,
    EqualRetention,
    Evaluation,
    check_counts,
    check_thresholds,
    equal_retention,
    evaluate,
    geometry_distance,
    held_out_humans,
)

__all__ = [
    "CSV_COLUMNS",
    "DEFAULT_HUMANS",
    "DEFAULT_QUESTIONNAIRES",
    "DEFAULT_TEXTURE_HUMANS",
    "DEFAULT_THRESHOLDS",
    "EQUAL_RETENTION_LEVELS",
    "PROPORTIONS",
    "REPORT_NAMES",
    "EqualRetention",
    "Evaluation",
    "ProportionObserver",
    "check_counts",
    "check_report_folder",
    "check_thresholds",
    "csv_rows",
    "draw_trials",
    "equal_retention",
    "evaluate",
    "geometry_distance",
    "held_out_humans",
    "method_label",
    "plot",
    "population_landmarks",
    "proportions",
    "recognition_rates",
    "report_data",
    "write_report",
]
