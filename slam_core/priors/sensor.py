"""``sensor``: the dataset's own depth (TUM, 7-Scenes, generated sequences) as the prior, for RGB-D runs."""

from __future__ import annotations

import numpy as np

from slam_core.priors.base import GeometryPrior, LazyFrames, PriorBatch, PriorError, PriorFrame


class SensorPrior(GeometryPrior):
    name = "sensor"
    metric_exact = True

    def __init__(self, max_depth: float = 0.0):
        self.max_depth = max_depth

    def describe(self) -> dict:
        return {"prior": "sensor", "max_depth": self.max_depth}

    def predict(self, frames, pairs=()) -> PriorBatch:
        """Each frame's depth as it is (non-finite and, with ``max_depth``, farther depths 0: no confidence),
        back-projected when the system reads the frame (MonoEM-GS reads two or three of a batch's six); a
        frame without depth, or without one valid depth, is refused here, for the whole batch."""
        depths = []
        for f in frames:
            if f.depth is None:
                raise PriorError(f"frame {f.index} has no sensor depth (use a geometry prior for monocular data)")
            d = np.where(np.isfinite(f.depth), f.depth, 0).astype(np.float32)
            if self.max_depth > 0:
                d = np.where(d <= self.max_depth, d, 0).astype(np.float32)
            if not (d > 0).any():
                raise PriorError(f"prior output for frame {f.index} is empty (no confident pixel)")
            depths.append(d)

        def make(k: int) -> PriorFrame:
            f, d = frames[k], depths[k]
            return PriorFrame(f.index, f.camera.backproject_depth(d, np.float32), d, (d > 0).astype(np.float32))

        return PriorBatch(LazyFrames(len(frames), make)).check()
