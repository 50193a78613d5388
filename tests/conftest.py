"""Shared fixtures: tiny generated sequences, made once per test session."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def run_cli(*args, timeout=600, env=None):
    """Run ``python -m blendslam ...`` (``env``: extra variables); returns CompletedProcess with text output."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), **(env or {})}
    return subprocess.run([sys.executable, "-m", "blendslam", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT, env=env)


@pytest.fixture(scope="session")
def indoor_seq(tmp_path_factory):
    """8 frames at 160x120 (the resolution the geometry acceptance test names), 4 spp."""
    from synth.api import generate
    from synth.config import GenerateConfig

    out = tmp_path_factory.mktemp("indoor") / "seq"
    cfg = GenerateConfig("indoor", frames=8, seed=1, width=160, height=120, samples=4, denoise=False,
                         surface_density=4000.0)
    generate(cfg, out, progress=False)
    return out


@pytest.fixture(scope="session")
def outdoor_seq(tmp_path_factory):
    from synth.api import generate
    from synth.config import GenerateConfig

    out = tmp_path_factory.mktemp("outdoor") / "seq"
    cfg = GenerateConfig("outdoor", frames=4, seed=2, width=96, height=72, samples=4, denoise=False)
    generate(cfg, out, progress=False)
    return out


@pytest.fixture(scope="session")
def drive_tiny(tmp_path_factory):
    """S3PO-GS' end-to-end sequence: 6 outdoor frames at 64x48."""
    from synth.api import generate
    from synth.config import GenerateConfig

    out = tmp_path_factory.mktemp("drive") / "seq"
    cfg = GenerateConfig("outdoor", frames=6, seed=4, width=64, height=48, samples=4, denoise=False)
    generate(cfg, out, progress=False)
    return out


@pytest.fixture(scope="session")
def tiny_room(tmp_path_factory):
    """The reliability tests' sequence: 6 indoor frames at 64x48, 2 spp, a sparse scene_points.ply
    (made once; tests copy it before they corrupt anything)."""
    from synth.api import generate
    from synth.config import GenerateConfig

    out = tmp_path_factory.mktemp("tiny_room") / "seq"
    cfg = GenerateConfig("indoor", frames=6, seed=3, width=64, height=48, samples=2, denoise=False,
                         surface_density=40.0)
    generate(cfg, out, progress=False)
    return out


@pytest.fixture(scope="session")
def tiny_run(tiny_room, tmp_path_factory):
    """MonoEM-GS (label features) on ``tiny_room``, through the CLI (a few seconds)."""
    from blendslam.cli import main

    out = tmp_path_factory.mktemp("tiny_run") / "run"
    assert main(["run", "monoem", "--data", str(tiny_room), "--out", str(out), "--quiet"]) == 0
    return out


# ------------------------------------------------------------------ the reliability suite's count
_RELIABILITY = {"tried": 0, "passed": 0, "failed": []}


def pytest_runtest_logreport(report):
    """Count every test marked ``reliability`` (one case each: a bad input, a corruption, a kill)."""
    if "reliability" not in report.keywords:
        return
    if report.when == "call" or (report.when == "setup" and report.outcome != "passed"):
        _RELIABILITY["tried"] += 1
        if report.passed:
            _RELIABILITY["passed"] += 1
        elif not report.skipped:
            _RELIABILITY["failed"].append(report.nodeid)


def pytest_terminal_summary(terminalreporter):
    r = _RELIABILITY
    if r["tried"]:
        terminalreporter.write_line(f"reliability suite: {r['tried']} cases tried, {r['passed']} passed"
                                    + (f", failed: {', '.join(r['failed'][:5])}" if r["failed"] else ""))
