"""Modules that facecore's dependencies import at start but facecore never uses, run on first use.

SciPy's array-API layer clones numpy's namespace (``from numpy import *`` and every name of
``dir(numpy)``), which imports ``numpy.f2py``, ``numpy.testing`` and ``numpy.ma``; numba's
configuration imports ``yaml`` in case a ``.numba_config.yaml`` turns up. Together about 0.1 s of
every start of the window and of the command line (more on a busy machine). Each is made here an
ordinary module in ``sys.modules`` and on its parent that holds only its import metadata
(``__spec__``, ``__path__``...) until any other attribute is read: then its code runs, once, in
that same module object, and it is the module it always was. So ``import numpy.f2py`` and
``from numpy import *`` bind it without running it, and ``numpy.f2py.main`` or ``yaml.safe_load``
run it first.

Imported first by the package, before numba and SciPy.
"""

from __future__ import annotations

import importlib.util
import sys
import threading
import types

DEFERRED = ("numpy.f2py", "numpy.testing", "numpy.ma", "yaml")
_LOCK = threading.RLock()


class _Deferred(types.ModuleType):
    """A module not run yet: the first read of an attribute it lacks runs it."""

    def __getattr__(self, name: str):
        with _LOCK:
            if type(self) is _Deferred:
                # Plain from here on, so that the module's own imports, during its run, see it
                # as the partly initialised module any import sees.
                self.__class__ = types.ModuleType
                spec = self.__spec__
                spec._initializing = True
                try:
                    spec.loader.exec_module(self)
                except BaseException:
                    sys.modules.pop(spec.name, None)  # as a failed import leaves it
                    raise
                finally:
                    spec._initializing = False
        return getattr(self, name)


def defer(name: str) -> None:
    """Put ``name`` in ``sys.modules`` (and on its parent package), to run on first use; nothing
    if it is imported already or not installed."""
    if name in sys.modules:
        return
    try:
        spec = importlib.util.find_spec(name)
    except (ImportError, ValueError):
        return
    if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
        return
    module = importlib.util.module_from_spec(spec)
    module.__class__ = _Deferred
    sys.modules[name] = module
    parent, _, child = name.rpartition(".")
    if parent:
        setattr(sys.modules[parent], child, module)


for _name in DEFERRED:
    defer(_name)
