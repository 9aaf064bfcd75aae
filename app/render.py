"""Off-screen rendering of faces to images: contact sheets for people to judge results by.

Without an X display VTK renders through EGL (Mesa's llvmpipe on a machine without a GPU:
libEGL with Mesa's EGL driver and DRI, Debian's libegl1, libegl-mesa0 and libgl1-mesa-dri);
asking for its EGL window up front spares the warning it prints when it finds no X server.

pyvista is imported by what draws with it, not at the top: ``pyvista.plotting`` (with the
matplotlib it pulls in) takes 0.9–1.3 s to import, and ``embody crowd`` imports this module at
its start. The crowd's sheet is drawn with VTK's own classes, set up as pyvista sets them up.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing
import os
import signal
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

import facecore
from facecore.errors import WorkerError

if TYPE_CHECKING:
    import pyvista as pv

TILE = (360, 420)
CROWD_SHEET_WIDTH = 1600
CROWD_TILE_WIDTHS = (120, 200)
BACKGROUND = "#2b2d31"
TITLE_COLOUR = (235, 235, 235)
PYVISTA_DEFAULT_COLOUR = (173, 216, 230)
"""pyvista's theme colour ("lightblue"), which its meshes coloured per vertex keep as specular colour."""


def face_polydata(face: facecore.Face) -> pv.PolyData:
    """A pyvista mesh of a face, with its UVs when it has them."""
    import pyvista as pv

    cells = np.hstack([np.full((len(face.faces), 1), 3, np.int64), face.faces]).ravel()
    mesh = pv.PolyData(np.array(face.vertices, np.float64), cells)
    if face.uv is not None:
        mesh.active_texture_coordinates = np.asarray(face.uv, np.float64)
    if face.vertex_colors is not None and face.texture is None:
        mesh.point_data["colors"] = np.asarray(face.vertex_colors, np.uint8)[:, :3]
    return mesh


def add_face(plotter: pv.Plotter, face: facecore.Face, name: str = "face"):
    """Add a face with its texture, vertex colours or the flat default skin; returns the actor."""
    import pyvista as pv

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
    import pyvista as pv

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
    from PIL import Image, ImageDraw

    sheet = Image.fromarray(image)
    draw = ImageDraw.Draw(sheet)
    for index, title in enumerate(titles):
        draw.text(
            ((index % columns) * tile[0] + 8, (index // columns) * tile[1] + 6), title, fill=TITLE_COLOUR
        )
    return np.asarray(sheet)


def render_crowd(faces: Sequence[facecore.Face], titles: list[str], tile=None) -> np.ndarray:
    """Render many faces front-on in a near-square grid, into an (H, W, 3) uint8 contact sheet.

    Tiles are 200 × 240 pixels, narrower (down to 120) when that keeps the sheet within
    1,600 pixels across.

    One scene with every face in its cell and one orthographic camera, drawn in a single pass
    without multisampling: on Mesa's software renderer that measured 2–5 times faster than a
    viewport per face with pyvista's default 8× MSAA (docs/crowd.md).

    On Linux the drawing is done by a process forked at the start, which imports VTK, makes its
    window and compiles its shaders while ``faces`` is read here, and makes each face a mesh
    and a texture as it is sent: :func:`facecore.crowd.make_crowd` hands this a sequence that
    fills as its characters are made, so all of that is done while they are made (the set-up
    while the first is made here, on the core its workers have not started on yet). Only the
    cells, which depend on every face's extent, and the drawing itself wait for the last.
    """
    count = len(faces)
    if not sys.platform.startswith("linux"):  # forking a process that then draws is Linux's
        return _draw_crowd(faces, count, titles, tile)
    context = multiprocessing.get_context("fork")
    ours, theirs = context.Pipe()
    drawer = context.Process(target=_drawer, args=(theirs, count, titles, tile), daemon=True)
    drawer.start()
    theirs.close()  # the drawer holds the only other end: its death closes the pipe
    replied = False
    try:
        try:
            for face in faces:
                ours.send(face)
            image, error = ours.recv()
            replied = True
        except (EOFError, OSError):  # it died: its end of the pipe closed
            drawer.join(5)
            code = drawer.exitcode
            how = f"was killed by {signal.Signals(-code).name}" if code and code < 0 else f"exited ({code})"
            raise WorkerError(f"the contact sheet's drawing process {how}") from None
        if error is not None:
            raise error
        return image
    finally:
        if not replied:  # ended early (the faces stopped coming): stop it
            drawer.terminate()
        drawer.join()
        ours.close()


def _drawer(connection, count: int, titles: list[str], tile) -> None:
    """The drawing process: the contact sheet of the ``count`` faces it is sent, sent back as
    (image, None), or (None, error)."""
    # Ctrl-C reaches the whole process group; the parent alone handles it (and ends this one),
    # with SIGTERM, which ends it at once rather than through a handler inherited from it.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        reply = (_draw_crowd((connection.recv() for _ in range(count)), count, titles, tile), None)
    except Exception as error:
        reply = (None, error)
    with contextlib.suppress(BrokenPipeError, EOFError):  # the parent is gone
        connection.send(reply)


def _draw_crowd(faces: Iterable[facecore.Face], count: int, titles: list[str], tile) -> np.ndarray:
    """``render_crowd`` here: the window and its shaders first, then each face as it comes."""
    columns = max(1, math.ceil(math.sqrt(count)))
    rows = -(-count // columns)
    if tile is None:
        width = int(np.clip(CROWD_SHEET_WIDTH // columns, *CROWD_TILE_WIDTHS))
        tile = (width, width * 6 // 5)
    scene = _CrowdScene((tile[0] * columns, tile[1] * rows))
    try:
        lows, highs = [], []
        for face in faces:
            scene.add(face)
            lows.append(face.vertices.min(axis=0))
            highs.append(face.vertices.max(axis=0))
        lows, highs = np.array(lows), np.array(highs)
        extent = (highs - lows).max(axis=0)
        cell_w = 1.15 * max(extent[0], extent[1] * tile[0] / tile[1])
        cell_h = cell_w * tile[1] / tile[0]
        below_title = np.array([0.0, -0.03 * cell_h, 0.0])
        for index, actor in enumerate(scene.actors):
            row, column = divmod(index, columns)
            cell = np.array([column * cell_w, -row * cell_h, 0.0]) + below_title
            centre = (lows[index] + highs[index]) / 2 * np.array([1.0, 1.0, 0.0])
            actor.SetPosition(*(cell - centre))
        middle = np.array([(columns - 1) * cell_w / 2, -(rows - 1) * cell_h / 2, 0.0])
        scene.look_at(middle, 10.0 * (extent.max() + 1.0), rows * cell_h / 2)
        image = scene.image()
    finally:
        scene.close()
    return _draw_titles(image, titles, columns, tile)


class _CrowdScene:
    """An off-screen VTK window of faces lit and shaded as pyvista's ``add_mesh(...,
    smooth_shading=True, specular=0.1)`` under its light kit, without anti-aliasing.

    The same pixels as pyvista's plotter (checked in tests/test_crowd.py), without importing
    pyvista: its light kit's colours rounded to 8 bits as pyvista's lights hold them, point
    normals from ``vtkPolyDataNormals`` as ``compute_normals`` makes them, Phong shading with a
    white diffuse colour under the texture, and faces placed by their actors' positions.
    """

    def __init__(self, size: tuple[int, int]):
        from vtkmodules import vtkRenderingOpenGL2  # noqa: F401  (the OpenGL window and mappers)
        from vtkmodules.vtkRenderingCore import vtkLightKit, vtkRenderer, vtkRenderWindow

        self.actors = []
        self._oriented = None  # the last triangles that came out of the orientation pass unchanged
        self.renderer = vtkRenderer()
        self.renderer.SetBackground(*(int(BACKGROUND[i : i + 2], 16) / 255 for i in (1, 3, 5)))
        vtkLightKit().AddLightsToRenderer(self.renderer)
        for light in self.renderer.GetLights():
            for colour in ("Ambient", "Diffuse", "Specular"):
                rgb = getattr(light, f"Get{colour}Color")()
                getattr(light, f"Set{colour}Color")(*(round(255 * c) / 255 for c in rgb))
        self.renderer.LightFollowCameraOn()
        self.window = vtkRenderWindow()
        self.window.SetOffScreenRendering(True)
        self.window.SetMultiSamples(0)
        self.window.AddRenderer(self.renderer)
        self.window.SetSize(*size)
        # The window and the textured faces' shaders now, on a textured triangle: the faces'
        # first drawing then compiles nothing (faces without a texture compile theirs then).
        triangle = facecore.Face(
            np.eye(3), np.array([[0, 1, 2]]), np.eye(3)[:, :2], np.zeros((2, 2, 3), np.uint8)
        )
        warm_up = self._actor(triangle)
        self.renderer.AddActor(warm_up)
        self.window.Render()
        self.renderer.RemoveActor(warm_up)

    def add(self, face: facecore.Face) -> None:
        """A face, at its own position until its actor is moved."""
        actor = self._actor(face)
        self.renderer.AddActor(actor)
        self.actors.append(actor)

    def _actor(self, face: facecore.Face):
        from vtkmodules.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray, vtk_to_numpy
        from vtkmodules.vtkCommonCore import vtkPoints
        from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkImageData, vtkPolyData
        from vtkmodules.vtkFiltersCore import vtkPolyDataNormals
        from vtkmodules.vtkRenderingCore import vtkActor, vtkPolyDataMapper, vtkTexture

        points = vtkPoints()
        points.SetData(numpy_to_vtk(np.ascontiguousarray(face.vertices, np.float64), deep=True))
        triangles = np.ascontiguousarray(face.faces, np.int64)
        cells = vtkCellArray()
        cells.SetData(
            numpy_to_vtkIdTypeArray(np.arange(0, triangles.size + 1, 3, dtype=np.int64), deep=True),
            numpy_to_vtkIdTypeArray(triangles.ravel(), deep=True),
        )
        mesh = vtkPolyData()
        mesh.SetPoints(points)
        mesh.SetPolys(cells)
        textured = face.texture is not None and face.uv is not None
        if textured:
            mesh.GetPointData().SetTCoords(numpy_to_vtk(np.ascontiguousarray(face.uv, np.float64), deep=True))
        elif face.vertex_colors is not None:
            colours = np.ascontiguousarray(np.asarray(face.vertex_colors, np.uint8)[:, :3])
            mesh.GetPointData().SetScalars(numpy_to_vtk(colours, deep=True))
        # pyvista has the triangles oriented consistently first, which changes nothing on a mesh
        # that already is: once a face's triangles came back as they went in, faces with the same
        # triangles skip that pass (5 of its 6.5 ms a character).
        oriented = self._oriented is not None and np.array_equal(triangles, self._oriented)
        normals = vtkPolyDataNormals()
        normals.SetInputData(mesh)
        normals.ComputeCellNormalsOff()
        normals.SplittingOff()
        normals.SetConsistency(not oriented)
        normals.Update()
        if not oriented:
            after = vtk_to_numpy(normals.GetOutput().GetPolys().GetConnectivityArray())
            self._oriented = triangles if np.array_equal(after, triangles.ravel()) else None
        mapper = vtkPolyDataMapper()
        mapper.SetInputData(normals.GetOutput())
        actor = vtkActor()
        actor.SetMapper(mapper)
        look = actor.GetProperty()
        look.SetInterpolationToPhong()
        look.SetAmbient(0.0)
        look.SetDiffuse(1.0)
        look.SetSpecular(0.1)
        look.SetSpecularPower(100.0)
        if textured:
            mapper.ScalarVisibilityOff()
            image = vtkImageData()
            image.SetDimensions(face.texture.shape[1], face.texture.shape[0], 1)
            rows = np.ascontiguousarray(face.texture[::-1, :, :3])  # VTK's first row is the bottom
            image.GetPointData().SetScalars(numpy_to_vtk(rows.reshape(-1, 3), deep=True))
            texture = vtkTexture()
            texture.SetInputData(image)
            texture.SetColorModeToDirectScalars()
            # A tile shows a texture at a fraction of its size: unfiltered, it sparkles.
            texture.InterpolateOn()
            texture.MipmapOn()
            actor.SetTexture(texture)
            look.SetColor(1.0, 1.0, 1.0)
        elif face.vertex_colors is not None:
            # pyvista's default colour stays the specular one: highlights tinted light blue.
            mapper.SetScalarModeToUsePointData()
            mapper.InterpolateScalarsBeforeMappingOn()
            look.SetColor(*(c / 255 for c in PYVISTA_DEFAULT_COLOUR))
        else:
            look.SetColor(*(c / 255 for c in facecore.texture.FLAT_SKIN))
        return actor

    def look_at(self, middle: np.ndarray, distance: float, half_height: float) -> None:
        """Look down −z at ``middle`` with an orthographic camera ``half_height`` high."""
        camera = self.renderer.GetActiveCamera()
        camera.ParallelProjectionOn()
        camera.SetFocalPoint(*middle)
        camera.SetPosition(*(middle + np.array([0.0, 0.0, distance])))
        camera.SetViewUp(0.0, 1.0, 0.0)
        camera.SetParallelScale(half_height)
        self.renderer.ResetCameraClippingRange()

    def image(self) -> np.ndarray:
        """The scene drawn, (H, W, 3) uint8, top row first."""
        from vtkmodules.util.numpy_support import vtk_to_numpy
        from vtkmodules.vtkRenderingCore import vtkWindowToImageFilter

        self.window.Render()
        grab = vtkWindowToImageFilter()
        grab.SetInput(self.window)
        grab.SetInputBufferTypeToRGB()
        grab.ReadFrontBufferOn()
        grab.ShouldRerenderOff()
        grab.Update()
        width, height, _ = grab.GetOutput().GetDimensions()
        pixels = vtk_to_numpy(grab.GetOutput().GetPointData().GetScalars())
        return np.ascontiguousarray(pixels.reshape(height, width, 3)[::-1])

    def close(self) -> None:
        self.window.Finalize()


def save_png(image: np.ndarray, path: str | Path) -> Path:
    """Write an (H, W, 3) uint8 image as PNG atomically (the old file or the whole new one).

    Raises
    ------
    OutputError
        The folder is missing or not writable, the path is a folder, or the write fails.
    """
    from PIL import Image

    path = Path(path)
    facecore.meshio.check_output_path(path.with_suffix(".obj"))
    try:
        with facecore.meshio.atomic_file(path) as stream:
            Image.fromarray(image).save(stream, format="PNG", optimize=True)
    except OSError as error:
        raise facecore.OutputError(f"cannot write ({error.strerror or error})", path) from None
    return path


PORTRAIT_VIEW_ANGLE = 25.0
"""Vertical field of view of a portrait render, degrees (a 50 mm lens on a 35 mm camera's height)."""
PORTRAIT_BACKGROUND = (120, 124, 130)
PORTRAIT_HEAD_COLOUR = (150, 120, 105)


def render_portrait(
    vertices: np.ndarray,
    texture: np.ndarray | None,
    *,
    yaw: float = 0.0,
    size: int = 512,
    head: np.ndarray | None = None,
    face_height: float = 0.55,
) -> np.ndarray:
    """A photo-like render (size, size, 3) uint8 of a reference-topology face (canonical frame),
    turned by ``yaw`` degrees about the vertical (positive: to its left), through a perspective
    camera in front of it whose distance makes the face ``face_height`` of the picture's height.

    ``head`` (11248, 3), the face with the back of the head and neck (``identity_shapes(head=True)``),
    is drawn in a flat skin colour behind the face, so the eyes and the edges show a head, not the
    background. Used by the photo benchmark (tools/measure_photo.py) and its tests.
    """
    import pyvista as pv

    reference = facecore.load_reference()
    vertices = np.asarray(vertices, np.float64)
    centre = vertices[reference.landmarks].mean(axis=0)
    angle = np.radians(yaw)
    turn = np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]])
    posed = lambda points: (points - centre) @ turn.T  # noqa: E731
    height = float(np.ptp(vertices[reference.landmarks][:, 1])) / 0.75  # about the face's height
    distance = height / face_height / (2 * np.tan(np.radians(PORTRAIT_VIEW_ANGLE) / 2))
    plotter = pv.Plotter(off_screen=True, window_size=(size, size), border=False)
    try:
        plotter.set_background(tuple(c / 255 for c in PORTRAIT_BACKGROUND))
        face = facecore.Face(posed(vertices), reference.faces, reference.uv, texture)
        add_face(plotter, face)
        if head is not None:
            cells = np.hstack([np.full((len(reference.head_faces), 1), 3, np.int64), reference.head_faces])
            back = pv.PolyData(posed(np.asarray(head, np.float64)), cells.ravel())
            plotter.add_mesh(back, color=PORTRAIT_HEAD_COLOUR, smooth_shading=True, specular=0.05)
        plotter.camera.focal_point = (0.0, 0.0, 0.0)
        plotter.camera.position = (0.0, 0.0, distance)
        plotter.camera.up = (0.0, 1.0, 0.0)
        plotter.camera.view_angle = PORTRAIT_VIEW_ANGLE
        plotter.camera.clipping_range = (distance / 3, distance * 3)
        return np.ascontiguousarray(plotter.screenshot(return_img=True)[..., :3])
    finally:
        plotter.close()
