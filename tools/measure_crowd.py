"""Measure what a crowd character costs and how fast `embody crowd` makes them (docs/crowd.md).

1. Stages, in this process on one thread (BLAS and numba limited to 1), each repeated: the model
   load, a held-out human's shape and skin (at the working resolution and at 1024²), the slider
   path (IdentityBlend construction + at(t)) against the crowd's single-t path stage by stage,
   the preview, OBJ text (trimesh against the vectorised writer), PNG encoding (Pillow and
   embody's writer at several levels) and a whole save_obj.
2. Worker start-up: a fork pool of the prepared process against a spawn pool whose workers import
   facecore, load the model and prepare the style themselves.
3. Whole crowds of N sampled humans with 1 and 2 workers, alternating, ROUNDS times each, with
   the CPU time they took (this process and the workers).
4. One crowd with its contact sheet: the whole call, and the seconds after its last character.
5. The whole command, start-up included: ``embody crowd --humans COMMAND_HUMANS -t T -o TMP``
   run ROUNDS times in fresh processes, its wall time (median, p90) and CPU time (the command's
   processes together), with the load average before each run; with ``--baseline DIR``, another
   version's packages (DIR/embody, DIR/facecore) run alternately with it, on the same load.
6. A timeline of one crowd as the command makes it, in a fresh process: the imports, the model
   load, the style, the first character (made here), each character's arrival and the sheet.

    python tools/measure_crowd.py [--humans 100] [--rounds 3] [--repeats 9] [-t 0.2] [--no-isal]
                                  [--command-humans 20] [--baseline DIR]
                                  [--skip stages startup crowds sheet command timeline] [--json]
"""

import argparse
import io
import json
import multiprocessing
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# Run as a script, the folder on sys.path is tools/: put this checkout's packages first.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numba
import numpy as np
import trimesh
from PIL import Image
from threadpoolctl import threadpool_limits

import facecore
from facecore import crowd, meshio
from facecore.dataset import HELD_OUT_SEED_BASE, held_out_human
from facecore.model import cache_path, read_model
from facecore.skin import skin_colours, skin_texture, texture_seed
from facecore.texture import FixedHueSynthesis
from facecore.uvlayout import full_map


def timed(function, repeats):
    """Median and p90 in ms of ``repeats`` calls, and the last result."""
    times, result = [], None
    for _ in range(repeats):
        started = time.perf_counter()
        result = function()
        times.append(time.perf_counter() - started)
    times = 1000 * np.array(times)
    return {
        "median_ms": float(np.median(times)),
        "p90_ms": float(np.percentile(times, 90)),
        "n": repeats,
    }, result


def stages(model, style, t, repeats):
    reference = model.reference
    work = model.texture.work_map
    out = {}
    out["model_load"], _ = timed(
        lambda: read_model(cache_path(model.key, model.source)), max(3, repeats // 3)
    )
    counter = iter(range(10_000))
    out["shape"], vertices = timed(lambda: held_out_human(reference, next(counter)), repeats)
    out["skin_working_resolution"], _ = timed(
        lambda: skin_colours(vertices, reference.landmarks, work, texture_seed(1, HELD_OUT_SEED_BASE)),
        repeats,
    )
    out["skin_1024"], (skin, _) = timed(
        lambda: skin_texture(vertices, reference.landmarks, full_map(), texture_seed(1, HELD_OUT_SEED_BASE)),
        3,
    )
    human = facecore.Face(vertices, reference.faces, reference.uv, skin, name="held-out 1024")
    out["identity_blend_construct"], _blend = timed(
        lambda: facecore.IdentityBlend(model, human, style.artistic), 3
    )
    out["identity_blend_at"], _ = timed(lambda: facecore.IdentityBlend(model, human, style.artistic).at(t), 3)

    out["features_and_repair"], repaired = timed(lambda: model.identity_features(vertices), repeats)
    out["projection_geometry"], _ = timed(
        lambda: [model.spaces[n].project(repaired.space(n)) for n in ("logR", "S")], repeats
    )
    tone = np.stack(crowd._saturation_value(crowd._skin_bytes(vertices, model, 1)))
    out["projection_texture"], _ = timed(lambda: model.texture.project(tone), repeats)
    # The crowd's path: IdentityBlend given the human's tone, one update at t.
    shape = facecore.Face(vertices, reference.faces, reference.uv)
    out["blend_set_up_from_tone"], blend = timed(
        lambda: facecore.IdentityBlend(model, shape, style.style, human_tone=tone), repeats
    )
    out["fixed_hue_synthesis_set_up"], _ = timed(
        lambda: FixedHueSynthesis(style.texture.saturation, style.texture.value, style.texture.hue, work),
        repeats,
    )
    out["gradients_and_solve"], _ = timed(lambda: blend.vertices_at(t), repeats)
    out["texture_synthesis"], _ = timed(lambda: blend.texture_at(t), repeats)
    out["character_total"], face = timed(lambda: style.sampled_character(next(counter), t), repeats)
    out["preview"], _ = timed(lambda: crowd._preview(face), repeats)

    def trimesh_obj():
        mesh = trimesh.Trimesh(
            face.vertices, face.faces, visual=trimesh.visual.TextureVisuals(uv=face.uv), process=False
        )
        return trimesh.exchange.obj.export_obj(mesh, include_normals=False, include_texture=True, digits=10)

    out["obj_text_trimesh"], _ = timed(trimesh_obj, max(3, repeats // 3))
    meshio._TOPOLOGY_CACHE.clear()
    out["obj_text_vectorised_first"], _ = timed(lambda: meshio._obj_files(face, Path("x.obj"), 0), 1)
    out["obj_text_vectorised"], _ = timed(lambda: meshio._obj_files(face, Path("x.obj"), 0), repeats)
    png = {}
    for level in (1, 6):

        def pillow(level=level):
            stream = io.BytesIO()
            Image.fromarray(face.texture).save(stream, format="PNG", compress_level=level)
            return stream.getvalue()

        png[f"pillow_{level}"], data = timed(pillow, max(3, repeats // 3))
        png[f"pillow_{level}"]["bytes"] = len(data)
    fast = meshio._fast_zlib
    for level in (0, 1, 6):
        meshio._fast_zlib = None
        png[f"zlib_{level}"], data = timed(lambda level=level: meshio.png_bytes(face.texture, level), repeats)
        png[f"zlib_{level}"]["bytes"] = len(data)
        meshio._fast_zlib = fast
        if fast is not None and level in meshio.FAST_ZLIB_LEVELS:
            png[f"isal_{level}"], data = timed(
                lambda level=level: meshio.png_bytes(face.texture, level), repeats
            )
            png[f"isal_{level}"]["bytes"] = len(data)
    out["png"] = png
    with tempfile.TemporaryDirectory() as folder:
        out["save_obj_level_1"], _ = timed(
            lambda: facecore.save_obj(face, Path(folder) / "c.obj", png_level=1), repeats
        )
    return out


def _spawned_worker_ready(model_path):
    """What a spawned worker has to do before its first character."""
    import facecore as core
    from facecore.crowd import CrowdStyle

    model = core.load_model(model_path)
    CrowdStyle(model, core.demo_faces()[1])
    return os.getpid()


def startup(model):
    out = {}
    started = time.perf_counter()
    with multiprocessing.get_context("fork").Pool(2, initializer=crowd._limit_threads) as pool:
        pool.map(abs, [1, 2], chunksize=1)
        out["fork_pool_ready_s"] = time.perf_counter() - started
    started = time.perf_counter()
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        pool.map(_spawned_worker_ready, [cache_path(model.key, model.source)] * 2, chunksize=1)
        out["spawn_pool_ready_s"] = time.perf_counter() - started
    return out


def sheet(model, style, count, t):
    """One crowd of ``count`` characters with its contact sheet: the whole call, the characters'
    seconds, and the sheet's own after the last character (drawn by then but for the drawing
    itself, then its PNG written)."""
    from embody.render import render_crowd

    seen = {}

    def progress(fraction, message):
        if fraction == 1.0:
            seen["last_character"] = time.perf_counter()

    with tempfile.TemporaryDirectory() as folder:
        started = time.perf_counter()
        result = crowd.make_crowd(
            model, style, count, t, Path(folder) / "crowd", progress=progress, sheet=render_crowd
        )
        finished = time.perf_counter()
        seen["characters_s"] = result.seconds
        seen["whole_s"] = finished - started
        seen["after_last_character_s"] = finished - seen.pop("last_character")
        seen["sheet_bytes"] = result.sheet.stat().st_size
    return seen


def command(count, t, rounds, baseline=None):
    """``embody crowd`` end to end in fresh processes: wall and CPU seconds of each run, for this
    checkout and, alternating with it run by run, for ``baseline`` (a folder holding another
    version's ``embody`` and ``facecore`` packages, put first on its PYTHONPATH)."""
    versions = {"this checkout": None} | ({"baseline": str(baseline)} if baseline else {})
    runs = {name: [] for name in versions}
    with tempfile.TemporaryDirectory() as folder:
        out = Path(folder) / "crowd"
        for _ in range(rounds):
            for name, path in versions.items():
                environment = dict(os.environ)
                environment.pop("PYTHONPATH", None)
                if path:
                    environment["PYTHONPATH"] = path
                shutil.rmtree(out, ignore_errors=True)
                load = os.getloadavg()[0]
                before = resource.getrusage(resource.RUSAGE_CHILDREN)
                started = time.perf_counter()
                subprocess.run(
                    ["embody", "crowd", "--humans", str(count), "-t", str(t), "-o", str(out)],
                    check=True,
                    env=environment,
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                )
                wall = time.perf_counter() - started
                after = resource.getrusage(resource.RUSAGE_CHILDREN)
                cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
                runs[name].append({"wall_s": wall, "cpu_s": cpu, "load_average_before": load})
    report = {}
    for name, items in runs.items():
        walls = np.array([run["wall_s"] for run in items])
        report[name] = {
            "median_s": float(np.median(walls)),
            "p90_s": float(np.percentile(walls, 90)),
            "cpu_median_s": float(np.median([run["cpu_s"] for run in items])),
            "runs": items,
        }
    return {"humans": count, "versions": report}


TIMELINE = """
import json, resource, sys, tempfile, time
from pathlib import Path
zero = time.perf_counter()
marks = []
def mark(name):
    marks.append({"step": name, "s": time.perf_counter() - zero})
import embody.cli, facecore
from facecore.crowd import CrowdStyle, make_crowd
from embody.render import render_crowd
mark("imported")
model = facecore.load_model()
mark("model loaded")
artistic = facecore.demo_faces()[1]
mark("demo faces")
style = CrowdStyle(model, artistic)
mark("style prepared")
def progress(fraction, message):
    if message.endswith("characters"):
        mark("character " + message.split("/")[0] + " received")
def sheet(faces, titles):
    mark("sheet called")
    image = render_crowd(faces, titles)
    mark("sheet drawn")
    return image
with tempfile.TemporaryDirectory() as folder:
    make_crowd(model, style, int(sys.argv[2]), float(sys.argv[1]), Path(folder) / "crowd",
               progress=progress, sheet=sheet)
    mark("crowd written")
usage = resource.getrusage(resource.RUSAGE_CHILDREN)
print(json.dumps({"marks": marks, "cpu_s": time.process_time(),
                  "workers_cpu_s": usage.ru_utime + usage.ru_stime}))
"""


def timeline(t, count):
    """One crowd made as ``embody crowd`` makes it, in a fresh process: the seconds at each step
    from its start (imports, model load, style, each character received, the sheet), its CPU
    seconds and its workers'."""
    done = subprocess.run(
        [sys.executable, "-c", TIMELINE, str(t), str(count)], check=True, capture_output=True, text=True
    )
    return json.loads(done.stdout)


def crowds(model, style, count, t, rounds):
    runs = {1: [], 2: []}
    for _ in range(rounds):
        for workers in (1, 2):
            load = os.getloadavg()[0]
            before = os.times()
            with tempfile.TemporaryDirectory() as folder:
                result = crowd.make_crowd(model, style, count, t, Path(folder) / "crowd", workers=workers)
            after = os.times()
            # CPU time of this process and of the (joined) workers: what the characters cost
            # however many other processes share the cores.
            cpu = sum(after[i] - before[i] for i in range(4))
            runs[workers].append(
                {
                    "characters_per_second": result.characters_per_second,
                    "seconds": result.seconds,
                    "workers": result.workers,
                    "load_average_before": load,
                    "cpu_ms_per_character": 1000 * cpu / count,
                }
            )
    summary = {}
    for workers, items in runs.items():
        rates = np.array([item["characters_per_second"] for item in items])
        cpu = np.array([item["cpu_ms_per_character"] for item in items])
        # p90 of the run time, as a rate: the 10th percentile of characters per second.
        summary[workers] = {
            "median": float(np.median(rates)),
            "p90": float(np.percentile(rates, 10)),
            "min": float(rates.min()),
            "cpu_ms_per_character": float(np.median(cpu)),
            "runs": items,
        }
    return summary


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--humans", type=int, default=100)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("-t", type=float, default=0.2)
    parser.add_argument("--command-humans", type=int, default=20, help="humans of the whole command")
    parser.add_argument(
        "--baseline", type=Path, help="a folder with another version's embody and facecore, run alternately"
    )
    parser.add_argument(
        "--skip",
        nargs="*",
        default=[],
        choices=["stages", "startup", "crowds", "sheet", "command", "timeline"],
    )
    parser.add_argument(
        "--no-isal", action="store_true", help="crowds with zlib's deflate even if isal is installed"
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    report = {
        "load_average": os.getloadavg(),
        "isal": meshio._fast_zlib is not None,
        "threading_layer_forced": numba.config.THREADING_LAYER,
    }
    if "command" not in args.skip:  # first: before this process holds the model and the cores
        report["command"] = command(args.command_humans, args.t, args.rounds, args.baseline)
    if "timeline" not in args.skip:
        report["timeline"] = timeline(args.t, args.command_humans)
    model = facecore.load_model()
    style = crowd.CrowdStyle(model, facecore.demo_faces()[1])
    if "stages" not in args.skip:
        numba.set_num_threads(1)
        with threadpool_limits(1):
            report["stages"] = stages(model, style, args.t, args.repeats)
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    if "startup" not in args.skip:
        report["startup"] = startup(model)
    if args.no_isal:
        meshio._fast_zlib = None
        report["isal"] = False
    if "crowds" not in args.skip:
        report["crowds"] = crowds(model, style, args.humans, args.t, args.rounds)
    if "sheet" not in args.skip:
        report["sheet"] = sheet(model, style, args.humans, args.t)
    report["load_average_after"] = os.getloadavg()
    if args.json:
        print(json.dumps(report, indent=1))
        return
    for name, value in report.items():
        if name == "stages":
            for stage, numbers in value.items():
                if stage == "png":
                    for codec, n in numbers.items():
                        print(
                            f"  png {codec:>9}: {n['median_ms']:8.1f} / {n['p90_ms']:8.1f} ms  {n['bytes']:>9,d} bytes"
                        )
                else:
                    print(
                        f"  {stage:>27}: {numbers['median_ms']:8.1f} / {numbers['p90_ms']:8.1f} ms (n={numbers['n']})"
                    )
        elif name == "command":
            for version, numbers in value["versions"].items():
                walls = ", ".join(
                    f"{r['wall_s']:.2f} (load {r['load_average_before']:.1f})" for r in numbers["runs"]
                )
                print(
                    f"  embody crowd --humans {value['humans']} -t {args.t}, {version}: median "
                    f"{numbers['median_s']:.2f} s, p90 {numbers['p90_s']:.2f} s, "
                    f"{numbers['cpu_median_s']:.2f} CPU s  [{walls}]"
                )
        elif name == "timeline":
            previous = 0.0
            for item in value["marks"]:
                print(f"  {item['step']:>24}: {item['s']:6.2f} s  (+{item['s'] - previous:.2f})")
                previous = item["s"]
            print(f"  CPU: {value['cpu_s']:.2f} s here, {value['workers_cpu_s']:.2f} s in the workers")
        elif name == "crowds":
            for workers, numbers in value.items():
                rates = ", ".join(
                    f"{r['characters_per_second']:.1f} (load {r['load_average_before']:.1f})"
                    for r in numbers["runs"]
                )
                print(
                    f"  {args.humans} humans, {workers} worker(s): median {numbers['median']:.1f}, "
                    f"p90 (slow) {numbers['p90']:.1f} characters/s, {numbers['cpu_ms_per_character']:.0f} CPU ms "
                    f"a character  [{rates}]"
                )
        else:
            print(f"{name}: {value}")


if __name__ == "__main__":
    main()
