"""What a SLAM system reports per frame (both systems, written to RUN/tracking.json)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class FrameResult:
    index: int
    T_world_cam: np.ndarray
    status: str            # "init", "tracked", "lost", "relocalized"
    fused: bool
    fitness: float = float("nan")
    stats: dict = field(default_factory=dict)
