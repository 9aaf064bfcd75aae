"""Mesh I/O: validated faces in (through trimesh), atomic OBJ (+ MTL + PNG) out.

The writer is vectorised rather than trimesh's: the OBJ's lines come from one ``%``-format of a
whole array, and the lines that depend only on the topology and UVs (``vt`` and ``f``) are kept
for the next face with the same ones, so a crowd of characters on one mesh formats only its
vertices. The PNG is filter type 0 rows through zlib, whose level is the caller's choice; with
the optional ``isal`` package (the ``fast`` extra) levels 0–3 go through ISA-L's deflate, which
writes the same format about five times faster (docs/crowd.md).

trimesh is imported by the reader, not at the top: with the SciPy modules and networkx it pulls
in it costs 0.6 s, and the window's default start reads no mesh file.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import struct
import tempfile
import zlib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .errors import MeshFileError, NonFiniteError, OutputError

if TYPE_CHECKING:
    import trimesh

try:
    from isal import isal_zlib as _fast_zlib
except ImportError:  # optional: zlib's own deflate does the same, only slower
    _fast_zlib = None
FAST_ZLIB_LEVELS = range(0, 4)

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
    import trimesh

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
    import trimesh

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


PNG_LEVEL = 6
"""zlib level of an exported texture: Pillow's default (as trimesh's export had it)."""
MATERIAL = "material_0"
_TOPOLOGY_CACHE: dict[bytes, bytes] = {}
_TOPOLOGY_CACHE_SIZE = 4


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def png_bytes(image: np.ndarray, level: int = PNG_LEVEL) -> bytes:
    """An (H, W, 3) uint8 image as PNG bytes: 8-bit RGB, every row filter type 0, zlib ``level``.

    Measured on the 1024² result textures (docs/crowd.md): unfiltered rows compress better than
    Pillow's adaptive filters (the skin's fine noise defeats prediction), in less time.
    """
    image = np.ascontiguousarray(np.asarray(image, np.uint8)[..., :3])
    height, width = image.shape[:2]
    rows = np.zeros((height, 1 + 3 * width), np.uint8)
    rows[:, 1:] = image.reshape(height, 3 * width)
    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"".join(
        [b"\x89PNG\r\n\x1a\n", _png_chunk(b"IHDR", header),
         _png_chunk(b"IDAT", _deflate(rows.data, level)), _png_chunk(b"IEND", b"")]
    )


def _deflate(data, level: int) -> bytes:
    if _fast_zlib is not None and level in FAST_ZLIB_LEVELS:
        return _fast_zlib.compress(data, level)
    return zlib.compress(data, level)


def _rows(template: str, values: np.ndarray) -> str:
    """One line of ``template`` per row of ``values``, formatted in a single ``%`` operation."""
    return (template * len(values)) % tuple(values.ravel().tolist())


def _topology_lines(faces: np.ndarray, uv: np.ndarray | None) -> bytes:
    """The ``vt`` and ``f`` lines, cached by content: they are the same for every face of a mesh."""
    faces = np.ascontiguousarray(faces, np.int64)
    digest = hashlib.blake2b(faces.data, digest_size=16)
    if uv is not None:
        uv = np.ascontiguousarray(uv, np.float64)
        digest.update(uv.data)
    key = digest.digest() + bytes([uv is not None]) + struct.pack(">qq", len(faces), -1 if uv is None else len(uv))
    text = _TOPOLOGY_CACHE.get(key)
    if text is None:
        one_based = faces + 1
        if uv is None:
            text = _rows("f %d %d %d\n", one_based).encode()
        else:
            text = (_rows("vt %.10f %.10f\n", uv) + _rows("f %d/%d %d/%d %d/%d\n", one_based.repeat(2, axis=1))).encode()
        if len(_TOPOLOGY_CACHE) >= _TOPOLOGY_CACHE_SIZE:
            _TOPOLOGY_CACHE.pop(next(iter(_TOPOLOGY_CACHE)))
        _TOPOLOGY_CACHE[key] = text
    return text


def _obj_files(face: Face, path: Path, png_level: int) -> dict[Path, bytes]:
    """Every file of a face's export, by path: the OBJ first, then the MTL and PNG when textured."""
    stem = path.stem
    header = f"# embody result: {face.name}\n" if face.name else "# embody result\n"
    textured = face.uv is not None and face.texture is not None
    lines = [header.encode()]
    if textured:
        lines.append(f"mtllib {stem}.mtl\nusemtl {MATERIAL}\n".encode())
        lines.append(_rows("v %.10f %.10f %.10f\n", np.asarray(face.vertices, np.float64)).encode())
    elif face.vertex_colors is not None:
        colours = np.asarray(face.vertex_colors, np.float64)[:, :3] / 255.0
        values = np.hstack([np.asarray(face.vertices, np.float64), colours])
        lines.append(_rows("v %.10f %.10f %.10f %.10f %.10f %.10f\n", values).encode())
    else:
        lines.append(_rows("v %.10f %.10f %.10f\n", np.asarray(face.vertices, np.float64)).encode())
    lines.append(_topology_lines(face.faces, face.uv if textured else None))
    files = {path: b"".join(lines)}
    if textured:
        material = (
            f"{header}\nnewmtl {MATERIAL}\nKa 0.40000000 0.40000000 0.40000000\nKd 0.40000000 0.40000000 0.40000000\n"
            f"Ks 0.40000000 0.40000000 0.40000000\nNs 1.00000000\nmap_Kd {stem}.png"
        )
        files[path.with_suffix(".mtl")] = material.encode()
        files[path.with_suffix(".png")] = png_bytes(face.texture, png_level)
    return files


def save_obj(face: Face, path: str | os.PathLike, *, png_level: int = PNG_LEVEL) -> list[Path]:
    """Write a face as OBJ, plus an MTL and a PNG beside it when it is textured.

    The files are written under temporary names in the target folder and renamed into place,
    the OBJ last, so a failed export leaves no partial file behind.

    Parameters
    ----------
    face : Face
        Written with its UVs, material and texture when it has a texture, else with its vertex
        colours when it has them.
    path : str or path-like
        The ``.obj`` file to write; the MTL and PNG take its stem.
    png_level : int
        zlib level (0–9) of the PNG: 1 takes a fifth of 6's time for a quarter more bytes.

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
    files = _obj_files(face, path, png_level)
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
    return list(files)
