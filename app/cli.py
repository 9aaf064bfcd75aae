"""The ``embody`` command: a thin layer over :mod:`facecore`.

Every deliberate error becomes one line on stderr and a non-zero exit, never a traceback
(``EMBODY_DEBUG=1`` shows the traceback of an unexpected one).
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import signal
import sys
import threading
import traceback
from pathlib import Path

import numpy as np

EXIT_ERROR = 1
EXIT_INTERNAL = 3


class _ProgressBar:
    """A tqdm bar on stderr fed by facecore's ``progress(fraction, message)`` callbacks."""

    def __init__(self, title: str):
        self._title = title
        self._bar = None

    def __call__(self, fraction: float, message: str) -> None:
        if self._bar is None:
            from tqdm import tqdm

            self._bar = tqdm(
                total=100, file=sys.stderr, leave=False, bar_format="{desc} {percentage:3.0f}%|{bar}|"
            )
        self._bar.set_description_str(f"{self._title} ({message})", refresh=False)
        self._bar.n = round(100 * fraction)
        self._bar.refresh()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


def _load_model(args):
    import facecore

    bar = _ProgressBar("building face model")
    try:
        return facecore.load_model(getattr(args, "model", None), progress=bar)
    finally:
        bar.close()


def _command_build_model(args) -> int:
    from facecore.model import cache_path, load_model, save_model

    bar = _ProgressBar("building face model")
    try:
        model = load_model(n_faces=args.faces, faces_dir=args.source, progress=bar, rebuild=True)
    finally:
        bar.close()
    target = save_model(model, args.output) if args.output else cache_path(model.key, model.source)
    print(f"built a model of {model.n_faces} faces ({model.source}) -> {target}")
    return 0


def _prepared(source, model):
    """A checked input (``facecore.prepare.read_input``) made ready to blend, with a progress bar
    while an own-topology mesh is registered."""
    from facecore.prepare import prepare

    if source.in_reference_topology:
        return prepare(source, model)
    bar = _ProgressBar(f"registering {source.path.name}")
    try:
        return prepare(source, model, progress=bar)
    finally:
        bar.close()


def _output_folder(path) -> None:
    """Make the folder an export goes in, as ``embody crowd`` does (not for a path that
    ``check_output_path`` will refuse anyway)."""
    from facecore.errors import OutputError

    if Path(path).suffix.lower() not in (".obj", ".glb") or Path(path).parent.is_dir():
        return
    try:
        Path(path).parent.mkdir(parents=True)
    except OSError as error:
        raise OutputError(f"cannot make the folder: {error.strerror or error}", Path(path).parent) from error


def _command_photo(args) -> int:
    import facecore
    from facecore.photo import face_from_photo

    _output_folder(args.output)
    facecore.meshio.check_output_path(args.output)  # before the work, so a bad path costs nothing
    made = face_from_photo(args.photo)
    for message in made.messages:
        print(f"embody: {args.photo}: {message}", file=sys.stderr)
    written = facecore.save_obj(made.face, args.output)
    yaw, pitch, roll = made.camera.yaw_pitch_roll
    print(
        f"wrote {', '.join(str(p) for p in written)}: head turned {yaw:+.0f}° yaw, {pitch:+.0f}° pitch, "
        f"{roll:+.0f}° roll; landmarks fitted to {100 * made.residual:.1f} % of the eye-to-mouth distance "
        f"in {sum(made.timings.values()):.2f} s"
    )
    return 0


def _command_register(args) -> int:
    import facecore
    from facecore.frames import export_scale
    from facecore.prepare import read_input

    _output_folder(args.output)
    facecore.meshio.check_output_path(args.output)
    prepared = _prepared(read_input(args.mesh, args.landmarks), facecore.load_reference())
    face, registration = prepared.face, prepared.registration
    if not prepared.own_mesh:
        facecore.save_obj(prepared.input.face, args.output)
        print(f"{args.mesh} is in the reference topology already; wrote it unchanged to {args.output}")
        return 0
    facecore.save_obj(face, args.output, scale=export_scale(False, args.units))
    diagonal = face.diagonal
    print(
        f"wrote {args.output} in {args.units}: the input read as {registration.frame.describe()}; median distance "
        f"to the input {100 * registration.median_distance / diagonal:.2f} % of the face diagonal, landmark error "
        f"median {100 * np.median(registration.landmark_errors) / diagonal:.2f} %, {registration.turned} folds "
        f"relaxed, {'converged' if registration.converged else 'not converged'}"
    )
    return 0


def _artistic_input(prepared, reference_topology: bool):
    """The artistic face as the blend takes it: on its own mesh unless ``--reference-topology``."""
    from facecore.prepare import blend_input

    return prepared.face if reference_topology else blend_input(prepared)


def _write_glb(blend, args) -> int:
    import facecore

    expressions = facecore.expressions_at(blend, args.threshold)
    path = facecore.export_glb(blend, args.threshold, args.output, expressions=expressions)
    closure = ", ".join(
        f"{c.opening.replace('_', ' ')} {100 * c.ratio:.0f} %"
        if c.closable
        else f"{c.opening.replace('_', ' ')} none"
        for c in expressions.closure
    )
    mesh = "on the artist's own mesh" if blend.own_mesh is not None else "in the reference topology"
    print(
        f"wrote {path} {mesh}, in metres (t={args.threshold:g}, {args.mode}; {blend.describe(args.threshold)}), "
        f"with {len(facecore.arkit.ARKIT_NAMES) - len(facecore.arkit.UNAVAILABLE)} ARKit blendshapes and "
        f"{len(facecore.arkit.VISEME_NAMES)} visemes; closed gap at full closure: {closure}; "
        f"expressions made in {expressions.seconds:.2f} s"
    )
    return 0


def _command_blend(args) -> int:
    import facecore
    from facecore.blend import check_threshold
    from facecore.frames import export_scale
    from facecore.prepare import read_input

    check_threshold(args.threshold)
    facecore.blend.check_amount(args.human_hue)
    if not args.demo and (args.human is None or args.artistic is None):
        raise facecore.ParameterError("give both --human and --artistic, or --demo for the embedded faces")
    _output_folder(args.output)
    glb = Path(args.output).suffix.lower() == ".glb"
    if Path(args.output).suffix.lower() not in (".obj", ".glb"):
        raise facecore.OutputError("export path must end in .obj or .glb", args.output)
    if glb:
        facecore.gltf.check_glb_path(args.output)
    else:
        facecore.meshio.check_output_path(args.output)
    human, artistic = facecore.demo_faces()
    inputs = {
        role: read_input(path) for role, path in (("human", args.human), ("artistic", args.artistic)) if path
    }
    model = _load_model(args)
    if "human" in inputs:
        human = _prepared(inputs["human"], model)
    if "artistic" in inputs:
        artistic = _artistic_input(_prepared(inputs["artistic"], model), args.reference_topology)
    blend = facecore.IdentityBlend(model, human, artistic, mode=args.mode, human_hue=args.human_hue)
    if glb:
        return _write_glb(blend, args)
    result = blend.at(args.threshold)
    written = facecore.save_obj(
        result, args.output, scale=export_scale(blend.own_mesh is not None, args.units)
    )
    if blend.own_mesh is not None:
        units = f"on the artist's own mesh, in its own units ({blend.own_mesh.frame.describe()})"
    else:
        units = f"in {args.units}"
    print(
        f"wrote {', '.join(str(p) for p in written)} {units} (t={args.threshold:g}, {args.mode}; "
        f"{blend.describe(args.threshold)})"
    )
    return 0


def _crowd_humans(value: str):
    """``--humans``: a folder of meshes, or a count of held-out humans when it is not a folder."""
    if not Path(value).is_dir():
        try:
            return int(value)
        except ValueError:
            pass
    return Path(value)


def _command_crowd(args) -> int:
    import facecore
    from facecore.blend import check_threshold
    from facecore.crowd import check_output_folder, crowd_humans, make_crowd
    from facecore.prepare import read_input

    check_threshold(args.threshold)
    humans = _crowd_humans(args.humans)
    crowd_humans(humans)
    check_output_folder(args.output)
    if args.workers is not None and args.workers < 1:
        raise facecore.ParameterError(f"--workers must be at least 1, got {args.workers}")
    source = read_input(args.artistic) if args.artistic else None
    from .render import render_crowd

    model = _load_model(args)
    artistic = facecore.demo_faces()[1]
    if source is not None:
        artistic = _artistic_input(_prepared(source, model), args.reference_topology)
    bar = _ProgressBar("making the crowd")
    try:
        result = make_crowd(
            model,
            artistic,
            humans,
            args.threshold,
            args.output,
            workers=args.workers,
            progress=bar,
            sheet=render_crowd,
            units=args.units,
            mode=args.mode,
            format=args.format,
        )
    finally:
        bar.close()
    print(
        f"wrote {result.count} characters and {result.sheet.name} to {args.output}: "
        f"{result.characters_per_second:.1f} characters per second on {result.workers} "
        f"process{'es' if result.workers > 1 else ''} ({result.seconds:.2f} s, export included)"
    )
    return 0


def _command_bench(args) -> int:
    if args.window:
        _require_display("embody bench --window")
        from .latency import format_window_report, window_benchmark

        report = window_benchmark(args.model, rounds=args.rounds)
        print(json.dumps(report, indent=2) if args.json else format_window_report(report))
        return 0
    if args.expressions:
        from facecore.bench import expression_benchmark, format_expression_report

        report = expression_benchmark(
            _load_model(args),
            rounds=args.rounds,
            progress=None if args.json else (lambda message: print(f"... {message}", file=sys.stderr)),
        )
        print(json.dumps(report, indent=2) if args.json else format_expression_report(report))
        return 0
    from facecore.bench import format_report, run_benchmark

    model = _load_model(args)
    report = run_benchmark(
        model,
        rounds=args.rounds,
        build_faces=tuple(args.build_faces),
        progress=None if args.json else (lambda message: print(f"... {message}", file=sys.stderr)),
    )
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    return 0


def _command_dataset_sheet(args) -> int:
    import facecore
    from facecore.dataset import DATASET_SEED, sample_humans
    from facecore.skin import skin_texture, texture_seed
    from facecore.uvlayout import TexelMap

    from .render import render_sheet, save_png

    facecore.meshio.check_output_path(args.output.with_suffix(".obj"))
    reference = facecore.load_reference()
    layout = TexelMap.of(reference.uv, reference.faces, args.resolution)
    faces, titles = [], []
    for index, vertices in enumerate(sample_humans(reference, args.count)):
        texture, traits = skin_texture(
            vertices, reference.landmarks, layout, texture_seed(index, DATASET_SEED)
        )
        faces.append(facecore.Face(vertices, reference.faces, reference.uv, texture))
        extras = [name for name, on in (("beard", traits.beard > 0), ("freckles", traits.freckles > 0)) if on]
        titles.append(f"#{index}  L*={traits.lightness:.0f} {' '.join(extras)}")
    path = save_png(render_sheet(faces, titles, columns=4), args.output)
    print(f"wrote {path} ({args.count} dataset faces with their generated skins)")
    return 0


def _print_equal_table(evaluate, methods, title: str, level_name: str, levels, rates, percent: bool) -> None:
    """One equal-retention table: a row per level, a column per method, mean +/- std over questionnaires."""
    if title:
        print(title)
    print(f"  {level_name:>8s}  " + "".join(f"{evaluate.method_label(m):>24s}" for m in methods))
    for i, level in enumerate(levels):
        cells = "".join(
            f"{100 * rates[m, :, i].mean():14.1f} +/- {100 * rates[m, :, i].std():4.1f} %"
            for m in range(len(methods))
        )
        print(f"  {100 * level:6.2f} %  {cells}" if percent else f"  {level:8.4f}  {cells}")


def _command_evaluate(args) -> int:
    import importlib.resources
    import shlex
    import time

    import facecore
    from facecore import evaluate
    from facecore.demo import DEMO_MESHES, demo_mesh_path
    from facecore.prepare import read_input

    started = time.perf_counter()
    evaluate.check_counts(args.humans, args.texture_humans, args.questionnaires)
    thresholds = evaluate.check_thresholds(args.thresholds)
    if args.network:
        from .recognition import check_available

        check_available()
    sources = [read_input(path) for path in args.artistic or ()]
    evaluate.check_report_folder(args.output)
    model = _load_model(args)
    if args.artistic:
        styles = [_prepared(source, model).face for source in sources]
    else:
        styles = [facecore.demo_faces()[1]]
        for name in DEMO_MESHES:
            if name != "human":
                with importlib.resources.as_file(demo_mesh_path(name)) as file:
                    styles.append(_prepared(read_input(file), model).face)
    humans = evaluate.held_out_humans(model, args.humans, args.texture_humans)
    network = None
    if args.network:
        from .recognition import NetworkObserver

        network = NetworkObserver(model.reference)
    bar = _ProgressBar("evaluating")
    try:
        result = evaluate.evaluate(
            model,
            humans,
            styles,
            thresholds=thresholds,
            questionnaires=args.questionnaires,
            seed=args.seed,
            network=network,
            progress=bar,
        )
    finally:
        bar.close()
        if network is not None:
            network.close()
    equal = evaluate.equal_retention(result)
    equal_network = evaluate.equal_retention(result, measure="network") if result.has_network else None
    command = "embody " + shlex.join(args.argv)
    paths = evaluate.write_report(result, args.output, equal, command=command, equal_network=equal_network)
    rates = result.recognition_rate()
    methods = result.methods
    observer = "the proportion observer's " if result.has_network else ""
    print(
        f"{len(humans)} humans x {len(styles)} styles, {args.questionnaires} questionnaires; "
        f"{observer}recognition (mean +/- std) at equal geometric style retention:"
    )
    _print_equal_table(evaluate, methods, "", "distance", equal.levels, equal.recognition, True)
    at_zero = "".join(
        f"{evaluate.method_label(m)} {100 * rates[i, :, 0].mean():.1f} %, " for i, m in enumerate(methods)
    )
    print(f"  at t={result.thresholds[0]:g}: {at_zero.rstrip(', ')}")
    if result.has_network:
        _print_equal_table(
            evaluate,
            methods,
            "the network observer's recognition at equal geometric style retention:",
            "distance",
            equal.levels,
            equal.network_recognition,
            True,
        )
        network_rates = result.network_recognition_rate()
        at_zero = "".join(
            f"{evaluate.method_label(m)} {100 * network_rates[i, :, 0].mean():.1f} %, "
            for i, m in enumerate(methods)
        )
        print(f"  at t={result.thresholds[0]:g}: {at_zero.rstrip(', ')}")
        _print_equal_table(
            evaluate,
            methods,
            "the proportion observer's recognition at equal network style distance d(result, artistic):",
            "d",
            equal_network.levels,
            equal_network.recognition,
            False,
        )
        _print_equal_table(
            evaluate,
            methods,
            "the network observer's recognition at equal network style distance d(result, artistic):",
            "d",
            equal_network.levels,
            equal_network.network_recognition,
            False,
        )
        style = result.network_style_rate()
        if style is None:
            print("the network's style question (which style was it made from?): trivial with one style")
        else:
            cells = ", ".join(
                f"{evaluate.method_label(m)} {100 * style[i, 0]:.1f} %" for i, m in enumerate(methods)
            )
            print(
                f"the network tells which of the {len(styles)} styles a result was made from "
                f"(chance {100 / len(styles):.1f} %), at t={result.thresholds[0]:g}: {cells}"
            )
        timing = result.network_observer.get("seconds_per_face", {})
        if timing:
            print(
                f"network observer: {result.network_observer.get('faces_described', 0)} faces, "
                f"{1000 * timing['render']:.0f} ms render + {1000 * timing['descriptor']:.0f} ms descriptor per face"
            )
    print(
        f"wrote {', '.join(str(p) for p in paths)} in {time.perf_counter() - started:.0f} s "
        f"(measurement {result.seconds:.0f} s)"
    )
    return 0


def _require_display(what: str) -> None:
    """A window needs a display: say so in one line instead of letting Qt abort the process."""
    import os

    from facecore.errors import EmbodyError

    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY") or os.environ.get("QT_QPA_PLATFORM")
    ):
        raise EmbodyError(
            f"{what} needs a display (none is set; on a machine without one, run it under xvfb-run)"
        )


def _command_screenshot(args) -> int:
    _require_display("embody screenshot")
    from .start import screenshot

    print(f"wrote {screenshot(args.output, args.human, args.artistic, args.threshold, args.model)}")
    return 0


def _end_start_up() -> None:
    """Collect garbage again if ``entry`` paused it, leaving out what the start made."""
    if not gc.isenabled():
        gc.freeze()
        gc.enable()


def _command_app(args) -> int:
    _require_display("the embody window")
    from facecore.blend import check_threshold
    from facecore.model import default_model_path

    from .state import open_state

    bar = pending = None
    check_threshold(args.threshold)
    if args.model is None and not default_model_path().exists():
        _end_start_up()  # a first start builds the model, for about 40 s: collect while it does
        bar = _ProgressBar("building the face model (first start only)")
    else:
        # Started before Qt and VTK are imported, so that the model's reading overlaps that too.
        pending = open_state(args.human, args.artistic, args.threshold, args.model)

    from .start import open_window, run_until_closed

    try:
        window = open_window(
            args.human, args.artistic, args.threshold, args.model, progress=bar, pending=pending
        )
    finally:
        if bar is not None:
            bar.close()
    _end_start_up()
    if args.time_open:
        from .latency import report_open

        return report_open(window)
    return run_until_closed()


def facecore_version() -> str:
    """The installed version, read without importing the library (``--version`` stays instant)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("embody")
    except PackageNotFoundError:
        return "(not installed)"


class _Version(argparse.Action):
    """``--version``, as argparse's own, with the version read only when asked: reading the
    installed metadata costs some 25 ms of every start."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        help = "show program's version number and exit" if help is None else help
        super().__init__(option_strings=option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        formatter = parser._get_formatter()
        formatter.add_text(f"embody {facecore_version()}")
        parser._print_message(formatter.format_help(), sys.stdout)
        parser.exit()


def build_parser() -> argparse.ArgumentParser:
    # Only what the defaults need: the window's start does without the crowd and the evaluation.
    from facecore.blend import CROWD_MODES, DEFAULT_MODE, MODES
    from facecore.frames import EXPORT_UNITS
    from facecore.model import DEFAULT_FACES
    from facecore.observer import DEFAULT_QUESTIONNAIRES
    from facecore.sweep import DEFAULT_HUMANS, DEFAULT_TEXTURE_HUMANS, DEFAULT_THRESHOLDS

    parser = argparse.ArgumentParser(
        prog="embody",
        description="Put a human's identity into an artistic face with one slider. "
        "With no command, opens the window on the embedded demo faces.",
    )
    parser.add_argument("--version", action=_Version)
    commands = parser.add_subparsers(dest="command")

    build = commands.add_parser("build-model", help="build (and cache) the face model")
    build.add_argument(
        "--faces", type=int, default=DEFAULT_FACES, help=f"sampled humans (default {DEFAULT_FACES})"
    )
    build.add_argument(
        "--from", dest="source", metavar="DIR", help="build from a folder of reference-topology meshes"
    )
    build.add_argument("-o", "--output", metavar="FILE", help="also write the model to FILE (.npz)")
    build.set_defaults(run=_command_build_model)

    blend = commands.add_parser("blend", help="write the identity-embodied face at one threshold")
    blend.add_argument("--human", metavar="MESH", help="the human face (identity)")
    blend.add_argument("--artistic", metavar="MESH", help="the artistic face (style)")
    blend.add_argument(
        "--demo", action="store_true", help="use the embedded demo faces for what is not given"
    )
    blend.add_argument(
        "-t", "--threshold", type=float, required=True, help="1 = pure style, 0 = most identity"
    )
    blend.add_argument(
        "--mode",
        choices=MODES,
        default=DEFAULT_MODE,
        help=f"{DEFAULT_MODE} (default), ie (the paper's identity engineering), "
        "or the linear/transfer baselines",
    )
    blend.add_argument(
        "--human-hue",
        type=float,
        default=0.0,
        metavar="W",
        help="move the hue toward the human's by W² (0 keeps the artistic hue)",
    )
    blend.add_argument("--model", metavar="FILE", help="a model file instead of the cached default")
    blend.add_argument(
        "--reference-topology",
        action="store_true",
        help="write the result in the reference topology, not on the artist's own mesh",
    )
    blend.add_argument(
        "--units",
        choices=EXPORT_UNITS,
        default="m",
        help="units of a result in the reference topology (default m; own-mesh results keep the artist's)",
    )
    blend.add_argument(
        "-o",
        "--output",
        required=True,
        metavar="OUT.obj|OUT.glb",
        help="an OBJ (with MTL and PNG), or a GLB with ARKit blendshapes and visemes (always in metres)",
    )
    blend.set_defaults(run=_command_blend)

    crowd = commands.add_parser(
        "crowd", help="blend many humans into one artistic face: a crowd of characters"
    )
    crowd.add_argument(
        "--artistic", metavar="MESH", help="the artistic face (default: the embedded demo cartoon)"
    )
    crowd.add_argument(
        "--humans",
        required=True,
        metavar="DIR_OR_N",
        help="a folder of human meshes, or a number of held-out sampled humans",
    )
    crowd.add_argument(
        "-t", "--threshold", type=float, required=True, help="1 = pure style, 0 = most identity"
    )
    crowd.add_argument(
        "--mode",
        choices=CROWD_MODES,
        default=DEFAULT_MODE,
        help=f"{DEFAULT_MODE} (default) or ie (the paper's identity engineering)",
    )
    crowd.add_argument(
        "--format",
        choices=("obj", "glb"),
        default="obj",
        help="obj (with MTL and PNG; default) or glb (in metres, with ARKit blendshapes and visemes)",
    )
    crowd.add_argument("--workers", type=int, help="processes (default: every core)")
    crowd.add_argument("--model", metavar="FILE", help="a model file instead of the cached default")
    crowd.add_argument(
        "--reference-topology",
        action="store_true",
        help="write the characters in the reference topology, not on the artist's own mesh",
    )
    crowd.add_argument(
        "--units",
        choices=EXPORT_UNITS,
        default="m",
        help="units of characters in the reference topology (default m; own-mesh ones keep the artist's)",
    )
    crowd.add_argument(
        "-o",
        "--output",
        required=True,
        metavar="OUT/",
        type=Path,
        help="folder for the characters and contact-sheet.png (created if missing)",
    )
    crowd.set_defaults(run=_command_crowd)

    bench = commands.add_parser("bench", help="time the slider update, the model build and load")
    bench.add_argument("--json", action="store_true", help="print the report as JSON")
    bench.add_argument("--rounds", type=int, default=5, help="sweeps and jump rounds (default 5)")
    bench.add_argument(
        "--build-faces",
        type=int,
        nargs="*",
        default=[100, DEFAULT_FACES],
        help="dataset sizes whose build is timed",
    )
    bench.add_argument("--model", metavar="FILE", help="a model file instead of the cached default")
    bench.add_argument(
        "--expressions",
        action="store_true",
        help="time the expression transfer instead: all 53 shapes on a result and on a 50k-vertex own mesh",
    )
    bench.add_argument(
        "--window",
        action="store_true",
        help="time the window instead: slider event to rendered result, and opening (needs a display)",
    )
    bench.set_defaults(run=_command_bench)

    reg = commands.add_parser("register", help="register a face mesh of any topology to the reference")
    reg.add_argument("mesh", metavar="MESH")
    reg.add_argument(
        "--landmarks", metavar="FILE", help="landmark file (default: MESH's .landmarks.json sidecar)"
    )
    reg.add_argument(
        "--units", choices=EXPORT_UNITS, default="m", help="units of the written face (default m)"
    )
    reg.add_argument("-o", "--output", required=True, metavar="OUT.obj")
    reg.set_defaults(run=_command_register)

    photo = commands.add_parser(
        "photo", help="make a human face (OBJ + MTL + PNG, reference topology) from one photograph"
    )
    photo.add_argument("photo", metavar="PHOTO", help="a photograph with a face (PNG, JPEG, …)")
    photo.add_argument("-o", "--output", required=True, metavar="OUT.obj")
    photo.set_defaults(run=_command_photo)

    sheet = commands.add_parser("dataset-sheet", help="render generated dataset skins on their faces")
    sheet.add_argument("-o", "--output", type=Path, required=True, metavar="SHEET.png")
    sheet.add_argument("--count", type=int, default=16)
    sheet.add_argument("--resolution", type=int, default=512, help="texture size of the sheet's skins")
    sheet.set_defaults(run=_command_dataset_sheet)

    evaluation = commands.add_parser(
        "evaluate", help="measure identity against style retention for every method"
    )
    evaluation.add_argument(
        "--humans",
        type=int,
        default=DEFAULT_HUMANS,
        metavar="N",
        help=f"held-out humans (default {DEFAULT_HUMANS})",
    )
    evaluation.add_argument(
        "--artistic",
        nargs="+",
        metavar="MESH",
        help="artistic faces (default: the demo cartoon, and the demo cartoon, goblin and alien meshes registered)",
    )
    evaluation.add_argument(
        "-t",
        "--thresholds",
        type=float,
        nargs="+",
        default=list(DEFAULT_THRESHOLDS),
        metavar="T",
        help="the sweep of t (default: " + " ".join(f"{t:g}" for t in DEFAULT_THRESHOLDS) + ")",
    )
    evaluation.add_argument(
        "--texture-humans",
        type=int,
        default=DEFAULT_TEXTURE_HUMANS,
        metavar="K",
        help=f"humans whose texture retention is measured too (default {DEFAULT_TEXTURE_HUMANS})",
    )
    evaluation.add_argument(
        "--questionnaires",
        type=int,
        default=DEFAULT_QUESTIONNAIRES,
        metavar="Q",
        help=f"questionnaires for the recognition rate's mean and spread (default {DEFAULT_QUESTIONNAIRES})",
    )
    evaluation.add_argument("--seed", type=int, default=0, help="seed of the questionnaires (default 0)")
    evaluation.add_argument("--model", metavar="FILE", help="a model file instead of the cached default")
    evaluation.add_argument(
        "--network",
        action="store_true",
        help="also judge with a second observer, a real face-recognition network (dlib's "
        "ResNet on front-on renders, grey and textured): its recognition and its style "
        "distance, and both observers at equal geometric and at equal network distance "
        '(about 0.1 s per result; needs pip install "embody[evaluate]")',
    )
    evaluation.add_argument(
        "-o",
        "--output",
        type=Path,
        required=True,
        metavar="DIR",
        help="report folder (evaluation.json, .csv, .png)",
    )
    evaluation.set_defaults(run=_command_evaluate)

    shot = commands.add_parser("screenshot", help="render the window to a PNG")
    shot.add_argument("-o", "--output", required=True, metavar="WINDOW.png")
    shot.add_argument("--human", metavar="MESH")
    shot.add_argument("--artistic", metavar="MESH")
    shot.add_argument("-t", "--threshold", type=float, default=0.4)
    shot.add_argument("--model", metavar="FILE", help="a model file instead of the cached default")
    shot.set_defaults(run=_command_screenshot)

    window = commands.add_parser("app", help="open the window (the default with no command)")
    window.add_argument("--human", metavar="MESH")
    window.add_argument("--artistic", metavar="MESH")
    window.add_argument("-t", "--threshold", type=float, default=0.5)
    window.add_argument("--model", metavar="FILE", help="a model file instead of the cached default")
    window.add_argument(
        "--time-open",
        action="store_true",
        help="print the seconds from process start until every viewport has drawn, then quit",
    )
    window.set_defaults(run=_command_app)
    return parser


def entry() -> int:
    """The ``embody`` process: ``main`` with garbage collection paused while it starts.

    A start imports and builds some 330,000 long-lived objects, and the collector's passes over
    them as they grow cost 0.4 s of opening the window. Collection waits until the start is over
    (the window shown, or the command about to run) and then leaves those objects out for good
    (``gc.freeze``): the few thousand the start dropped in cycles stay, and no full collection
    over all of them (0.2 s) can pause a slider drag later.
    """
    gc.disable()
    try:
        return main()
    finally:
        gc.enable()


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the command is, so that its cleanups run as for Ctrl-C."""


def _terminate(signum, frame) -> None:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # a second SIGTERM must not cut the cleanup short
    raise _Terminated


def main(argv: list[str] | None = None) -> int:
    from facecore.errors import EmbodyError

    parser = build_parser()
    given = list(sys.argv[1:] if argv is None else argv)
    # No command is the window's: ``embody --human face.obj`` is ``embody app --human face.obj``.
    window = not given or (given[0].startswith("-") and given[0] not in ("-h", "--help", "--version"))
    args = parser.parse_args(["app", *given] if window else given)
    args.argv = given
    if args.run is not _command_app:
        _end_start_up()
    # A command killed with SIGTERM removes its temporary files as on Ctrl-C; the window's Qt loop
    # cannot take an exception from a handler, and a signal handler needs the main thread.
    terminable = args.run is not _command_app and threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _terminate) if terminable else None
    try:
        return args.run(args)
    except EmbodyError as error:
        print(f"embody: error: {error}", file=sys.stderr)
        return EXIT_ERROR
    except _Terminated:
        print("embody: terminated", file=sys.stderr)
        return 128 + signal.SIGTERM
    except KeyboardInterrupt:
        print("embody: interrupted", file=sys.stderr)
        return 130
    except Exception as error:  # the last guard: one line, not a traceback
        if os.environ.get("EMBODY_DEBUG"):
            traceback.print_exc()
        print(
            f"embody: internal error: {type(error).__name__}: {error} (EMBODY_DEBUG=1 shows details)",
            file=sys.stderr,
        )
        return EXIT_INTERNAL
    finally:
        if terminable:
            signal.signal(signal.SIGTERM, previous or signal.SIG_DFL)


if __name__ == "__main__":
    sys.exit(entry())
