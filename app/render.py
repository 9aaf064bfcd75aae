"""Off-screen rendering of faces to images: contact sheets for people to judge results by."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyvista as pv
from PIL import Image, ImageDraw

import facecore

TILE = (360, 420)
BACKGROUND = "#2b2d31"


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
        return plotter.add_mesh(mesh, texture=pv.Texture(face.texture), smooth_shading=True, specular=0.1, name=name)
    if face.vertex_colors is not None:
        return plotter.add_mesh(mesh, scalars="colors", rgb=True, smooth_shading=True, specular=0.1, name=name)
    color = tuple(int(c) for c in facecore.texture.FLAT_SKIN)
    return plotter.add_mesh(mesh, color=color, smooth_shading=True, specular=0.1, name=name)


def render_sheet(faces: list[facecore.Face], titles: list[str], columns: int = 4, tile=TILE) -> np.ndarray:
    """Render faces front-on, one per tile, into an (H, W, 3) uint8 contact sheet."""
    rows = -(-len(faces) // columns)
    plotter = pv.Plotter(off_screen=True, shape=(rows, columns), window_size=(tile[0] * columns, tile[1] * rows),
                         border=False)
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
    sheet = Image.fromarray(image[..., :3])
    draw = ImageDraw.Draw(sheet)
    for index, title in enumerate(titles):
        draw.text(((index % columns) * tile[0] + 8, (index // columns) * tile[1] + 6), title, fill=(235, 235, 235))
    return np.asarray(sheet)


def save_png(image: np.ndarray, path: str | Path) -> Path:
    """Write an image as PNG atomically."""
    path = Path(path)
    facecore.meshio.check_output_path(path.with_suffix(".obj"))
    with facecore.meshio.atomic_file(path) as stream:
        Image.fromarray(image).save(stream, format="PNG", optimize=True)
    return path
