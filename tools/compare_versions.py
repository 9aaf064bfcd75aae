"""The slider's textured update, the model load and the results of this tree against an older commit,
measured in one process so that both see the same machine (docs/benchmarks.md).

    python tools/compare_versions.py --old-model OLD.npz [--commit b694b3a] [--rounds 5] [--png DIR]

The older facecore is unpacked from git as the package ``facecore_old`` and reads its own model file
(``OLD.npz``, e.g. that commit's cache file; ``--build-old`` builds one with it, about 100 s). The
new model is the cached default. Every figure is a median and p90 over sweeps of t from 1 to 0 in
200 steps, old and new interleaved round by round, with SciPy's SuperLU solve of the reconstruction
system for three right-hand sides (``embody bench``'s yardstick) timed in the same rounds.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

SWEEP = np.linspace(1.0, 0.0, 200)
THRESHOLDS = (1.0, 0.7, 0.4, 0.1, 0.0)


def unpack(commit: str, folder: Path) -> None:
    """facecore at ``commit`` as the package ``facecore_old`` in ``folder``."""
    archive = folder / "old.tar"
    subprocess.run(["git", "archive", "-o", str(archive), commit, "facecore"], check=True)
    with tarfile.open(archive) as tar:
        tar.extractall(folder, filter="data")
    (folder / "facecore").rename(folder / "facecore_old")
    sys.path.insert(0, str(folder))


def summary(seconds) -> str:
    values = np.asarray(seconds) * 1e3
    return f"median {np.median(values):7.2f} ms  p90 {np.percentile(values, 90):7.2f} ms"


def updates(new, old, new_model, old_model, rounds: int) -> None:
    from facecore_old.bench import PlainBlend

    faces = {"new": new.demo_faces(), "old": old.demo_faces()}
    blends = {}
    for mode in ("imprint", "ie"):
        for label, package, model in (("old", old, old_model), ("new", new, new_model)):
            blends[f"{label} {mode}"] = package.IdentityBlend(model, *faces[label], mode=mode)
    plain = PlainBlend(blends["old ie"])
    rhs = np.random.default_rng(0).standard_normal((old_model.reference.n_vertices - 1, 3))

    def full(blend):
        return lambda t: (blend.vertices_at(t), blend.texture_at(t))

    runs = {name: full(blend) for name, blend in blends.items()}
    runs["yardstick"] = lambda t: plain.factor.solve(rhs)
    times = {name: [] for name in runs}
    with threadpool_limits(limits=1):
        for run in runs.values():
            run(0.5)
        for _ in range(rounds):
            for name, run in runs.items():
                for t in SWEEP:
                    started = time.perf_counter()
                    run(t)
                    times[name].append(time.perf_counter() - started)
    yardstick = np.median(times["yardstick"])
    print(f"textured slider update (vertices_at + texture_at, demo faces), {rounds} sweeps each:")
    for name, values in times.items():
        print(f"  {name:12s} {summary(values)}  median / yardstick {np.median(values) / yardstick:5.2f}")
    for mode in ("imprint", "ie"):
        print(f"  {mode}: old / new {np.median(times[f'old {mode}']) / np.median(times[f'new {mode}']):.2f}x")


def loads(new, old, new_path: Path, old_path: Path, rounds: int) -> None:
    readers = {"old": lambda: old.model.read_model(old_path), "new": lambda: new.model.read_model(new_path)}
    times = {name: [] for name in readers}
    for read in readers.values():
        read()
    for _ in range(rounds):
        for name, read in readers.items():
            started = time.perf_counter()
            read()
            times[name].append(time.perf_counter() - started)
    print("model load (read_model of a cached file):")
    for name, path in (("old", old_path), ("new", new_path)):
        print(f"  {name} {path.stat().st_size / 1e6:6.1f} MB  {summary(times[name])}")


def results(new, old, new_model, old_model, png: Path | None) -> None:
    from facecore.dataset import held_out_human

    reference = new.load_reference()
    for name in ("logR", "S"):
        rounded = old_model.spaces[name].basis.astype(np.float16).astype(np.float32)
        print(
            f"{name} basis equals the old one rounded to float16: {np.array_equal(new_model.spaces[name].basis, rounded)}"
        )
    human, artistic = new.demo_faces()
    old_faces = old.demo_faces()
    held = held_out_human(reference, 3)
    pairs = {
        "demo human": ((human, artistic), old_faces),
        "held-out 3": (
            (new.Face(held, reference.faces, reference.uv, human.texture), artistic),
            (old.Face(held, reference.faces, reference.uv, human.texture), old_faces[1]),
        ),
    }
    print("results, new against old, t in " + ", ".join(f"{t:g}" for t in THRESHOLDS) + ":")
    for label, (new_pair, old_pair) in pairs.items():
        for mode in ("imprint", "ie"):
            fresh = new.IdentityBlend(new_model, *new_pair, mode=mode)
            former = old.IdentityBlend(old_model, *old_pair, mode=mode)
            vertex, byte, share = 0.0, 0, 0.0
            for t in THRESHOLDS:
                vertex = max(vertex, float(np.abs(fresh.vertices_at(t) - former.vertices_at(t)).max()))
                ours, theirs = fresh.texture_at(t).astype(int), former.texture_at(t).astype(int)
                difference = np.abs(ours - theirs)
                byte, share = max(byte, int(difference.max())), max(share, float((difference > 0).mean()))
                if png is not None and t == 0.0 and label == "demo human":
                    from PIL import Image

                    png.mkdir(parents=True, exist_ok=True)
                    Image.fromarray(former.texture_at(t)).save(png / f"{mode}-t0-old.png")
                    Image.fromarray(fresh.texture_at(t)).save(png / f"{mode}-t0-new.png")
                    amplified = np.clip(128 + 64 * (ours - theirs), 0, 255).astype(np.uint8)
                    Image.fromarray(amplified).save(png / f"{mode}-t0-difference-x64.png")
            print(
                f"  {label:11s} {mode:7s} vertices within {vertex:.1e} cm; texture bytes within {byte}, "
                f"{100 * share:.3f} % of them differ"
            )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--commit", default="b694b3a", help="the older commit (default: before issue 19)")
    parser.add_argument("--old-model", type=Path, help="a model file the older commit reads")
    parser.add_argument("--build-old", action="store_true", help="build the older model (about 100 s)")
    parser.add_argument("--model", type=Path, help="this tree's model file (default: the cached one)")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--png", type=Path, help="write the t = 0 textures, old, new and their difference")
    args = parser.parse_args()
    if args.old_model is None and not args.build_old:
        parser.error("give --old-model or --build-old")
    with tempfile.TemporaryDirectory() as folder:
        unpack(args.commit, Path(folder))
        import facecore_old

        import facecore

        new_model = facecore.load_model(args.model)
        new_path = args.model or facecore.model.cache_path(new_model.key, new_model.source)
        old_path = args.old_model
        if old_path is None:
            old_path = facecore_old.model.save_model(facecore_old.build_model(), Path(folder) / "old.npz")
        old_model = facecore_old.model.read_model(old_path)
        updates(facecore, facecore_old, new_model, old_model, args.rounds)
        loads(facecore, facecore_old, Path(new_path), Path(old_path), 2 * args.rounds)
        results(facecore, facecore_old, new_model, old_model, args.png)
    return 0


if __name__ == "__main__":
    sys.exit(main())
