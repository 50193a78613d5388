"""S3PO-GS (Cheng et al. 2025): monocular outdoor SLAM on a 3DGS map whose scale stays consistent
by construction: every pose comes from 3D points rendered from the map (PnP on prior matches, then
photometric refinement), and every prior pointmap is scale-aligned to the map (patch by patch)
before it adds Gaussians. docs/s3po.md.

The system is three parts over a shared context (``view.py``): the tracker (``tracker.py``), the
keyframe window (``keyframes.py``) and the mapper (``mapper.py``); ``S3POGS`` runs them per frame."""

from __future__ import annotations

import time

import numpy as np
import torch

from slam_core.errors import BlendslamError
from slam_core.s3po.config import S3POConfig
from slam_core.s3po.keyframes import KeyframeWindow
from slam_core.s3po.mapper import Mapper
from slam_core.s3po.tracker import Tracker
from slam_core.s3po.view import Context, MapView
from slam_core.slam.results import FrameResult, FrameStatus


class S3POGS:
    """The SLAMSystem (slam_core.slam.driver): ``initialize([frame0])``, ``step(frame)``, ``finalize()``."""

    def __init__(self, cfg: S3POConfig, camera, prior):
        self.cfg, self.camera, self.prior = cfg, camera, prior
        self.ctx = Context(cfg, camera, np.random.default_rng(cfg.seed))
        torch.manual_seed(cfg.seed)
        self.view = MapView(self.ctx)
        self.kfs = KeyframeWindow(cfg)
        self.tracker = Tracker(self.ctx, self.view)
        self.mapper = Mapper(self.ctx, self.view, self.kfs)

    # the run's record and the map, as the driver and the tests read them
    results = property(lambda self: self.ctx.results, lambda self, v: setattr(self.ctx, "results", v))
    timings = property(lambda self: self.ctx.timings)
    events = property(lambda self: self.ctx.events)
    model = property(lambda self: self.view.model)
    keyframes = property(lambda self: self.kfs.keyframes)
    window = property(lambda self: self.kfs.window)

    def _constant_velocity(self) -> np.ndarray:
        return self.tracker.constant_velocity()

    def initialize(self, frames) -> list[FrameResult]:
        """The map starts from the first frame alone (at its ground-truth pose where it has one, only
        to fix the world frame)."""
        return [self.run_first(frames[0])]

    def run_first(self, frame) -> FrameResult:
        T0 = frame.T_world_cam if frame.T_world_cam is not None else np.eye(4)
        kf = self.mapper.init_map(frame, self.prior, T0)
        self.kfs.start(kf, frame)
        _, _, kf.visible = self.view.geometry(kf.T_world_cam)
        self.model.n_obs[torch.from_numpy(self.model.seen(kf.visible))] += 1
        r = FrameResult(frame.index, T0.copy(), FrameStatus.INIT, True, stats={"gaussians": len(self.model)})
        self.results.append(r)
        return r

    def step(self, frame) -> FrameResult:
        cfg, ctx = self.cfg, self.ctx
        if not self.kfs.keyframes:
            raise BlendslamError("S3PO-GS: step() before initialize() (no map to track against)")
        t0 = time.perf_counter()
        kf = self.kfs.newest
        batch = self.prior.predict([self.kfs.frames[kf.index], frame], pairs=[(0, 1)])
        ctx.tick("prior", t0)
        T, status, stats = self.tracker.track(frame, kf, batch)
        if not np.isfinite(T).all():  # never render from (or store) a non-finite pose
            T, status = self.results[-1].T_world_cam.copy(), FrameStatus.LOST
            ctx.events.append({"frame": frame.index, "event": "non-finite-pose", "fallback": "previous pose"})
        t0 = time.perf_counter()
        d_r, valid_r, vis = self.view.geometry(T)
        is_kf, iou = self.kfs.is_keyframe(T, vis, kf)
        stats["iou"] = iou
        ctx.tick("kf_check", t0)
        if is_kf:
            stats.update(self.mapper.new_keyframe(frame, T, batch, d_r, valid_r))
            first_full = self.kfs.add(frame)
            self.mapper.window_mapping(cfg.map_iters_full if first_full else cfg.map_iters)
            stats["pruned"] = self.mapper.prune()
            T = self.kfs.keyframes[-1].T_world_cam.copy()  # the keyframe's pose may have moved in mapping
            self.kfs.keep_window_frames()
        stats["gaussians"] = len(self.model)
        r = FrameResult(frame.index, T, status, is_kf, stats=stats)
        self.results.append(r)
        return r

    def current_map(self):
        """The 3DGS map as it stands (a live view's snapshot)."""
        return self.model.to_map()

    def finalize(self):
        """Keyframe poses optimised in mapping become the trajectory's; the final colour refinement.
        Returns the map (a GaussianMap)."""
        kf_pose = {kf.index: kf.T_world_cam for kf in self.kfs.keyframes}
        for r in self.results:
            if r.index in kf_pose:
                r.T_world_cam = kf_pose[r.index].copy()
        self.mapper.color_refine()
        return self.model.to_map()
