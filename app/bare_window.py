"""The toolkit's floor for opening the window: the same three textured viewports, drawn by Qt and
VTK alone, with none of embody's core (no facecore, numba or scipy).

``python -m embody.bare_window FACES.npz`` opens a window as embody's (three VTK viewports in
native windows, side by side) on the meshes in ``FACES.npz`` (``{role}_vertices``, ``_faces``,
``_uv``, ``_texture`` for each of ``ROLES``), waits until every viewport has drawn, and prints
the seconds since process start as ``embody app --time-open`` does. What embody's own opening
takes beyond this is the library's: the model, its kernels and the first blend.
"""

from __future__ import annotations

import os
import sys

import numpy as np
from vtkmodules import vtkInteractionStyle, vtkRenderingOpenGL2  # noqa: F401  (the OpenGL classes)
from vtkmodules.util.numpy_support import numpy_to_vtk
from vtkmodules.vtkCommonDataModel import vtkImageData
from vtkmodules.vtkRenderingCore import vtkActor, vtkPolyDataMapper, vtkRenderer, vtkTexture

from .scene import polydata

from vtkmodules.qt.QVTKRenderWindowInteractor import QVTKRenderWindowInteractor  # isort: skip  (Qt last)
from PySide6 import QtCore, QtWidgets  # isort: skip

ROLES = ("human", "result", "artistic")
OPENED = "bare-window-open-seconds"


def seconds_since_process_start() -> float:
    """Seconds since this process started, from /proc on Linux.

    Both readings count from boot on the same clock; /proc/stat's boot time is whole seconds, so
    subtracting the start from it would add up to a second.
    """
    with open("/proc/self/stat") as stream:
        start_ticks = int(stream.read().rsplit(")", 1)[1].split()[19])
    with open("/proc/uptime") as stream:
        uptime = float(stream.read().split()[0])
    return uptime - start_ticks / os.sysconf("SC_CLK_TCK")


def _viewport(parent, arrays, role: str) -> QVTKRenderWindowInteractor:
    view = QVTKRenderWindowInteractor(parent)
    renderer = vtkRenderer()
    view.GetRenderWindow().AddRenderer(renderer)
    view.Initialize()
    mesh = polydata(arrays[f"{role}_vertices"], arrays[f"{role}_faces"])
    mesh.GetPointData().SetTCoords(numpy_to_vtk(np.asarray(arrays[f"{role}_uv"], np.float64), deep=1))
    texels = np.ascontiguousarray(arrays[f"{role}_texture"][::-1, :, :3])
    image = vtkImageData()
    image.SetDimensions(texels.shape[1], texels.shape[0], 1)
    image.GetPointData().SetScalars(numpy_to_vtk(texels.reshape(-1, 3), deep=1))
    texture = vtkTexture()
    texture.SetInputData(image)
    mapper = vtkPolyDataMapper()
    mapper.SetInputData(mesh)
    actor = vtkActor()
    actor.SetMapper(mapper)
    actor.SetTexture(texture)
    renderer.AddActor(actor)
    renderer.ResetCamera()
    return view


def main(path: str) -> int:
    if sys.platform.startswith("linux") and os.environ.get("DISPLAY"):
        os.environ.setdefault("QT_QPA_PLATFORM", "xcb")
    app = QtWidgets.QApplication.instance() or QtWidgets.QApplication(sys.argv[:1])
    window = QtWidgets.QMainWindow()
    window.resize(1500, 680)
    central = QtWidgets.QWidget(window)
    layout = QtWidgets.QHBoxLayout(central)
    window.setCentralWidget(central)
    with np.load(path) as arrays:
        views = [_viewport(central, arrays, role) for role in ROLES]
    framed = set()
    for view in views:
        layout.addWidget(view, 1)
        view.GetRenderWindow().AddObserver("EndEvent", lambda *_, view=view: framed.add(view))
    window.show()
    while len(framed) < len(views):
        app.processEvents(QtCore.QEventLoop.ProcessEventsFlag.WaitForMoreEvents, 50)
    app.processEvents()
    print(f"{OPENED} {seconds_since_process_start():.3f}", flush=True)
    for view in views:
        view.Finalize()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
