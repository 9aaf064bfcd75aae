"""Off-screen rendering of faces to images: contact sheets for people to judge results by.

Without an X display VTK renders through EGL (Mesa's llvmpipe on a machine without a GPU:
libEGL with Mesa's EGL driver and DRI, Debian's libegl1, libegl-mesa0 and libgl1-mesa-dri);
asking for its EGL window up front spares the warning it prints when it finds no X server.
"""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path

import numpy as np

if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

import pyvista as pv
from PIL import Image, ImageDraw

import facecore

TILE = (360, 420)
CROWD_SHEET_WIDTH = 1600
CROWD_TILE_WIDTHS = (120, 200)
BACKGROUND = "#2b2d31"
TITLE_COLOUR = (235, 235, 235)


def face_polydata(face: facecore.Face) -> pv.PolyData:
    """A pyvista mesh of a face, with its UVs when it has them."""
    cells = np.hstack([np.full((len(face.faces), 1), 3, np.int64), face.faces]).ravel()
    mesh = pv.PolyData(np.array(face.vertices, np.float64), cells)
    if face.uv is not None:
        mesh.active_texture_coordinates = np.asarray(face.uv, np.float64)
    if face.vertex_colors is not None and face.texture is None:
        mesh.point_data["colors"] = np.asarray(face.vertex_colors, np.uint8)[:, :3]
    return mesh


def add_face(plotter: pv.Plotter, face: facecore.Face, name: str = "face"):
    """Add a face with its texture, vertex colours or the flat default skin; returns the actor."""
    mesh = face_polydata(face)
    if face.texture is not None and face.uv is not None:
        return plotter.add_mesh(
            mesh, texture=pv.Texture(face.texture), smooth_shading=True, specular=0.1, name=name
        )
    if face.vertex_colors is not None:
        return plotter.add_mesh(
            mesh, scalars="colors", rgb=True, smooth_shading=True, specular=0.1, name=name
        )
    color = tuple(int(c) for c in facecore.texture.FLAT_SKIN)
    return plotter.add_mesh(mesh, color=color, smooth_shading=True, specular=0.1, name=name)


def render_sheet(faces: list[facecore.Face], titles: list[str], columns: int = 4, tile=TILE) -> np.ndarray:
    """Render faces front-on, one per tile, into an (H, W, 3) uint8 contact sheet."""
    rows = -(-len(faces) // columns)
    plotter = pv.Plotter(
        off_screen=True, shape=(rows, columns), window_size=(tile[0] * columns, tile[1] * rows), border=False
    )
    try:
        for index, face in enumerate(faces):
            plotter.subplot(index // columns, index % columns)
            plotter.set_background(BACKGROUND)
            add_face(plotter, face)
            plotter.view_xy()
            plotter.camera.Zoom(1.35)
        image = plotter.screenshot(return_img=True)
    finally:
        plotter.close()
    return _draw_titles(np.ascontiguousarray(image[..., :3]), titles, columns, tile)


def _draw_titles(image: np.ndarray, titles: list[str], columns: int, tile) -> np.ndarray:
    sheet = Image.fromarray(image)
    draw = ImageDraw.Draw(sheet)
    for index, title in enumerate(titles):
        draw.text(
            ((index % columns) * tile[0] + 8, (index // columns) * tile[1] + 6), title, fill=TITLE_COLOUR
        )
    return np.asarray(sheet)


def render_crowd(faces: list[facecore.Face], titles: list[str], tile=None) -> np.ndarray:
    """Render many faces front-on in a near-square grid, into an (H, W, 3) uint8 contact sheet.

    Tiles are 200 × 240 pixels, narrower (down to 120) when that keeps the sheet within
    1,600 pixels across.

    One scene with every face in its cell and one orthographic camera, drawn in a single pass
    without multisampling: on Mesa's software renderer that measured 2–5 times faster than a
    viewport per face with pyvista's default 8× MSAA (docs/crowd.md).
    """
    columns = max(1, math.ceil(math.sqrt(len(faces))))
    rows = -(-len(faces) // columns)
    if tile is None:
        width = int(np.clip(CROWD_SHEET_WIDTH // columns, *CROWD_TILE_WIDTHS))
        tile = (width, width * 6 // 5)
    lows = np.array([face.vertices.min(axis=0) for face in faces])
    highs = np.array([face.vertices.max(axis=0) for face in faces])
    extent = (highs - lows).max(axis=0)
    cell_w = 1.15 * max(extent[0], extent[1] * tile[0] / tile[1])
    cell_h = cell_w * tile[1] / tile[0]
    below_title = np.array([0.0, -0.03 * cell_h, 0.0])
    plotter = pv.Plotter(off_screen=True, window_size=(tile[0] * columns, tile[1] * rows), border=False)
    try:
        plotter.disable_anti_aliasing()
        plotter.set_background(BACKGROUND)
        for index, face in enumerate(faces):
            row, column = divmod(index, columns)
            cell = np.array([column * cell_w, -row * cell_h, 0.0]) + below_title
            centre = (lows[index] + highs[index]) / 2 * np.array([1.0, 1.0, 0.0])
            actor = add_face(plotter, face.with_vertices(face.vertices - centre + cell), name=f"face {index}")
            if actor.texture is not None:
                # A tile shows a texture at a fraction of its size: unfiltered, it sparkles.
                actor.texture.interpolate = True
                actor.texture.mipmap = True
        middle = np.array([(columns - 1) * cell_w / 2, -(rows - 1) * cell_h / 2, 0.0])
        plotter.enable_parallel_projection()
        plotter.camera.focal_point = middle
        plotter.camera.position = middle + np.array([0.0, 0.0, 10.0 * (extent.max() + 1.0)])
        plotter.camera.up = (0.0, 1.0, 0.0)
        plotter.camera.parallel_scale = rows * cell_h / 2
        plotter.reset_camera_clipping_range()
        image = plotter.screenshot(return_img=True)
    finally:
        plotter.close()
    return _draw_titles(np.ascontiguousarray(image[..., :3]), titles, columns, tile)


def save_png(image: np.ndarray, path: str | Path) -> Path:
    """Write an (H, W, 3) uint8 image as PNG atomically (the old file or the whole new one).

    Raises
    ------
    OutputError
        The folder is missing or not writable, the path is a folder, or the write fails.
    """
    path = Path(path)
    facecore.meshio.check_output_path(path.with_suffix(".obj"))
    try:
        with facecore.meshio.atomic_file(path) as stream:
            Image.fromarray(image).save(stream, format="PNG", optimize=True)
    except OSError as error:
        raise facecore.OutputError(f"cannot write ({error.strerror or error})", path) from None
    return path
