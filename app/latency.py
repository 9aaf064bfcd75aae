"""How long the window takes: slider event to rendered result, split by stage, and opening.

A drag is simulated by setting the slider as Qt would while the user drags (the slider held
down, one step at a time) and letting the event loop run until the result is on screen: the
core solves, the arrays are written (upload), VTK renders and presents the frame in the
viewport's native window (render), and Qt paints the slider, the label and the status bar in
raster (paint). An expression drag is the same on the panel's jawOpen slider, once the result's
expressions are made: the core is then the pose, neutral + Σ weight · target, and the upload has
no texture. Opening is ``embody app --time-open`` in a fresh process: from its start until every
viewport has drawn what showing the window asked for, with the model already cached.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import facecore

from .window import EmbodyWindow  # isort: skip  (before Qt: see window.py)
from .bare_window import OPENED as BARE_OPENED  # isort: skip
from .bare_window import ROLES, seconds_since_process_start  # isort: skip
from .start import application  # isort: skip
from PySide6 import QtCore, QtWidgets  # isort: skip

STAGES = ("core", "upload", "render", "paint", "total")
OPENED = "window-open-seconds"


def _stats(values) -> dict[str, float]:
    values = np.asarray(values) * 1e3
    return {"median_ms": float(np.median(values)), "p90_ms": float(np.percentile(values, 90))}


def drag_latency(
    window: EmbodyWindow, steps: int = 60, step: int = 10, slider=None
) -> dict[str, dict[str, float]]:
    """Median and p90 per stage of ``steps`` steps of ``step`` units of ``slider`` (the threshold's
    by default, where every step is the full result: geometry and the 1024² texture), as a drag."""
    app = QtWidgets.QApplication.instance()
    slider = window.slider if slider is None else slider
    samples = {stage: [] for stage in STAGES}
    start = slider.value()
    slider.setSliderDown(True)
    try:
        for number in range(steps):
            value = (start + (number + 1) * step) % (slider.maximum() + 1)
            began = time.perf_counter()
            slider.setValue(value)
            shown = time.perf_counter()
            app.processEvents()
            ended = time.perf_counter()
            update = window.last_update
            for stage in ("core", "upload", "render"):
                samples[stage].append(update[stage])
            samples["paint"].append(ended - shown)
            samples["total"].append(ended - began)
    finally:
        slider.setSliderDown(False)
    return {stage: _stats(values) for stage, values in samples.items()}


def expression_latency(window: EmbodyWindow, rounds: int) -> list[dict[str, dict[str, float]]]:
    """Drags of the jawOpen slider (``drag_latency``) once the result's expressions are made."""
    app = QtWidgets.QApplication.instance()
    while not window.state.expressions_current:
        app.processEvents()
        time.sleep(0.01)
    jaw = window.posing.sliders["jawOpen"]
    return [drag_latency(window, step=3, slider=jaw) for _ in range(rounds)]


def report_open(window: EmbodyWindow) -> int:
    """Run the event loop of a just-shown window until every viewport has drawn (the frames
    its showing asked for), print the seconds since process start, close it; exit code 0."""
    app = QtWidgets.QApplication.instance()
    framed = set()
    for view in window.views:
        view.ren_win.AddObserver("EndEvent", lambda *_, view=view: framed.add(view))
    while len(framed) < len(window.views):
        app.processEvents(QtCore.QEventLoop.ProcessEventsFlag.WaitForMoreEvents, 50)
    app.processEvents()  # the blit of the last frame, and its window composition
    print(f"{OPENED} {seconds_since_process_start():.3f}", flush=True)
    window.close()
    return 0


def _seconds_printed(command: list[str], marker: str) -> float:
    result = subprocess.run(command, capture_output=True, text=True, timeout=300)
    line = next((line for line in result.stdout.splitlines() if line.startswith(marker)), None)
    if result.returncode != 0 or line is None:
        raise facecore.EmbodyError(f"the window did not open: {result.stderr.strip().splitlines()[-1:]}")
    return float(line.split()[1])


def _summary(times: list[float]) -> dict[str, float]:
    return {
        "median_s": float(np.median(times)),
        "p90_s": float(np.percentile(times, 90)),
        "max_s": float(np.max(times)),
        "runs": len(times),
        "seconds": times,
    }


def open_seconds(model_path: str | None = None, runs: int = 5, floor_faces=None) -> dict[str, dict]:
    """Seconds from process start to a shown, rendered window, over ``runs`` processes of
    ``embody app --time-open`` (on the cached default model, or ``model_path``): median, p90 and
    worst. With ``floor_faces`` (the npz ``bare_window`` reads), each run alternates with one of
    the bare toolkit window on those meshes, so that both are timed under the same load."""
    command = [sys.executable, "-m", "embody", "app", "--time-open"]
    if model_path:
        command += ["--model", str(model_path)]
    bare = [sys.executable, "-m", "embody.bare_window", str(floor_faces)]
    times, floor = [], []
    for _ in range(runs):
        times.append(_seconds_printed(command, OPENED))
        if floor_faces is not None:
            floor.append(_seconds_printed(bare, BARE_OPENED))
    report = {"embody": _summary(times)}
    if floor:
        report["toolkit_floor"] = _summary(floor)
    return report


def write_floor_faces(window: EmbodyWindow, path) -> None:
    """The three meshes ``window`` shows, as ``bare_window`` reads them."""
    arrays = {}
    for role, face in zip(
        ROLES,
        (window.state.shown("human"), window.state.result(), window.state.shown("artistic")),
        strict=True,
    ):
        arrays.update(
            {
                f"{role}_vertices": face.vertices,
                f"{role}_faces": face.faces,
                f"{role}_uv": face.uv,
                f"{role}_texture": face.texture,
            }
        )
    np.savez(path, **arrays)


def window_benchmark(model_path: str | None = None, rounds: int = 3, own_mesh: str | None = "goblin") -> dict:
    """Drag latency on the demo pair (and on an own-topology demo face), plus the opening time."""
    app = application()
    model = facecore.load_model(model_path)
    human, artistic = facecore.demo_faces()
    report = {"display": {"platform": app.platformName()}}
    window = EmbodyWindow(model, human, artistic, 0.5)
    window.resize(1500, 680)
    window.show()
    with tempfile.TemporaryDirectory(prefix="embody-bench-") as folder:
        floor_faces = Path(folder) / "faces.npz"
        try:
            app.processEvents()
            write_floor_faces(window, floor_faces)
            report["display"]["result_viewport_px"] = [
                window.result_view.width(),
                window.result_view.height(),
            ]
            report["display"]["texture_px"] = list(window.result_view.texture_buffer.shape[:2])
            report["rounds"] = [drag_latency(window) for _ in range(rounds)]
            report["expression_rounds"] = expression_latency(window, rounds)
            if own_mesh:
                path = str(facecore.demo.demo_mesh_path(own_mesh))
                window.open_face("artistic", path)
                while window.busy:
                    app.processEvents()
                    time.sleep(0.01)
                report["own_mesh"] = {
                    "name": own_mesh,
                    "vertices": len(window.result_view.points),
                    "rounds": [drag_latency(window) for _ in range(rounds)],
                    "expression_rounds": expression_latency(window, rounds),
                }
        finally:
            window.close()
        report["open"] = open_seconds(model_path, floor_faces=floor_faces)
    return report


def format_window_report(report: dict) -> str:
    """The window benchmark as a few readable lines."""
    lines = [f"display {report['display']}"]

    def rows(title, rounds):
        lines.append(title)
        for stage in STAGES:
            cells = "  ".join(f"{r[stage]['median_ms']:6.1f} / {r[stage]['p90_ms']:6.1f}" for r in rounds)
            lines.append(f"  {stage:7s} median / p90 ms per round: {cells}")

    rows(
        "slider event to rendered result, demo pair (reference topology, 1024² texture), full result",
        report["rounds"],
    )
    rows("expression slider (jawOpen) to rendered pose, demo pair", report["expression_rounds"])
    if "own_mesh" in report:
        own = report["own_mesh"]
        rows(f"same on the {own['name']}'s own mesh ({own['vertices']} vertices), full result", own["rounds"])
        rows(f"expression slider on the {own['name']}'s own mesh", own["expression_rounds"])
    titles = {
        "embody": "window open (process start to rendered window, model cached)",
        "toolkit_floor": "the same three textured viewports drawn by Qt and VTK alone (python -m embody.bare_window)",
    }
    for key, opened in report["open"].items():
        lines.append(
            f"{titles[key]}: median {opened['median_s']:.2f} s, p90 {opened['p90_s']:.2f} s, "
            f"max {opened['max_s']:.2f} s over {opened['runs']} runs"
        )
    return "\n".join(lines)
