"""``precomputed``: prior outputs on disk, one file per frame (docs/priors.md), so a foundation
model run elsewhere (on a GPU machine) feeds blendslam here.

Folder layout::

    PRIOR/prior.json                 {"format": "blendslam-prior", "version": 1, "width", "height",
                                      "source": {...what made it...}, "frames": [indices]}
    PRIOR/frames/NNNNNN.npz          depth [H, W] f32, conf [H, W] f32, pts_cam [H, W, 3] f32,
                                     optional T_world_cam [4, 4] f64 (the prior's own poses, any frame)
    PRIOR/matches/AAAAAA_BBBBBB.npz  uv_a [M, 2] f32, uv_b [M, 2] f32, conf [M] f32
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from slam_core.geometry.poses import inverse_general
from slam_core.io.atomic import atomic_path, write_json_atomic
from slam_core.priors.base import GeometryPrior, Matches, PriorBatch, PriorError, PriorFrame

FORMAT = "blendslam-prior"


class PrecomputedWriter:
    def __init__(self, root, width: int, height: int, source: dict):
        self.root = Path(root)
        (self.root / "frames").mkdir(parents=True, exist_ok=True)
        (self.root / "matches").mkdir(exist_ok=True)
        self.meta = {"format": FORMAT, "version": 1, "width": width, "height": height, "source": source, "frames": []}

    def add_frame(self, f: PriorFrame, T_world_cam: np.ndarray | None) -> None:
        arrays = {"depth": f.depth.astype(np.float32), "conf": f.conf.astype(np.float32),
                  "pts_cam": f.pts_cam.astype(np.float32)}
        if T_world_cam is not None:
            arrays["T_world_cam"] = np.asarray(T_world_cam, np.float64)
        with atomic_path(self.root / "frames" / f"{f.index:06d}.npz") as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, **arrays)
        if f.index not in self.meta["frames"]:
            self.meta["frames"].append(f.index)

    def add_matches(self, ia: int, ib: int, m: Matches) -> None:
        with atomic_path(self.root / "matches" / f"{ia:06d}_{ib:06d}.npz") as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, uv_a=m.uv_a, uv_b=m.uv_b, conf=m.conf)

    def close(self) -> None:
        self.meta["frames"].sort()
        write_json_atomic(self.root / "prior.json", self.meta)


class PrecomputedPrior(GeometryPrior):
    name = "precomputed"

    def __init__(self, root):
        self.root = Path(root)
        meta_p = self.root / "prior.json"
        if not meta_p.is_file():
            raise PriorError(f"{meta_p}: missing (not a precomputed prior folder)")
        try:
            self.meta = json.loads(meta_p.read_text())
        except json.JSONDecodeError as e:
            raise PriorError(f"{meta_p}: not valid JSON ({e.msg})") from None
        if self.meta.get("format") != FORMAT:
            raise PriorError(f"{meta_p}: not a blendslam prior (format={self.meta.get('format')!r})")
        self.provides_poses = True
        self.provides_matches = any((self.root / "matches").glob("*.npz"))

    def describe(self) -> dict:
        return {"prior": "precomputed", "path": str(self.root), "source": self.meta.get("source")}

    def load_frame(self, index: int) -> tuple[PriorFrame, np.ndarray | None]:
        p = self.root / "frames" / f"{index:06d}.npz"
        if not p.is_file():
            raise PriorError(f"{p}: no precomputed prior for frame {index}")
        try:
            z = np.load(p)
            depth, conf, pts = z["depth"], z["conf"], z["pts_cam"]
            T = z["T_world_cam"] if "T_world_cam" in z.files else None
        except Exception as e:
            raise PriorError(f"{p}: unreadable prior file ({e})") from None
        hw = (self.meta["height"], self.meta["width"])
        if depth.shape != hw or conf.shape != hw or pts.shape != (*hw, 3):
            raise PriorError(f"{p}: arrays do not match the prior's {hw[1]}x{hw[0]} size")
        return PriorFrame(index, pts, depth, conf), T

    def predict(self, frames, pairs=()) -> PriorBatch:
        loaded = [self.load_frame(f.index) for f in frames]
        T0 = loaded[0][1]
        out = []
        for pf, T in loaded:
            pf.T_anchor_cam = (inverse_general(T0) @ T) if (T is not None and T0 is not None) else None
            out.append(pf)
        matches = {}
        for a, b in pairs:
            ia, ib = frames[a].index, frames[b].index
            p = self.root / "matches" / f"{ia:06d}_{ib:06d}.npz"
            if p.is_file():
                z = np.load(p)
                matches[(a, b)] = Matches(z["uv_a"], z["uv_b"], z["conf"])
        return PriorBatch(out, matches).check()
