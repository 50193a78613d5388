"""The compiled rasterizer: built once at install time, loaded with no build tool, refused when stale."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest

from slam_core.raster import _ext
from tests.conftest import ROOT, run_cli

LOAD_AND_RENDER = r"""
import sys, torch
from slam_core.camera import PinholeCamera
from slam_core.raster import render
out = render(torch.tensor([[0.0, 0.0, 2.0]]), torch.tensor([[1.0, 0, 0, 0]]), torch.full((1, 3), 0.2),
             torch.tensor([0.99]), torch.tensor([[1.0, 0.5, 0.25]]), PinholeCamera(64, 48, 50.0, 50.0, 32.0, 24.0),
             torch.eye(4), backend="cpu")
print("alpha", float(out.alpha.max()))
print("jit", "torch.utils.cpp_extension" in sys.modules)
"""


@pytest.fixture()
def ext_copy(tmp_path, monkeypatch):
    """A copy of the installed build in its own folder, so a test may break it."""
    src = _ext.build_dir()
    _ext.check()  # the install step built it
    dst = tmp_path / "ext"
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns(".build-*"))
    monkeypatch.setenv("BLENDSLAM_EXT_DIR", str(dst))
    monkeypatch.setattr(_ext, "_module", None)
    return dst


def test_loads_and_renders_with_no_build_tool_on_the_path(tmp_path):
    """PATH = an empty folder: no ninja, no compiler, nothing; the module is imported, never JIT-built."""
    empty = tmp_path / "bin"
    empty.mkdir()
    env = {**os.environ, "PATH": str(empty), "PYTHONPATH": str(ROOT)}
    env.pop("CXX", None)
    p = subprocess.run([sys.executable, "-c", LOAD_AND_RENDER], capture_output=True, text=True, env=env, cwd=tmp_path,
                       timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    lines = dict(ln.split(" ", 1) for ln in p.stdout.splitlines())
    assert float(lines["alpha"]) > 0.9
    assert lines["jit"] == "False"


def test_build_info_records_portable_flags():
    info = json.loads((_ext.build_dir() / _ext.INFO).read_text())
    assert "-march=native" not in info["flags"] and "-O3" in info["flags"]
    assert info["flags"] == _ext.compile_flags()
    assert info["source_sha256"] == _ext._source_hash()


@pytest.mark.parametrize("field,value,message", [
    ("torch", "1.0.0", "was built for torch 1.0.0"),
    ("python", "3.9", "was built for Python 3.9"),
    ("machine", "riscv64", "was built for CPU architecture riscv64"),
    ("source_sha256", "0" * 64, "is older than raster_cpu.cpp"),
])
def test_a_build_for_another_environment_is_refused(ext_copy, field, value, message):
    info = json.loads((ext_copy / _ext.INFO).read_text())
    info[field] = value
    (ext_copy / _ext.INFO).write_text(json.dumps(info))
    with pytest.raises(_ext.ExtensionError, match=message) as e:
        _ext.load()
    assert "\n" not in str(e.value) and "-m slam_core.raster.build" in str(e.value)


def test_a_missing_build_names_the_install_command(ext_copy):
    for p in ext_copy.glob(f"{_ext.NAME}*"):
        p.unlink()
    with pytest.raises(_ext.ExtensionError, match=r"not built in .*make venv"):
        _ext.load()
    (ext_copy / _ext.INFO).write_text("{not json")
    with pytest.raises(_ext.ExtensionError, match="not built"):
        _ext.load()


def test_a_corrupt_module_is_refused_in_one_line(ext_copy):
    next(ext_copy.glob(f"{_ext.NAME}*.so")).write_bytes(b"\x7fELF garbage")
    with pytest.raises(_ext.ExtensionError, match="does not load") as e:
        _ext.load()
    assert "\n" not in str(e.value)


def test_the_cli_reports_a_missing_build_in_one_line(tmp_path, drive_tiny):
    env_dir = tmp_path / "noext"
    env_dir.mkdir()
    os.environ["BLENDSLAM_EXT_DIR"] = str(env_dir)
    try:
        r = run_cli("run", "s3po", "--data", drive_tiny, "--out", tmp_path / "run")
    finally:
        del os.environ["BLENDSLAM_EXT_DIR"]
    assert r.returncode == 2, r.stderr[-2000:]
    assert "Traceback" not in r.stderr
    assert "the compiled rasterizer is not built" in r.stderr.strip().splitlines()[-1]
