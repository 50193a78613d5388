"""``blendslam --version``, ``blendslam config SYSTEM`` (every option, discoverable) and
``blendslam run --config FILE`` (a saved config.json loads back; --set and the flags override it)."""

from __future__ import annotations

import json
from dataclasses import fields

import pytest

from tests.conftest import run_cli

from slam_core.monoem.config import MonoEMConfig
from slam_core.s3po.config import S3POConfig
from slam_core.slam.config import ConfigError


def test_version_names_blendslam_and_what_it_runs_on():
    p = run_cli("--version", timeout=120)
    assert p.returncode == 0 and p.stdout.startswith("blendslam 0.1.0"), p.stdout + p.stderr
    assert "torch" in p.stdout and "bpy 5.0.1" in p.stdout and "Python 3." in p.stdout


@pytest.mark.parametrize("system, cls", [("monoem", MonoEMConfig), ("s3po", S3POConfig)])
def test_config_lists_every_option_with_its_default(system, cls):
    p = run_cli("config", system, "--json", timeout=120)
    assert p.returncode == 0, p.stderr
    opts = json.loads(p.stdout.strip().splitlines()[-1])["options"]
    assert [o["name"] for o in opts] == [f.name for f in fields(cls)]
    d = cls().to_dict()
    for o in opts:
        got = tuple(o["default"]) if isinstance(d[o["name"]], tuple) else o["default"]
        assert got == d[o["name"]], o
    by = {o["name"]: o for o in opts}
    assert by["point_stride"]["rule"] == "> 0" and by["min_conf"]["rule"] == "in [0, 1]"
    assert "pixel" in by["point_stride"]["note"]  # the comment beside the field
    assert all(o["name"] in p.stdout for o in opts)
    assert by["sh_degree"]["rule"] == "in [0, 3]" and by["sh_degree"]["type"] == "int"
    shown = run_cli("config", "show", system, "--json", timeout=120)  # the spelling of issue 17
    assert shown.returncode == 0 and shown.stdout == p.stdout


def test_a_run_config_json_loads_back_to_the_same_config(tiny_run, tmp_path):
    saved = json.loads((tiny_run / "config.json").read_text())
    over = MonoEMConfig.overrides_from_file(tiny_run / "config.json")
    assert set(over) == {f.name for f in fields(MonoEMConfig)}  # the run's record entries are not options
    cfg = MonoEMConfig.from_overrides(over)
    assert {k: v for k, v in cfg.to_dict().items()} == {f.name: saved[f.name] if not isinstance(saved[f.name], list)
                                                        else tuple(saved[f.name]) for f in fields(MonoEMConfig)}
    with pytest.raises(ConfigError, match="a MonoEMConfig config, not a S3POConfig one"):
        S3POConfig.overrides_from_file(tiny_run / "config.json")
    hand = tmp_path / "mine.json"
    hand.write_text(json.dumps({"buffer_size": 3, "point_strid": 8}))
    with pytest.raises(ConfigError, match="did you mean point_stride"):
        MonoEMConfig.overrides_from_file(hand)
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ConfigError, match="bad.json: not valid JSON"):
        MonoEMConfig.overrides_from_file(bad)
    bad.write_text("[1, 2]")
    with pytest.raises(ConfigError, match="bad.json"):
        MonoEMConfig.overrides_from_file(bad)


def test_run_with_a_config_file_and_overrides(tiny_room, tmp_path):
    cfg_file = tmp_path / "mine.json"
    cfg_file.write_text(json.dumps({"buffer_size": 3, "point_stride": 4, "seed": 5}))
    out = tmp_path / "run"
    p = run_cli("run", "monoem", "--data", tiny_room, "--out", out, "--config", cfg_file, "--set", "point_stride=8",
                "--seed", "2", "--sh-degree", "3", "--quiet", timeout=600)
    assert p.returncode == 0, p.stderr
    saved = json.loads((out / "config.json").read_text())
    assert saved["buffer_size"] == 3 and saved["point_stride"] == 8 and saved["seed"] == 2  # file < flags < --set
    from slam_core.io.ply import read_ply

    assert saved["sh_degree"] == 3 and "f_rest_44" in read_ply(out / "map.ply").dtype.names  # the INRIA code's layout
    assert saved["prior"] == "auto" and saved["features"] == "auto"
    # the saved config.json reproduces the run
    again = tmp_path / "again"
    p = run_cli("run", "monoem", "--data", tiny_room, "--out", again, "--config", out / "config.json", "--quiet",
                timeout=600)
    assert p.returncode == 0, p.stderr
    assert (again / "trajectory.txt").read_bytes() == (out / "trajectory.txt").read_bytes()
    assert (again / "map.ply").read_bytes() == (out / "map.ply").read_bytes()
    p = run_cli("run", "monoem", "--data", tiny_room, "--out", tmp_path / "y", "--set", "sh_degree=4", timeout=120)
    assert p.returncode == 2 and "sh_degree must be <= 3, got 4" in p.stderr, p.stderr
    p = run_cli("run", "s3po", "--data", tiny_room, "--out", tmp_path / "x", "--config", out / "config.json",
                timeout=120)
    assert p.returncode == 2 and "not a S3POConfig one" in p.stderr and "Traceback" not in p.stderr, p.stderr
