"""The indoor ``loop`` trajectory (issue 16, loops): a closed, collision-free walk whose last frames revisit
the start, seen the same way (no render: the planner is numpy)."""

from __future__ import annotations

import numpy as np
import pytest

from synth.api import plan
from synth.config import GenerateConfig
from synth.trajectory import CAMERA_CLEARANCE, LOOP_LAPS, check_clearance


@pytest.mark.parametrize("seed", [1, 2, 3, 4, 5, 6])
@pytest.mark.parametrize("frames", [100, 300])
def test_loop_revisits_its_start(seed, frames):
    cfg = GenerateConfig("indoor", frames=frames, seed=seed, width=64, height=48, trajectory="loop").resolved()
    layout, camera, traj = plan(cfg)
    P, T = traj.positions, traj.T_world_cam
    # one lap after the start the camera is back where it began, looking the same way
    lap = frames // 2 + int(np.argmin(np.linalg.norm(P[frames // 2:] - P[0], axis=1)))
    assert abs(lap - (frames - 1) / LOOP_LAPS) < 0.05 * frames
    assert np.linalg.norm(P[lap] - P[0]) < 0.05
    assert np.degrees(np.arccos(np.clip(T[lap, :3, 2] @ T[0, :3, 2], -1, 1))) < 5.0
    # and it got there by going round, not by standing still
    assert np.ptp(P[:, :2], axis=0).max() > 0.8
    assert check_clearance(layout, traj) >= CAMERA_CLEARANCE - 0.02
    speed = np.linalg.norm(np.diff(P, axis=0), axis=1) * cfg.fps
    assert 0.15 < speed.min() and speed.max() < 0.85
    again = plan(cfg)[2]
    assert np.array_equal(again.T_world_cam, T)  # seeded
