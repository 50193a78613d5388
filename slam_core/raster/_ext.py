"""Builds (once) and loads the C++/OpenMP rasterizer extension.

``make`` builds it right after installing the package (``python -m slam_core.raster.build``); later
loads find it in the build folder and only recompile when the source changed. The folder is
``slam_core/raster/_build`` next to the sources, or ``$BLENDSLAM_EXT_DIR``.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path

_HERE = Path(__file__).resolve().parent
_lock = threading.Lock()
_module = None


def build_dir() -> Path:
    d = Path(os.environ.get("BLENDSLAM_EXT_DIR", _HERE / "_build"))
    d.mkdir(parents=True, exist_ok=True)
    return d


def load(verbose: bool = False):
    global _module
    with _lock:
        if _module is None:
            from torch.utils.cpp_extension import load as _load

            _module = _load(
                name="blendslam_raster_cpu",
                sources=[str(_HERE / "csrc" / "raster_cpu.cpp")],
                extra_cflags=["-O3", "-fopenmp", "-march=native"],
                extra_ldflags=["-fopenmp"],
                build_directory=str(build_dir()),
                verbose=verbose,
            )
    return _module
