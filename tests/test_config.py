"""Every SLAM config is validated where it is made: a wrong type or range is one ConfigError line."""

from __future__ import annotations

import json
from dataclasses import fields

import pytest

from slam_core.monoem.config import MonoEMConfig
from slam_core.s3po.config import ABLATIONS, S3POConfig
from slam_core.slam.config import ConfigError


@pytest.mark.parametrize("cls,overrides,message", [
    (MonoEMConfig, {"point_stride": "abc"}, "point_stride takes a whole number, got 'abc'"),
    (MonoEMConfig, {"point_stride": 2.5}, "point_stride takes a whole number"),
    (MonoEMConfig, {"buffer_size": 0}, "buffer_size must be > 0"),
    (MonoEMConfig, {"buffer_size": -3}, "buffer_size must be a finite number >= 0"),
    (MonoEMConfig, {"min_conf": 1.5}, r"min_conf must lie in \[0, 1\]"),
    (MonoEMConfig, {"gate_chi2": True}, "gate_chi2 takes a number, got True"),
    (MonoEMConfig, {"gate_chi2": float("inf")}, "gate_chi2 must be a finite number"),
    (MonoEMConfig, {"eta_min": 0.6}, "eta_min 0.6 > eta_max 0.5"),
    (MonoEMConfig, {"gate_normal_deg": 270}, "gate_normal_deg must be <= 180"),
    (MonoEMConfig, {"icp_voxels": [0.04]}, "need the same length"),
    (MonoEMConfig, {"icp_iterations": [30, 2.5]}, "icp_iterations takes a list of positive whole numbers"),
    (MonoEMConfig, {"icp_voxels": "fine"}, "icp_voxels takes a list"),
    (MonoEMConfig, {"prior": 3}, "prior takes a string"),
    (MonoEMConfig, {"nonsense": 1}, "unknown MonoEMConfig option"),
    (S3POConfig, {"w_rgb": float("nan")}, "w_rgb must be a finite number >= 0, got nan"),
    (S3POConfig, {"window_size": 0}, "window_size must be > 0"),
    (S3POConfig, {"ablate": "scale-alignment,bogus"}, "unknown ablation"),
    (S3POConfig, {"ablate": [3]}, "unknown ablation"),
    (S3POConfig, {"lift_depth": "guess"}, "unknown lift_depth"),
    (S3POConfig, {"align_reference": "none"}, "unknown align_reference"),
    (S3POConfig, {"baseline": "monogs"}, "unknown S3PO-GS baseline"),
    (S3POConfig, {"render_background": [0, 0]}, "render_background takes three numbers"),
    (S3POConfig, {"track_scale": 2.0}, r"track_scale must lie in \[0, 1\]"),
])
def test_bad_values_are_one_line_errors(cls, overrides, message):
    with pytest.raises(ConfigError, match=message) as e:
        cls.from_overrides(overrides)
    assert "\n" not in str(e.value)


def test_defaults_validate_and_lossless_coercions_apply():
    for cls in (MonoEMConfig, S3POConfig):
        cfg = cls()
        for f in fields(cfg):  # defaults have the declared types
            v = getattr(cfg, f.name)
            assert type(v).__name__ == str(f.type) or (str(f.type) == "float" and isinstance(v, float)), f.name
    cfg = MonoEMConfig.from_overrides({"max_depth": 3, "icp_voxels": [0.05, 0.02]})
    assert cfg.max_depth == 3.0 and isinstance(cfg.max_depth, float) and cfg.icp_voxels == (0.05, 0.02)
    assert S3POConfig.from_overrides({"ablate": list(ABLATIONS[:2])}).ablate == ABLATIONS[:2]
    assert S3POConfig.from_overrides({"ablate": "geometry-loss"}).ablate == ("geometry-loss",)


def test_a_saved_config_round_trips(tmp_path):
    for cls in (MonoEMConfig, S3POConfig):
        cfg = cls.from_overrides({"seed": 7})
        cfg.save(tmp_path / "c.json")
        d = json.loads((tmp_path / "c.json").read_text())
        assert d.pop("system") == cls.__name__
        assert cls.from_overrides(d) == cfg


def test_the_cli_reports_a_bad_set_in_one_line(tmp_path, indoor_seq):
    from tests.conftest import run_cli

    r = run_cli("run", "monoem", "--data", indoor_seq, "--out", tmp_path / "run", "--set", "buffer_size=0")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines()[-1].endswith("MonoEMConfig option buffer_size must be > 0, got 0")
    r = run_cli("run", "monoem", "--data", indoor_seq, "--out", tmp_path / "run2", "--set", "point_stride=abc")
    assert r.returncode == 2 and "point_stride takes a whole number, got 'abc'" in r.stderr
