"""What a SLAM system reports per frame (both systems, written to RUN/tracking.json)."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np


class FrameStatus(str, Enum):
    """How a frame's pose was obtained. A ``str`` enum: it compares equal to and is written as its value."""

    INIT = "init"                # pose from the initialisation batch
    TRACKED = "tracked"          # tracked against the map
    RELOCALIZED = "relocalized"  # local tracking failed; registered against the whole map instead
    PRIOR_POSE = "prior-pose"    # the prior's own pose taken as it is (MonoEM-GS' naive baseline, by design)
    PNP_FAILED = "pnp-failed"    # PnP failed; pose from constant velocity, refined photometrically (S3PO-GS)
    LOST = "lost"                # tracking failed; pose extrapolated or kept, nothing fused

    @property
    def is_lost(self) -> bool:
        """A tracking failure (counted in ``lost_frames``): the pose is a guess, not a measurement."""
        return self in (FrameStatus.PNP_FAILED, FrameStatus.LOST)

    def __str__(self) -> str:
        return self.value


@dataclass
class FrameResult:
    index: int
    T_world_cam: np.ndarray
    status: FrameStatus    # a FrameStatus member (its string value is accepted and converted)
    fused: bool
    fitness: float = float("nan")
    stats: dict = field(default_factory=dict)

    def __post_init__(self):
        self.status = FrameStatus(self.status)  # ValueError for a status that is not a member
