"""Mesh I/O: validated faces in (through trimesh), atomic OBJ (+ MTL + PNG) out.

Reading, a file's parts (an OBJ's materials, a glTF's primitives) are moved by the scene graph
into the frame of trimesh's concatenated scene (the frame landmark sidecars are written in) and
become one face: their textures packed into one atlas, or, when no part has an image, their colours
as vertex colours. Textures an MTL names but trimesh does not find are looked for the way artists'
files need (options before the name, the author's absolute paths, backslashes, another letter case,
a ``textures/`` folder); a texture that cannot be found leaves the face uncoloured, not unreadable.

The writer is vectorised rather than trimesh's: the OBJ's lines come from one ``%``-format of a
whole array, and the lines that depend only on the topology and UVs (``vt`` and ``f``) are kept
for the next face with the same ones, so a crowd of characters on one mesh formats only its
vertices and normals. Vertices are written welded by position with area-weighted normals, so
Blender and game engines import one smooth mesh, not one split at every UV seam; the hard edges
the file's own normals had are kept. Vertex colours are also baked into a texture, since an
importer makes a material from an MTL's image but not from ``v x y z r g b``. The PNG is filter
type 0 rows through zlib, whose level is the caller's choice; with the optional ``isal`` package
(the ``fast`` extra) levels 0–3 go through ISA-L's deflate, which writes the same format about
five times faster (docs/crowd.md).

trimesh is imported by the reader, not at the top: with the SciPy modules and networkx it pulls
in it costs 0.6 s, and the window's default start reads no mesh file.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import io
import os
import re
import secrets
import shutil
import stat
import struct
import tempfile
import time
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path, PurePosixPath
from typing import TYPE_CHECKING

import numpy as np

from .errors import MeshFileError, MeshTooLargeError, NonFiniteError, OutputError, ParameterError
from .gradients import VertexNormals
from .reference import check_reference_geometry, is_reference_topology

if TYPE_CHECKING:
    import trimesh

try:
    from isal import isal_zlib as _fast_zlib
except ImportError:  # optional: zlib's own deflate does the same, only slower
    _fast_zlib = None
FAST_ZLIB_LEVELS = range(4)

MESH_SUFFIXES = (".obj", ".ply", ".stl", ".off", ".glb", ".gltf")
MAX_VERTICES = 500_000
"""Most vertices a mesh may have. A 2-million-vertex head took 142 s to register and then ran out
of memory at 6 GB; a face needs far fewer (the reference has 9,409), so bigger meshes are refused
on reading with the advice to decimate them."""
MAX_TRIANGLES = 2 * MAX_VERTICES
"""Most triangles a mesh may have (a closed triangle mesh has about twice as many as vertices)."""
BAKED_MATERIAL = "baked_vertex_colors"
"""The material of an export whose texture is baked from its vertex colours (the reader knows it by name)."""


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
        sRGB.
    name : str
        Where the face came from, for messages and titles.
    normals : (n, 3) float64 or None
        The file's own vertex normals. The writer computes the normals it writes; these only say
        where the artist had hard edges (coincident vertices whose normals differ), so they stay
        valid when the vertices move.
    """

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray | None = None
    texture: np.ndarray | None = None
    vertex_colors: np.ndarray | None = None
    name: str = ""
    normals: np.ndarray | None = None

    def with_vertices(self, vertices: np.ndarray) -> Face:
        """The same face (topology, UVs, texture) with new vertex positions."""
        return replace(self, vertices=np.asarray(vertices, np.float64))

    @property
    def diagonal(self) -> float:
        """Length of the bounding-box diagonal."""
        return float(np.linalg.norm(self.vertices.max(0) - self.vertices.min(0)))


ATLAS_MAX = 4096
"""Largest side of a texture atlas packed from a file's parts."""
_ATLAS_PADDING = 4  # texels of each part's edge repeated around it, so filtering does not bleed
_PATCH = 8  # side of the flat patch a colour-only part gets in an atlas
DEFAULT_COLOUR = np.array([255, 255, 255], np.uint8)
"""A part without a colour of its own beside coloured ones: glTF's default material (white)."""
_SRGB_TO_LINEAR = np.where(
    np.arange(256) <= 10, np.arange(256) / 255 / 12.92, ((np.arange(256) / 255 + 0.055) / 1.055) ** 2.4
)


def _srgb8(linear: np.ndarray) -> np.ndarray:
    """Linear values in [0, 1] as sRGB uint8 (the glTF transfer function)."""
    linear = np.clip(linear, 0.0, 1.0)
    srgb = np.where(linear <= 0.0031308, 12.92 * linear, 1.055 * np.power(linear, 1 / 2.4) - 0.055)
    return np.round(255 * srgb).astype(np.uint8)


@dataclass(frozen=True, eq=False)
class _Part:
    """One mesh of a file, in the file's frame, with what colours it.

    Attributes
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int64
    uv : (n, 2) float64 or None
    normals : (n, 3) float64 or None
        Read from the file.
    image : (H, W, 3) uint8 or None
        sRGB, already times the material's colour factor.
    colour : (3,) uint8 or None
        The material's own sRGB colour; None when the file gives the part none.
    colours : (n, 3) uint8 or None
        Per-vertex sRGB colours, already times the material's colour.
    """

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray | None
    normals: np.ndarray | None
    image: np.ndarray | None
    colour: np.ndarray | None
    colours: np.ndarray | None

    @property
    def flat_colour(self) -> np.ndarray:
        """(3,) uint8: the one colour that stands for the part where it cannot keep its own detail."""
        if self.image is not None:
            return self.image.reshape(-1, 3).mean(axis=0).round().astype(np.uint8)
        if self.colours is not None:
            return self.colours.mean(axis=0).round().astype(np.uint8)
        return DEFAULT_COLOUR if self.colour is None else self.colour


_MAP_OPTIONS = re.compile(
    r"^\s*(?:-(?:o|s|t)(?:\s+[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?(?=\s|$)){1,3}"
    r"|-mm\s+\S+\s+\S+|-(?:blendu|blendv|bm|boost|cc|clamp|imfchan|texres|type)\s+\S+)\s*"
)


class _AssetFinder(Mapping):
    """The files a mesh file names (MTL, textures, glTF buffers), found the way artists' files need.

    trimesh reads through this mapping instead of its own resolver. A name is tried as given (an
    absolute path), then relative to the MTL's folder and the mesh's folder, then by its base name
    in any letter case in the mesh's folder and the folders one level below it: what an MTL written
    on another machine (``C:\\Users\\...\\skin.PNG``, ``-s 1 1 1 skin.png``) needs to be found here.
    """

    def __init__(self, mesh_path: Path):
        self.file_name = mesh_path.name  # trimesh names a geometry after it
        self._folders = [mesh_path.parent]
        self._listing: list[Path] | None = None

    def _search(self) -> list[Path]:
        if self._listing is None:
            root = self._folders[-1]
            folders = [root, *sorted(p for p in root.iterdir() if p.is_dir())]
            self._listing = [f for folder in folders for f in sorted(folder.iterdir()) if f.is_file()]
        return self._listing

    def find(self, name: str) -> Path | None:
        """The file ``name`` (as an MTL or glTF writes it) stands for, or None."""
        while (options := _MAP_OPTIONS.match(name)) and options.end() > 0:
            name = name[options.end() :]
        name = name.replace("\\", "/").strip().strip('"')
        if not name:
            return None
        given = Path(name)
        candidates = ([given] if given.is_absolute() else []) + [folder / name for folder in self._folders]
        for candidate in candidates:
            if candidate.is_file():
                return candidate
        wanted = PurePosixPath(name).name.lower()
        return next((f for f in self._search() if f.name.lower() == wanted), None)

    def __getitem__(self, name: str) -> bytes:
        found = self.find(name)
        if found is None:
            raise KeyError(name)
        if found.suffix.lower() == ".mtl" and found.parent not in self._folders:
            self._folders.insert(0, found.parent)  # its textures are named relative to it
        return found.read_bytes()

    def __iter__(self):
        return iter(f.name for f in self._search())

    def __len__(self) -> int:
        return len(self._search())


def _image_array(image) -> np.ndarray:
    return np.asarray(image.convert("RGB"), dtype=np.uint8)


def _material_look(material) -> tuple[np.ndarray | None, np.ndarray | None]:
    """A trimesh material's sRGB image (times its colour factor) and its own colour, each or None."""
    from trimesh.visual.color import to_float
    from trimesh.visual.material import PBRMaterial

    if isinstance(material, PBRMaterial):
        # glTF: baseColorFactor is linear and multiplies the sRGB-encoded baseColorTexture.
        factor = None if material.baseColorFactor is None else to_float(material.baseColorFactor)[:3]
        if material.baseColorTexture is None:
            return None, None if factor is None else _srgb8(factor)
        image = _image_array(material.baseColorTexture)
        if factor is not None and (factor != 1.0).any():
            image = _srgb8(_SRGB_TO_LINEAR[image] * factor)
    else:
        # trimesh gives a mesh with UVs and no material in the file a stand-in made in memory (a 2×2
        # grey image, no format): not the artist's texture, so it must not colour the face.
        image = getattr(material, "image", None)
        image = None if image is None or image.format is None else _image_array(image)
        kwargs = getattr(material, "kwargs", {})
        colour = np.asarray(material.diffuse, np.uint8)[:3] if "kd" in kwargs else None
        if image is None:
            return None, colour
    # A texture of at most 2×2 texels of one colour (trimesh writes one for an uncoloured mesh) is a colour.
    if image.shape[0] * image.shape[1] <= 4 and (image == image[0, 0]).all():
        return None, image[0, 0]
    return image, None


def _part(mesh: trimesh.Trimesh, gltf: bool) -> _Part:
    import trimesh
    from trimesh.visual.color import to_float

    vertices = np.asarray(mesh.vertices, np.float64)
    n = len(vertices)
    # trimesh keeps normals read from the file in its cache and computes them when asked otherwise.
    normals = np.asarray(mesh.vertex_normals, np.float64) if "vertex_normals" in mesh._cache else None
    uv = image = colour = colours = None
    visual = mesh.visual
    if isinstance(visual, trimesh.visual.TextureVisuals):
        if visual.uv is not None and len(visual.uv) == n:
            uv = np.asarray(visual.uv, np.float64)
        image, colour = _material_look(visual.material)
        raw = visual.vertex_attributes.get("color")  # a glTF COLOR_0 beside a material multiplies its colour
        if image is None and raw is not None and len(raw) == n:
            factor = 1.0 if colour is None else _SRGB_TO_LINEAR[colour]
            colours = _srgb8(to_float(np.asarray(raw))[:, :3] * factor)
    elif isinstance(visual, trimesh.visual.ColorVisuals) and visual.kind == "vertex":
        colours = np.asarray(visual.vertex_colors, np.uint8)[:, :3]
        if gltf:  # COLOR_0 is linear; a PLY's or an OBJ's colours are sRGB already
            colours = _srgb8(colours / 255.0)
    return _Part(vertices, np.asarray(mesh.faces, np.int64), uv, normals, image, colour, colours)


def _parts(loaded: trimesh.Scene, path: Path) -> list[_Part]:
    """Every triangle mesh of a scene moved by its node's transform, in the order of
    ``Scene.dump`` (and so of ``Scene.to_mesh``): the frame landmark sidecars are written in."""
    import trimesh

    if not loaded.geometry:
        raise MeshFileError("is not a triangle mesh (no geometry in the file)", path)
    meshes = []
    for node in loaded.graph.nodes_geometry:
        transform, name = loaded.graph[node]
        geometry = loaded.geometry[name]
        if isinstance(geometry, trimesh.Trimesh):
            moved = geometry.copy(include_cache=True)  # Scene.dump's copy would drop the file's normals
            attributes = getattr(geometry.visual, "vertex_attributes", None)
            if attributes:  # a texture visual's copy drops them, and with them a glTF's COLOR_0
                moved.visual.vertex_attributes = dict(attributes)
            moved.apply_transform(transform)
            meshes.append(moved)
    if not meshes:
        kinds = sorted({type(g).__name__ for g in loaded.geometry.values()})
        raise MeshFileError(f"is not a triangle mesh (it holds a {', '.join(kinds)})", path)
    gltf = path.suffix.lower() in (".glb", ".gltf")
    return [_part(mesh, gltf) for mesh in meshes]


def _reduced(image: np.ndarray, factor: int) -> np.ndarray:
    from PIL import Image

    return image if factor == 1 else np.asarray(Image.fromarray(image).reduce(factor))


def _pack(images: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Shelf-pack images into one atlas at most ``ATLAS_MAX`` on a side.

    Images are halved (all but the flat patches) until the atlas fits, so a head whose parts carry
    4096² textures each still gives one texture the blend and any GPU can take.

    Returns
    -------
    atlas : (H, W, 3) uint8
    boxes : (k, 4) int64
        Each image's ``x, y, width, height`` in the atlas (texels, from the top left).
    """
    pad = _ATLAS_PADDING
    factor = 1
    while True:
        scaled = [_reduced(image, factor) if max(image.shape[:2]) > _PATCH else image for image in images]
        sizes = np.array([image.shape[:2] for image in scaled]) + 2 * pad
        width = int(max(sizes[:, 1].max(), np.ceil(np.sqrt((sizes[:, 0] * sizes[:, 1]).sum()))))
        corners = np.zeros((len(images), 2), np.int64)
        x = y = shelf = 0
        for k in np.argsort(-sizes[:, 0], kind="stable"):
            if x + sizes[k, 1] > width:
                x, y, shelf = 0, y + shelf, 0
            corners[k] = y, x
            x += sizes[k, 1]
            shelf = max(shelf, sizes[k, 0])
        height = y + shelf
        if max(width, height) <= ATLAS_MAX:
            break
        factor *= 2
    atlas = np.zeros((height, width, 3), np.uint8)
    for (top, left), (rows, columns), image in zip(corners, sizes, scaled):
        atlas[top : top + rows, left : left + columns] = np.pad(
            image, ((pad, pad), (pad, pad), (0, 0)), mode="edge"
        )
    boxes = np.column_stack(
        [corners[:, 1] + pad, corners[:, 0] + pad, sizes[:, 1] - 2 * pad, sizes[:, 0] - 2 * pad]
    )
    return atlas, boxes


def _atlas(parts: list[_Part]) -> tuple[np.ndarray, np.ndarray]:
    """One texture for every part and the UVs into it: each distinct image once (parts that share a
    texture share its place), each colour-only part a flat patch of its colour.

    UVs outside [0, 1] wrap into their image, so a triangle that spans a repeat of a tiling texture
    does not survive; head textures do not tile.
    """
    slots: list[np.ndarray] = []
    keys: dict[bytes, int] = {}
    slot_of = []
    for part in parts:
        image = part.image if part.image is not None and part.uv is not None else None
        if image is None:
            image = np.broadcast_to(part.flat_colour, (_PATCH, _PATCH, 3))
        image = np.ascontiguousarray(image)
        key = hashlib.blake2b(image.data, digest_size=16).digest() + struct.pack(">qq", *image.shape[:2])
        slot_of.append(keys.setdefault(key, len(slots)))
        if slot_of[-1] == len(slots):
            slots.append(image)
    if len(slots) == 1 and all(part.image is not None and part.uv is not None for part in parts):
        return slots[0].copy(), np.vstack([part.uv for part in parts])
    atlas, boxes = _pack(slots)
    height, width = atlas.shape[:2]
    uvs = []
    for part, slot in zip(parts, slot_of):
        x, y, w, h = boxes[slot]
        if part.image is not None and part.uv is not None:
            uv = np.where((part.uv < 0) | (part.uv > 1), part.uv % 1.0, part.uv)
        else:
            uv = np.full((len(part.vertices), 2), 0.5)
        uvs.append(np.column_stack([(x + uv[:, 0] * w) / width, 1.0 - (y + (1.0 - uv[:, 1]) * h) / height]))
    return atlas, np.vstack(uvs)


def _vertex_colours(parts: list[_Part]) -> np.ndarray | None:
    """Every part's colours as vertex colours, or None when the parts carry no more than one flat
    colour: that is what exporters write for a mesh nobody painted (Blender's Kd 0.8, glTF's white),
    and it must not enter the blend as the artist's skin."""
    flat = {tuple(part.flat_colour) for part in parts}
    if all(part.colours is None for part in parts) and len(flat) <= 1:
        return None
    return np.vstack(
        [
            part.colours
            if part.colours is not None
            else np.broadcast_to(part.flat_colour, (len(part.vertices), 3))
            for part in parts
        ]
    )


_FIRST_VERTEX = re.compile(rb"^v[ \t]+(.*)$", re.MULTILINE)
_CORNER_UV = re.compile(rb"(\d+)/\d+/(\d+)")


def _without_bake(data: bytes) -> bytes | None:
    """An OBJ this module wrote with vertex colours, without its baked texture, or None for any
    other file: the colours in its ``v`` lines are the face's, and the bake's UVs (a cell per
    triangle) would split every vertex."""
    if f"\nusemtl {BAKED_MATERIAL}\n".encode() not in data:
        return None
    first = _FIRST_VERTEX.search(data)
    if first is None or len(first.group(1).split()) < 6:
        return None
    return _CORNER_UV.sub(rb"\1//\2", re.sub(rb"^(mtllib|usemtl)[ \t].*$", b"", data, flags=re.MULTILINE))


def check_mesh_size(vertices: int, triangles: int, path=None) -> None:
    """Refuse a mesh bigger than ``MAX_VERTICES`` or ``MAX_TRIANGLES``, before any work on it.

    Raises
    ------
    MeshTooLargeError
    """
    for count, limit, kind in ((vertices, MAX_VERTICES, "vertices"), (triangles, MAX_TRIANGLES, "triangles")):
        if count > limit:
            raise MeshTooLargeError(
                f"has {count:,} {kind}, more than the {limit:,} embody handles; decimate it first "
                "(a face needs far fewer: the reference face has 9,409 vertices)",
                path,
            )


_PLY_ELEMENT = re.compile(rb"^element[ \t]+(vertex|face)[ \t]+(\d+)", re.MULTILINE)


def _obj_lines(data: bytes, kind: bytes) -> int:
    """How many lines of an OBJ start with ``kind`` and a space or a tab."""
    return sum(data.count(b"\n" + kind + gap) + data.startswith(kind + gap) for gap in (b" ", b"\t"))


def _check_declared_size(path: Path, data: bytes | None) -> None:
    """The size guard from what a file says before it is parsed: an OBJ's ``v`` and ``f`` lines
    (each ``f`` line at least one triangle), a PLY's element counts, a binary STL's triangle count.
    The parsed mesh is checked again; this only spares the parse of a huge file."""
    suffix = path.suffix.lower()
    if suffix == ".obj" and data is not None:
        check_mesh_size(_obj_lines(data, b"v"), _obj_lines(data, b"f"), path)
    elif suffix in (".ply", ".stl"):
        with path.open("rb") as stream:
            head = stream.read(65536)
        if suffix == ".ply":
            counts = {kind: int(count) for kind, count in _PLY_ELEMENT.findall(head.split(b"end_header")[0])}
            check_mesh_size(counts.get(b"vertex", 0), counts.get(b"face", 0), path)
        elif len(head) >= 84:
            triangles = struct.unpack("<I", head[80:84])[0]
            if path.stat().st_size == 84 + 50 * triangles:  # binary: 50 bytes a triangle after the header
                check_mesh_size(0, triangles, path)


_ZERO_INDEX = re.compile(rb"^[ \t]*f[ \t](?:[^\n]*?[ \t/])?-?0+(?=[ \t/\r]|$)", re.MULTILINE)


def _check_obj_indices(data: bytes, path: Path) -> None:
    """Refuse an OBJ face that names index 0: OBJ counts from 1 (negative indices count back from
    the last), and trimesh would read 0 as -1, the last vertex."""
    zero = _ZERO_INDEX.search(data)
    if zero is not None:
        line = data.count(b"\n", 0, zero.start()) + 1
        raise MeshFileError(f"line {line}: face index 0 (OBJ indices start at 1)", path)


def _check_readable(path: Path) -> os.stat_result:
    """The file's status, or an error saying why there is no file to read."""
    try:
        return path.stat()
    except FileNotFoundError:
        problem = (
            "file not found (a symbolic link to a missing file)" if path.is_symlink() else "file not found"
        )
        raise MeshFileError(problem, path) from None
    except OSError as error:
        if error.errno == errno.ELOOP:
            raise MeshFileError("is a symlink loop (too many levels of symbolic links)", path) from None
        raise MeshFileError(f"cannot be read ({error.strerror or error})", path) from None


def load_face(path: str | os.PathLike) -> Face:
    """Read and validate a face mesh.

    Parameters
    ----------
    path : str or path-like
        An OBJ, PLY, STL, OFF, GLB or glTF file. Its parts (materials, primitives, nodes) become
        one face in the frame of trimesh's concatenated scene; their textures become one atlas, or
        their colours (with no texture anywhere) vertex colours. A texture that cannot be found
        leaves the face uncoloured with its UVs.

    Returns
    -------
    Face

    Raises
    ------
    MeshFileError
        Missing (or a symlink loop), empty, unreadable, of an unknown format, not a triangle mesh,
        or an OBJ with a face index 0.
    MeshTooLargeError
        More than ``MAX_VERTICES`` vertices or ``MAX_TRIANGLES`` triangles (decimate it).
    NonFiniteError
        Coordinates or UVs with NaN or infinity.
    GeometryError
        In the reference topology, but collapsed or of no plausible size
        (:func:`reference.check_reference_geometry`).
    """
    import trimesh

    path = Path(path)
    info = _check_readable(path)
    if stat.S_ISDIR(info.st_mode):
        raise MeshFileError("is a folder, not a mesh file", path)
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise MeshFileError(f"unsupported file type {path.suffix!r} (use {', '.join(MESH_SUFFIXES)})", path)
    if info.st_size == 0:
        raise MeshFileError("file is empty", path)
    finder = _AssetFinder(path)
    data = None
    try:
        if path.suffix.lower() == ".obj":
            data = path.read_bytes()
        _check_declared_size(path, data)
    except OSError as error:
        raise MeshFileError(f"cannot be read ({error.strerror or error})", path) from None
    if data is not None:
        _check_obj_indices(data, path)
    try:
        source = io.BytesIO(_without_bake(data) or data) if data is not None else str(path)
        # Not maintain_order: for an OBJ whose v and vt indices differ (any seam) it keeps the v
        # order by giving each vertex the median of its UVs, and for a material after the first it
        # keeps every vertex of the file; without it a vertex is split where its UVs differ.
        loaded = trimesh.load_scene(source, file_type=path.suffix.lower()[1:], resolver=finder, process=False)
    except Exception as error:  # trimesh raises many unrelated types for a bad file
        raise MeshFileError(f"cannot be read as a mesh ({type(error).__name__}: {error})", path) from None
    parts = _parts(loaded, path)
    check_mesh_size(sum(len(p.vertices) for p in parts), sum(len(p.faces) for p in parts), path)
    for part in parts:
        triangles = part.faces
        if triangles.size and (
            triangles.ndim != 2
            or triangles.shape[1] != 3
            or triangles.min() < 0
            or triangles.max() >= len(part.vertices)
        ):
            raise MeshFileError("has faces that are not valid triangles of its vertices", path)
    offsets = np.cumsum([0] + [len(part.vertices) for part in parts])
    vertices = np.vstack([part.vertices for part in parts])
    faces = np.vstack([part.faces.reshape(-1, 3) + offset for part, offset in zip(parts, offsets)])
    if len(vertices) == 0 or len(faces) == 0:
        raise MeshFileError("is not a triangle mesh (no vertices or no faces)", path)
    if not np.isfinite(vertices).all():
        bad = int((~np.isfinite(vertices)).any(axis=1).sum())
        raise NonFiniteError(f"{bad} vertices have NaN or infinite coordinates", path)
    for part in parts:
        if part.uv is not None and not np.isfinite(part.uv).all():
            raise NonFiniteError("texture coordinates contain NaN or infinity", path)
    normals = (
        np.vstack([part.normals for part in parts]) if all(p.normals is not None for p in parts) else None
    )
    if any(part.image is not None and part.uv is not None for part in parts):
        texture, uv = _atlas(parts)
        colours = None
    else:
        texture = None
        uv = np.vstack([part.uv for part in parts]) if all(part.uv is not None for part in parts) else None
        colours = _vertex_colours(parts)
    if is_reference_topology(vertices, faces):
        check_reference_geometry(vertices, path)
    return Face(vertices, faces, uv, texture, colours, name=path.name, normals=normals)


def _umask() -> int:
    current = os.umask(0)
    os.umask(current)
    return current


TEMPORARY_PREFIX = ".embody-"
TEMPORARY_SUFFIX = ".part"
_TEMPORARY_NAME = re.compile(
    rf"^{re.escape(TEMPORARY_PREFIX)}(\d+)-.*{re.escape(TEMPORARY_SUFFIX)}$", re.DOTALL
)
STALE_SECONDS = 600
"""Age (since its last change) after which a temporary file or folder whose process is gone is
swept away by the next write into its folder."""
_SWEPT: set[Path] = set()


def _temporary_prefix() -> str:
    """How every temporary name of this process starts: short, so that a target name of any legal
    length (up to NAME_MAX) still has a temporary beside it, and with the pid, so that a later
    process can tell the parts a killed one left (``sweep_stale_parts``)."""
    return f"{TEMPORARY_PREFIX}{os.getpid()}-"


def temporary_file(folder: Path) -> tuple[int, Path]:
    """A new temporary file in ``folder``: its descriptor (open for writing) and its path."""
    handle, name = tempfile.mkstemp(prefix=_temporary_prefix(), suffix=TEMPORARY_SUFFIX, dir=folder)
    return handle, Path(name)


def temporary_folder(folder: Path) -> Path:
    """A new temporary folder in ``folder`` (a crowd stages its files in one)."""
    return Path(tempfile.mkdtemp(prefix=_temporary_prefix(), suffix=TEMPORARY_SUFFIX, dir=folder))


def _process_gone(pid: int) -> bool:
    if os.name != "posix" or pid <= 0 or pid == os.getpid():
        return False  # on Windows os.kill would end the process it asks about
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except OSError:  # it exists but is another user's
        return False
    return False


def sweep_stale_parts(folder: str | os.PathLike) -> None:
    """Remove the temporary files and folders a killed process of ours left in ``folder``.

    A part is stale when its name is ours (``temporary_file``, ``temporary_folder``), its process
    is gone and it has not changed for ``STALE_SECONDS``: the age spares a part of a live process
    that this one cannot see (another pid namespace sharing the folder). Each folder is swept once
    a process; a part that cannot be removed is left.
    """
    folder = Path(folder)
    if folder in _SWEPT:
        return
    _SWEPT.add(folder)
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return
    now = time.time()
    for entry in entries:
        match = _TEMPORARY_NAME.match(entry.name)
        if match is None or not _process_gone(int(match.group(1))):
            continue
        with contextlib.suppress(OSError):
            if now - entry.stat(follow_symlinks=False).st_mtime < STALE_SECONDS:
                continue
            if entry.is_dir(follow_symlinks=False):
                shutil.rmtree(entry.path)
            else:
                os.unlink(entry.path)


@contextlib.contextmanager
def atomic_file(path: str | os.PathLike):
    """Write a file under a temporary name beside it and rename it into place on success.

    Yields a binary stream. On any error the temporary file is removed and the error re-raised,
    so the target is either the old file or the complete new one, never half of one.
    """
    path = Path(path)
    sweep_stale_parts(path.parent)
    handle, temp = temporary_file(path.parent)
    try:
        with os.fdopen(handle, "wb") as stream:
            yield stream
        os.chmod(temp, 0o666 & ~_umask())
        os.replace(temp, path)
    except BaseException:
        temp.unlink(missing_ok=True)
        raise


def _backup(target: Path) -> Path | None:
    """Keep the file at ``target`` under a temporary name beside it (a hard link, or a copy where
    the file system has none); None when there is no file there."""
    if not os.path.lexists(target):
        return None
    backup = target.parent / f"{_temporary_prefix()}{secrets.token_hex(4)}{TEMPORARY_SUFFIX}"
    try:
        os.link(target, backup, follow_symlinks=False)
    except OSError:
        shutil.copy2(target, backup, follow_symlinks=False)
    return backup


def write_files(files: dict[Path, bytes], last: Path) -> None:
    """Write several files of one folder as one: all of them or, on any error, none.

    Each file is written under a temporary name, then all are renamed into place, ``last`` last.
    Until every rename is done the previous version of each target is kept under a temporary
    name; if a rename fails (or the process is interrupted), the targets already renamed get
    their previous versions back, or are removed when they had none. The folder then holds the
    whole previous export, never a mix of two nor neither.

    Raises
    ------
    OSError
        Whatever stopped the writing, after the folder was put back.
    """
    folder = last.parent
    sweep_stale_parts(folder)
    mode = 0o666 & ~_umask()
    temporaries: dict[Path, Path] = {}
    backups: dict[Path, Path | None] = {}
    placed: list[Path] = []
    try:
        for target, data in files.items():
            handle, temp = temporary_file(folder)
            temporaries[target] = temp
            with os.fdopen(handle, "wb") as stream:
                stream.write(data)
            os.chmod(temp, mode)
        for target in files:
            backups[target] = _backup(target)
        for target in sorted(files, key=lambda target: target == last):
            placed.append(target)  # first: an interrupt can come after the rename, before the next line
            os.replace(temporaries[target], target)
    except BaseException:
        for target in reversed(placed):
            with contextlib.suppress(OSError):  # the new version then stays: never neither
                if backups[target] is None:
                    target.unlink()
                else:
                    os.replace(backups[target], target)
        # Every backup goes, a restored one too: renaming a hard link onto the target it still
        # is (the rename that failed left it there) does nothing and leaves the link.
        for temp in [*temporaries.values(), *backups.values()]:
            if temp is not None:
                temp.unlink(missing_ok=True)
        raise
    for backup in backups.values():
        if backup is not None:
            backup.unlink(missing_ok=True)


def check_output_path(path: str | os.PathLike, suffix: str = ".obj") -> Path:
    """Validate an export path (an OBJ's, or one ending in ``suffix``) before any work is done for it.

    Raises
    ------
    OutputError
        Not ending in ``suffix``, a folder, in a folder that does not exist, or not writable.
    """
    path = Path(path)
    if path.suffix.lower() != suffix:
        raise OutputError(f"export path must end in {suffix}", path)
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
HARD_EDGE_DEGREES = 1.0
"""Coincident vertices whose file normals differ by more than this keep their own normals."""
BAKE_CELL = 4
"""Side in texels of each triangle's cell in a texture baked from vertex colours. The triangle's
corners sit on texel centres and every texel holds the corners' colours interpolated (beyond the
hypotenuse, extrapolated), so bilinear filtering shows exactly the interpolation of the colours;
4 keeps the reference topology's bake at 544²."""
_TOPOLOGY_CACHE: dict[bytes, _Topology] = {}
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
        [
            b"\x89PNG\r\n\x1a\n",
            _png_chunk(b"IHDR", header),
            _png_chunk(b"IDAT", _deflate(rows.data, level)),
            _png_chunk(b"IEND", b""),
        ]
    )


def _deflate(data, level: int) -> bytes:
    if _fast_zlib is not None and level in FAST_ZLIB_LEVELS:
        return _fast_zlib.compress(data, level)
    return zlib.compress(data, level)


def _rows(template: str, values: np.ndarray) -> str:
    """One line of ``template`` per row of ``values``, formatted in a single ``%`` operation."""
    return (template * len(values)) % tuple(values.ravel().tolist())


def first_occurrence_ids(labels: np.ndarray) -> np.ndarray:
    """``labels`` renumbered 0, 1, … in the order each value first occurs."""
    _, first, inverse = np.unique(labels, return_index=True, return_inverse=True)
    rank = np.empty(len(first), np.int64)
    rank[np.argsort(first)] = np.arange(len(first))
    return rank[inverse.ravel()]


def _weld(vertices: np.ndarray, normals: np.ndarray | None) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Which ``v`` line and which ``vn`` line each vertex is written on.

    Vertices at exactly the same position (a UV seam, a material split) share a ``v`` line and a
    normal; where ``normals`` (the file's) differ there by more than ``HARD_EDGE_DEGREES`` the
    vertices keep one normal per direction, a hard edge. Lines are numbered in the order of each
    one's first vertex.

    Returns
    -------
    position, group : (n,) int64 each, or both None when no two vertices coincide (each vertex its
        own line: the reference topology, written and read back in its own order).
    """
    order = np.lexsort(vertices.T[::-1])
    ordered = vertices[order]
    starts = np.r_[True, (ordered[1:] != ordered[:-1]).any(axis=1)]
    if starts.all():
        return None, None
    sorted_ids = np.empty(len(vertices), np.int64)
    sorted_ids[order] = np.cumsum(starts) - 1
    position = first_occurrence_ids(sorted_ids)
    if normals is None:
        return position, position
    unit = np.asarray(normals, np.float64)
    unit = unit / np.maximum(np.linalg.norm(unit, axis=1, keepdims=True), 1e-300)
    threshold = np.cos(np.radians(HARD_EDGE_DEGREES))
    leader = np.empty(len(vertices), np.int64)
    head = np.empty(position.max() + 1, np.int64)
    remaining = np.arange(len(vertices))
    # Each round the first vertex left at every position leads a group of the ones left there that
    # point its way; a round per distinct direction at the busiest position (a cube corner: three).
    while len(remaining):
        at = position[remaining]
        positions, first = np.unique(at, return_index=True)
        head[positions] = remaining[first]
        heads = head[at]
        same = (remaining == heads) | (np.einsum("ij,ij->i", unit[remaining], unit[heads]) > threshold)
        leader[remaining[same]] = heads[same]
        remaining = remaining[~same]
    return position, first_occurrence_ids(leader)


@dataclass(frozen=True, eq=False)
class _Topology:
    """What an export writes for every face of one topology: the ``vt``/``s``/``f`` lines, which
    vertex stands for each ``v`` and ``vn`` line, and the normals of the welded mesh.

    Attributes
    ----------
    lines : bytes
    written : (P,) int64 or None
        The vertex written on each ``v`` line; None for every vertex in order.
    grouped : (G,) int64 or None
        A vertex of each ``vn`` line's group; None for every vertex in order.
    normals : VertexNormals
        Over the ``vn`` groups: called with ``vertices[grouped]``.
    bake : (3m, 2) float64 or None
        UV of each triangle corner in the baked texture, when the export bakes one.
    bake_shape : tuple of int
        (rows, columns) of cells in that texture.
    """

    lines: bytes
    written: np.ndarray | None
    grouped: np.ndarray | None
    normals: VertexNormals
    bake: np.ndarray | None
    bake_shape: tuple[int, int]


def _bake_layout(count: int) -> tuple[np.ndarray, tuple[int, int]]:
    """Each of ``count`` triangles' corners in its own ``BAKE_CELL``² cell of a grid: (3·count, 2) UVs."""
    columns = int(np.ceil(np.sqrt(count)))
    rows = -(-count // columns)
    cell = np.arange(count)
    corner = np.array([[0.5, 0.5], [BAKE_CELL - 0.5, 0.5], [0.5, BAKE_CELL - 0.5]])  # texels, x right, y down
    x = (cell % columns)[:, None] * BAKE_CELL + corner[:, 0]
    y = (cell // columns)[:, None] * BAKE_CELL + corner[:, 1]
    uv = np.stack([x / (columns * BAKE_CELL), 1.0 - y / (rows * BAKE_CELL)], axis=2)
    return uv.reshape(-1, 2), (rows, columns)


def _bake(colours: np.ndarray, faces: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Per-corner colours as a texture in the cells of ``_bake_layout``: (H, W, 3) uint8."""
    rows, columns = shape
    step = np.arange(BAKE_CELL) / (BAKE_CELL - 1)  # texel centres from the first corner to the others
    s, t = np.meshgrid(step, step)  # s along x (to corner 1), t along y (to corner 2)
    weights = np.stack([1.0 - s - t, s, t], axis=2).astype(np.float32)
    corners = np.asarray(colours, np.float32)[faces]
    cells = np.zeros((rows * columns, BAKE_CELL, BAKE_CELL, 3), np.float32)
    for k in range(3):  # three broadcast products: einsum over (m, cell, cell, 3) takes ten times as long
        cells[: len(faces)] += weights[None, :, :, k, None] * corners[:, None, None, k, :]
    image = cells.reshape(rows, columns, BAKE_CELL, BAKE_CELL, 3).transpose(0, 2, 1, 3, 4)
    return np.clip(np.round(image.reshape(rows * BAKE_CELL, columns * BAKE_CELL, 3)), 0, 255).astype(np.uint8)


def _topology(
    faces: np.ndarray,
    uv: np.ndarray | None,
    baked: bool,
    position: np.ndarray | None,
    group: np.ndarray | None,
    count: int,
) -> _Topology:
    """The export's topology-only part, cached by content: it is the same for every face of a mesh."""
    faces = np.ascontiguousarray(faces, np.int64)
    digest = hashlib.blake2b(faces.data, digest_size=16)
    for array in (uv, position, group):
        digest.update(b"-" if array is None else np.ascontiguousarray(array).data)
    key = digest.digest() + struct.pack(">q?", count, baked)
    topology = _TOPOLOGY_CACHE.get(key)
    if topology is None:
        if position is None:
            written = grouped = None
            on_v = on_vn = faces
            groups = count
        else:
            written = np.unique(position, return_index=True)[1]
            grouped = np.unique(group, return_index=True)[1]
            on_v, on_vn = position[faces], group[faces]
            groups = len(grouped)
        bake, shape = _bake_layout(len(faces)) if baked else (None, (0, 0))
        if uv is not None:
            corners = np.stack([on_v, faces, on_vn], axis=2) + 1
            text = (
                _rows("vt %.10f %.10f\n", np.ascontiguousarray(uv, np.float64))
                + "s 1\n"
                + _rows("f %d/%d/%d %d/%d/%d %d/%d/%d\n", corners)
            )
        elif baked:
            corners = np.stack([on_v, np.arange(faces.size).reshape(-1, 3), on_vn], axis=2) + 1
            text = (
                _rows("vt %.10f %.10f\n", bake) + "s 1\n" + _rows("f %d/%d/%d %d/%d/%d %d/%d/%d\n", corners)
            )
        else:
            text = "s 1\n" + _rows("f %d//%d %d//%d %d//%d\n", np.stack([on_v, on_vn], axis=2) + 1)
        topology = _Topology(text.encode(), written, grouped, VertexNormals(on_vn, groups), bake, shape)
        if len(_TOPOLOGY_CACHE) >= _TOPOLOGY_CACHE_SIZE:
            _TOPOLOGY_CACHE.pop(next(iter(_TOPOLOGY_CACHE)))
        _TOPOLOGY_CACHE[key] = topology
    return topology


def _material_text(header: str, name: str, stem: str) -> bytes:
    return (
        f"{header}\nnewmtl {name}\nKa 0.40000000 0.40000000 0.40000000\nKd 0.40000000 0.40000000 0.40000000\n"
        f"Ks 0.40000000 0.40000000 0.40000000\nNs 1.00000000\nmap_Kd {stem}.png"
    ).encode()


def _obj_files(face: Face, path: Path, png_level: int, scale: float = 1.0) -> dict[Path, bytes]:
    """Every file of a face's export, by path: the OBJ first, then the MTL and PNG when coloured."""
    stem = path.stem
    header = f"# embody result: {face.name}\n" if face.name else "# embody result\n"
    vertices = np.asarray(face.vertices, np.float64)
    textured = face.uv is not None and face.texture is not None
    baked = not textured and face.vertex_colors is not None
    position, group = _weld(vertices, face.normals)
    topology = _topology(face.faces, face.uv if textured else None, baked, position, group, len(vertices))
    material = MATERIAL if textured else BAKED_MATERIAL if baked else None
    lines = [header.encode()]
    if material is not None:
        lines.append(f"mtllib {stem}.mtl\nusemtl {material}\n".encode())
    written = vertices if topology.written is None else vertices[topology.written]
    if baked:
        colours = np.asarray(face.vertex_colors, np.float64)[:, :3] / 255.0
        colours = colours if topology.written is None else colours[topology.written]
        lines.append(
            _rows("v %.10f %.10f %.10f %.10f %.10f %.10f\n", np.hstack([written * scale, colours])).encode()
        )
    else:
        lines.append(_rows("v %.10f %.10f %.10f\n", written * scale).encode())
    normals = topology.normals(vertices if topology.grouped is None else vertices[topology.grouped])
    lines.append(_rows("vn %.6f %.6f %.6f\n", normals).encode())
    lines.append(topology.lines)
    files = {path: b"".join(lines)}
    if material is not None:
        texture = (
            face.texture
            if textured
            else _bake(np.asarray(face.vertex_colors)[:, :3], face.faces, topology.bake_shape)
        )
        files[path.with_suffix(".mtl")] = _material_text(header, material, stem)
        files[path.with_suffix(".png")] = png_bytes(texture, png_level)
    return files


def save_obj(
    face: Face, path: str | os.PathLike, *, png_level: int = PNG_LEVEL, scale: float = 1.0
) -> list[Path]:
    """Write a face as OBJ, plus an MTL and a PNG beside it when it is coloured.

    The OBJ opens as one smooth mesh in Blender and game engines: each distinct position is one
    ``v`` line (a UV seam does not split the mesh), with area-weighted ``vn`` normals and ``s 1``;
    the hard edges ``face.normals`` had stay hard. A face with no two vertices at one position (the
    reference topology) is written vertex by vertex, and reads back in its own order. The files
    are written as one (:func:`write_files`, the OBJ renamed into place last): a failed export
    leaves the previous export's files as they were and no partial file behind.

    Parameters
    ----------
    face : Face
        Written with its UVs, material and texture when it has a texture, else with its vertex
        colours (in the ``v`` lines, and baked into a texture with a cell per triangle for the
        material) when it has them.
    path : str or path-like
        The ``.obj`` file to write; the MTL and PNG take its stem.
    png_level : int
        zlib level (0–9) of the PNG: 1 takes a fifth of 6's time for a quarter more bytes.
    scale : float
        Factor on every coordinate written: 0.01 writes a face modelled in centimetres in metres.

    Returns
    -------
    written : list of Path
        Every file written, the OBJ first.

    Raises
    ------
    OutputError
        The folder does not exist or is not writable, or the path is not an ``.obj``.
    ParameterError
        ``scale`` is not a positive finite number.
    """
    path = check_output_path(path)
    if not (np.isfinite(scale) and scale > 0):
        raise ParameterError(f"scale must be a positive finite number, not {scale!r}")
    files = _obj_files(face, path, png_level, float(scale))
    try:
        write_files(files, last=path)
    except OSError as error:
        raise OutputError(f"cannot write ({error.strerror or error})", path) from None
    return list(files)
