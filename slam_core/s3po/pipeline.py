"""S3PO-GS (Cheng et al. 2025): monocular outdoor SLAM on a 3DGS map whose scale stays consistent
by construction: every pose comes from 3D points rendered from the map (PnP on prior matches, then
photometric refinement), and every prior pointmap is scale-aligned to the map (patch by patch)
before it adds Gaussians. docs/s3po.md."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from slam_core.geometry.lie import se3_exp
from slam_core.geometry.poses import constant_velocity, inverse, rigidify, transform_points
from slam_core.registration import pnp_ransac
from slam_core.s3po import align
from slam_core.s3po.config import S3POConfig
from slam_core.s3po.model import TrainableGaussians, knn_scales
from slam_core.slam.results import FrameResult, FrameStatus


def _apply_delta(T_world_cam: np.ndarray, delta: torch.Tensor) -> np.ndarray:
    """T_cam_world <- Exp(delta) @ T_cam_world (the rasterizer's left perturbation), kept rigid (the
    closed-form inverse relies on R^T = R^-1: without ``rigidify`` the constant-velocity chain of a
    tracker that keeps failing amplified round-off ~2.4x per frame until the poses overflowed)."""
    E = se3_exp(delta.detach().double()).numpy()
    return rigidify(inverse(E @ inverse(T_world_cam)))


@dataclass
class Keyframe:
    index: int
    T_world_cam: np.ndarray
    rgb: torch.Tensor                 # [H, W, 3] in [0, 1]
    depth_target: torch.Tensor        # [H, W] aligned prior depth; 0 = none
    exposure: torch.Tensor            # [2] (a, b)
    scale: float = 1.0
    median_depth: float = 1.0
    visible: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # uids of Gaussians it sees
    lo: tuple | None = None           # (rgb, rgb_mask, depth_target) at the optimisation resolution


def _rgb_tensor(frame, size=None) -> tuple[torch.Tensor, torch.Tensor]:
    """A frame's RGB in [0, 1] (resized to ``size`` = (w, h) if given) and upstream's rgb boundary mask."""
    rgb = torch.from_numpy(frame.rgb.astype(np.float32) / 255.0)
    return _rgb_tensor_from(rgb, size or (rgb.shape[1], rgb.shape[0]))


def _rgb_tensor_from(rgb: torch.Tensor, size) -> tuple[torch.Tensor, torch.Tensor]:
    import cv2

    if (size[0], size[1]) != (rgb.shape[1], rgb.shape[0]):
        rgb = torch.from_numpy(cv2.resize(rgb.numpy(), size, interpolation=cv2.INTER_AREA))
    return rgb, rgb.sum(-1) > 0.01


def _resize_depth(d: torch.Tensor, size) -> torch.Tensor:
    """Area-average a depth map (0 = invalid) to ``size``; a target pixel is valid only where every
    source pixel is (nearest-neighbour resampling would shift the depth by half a source pixel)."""
    import cv2

    if (size[0], size[1]) == (d.shape[1], d.shape[0]):
        return d
    a = d.numpy().astype(np.float32)
    valid = cv2.resize((a > 0).astype(np.float32), size, interpolation=cv2.INTER_AREA)
    avg = cv2.resize(a, size, interpolation=cv2.INTER_AREA)
    return torch.from_numpy(np.where(valid > 0.999, avg, 0.0).astype(np.float32))


class S3POGS:
    def __init__(self, cfg: S3POConfig, camera, prior):
        self.cfg, self.camera, self.prior = cfg, camera, prior
        self.rng = np.random.default_rng(cfg.seed)
        torch.manual_seed(cfg.seed)
        self.model: TrainableGaussians | None = None
        self.keyframes: list[Keyframe] = []   # every keyframe, oldest first
        self.window: list[int] = []           # positions in self.keyframes, newest first
        self.results: list[FrameResult] = []
        self.timings: dict[str, float] = {}
        self.events: list[dict] = []          # tracking failures and recoveries, for the log
        self._window_filled = False
        self._map_iter = 0
        self._kf_frames: dict = {}            # frame index -> frame, for the window keyframes (prior batches)
        self.bg = torch.tensor(cfg.render_background, dtype=torch.float32)
        # optimisation (tracking refinement, mapping) renders at opt_scale x the input resolution
        self.cam_opt = self._scaled_camera(cfg.map_scale)
        self.opt_size = (self.cam_opt.width, self.cam_opt.height)
        self.cam_track = self._scaled_camera(cfg.track_scale)
        self.track_size = (self.cam_track.width, self.cam_track.height)
        self.extent = 1.0

    # ---------------------------------------------------------------- small utilities
    def _scaled_camera(self, f: float):
        w, h = max(8, round(self.camera.width * f)), max(8, round(self.camera.height * f))
        return self.camera.resized(w, h) if (w, h) != (self.camera.width, self.camera.height) else self.camera

    def _tick(self, name, t0):
        self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - t0
        return time.perf_counter()

    def _densify(self):
        self.model.densify_and_prune(self.cfg.densify_grad, self.extent, self.cfg.prune_min_opacity)

    def _render(self, T_world_cam, grad=False, topk=0, pose_delta=None, exposure=None, camera=None):
        T = torch.from_numpy(np.asarray(T_world_cam)).float()
        with torch.set_grad_enabled(grad):
            return self.model.render(camera or self.camera, T, pose_delta=pose_delta, exposure=exposure,
                                     background=self.bg, topk=topk)

    def _lo(self, kf: Keyframe):
        if kf.lo is None:
            rgb, mask = _rgb_tensor_from(kf.rgb, self.opt_size)
            kf.lo = (rgb, mask, _resize_depth(kf.depth_target, self.opt_size))
        return kf.lo

    def _geometry(self, T_world_cam, topk: int = 4, camera=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The map's surface seen from a pose, without the sky Gaussians (they would bleed their depth
        into the pixels along the skyline): mean depth [H, W], validity (opacity > 0.5), and the uids
        of the Gaussians that contribute (covisibility)."""
        solid = ~self.model.far
        T = torch.from_numpy(np.asarray(T_world_cam)).float()
        with torch.no_grad():
            out = self.model.render(camera or self.camera, T, subset=solid, topk=topk)
        ids = out.topk_ids
        vis = torch.unique(ids[ids >= 0])
        valid = out.alpha.numpy() > self.cfg.solid_alpha
        return out.mean_depth().numpy(), valid, self.model.uid[solid][vis].numpy()

    def _pixels_to_world(self, depth, uv, T_world_cam):
        return transform_points(T_world_cam, self.camera.unproject(uv, depth))

    def _insert(self, frame, depth, valid, prob, T_world_cam, kf, far=None):
        """New Gaussians at a random subset (probability ``prob`` [H, W]) of the valid pixels of a depth map."""
        pick = valid & (self.rng.random(valid.shape) < prob)
        v, u = np.nonzero(pick)
        if len(u) == 0:
            return 0
        uv = np.stack([u, v], 1).astype(np.float64)
        P = self._pixels_to_world(depth[v, u].astype(np.float64), uv, T_world_cam)
        s = np.minimum(knn_scales(P, self.cfg.point_size), 0.05 * depth[v, u])
        self.model.add(P, s, frame.rgb[v, u].astype(np.float32) / 255.0, self.cfg.init_opacity, kf,
                       far=None if far is None else far[v, u])
        return len(u)

    # ---------------------------------------------------------------- losses
    def _view_loss(self, kf: Keyframe, pose_delta=None, geometry=True):
        cfg = self.cfg
        rgb, m, target = self._lo(kf)
        out = self._render(kf.T_world_cam, grad=True, pose_delta=pose_delta, exposure=kf.exposure, camera=self.cam_opt)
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

    def _isotropy(self):
        s = self.model.scales()
        return self.cfg.w_iso * (s - s.mean(-1, keepdim=True)).abs().mean()

    def _backward_and_step(self, loss, outs, extra_opt=None):
        if not bool(torch.isfinite(loss)):
            # a diverged view (a wild pose): skip the step rather than write NaN into the map
            self.model.opt.zero_grad(set_to_none=True)
            if extra_opt is not None:
                extra_opt.zero_grad(set_to_none=True)
            self.events.append({"frame": self.results[-1].index + 1 if self.results else 0, "event": "non-finite-loss",
                                "action": "step skipped"})
            return
        for o in outs:
            if o.projected is not None:
                o.projected.means2d.retain_grad()
        loss.backward()
        extra = [q for g in extra_opt.param_groups for q in g["params"]] if extra_opt is not None else []
        for prm in [*self.model.p.values(), *extra]:  # a degenerate Gaussian's NaN gradient must not reach the map
            if prm.grad is not None:
                torch.nan_to_num_(prm.grad, nan=0.0, posinf=0.0, neginf=0.0)
        for o in outs:
            if o.projected is not None:
                self.model.accumulate_grad(o.projected, self.camera.width, self.camera.height)
        self.model.step()
        if extra_opt is not None:
            extra_opt.step()
            extra_opt.zero_grad(set_to_none=True)

    # ---------------------------------------------------------------- initialisation
    def _init_map(self, frame) -> FrameResult:
        cfg = self.cfg
        t0 = time.perf_counter()
        T0 = frame.T_world_cam if frame.T_world_cam is not None else np.eye(4)  # only fixes the world frame
        batch = self.prior.predict([frame])
        pf = batch.frames[0]
        t0 = self._tick("prior", t0)
        conf_ok = (pf.conf >= cfg.min_conf) & (pf.depth > 0)
        if conf_ok.sum() < 100:
            from slam_core.priors.base import PriorError

            raise PriorError(f"the prior's prediction of the first frame {frame.index} has {int(conf_ok.sum())} "
                             f"confident pixels; cannot initialise")
        med = float(np.median(pf.depth[conf_ok]))
        self.extent = med
        lrs = {"means": cfg.lr_means * med, "log_scales": cfg.lr_scales, "quats": cfg.lr_rotations,
               "logit_opacity": cfg.lr_opacity, "colors": cfg.lr_colors}
        self.model = TrainableGaussians(lrs)
        depth = pf.depth.astype(np.float32)
        sky = (pf.conf < cfg.min_conf) & (pf.depth > 0)
        self._insert(frame, depth, conf_ok, 1.0 / cfg.init_downsample, T0, 0)
        self._insert(frame, depth, sky, 1.0 / cfg.new_downsample, T0, 0, far=sky)
        rgb, _ = _rgb_tensor(frame)
        kf = Keyframe(frame.index, T0.copy(), rgb, torch.from_numpy(np.where(conf_ok, depth, 0.0)).float(),
                      torch.zeros(2, requires_grad=True), 1.0, med)
        opt_exp = torch.optim.Adam([kf.exposure], lr=cfg.refine_lr_exposure)
        for it in range(1, cfg.init_iters + 1):
            loss, out = self._view_loss(kf)
            self._backward_and_step(loss + self._isotropy(), [out], opt_exp)
            if it % cfg.init_densify_every == 0 and it < cfg.init_iters:
                self._densify()
            if it == 500:
                self.model.reset_opacity()
        self._tick("init_map", t0)
        self.keyframes.append(kf)
        self.window = [0]
        _, _, kf.visible = self._geometry(kf.T_world_cam)
        self.model.n_views[torch.from_numpy(np.isin(self.model.uid.numpy(), kf.visible))] += 1
        r = FrameResult(frame.index, T0.copy(), FrameStatus.INIT, True, stats={"gaussians": len(self.model)})
        self.results.append(r)
        return r

    # ---------------------------------------------------------------- tracking
    def _constant_velocity(self) -> np.ndarray:
        if len(self.results) >= 2:
            return constant_velocity(self.results[-2].T_world_cam, self.results[-1].T_world_cam)
        return self.results[-1].T_world_cam.copy()

    def _refine(self, frame, T_init: np.ndarray, iters: int, rgb, rgb_mask, edge) -> tuple[np.ndarray, torch.Tensor, dict]:
        """Photometric refinement of a pose and an affine exposure: Adam on the left pose delta,
        loss = mean(opacity * |exp(a) I + b - I_obs| * rgb_mask * edge_mask)."""
        cfg = self.cfg
        delta = torch.zeros(6, requires_grad=True)
        expo = torch.zeros(2, requires_grad=True)
        opt = torch.optim.Adam([{"params": [delta], "lr": 1.0},
                                {"params": [expo], "lr": cfg.refine_lr_exposure}])
        lr_vec = torch.tensor([cfg.refine_lr_trans] * 3 + [cfg.refine_lr_rot] * 3)
        T = T_init.copy()
        mask = (rgb_mask & edge).float()
        losses = []
        for _ in range(iters):
            out = self._render(T, grad=True, pose_delta=delta * lr_vec, exposure=expo, camera=self.cam_track)
            loss = (out.alpha.detach()[..., None] * (out.color - rgb).abs() * mask[..., None]).sum() / mask.sum().clamp(min=1)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            losses.append(float(loss.detach()))
            with torch.no_grad():
                tau = delta * lr_vec
            T_next = _apply_delta(T, tau)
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

    def _track(self, frame, kf: Keyframe, batch) -> tuple[np.ndarray, str, dict]:
        cfg = self.cfg
        t0 = time.perf_counter()
        stats: dict = {}
        T_cv = self._constant_velocity()
        status = FrameStatus.TRACKED
        if cfg.uses("pnp"):
            d_kf, valid_kf, _ = self._geometry(kf.T_world_cam, topk=1)
            m = batch.matches[(0, 1)]
            keep = m.conf >= cfg.match_min_conf
            Pw = uv = None
            if cfg.lift_depth == "render":
                Pw, uv = align.lift_matches(m.uv_a[keep], m.uv_b[keep], d_kf, valid_kf, self.camera, kf.T_world_cam)
            if Pw is None or len(Pw) < 2 * cfg.pnp_min_inliers:
                # hybrid (default), or the map renders too little solid surface here (a young or sparse
                # map): where it has none, lift with the keyframe's prior depth as aligned to the map's scale
                if Pw is not None:
                    stats["lifted_from_prior"] = True   # render-only lifting fell back
                target = kf.depth_target.numpy()
                d_mix = np.where(valid_kf, d_kf, target)
                Pw, uv = align.lift_matches(m.uv_a[keep], m.uv_b[keep], d_mix, valid_kf | (target > 0), self.camera,
                                            kf.T_world_cam)
            t0 = self._tick("track_render", t0)
            res = pnp_ransac(Pw, uv, self.camera, cfg.pnp_reproj_px, cfg.pnp_iterations, cfg.pnp_min_inliers)
            t0 = self._tick("track_pnp", t0)
            stats.update(matches=int(keep.sum()), lifted=len(Pw), inliers=len(res.inliers))
            if res.ok:
                T = inverse(res.T_cam_world)
            else:
                T, status = T_cv, FrameStatus.PNP_FAILED
                self.events.append({"frame": frame.index, "event": "pnp-failed", "inliers": len(res.inliers),
                                    "fallback": "constant-velocity"})
            iters = cfg.refine_iters if cfg.uses("pose-refinement") else 0
        else:  # naive baseline: MonoGS photometric tracking from the constant-velocity guess
            T = T_cv
            iters = cfg.naive_track_iters
        if iters:
            rgb, rgb_mask = _rgb_tensor(frame, self.track_size)
            edge = torch.from_numpy(align.edge_mask(rgb.numpy().mean(-1), cfg.grad_mask_factor))
            T_ref, expo, rs = self._refine(frame, T, iters, rgb, rgb_mask, edge)
            stats.update(rs)
            step = np.linalg.norm(T_ref[:3, 3] - T[:3, 3])
            diverged = not np.isfinite(T_ref).all() or step > cfg.max_refine_step * kf.median_depth or (
                rs["photo_loss"] > 1.5 * rs["photo_loss0"])
            if diverged:
                self.events.append({"frame": frame.index, "event": "refinement-diverged", "step_m": float(step),
                                    "fallback": "pnp" if cfg.uses("pnp") and status == FrameStatus.TRACKED else
                                    "constant-velocity"})
                stats["refine_reverted"] = True
            else:
                T = T_ref
            self._tick("track_refine", t0)
        return T, status, stats

    # ---------------------------------------------------------------- keyframes
    def _is_keyframe(self, T, vis_cur: np.ndarray, last: Keyframe) -> tuple[bool, float]:
        cfg = self.cfg
        dist = float(np.linalg.norm(T[:3, 3] - last.T_world_cam[:3, 3]))
        inter = len(np.intersect1d(vis_cur, last.visible, assume_unique=True))
        union = len(vis_cur) + len(last.visible) - inter
        iou = inter / max(union, 1)
        kf = (iou < cfg.kf_overlap and dist > cfg.kf_min_translation * last.median_depth) or (
            dist > cfg.kf_translation * last.median_depth)
        return kf, iou

    def _update_window(self, new_pos: int):
        cfg = self.cfg
        self.window.insert(0, new_pos)
        new = self.keyframes[new_pos]
        # evict (oldest first) window keyframes that overlap the newest too little; the two newest stay
        for pos in list(self.window[2:])[::-1]:
            kf = self.keyframes[pos]
            inter = len(np.intersect1d(new.visible, kf.visible, assume_unique=True))
            coef = inter / max(min(len(new.visible), len(kf.visible)), 1)
            if coef <= cfg.kf_cutoff:
                self.window.remove(pos)
                break
        if len(self.window) > cfg.window_size:
            # MonoGS: drop the keyframe farthest from the others (largest mean distance), never the two newest
            P = np.stack([self.keyframes[p].T_world_cam[:3, 3] for p in self.window])
            D = np.linalg.norm(P[:, None] - P[None], axis=-1)
            score = D[2:].mean(1)
            self.window.pop(2 + int(np.argmax(score)))
        if len(self.window) >= cfg.window_size:
            first = not self._window_filled
            self._window_filled = True
            return first
        return False

    # ---------------------------------------------------------------- mapping
    def _reference_depth(self, kf: Keyframe) -> tuple[np.ndarray, np.ndarray]:
        """The map's depth at a keyframe as scale alignment's reference, and its validity. Default
        (keyframe-target): the depth the map was built to there (its aligned prior, the geometry loss's
        target) rather than the depth it renders: composited depth reads 0.3-0.6% short of the
        Gaussians' surface (front Gaussians take the transmittance first), and aligning to it
        compounds that keyframe after keyframe."""
        if self.cfg.align_reference == "keyframe-target":
            d = kf.depth_target.numpy().astype(np.float64)
            return d, d > 0
        d, valid, _ = self._geometry(kf.T_world_cam, topk=1)
        return d, valid

    def _new_keyframe(self, frame, T, batch, d_r, valid_r) -> dict:
        """Scale-align the prior depth, build the hybrid pointmap, insert Gaussians, add the keyframe."""
        cfg = self.cfg
        t0 = time.perf_counter()
        pf = batch.frames[1]
        D_p = pf.depth.astype(np.float64)
        prior_valid = (pf.conf >= cfg.min_conf) & (D_p > 0)
        stats: dict = {}
        if cfg.uses("scale-alignment"):
            prev_scale = self.keyframes[-1].scale
            if cfg.align_reference in ("keyframe", "keyframe-target"):
                # the adjacent keyframe's prediction in the same batch shares the batch's scale; its
                # view is where the map is built and optimised, and no error of the new pose enters
                pk, kf = batch.frames[0], self.keyframes[self.window[0]]
                d_kf, v_kf = self._reference_depth(kf)
                sa = align.patch_scale(d_kf, pk.depth.astype(np.float64), v_kf & (pk.conf >= cfg.min_conf), cfg)
            else:  # upstream: the new frame's prior depth against the depth rendered at its tracked pose
                sa = align.patch_scale(d_r, D_p, valid_r & prior_valid, cfg)
            s = sa.scale
            if sa.correct_frac < cfg.min_correct_frac:
                # fallback: the map's depth at the previous keyframe vs its prior depth in this batch
                pk = batch.frames[0]
                kf = self.keyframes[-1]
                d_kf, v_kf = self._reference_depth(kf)
                m = batch.matches[(0, 1)]
                s_fb = align.match_scale(d_kf, pk.depth, m.uv_a, v_kf & (pk.conf >= cfg.min_conf))
                s = s_fb if s_fb is not None else prev_scale
                self.events.append({"frame": frame.index, "event": "scale-fallback", "scale": float(s),
                                    "source": "matches" if s_fb is not None else "previous-keyframe"})
            stats.update(scale=float(s), align_iters=sa.iterations, correct_frac=sa.correct_frac,
                         patches=sa.patches_kept)
        else:
            s = 1.0
            stats.update(scale=1.0)
        Dps = (s * D_p).astype(np.float32)
        t0 = self._tick("map_align", t0)
        if cfg.uses("point-replacement"):
            hybrid, replaced = align.point_replacement(d_r, Dps, valid_r, prior_valid, cfg.replace_rel)
        else:
            hybrid, replaced = np.where(prior_valid, Dps, 0).astype(np.float32), prior_valid.copy()
        kf_id = len(self.keyframes)
        base = hybrid > 0
        # upstream samples 1/64 of the hybrid pointmap; denser where the prior replaced the map (new or
        # wrongly mapped surface), so a CPU budget of few iterations still resolves detail there
        prob = np.where(replaced, 1.0 / cfg.new_replaced_downsample, 1.0 / cfg.new_downsample)
        n_new = self._insert(frame, hybrid, base, prob, T, kf_id)
        sky = (pf.conf < cfg.min_conf) & (D_p > 0) & ~valid_r
        n_sky = self._insert(frame, Dps, sky, np.full(sky.shape, 1.0 / cfg.new_downsample), T, kf_id, far=sky)
        stats.update(replaced=float(replaced.mean()), new_gaussians=n_new + n_sky)
        rgb, _ = _rgb_tensor(frame)
        target = torch.from_numpy(np.where(prior_valid, Dps, 0.0)).float()
        med = float(np.median(hybrid[base])) if base.any() else self.keyframes[-1].median_depth
        kf = Keyframe(frame.index, T.copy(), rgb, target, torch.zeros(2), s, med)
        _, _, kf.visible = self._geometry(T)
        self.keyframes.append(kf)
        self._tick("map_insert", t0)
        return stats

    def _window_mapping(self, iters: int):
        cfg = self.cfg
        t0 = time.perf_counter()
        win = list(self.window)
        pose_kfs = [p for p in win[:cfg.pose_window] if p != 0]
        deltas = {p: torch.zeros(6, requires_grad=True) for p in pose_kfs}
        for p in win:
            self.keyframes[p].exposure = self.keyframes[p].exposure.detach().requires_grad_(True)
        groups = [{"params": [d], "lr": 0.5 * cfg.refine_lr_trans} for d in deltas.values()]
        groups.append({"params": [self.keyframes[p].exposure for p in win], "lr": cfg.refine_lr_exposure})
        extra = torch.optim.Adam(groups)
        past = [i for i in range(len(self.keyframes)) if i not in win]
        lr_scale = torch.tensor([1.0] * 3 + [cfg.refine_lr_rot / cfg.refine_lr_trans] * 3)
        for _ in range(iters):
            views = [win[0]]
            others = [p for p in win[1:]] + list(self.rng.choice(past, size=min(2, len(past)), replace=False)) if (
                past) else [p for p in win[1:]]
            if others and cfg.map_views > 1:
                views += list(self.rng.choice(others, size=min(cfg.map_views - 1, len(others)), replace=False))
            loss, outs = 0.0, []
            for p in views:
                d = deltas.get(p)
                l, o = self._view_loss(self.keyframes[p], None if d is None else d * lr_scale)
                loss = loss + l
                outs.append(o)
            loss = loss / len(views) + self._isotropy()
            self._backward_and_step(loss, outs, extra)
            self._map_iter += 1
            if self._map_iter % cfg.densify_every == 0:
                self._densify()
        for p, d in deltas.items():
            kf = self.keyframes[p]
            T_new = _apply_delta(kf.T_world_cam, d * lr_scale)
            if np.isfinite(T_new).all():
                kf.T_world_cam = T_new
        for p in win:
            self.keyframes[p].exposure = self.keyframes[p].exposure.detach()
        self._tick("map_optimize", t0)

    def _prune(self):
        """Gaussians born in the newest 3 keyframes that at most ``prune_min_views`` window keyframes see go,
        as do transparent ones (visibility re-rendered for every window keyframe)."""
        cfg = self.cfg
        t0 = time.perf_counter()
        counts = np.zeros(len(self.model), np.int64)
        uid = self.model.uid.numpy()
        for p in self.window:
            kf = self.keyframes[p]
            _, _, kf.visible = self._geometry(kf.T_world_cam, camera=self.cam_track)  # visibility only: half size
            counts += np.isin(uid, kf.visible)
        self.model.n_views = torch.from_numpy(counts)
        newest = {len(self.keyframes) - 1 - k for k in range(3)}
        young = np.isin(self.model.kf_birth.numpy(), list(newest))
        drop = (young & (counts <= cfg.prune_min_views) & ~self.model.far.numpy()) | (
            self.model.opacities().detach().numpy() < cfg.prune_min_opacity)
        n = self.model.remove(torch.from_numpy(drop)) if len(self.window) >= 3 else 0
        self._tick("map_prune", t0)
        return n

    # ---------------------------------------------------------------- the per-frame step
    def step(self, frame) -> FrameResult:
        cfg = self.cfg
        if not self.keyframes:
            from slam_core.errors import BlendslamError

            raise BlendslamError("S3PO-GS: step() before initialize() (no map to track against)")
        t0 = time.perf_counter()
        kf = self.keyframes[self.window[0]]
        kf_frame = self._kf_frames[kf.index]
        batch = self.prior.predict([kf_frame, frame], pairs=[(0, 1)])
        self._tick("prior", t0)
        T, status, stats = self._track(frame, kf, batch)
        if not np.isfinite(T).all():  # never render from (or store) a non-finite pose
            T, status = self.results[-1].T_world_cam.copy(), FrameStatus.LOST
            self.events.append({"frame": frame.index, "event": "non-finite-pose", "fallback": "previous pose"})
        t0 = time.perf_counter()
        d_r, valid_r, vis = self._geometry(T)
        is_kf, iou = self._is_keyframe(T, vis, kf)
        stats["iou"] = iou
        t0 = self._tick("kf_check", t0)
        if is_kf:
            stats.update(self._new_keyframe(frame, T, batch, d_r, valid_r))
            self._kf_frames[frame.index] = frame
            first_full = self._update_window(len(self.keyframes) - 1)
            self._window_mapping(cfg.map_iters_full if first_full else cfg.map_iters)
            stats["pruned"] = self._prune()
            # the keyframe's pose may have moved in mapping
            T = self.keyframes[-1].T_world_cam.copy()
            self._kf_frames = {self.keyframes[p].index: self._kf_frames[self.keyframes[p].index] for p in self.window}
        stats["gaussians"] = len(self.model)
        r = FrameResult(frame.index, T, status, is_kf, stats=stats)
        self.results.append(r)
        return r

    def initialize(self, frames) -> list[FrameResult]:
        """The SLAMSystem entry point: the map starts from the first frame alone."""
        return [self.run_first(frames[0])]

    def run_first(self, frame) -> FrameResult:
        r = self._init_map(frame)
        self._kf_frames = {frame.index: frame}
        return r

    # ---------------------------------------------------------------- the end
    def finalize(self):
        """Keyframe poses optimised in mapping become the trajectory's; optional colour refinement
        (0.8 L1 + 0.2 D-SSIM over random keyframes, poses fixed). Returns the map (a GaussianMap)."""
        cfg = self.cfg
        t0 = time.perf_counter()
        kf_pose = {kf.index: kf.T_world_cam for kf in self.keyframes}
        for r in self.results:
            if r.index in kf_pose:
                r.T_world_cam = kf_pose[r.index].copy()
        from slam_core.s3po.losses import dssim

        for _ in range(cfg.color_refine_iters):
            kf = self.keyframes[int(self.rng.integers(len(self.keyframes)))]
            out = self._render(kf.T_world_cam, grad=True, exposure=kf.exposure)
            img = out.color
            loss = 0.8 * (img - kf.rgb).abs().mean() + 0.2 * dssim(img, kf.rgb)
            loss.backward()
            self.model.step()
        self._tick("color_refine", t0)
        return self.model.to_map()
