"""The base install (no synth / query / ray extras): what it does without them, in one line each."""

from __future__ import annotations

import pytest

from conftest import run_cli


def test_generate_without_bpy_names_the_extra(monkeypatch, tmp_path):
    import importlib.util

    from synth.api import generate
    from synth.config import GenerateConfig, GenerateError

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "bpy" else real(name, *a))
    with pytest.raises(GenerateError, match=r"pip install 'blendslam\[synth\]'"):
        generate(GenerateConfig("indoor", frames=2, width=64, height=48), tmp_path / "seq", progress=False)
    assert not (tmp_path / "seq").exists()  # refused before the folder is made


def test_monoem_features_without_the_query_extra(monkeypatch, tiny_room):
    import slam_core.features as F
    from slam_core.errors import BlendslamError
    from slam_core.data import open_sequence
    from slam_core.monoem.config import MonoEMConfig
    from slam_core.monoem.run import _features

    seq = open_sequence(tiny_room)
    assert _features(MonoEMConfig(), seq)[0] == "labels"  # with the extra (this install)
    monkeypatch.setattr(F, "text_encoder_available", lambda: False)
    assert _features(MonoEMConfig(), seq) == ("none", None)  # auto: the run goes on without, and says so
    monkeypatch.setattr(F, "_TEXT_MODEL", None)  # not loaded yet, as in a fresh process
    with pytest.raises(BlendslamError, match=r"pip install 'blendslam\[query\]'"):
        _features(MonoEMConfig(features="labels"), seq)


def test_version_names_what_is_missing():
    p = run_cli("--version", timeout=120)
    assert p.returncode == 0 and "bpy" in p.stdout


def test_the_wheel_carries_what_an_installed_package_needs(tmp_path):
    """A non-editable install (pip install .) builds the rasterizer from the installed package and the
    add-on zip from the installed add-on: the wheel must hold the C++ source, the manifest and the suites."""
    import subprocess
    import sys
    import zipfile
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w",
                        str(tmp_path), str(root)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    names = zipfile.ZipFile(next(tmp_path.glob("blendslam-*.whl"))).namelist()
    assert {"slam_core/raster/csrc/raster_cpu.cpp", "slam_core/raster/csrc/icp_cpu.cpp",
            "slam_core/raster/csrc/project_cpu.cpp", "blender_addon/blender_manifest.toml"} <= set(names)
    assert {f"blendslam-0.1.0.data/data/share/blendslam/suites/{s}.toml" for s in ("smoke", "indoor", "outdoor")} <= set(names)
    assert not any("_build/" in n for n in names)  # the compiled module is per machine, never shipped
