"""``embody bench``: per-update timings of the slider, against a plain reference path, in one run.

The plain path is what a straightforward implementation does on every slider event: float64
basis, full recomputation of the blended feature vectors, NumPy-vectorised Rodrigues, a SciPy
sparse right-hand side and SciPy's SuperLU solve. That solve alone, three right-hand sides, is
the yardstick the slider's figures are given against: on a shared machine whose speed changes
from minute to minute, a ratio measured in the same rounds is what compares across runs.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from threadpoolctl import threadpool_limits

from .blend import DEFAULT_MODE, STAGES, IdentityBlend
from .demo import demo_faces
from .gradients import gradient_operator
from .model import GEOMETRY_SPACES, FaceModel, build_model, read_model, save_model
from .rotations import symmetric_to_matrix
from .solve import CholeskyFactor

SWEEP_STEPS = 200
JUMPS = 200


def _summary(seconds) -> dict:
    values = np.asarray(seconds) * 1e3
    return {
        "median_ms": float(np.median(values)),
        "p90_ms": float(np.percentile(values, 90)),
        "n": len(values),
    }


class PlainBlend:
    """The reference path: identity engineering recomputed from scratch in float64 for every t."""

    def __init__(self, blend: IdentityBlend):
        model = blend.model
        self.blend = blend
        self.bases = {name: model.spaces[name].basis.astype(np.float64) for name in GEOMETRY_SPACES}
        self.deltas = {
            name: blend.coefficients[name][0] - blend.coefficients[name][1] for name in GEOMETRY_SPACES
        }
        sizes = [len(blend.coefficients[name][0]) for name in blend.spaces]
        self.scores = np.split(blend.scores, np.cumsum(sizes)[:-1])
        operator = gradient_operator(model.average, model.reference.faces)
        areas = model.rest.areas
        self.divergence = (operator.T @ sp.diags(np.repeat(areas, 3))).tocsr()
        laplacian = (self.divergence @ operator).tocsc()
        self.factor = CholeskyFactor(laplacian[1:, 1:], backend="superlu")
        self.n = model.reference.n_faces

    def vertices_at(self, t: float) -> np.ndarray:
        vectors = []
        for index, name in enumerate(GEOMETRY_SPACES):
            chosen = self.scores[index] > t
            base = self.blend.artistic_features.space(name)
            vectors.append(base + self.deltas[name][chosen] @ self.bases[name][chosen])
        omega = vectors[0].reshape(self.n, 3)
        stretch = symmetric_to_matrix(vectors[1].reshape(self.n, 6))
        angle = np.linalg.norm(omega, axis=1)
        safe = np.where(angle > 1e-12, angle, 1.0)
        axis = omega / safe[:, None]
        cross = np.zeros((self.n, 3, 3))
        cross[:, 0, 1], cross[:, 0, 2], cross[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
        cross -= cross.transpose(0, 2, 1)
        rotation = (
            np.eye(3)
            + np.sin(angle)[:, None, None] * cross
            + (1 - np.cos(angle))[:, None, None] * (cross @ cross)
        )
        gradients = rotation @ stretch
        rhs = self.divergence @ gradients.transpose(0, 2, 1).reshape(-1, 3)
        vertices = np.zeros((self.n_vertices, 3))
        vertices[1:] = self.factor.solve(np.ascontiguousarray(rhs[1:]))
        return vertices + (self.blend.centroid - vertices.mean(axis=0))

    @property
    def n_vertices(self) -> int:
        return self.blend.model.reference.n_vertices


GEOMETRY_STAGES = ("selection", "pca", "rotations", "rhs", "solve")


def _timed_updates(function, thresholds, stages_of=None):
    total, stages = [], {stage: [] for stage in STAGES}
    for t in thresholds:
        started = time.perf_counter()
        function(t)
        total.append(time.perf_counter() - started)
        if stages_of is not None:
            for stage, seconds in stages_of().items():
                stages[stage].append(seconds)
    return total, stages


def expression_benchmark(model: FaceModel, *, rounds: int = 5, own_mesh: bool = True, progress=None) -> dict:
    """Time the transfer of all 53 expression shapes onto a result.

    On the demo cartoon's result (9,409 vertices), and with ``own_mesh`` on the demo cartoon as an
    artist would bring it, re-triangulated to 49,910 vertices with eyeballs (registered first,
    not timed). Each round transfers at t = 1, 0.5 and 0.

    Returns
    -------
    report : dict
        ``reference`` and ``own_mesh``: median and p90 in milliseconds, the vertex count.
    """
    from .demo import cartoon_head
    from .expressions import expressions_at, transfer_for
    from .registration import register

    say = progress or (lambda message: None)
    human, artistic = demo_faces()
    started = time.perf_counter()
    transfer_for(model)
    report = {"setup_ms": 1000 * (time.perf_counter() - started)}
    styles = {"reference": artistic}
    if own_mesh:
        say("registering the 50k-vertex demo head")
        face, landmarks = cartoon_head(model.reference, eye_detail=4)
        styles["own_mesh"] = register(face, model.reference, landmarks=landmarks)
    for name, style in styles.items():
        say(f"expressions, {name}")
        blend = IdentityBlend(model, human, style)
        for t in (1.0, 0.5, 0.0):  # the result at t is made outside the timing
            blend.vertices_at(t)
        times = []
        for _ in range(rounds):
            for t in (1.0, 0.5, 0.0):
                blend.vertices_at(t) if blend.own_mesh is None else blend.own_vertices_at(t)
                begun = time.perf_counter()
                shapes = expressions_at(blend, t)
                times.append(time.perf_counter() - begun)
        report[name] = {
            **_summary(times),
            "vertices": int(shapes.deltas.shape[1]),
            "shapes": len(shapes.names),
        }
    return report


def format_expression_report(report: dict) -> str:
    lines = [f"expressions: the transfer made once per model in {report['setup_ms']:.0f} ms"]
    for name, label in (("reference", "result in the reference topology"), ("own_mesh", "artist's own mesh")):
        if name in report:
            entry = report[name]
            lines.append(
                f"  {entry['shapes']} shapes, {label} ({entry['vertices']:,} vertices): "
                f"median {entry['median_ms']:.0f} ms, p90 {entry['p90_ms']:.0f} ms"
            )
    return "\n".join(lines)


def run_benchmark(
    model: FaceModel, *, rounds: int = 5, build_faces: tuple[int, ...] = (100,), seed: int = 0, progress=None
) -> dict:
    """Measure the slider update and the model's build, load and memory.

    Identity engineering's update is measured stage by stage against the plain path; the default
    mode's is measured in the same rounds, interleaved with it, and reported as a ratio.

    Parameters
    ----------
    model : FaceModel
        The model the timings use.
    rounds : int
        Sweeps (t from 1 to 0 in 200 steps) and rounds of 200 random jumps, each.
    build_faces : tuple of int
        Dataset sizes whose model build is timed (fresh, not cached).
    progress : callable(str), optional

    Returns
    -------
    report : dict
        Timings in milliseconds as median and p90, and the model figures.
    """
    say = progress or (lambda message: None)
    human, artistic = demo_faces()
    rng = np.random.default_rng(seed)
    with threadpool_limits(limits=1):
        blend = IdentityBlend(model, human, artistic, mode="ie")
        default = IdentityBlend(model, human, artistic)
        plain = PlainBlend(blend)
        sweep = np.linspace(1.0, 0.0, SWEEP_STEPS)
        agreement = max(
            float(np.abs(blend.vertices_at(t) - plain.vertices_at(t)).max()) for t in (1.0, 0.5, 0.1, 0.0)
        )
        say("slider sweeps")

        def full_update_of(which):
            def full_update(t):
                which.vertices_at(t)
                which.texture_at(t)

            return full_update

        full_update, default_full_update = full_update_of(blend), full_update_of(default)

        core_sweep, core_stages, plain_sweep, jumps = [], {s: [] for s in GEOMETRY_STAGES}, [], []
        full_sweep, full_stages, full_jumps = [], {s: [] for s in STAGES}, []
        default_sweep, default_full, yardstick = [], [], []
        rhs = np.ascontiguousarray(model.solver.right_hand_side(blend.features_at(0.5).gradients())[1:])
        for _ in range(rounds):
            yardstick += _timed_updates(lambda t: plain.factor.solve(rhs), sweep)[0]
            total, stages = _timed_updates(blend.vertices_at, sweep, lambda: blend.timings)
            core_sweep += total
            for stage in GEOMETRY_STAGES:
                core_stages[stage] += stages[stage]
            plain_sweep += _timed_updates(plain.vertices_at, sweep)[0]
            default_sweep += _timed_updates(default.vertices_at, sweep)[0]
            jumps += _timed_updates(blend.vertices_at, rng.uniform(0.0, 1.0, JUMPS))[0]
            if blend.artistic_texture is not None:
                total, stages = _timed_updates(full_update, sweep, lambda: blend.timings)
                full_sweep += total
                for stage in STAGES:
                    full_stages[stage] += stages[stage]
                full_jumps += _timed_updates(full_update, rng.uniform(0.0, 1.0, JUMPS))[0]
                default_full += _timed_updates(default_full_update, sweep)[0]
        out = np.empty_like(rhs)
        bare = []
        for _ in range(rounds * SWEEP_STEPS):
            started = time.perf_counter()
            model.solver.factor.solve(rhs, out)
            bare.append(time.perf_counter() - started)

    report = {
        "mesh": {"vertices": model.reference.n_vertices, "triangles": model.reference.n_faces},
        "model": {
            "faces": model.n_faces,
            "memory_mb": model.memory_bytes / 1e6,
            "texture_memory_mb": model.texture_bytes / 1e6,
        },
        "sweep": _summary(core_sweep),
        "sweep_stages": {stage: _summary(values) for stage, values in core_stages.items()},
        "jumps": _summary(jumps),
        "bare_back_substitution": _summary(bare),
        "superlu_yardstick": _summary(yardstick),
        "plain_reference_sweep": _summary(plain_sweep),
        "plain_agreement_cm": agreement,
    }
    if full_sweep:
        report["full_update"] = {
            "sweep": _summary(full_sweep),
            "sweep_stages": {stage: _summary(values) for stage, values in full_stages.items()},
            "jumps": _summary(full_jumps),
            "texture_size": list(blend.texture_image.shape[:2]),
        }
    report["default_mode"] = {"mode": DEFAULT_MODE, "sweep": _summary(default_sweep)}
    if default_full:
        report["default_mode"]["full_update_sweep"] = _summary(default_full)
    report["ratios"] = {
        "default_over_ie_sweep": report["default_mode"]["sweep"]["median_ms"] / report["sweep"]["median_ms"],
        "sweep_over_bare": report["sweep"]["median_ms"] / report["bare_back_substitution"]["median_ms"],
        "plain_over_sweep": report["plain_reference_sweep"]["median_ms"] / report["sweep"]["median_ms"],
    }
    if default_full:
        report["ratios"]["default_over_ie_full"] = (
            report["default_mode"]["full_update_sweep"]["median_ms"]
            / report["full_update"]["sweep"]["median_ms"]
        )
        yard = report["superlu_yardstick"]["median_ms"]
        report["ratios"]["full_over_yardstick"] = report["full_update"]["sweep"]["median_ms"] / yard
        report["ratios"]["default_full_over_yardstick"] = (
            report["default_mode"]["full_update_sweep"]["median_ms"] / yard
        )

    say("cache load")
    with tempfile.TemporaryDirectory() as folder:
        path = save_model(model, Path(folder) / "model.npz")
        loads = []
        for _ in range(rounds):
            started = time.perf_counter()
            read_model(path)
            loads.append(time.perf_counter() - started)
        report["model"]["file_mb"] = path.stat().st_size / 1e6
    report["model"]["cache_load"] = _summary(loads)

    report["build_s"] = {}
    for count in build_faces:
        say(f"model build, {count} faces")
        started = time.perf_counter()
        build_model(count)
        report["build_s"][str(count)] = time.perf_counter() - started
    return report


def format_report(report: dict) -> str:
    """A readable table of :func:`run_benchmark`'s report."""

    def row(label, summary):
        return f"  {label:<34} median {summary['median_ms']:7.3f} ms   p90 {summary['p90_ms']:7.3f} ms"

    lines = [
        f"mesh: {report['mesh']['vertices']} vertices, {report['mesh']['triangles']} triangles; "
        f"model of {report['model']['faces']} faces, {report['model']['file_mb']:.0f} MB on disk",
        "identity engineering's geometry update .at(t):",
        row("slider sweep (1 -> 0, 200 steps)", report["sweep"]),
        *[row(f"  {stage}", summary) for stage, summary in report["sweep_stages"].items()],
        row("random jumps", report["jumps"]),
        row("bare 3-column back-substitution", report["bare_back_substitution"]),
        row("yardstick: SuperLU, 3 columns", report["superlu_yardstick"]),
        row("plain reference path (sweep)", report["plain_reference_sweep"]),
        f"  sweep / bare back-substitution: {report['ratios']['sweep_over_bare']:.2f}x; "
        f"plain / sweep: {report['ratios']['plain_over_sweep']:.1f}x "
        f"(results agree to {report['plain_agreement_cm']:.1e} cm)",
        *(
            [
                "full update .at(t), geometry + texture "
                f"{report['full_update']['texture_size'][0]}x{report['full_update']['texture_size'][1]}:",
                row("slider sweep", report["full_update"]["sweep"]),
                *[row(f"  {stage}", s) for stage, s in report["full_update"]["sweep_stages"].items()],
                row("random jumps", report["full_update"]["jumps"]),
            ]
            if "full_update" in report
            else []
        ),
        f"default mode ({report['default_mode']['mode']}), same rounds:",
        row("geometry, slider sweep", report["default_mode"]["sweep"]),
        *(
            [row("geometry + texture, slider sweep", report["default_mode"]["full_update_sweep"])]
            if "full_update_sweep" in report["default_mode"]
            else []
        ),
        f"  {report['default_mode']['mode']} / identity engineering: geometry "
        f"{report['ratios']['default_over_ie_sweep']:.2f}x"
        + (
            f", full {report['ratios']['default_over_ie_full']:.2f}x; full update / yardstick: "
            f"{report['default_mode']['mode']} {report['ratios']['default_full_over_yardstick']:.2f}x, "
            f"identity engineering {report['ratios']['full_over_yardstick']:.2f}x"
            if "default_over_ie_full" in report["ratios"]
            else ""
        ),
        f"model: geometry {report['model']['memory_mb']:.0f} MB + texture {report['model']['texture_memory_mb']:.0f} MB"
        " in memory",
        row("cache load", report["model"]["cache_load"]),
        *[f"  model build, {count} faces: {seconds:.2f} s" for count, seconds in report["build_s"].items()],
    ]
    return "\n".join(lines)
