"""A crowd: one character per human in one artistic style at one threshold, made on every core.

The paper's headline use ("a rapid creation of a cartoon crowd"). Everything that depends only on
the artistic face — its features and coefficients, its texture split and hue, the transfer onto
the artist's own mesh — is prepared once (:class:`CrowdStyle`); a character then costs the
human's features and projections, one selection at t, one solve, one texture synthesis and its
export. Worker processes are forked from the prepared parent, so they start in milliseconds and
share the model and the style instead of loading and preparing them again (docs/crowd.md has
the measurements behind every choice here).

A character is exactly ``IdentityBlend(model, human, artistic, mode=mode).at(t)`` (tested), computed
without the slider's incremental machinery, which a single t does not need.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import multiprocessing
import multiprocessing.connection
import os
import shutil
import signal
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .blend import CROWD_MODES, DEFAULT_MODE, IdentityBlend, check_threshold
from .dataset import HELD_OUT_SEED_BASE, held_out_human
from .errors import DatasetError, OutputError, ParameterError, WorkerError
from .expressions import expressions_at, save_character, transfer_for
from .frames import export_scale
from .meshio import (
    MESH_SUFFIXES,
    Face,
    atomic_file,
    png_bytes,
    save_obj,
    sweep_stale_parts,
    temporary_folder,
)
from .model import FaceModel
from .prepare import prepare_file
from .skin import skin_colours, texture_seed
from .style import as_style
from .uvlayout import TEXTURE_SIZE, downsample, pad_outside

CROWD_FORMATS = ("obj", "glb")
CHARACTER_PNG_LEVEL = 1
"""zlib level of the characters' textures and the contact sheet: the fastest that still compresses
(docs/crowd.md)."""
SHEET_NAME = "contact-sheet"
PREVIEW_SIZE = 256
"""Texture size of the characters handed to the contact sheet (its tiles are smaller still)."""

Progress = Callable[[float, str], None]
SheetRenderer = Callable[[Sequence[Face], list[str]], np.ndarray]


@functools.lru_cache(maxsize=1)
def _hsv_tables() -> tuple[np.ndarray, np.ndarray]:
    """V by a pixel's largest channel, S by its largest and smallest, as scikit-image's rgb2hsv
    computes them in float64 and :func:`texture.to_hsv` rounds them to float32."""
    from skimage.util import img_as_float

    level = img_as_float(np.arange(256, dtype=np.uint8))
    delta = level[:, None] - level[None, :]
    saturation = np.divide(delta, level[:, None], out=np.zeros_like(delta), where=delta > 0)
    return level.astype(np.float32), saturation.astype(np.float32)


def _saturation_value(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """HSV's S and V of uint8 RGB (..., 3), equal to ``to_hsv`` without its costly hue."""
    value, saturation = _hsv_tables()
    high = np.maximum(np.maximum(rgb[..., 0], rgb[..., 1]), rgb[..., 2])
    low = np.minimum(np.minimum(rgb[..., 0], rgb[..., 1]), rgb[..., 2])
    return saturation[high, low], value[high]


def texture_tone(texture: np.ndarray, model: FaceModel) -> np.ndarray:
    """The tone (2, M) of a 1024² reference-layout texture that the texture space projects:
    ``model.texture.split(texture).tone``, without the full-resolution hue the blend of one
    human never reads."""
    work = model.texture.work_map
    saturation, value = _saturation_value(np.asarray(texture, np.uint8))
    return np.stack([downsample(channel, work.size).ravel()[work.texels] for channel in (saturation, value)])


def _skin_bytes(vertices: np.ndarray, model: FaceModel, index: int) -> np.ndarray:
    """The generated skin of held-out human ``index`` at the working resolution's texels, (M, 3) uint8."""
    reference = model.reference
    colours, _ = skin_colours(
        vertices, reference.landmarks, model.texture.work_map, texture_seed(index, HELD_OUT_SEED_BASE)
    )
    return np.round(colours * 255).astype(np.uint8)


def sampled_human(model: FaceModel, index: int) -> Face:
    """Held-out human ``index`` with its generated skin, as a crowd draws it.

    The shape is :func:`dataset.held_out_human`; the skin is drawn from the held-out texture seed,
    as the demo human's is, but at the texture space's working resolution — where the model's own
    dataset skins are drawn, and all of a human's texture that a blend reads — and replicated to
    the 1024² layout (4 × 4 texels each), so its block average is the drawn skin itself. Drawing
    it at 1024² takes about 30 times longer; the same seed gives the same traits there, with other
    fine random detail, and characters whose textures differ by under 1/255 on average.
    """
    reference = model.reference
    vertices = held_out_human(reference, index)
    texture = None
    if model.texture is not None:
        work = model.texture.work_map
        small = work.to_image(_skin_bytes(vertices, model, index))
        factor = TEXTURE_SIZE // work.size
        texture = np.repeat(np.repeat(pad_outside(small, work.mask), factor, axis=0), factor, axis=1)
    return Face(vertices, reference.faces, reference.uv, texture, name=f"held-out human {index}")


class CrowdStyle:
    """An artistic face prepared once (a :class:`style.Style`) for blending many humans into it.

    Parameters
    ----------
    model : FaceModel
    artistic : Style, PreparedFace, Face or Registration
        As for :class:`blend.IdentityBlend`: a registration of a mesh of its own gives the
        characters on the artist's own mesh.
    mode : {"imprint", "ie"}
        The blend (``CROWD_MODES``; the baselines are for comparison, not for crowds).
    """

    def __init__(self, model: FaceModel, artistic, mode: str = DEFAULT_MODE):
        if mode not in CROWD_MODES:
            raise ParameterError(f"a crowd's mode must be one of {', '.join(CROWD_MODES)}, got {mode!r}")
        self.model, self.mode = model, mode
        self.style = as_style(model, artistic).prepare_for(mode)

    @property
    def own_mesh(self):
        """The style's transfer onto the artist's own mesh (None in the reference topology)."""
        return self.style.own_mesh

    @property
    def artistic(self) -> Face:
        return self.style.face

    @property
    def texture(self):
        return self.style.texture

    def blend(self, human, tone: np.ndarray | None = None) -> IdentityBlend:
        """The blend of one human (a reference-topology Face, Registration or PreparedFace) into
        the style; ``tone`` a sampled human's skin tone in place of its texture."""
        return IdentityBlend(self.model, human, self.style, mode=self.mode, human_tone=tone)

    def result(self, blend: IdentityBlend, t: float) -> Face:
        """A blend's character at t, named, with a texture of its own."""
        result = blend.at(check_threshold(t))
        texture = result.texture
        if texture is not None and texture is blend.texture_image:
            texture = texture.copy()  # the blend's buffer; the character keeps its own
        return dataclasses.replace(
            result, texture=texture, name=f"{blend.human.name} into {self.style.name} at t={t:g}"
        )

    def character(self, human, t: float) -> Face:
        """The character of one human (a reference-topology Face, Registration or PreparedFace)
        at threshold t: ``IdentityBlend(model, human, style).at(t)``."""
        return self.result(self.blend(human), t)

    def sampled_human(self, index: int) -> tuple[Face, np.ndarray | None]:
        """A held-out sampled human and its skin tone, without making its 1024² texture."""
        reference = self.model.reference
        vertices = held_out_human(reference, index)
        tone = None
        if self.style.texture is not None:
            saturation, value = _saturation_value(_skin_bytes(vertices, self.model, index))
            tone = np.stack([saturation, value])
        return Face(vertices, reference.faces, reference.uv, name=f"held-out human {index}"), tone

    def sampled_character(self, index: int, t: float) -> Face:
        """``character(sampled_human(model, index), t)``, without making the human's 1024² texture."""
        return self.result(self.blend(*self.sampled_human(index)), t)


@dataclass(frozen=True)
class CrowdResult:
    """What :func:`make_crowd` wrote and how fast.

    Attributes
    ----------
    characters : tuple of Path
        Each character's OBJ (its MTL and PNG beside it) or GLB, in the order of the humans.
    files : tuple of Path
        Every file written.
    sheet : Path or None
        The contact sheet.
    seconds : float
        Wall time of making and exporting the characters, worker start-up included (the
        preparation of the artistic face and the contact sheet are not).
    workers : int
        Processes that made characters (1: in the calling process).
    """

    characters: tuple[Path, ...]
    files: tuple[Path, ...]
    sheet: Path | None
    seconds: float
    workers: int

    @property
    def count(self) -> int:
        return len(self.characters)

    @property
    def characters_per_second(self) -> float:
        return self.count / self.seconds if self.seconds > 0 else math.inf


def check_output_folder(folder: str | os.PathLike) -> Path:
    """Validate a crowd's output folder (it may not exist yet; its parent must).

    Raises
    ------
    OutputError
        A file rather than a folder, a missing parent folder, or not writable.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise OutputError("is a file, not a folder", folder)
    existing = folder if folder.exists() else folder.parent
    if not existing.is_dir():
        raise OutputError("folder does not exist", existing)
    if not os.access(existing, os.W_OK | os.X_OK):
        raise OutputError("folder is not writable", existing)
    return folder


def crowd_humans(humans) -> list:
    """The humans of a crowd: ``N`` (held-out humans 0 … N−1), a folder of mesh files, or a
    sequence of mesh paths and Faces.

    Raises
    ------
    ParameterError
        A count below 1.
    DatasetError
        A missing folder, or one without mesh files.
    """
    if isinstance(humans, (int, np.integer)) and not isinstance(humans, bool):
        if humans < 1:
            raise ParameterError(f"a crowd needs at least 1 human, got {int(humans)}")
        return list(range(int(humans)))
    if isinstance(humans, (str, os.PathLike)):
        folder = Path(humans)
        if not folder.is_dir():
            raise DatasetError("folder not found" if not folder.exists() else "is not a folder", folder)
        files = sorted(p for p in folder.iterdir() if p.suffix.lower() in MESH_SUFFIXES and p.is_file())
        if not files:
            raise DatasetError(f"holds no mesh files ({', '.join(MESH_SUFFIXES)})", folder)
        return files
    humans = [Path(h) if isinstance(h, (str, os.PathLike)) else h for h in humans]
    if not humans:
        raise ParameterError("a crowd needs at least 1 human, got none")
    return humans


def _names(humans: list) -> list[str]:
    """Each character's file stem: ``human-000`` … for sampled humans, else the input's stem."""
    width = max(3, len(str(len(humans) - 1)))
    names = []
    for position, human in enumerate(humans):
        if isinstance(human, int):
            names.append(f"human-{human:0{width}d}")
        elif isinstance(human, Path):
            names.append(human.stem)
        else:
            names.append(Path(human.name).stem if human.name else f"human-{position:0{width}d}")
    seen: dict[str, int] = {}
    for position, name in enumerate(names):
        key = name.lower()
        if key in seen or key == SHEET_NAME:
            other = _label(humans[seen[key]]) if key in seen else f"the contact sheet {SHEET_NAME}.png"
            raise DatasetError(
                f"would be written as {name}.obj, as {other} is; rename one", _label(humans[position])
            )
        seen[key] = position
    return names


def _title(human) -> str:
    """A character's title on the contact sheet."""
    return human.name if isinstance(human, Path) else _label(human)


def _label(human) -> str:
    if isinstance(human, Path):
        return str(human)
    if isinstance(human, int):
        return f"held-out human {human}"
    return human.name or "an unnamed face"


@dataclass
class _Work:
    """What the workers inherit (fork) or the calling process uses (one worker)."""

    style: CrowdStyle
    t: float
    humans: list
    names: list[str]
    folder: Path
    png_level: int
    preview: bool
    scale: float
    format: str


_WORK: _Work | None = None


def _limit_threads() -> None:
    """One thread per worker process: the cores are shared out by processes, not threads."""
    import numba
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)
    numba.set_num_threads(1)


def _preview(face: Face):
    """The character as the contact sheet needs it: vertices, and its texture cut to about
    PREVIEW_SIZE by taking every n-th texel (a block mean cost 30 ms a character, and the
    sheet's tiles show the texture smaller still, filtered)."""
    texture = face.texture
    if texture is not None and texture.shape[0] >= 2 * PREVIEW_SIZE:
        step = texture.shape[0] // PREVIEW_SIZE
        texture = np.ascontiguousarray(texture[step // 2 :: step, step // 2 :: step])
    return face.vertices.astype(np.float32), texture


def _make_one(position: int):
    """Make and export the character at ``position``: (position, files written, its preview or
    None, when it was done on the system-wide monotonic clock)."""
    work = _WORK
    human = work.humans[position]
    style = work.style
    tone = None
    if isinstance(human, int):
        human, tone = style.sampled_human(human)
    elif isinstance(human, Path):
        human = prepare_file(human, style.model)
    blend = style.blend(human, tone)
    face = style.result(blend, work.t)
    path = work.folder / f"{work.names[position]}.{work.format}"
    if work.format == "glb":
        written = [
            save_character(
                blend.in_canonical_frame(face), expressions_at(blend, work.t), path, work.png_level
            )
        ]
    else:
        written = save_obj(face, path, png_level=work.png_level, scale=work.scale)
    return position, written, _preview(face) if work.preview else None, time.monotonic()


def _fork_is_safe() -> bool:
    """Whether forked workers will live: numba terminates a child forked after GNU OpenMP ran."""
    if "fork" not in multiprocessing.get_all_start_methods():
        return False
    import numba

    try:
        return numba.threading_layer() != "omp"
    except ValueError:  # no parallel kernel has run in this process yet
        return True


def default_workers() -> int:
    """The cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def _serve(connection) -> None:
    """A worker: make the character of each position the parent sends, until it sends None."""
    # Ctrl-C reaches the whole process group; the parent alone handles it (and ends the workers).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # The parent ends its workers with SIGTERM: they die at once, not through a handler inherited
    # from it (the CLI's turns SIGTERM into an exception).
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _limit_threads()
    try:
        for position in iter(connection.recv, None):
            try:
                reply = (_make_one(position), None)
            except Exception as error:  # the parent raises it: the first character's to fail
                reply = (None, error)
            connection.send(reply)
    except (EOFError, BrokenPipeError):  # the parent is gone
        pass


def _died(process, position: int) -> WorkerError:
    """The error for a worker that died while it made the character at ``position``."""
    process.join(5)  # a dead worker whose pipe broke first may not have been reaped yet
    code = process.exitcode
    if code is None or code >= 0:
        how = "stopped" if code is None else f"exited with code {code}"
    else:
        how = f"was killed by {signal.Signals(-code).name}"
    hint = " (perhaps for lack of memory: try fewer --workers)" if code == -signal.SIGKILL else ""
    return WorkerError(
        f"a worker process {how} while making the character of {_label(_WORK.humans[position])}{hint}; "
        "the crowd was not written"
    )


def _hand_out(connection, process, positions, busy: dict) -> None:
    """Send a worker its next position (None when there is none left) and note what it is making."""
    position = next(positions, None)
    try:
        connection.send(position)
    except OSError:
        if position is not None:
            raise _died(process, position) from None
    if position is None:
        busy.pop(connection, None)
    else:
        busy[connection] = (process, position)


def _run(count: int, workers: int, progress: Progress):
    """Make every character; yields ``_make_one``'s (position, written, preview, done) as they finish.

    The first is made here, before any fork: it loads every numba kernel from its cache once
    (about a second) instead of once per worker, and the workers inherit them loaded. The workers
    are forked, and handed their first positions, before that first character is yielded, so
    whatever the caller does with it (setting up the contact sheet) is done while they work.
    Each is fed a position at a time through its own pipe. Their sentinels are watched beside the
    pipes, so a worker that dies (killed, for example for lack of memory) is a ``WorkerError`` at
    once: a pool would replace it and wait for its character for ever.

    Raises
    ------
    WorkerError
        A worker died before it finished.
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        first = _make_one(0)
        if workers == 1:
            yield first
            for position in range(1, count):
                yield _make_one(position)
            return
    progress(1 / count, f"1/{count} characters, forking {workers} processes")
    context = multiprocessing.get_context("fork")
    positions = iter(range(1, count))
    busy: dict = {}  # each working worker's connection: (its process, the position it makes)
    processes, connections = [], []
    finished = False
    try:
        for _ in range(workers):
            ours, theirs = context.Pipe()
            process = context.Process(target=_serve, args=(theirs,), daemon=True)
            process.start()
            theirs.close()  # the worker holds the only other end: its death closes the pipe
            processes.append(process)
            connections.append(ours)
            _hand_out(ours, process, positions, busy)
        yield first
        while busy:
            watched = {process.sentinel: connection for connection, (process, _) in busy.items()}
            ready = multiprocessing.connection.wait([*busy, *watched])
            for connection in [item for item in ready if item in busy]:
                process, position = busy[connection]
                try:
                    result, error = connection.recv()
                except (EOFError, OSError):
                    raise _died(process, position) from None
                if error is not None:
                    raise error
                yield result
                _hand_out(connection, process, positions, busy)
            for sentinel in [item for item in ready if item in watched]:
                if watched[sentinel] in busy:  # it ended with work in hand
                    raise _died(*busy[watched[sentinel]])
        finished = True
    finally:
        for process in processes:
            if not finished:  # ended early: stop the workers still making characters
                process.terminate()
            process.join()
        for connection in connections:
            connection.close()


class _Characters(Sequence):
    """A crowd's characters as they are made (from ``_run``): the files of each, when the last
    was done, and, as a sequence, each one's preview as a Face for the contact sheet; reading one
    not made yet waits for it, recording every other one finished meanwhile."""

    def __init__(self, made, count: int, progress: Progress, style: CrowdStyle, previews: bool):
        self._made, self._progress, self._style, self._previews = made, progress, style, previews
        self.written: list[list[Path]] = [[] for _ in range(count)]
        self._faces: list[Face | None] = [None] * count
        self.done = 0
        self.last = -math.inf  # when the last one was done (time.monotonic)

    def __len__(self) -> int:
        return len(self._faces)

    def __getitem__(self, index: int) -> Face:
        while self._faces[index] is None:
            self._next()
        return self._faces[index]

    def wait(self, count: int) -> None:
        """Until ``count`` characters are made."""
        while self.done < count:
            self._next()

    def close(self) -> None:
        """Stop the workers of a crowd that ends early (nothing when every character is made)."""
        self._made.close()

    def _next(self) -> None:
        position, files, preview, done = next(self._made)
        self.written[position] = files
        if preview is not None:
            self._faces[position] = _sheet_face(self._style, preview)
        self.done += 1
        self.last = max(self.last, done)
        count = len(self)
        message = f"{self.done}/{count} characters"
        if self.done == count and self._previews:
            message = "rendering the contact sheet"
        self._progress(self.done / count, message)


def make_crowd(
    model: FaceModel,
    artistic,
    humans,
    t: float,
    output: str | os.PathLike,
    *,
    workers: int | None = None,
    progress: Progress | None = None,
    sheet: SheetRenderer | None = None,
    png_level: int = CHARACTER_PNG_LEVEL,
    units: str = "m",
    mode: str = DEFAULT_MODE,
    format: str = "obj",
) -> CrowdResult:
    """Blend every human into one artistic face at t and export each character.

    Parameters
    ----------
    model : FaceModel
    artistic : Face, Registration or CrowdStyle
        The style (a Registration of a mesh of its own puts the characters on that mesh).
    humans : int, folder, or sequence of paths and Faces
        See :func:`crowd_humans`. Meshes not in the reference topology are registered (with the
        landmark sidecar beside each); every mesh is read in the worker that blends it.
    t : float
    output : folder
        Created if missing. Each character is ``NAME.obj`` + ``.mtl`` + ``.png`` in it, NAME the
        input's stem (``human-000``, … for sampled humans), plus ``contact-sheet.png``.
    workers : int, optional
        Processes (default: the usable cores). Forked from this process; where forking is not
        safe (no fork, or GNU OpenMP already running here) the crowd is made in this process.
    progress : callable(fraction, message), optional
    sheet : callable(faces, titles) -> (H, W, 3) uint8, optional
        Renders the contact sheet from small copies of the characters (textures at
        ``PREVIEW_SIZE``); the app passes its off-screen renderer. It is called before the first
        character is made, with a sequence of the characters that fills as they are made (reading
        one waits for it, the first read makes the first here and starts the workers): a renderer
        that sets itself up in a process of its own does so meanwhile. It may read them in any
        order, or not at all.
    png_level : int
        zlib level of the character textures and the contact sheet (written after the last
        character, where level 6 took 76 ms for 20 characters and level 1 10 ms).
    units : {"m", "cm"}
        Units of characters in the reference topology (``frames.export_scale``); characters on
        the artist's own mesh keep the artist's own units and frame.
    mode : {"imprint", "ie"}
        The blend (default the imprint).
    format : {"obj", "glb"}
        ``glb``: each character is one ``NAME.glb``, in metres, with ARKit's blendshapes and the
        visemes as morph targets (``expressions.export_glb``); ``units`` does not apply.

    Returns
    -------
    CrowdResult

    Raises
    ------
    EmbodyError
        Any input error (the first character's to fail, naming its file). Nothing is left
        behind then: the files go to a hidden folder inside ``output`` and are moved into place
        only once every character and the sheet are written.

    Notes
    -----
    One crowd at a time per process: the workers inherit the work through a module global.
    """
    global _WORK
    progress = progress or (lambda fraction, message: None)
    t = check_threshold(t)
    if format not in CROWD_FORMATS:
        raise ParameterError(f"a crowd's format must be one of {', '.join(CROWD_FORMATS)}, got {format!r}")
    folder = check_output_folder(output)
    humans = crowd_humans(humans)
    names = _names(humans)
    if folder.exists() and any(
        isinstance(h, Path) and h.parent.resolve() == folder.resolve() for h in humans
    ):
        raise OutputError("holds the humans' meshes; write the crowd to another folder", folder)
    style = artistic if isinstance(artistic, CrowdStyle) else CrowdStyle(model, artistic, mode)
    if style.model is not model:
        raise ParameterError("the prepared style was made for another model")
    scale = export_scale(style.own_mesh is not None, units)
    if format == "glb":
        transfer_for(model)  # made once here, for the forked workers to inherit
    workers = max(1, min(int(workers or default_workers()), len(humans) - 1))
    if workers > 1 and not _fork_is_safe():
        workers = 1

    created = not folder.exists()
    staging = None
    try:
        folder.mkdir(exist_ok=True)
        sweep_stale_parts(folder)  # staging folders of crowds that were killed
        staging = temporary_folder(folder)
        _WORK = _Work(style, t, humans, names, staging, png_level, sheet is not None, scale, format)
        started = time.monotonic()
        made = _Characters(
            _run(len(humans), workers, progress), len(humans), progress, style, sheet is not None
        )
        try:
            sheet_files = []
            if sheet is not None:
                image = sheet(made, [_title(human) for human in humans])
                sheet_files.append(staging / f"{SHEET_NAME}.png")
                with atomic_file(sheet_files[0]) as stream:
                    stream.write(png_bytes(image, png_level))
            made.wait(len(humans))
        finally:
            made.close()
        seconds = made.last - started
        staged = [path for files in made.written for path in files] + sheet_files
        final = []
        for path in staged:
            os.replace(path, folder / path.name)
            final.append(folder / path.name)
    except BaseException as error:
        if staging is not None:
            shutil.rmtree(staging, ignore_errors=True)
        if created:
            shutil.rmtree(folder, ignore_errors=True)
        if isinstance(error, OSError):
            raise OutputError(f"cannot write ({error.strerror or error})", folder) from None
        # A write error names where the file was to go, not the hidden staging folder.
        if isinstance(error, OutputError) and error.path is not None and error.path.parent == staging:
            raise OutputError(error.problem, folder / error.path.name) from None
        raise
    finally:
        _WORK = None
    shutil.rmtree(staging, ignore_errors=True)
    characters = tuple(folder / files[0].name for files in made.written)
    sheet_path = folder / f"{SHEET_NAME}.png" if sheet is not None else None
    return CrowdResult(characters, tuple(final), sheet_path, seconds, workers)


def _sheet_face(style: CrowdStyle, preview) -> Face:
    """A character's preview (``_preview``) as a Face on its mesh, for the contact sheet."""
    vertices, texture = preview
    if style.own_mesh is not None:
        mesh = style.own_mesh.mesh
        faces, uv, colours = mesh.faces, mesh.uv, mesh.vertex_colors
    else:
        reference = style.model.reference
        faces, uv, colours = reference.faces, reference.uv, style.artistic.vertex_colors
        if style.artistic.uv is not None and style.texture is None:
            uv = style.artistic.uv
    return Face(
        vertices.astype(np.float64),
        faces,
        uv if texture is not None else None,
        texture,
        colours if texture is None else None,
    )
