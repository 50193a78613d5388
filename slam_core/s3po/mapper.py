"""S3PO-GS' mapping: the first frame's map, each keyframe's prior depth scale-aligned patch by patch
and merged by point replacement, window mapping (photometric, geometry and isotropy losses over the
window's keyframes and their poses), pruning, and the final colour refinement."""

from __future__ import annotations

import time

import numpy as np
import torch

from slam_core.s3po import align
from slam_core.s3po.config import PatchScaleParams
from slam_core.s3po.keyframes import Keyframe, KeyframeWindow
from slam_core.s3po.model import TrainableGaussians
from slam_core.s3po.view import Context, MapView, apply_delta, ignored, rgb_tensor


class Mapper:
    def __init__(self, ctx: Context, view: MapView, kfs: KeyframeWindow):
        self.ctx, self.view, self.kfs = ctx, view, kfs
        self.map_iter = 0
        self.patch_params = ctx.cfg.params(PatchScaleParams)

    # ---------------------------------------------------------------- losses and the optimiser step
    def view_loss(self, kf: Keyframe, pose_delta=None, geometry=True):
        cfg = self.ctx.cfg
        rgb, m, target = self.view.low_res(kf)
        out = self.view.render(kf.T_world_cam, grad=True, pose_delta=pose_delta, exposure=kf.exposure,
                               camera=self.view.cam_opt)
        l_rgb = (out.color - rgb).abs()[m].mean()
        loss = cfg.w_rgb * l_rgb
        if geometry and cfg.uses("geometry-loss"):
            dm = target > 0
            if bool(dm.any()):
                # sum_i w_i (z_i - D): the expected depth error weighted by opacity. (Upstream compares
                # sum_i w_i z_i with D, which pushes Gaussians back wherever opacity is below one; with
                # maps this sparse that biased the rendered depth by ~5%, and scale alignment to that
                # depth compounded it keyframe after keyframe.)
                loss = loss + (1 - cfg.w_rgb) * (out.depth - out.alpha * target).abs()[dm].mean()
        return loss, out

    def backward_and_step(self, loss, outs, extra_opt=None):
        model, ctx = self.view.model, self.ctx
        if not bool(torch.isfinite(loss)):
            # a diverged view (a wild pose): skip the step rather than write NaN into the map
            model.opt.zero_grad(set_to_none=True)
            if extra_opt is not None:
                extra_opt.zero_grad(set_to_none=True)
            ctx.events.append({"frame": ctx.results[-1].index + 1 if ctx.results else 0, "event": "non-finite-loss",
                               "action": "step skipped"})
            return
        for o in outs:
            if o.projected is not None:
                o.projected.means2d.retain_grad()
        loss.backward()
        extra = [q for g in extra_opt.param_groups for q in g["params"]] if extra_opt is not None else []
        for prm in [*model.raw.values(), *extra]:  # a degenerate Gaussian's NaN gradient must not reach the map
            if prm.grad is not None:
                torch.nan_to_num_(prm.grad, nan=0.0, posinf=0.0, neginf=0.0)
        for o in outs:
            if o.projected is not None:
                model.accumulate_grad(o.projected, ctx.camera.width, ctx.camera.height, o.index)
        model.step()
        if extra_opt is not None:
            extra_opt.step()
            extra_opt.zero_grad(set_to_none=True)

    # ---------------------------------------------------------------- the first frame
    def init_map(self, frame, prior, T0: np.ndarray) -> Keyframe:
        """The map from the first frame's prediction (conf >= min_conf; the rest of the predicted pixels
        as sky Gaussians), optimised init_iters times against that frame alone; returns its keyframe."""
        cfg, ctx, view = self.ctx.cfg, self.ctx, self.view
        t0 = time.perf_counter()
        batch = prior.predict([frame])
        pf = batch.frames[0]
        t0 = ctx.tick("prior", t0)
        conf_ok = (pf.conf >= cfg.min_conf) & (pf.depth > 0)
        if conf_ok.sum() < 100:
            from slam_core.priors.base import PriorError

            raise PriorError(f"the prior's prediction of the first frame {frame.index} has {int(conf_ok.sum())} "
                             f"confident pixels; cannot initialise")
        med = float(np.median(pf.depth[conf_ok]))
        view.extent = med
        lrs = {"means": cfg.lr_means * med, "scales": cfg.lr_scales, "rotations": cfg.lr_rotations,
               "opacities": cfg.lr_opacity, "colors": cfg.lr_colors}
        view.model = TrainableGaussians(lrs)
        depth = pf.depth.astype(np.float32)
        sky = (pf.conf < cfg.min_conf) & (pf.depth > 0)
        view.insert(frame, depth, conf_ok, 1.0 / cfg.init_downsample, T0, 0)
        view.insert(frame, depth, sky, 1.0 / cfg.new_downsample, T0, 0, far=sky)
        rgb, _ = rgb_tensor(frame)
        kf = Keyframe(frame.index, T0.copy(), rgb, torch.from_numpy(np.where(conf_ok, depth, 0.0)).float(),
                      torch.zeros(2, requires_grad=True), 1.0, med, ignore=ignored(frame))
        opt_exp = torch.optim.Adam([kf.exposure], lr=cfg.refine_lr_exposure)
        for it in range(1, cfg.init_iters + 1):
            loss, out = self.view_loss(kf)
            self.backward_and_step(loss + view.isotropy(), [out], opt_exp)
            if it % cfg.init_densify_every == 0 and it < cfg.init_iters:
                view.densify()
            if it == 500:
                view.model.reset_opacity()
        ctx.tick("init_map", t0)
        return kf

    # ---------------------------------------------------------------- a new keyframe
    def reference_depth(self, kf: Keyframe) -> tuple[np.ndarray, np.ndarray]:
        """The map's depth at a keyframe as scale alignment's reference, and its validity. Default
        (keyframe-target): the depth the map was built to there (its aligned prior, the geometry loss's
        target) rather than the depth it renders: composited depth reads 0.3-0.6% short of the
        Gaussians' surface (front Gaussians take the transmittance first), and aligning to it
        compounds that keyframe after keyframe."""
        if self.ctx.cfg.align_reference == "keyframe-target":
            d = kf.depth_target.numpy().astype(np.float64)
            return d, d > 0
        d, valid, _ = self.view.geometry(kf.T_world_cam, topk=1)
        return d, valid

    def _scale(self, frame, batch, d_r, valid_r, prior_valid, D_p, stats: dict) -> float:
        """The prior batch's scale in map units: patch-based alignment (to the adjacent keyframe's
        reference depth by default), the match-based fallback, else the previous keyframe's scale."""
        cfg, kfs = self.ctx.cfg, self.kfs
        prev_scale = kfs.keyframes[-1].scale
        if cfg.align_reference in ("keyframe", "keyframe-target"):
            # the adjacent keyframe's prediction in the same batch shares the batch's scale; its
            # view is where the map is built and optimised, and no error of the new pose enters
            pk, kf = batch.frames[0], kfs.newest
            d_kf, v_kf = self.reference_depth(kf)
            sa = align.patch_scale(d_kf, pk.depth.astype(np.float64), v_kf & (pk.conf >= cfg.min_conf), self.patch_params)
        else:  # upstream: the new frame's prior depth against the depth rendered at its tracked pose
            sa = align.patch_scale(d_r, D_p, valid_r & prior_valid, self.patch_params)
        s = sa.scale
        if sa.correct_frac < cfg.min_correct_frac:
            # fallback: the map's depth at the previous keyframe vs its prior depth in this batch
            pk = batch.frames[0]
            d_kf, v_kf = self.reference_depth(kfs.keyframes[-1])
            m = batch.matches[(0, 1)]
            s_fb = align.match_scale(d_kf, pk.depth, m.uv_a, v_kf & (pk.conf >= cfg.min_conf))
            s = s_fb if s_fb is not None else prev_scale
            self.ctx.events.append({"frame": frame.index, "event": "scale-fallback", "scale": float(s),
                                    "source": "matches" if s_fb is not None else "previous-keyframe"})
        stats.update(scale=float(s), align_iters=sa.iterations, correct_frac=sa.correct_frac, patches=sa.patches_kept)
        return s

    def new_keyframe(self, frame, T, batch, d_r, valid_r) -> dict:
        """Scale-align the prior depth, build the hybrid pointmap, insert Gaussians, add the keyframe."""
        cfg, ctx, view, kfs = self.ctx.cfg, self.ctx, self.view, self.kfs
        t0 = time.perf_counter()
        pf = batch.frames[1]
        D_p = pf.depth.astype(np.float64)
        prior_valid = (pf.conf >= cfg.min_conf) & (D_p > 0)
        stats: dict = {}
        if cfg.uses("scale-alignment"):
            s = self._scale(frame, batch, d_r, valid_r, prior_valid, D_p, stats)
        else:
            s = 1.0
            stats.update(scale=1.0)
        Dps = (s * D_p).astype(np.float32)
        t0 = ctx.tick("map_align", t0)
        if cfg.uses("point-replacement"):
            hybrid, replaced = align.point_replacement(d_r, Dps, valid_r, prior_valid, cfg.replace_rel)
        else:
            hybrid, replaced = np.where(prior_valid, Dps, 0).astype(np.float32), prior_valid.copy()
        kf_id = len(kfs)
        base = hybrid > 0
        # upstream samples 1/64 of the hybrid pointmap; denser where the prior replaced the map (new or
        # wrongly mapped surface), so a CPU budget of few iterations still resolves detail there
        prob = np.where(replaced, 1.0 / cfg.new_replaced_downsample, 1.0 / cfg.new_downsample)
        n_new = view.insert(frame, hybrid, base, prob, T, kf_id)
        sky = (pf.conf < cfg.min_conf) & (D_p > 0) & ~valid_r
        n_sky = view.insert(frame, Dps, sky, np.full(sky.shape, 1.0 / cfg.new_downsample), T, kf_id, far=sky)
        stats.update(replaced=float(replaced.mean()), new_gaussians=n_new + n_sky)
        rgb, _ = rgb_tensor(frame)
        target = torch.from_numpy(np.where(prior_valid, Dps, 0.0)).float()
        med = float(np.median(hybrid[base])) if base.any() else kfs.keyframes[-1].median_depth
        kf = Keyframe(frame.index, T.copy(), rgb, target, torch.zeros(2), s, med, ignore=ignored(frame))
        _, _, kf.visible = view.geometry(T)
        kfs.keyframes.append(kf)
        ctx.tick("map_insert", t0)
        return stats

    # ---------------------------------------------------------------- window mapping
    def window_mapping(self, iters: int):
        cfg, ctx, kfs = self.ctx.cfg, self.ctx, self.kfs
        t0 = time.perf_counter()
        win = list(kfs.window)
        n_poses = cfg.naive_pose_window if cfg.baseline == "naive" else cfg.pose_window
        pose_kfs = [p for p in win[:n_poses] if p != 0]
        deltas = {p: torch.zeros(6, requires_grad=True) for p in pose_kfs}
        for p in win:
            kfs.keyframes[p].exposure = kfs.keyframes[p].exposure.detach().requires_grad_(True)
        groups = [{"params": [d], "lr": 0.5 * cfg.refine_lr_trans} for d in deltas.values()]
        groups.append({"params": [kfs.keyframes[p].exposure for p in win], "lr": cfg.refine_lr_exposure})
        extra = torch.optim.Adam(groups)
        past = [i for i in range(len(kfs)) if i not in win]
        lr_scale = torch.tensor([1.0] * 3 + [cfg.refine_lr_rot / cfg.refine_lr_trans] * 3)
        for _ in range(iters):
            views = [win[0]]
            others = [p for p in win[1:]] + list(ctx.rng.choice(past, size=min(2, len(past)), replace=False)) if (
                past) else [p for p in win[1:]]
            if others and cfg.map_views > 1:
                views += list(ctx.rng.choice(others, size=min(cfg.map_views - 1, len(others)), replace=False))
            loss, outs = 0.0, []
            for p in views:
                d = deltas.get(p)
                l, o = self.view_loss(kfs.keyframes[p], None if d is None else d * lr_scale)
                loss = loss + l
                outs.append(o)
            loss = loss / len(views) + self.view.isotropy()
            self.backward_and_step(loss, outs, extra)
            self.map_iter += 1
            if self.map_iter % cfg.densify_every == 0:
                self.view.densify()
        for p, d in deltas.items():
            kf = kfs.keyframes[p]
            T_new = apply_delta(kf.T_world_cam, d * lr_scale)
            if np.isfinite(T_new).all():
                kf.T_world_cam = T_new
        for p in win:
            kfs.keyframes[p].exposure = kfs.keyframes[p].exposure.detach()
        ctx.tick("map_optimize", t0)

    def prune(self) -> int:
        """Gaussians born in the newest 3 keyframes that at most ``prune_min_views`` window keyframes see go,
        as do transparent ones (visibility re-rendered for every window keyframe)."""
        cfg, kfs, model = self.ctx.cfg, self.kfs, self.view.model
        t0 = time.perf_counter()
        counts = np.zeros(len(model), np.int64)
        for p in kfs.window:
            kf = kfs.keyframes[p]
            _, _, kf.visible = self.view.geometry(kf.T_world_cam, camera=self.view.cam_track)  # visibility only
            counts += model.seen(kf.visible)
        model.n_obs = torch.from_numpy(counts)
        newest = {len(kfs) - 1 - k for k in range(3)}
        young = np.isin(model.kf_birth.numpy(), list(newest))
        drop = (young & (counts <= cfg.prune_min_views) & ~model.far.numpy()) | (
            model.opacities.detach().numpy() < cfg.prune_min_opacity)
        n = model.remove(torch.from_numpy(drop)) if len(kfs.window) >= 3 else 0
        self.ctx.tick("map_prune", t0)
        return n

    def color_refine(self) -> None:
        """(1 - lambda_dssim) L1 + lambda_dssim (1 - SSIM) over random keyframes at their poses (poses fixed),
        color_refine_iters times (MonoGS's color_refinement), with fresh Adam moments: the mapping's, built up
        under the depth and isotropy losses and from young Gaussians' large gradients, would shrink these few
        steps (upstream runs 26,000 of them, where that does not matter; here 100: held-out PSNR +1.1 dB on a
        200-frame drive)."""
        from slam_core.s3po.losses import photometric_loss

        cfg, kfs = self.ctx.cfg, self.kfs
        t0 = time.perf_counter()
        self.view.model.restart_optimizer()
        for _ in range(cfg.color_refine_iters):
            kf = kfs.keyframes[int(self.ctx.rng.integers(len(kfs)))]
            out = self.view.render(kf.T_world_cam, grad=True, exposure=kf.exposure)
            loss = photometric_loss(out.color, kf.rgb, cfg.lambda_dssim, None if kf.ignore is None else ~kf.ignore)
            loss.backward()
            self.view.model.step()
        self.ctx.tick("color_refine", t0)
