"""The face model: dataset, average face, geometry spaces and the factored reconstruction system.

Built once (seconds) and cached in the per-user cache folder as an ``.npz`` without pickle,
keyed by a hash of everything it is built from; a stale or corrupt cache file is rebuilt.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import time
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import platformdirs
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from threadpoolctl import threadpool_limits

from .dataset import DATASET_SEED, folder_faces, sample_humans
from .errors import ModelError
from .gradients import GeometryFeatures, RestFrames, vertex_face_incidence
from .meshio import atomic_file
from .reference import Reference, load_reference
from .skin import SKIN_GENERATOR, dataset_tones, texture_seed
from .solve import PoissonSolver
from .spaces import PCASpace, fit_pca
from .texture import TextureSpace, fit_texture_space, split_texture
from .uvlayout import TexelMap

MODEL_FORMAT = 2
TEXTURE_RESOLUTION = 256
DEFAULT_FACES = 400
N_COMPONENTS = 99
GEOMETRY_SPACES = ("logR", "S")
SPACE_WIDTH = {"logR": 3, "S": 6}
TURNED_OVER_ANGLE = np.pi / 2
"""A triangle whose rotation from the average face exceeds this has turned over (see ``repair``)."""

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
        human are repaired before the PCA sees them (README, "Turned-over triangles").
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
        return self.texture.projectors.nbytes + self.texture.images.nbytes + self.texture.average.nbytes


WEIGHTINGS = ("area", "uniform")
TURNED_OVER_HANDLING = ("repair", "keep")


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
        source = f"{n_faces} humans sampled from the ICT identity model (seed {seed})"
        key = _inputs_key(reference, n_faces, seed, None, weighting, turned_over)
    else:
        faces, files, textures = folder_faces(reference, faces_dir)
        n_faces = len(faces)
        source = f"{n_faces} faces from {Path(faces_dir).resolve()}"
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
    progress(1.0, "model built")
    return FaceModel(**{**provisional.__dict__, "spaces": spaces, "texture": texture})


def default_cache_dir() -> Path:
    """The per-user cache folder (``EMBODY_CACHE_DIR`` overrides it)."""
    return Path(os.environ.get("EMBODY_CACHE_DIR") or platformdirs.user_cache_dir("embody"))


def cache_path(key: str, folder: Path | None = None) -> Path:
    return (folder or default_cache_dir()) / f"model-v{MODEL_FORMAT}-{key[:20]}.npz"


def default_model_path(n_faces: int = DEFAULT_FACES) -> Path:
    """Where ``load_model()`` caches the model of ``n_faces`` sampled humans, built or not."""
    return cache_path(_inputs_key(load_reference(), n_faces, DATASET_SEED, None))


def save_model(model: FaceModel, path: str | Path) -> Path:
    """Write a model to an ``.npz`` (no pickle), atomically."""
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
                "tex.projectors": model.texture.projectors,
                "tex.images": model.texture.images,
            }
        )
    for name, space in model.spaces.items():
        arrays.update(
            {
                f"{name}.mean": space.mean,
                f"{name}.basis": space.basis,
                f"{name}.eigenvalues": space.eigenvalues,
                f"{name}.weights": space.weights,
            }
        )
    with atomic_file(path) as stream:
        np.savez(stream, **arrays)
    return path


def read_model(path: str | Path, expected_key: str | None = None) -> FaceModel:
    """Read a model file, checking its format, integrity and (optionally) its inputs' key.

    Raises
    ------
    ModelError
        Missing, corrupt (the zip's CRC catches damaged bytes), of another format or version,
        built from other inputs, or with non-finite values.
    """
    path = Path(path)
    reference = load_reference()
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except FileNotFoundError:
        raise ModelError("model file not found", path) from None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError) as error:
        raise ModelError(f"model file is corrupt ({error})", path) from None
    try:
        if int(arrays["format"]) != MODEL_FORMAT:
            raise ModelError(f"model format {int(arrays['format'])} is not {MODEL_FORMAT}", path)
        if str(arrays["reference"]) != reference.digest:
            raise ModelError("model was built from other reference data", path)
        if expected_key is not None and str(arrays["key"]) != expected_key:
            raise ModelError("model was built from other inputs (stale)", path)
        spaces = {
            name: PCASpace(
                mean=arrays[f"{name}.mean"],
                basis=arrays[f"{name}.basis"],
                eigenvalues=arrays[f"{name}.eigenvalues"],
                weights=arrays[f"{name}.weights"],
            )
            for name in GEOMETRY_SPACES
        }
        average = arrays["average"]
        turned_over = str(arrays["turned_over"])
    except KeyError as error:
        raise ModelError(f"model file lacks {error}", path) from None
    width = {"logR": 3 * reference.n_faces, "S": 6 * reference.n_faces}
    for name, space in spaces.items():
        # Damaged bytes fail the zip's CRC-32 on reading; what is checked here is that the
        # arrays are what this version builds.
        if space.mean.shape != (width[name],) or space.basis.shape[1] != width[name]:
            raise ModelError(f"model's {name} space has the wrong shape", path)
        if space.basis.dtype != np.float32 or not np.isfinite(space.eigenvalues).all():
            raise ModelError(f"model's {name} space is invalid", path)
    if average.shape != reference.vertices.shape or not np.isfinite(average).all():
        raise ModelError("model's average face is invalid", path)
    if turned_over not in TURNED_OVER_HANDLING:
        raise ModelError(f"model's turned-over handling {turned_over!r} is unknown", path)
    texture = None
    if "tex.images" in arrays:
        work_map = TexelMap.of(reference.uv, reference.faces, int(arrays["tex.resolution"]))
        texture = TextureSpace(
            work_map=work_map,
            average=arrays["tex.average"],
            eigenvalues=arrays["tex.eigenvalues"],
            projectors=arrays["tex.projectors"],
            images=arrays["tex.images"],
        )
        expected = (len(texture.eigenvalues), 2, work_map.count)
        if texture.images.shape != expected or texture.projectors.shape != expected:
            raise ModelError("model's texture space has the wrong shape", path)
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
        Told about a build.
    rebuild : bool
        Build even if a valid cache file exists.
    """
    if path is not None:
        return read_model(path)
    reference = load_reference()
    if faces_dir is None:
        key = _inputs_key(reference, n_faces, DATASET_SEED, None)
    else:
        _, files, _ = folder_faces(reference, faces_dir)
        key = _inputs_key(reference, len(files), DATASET_SEED, files)
    target = cache_path(key)
    if target.exists() and not rebuild:
        try:
            return read_model(target, expected_key=key)
        except ModelError:
            pass
    with threadpool_limits(limits=int(os.environ.get("EMBODY_BUILD_THREADS", os.cpu_count() or 1))):
        started = time.perf_counter()
        model = build_model(n_faces, faces_dir=faces_dir, progress=progress)
        object.__setattr__(model, "build_seconds", time.perf_counter() - started)
    with contextlib.suppress(OSError):  # An unwritable cache folder costs a rebuild next time.
        save_model(model, target)
    return model
