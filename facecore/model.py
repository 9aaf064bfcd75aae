"""The face model: dataset, average face, geometry spaces and the factored reconstruction system.

Built once (about 90 s for the default 400 faces) and cached in the per-user cache folder as an
uncompressed ``.npz`` without pickle, keyed by a hash of everything it is built from. A stale or
corrupt cache file is rebuilt, with a ``CacheWarning``; an unwritable cache folder is warned
about before the build, naming the folder and ``EMBODY_CACHE_DIR``; saving a model into the cache
removes the files it supersedes.

The model is built at the precision it is stored in (``STORAGE``), so a model just built and the
same model read back are equal to the bit: the bases in float16, the means in float32
(docs/benchmarks.md has the file's contents and the accuracy this costs).
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import mmap
import os
import re
import struct
import tempfile
import time
import warnings
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numba
import numpy as np
import platformdirs
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from isal import isal_zlib
from llvmlite import ir as llvm_ir
from numba import types
from numba.extending import intrinsic
from threadpoolctl import threadpool_limits

from .dataset import DATASET_SEED, folder_faces, sample_humans
from .errors import CacheWarning, ModelError
from .gradients import GeometryFeatures, RestFrames, vertex_face_incidence
from .meshio import atomic_file
from .reference import Reference, load_reference
from .skin import SKIN_GENERATOR, dataset_tones, texture_seed
from .solve import PoissonSolver
from .spaces import PCASpace, fit_pca, rounded
from .texture import TextureSpace, fit_texture_space, split_texture
from .uvlayout import TexelMap

MODEL_FORMAT = 4
TEXTURE_RESOLUTION = 256
DEFAULT_FACES = 400
N_COMPONENTS = 99
GEOMETRY_SPACES = ("logR", "S")
SPACE_WIDTH = {"logR": 3, "S": 6}
TURNED_OVER_ANGLE = np.pi / 2
"""A triangle whose rotation from the average face exceeds this has turned over (see ``repair``)."""

STORAGE = {"basis": np.float16, "mean": np.float32, "images": np.float16}
"""The dtype each kind of array is stored in (and rounded to at build): the PCA bases of the
geometry and the texture images in half precision, the geometry means in single. Measured
against the single-precision model of the same faces: vertices within 4e-5 cm (of a 38 cm face),
texture bytes within one level, 0.1 % of them off (docs/benchmarks.md)."""
CACHE_NAME = re.compile(r"^model-v(?P<format>\d+)-(?:(?P<source>[0-9a-f]{8})-)?(?P<key>[0-9a-f]{20})\.npz$")
"""The names of cache files (``cache_path``): the format version, a digest of the model's source
(what it is made of; absent in names before it) and the key's first 20 digits."""

Progress = Callable[[float, str], None]


def _no_progress(fraction: float, message: str) -> None:
    pass


def triangle_laplacian(faces: np.ndarray) -> sp.csr_matrix:
    """Graph Laplacian (T, T) of triangles sharing an edge.

    Two triangles share an edge where they share two vertices: the product of the
    triangle–vertex incidence with its transpose counts the shared vertices. (It is read at every
    start, where trimesh's ``face_adjacency`` would cost trimesh's import.)
    """
    count = len(faces)
    incidence = vertex_face_incidence(faces, int(np.max(faces)) + 1)
    shared = (incidence.T @ incidence).tocoo()
    edge = shared.data == 2
    adjacency = sp.csr_matrix(
        (np.ones(int(edge.sum())), (shared.row[edge], shared.col[edge])), shape=(count, count)
    )
    return (sp.diags(np.asarray(adjacency.sum(axis=1)).ravel()) - adjacency).tocsr()


@dataclass(frozen=True, eq=False)
class FaceModel:
    """Everything the identity blend needs that does not depend on its inputs.

    Attributes
    ----------
    reference : Reference
    average : (9409, 3) float64
        Vertex-wise mean of the dataset faces: the rest face of every gradient.
    spaces : dict of str to PCASpace
        ``"logR"`` over (3T,) log rotations and ``"S"`` over (6T,) stretches.
    rest : RestFrames
    solver : PoissonSolver
        Cholesky-factored reconstruction system on the average face.
    n_faces : int
    source : str
        What the dataset was: sampled (count and seed) or a folder.
    key : str
        Hash of the model's inputs (the cache key).
    turned_over : {"repair", "keep"}
        Whether turned-over triangles of the dataset (and of a human being projected) are repaired.
    """

    reference: Reference
    average: np.ndarray
    spaces: dict[str, PCASpace]
    rest: RestFrames
    solver: PoissonSolver
    n_faces: int
    source: str
    key: str
    turned_over: str
    laplacian: sp.csr_matrix = field(repr=False)
    texture: TextureSpace | None = None

    def features(self, vertices: np.ndarray) -> GeometryFeatures:
        """Geometry features (log R, S) of a face in the reference topology, relative to the average."""
        return GeometryFeatures.of_gradients(self.rest.gradients(vertices))

    def repair(self, features: GeometryFeatures) -> GeometryFeatures:
        """Replace turned-over triangles' features by a harmonic fill from their neighbours.

        Sampled ICT faces fold a few tiny triangles over near the eye and mouth corners; their
        rotations sit near π, where the log map's two branches are equally near and each face
        lands on either. Such a value is noise to a linear space, so dataset faces and the
        human are repaired before the PCA sees them (docs/method.md, "Turned-over triangles").
        """
        bad = np.linalg.norm(features.log_rotation, axis=1) > TURNED_OVER_ANGLE
        if not bad.any():
            return features
        good = ~bad
        block = self.laplacian[bad][:, bad].tocsc()
        coupling = self.laplacian[bad][:, good]
        factor = spla.splu(block)
        values = []
        for array in (features.log_rotation, features.stretch):
            fixed = array.copy()
            fixed[bad] = factor.solve(-(coupling @ array[good]))
            values.append(fixed)
        return GeometryFeatures(*values)

    def identity_features(self, vertices: np.ndarray) -> GeometryFeatures:
        """A human's features as the spaces should see them for projection (repaired if the model repairs)."""
        features = self.features(vertices)
        return self.repair(features) if self.turned_over == "repair" else features

    def reconstruct(self, features: GeometryFeatures, centroid: np.ndarray) -> np.ndarray:
        """Vertex positions (9409, 3) of features, centred at ``centroid``."""
        return self.solver.solve(features.gradients(), centroid)

    @property
    def memory_bytes(self) -> int:
        """Bytes held by the model's arrays (bases, means, rest frames, factor inputs)."""
        total = self.average.nbytes + self.rest.inverse.nbytes + self.rest.areas.nbytes
        for space in self.spaces.values():
            total += space.mean.nbytes + space.basis.nbytes + space.weights.nbytes
        total += self.solver.weighted_hat.nbytes + self.laplacian.data.nbytes * 3
        return total

    @property
    def texture_bytes(self) -> int:
        """Bytes held by the texture space (0 without one)."""
        if self.texture is None:
            return 0
        return self.texture.images.nbytes + self.texture.average.nbytes


WEIGHTINGS = ("area", "uniform")
TURNED_OVER_HANDLING = ("repair", "keep")


def _source(n_faces: int, seed: int, faces_dir=None) -> str:
    """What a model is made of, in words (its ``source``): the humans, not the code's constants."""
    if faces_dir is None:
        return f"{n_faces} humans sampled from the ICT identity model (seed {seed})"
    return f"{n_faces} faces from {Path(faces_dir).resolve()}"


def _inputs_key(
    reference: Reference,
    n_faces: int,
    seed: int,
    files: list[Path] | None,
    weighting: str = "area",
    turned_over: str = "repair",
) -> str:
    description = {
        "format": MODEL_FORMAT,
        "reference": reference.digest,
        "components": N_COMPONENTS,
        "weighting": weighting,
        "turned_over": [turned_over, TURNED_OVER_ANGLE],
        "texture": [TEXTURE_RESOLUTION, SKIN_GENERATOR],
    }
    if files is None:
        description.update(n_faces=n_faces, seed=seed)
    else:
        description["files"] = [[f.name, hashlib.sha256(f.read_bytes()).hexdigest()] for f in files]
    return hashlib.sha256(json.dumps(description, sort_keys=True).encode()).hexdigest()


def _assemble(reference, average, spaces, n_faces, source, key, turned_over, texture=None) -> FaceModel:
    return FaceModel(
        texture=texture,
        reference=reference,
        average=average,
        spaces=spaces,
        rest=RestFrames.of(average, reference.faces),
        solver=PoissonSolver(average, reference.faces),
        n_faces=n_faces,
        source=source,
        key=key,
        turned_over=turned_over,
        laplacian=triangle_laplacian(reference.faces),
    )


def build_model(
    n_faces: int = DEFAULT_FACES,
    *,
    seed: int = DATASET_SEED,
    faces_dir: str | Path | None = None,
    progress: Progress | None = None,
    weighting: str = "area",
    turned_over: str = "repair",
) -> FaceModel:
    """Build a face model from sampled humans or from a folder of reference-topology meshes.

    Parameters
    ----------
    n_faces : int
        Number of sampled humans (ignored with ``faces_dir``).
    seed : int
        Seed of the sampled dataset.
    faces_dir : path, optional
        A folder of meshes in the reference topology to build from instead.
    progress : callable(fraction, message), optional
    weighting : {"area", "uniform"}
        Inner product of the PCA spaces: each triangle weighted by its rest area (the metric the
        reconstruction minimises; the default, chosen by measurement) or all alike (the paper).
    turned_over : {"repair", "keep"}
        Whether dataset faces' turned-over triangles are repaired before the PCA (the default,
        chosen by measurement) or kept as they are.

    Returns
    -------
    FaceModel
    """
    if weighting not in WEIGHTINGS or turned_over not in TURNED_OVER_HANDLING:
        raise ValueError(f"weighting must be in {WEIGHTINGS} and turned_over in {TURNED_OVER_HANDLING}")
    progress = progress or _no_progress
    reference = load_reference()
    textures = None
    if faces_dir is None:
        if n_faces < N_COMPONENTS + 1:
            raise ValueError(f"a sampled dataset needs at least {N_COMPONENTS + 1} faces")
        faces = sample_humans(reference, n_faces, seed)
        source = _source(n_faces, seed)
        key = _inputs_key(reference, n_faces, seed, None, weighting, turned_over)
    else:
        faces, files, textures = folder_faces(reference, faces_dir)
        n_faces = len(faces)
        source = _source(n_faces, seed, faces_dir)
        key = _inputs_key(reference, n_faces, seed, files, weighting, turned_over)
    progress(0.02, "dataset ready")

    average = faces.mean(axis=0)
    provisional = _assemble(reference, average, {}, n_faces, source, key, turned_over)
    logr = np.empty((n_faces, 3 * reference.n_faces))
    stretch = np.empty((n_faces, 6 * reference.n_faces))
    for index, vertices in enumerate(faces):
        features = provisional.identity_features(vertices)
        logr[index] = features.log_rotation.ravel()
        stretch[index] = features.stretch.ravel()
        if index % 20 == 0:
            progress(0.05 + 0.3 * index / n_faces, f"gradients of face {index + 1}/{n_faces}")

    if weighting == "area":
        area_weight = provisional.rest.areas / provisional.rest.areas.mean()
    else:
        area_weight = np.ones(reference.n_faces)
    components = min(N_COMPONENTS, n_faces - 1)
    spaces = {}
    for offset, (name, samples) in enumerate((("logR", logr), ("S", stretch))):
        progress(0.36 + 0.04 * offset, f"PCA of the {name} space")
        spaces[name] = fit_pca(samples, components, np.repeat(area_weight, SPACE_WIDTH[name]))
    del logr, stretch

    work_map = TexelMap.of(reference.uv, reference.faces, TEXTURE_RESOLUTION)
    if textures is None:
        seeds = [texture_seed(index, seed) for index in range(n_faces)]
        tones = dataset_tones(
            faces, seeds, TEXTURE_RESOLUTION, lambda f: progress(0.45 + 0.4 * f, "generating skin textures")
        )
    elif all(texture is not None for texture in textures):
        tones = np.stack([split_texture(texture, work_map).tone for texture in textures])
    else:
        tones = None
    texture = None
    if tones is not None:
        progress(0.88, "PCA of the texture space")
        texture, _, _ = fit_texture_space(tones, work_map, components)
        texture = dataclasses.replace(texture, images=_stored(texture.images, "images"))
    spaces = {name: rounded(space, STORAGE["basis"], STORAGE["mean"]) for name, space in spaces.items()}
    progress(1.0, "model built")
    return FaceModel(**{**provisional.__dict__, "spaces": spaces, "texture": texture})


def _stored(array: np.ndarray, kind: str) -> np.ndarray:
    """``array`` rounded to its storage dtype (``STORAGE``), in its own dtype."""
    return array.astype(STORAGE[kind]).astype(array.dtype)


@intrinsic
def _as_float32(typingctx, bits):
    """The float32 whose bits are the uint32 ``bits``."""

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], llvm_ir.FloatType())

    return types.float32(types.uint32), codegen


@numba.njit(cache=True, nogil=True)
def _widen_half(bits, out):
    # Exactly float16 → float32 from the bit fields: a normal number moves its exponent and
    # significand into place, a subnormal one is its significand times 2⁻²⁴ (no subnormal float
    # arithmetic); vectorised, twice as fast as numpy's cast. One core: the time left is the
    # fresh pages of the output, which a second core did not make faster. Without the GIL, so
    # that a load in a worker thread leaves the window's thread running.
    for i in range(bits.shape[0]):
        word = np.uint32(bits[i])
        sign = (word & np.uint32(0x8000)) << np.uint32(16)
        shifted = (word & np.uint32(0x7FFF)) << np.uint32(13)
        if (word & np.uint32(0x7C00)) == np.uint32(0x7C00):  # infinity or NaN
            normal = _as_float32(sign | np.uint32(0x7F800000) | shifted)
        else:
            normal = _as_float32(sign | (shifted + np.uint32(112 << 23)))
        small = np.float32(word & np.uint32(0x3FF)) * np.float32(2.0**-24)
        out[i] = normal if word & np.uint32(0x7C00) else (-small if sign else small)
    return out


def widen_half(array: np.ndarray) -> np.ndarray:
    """A float16 array as float32, exactly (NaNs stay NaNs, infinities infinities)."""
    flat = np.ascontiguousarray(array).reshape(-1).view(np.uint16)
    return _widen_half(flat, np.empty(flat.shape, np.float32)).reshape(array.shape)


def default_cache_dir() -> Path:
    """The per-user cache folder, or ``EMBODY_CACHE_DIR`` when it is set and not empty (``~`` expanded,
    a relative path taken from the working folder)."""
    override = os.environ.get("EMBODY_CACHE_DIR")
    if override:
        return Path(override).expanduser().absolute()
    return Path(platformdirs.user_cache_dir("embody"))


def cache_path(key: str, source: str, folder: Path | None = None) -> Path:
    """The cache file of the model with ``key`` made of ``source`` (``FaceModel.source``)."""
    digest = hashlib.sha256(source.encode()).hexdigest()[:8]
    return (folder or default_cache_dir()) / f"model-v{MODEL_FORMAT}-{digest}-{key[:20]}.npz"


def default_model_path(n_faces: int = DEFAULT_FACES) -> Path:
    """Where ``load_model()`` caches the model of ``n_faces`` sampled humans, built or not."""
    return cache_path(
        _inputs_key(load_reference(), n_faces, DATASET_SEED, None), _source(n_faces, DATASET_SEED)
    )


def save_model(model: FaceModel, path: str | Path) -> Path:
    """Write a model to an uncompressed ``.npz`` (no pickle), atomically.

    Bases and texture images are written in their storage dtypes (``STORAGE``), which a model from
    :func:`build_model` holds exactly, with the Gram matrices of the rounded bases (which keep
    projections exact); the inner-product weights once per triangle.
    Uncompressed because the load is the cost that counts: deflate saved 8 % and made reading
    nine times slower (docs/benchmarks.md).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {
        "format": np.array(MODEL_FORMAT),
        "key": np.array(model.key),
        "reference": np.array(model.reference.digest),
        "n_faces": np.array(model.n_faces),
        "source": np.array(model.source),
        "turned_over": np.array(model.turned_over),
        "average": model.average,
    }
    if model.texture is not None:
        arrays.update(
            {
                "tex.resolution": np.array(model.texture.resolution),
                "tex.average": model.texture.average,
                "tex.eigenvalues": model.texture.eigenvalues,
                "tex.images": model.texture.images.astype(STORAGE["images"]),
            }
        )
    for name, space in model.spaces.items():
        width = SPACE_WIDTH[name]
        per_triangle = space.weights[::width]
        if not np.array_equal(np.repeat(per_triangle, width), space.weights):
            raise ModelError(f"the {name} space's weights are not one per triangle", path)
        arrays.update(
            {
                f"{name}.mean": space.mean.astype(STORAGE["mean"]),
                f"{name}.basis": space.basis.astype(STORAGE["basis"]),
                f"{name}.eigenvalues": space.eigenvalues,
                f"{name}.weights": per_triangle,
                f"{name}.gram": space.gram,
            }
        )
    with atomic_file(path) as stream:
        np.savez(stream, **arrays)
    return path


def _mapped_arrays(path: Path) -> dict[str, np.ndarray]:
    """The arrays of an uncompressed ``.npz``, each checked against its CRC-32, as read-only views
    of the file mapped into memory (copies for all but the float16 ones, which are widened from
    there).

    ``np.load`` copies every member out of the zip in 256 kB reads and checks it with zlib's CRC;
    mapping spares the copy of 60 MB, and ISA-L's CRC (``isal``, a dependency for the crowd's PNGs)
    takes 5 ms where zlib's took 30 (docs/benchmarks.md).
    """
    arrays = {}
    with open(path, "rb") as stream, zipfile.ZipFile(stream) as archive:
        mapped = mmap.mmap(stream.fileno(), 0, access=mmap.ACCESS_READ)
        for info in archive.infolist():
            if info.compress_type != zipfile.ZIP_STORED or not info.filename.endswith(".npy"):
                raise ValueError(f"{info.filename} is not a stored array")
            name_length, extra_length = struct.unpack_from("<HH", mapped, info.header_offset + 26)
            start = info.header_offset + 30 + name_length + extra_length
            member = memoryview(mapped)[start : start + info.file_size]
            if len(member) != info.file_size or isal_zlib.crc32(member) != info.CRC:
                raise ValueError(f"{info.filename} fails its CRC-32")
            header = io.BytesIO(member[: min(len(member), 4096)])
            version = np.lib.format.read_magic(header)
            read_header = (
                np.lib.format.read_array_header_1_0
                if version == (1, 0)
                else np.lib.format.read_array_header_2_0
            )
            shape, fortran, dtype = read_header(header)
            if dtype.hasobject or fortran:
                raise ValueError(f"{info.filename} is not a plain C-ordered array")
            count = int(np.prod(shape))
            array = np.frombuffer(member, dtype, count=count, offset=header.tell()).reshape(shape)
            # Views of the mapping are kept only for what is widened at once; the file is unmapped
            # when the last of them goes.
            arrays[info.filename[: -len(".npy")]] = array if dtype == np.float16 else array.copy()
    return arrays


def read_model(path: str | Path, expected_key: str | None = None) -> FaceModel:
    """Read a model file, checking its format, integrity and (optionally) its inputs' key.

    Raises
    ------
    ModelError
        Missing, corrupt (the zip's CRC catches damaged bytes), of another format or version,
        built from other inputs, or with non-finite values.
    """
    path = Path(path)
    try:
        arrays = _mapped_arrays(path)
    except FileNotFoundError:
        raise ModelError("model file not found", path) from None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError, struct.error) as error:
        raise ModelError(f"model file is corrupt ({error})", path) from None
    return _model_of(arrays, path, expected_key)


def _model_of(arrays: dict[str, np.ndarray], path: Path, expected_key: str | None) -> FaceModel:
    """The model of a file's arrays (``_mapped_arrays``), checked to be what this version writes."""
    reference = load_reference()
    try:
        if int(arrays["format"]) != MODEL_FORMAT:
            raise ModelError(f"model format {int(arrays['format'])} is not {MODEL_FORMAT}", path)
        if str(arrays["reference"]) != reference.digest:
            raise ModelError("model was built from other reference data", path)
        if expected_key is not None and str(arrays["key"]) != expected_key:
            raise ModelError("model was built from other inputs (stale)", path)
        stored = {name: arrays[f"{name}.basis"] for name in GEOMETRY_SPACES}
        means = {name: arrays[f"{name}.mean"] for name in GEOMETRY_SPACES}
        weights = {name: arrays[f"{name}.weights"] for name in GEOMETRY_SPACES}
        eigenvalues = {name: arrays[f"{name}.eigenvalues"] for name in GEOMETRY_SPACES}
        grams = {name: arrays[f"{name}.gram"] for name in GEOMETRY_SPACES}
        average = arrays["average"]
        turned_over = str(arrays["turned_over"])
    except KeyError as error:
        raise ModelError(f"model file lacks {error}", path) from None
    for name in GEOMETRY_SPACES:
        # Damaged bytes fail the zip's CRC-32 on reading; what is checked here is that the
        # arrays are what this version writes.
        width = SPACE_WIDTH[name] * reference.n_faces
        if means[name].shape != (width,) or stored[name].ndim != 2 or stored[name].shape[1] != width:
            raise ModelError(f"model's {name} space has the wrong shape", path)
        if weights[name].shape != (reference.n_faces,):
            raise ModelError(f"model's {name} weights have the wrong shape", path)
        if stored[name].dtype != STORAGE["basis"] or means[name].dtype != STORAGE["mean"]:
            raise ModelError(f"model's {name} space is stored in the wrong precision", path)
        count = len(stored[name])
        if eigenvalues[name].shape != (count,) or grams[name].shape != (count, count):
            raise ModelError(f"model's {name} space has the wrong shape", path)
        if not (np.isfinite(eigenvalues[name]).all() and np.isfinite(grams[name]).all()):
            raise ModelError(f"model's {name} space is invalid", path)
    if average.shape != reference.vertices.shape or not np.isfinite(average).all():
        raise ModelError("model's average face is invalid", path)
    if turned_over not in TURNED_OVER_HANDLING:
        raise ModelError(f"model's turned-over handling {turned_over!r} is unknown", path)
    texture = None
    if "tex.images" in arrays:
        work_map = TexelMap.of(reference.uv, reference.faces, int(arrays["tex.resolution"]))
        images = arrays["tex.images"]
        expected = (len(arrays["tex.eigenvalues"]), 2, work_map.count)
        if images.shape != expected or images.dtype != STORAGE["images"]:
            raise ModelError("model's texture space has the wrong shape or precision", path)
        texture = TextureSpace(
            work_map=work_map,
            average=arrays["tex.average"],
            eigenvalues=arrays["tex.eigenvalues"],
            images=widen_half(images),
        )
    spaces = {
        name: PCASpace(
            mean=means[name].astype(np.float64),
            basis=widen_half(stored[name]),
            eigenvalues=eigenvalues[name],
            weights=np.repeat(weights[name], SPACE_WIDTH[name]),
            gram=grams[name],
        )
        for name in GEOMETRY_SPACES
    }
    return _assemble(
        reference,
        average,
        spaces,
        int(arrays["n_faces"]),
        str(arrays["source"]),
        str(arrays["key"]),
        turned_over,
        texture,
    )


def remove_superseded(kept: Path) -> list[Path]:
    """Remove the cache files that ``kept`` supersedes in its folder; the paths removed.

    Superseded: of another format version, or of the same source (the same humans) with another
    key (built by other code), and not newer than ``kept`` (a file another process saved since is
    its to keep). A model of another source (another face count, a folder of one's own) is another
    model, not a stale one, and stays. Only names of the cache's own pattern (``CACHE_NAME``) are
    touched, and only complete files: a model is written under a temporary name and renamed into
    place (``atomic_file``), so a file still being written does not have such a name yet. A file
    that cannot be removed (open elsewhere on Windows) is left.
    """
    mine = CACHE_NAME.match(kept.name)
    try:
        newest = kept.stat().st_mtime
        entries = list(os.scandir(kept.parent))
    except OSError:
        return []
    removed = []
    for entry in entries:
        other = CACHE_NAME.match(entry.name)
        if entry.name == kept.name or other is None or mine is None:
            continue
        same_format = other["format"] == mine["format"]
        if same_format and other["source"] is not None and other["source"] != mine["source"]:
            continue
        try:
            if not entry.is_file(follow_symlinks=False) or entry.stat().st_mtime > newest:
                continue
            os.unlink(entry.path)
        except OSError:
            continue
        removed.append(Path(entry.path))
    return removed


def _unwritable(folder: Path) -> OSError | None:
    """Why a model cannot be cached in ``folder`` (None if it can): made if absent, then written to."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as error:
        return error
    return None


def _warn_unwritable(folder: Path, error: OSError) -> None:
    source = " (EMBODY_CACHE_DIR)" if os.environ.get("EMBODY_CACHE_DIR") else ""
    warnings.warn(
        CacheWarning(
            f"the model cache folder {folder}{source} cannot be written ({error.strerror or error}): "
            "the face model is built now and again at every start; set EMBODY_CACHE_DIR to a "
            "writable folder to keep it"
        ),
        stacklevel=3,
    )


def load_model(
    path: str | Path | None = None,
    *,
    n_faces: int = DEFAULT_FACES,
    faces_dir: str | Path | None = None,
    progress: Progress | None = None,
    rebuild: bool = False,
) -> FaceModel:
    """The face model: from ``path``, or the cached default (built and cached on first use).

    Parameters
    ----------
    path : path, optional
        A model file written by :func:`save_model`; it must be valid.
    n_faces, faces_dir
        What the cached model is built from when ``path`` is not given.
    progress : callable(fraction, message), optional
        Told about a build, and why it happens when a cache file was unusable.
    rebuild : bool
        Build even if a valid cache file exists.

    Warns
    -----
    CacheWarning
        The cache file was unusable (corrupt, or written by another version from the same inputs)
        and is rebuilt; or the cache folder cannot be written, so the model is built at every
        start (warned before the build).
    """
    if path is not None:
        return read_model(path)
    progress = progress or _no_progress
    reference = load_reference()
    if faces_dir is None:
        key, source = _inputs_key(reference, n_faces, DATASET_SEED, None), _source(n_faces, DATASET_SEED)
    else:
        _, files, _ = folder_faces(reference, faces_dir)
        key = _inputs_key(reference, len(files), DATASET_SEED, files)
        source = _source(len(files), DATASET_SEED, faces_dir)
    target = cache_path(key, source)
    if target.exists() and not rebuild:
        try:
            return read_model(target, expected_key=key)
        except ModelError as error:
            warnings.warn(
                CacheWarning(f"the cached face model is unusable, so it is built again: {error}"),
                stacklevel=2,
            )
            progress(0.0, f"rebuilding: the cached model was unusable ({error.problem})")
    unwritable = _unwritable(target.parent)
    if unwritable is not None:
        _warn_unwritable(target.parent, unwritable)
    with threadpool_limits(limits=int(os.environ.get("EMBODY_BUILD_THREADS", os.cpu_count() or 1))):
        started = time.perf_counter()
        model = build_model(n_faces, faces_dir=faces_dir, progress=progress)
        object.__setattr__(model, "build_seconds", time.perf_counter() - started)
    if unwritable is None:
        try:
            save_model(model, target)
        except OSError as error:  # the folder was writable a minute ago: full, or changed since
            _warn_unwritable(target.parent, error)
        else:
            remove_superseded(target)
    return model
