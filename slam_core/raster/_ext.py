"""Builds (once, at install time) and loads the C++/OpenMP extension: the rasterizer, the projection and the
coloured ICP.

The install step (``make``, or ``python -m slam_core.raster.build`` by hand) compiles
``csrc/raster_cpu.cpp``, ``csrc/project_cpu.cpp`` (the projection and its backward), ``csrc/icp_cpu.cpp``
(the coloured ICP :mod:`slam_core.registration` runs) and ``csrc/monoem_cpu.cpp`` (MonoEM-GS' per-point
kernels: the coarse Sim(3)'s moments and trim, the E-step's pair terms, the M-step's sums, feature sampling)
and ``csrc/prior_cpu.cpp`` (the simulated prior's per-pixel arithmetic)
with torch's ``BuildExtension`` through setuptools' own compiler driver: no ninja, no JIT. It writes the module and a ``build_info.json`` (torch and Python versions, the
source's hash, the flags, the CPU architecture) into ``slam_core/raster/_build`` or
``$BLENDSLAM_EXT_DIR``.

At run time :func:`load` only imports the built module: neither ninja nor a compiler has to be on
the PATH (the Blender add-on's subprocess, a desktop without build tools). A missing build, one made
for another torch / Python / architecture, or one older than the source is refused with a one-line
error that names the command that rebuilds it. The flags are portable (the x86-64-v2 baseline on
x86-64, no ``-march=native``), so a checkout shared between machines never runs instructions its
CPU lacks.
"""

from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.util
import json
import os
import platform
import shutil
import sys
import tempfile
import threading
from pathlib import Path

from slam_core.errors import BlendslamError

NAME = "blendslam_raster_cpu"
_HERE = Path(__file__).resolve().parent
# every source of the one module (the Makefile globs the same folder): raster_cpu.cpp (which defines the
# module) first, then the others by name
SOURCES = (_HERE / "csrc" / "raster_cpu.cpp",
           *sorted(p for p in (_HERE / "csrc").glob("*.cpp") if p.name != "raster_cpu.cpp"))
INFO = "build_info.json"
REBUILD = f"{sys.executable} -m slam_core.raster.build"
_lock = threading.Lock()
_module = None


class ExtensionError(BlendslamError):
    """The compiled rasterizer is missing, stale or was built for another environment."""


def build_dir() -> Path:
    return Path(os.environ.get("BLENDSLAM_EXT_DIR", _HERE / "_build"))


def compile_flags() -> list[str]:
    """Portable optimisation flags: the x86-64-v2 level (SSE4.2, POPCNT; every x86-64 CPU since
    2009) on x86-64, the compiler's default target elsewhere. ``-fno-trapping-math`` (no code here
    reads floating-point exception flags) lets branch-free loops with clamps, such as the
    rasterizer's exps of a row, vectorise; it changes no value (no reassociation, no contraction)."""
    flags = ["-O3", "-fopenmp", "-fno-trapping-math"]
    if platform.machine() in ("x86_64", "AMD64"):
        flags.append("-march=x86-64-v2")
    return flags


def _source_hash() -> str:
    h = hashlib.sha256()
    for src in SOURCES:
        h.update(hashlib.sha256(src.read_bytes()).digest())
    return h.hexdigest()


def _expected_info() -> dict:
    import torch

    return {"torch": torch.__version__, "python": f"{sys.version_info.major}.{sys.version_info.minor}",
            "machine": platform.machine(), "source_sha256": _source_hash()}


def _module_path(d: Path) -> Path | None:
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        p = d / f"{NAME}{suffix}"
        if p.is_file():
            return p
    return None


def build(verbose: bool = False) -> Path:
    """Compile the extension into :func:`build_dir` (atomically: a failed build leaves the old one)."""
    import torch  # noqa: F401  (BuildExtension needs it imported)
    from setuptools import Distribution
    from torch.utils.cpp_extension import BuildExtension, CppExtension

    out = build_dir()
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=".build-", dir=out) as tmp:
        ext = CppExtension(NAME, [str(s) for s in SOURCES], extra_compile_args=compile_flags(), extra_link_args=["-fopenmp"])
        dist = Distribution({"name": NAME, "ext_modules": [ext],
                             "cmdclass": {"build_ext": BuildExtension.with_options(use_ninja=False)}})
        cmd = dist.get_command_obj("build_ext")
        cmd.build_lib, cmd.build_temp, cmd.inplace = str(Path(tmp) / "lib"), str(Path(tmp) / "tmp"), False
        dist.verbose = cmd.verbose = int(verbose)
        try:
            dist.run_command("build_ext")
        except Exception as e:  # CompileError / LinkError / missing compiler: say which, in one line
            raise ExtensionError(f"building the rasterizer extension failed ({type(e).__name__}: {e}); "
                                 "it needs a C++ compiler with OpenMP (g++) and the Python headers "
                                 "(python3.11-dev)") from e
        built = _module_path(Path(tmp) / "lib")
        if built is None:
            raise ExtensionError(f"building the rasterizer extension produced no {NAME} module")
        info = {**_expected_info(), "flags": compile_flags()}
        old = _module_path(out)
        target = out / built.name
        staged = out / f".{built.name}.new"
        shutil.copy2(built, staged)
        os.replace(staged, target)  # a running process keeps the old inode
        if old is not None and old != target:
            old.unlink()
        (out / f".{INFO}.new").write_text(json.dumps(info, indent=1) + "\n")
        os.replace(out / f".{INFO}.new", out / INFO)
    return target


def check() -> Path:
    """The built module's path, or :class:`ExtensionError` saying why it cannot be loaded."""
    d = build_dir()
    path = _module_path(d)
    if path is None or not (d / INFO).is_file():
        raise ExtensionError(f"the compiled rasterizer is not built in {d}: run `make venv` (or `{REBUILD}`)")
    try:
        info = json.loads((d / INFO).read_text())
    except (OSError, ValueError) as e:
        raise ExtensionError(f"{d / INFO} is unreadable ({e}): rebuild with `{REBUILD}`") from e
    want = _expected_info()
    for key, what in (("torch", "torch"), ("python", "Python"), ("machine", "CPU architecture")):
        if info.get(key) != want[key]:
            raise ExtensionError(f"the compiled rasterizer in {d} was built for {what} {info.get(key)}, this is "
                                 f"{want[key]}: rebuild with `{REBUILD}`")
    if info.get("source_sha256") != want["source_sha256"]:
        raise ExtensionError(f"the compiled rasterizer in {d} is older than {' / '.join(s.name for s in SOURCES)}: rebuild with `{REBUILD}`")
    return path


def load():
    """Import the built extension (no build tool needed)."""
    global _module
    with _lock:
        if _module is None:
            import torch  # noqa: F401  (loads libtorch / libc10, which the module links against)

            path = check()
            spec = importlib.util.spec_from_file_location(NAME, path)
            try:
                mod = importlib.util.module_from_spec(spec)
                spec.loader.exec_module(mod)
            except (ImportError, OSError) as e:
                raise ExtensionError(f"the compiled rasterizer {path} does not load ({e}): rebuild with "
                                     f"`{REBUILD}`") from e
            _module = mod
    return _module
