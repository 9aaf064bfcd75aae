"""GLB export (glTF 2.0 binary): one textured mesh with its morph targets, through pygltflib.

The file holds one node, one mesh and one primitive: POSITION in metres (glTF's unit; ``scale``
turns the face's centimetres into them), area-weighted NORMAL computed with the same welding as
the OBJ writer (vertices at one position share a normal, so a UV seam does not show; the file's
hard edges stay hard), TEXCOORD_0 with v flipped (glTF's v runs down the image, OBJ's up), and the
texture as an embedded PNG in a metallic-roughness material; a face with vertex colours and no
texture carries them as COLOR_0. Vertices are written one for one: glTF has a single index per
vertex, so a vertex with two UVs is two vertices anyway, and the file reads back in the face's order.

Morph targets (expressions) carry POSITION deltas and NORMAL deltas (the normals of the moved face
minus the rest normals), named in ``mesh.extras.targetNames``, the convention three.js, Blender's
importer and game engines read, with every default weight 0. A target's delta is written as a
sparse accessor (the indices of the vertices it moves and their deltas, zero elsewhere) when that
is smaller than the dense array, and deltas too small to see are left out: ICT-FaceKit's 53
expressions on the reference face make a file of 8.6 MB instead of 13.1 MB dense (the 1024² PNG
included).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from . import __version__
from .errors import OutputError, ParameterError
from .gradients import VertexNormals
from .meshio import (
    _SRGB_TO_LINEAR,
    MATERIAL,
    PNG_LEVEL,
    Face,
    _weld,
    check_output_path,
    png_bytes,
    write_files,
)

GLB_SUFFIX = ".glb"
ROUGHNESS = 0.8
"""Roughness of the exported material (skin-like: a broad, weak highlight); metallic is 0."""
ZERO_POSITION = 1e-6
"""Longest position delta, as a fraction of the face's bounding-box diagonal, that a sparse accessor
leaves out as zero: 0.4 µm on the reference face in metres, where a pixel of that face filling a 4K
screen is 100 µm. Dense accessors keep every value."""
ZERO_NORMAL = 1e-4
"""Longest normal delta (of unit normals) a sparse accessor leaves out as zero: the normal turns by
under 0.006°, which changes its shading by under a fortieth of an 8-bit level."""

_FLOAT = 5126  # glTF component types
_UNSIGNED_SHORT = 5123
_UNSIGNED_INT = 5125
_ARRAY_BUFFER = 34962  # bufferView targets
_ELEMENT_ARRAY_BUFFER = 34963
_LINEAR = 9729  # sampler filters
_LINEAR_MIPMAP_LINEAR = 9987
# The normal of a vertex whose every triangle collapsed (or that no triangle uses): glTF wants unit normals.
_FALLBACK_NORMAL = np.array([0.0, 0.0, 1.0])


def check_glb_path(path: str | os.PathLike) -> Path:
    """Validate a GLB export path before any work is done for it.

    Raises
    ------
    OutputError
        Not a ``.glb``, a folder, in a folder that does not exist, or not writable.
    """
    return check_output_path(path, GLB_SUFFIX)


def _checked_targets(targets: Mapping[str, np.ndarray] | None, count: int) -> dict[str, np.ndarray]:
    """The targets as (count, 3) float64 arrays in their order, or the first problem, naming the target."""
    checked: dict[str, np.ndarray] = {}
    for name, delta in (targets or {}).items():
        if not isinstance(name, str) or not name:
            raise ParameterError(f"morph target names must be non-empty strings, not {name!r}")
        try:
            delta = np.asarray(delta, np.float64)
        except (TypeError, ValueError):
            raise ParameterError(f"morph target {name!r} is not an array of numbers") from None
        if delta.shape != (count, 3):
            raise ParameterError(
                f"morph target {name!r} has shape {delta.shape}, not ({count}, 3) like the face's vertices"
            )
        if not np.isfinite(delta).all():
            bad = int((~np.isfinite(delta)).any(axis=1).sum())
            raise ParameterError(f"morph target {name!r} has NaN or infinite deltas at {bad} vertices")
        checked[name] = delta
    return checked


class _Normals:
    """Area-weighted unit normals of one face's topology, welded by position as ``save_obj`` welds
    them: coincident vertices (a UV seam) share a normal unless the file's normals made a hard edge
    there. Made once, applied to the rest face and to every target."""

    def __init__(self, face: Face):
        vertices = np.asarray(face.vertices, np.float64)
        _, group = _weld(vertices, face.normals)
        self.group = group
        if group is None:
            self.grouped = None
            self.normals = VertexNormals(face.faces, len(vertices))
        else:
            self.grouped = np.unique(group, return_index=True)[1]
            self.normals = VertexNormals(group[np.asarray(face.faces)], len(self.grouped))

    def __call__(self, vertices: np.ndarray) -> np.ndarray:
        """(n, 3) float64 unit normals at ``vertices`` (n, 3), one per vertex."""
        normals = self.normals(vertices if self.grouped is None else vertices[self.grouped])
        if self.group is not None:
            normals = normals[self.group]
        collapsed = ~normals.any(axis=1)
        normals[collapsed] = _FALLBACK_NORMAL
        return normals


class _Buffer:
    """The binary chunk being built, with its bufferViews and accessors."""

    def __init__(self):
        from pygltflib import Accessor, BufferView

        self._accessor, self._view = Accessor, BufferView
        self.chunks: list[bytes] = []
        self.length = 0
        self.views: list = []
        self.accessors: list = []

    def view(self, data: bytes, target: int | None = None) -> int:
        """Append ``data`` as a bufferView starting on a 4-byte boundary (every accessor's
        alignment); its index."""
        self.chunks.append(b"\0" * (-self.length % 4))
        self.length += len(self.chunks[-1])
        self.views.append(self._view(buffer=0, byteOffset=self.length, byteLength=len(data), target=target))
        self.chunks.append(data)
        self.length += len(data)
        return len(self.views) - 1

    def accessor(
        self, values: np.ndarray, kind: str, *, bounds: bool = False, target: int = _ARRAY_BUFFER
    ) -> int:
        """A dense accessor of float32 ``values`` (count, k) or of indices (count,); its index."""
        values = np.ascontiguousarray(values)
        component = {np.float32: _FLOAT, np.uint16: _UNSIGNED_SHORT, np.uint32: _UNSIGNED_INT}[
            values.dtype.type
        ]
        accessor = self._accessor(
            bufferView=self.view(values.tobytes(), target),
            componentType=component,
            count=len(values),
            type=kind,
        )
        if bounds:
            accessor.min, accessor.max = values.min(axis=0).tolist(), values.max(axis=0).tolist()
        self.accessors.append(accessor)
        return len(self.accessors) - 1

    def delta(self, values: np.ndarray, zero: float, bounds: bool) -> int:
        """A morph target's (n, 3) float32 deltas as the smaller of a dense and a sparse accessor
        (the vertices whose delta is longer than ``zero``, the rest zero); its index."""
        from pygltflib import AccessorSparseIndices, AccessorSparseValues, Sparse

        count = len(values)
        moved = np.flatnonzero(np.linalg.norm(values, axis=1) > zero)
        index_type = np.uint16 if count <= 65536 else np.uint32  # sparse indices may use 65535
        index_bytes = np.dtype(index_type).itemsize * len(moved)
        if index_bytes + -index_bytes % 4 + 12 * len(moved) >= 12 * count:
            return self.accessor(values, "VEC3", bounds=bounds)
        if len(moved) == 0:
            moved = np.zeros(1, np.int64)  # a sparse accessor lists at least one value: a zero
        written = np.ascontiguousarray(values[moved])
        if len(moved) == 1 and np.linalg.norm(written) <= zero:
            written[:] = 0.0
        accessor = self._accessor(
            byteOffset=None,  # pygltflib's default 0 would need a bufferView
            componentType=_FLOAT,
            count=count,
            type="VEC3",
            sparse=Sparse(
                count=len(moved),
                # No bufferView target: the validator refuses one on sparse data.
                indices=AccessorSparseIndices(
                    bufferView=self.view(moved.astype(index_type).tobytes()),
                    componentType=_UNSIGNED_SHORT if index_type is np.uint16 else _UNSIGNED_INT,
                ),
                values=AccessorSparseValues(bufferView=self.view(written.tobytes())),
            ),
        )
        if bounds:
            # The bounds are the whole array's: the vertices left out are zero.
            everything = np.vstack([written, np.zeros((1, 3), np.float32)]) if len(moved) < count else written
            accessor.min, accessor.max = everything.min(axis=0).tolist(), everything.max(axis=0).tolist()
        self.accessors.append(accessor)
        return len(self.accessors) - 1

    def blob(self) -> bytes:
        """The binary chunk, padded to a multiple of 4 bytes as GLB requires."""
        return b"".join(self.chunks) + b"\0" * (-self.length % 4)


def _unit32(normals: np.ndarray) -> np.ndarray:
    """float32 normals renormalised after rounding, so the validator's unit-length check holds."""
    normals = normals.astype(np.float32)
    return normals / np.linalg.norm(normals, axis=1, keepdims=True)


def glb_bytes(
    face: Face,
    targets: Mapping[str, np.ndarray] | None = None,
    scale: float = 0.01,
    png_level: int = PNG_LEVEL,
) -> bytes:
    """The GLB file of a face and its morph targets (see :func:`save_glb`), in memory.

    Raises
    ------
    ParameterError
        A target that is not (n, 3), has NaN or infinity, or has no name; ``scale`` not positive and finite.
    """
    from pygltflib import (
        GLTF2,
        Asset,
        Attributes,
        Buffer,
        Image,
        Material,
        Mesh,
        Node,
        PbrMetallicRoughness,
        Primitive,
        Sampler,
        Scene,
        Texture,
        TextureInfo,
    )

    if not (np.isfinite(scale) and scale > 0):
        raise ParameterError(f"scale must be a positive finite number, not {scale!r}")
    vertices = np.asarray(face.vertices, np.float64)
    count = len(vertices)
    checked = _checked_targets(targets, count)
    normals_of = _Normals(face)
    normals = normals_of(vertices)
    buffer = _Buffer()
    # The deltas are differences of the float32 values written, so rest + delta is the moved
    # face as float32 holds it, and a vertex a target does not move has a delta of exactly 0.
    positions, unit = (vertices * scale).astype(np.float32), _unit32(normals)
    attributes = Attributes(
        POSITION=buffer.accessor(positions, "VEC3", bounds=True),
        NORMAL=buffer.accessor(unit, "VEC3"),
    )
    textured = face.uv is not None and face.texture is not None
    if face.uv is not None:
        uv = np.asarray(face.uv, np.float64)
        attributes.TEXCOORD_0 = buffer.accessor(
            np.column_stack([uv[:, 0], 1.0 - uv[:, 1]]).astype(np.float32), "VEC2"
        )
    if not textured and face.vertex_colors is not None:
        # COLOR_0 is linear; the face's colours are sRGB.
        linear = _SRGB_TO_LINEAR[np.asarray(face.vertex_colors, np.uint8)[:, :3]]
        attributes.COLOR_0 = buffer.accessor(linear.astype(np.float32), "VEC3")
    index_type = np.uint16 if count < 65535 else np.uint32  # 65535 is the primitive restart index
    indices = buffer.accessor(
        np.asarray(face.faces).reshape(-1).astype(index_type), "SCALAR", target=_ELEMENT_ARRAY_BUFFER
    )
    morphs = []
    zero_position = ZERO_POSITION * face.diagonal * scale
    for delta in checked.values():
        moved = vertices + delta
        morphs.append(
            Attributes(
                POSITION=buffer.delta(
                    (moved * scale).astype(np.float32) - positions, zero_position, bounds=True
                ),
                NORMAL=buffer.delta(_unit32(normals_of(moved)) - unit, ZERO_NORMAL, bounds=False),
            )
        )
    material = Material(
        name=MATERIAL,
        pbrMetallicRoughness=PbrMetallicRoughness(metallicFactor=0.0, roughnessFactor=ROUGHNESS),
        doubleSided=False,
    )
    gltf = GLTF2(
        asset=Asset(version="2.0", generator=f"embody {__version__}"),
        scene=0,
        scenes=[Scene(nodes=[0])],
        nodes=[Node(mesh=0, name=face.name or "face")],
        materials=[material],
    )
    if textured:
        image = buffer.view(png_bytes(face.texture, png_level))
        gltf.images = [Image(bufferView=image, mimeType="image/png")]
        gltf.samplers = [Sampler(magFilter=_LINEAR, minFilter=_LINEAR_MIPMAP_LINEAR)]
        gltf.textures = [Texture(source=0, sampler=0)]
        material.pbrMetallicRoughness.baseColorTexture = TextureInfo(index=0)
    primitive = Primitive(attributes=attributes, indices=indices, material=0, targets=morphs or None)
    mesh = Mesh(name=face.name or "face", primitives=[primitive])
    if morphs:
        mesh.weights = [0.0] * len(morphs)
        mesh.extras = {"targetNames": list(checked)}
    gltf.meshes = [mesh]
    gltf.accessors, gltf.bufferViews = buffer.accessors, buffer.views
    blob = buffer.blob()
    gltf.buffers = [Buffer(byteLength=len(blob))]
    gltf.set_binary_blob(blob)
    return b"".join(gltf.save_to_bytes())


def save_glb(
    face: Face,
    path: str | os.PathLike,
    *,
    targets: Mapping[str, np.ndarray] | None = None,
    scale: float = 0.01,
    png_level: int = PNG_LEVEL,
) -> Path:
    """Write a face, with its morph targets, as one GLB file (glTF 2.0 binary).

    Parameters
    ----------
    face : Face
        Written with its UVs and its texture (an embedded PNG) when it has both, else with its
        vertex colours (COLOR_0) when it has them. Normals are computed, area-weighted and welded
        by position; ``face.normals`` only says where hard edges stay hard.
    path : str or path-like
        The ``.glb`` file to write.
    targets : mapping of str to (n, 3) float64, optional
        Morph targets in order: each name's position deltas, in the face's units. Written with
        their normal deltas, their names in ``mesh.extras.targetNames``, default weights 0.
    scale : float
        Factor on every coordinate and delta: the default 0.01 writes a face modelled in
        centimetres (the reference topology) in metres, as glTF requires.
    png_level : int
        zlib level (0–9) of the embedded texture, as for ``save_obj``.

    Returns
    -------
    path : Path
        The file written.

    Raises
    ------
    OutputError
        The path is not a ``.glb``, its folder does not exist or is not writable, or the write
        failed (the previous file is then kept as it was, with no partial file beside it).
    ParameterError
        A target is not (n, 3), has NaN or infinity, or has no name (the message names it); or
        ``scale`` is not a positive finite number.
    """
    path = check_glb_path(path)
    data = glb_bytes(face, targets, float(scale), png_level)
    try:
        write_files({path: data}, last=path)
    except OSError as error:
        raise OutputError(f"cannot write ({error.strerror or error})", path) from None
    return path
