"""tests/blender_regression.py: passes against the committed baseline as plain Python and with Blender's
command line (simulated: ``blender -b --python X -- args`` argv, the core not importable in-process),
and fails on a doctored baseline."""

from __future__ import annotations

import copy
import importlib.util
import json
import os
import subprocess
import sys

import pytest

from tests.conftest import ROOT

pytest.importorskip("bpy")

SCRIPT = ROOT / "tests" / "blender_regression.py"
BASELINE = ROOT / "tests" / "data" / "blender_regression_baseline.json"

# what `blender -b --python SCRIPT -- ARGS` looks like to the script: Blender's argv, and an
# interpreter in which only numpy and bpy are importable (the core runs in subprocesses)
BLENDER_LIKE = r"""
import runpy, sys
BLOCKED = ("blendslam", "slam_core", "synth", "torch")
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"{name} is not importable inside Blender")
sys.meta_path.insert(0, Block())
script, args = sys.argv[1], sys.argv[2:]
sys.argv = ["blender", "-b", "--python-exit-code", "1", "--python", script, "--", *args]
runpy.run_path(script, run_name="__main__")
"""


def _load():
    spec = importlib.util.spec_from_file_location("blender_regression", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_compare_fails_on_a_doctored_baseline():
    reg = _load()
    base = json.loads(BASELINE.read_text())
    assert "monoem" in base["systems"]
    measured = copy.deepcopy(base["systems"])
    assert reg.compare(measured, base) == []
    for metric, factor in (("ate_rmse_m", 0.1), ("f1_20cm", 3.0), ("gaussians", 2.0), ("reprojection_px", 0.0)):
        doctored = copy.deepcopy(base)
        doctored["systems"]["monoem"][metric] = base["systems"]["monoem"][metric] * factor
        if metric == "reprojection_px":
            measured_bad = copy.deepcopy(measured)
            measured_bad["monoem"][metric] = 0.5  # half a pixel off: a broken camera conversion
            problems = reg.compare(measured_bad, base)
        else:
            problems = reg.compare(measured, doctored)
        assert len(problems) == 1 and problems[0].startswith(f"monoem: {metric} "), (metric, problems)
    assert reg.compare({"monoem": {"error": "StepFailed: boom"}}, base, systems=["monoem"]) == [
        "monoem: failed: StepFailed: boom"]
    assert reg.compare({}, base) == ["monoem: not measured (in the baseline)", "s3po: not measured (in the baseline)"]
    assert reg.compare({}, base, systems=["monoem"]) == ["monoem: not measured (in the baseline)"]  # only those asked for
    assert reg.script_args(["blender", "-b", "--python", "x.py", "--", "--systems", "monoem"]) == ["--systems", "monoem"]
    assert reg.script_args(["x.py", "--json"]) == ["--json"]


def test_regression_script_passes_as_plain_python_and_blender_style(tmp_path):
    work = tmp_path / "work"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    args = ["--systems", "monoem,s3po", "--work", str(work), "--json"]
    p = subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, env=env, timeout=900)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-2000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["regressions"] == [] and "PASS" in p.stdout
    got = out["measured"]["monoem"]
    assert got["imported_all"] == 1.0 and got["reprojection_px"] < 0.01 and got["reprojected"] > 10
    assert out["measured"]["s3po"]["imported_all"] == 1.0 and out["measured"]["s3po"]["lost"] == 0
    # the same measurements fail against a doctored baseline
    reg = _load()
    doctored = json.loads(BASELINE.read_text())
    doctored["systems"]["monoem"]["ate_rmse_m"] = got["ate_rmse_m"] / 10 - 0.01
    assert any("ate_rmse_m" in line for line in reg.compare(out["measured"], doctored))
    # Blender-style: argv after '--', the core only reachable through subprocesses; the sequence is reused
    env_b = {**env, "BLENDSLAM_PYTHON": sys.executable}
    p = subprocess.run([sys.executable, "-c", BLENDER_LIKE, str(SCRIPT), *args], capture_output=True, text=True,
                       env=env_b, timeout=900)
    assert p.returncode == 0 and "PASS" in p.stdout, p.stdout[-3000:] + p.stderr[-2000:]
    measured_b = json.loads(p.stdout.strip().splitlines()[-1])["measured"]
    assert measured_b["monoem"]["imported_all"] == 1.0 and measured_b["s3po"]["imported_all"] == 1.0
