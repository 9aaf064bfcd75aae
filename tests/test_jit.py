import os
import subprocess
import sys

import pytest


def test_numba_types_without_cffi_and_cffi_still_imports():
    pytest.importorskip("cffi")
    code = (
        "import sys, facecore, numba.core.typing.cffi_utils as support, cffi\n"
        "from facecore.texture import hue_coefficients\n"
        "import numpy as np\n"
        "assert hue_coefficients(np.zeros(4, np.float32)).shape == (4, 3)\n"
        "print(support.SUPPORTED, cffi.FFI is not None, sys.modules['cffi'] is not None)\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["False", "True", "True"]


def test_the_threading_layer_is_fork_safe_unless_asked_otherwise():
    code = "import facecore, numba; print(numba.config.THREADING_LAYER)"
    result = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=120,
        env={k: v for k, v in os.environ.items() if k != "NUMBA_THREADING_LAYER"},
    )
    assert result.stdout.strip() == "forksafe"
