"""The geometry-prior interface: what MapAnything / MASt3R provide to the SLAM systems.

``prior.predict(frames, pairs)`` takes a batch of frames (by convention ``frames[0]`` is the anchor,
then buffered frames, the current frame last) and returns for every frame a pointmap in its own
camera frame, depth, confidence and, when the prior estimates them, its poses relative to the
anchor; for each requested pair ``(a, b)`` (indices into the batch), pixel matches with confidence.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from slam_core.errors import BlendslamError


class PriorError(BlendslamError):
    """A prior cannot run (missing package / checkpoint / input) or produced nothing usable."""


@dataclass
class PriorFrame:
    index: int                        # the frame's index in its sequence
    pts_cam: np.ndarray               # [H, W, 3] float32 points in this frame's camera (OpenCV axes)
    depth: np.ndarray                 # [H, W] float32 planar depth (= pts_cam[..., 2]); 0 = no prediction
    conf: np.ndarray                  # [H, W] float32 in [0, 1]; 0 = no prediction
    T_anchor_cam: np.ndarray | None = None  # [4, 4] the prior's own pose of this frame in the anchor frame


@dataclass
class Matches:
    uv_a: np.ndarray   # [M, 2] pixels in frame a (OpenCV pixel centres)
    uv_b: np.ndarray   # [M, 2] pixels in frame b
    conf: np.ndarray   # [M] in [0, 1]


def check_frame(f: PriorFrame) -> PriorFrame:
    """A prediction with non-finite values or no confident pixel is a PriorError, never silently used."""
    if not (np.isfinite(f.depth).all() and np.isfinite(f.pts_cam).all()):
        raise PriorError(f"prior output for frame {f.index} has non-finite values")
    if not (f.conf > 0).any():
        raise PriorError(f"prior output for frame {f.index} is empty (no confident pixel)")
    return f


class LazyFrames(Sequence):
    """A batch's predictions made (and checked) on first access: a prior whose frames are independent (the
    simulated one) computes only those a system reads - MonoEM-GS reads three of its six (the anchor and
    the last two)."""

    def __init__(self, n: int, make):
        self._n, self._make, self._done = n, make, {}

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, k):
        if isinstance(k, slice):
            return [self[i] for i in range(*k.indices(self._n))]
        i = k + self._n if k < 0 else k
        if not 0 <= i < self._n:
            raise IndexError(f"prediction {k} of a batch of {self._n}")
        if i not in self._done:
            self._done[i] = check_frame(self._make(i))
        return self._done[i]


@dataclass
class PriorBatch:
    frames: list[PriorFrame] | LazyFrames
    matches: dict[tuple[int, int], Matches] = field(default_factory=dict)

    def check(self) -> "PriorBatch":
        """Every prediction checked (:func:`check_frame`); lazy ones are checked when they are made."""
        if not isinstance(self.frames, LazyFrames):
            for f in self.frames:
                check_frame(f)
        return self


class GeometryPrior:
    name = "prior"
    provides_poses = False
    provides_matches = False
    metric_exact = False  # its depth is metric as measured (a depth sensor): a system may hold the scale at 1

    def predict(self, frames, pairs=()) -> PriorBatch:  # pragma: no cover - interface
        raise NotImplementedError

