"""What S3PO-GS' tracker, keyframe window and mapper share: the run's context (config, camera,
random generator, timings, events, results) and the map's view (the trainable Gaussians and how they
render at the input, tracking and optimisation resolutions), with the image helpers they use."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from slam_core.geometry.lie import se3_exp
from slam_core.geometry.poses import inverse, rigidify, transform_points
from slam_core.s3po.config import S3POConfig
from slam_core.s3po.model import TrainableGaussians, knn_scales


def apply_delta(T_world_cam: np.ndarray, delta: torch.Tensor) -> np.ndarray:
    """T_cam_world <- Exp(delta) @ T_cam_world (the rasterizer's left perturbation), kept rigid (the
    closed-form inverse relies on R^T = R^-1: without ``rigidify`` the constant-velocity chain of a
    tracker that keeps failing amplified round-off ~2.4x per frame until the poses overflowed)."""
    E = se3_exp(delta.detach().double()).numpy()
    return rigidify(inverse(E @ inverse(T_world_cam)))


def rgb_tensor(frame, size=None) -> tuple[torch.Tensor, torch.Tensor]:
    """A frame's RGB in [0, 1] (resized to ``size`` = (w, h) if given) and upstream's rgb boundary mask,
    less the pixels the run must not use (:func:`ignored`)."""
    rgb = torch.from_numpy(frame.rgb.astype(np.float32) / 255.0)
    size = size or (rgb.shape[1], rgb.shape[0])
    rgb, mask = rgb_tensor_from(rgb, size)
    ig = ignored(frame)
    return rgb, mask if ig is None else mask & ~resize_mask(ig, size)


def ignored(frame) -> torch.Tensor | None:
    """The pixels of a frame no loss may use ([H, W] bool: ``frame.extras["ignore"]``, the oracle mask of
    moving objects, slam_core.slam.masking), or None."""
    ig = frame.extras.get("ignore") if getattr(frame, "extras", None) else None
    return None if ig is None else torch.from_numpy(np.asarray(ig, bool))


def resize_mask(m: torch.Tensor, size) -> torch.Tensor:
    """A bool mask at ``size``: a target pixel is set where any source pixel under it is."""
    import cv2

    if (size[0], size[1]) == (m.shape[1], m.shape[0]):
        return m
    return torch.from_numpy(cv2.resize(m.numpy().astype(np.float32), size, interpolation=cv2.INTER_AREA) > 0)


def rgb_tensor_from(rgb: torch.Tensor, size) -> tuple[torch.Tensor, torch.Tensor]:
    import cv2

    if (size[0], size[1]) != (rgb.shape[1], rgb.shape[0]):
        rgb = torch.from_numpy(cv2.resize(rgb.numpy(), size, interpolation=cv2.INTER_AREA))
    return rgb, rgb.sum(-1) > 0.01


def resize_depth(d: torch.Tensor, size) -> torch.Tensor:
    """Area-average a depth map (0 = invalid) to ``size``; a target pixel is valid only where every
    source pixel is (nearest-neighbour resampling would shift the depth by half a source pixel)."""
    import cv2

    if (size[0], size[1]) == (d.shape[1], d.shape[0]):
        return d
    a = d.numpy().astype(np.float32)
    valid = cv2.resize((a > 0).astype(np.float32), size, interpolation=cv2.INTER_AREA)
    avg = cv2.resize(a, size, interpolation=cv2.INTER_AREA)
    return torch.from_numpy(np.where(valid > 0.999, avg, 0.0).astype(np.float32))


@dataclass
class Context:
    """The run's shared state: every part reads the config and camera, draws from the one generator,
    adds to the stage timings and the event log, and reads the results so far."""
    cfg: S3POConfig
    camera: object
    rng: np.random.Generator
    timings: dict = field(default_factory=dict)
    events: list = field(default_factory=list)   # tracking failures and recoveries, for the log
    results: list = field(default_factory=list)  # FrameResult per processed frame

    def tick(self, name: str, t0: float) -> float:
        self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - t0
        return time.perf_counter()

    def scaled_camera(self, f: float):
        w, h = max(8, round(self.camera.width * f)), max(8, round(self.camera.height * f))
        return self.camera.resized(w, h) if (w, h) != (self.camera.width, self.camera.height) else self.camera


class MapView:
    """The trainable Gaussians and their renders: colour / depth at a pose (any of the three
    resolutions), the solid surface and covisibility, and new Gaussians lifted from a depth map."""

    def __init__(self, ctx: Context):
        self.ctx, cfg = ctx, ctx.cfg
        self.model: TrainableGaussians | None = None
        self.bg = torch.tensor(cfg.render_background, dtype=torch.float32)
        # optimisation (mapping) renders at map_scale, photometric tracking at track_scale x the input
        self.cam_opt = ctx.scaled_camera(cfg.map_scale)
        self.opt_size = (self.cam_opt.width, self.cam_opt.height)
        self.cam_track = ctx.scaled_camera(cfg.track_scale)
        self.track_size = (self.cam_track.width, self.cam_track.height)
        self.extent = 1.0

    def render(self, T_world_cam, grad=False, topk=0, pose_delta=None, exposure=None, camera=None, map_grad=True):
        """``grad``: differentiable; ``map_grad=False``: to the pose delta and the exposure only (tracking: the
        map's gradients must not pile up into the next mapping step, and are not computed)."""
        T = torch.from_numpy(np.asarray(T_world_cam)).float()
        with torch.set_grad_enabled(grad):
            return self.model.render(camera or self.ctx.camera, T, pose_delta=pose_delta, exposure=exposure,
                                     background=self.bg, topk=topk, detach=not map_grad)

    def geometry(self, T_world_cam, topk: int = 4, camera=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The map's surface seen from a pose, without the sky Gaussians (they would bleed their depth
        into the pixels along the skyline): mean depth [H, W], validity (opacity > solid_alpha), and
        the uids of the Gaussians that contribute (covisibility)."""
        solid = ~self.model.far
        T = torch.from_numpy(np.asarray(T_world_cam)).float()
        with torch.no_grad():
            out = self.model.render(camera or self.ctx.camera, T, subset=solid, topk=topk)
        ids = out.topk_ids
        vis = torch.unique(ids[ids >= 0])
        valid = out.alpha.numpy() > self.ctx.cfg.solid_alpha
        return out.mean_depth().numpy(), valid, self.model.uid[solid][vis].numpy()

    def low_res(self, kf):
        """A keyframe's (rgb, rgb_mask, depth_target) at the optimisation resolution (cached on it)."""
        if kf.lo is None:
            rgb, mask = rgb_tensor_from(kf.rgb, self.opt_size)
            if kf.ignore is not None:
                mask = mask & ~resize_mask(kf.ignore, self.opt_size)
            kf.lo = (rgb, mask, resize_depth(kf.depth_target, self.opt_size))
        return kf.lo

    def insert(self, frame, depth, valid, prob, T_world_cam, kf, far=None) -> int:
        """New Gaussians at a random subset (probability ``prob`` [H, W]) of the valid pixels of a depth map."""
        cfg = self.ctx.cfg
        pick = valid & (self.ctx.rng.random(valid.shape) < prob)
        v, u = np.nonzero(pick)
        if len(u) == 0:
            return 0
        uv = np.stack([u, v], 1).astype(np.float64)
        P = transform_points(T_world_cam, self.ctx.camera.unproject(uv, depth[v, u].astype(np.float64)))
        s = np.minimum(knn_scales(P, cfg.point_size), 0.05 * depth[v, u])
        cap = None
        if far is not None and cfg.sky_scale_cap > 0:  # a sky Gaussian stays within its share of the view it came from
            cap = np.where(far[v, u], cfg.sky_scale_cap * depth[v, u], np.inf)
        self.model.add(P, s, frame.rgb[v, u].astype(np.float32) / 255.0, cfg.init_opacity, kf,
                       far=None if far is None else far[v, u], max_scale=cap)
        return len(u)

    def densify(self) -> None:
        cfg = self.ctx.cfg
        self.model.densify_and_prune(cfg.densify_grad, self.extent, cfg.prune_min_opacity)

    def isotropy(self):
        s = self.model.scales
        return self.ctx.cfg.w_iso * (s - s.mean(-1, keepdim=True)).abs().mean()
