"""Mesh I/O: validated faces in, atomic OBJ (+ MTL + PNG) out, all through trimesh."""

from __future__ import annotations

import contextlib
import os
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import trimesh

from .errors import MeshFileError, NonFiniteError, OutputError

MESH_SUFFIXES = (".obj", ".ply", ".stl", ".off", ".glb", ".gltf")


@dataclass(frozen=True, eq=False)
class Face:
    """A validated triangle mesh.

    Attributes
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int64
    uv : (n, 2) float64 or None
        Per-vertex texture coordinates.
    texture : (H, W, 3) uint8 or None
        sRGB image, row 0 at the top (v = 1).
    vertex_colors : (n, 3) uint8 or None
    name : str
        Where the face came from, for messages and titles.
    """

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray | None = None
    texture: np.ndarray | None = None
    vertex_colors: np.ndarray | None = None
    name: str = ""

    def with_vertices(self, vertices: np.ndarray) -> "Face":
        """The same face (topology, UVs, texture) with new vertex positions."""
        return replace(self, vertices=np.asarray(vertices, np.float64))

    @property
    def diagonal(self) -> float:
        """Length of the bounding-box diagonal."""
        return float(np.linalg.norm(self.vertices.max(0) - self.vertices.min(0)))


def _texture_image(visual) -> np.ndarray | None:
    material = getattr(visual, "material", None)
    image = getattr(material, "image", None) if material is not None else None
    if image is None and material is not None and hasattr(material, "baseColorTexture"):
        image = material.baseColorTexture
    if image is None:
        return None
    return np.asarray(image.convert("RGB"), dtype=np.uint8)


def _as_single_mesh(loaded, path: Path) -> trimesh.Trimesh:
    if isinstance(loaded, trimesh.Scene):
        meshes = [g for g in loaded.geometry.values() if isinstance(g, trimesh.Trimesh)]
        if not meshes:
            raise MeshFileError("is not a triangle mesh (no geometry in the file)", path)
        loaded = meshes[0] if len(meshes) == 1 else trimesh.util.concatenate(meshes)
    if not isinstance(loaded, trimesh.Trimesh):
        raise MeshFileError(f"is not a triangle mesh (it holds a {type(loaded).__name__})", path)
    return loaded


def load_face(path: str | os.PathLike) -> Face:
    """Read and validate a face mesh.

    Parameters
    ----------
    path : str or path-like
        An OBJ, PLY, STL, OFF, GLB or glTF file.

    Returns
    -------
    Face

    Raises
    ------
    MeshFileError
        Missing, empty, unreadable, of an unknown format, or not a triangle mesh.
    NonFiniteError
        Coordinates or UVs with NaN or infinity.
    """
    path = Path(path)
    if not path.exists():
        raise MeshFileError("file not found", path)
    if path.is_dir():
        raise MeshFileError("is a folder, not a mesh file", path)
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise MeshFileError(f"unsupported file type {path.suffix!r} (use {', '.join(MESH_SUFFIXES)})", path)
    if path.stat().st_size == 0:
        raise MeshFileError("file is empty", path)
    try:
        loaded = trimesh.load(str(path), process=False, maintain_order=True)
    except Exception as error:  # trimesh raises many unrelated types for a bad file
        raise MeshFileError(f"cannot be read as a mesh ({type(error).__name__}: {error})", path) from None
    mesh = _as_single_mesh(loaded, path)
    vertices = np.asarray(mesh.vertices, np.float64)
    faces = np.asarray(mesh.faces, np.int64)
    if len(vertices) == 0 or len(faces) == 0:
        raise MeshFileError("is not a triangle mesh (no vertices or no faces)", path)
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.min() < 0 or faces.max() >= len(vertices):
        raise MeshFileError("has faces that are not valid triangles of its vertices", path)
    if not np.isfinite(vertices).all():
        bad = int((~np.isfinite(vertices)).any(axis=1).sum())
        raise NonFiniteError(f"{bad} vertices have NaN or infinite coordinates", path)

    uv = texture = colors = None
    visual = mesh.visual
    if isinstance(visual, trimesh.visual.TextureVisuals):
        if visual.uv is not None and len(visual.uv) == len(vertices):
            uv = np.asarray(visual.uv, np.float64)
            if not np.isfinite(uv).all():
                raise NonFiniteError("texture coordinates contain NaN or infinity", path)
        texture = _texture_image(visual) if uv is not None else None
    elif isinstance(visual, trimesh.visual.ColorVisuals) and visual.kind == "vertex":
        colors = np.asarray(visual.vertex_colors, np.uint8)[:, :3]
    return Face(vertices, faces, uv, texture, colors, name=path.name)


def _trimesh_of(face: Face) -> trimesh.Trimesh:
    visual = None
    if face.uv is not None and face.texture is not None:
        from PIL import Image

        material = trimesh.visual.material.SimpleMaterial(image=Image.fromarray(face.texture))
        visual = trimesh.visual.TextureVisuals(uv=face.uv, material=material)
    elif face.uv is not None:
        visual = trimesh.visual.TextureVisuals(uv=face.uv)
    elif face.vertex_colors is not None:
        visual = trimesh.visual.ColorVisuals(vertex_colors=face.vertex_colors)
    return trimesh.Trimesh(face.vertices, face.faces, visual=visual, process=False)


def _umask() -> int:
    current = os.umask(0)
    os.umask(current)
    return current


@contextlib.contextmanager
def atomic_file(path: str | os.PathLike):
    """Write a file under a temporary name beside it and rename it into place on success.

    Yields a binary stream. On any error the temporary file is removed and the error re-raised,
    so the target is either the old file or the complete new one, never half of one.
    """
    path = Path(path)
    handle, temp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    try:
        with os.fdopen(handle, "wb") as stream:
            yield stream
        os.chmod(temp, 0o666 & ~_umask())
        os.replace(temp, path)
    except BaseException:
        Path(temp).unlink(missing_ok=True)
        raise


def check_output_path(path: str | os.PathLike) -> Path:
    """Validate an OBJ export path before any work is done for it.

    Raises
    ------
    OutputError
        Not an ``.obj``, a folder, in a folder that does not exist, or not writable.
    """
    path = Path(path)
    if path.suffix.lower() != ".obj":
        raise OutputError("export path must end in .obj", path)
    if path.is_dir():
        raise OutputError("is a folder", path)
    if not path.parent.is_dir():
        raise OutputError("folder does not exist", path.parent)
    if not os.access(path.parent, os.W_OK):
        raise OutputError("folder is not writable", path.parent)
    return path


def save_obj(face: Face, path: str | os.PathLike) -> list[Path]:
    """Write a face as OBJ, plus an MTL and a PNG beside it when it is textured.

    The files are written under temporary names in the target folder and renamed into place,
    the OBJ last, so a failed export leaves no partial file behind.

    Parameters
    ----------
    face : Face
    path : str or path-like
        The ``.obj`` file to write; the MTL and PNG take its stem.

    Returns
    -------
    written : list of Path
        Every file written, the OBJ first.

    Raises
    ------
    OutputError
        The folder does not exist or is not writable, or the path is not an ``.obj``.
    """
    path = check_output_path(path)
    folder = path.parent
    stem = path.stem
    obj_text, extras = trimesh.exchange.obj.export_obj(
        _trimesh_of(face),
        include_normals=False,
        include_texture=face.uv is not None and face.texture is not None,
        mtl_name=f"{stem}.mtl",
        return_texture=True,
        header=f"embody result: {face.name}" if face.name else "embody result",
        digits=10,
    )
    files = {path: obj_text.encode()}
    for name, data in extras.items():
        if name.endswith(".mtl"):
            data = data.replace(b"material_0.png", f"{stem}.png".encode())
            name = f"{stem}.mtl"
        elif name.lower().endswith(".png"):
            name = f"{stem}.png"
        files[folder / name] = data
    if path in files and extras:
        files[path] = obj_text.replace("material_0.png", f"{stem}.png").encode()

    mode = 0o666 & ~_umask()
    temporaries: list[tuple[Path, Path]] = []
    placed: list[Path] = []
    try:
        for target, data in files.items():
            handle, temp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part", dir=folder)
            temporaries.append((Path(temp), target))
            with os.fdopen(handle, "wb") as stream:
                stream.write(data)
            os.chmod(temp, mode)
        for temp, target in sorted(temporaries, key=lambda pair: pair[1] == path):
            os.replace(temp, target)
            placed.append(target)
    except OSError as error:
        for temp, _ in temporaries:
            temp.unlink(missing_ok=True)
        for target in placed:
            target.unlink(missing_ok=True)
        raise OutputError(f"cannot write ({error.strerror or error})", path) from None
    return [path] + [target for target in files if target != path]
