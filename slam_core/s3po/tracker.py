"""S3PO-GS' tracking: each pose from PnP on the prior's matches lifted to 3D with the map's depth at
the window's newest keyframe, then refined photometrically; the naive baseline refines from the
constant-velocity guess alone (MonoGS)."""

from __future__ import annotations

import time

import numpy as np
import torch

from slam_core.geometry.poses import constant_velocity, inverse
from slam_core.registration import pnp_ransac
from slam_core.s3po import align
from slam_core.s3po.keyframes import Keyframe
from slam_core.s3po.view import Context, MapView, apply_delta, rgb_tensor
from slam_core.slam.results import FrameStatus


class Tracker:
    def __init__(self, ctx: Context, view: MapView):
        self.ctx, self.view = ctx, view

    def constant_velocity(self) -> np.ndarray:
        res = self.ctx.results
        if len(res) >= 2:
            return constant_velocity(res[-2].T_world_cam, res[-1].T_world_cam)
        return res[-1].T_world_cam.copy()

    def refine(self, T_init: np.ndarray, iters: int, rgb, rgb_mask, edge) -> tuple[np.ndarray, torch.Tensor, dict]:
        """Photometric refinement of a pose and an affine exposure: Adam on the left pose delta,
        loss = mean(opacity * |exp(a) I + b - I_obs| * rgb_mask * edge_mask)."""
        cfg = self.ctx.cfg
        delta = torch.zeros(6, requires_grad=True)
        expo = torch.zeros(2, requires_grad=True)
        opt = torch.optim.Adam([{"params": [delta], "lr": 1.0},
                                {"params": [expo], "lr": cfg.refine_lr_exposure}])
        lr_vec = torch.tensor([cfg.refine_lr_trans] * 3 + [cfg.refine_lr_rot] * 3)
        T = T_init.copy()
        mask = (rgb_mask & edge).float()
        losses = []
        for _ in range(iters):
            out = self.view.render(T, grad=True, pose_delta=delta * lr_vec, exposure=expo, camera=self.view.cam_track,
                                   map_grad=False)
            loss = (out.alpha.detach()[..., None] * (out.color - rgb).abs() * mask[..., None]).sum() / mask.sum().clamp(min=1)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            losses.append(float(loss.detach()))
            with torch.no_grad():
                tau = delta * lr_vec
            T_next = apply_delta(T, tau)
            if not np.isfinite(T_next).all():  # diverged: keep the last finite pose, the caller reverts
                losses.append(float("inf"))
                break
            T = T_next
            with torch.no_grad():
                delta.zero_()
            if float(tau.norm()) < cfg.refine_converged:
                break
        return T, expo.detach(), {"refine_iters": len(losses), "photo_loss": losses[-1] if losses else float("nan"),
                                  "photo_loss0": losses[0] if losses else float("nan")}

    def _pnp(self, frame, kf: Keyframe, batch, T_cv, stats: dict, t0: float):
        """PnP on the prior's matches lifted with the map's depth at ``kf`` (its holes filled with the
        keyframe's aligned prior depth by default); constant velocity where it fails. Returns the pose,
        its status and the time the PnP stage ended."""
        cfg, ctx = self.ctx.cfg, self.ctx
        d_kf, valid_kf, _ = self.view.geometry(kf.T_world_cam, topk=1)
        m = batch.matches[(0, 1)]
        keep = m.conf >= cfg.match_min_conf
        Pw = uv = None
        if cfg.lift_depth == "render":
            Pw, uv = align.lift_matches(m.uv_a[keep], m.uv_b[keep], d_kf, valid_kf, ctx.camera, kf.T_world_cam)
        if Pw is None or len(Pw) < 2 * cfg.pnp_min_inliers:
            # hybrid (default), or the map renders too little solid surface here (a young or sparse
            # map): where it has none, lift with the keyframe's prior depth as aligned to the map's scale
            if Pw is not None:
                stats["lifted_from_prior"] = True   # render-only lifting fell back
            target = kf.depth_target.numpy()
            d_mix = np.where(valid_kf, d_kf, target)
            Pw, uv = align.lift_matches(m.uv_a[keep], m.uv_b[keep], d_mix, valid_kf | (target > 0), ctx.camera,
                                        kf.T_world_cam)
        t0 = ctx.tick("track_render", t0)
        res = pnp_ransac(Pw, uv, ctx.camera, cfg.pnp_reproj_px, cfg.pnp_iterations, cfg.pnp_min_inliers)
        t0 = ctx.tick("track_pnp", t0)
        stats.update(matches=int(keep.sum()), lifted=len(Pw), inliers=len(res.inliers))
        if res.ok:
            return inverse(res.T_cam_world), FrameStatus.TRACKED, t0
        ctx.events.append({"frame": frame.index, "event": "pnp-failed", "inliers": len(res.inliers),
                           "fallback": "constant-velocity"})
        return T_cv, FrameStatus.PNP_FAILED, t0

    def track(self, frame, kf: Keyframe, batch) -> tuple[np.ndarray, FrameStatus, dict]:
        cfg, ctx = self.ctx.cfg, self.ctx
        t0 = time.perf_counter()
        stats: dict = {}
        T_cv = self.constant_velocity()
        status = FrameStatus.TRACKED
        if cfg.uses("pnp"):
            T, status, t0 = self._pnp(frame, kf, batch, T_cv, stats, t0)
            iters = cfg.refine_iters if cfg.uses("pose-refinement") else 0
        else:  # naive baseline: MonoGS photometric tracking from the constant-velocity guess
            T = T_cv
            iters = cfg.naive_track_iters
        if iters:
            rgb, rgb_mask = rgb_tensor(frame, self.view.track_size)
            edge = torch.from_numpy(align.edge_mask(rgb.numpy().mean(-1), cfg.grad_mask_factor))
            T_ref, expo, rs = self.refine(T, iters, rgb, rgb_mask, edge)
            stats.update(rs)
            step = np.linalg.norm(T_ref[:3, 3] - T[:3, 3])
            diverged = not np.isfinite(T_ref).all() or step > cfg.max_refine_step * kf.median_depth or (
                rs["photo_loss"] > 1.5 * rs["photo_loss0"])
            if diverged:
                ctx.events.append({"frame": frame.index, "event": "refinement-diverged", "step_m": float(step),
                                   "fallback": "pnp" if cfg.uses("pnp") and status == FrameStatus.TRACKED else
                                   "constant-velocity"})
                stats["refine_reverted"] = True
            else:
                T = T_ref
            ctx.tick("track_refine", t0)
        return T, status, stats
