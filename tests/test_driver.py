"""The one SLAM driver: any system with the SLAMSystem protocol runs through it into a run folder."""

from __future__ import annotations

import json

import numpy as np
import pytest

from slam_core.errors import BlendslamError
from slam_core.slam import driver
from slam_core.slam.config import SLAMConfig
from slam_core.slam.results import FrameResult, FrameStatus


class OracleSystem:
    """A third system in a dozen lines: ground-truth poses, every other frame 'lost', a map of the
    camera centres. Only the protocol: initialize / step / finalize, results, timings, events."""

    def __init__(self, camera):
        self.results, self.timings, self.events = [], {"track": 0.0}, []

    def initialize(self, frames):
        self.results += [FrameResult(f.index, f.T_world_cam, FrameStatus.INIT, True) for f in frames]
        return self.results[:]

    def step(self, frame):
        status = FrameStatus.LOST if frame.index % 2 else FrameStatus.TRACKED
        if status.is_lost:
            self.events.append({"frame": frame.index, "event": "lost"})
        r = FrameResult(frame.index, frame.T_world_cam, status, not status.is_lost)
        self.results.append(r)
        return r

    def finalize(self):
        from slam_core.gaussians import GaussianMap

        return GaussianMap.create(np.stack([r.T_world_cam[:3, 3] for r in self.results]).astype(np.float32))


SPEC = driver.SystemSpec(
    key="oracle", title="Oracle", config=SLAMConfig, build=lambda cfg, seq, prior, v: (OracleSystem(seq.camera), {}),
    init_indices=lambda cfg, n: [0, 1], min_frames=lambda cfg: 3,
    variants=lambda cfg, baselines, ablations: [driver.Variant("Oracle")])


def test_a_new_system_is_one_module_and_one_registry_line(indoor_seq, tmp_path, monkeypatch):
    monkeypatch.setitem(driver.SYSTEMS, "oracle", f"{__name__}:SPEC")
    res = driver.run_system("oracle", indoor_seq, tmp_path / "run", SLAMConfig(prior="simulated:clean"), progress=False)
    assert res["frames"] == 8 and res["lost"] == 3 and res["keyframes"] == 5  # frames 3, 5, 7 lost
    assert res["ate_rmse_m"] < 1e-6  # the ground truth, evaluated against itself
    track = json.loads((tmp_path / "run" / "tracking.json").read_text())
    assert [f["status"] for f in track["frames"]] == ["init", "init"] + ["tracked", "lost"] * 3 and len(track["events"]) == 3
    timings = json.loads((tmp_path / "run" / "timings.json").read_text())
    assert timings["lost_frames"] == [3, 5, 7]
    assert json.loads((tmp_path / "run" / "config.json").read_text())["variant"] == "full"


def test_unknown_systems_and_variants_are_one_line_errors(indoor_seq, tmp_path):
    with pytest.raises(BlendslamError, match="unknown SLAM system 'orb'"):
        driver.get_system("orb")
    monoem = driver.get_system("monoem")
    with pytest.raises(BlendslamError, match="--ablate is for s3po"):
        monoem.variants(monoem.config(), (), ("geometry-loss",))
    s3po = driver.get_system("s3po")
    with pytest.raises(BlendslamError, match="s3po has one baseline"):
        s3po.variants(s3po.config(), ("icp-append",), ())
    names = [v.name for v in s3po.variants(s3po.config(), ("naive",), ("scale-alignment",))]
    assert names == ["S3PO-GS", "w/o scale-alignment", "naive"]
    with pytest.raises(BlendslamError, match="needs at least 5 frames"):
        driver.run_system("monoem", indoor_seq, tmp_path / "r", monoem.config.from_overrides({"max_frames": 4}),
                          progress=False)
    assert not (tmp_path / "r").exists()  # nothing written for a run that never started


def test_keyframe_buffer_fifo_replace_and_keep():
    from slam_core.slam.buffer import KeyframeBuffer

    b = KeyframeBuffer(3)
    assert [b.push(i, f"f{i}") for i in (0, 2, 4)] == [[], [], []]
    assert b.push(6, "f6") == [0] and b.indices() == [2, 4, 6] and b.oldest == "f2" and b.newest == "f6"
    assert b.replace_newest(7, "f7") == 6 and list(b) == ["f2", "f4", "f7"] and 6 not in b and b[7] == "f7"
    with pytest.raises(ValueError, match="already in the buffer"):
        b.push(7, "again")
    b.keep([4, 7, 99])
    assert b.indices() == [4, 7] and len(b) == 2
    unbounded = KeyframeBuffer()
    for i in range(50):
        assert unbounded.push(i, i) == []
    assert len(unbounded) == 50
    with pytest.raises(ValueError):
        KeyframeBuffer(0)
