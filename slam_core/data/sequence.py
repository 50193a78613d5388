"""The ``Sequence`` interface every dataset reader implements."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from slam_core.camera import PinholeCamera


@dataclass
class Frame:
    index: int
    timestamp: float
    rgb: np.ndarray                      # [H, W, 3] uint8, sRGB
    camera: PinholeCamera
    depth: np.ndarray | None = None      # [H, W] float32 metres, planar z; 0 = invalid
    T_world_cam: np.ndarray | None = None  # [4, 4] float64, OpenCV camera axes; None without GT
    normal: np.ndarray | None = None     # [H, W, 3] float32, camera frame; 0 = invalid
    instance: np.ndarray | None = None   # [H, W] uint16 instance ids; 0 = none
    class_id: np.ndarray | None = None   # [H, W] uint16 class ids
    extras: dict = field(default_factory=dict)


class Sequence:
    """A finite, indexable sequence of frames with one camera."""

    camera: PinholeCamera
    name: str = "sequence"

    def __len__(self) -> int:  # pragma: no cover - interface
        raise NotImplementedError

    def __getitem__(self, i: int) -> Frame:  # pragma: no cover - interface
        raise NotImplementedError

    def __iter__(self):
        for i in range(len(self)):
            yield self[i]

    @property
    def has_groundtruth(self) -> bool:
        return False

    def timestamps(self) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    def groundtruth_poses(self) -> np.ndarray:
        """T_world_cam [N, 4, 4] of every frame."""
        raise NotImplementedError  # pragma: no cover - interface
