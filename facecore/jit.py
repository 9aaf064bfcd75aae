"""How facecore's numba kernels run: the threading layer, and a cheaper first kernel call.

Imported first by the package, before any kernel is called.
"""

from __future__ import annotations

import os
import sys

import numba

if "NUMBA_THREADING_LAYER" not in os.environ:
    # GNU OpenMP, numba's default choice here, is not fork-safe: numba terminates any child forked
    # from a process that has run a parallel kernel, and the crowd forks its workers (crowd.py).
    # "forksafe" takes TBB when installed, else the workqueue layer: on this shared 2-core machine
    # the 1024² synthesis took 10.5 ms median with it against 16.5 ms with OpenMP (docs/crowd.md).
    numba.config.THREADING_LAYER = "forksafe"


def _type_without_cffi() -> None:
    """Load numba's cffi typing support with cffi hidden, so that it reports cffi unsupported.

    numba's first kernel call (a cache load too) builds its typing context, which constructs a
    ``cffi.FFI()`` whenever cffi is installed: that imports pycparser and compiles its lexer, 0.2 s
    of every start of the window and of the command line. facecore's kernels take no cffi objects;
    cffi itself stays importable for everyone else.
    """
    if "numba.core.typing.cffi_utils" in sys.modules:
        return
    hidden = "cffi" in sys.modules, sys.modules.get("cffi")
    sys.modules["cffi"] = None  # makes ``import cffi`` raise ImportError
    try:
        import numba.core.typing.cffi_utils  # noqa: F401
    finally:
        if hidden[0]:
            sys.modules["cffi"] = hidden[1]
        else:
            del sys.modules["cffi"]


_type_without_cffi()
