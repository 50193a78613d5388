"""MonoEM-GS (Kruzhkov et al. 2026): a Gaussian-mixture map fused by EM from a geometric
foundation model's dense predictions, localised by ICP + coloured ICP. docs/monoem.md."""

from __future__ import annotations

import time

import numpy as np
import torch

from slam_core.gaussians import GaussianMap
from slam_core.geometry.lie import umeyama_from_moments
from slam_core.geometry.poses import constant_velocity, inverse_general, sim3, sim3_to_rigid, transform_points
from slam_core.monoem import gmm
from slam_core.monoem.config import MODES, EMParams, MonoEMConfig, RasterRefineParams
from slam_core.raster._ext import load
from slam_core.registration import (PointSet, ProjectiveTarget, RegistrationError, colored_icp, icp_point_to_plane,
                                    open3d_serial, partial_correction, photometric_residual, projective_colored_icp,
                                    rgbd_odometry)
from slam_core.slam.buffer import KeyframeBuffer
from slam_core.slam.points import observe
from slam_core.slam.results import FrameResult, FrameStatus
from slam_core.utils.arrays import bounds, finite_rows


def _robust_sim3(src, dst, iters=3, with_scale=True):
    """Umeyama Sim(3) (SE(3), s = 1, without ``with_scale``) on pixel-aligned point pairs with trimming of the
    worst 20% (flying pixels): ``iters`` fits, each on the pairs within the 80th percentile of the previous
    fit's residuals. The moments and the trimming run in the compiled extension (csrc/monoem_cpu.cpp: one
    pass each over the ~25k pairs where NumPy made a dozen), the 3 x 3 solve here."""
    ext = load()
    S = torch.from_numpy(np.ascontiguousarray(src, np.float64))
    D = torch.from_numpy(np.ascontiguousarray(dst, np.float64))
    keep = torch.ones(len(S), dtype=torch.bool)
    for it in range(iters):
        m = ext.sim3_moments(S, D, keep).numpy()
        if m[0] < 3:
            raise ValueError("umeyama needs two [N, 3] arrays with N >= 3")
        R, t, s = umeyama_from_moments(m[1:4], m[4:7], m[7:16].reshape(3, 3), m[16], with_scale)
        if it + 1 < iters:  # the last fit's own trim would be unused
            keep = ext.sim3_trim(S, D, torch.from_numpy(np.ascontiguousarray(s * R)), torch.from_numpy(t), 80.0)
    return R, t, s


def _colored_icp(*args, backend: str = "native", **kw):
    """The coloured ICP; Open3D's serially (``registration.open3d_serial``). The native one never imports Open3D (its
    import, ~1.3 s, was booked to the first frame's fine ICP)."""
    if backend != "open3d":
        return colored_icp(*args, backend=backend, **kw)
    with open3d_serial():
        return colored_icp(*args, backend=backend, **kw)


def _map_samples(gm: GaussianMap, lo, hi) -> PointSet:
    """The local submap (Gaussians with means in [lo, hi]) as dense surface points."""
    return PointSet(*gm.surface_samples(gm.bbox_indices(lo, hi)))


class MonoEMGS:
    """``mode``: "full" (the method), "naive" (the prior's points with the prior's poses, voxel-
    downsampled: raw feed-forward fusion), "icp-append" (our poses, points appended without EM)."""

    def __init__(self, cfg: MonoEMConfig, camera, prior, features=None, mode: str = "full"):
        if mode not in MODES:
            raise ValueError(f"unknown MonoEM-GS mode {mode!r}")
        self.cfg, self.camera, self.prior, self.features, self.mode = cfg, camera, prior, features, mode
        # a metric prior's depth is the scale (a sensor): a per-frame scale estimate would only add drift
        self.hold_scale = cfg.scale == "hold" or (cfg.scale == "auto" and getattr(prior, "metric_exact", False))
        # the whole-cloud ICPs (initial registration, relocalisation): Open3D's only when tracking uses Open3D's
        self._icp_backend = "open3d" if cfg.fine_icp == "open3d" else "native"
        self.em_params, self.raster_params = cfg.params(EMParams), cfg.params(RasterRefineParams)
        self._cloud: list = []
        self.map: GaussianMap | None = None
        self.anchor = None
        self.anchor_world = None  # the anchor's initial prediction in the world [H*W, 3] (the scale reference)
        self._anchor_finite = None  # its finite rows [H*W] (fixed: made once)
        self.buffer: KeyframeBuffer = KeyframeBuffer(cfg.buffer_size)  # the prior's past inputs, oldest first
        self.world_pts: dict[int, np.ndarray] = {}   # per buffered frame: its prediction in the world, [H, W, 3]
        self.poses: dict[int, np.ndarray] = {}
        self.results: list[FrameResult] = []
        self.timings: dict[str, float] = {}
        self.events: list[dict] = []
        self.n_frames = 0
        self._feature_s = 0.0  # the feature model's time since the last _tick (booked as "features", not twice)
        self.refinement: dict = {}  # what refine_poses did (the run summary's)
        self._refine: dict[int, tuple] = {}  # frame -> (its points in its camera, float32; its Sim(3)): refine_first

    # ---------------------------------------------------------------- helpers
    def _tick(self, name, t0):
        """Add the time since ``t0`` to stage ``name`` (less the feature model's, which ``_obs`` books as
        "features") and return a new start."""
        self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - t0 - self._feature_s
        self._feature_s = 0.0
        return time.perf_counter()

    def _obs(self, pred, frame, features: bool = True):
        """Observation points of a prediction; features only where they are read (a frame the full method
        fuses: tracking and the baselines' point clouds never read them)."""
        feats = None
        if features and self.features is not None:
            t0 = time.perf_counter()
            feats = self.features(frame)  # the feature model's own time: a stage of its own, inside the back end
            dt = time.perf_counter() - t0
            self.timings["features"] = self.timings.get("features", 0.0) + dt
            self._feature_s += dt
        return observe(pred, frame.rgb, self.cfg.point_stride, self.cfg.min_conf, self.cfg.max_depth, feats)

    # ---------------------------------------------------------------- initialisation
    def initialize(self, frames) -> list[FrameResult]:
        t0 = time.perf_counter()
        self.anchor = frames[0]
        preds = list(self.prior.predict(frames).frames)  # a lazy batch makes them here: the prior's time
        t0 = self._tick("prior", t0)
        obs_all = []
        out = []
        for f, p in zip(frames, preds):
            T = p.T_anchor_cam if p.T_anchor_cam is not None else np.eye(4)
            T = T.copy()
            obs_f = self._obs(p, f)
            fit = None
            if obs_all and self.cfg.motion_guess == "photometric" and self.mode != "naive":
                # from the last initial frame by the better of the prior's relative pose and the image's
                k = len(obs_all) - 1
                T_prev = self.poses[frames[k].index]
                D, _, _ = self._photometric_guess(frames[k], preds[k], f, p, inverse_general(T_prev) @ T)
                T = T_prev @ D
            if obs_all and self.cfg.init_register and self.mode != "naive":
                T, fit = self._register_initial(obs_f, obs_all, T, f.index)
            self.poses[f.index] = T
            self._keep_for_refinement(f.index, obs_f, T)
            self.world_pts[f.index] = transform_points(T, p.pts_cam.reshape(-1, 3))
            if f is frames[0]:  # the anchor's prediction in the world where confident (the scale reference)
                self.anchor_world = np.where(p.conf.reshape(-1, 1) >= self.cfg.min_conf, self.world_pts[f.index], np.nan)
                self._anchor_finite = finite_rows(self.anchor_world)
            obs_all.append(obs_f.transformed(T))
            self.buffer.push(f.index, f)
            out.append(FrameResult(f.index, T, FrameStatus.INIT, True, float("nan") if fit is None else fit))
        from slam_core.slam.points import Observation

        cat = lambda name: None if getattr(obs_all[0], name) is None else np.concatenate([getattr(o, name) for o in obs_all])  # noqa: E731
        obs = Observation(*(cat(n) for n in ("pts", "normals", "colors", "conf", "uv", "feats", "z")))
        k = max(1, len(obs) // self.cfg.points_per_gaussian)
        centres, labels = gmm.kmeans(obs.pts, k, seed=self.cfg.seed)
        self.map = gmm.gaussians_from_clusters(obs, labels, centres, self.cfg.min_scale, kf=frames[-1].index)
        self._tick("init_map", t0)
        self.results += out
        self.n_frames += len(frames)
        return out

    def _register_initial(self, obs_f, placed, T, index):
        """An initial frame's pose: point-to-plane ICP of its points (placed by the prior's pose ``T``) against
        the initial frames already placed, 12 then 4 cm correspondences. The batch shares one scale, so the
        correction is rigid; the prior's relative poses carry their own noise (the simulated profiles' 1-5 deg,
        2-15 cm; real models' pose heads alike), which otherwise goes into the first map and the trajectory's
        start unchecked (a degree moves points 5 cm at 3 m, beyond tracking's coloured-ICP levels; the
        coloured ICP also found no correspondences between two raw pointmaps where this converges). A
        registration that fails or fits below ``min_fitness`` keeps the prior's pose (an event)."""
        world = obs_f.transformed(T)
        cat = lambda name: np.concatenate([getattr(o, name) for o in placed])  # noqa: E731
        src, target = PointSet(world.pts, world.normals), PointSet(cat("pts"), cat("normals"))
        D = np.eye(4)
        try:
            for dist in (0.12, 0.04):
                r = icp_point_to_plane(src, target, dist, init=D, backend=self._icp_backend)
                D = r.T_target_source
        except RegistrationError as e:
            self.events.append({"frame": index, "event": "init-register-failed", "reason": str(e)})
            return T, None
        if r.fitness < self.cfg.min_fitness:
            self.events.append({"frame": index, "event": "init-register-failed",
                                "reason": f"ICP fitness {r.fitness:.2f} < {self.cfg.min_fitness}"})
            return T, float(r.fitness)
        return D @ T, float(r.fitness)  # both rigid

    # ---------------------------------------------------------------- per frame
    def step(self, frame) -> FrameResult:
        cfg = self.cfg
        t0 = time.perf_counter()
        last = self.buffer.newest
        batch_frames = [self.anchor, *self.buffer, frame]
        try:
            batch = self.prior.predict(batch_frames)
            pb, pc = batch.frames[-2], batch.frames[-1]  # (a lazy batch makes and checks them here)
            use_anchor = self.mode != "naive" and not self.hold_scale and cfg.anchor_scale > 0
            pa = batch.frames[0] if use_anchor else None
        except Exception as e:  # an empty / broken prediction: lost, never a crash
            return self._lost(frame, f"prior failed: {e}")
        t0 = self._tick("prior", t0)
        if self.mode == "naive":
            return self._naive(frame, pc)
        # coarse: this batch's prediction of the last buffered frame against the same frame's
        # prediction already placed in the world (same pixels: a robust Sim(3) on pixel pairs)
        Wb = self.world_pts[last.index]
        src = pb.pts_cam.reshape(-1, 3)
        ok = (pb.conf.ravel() >= cfg.min_conf) & finite_rows(Wb) & (src[:, 2] > 0)
        if ok.sum() < 100:
            return self._lost(frame, "too few confident pixels in the prediction")
        sel = self._pairs(ok)
        src_k, dst_k = src[sel], Wb[sel]
        s_anchor = self._anchor_scale(pa) if pa is not None else None
        s_overlap = None  # the overlap frame's own scale: not needed when the anchor's alone decides
        if s_anchor is None or cfg.anchor_scale < 1:
            R, t, s_overlap = _robust_sim3(src_k, dst_k, with_scale=not self.hold_scale)
            s = s_overlap
        if s_anchor is not None:  # referred to the fixed anchor (errors do not chain): the scale held, the pose refitted
            s = float(np.exp(cfg.anchor_scale * np.log(s_anchor) + (0.0 if s_overlap is None else
                                                                   (1 - cfg.anchor_scale) * np.log(s_overlap))))
            R, t, _ = _robust_sim3(s * src_k, dst_k, with_scale=False)
        S_w_b = sim3(R, t, s)
        T_b_c = (inverse_general(pb.T_anchor_cam) @ pc.T_anchor_cam) if (pb.T_anchor_cam is not None and pc.T_anchor_cam is not None) \
            else inverse_general(self.poses[last.index]) @ self._const_velocity()
        guess = "prior"
        photo = None
        if cfg.motion_guess == "photometric":
            T_b_c, guess, photo = self._photometric_guess(last, pb, frame, pc, T_b_c)
            # from the overlap frame's tracked pose (the pixel pairs' fit above then gives the scale only: two
            # predictions of a frame differ by their warps, which the fit turns into a pose error of its own)
            Tb = self.poses[last.index]
            S_w_b = sim3(Tb[:3, :3], Tb[:3, 3], s)
        S_w_c = S_w_b @ T_b_c  # scale s included: this batch's geometry in world units
        t0 = self._tick("coarse_align", t0)
        fuse = (self.n_frames % cfg.map_every) == 0
        obs_c = self._obs(pc, frame, features=fuse and self.mode == "full")
        t0 = self._tick("observe", t0)
        if len(obs_c) < 50:
            return self._lost(frame, "empty prediction after filtering")
        world = obs_c.transformed(S_w_c)
        # fine: coloured ICP of the current points against the local submap
        status = FrameStatus.TRACKED
        src_w = PointSet(world.pts, world.normals, world.colors)
        D, fitness = self._fine_icp(src_w, S_w_c)
        if fitness < cfg.min_fitness:  # did the ICP leave a guess that fitted? (it can slide off a wall: keep the guess)
            f_guess = self._fitness_at(src_w)
            if f_guess >= cfg.min_fitness:
                self.events.append({"frame": frame.index, "event": "icp-diverged", "fitness": float(fitness),
                                    "guess_fitness": float(f_guess)})
                D, fitness = np.eye(4), f_guess
        if fitness < cfg.min_fitness:  # relocalise against the whole map
            big = _map_samples(self.map, self.map.means.min(0).values.numpy() - 1, self.map.means.max(0).values.numpy() + 1)
            try:
                r = _colored_icp(PointSet(world.pts, world.normals, world.colors), big, voxels=(0.08, 0.04),
                                 backend=self._icp_backend)
                D, fitness = r.T_target_source, r.fitness
                status = FrameStatus.RELOCALIZED
            except RegistrationError:
                fitness = 0.0
            if fitness < cfg.min_fitness:
                return self._lost(frame, f"coloured ICP fitness {fitness:.2f} < {cfg.min_fitness}", S_w_c)
        if photo is not None and status is FrameStatus.TRACKED and not np.array_equal(D, np.eye(4)):
            # the map's pull, checked against the image: where the ICP's correction explains this frame from the
            # overlap frame worse than the guess did (its colours are one per Gaussian: on a plane it slides), only
            # a fraction of it is taken - the map still corrects the guess's drift over a few frames, a slide of
            # one frame is damped
            T_rel = inverse_general(S_w_b) @ D @ S_w_c
            r_icp = photometric_residual(frame.rgb, np.where(pc.conf >= cfg.min_conf, pc.depth, 0.0), last.rgb,
                                         self.camera, T_rel)
            if r_icp > cfg.photometric_tol * photo:
                self.events.append({"frame": frame.index, "event": "icp-damped", "residual_guess": float(photo),
                                    "residual_icp": float(r_icp)})
                D = partial_correction(D, src_w.points.mean(0), cfg.photometric_alpha)
        t0 = self._tick("fine_icp", t0)
        S_final = D @ S_w_c
        T, scale = sim3_to_rigid(S_final)  # the camera pose (rigid); the prediction's scale stays in `scale`
        world = obs_c.transformed(S_final)
        world.z = obs_c.z * scale
        self.poses[frame.index] = T
        self._keep_for_refinement(frame.index, obs_c, S_final)
        self.world_pts[frame.index] = transform_points(S_final, pc.pts_cam.reshape(-1, 3))
        stats = {"scale": scale}
        if cfg.motion_guess != "prior":
            stats["guess"] = guess
        if s_anchor is not None:
            stats["scale_anchor"] = s_anchor
            if s_overlap is not None:
                stats["scale_overlap"] = s_overlap
        if fuse and self.mode == "icp-append":
            self._cloud.append(world)
        elif fuse:
            if cfg.em_subsample > 1:
                world = world.select(np.arange(len(world)) % cfg.em_subsample == 0)
            self.map, unexplained, em = gmm.em_step(self.map, world, self.em_params)
            t0 = self._tick("em", t0)
            self.map, rs = gmm.raster_refine(self.map, world, unexplained, self.camera, T, self.raster_params,
                                             kf=frame.index)
            self._tick("raster", t0)
            stats.update(em)
            stats.update(rs)
        self._push(frame)
        res = FrameResult(frame.index, T, status, fuse, fitness, stats)
        self.results.append(res)
        self.n_frames += 1
        return res

    def _fine_icp(self, src: PointSet, S_w_c) -> tuple[np.ndarray, float]:
        """Coloured ICP of the frame's points (placed by ``S_w_c``) against the local submap (the Gaussians whose
        means lie in the points' bounding box + ``submap_margin``, as surface samples): the correction and its
        fitness, (identity, 0) where the submap is too small or the ICP finds no overlap.
        ``fine_icp = "native"`` (the default) and "open3d" over voxel-downsampled clouds (the compiled extension's
        grid search / Open3D's KD-tree: the same objective and steps), "projective" by projecting into the samples
        binned in the frame's camera."""
        cfg = self.cfg
        target = self._submap(src)
        if len(target) < 50:
            return np.eye(4), 0.0
        try:
            if cfg.fine_icp in ("native", "open3d"):
                r = _colored_icp(src, target, voxels=cfg.icp_voxels, iterations=cfg.icp_iterations, backend=cfg.fine_icp)
            else:
                grid = ProjectiveTarget.build(target, self.camera, inverse_general(S_w_c), cell=cfg.icp_cell,
                                              layers=cfg.icp_layers)
                r = projective_colored_icp(src, grid, voxels=cfg.icp_voxels, iterations=cfg.icp_iterations)
        except RegistrationError:
            return np.eye(4), 0.0
        return r.T_target_source, r.fitness

    def _submap(self, src: PointSet) -> PointSet:
        """The local submap of a frame's points (placed in the world): the Gaussians whose means lie in the points'
        bounding box + ``submap_margin``, as surface samples."""
        lo, hi = bounds(src.points)
        return _map_samples(self.map, lo - self.cfg.submap_margin, hi + self.cfg.submap_margin)

    def _fitness_at(self, src: PointSet) -> float:
        """The fitness of the frame's points where they are placed, against the local submap at tracking's finest
        level (the compiled ICP with no step: the correspondences within 1.5 voxels of the pose as it is); 0 where
        the submap is too small or nothing corresponds."""
        target = self._submap(src)
        if len(target) < 50:
            return 0.0
        try:
            return colored_icp(src, target, voxels=self.cfg.icp_voxels[-1:], iterations=(0,), backend="native").fitness
        except RegistrationError:
            return 0.0

    def _naive(self, frame, pc) -> FrameResult:
        T, _ = sim3_to_rigid(pc.T_anchor_cam if pc.T_anchor_cam is not None else self._const_velocity())
        self.poses[frame.index] = T
        fuse = (self.n_frames % self.cfg.map_every) == 0
        if fuse:
            self._cloud.append(self._obs(pc, frame, features=False).transformed(pc.T_anchor_cam))
        self._push(frame)
        self.world_pts[frame.index] = transform_points(T, pc.pts_cam.reshape(-1, 3))
        res = FrameResult(frame.index, T, FrameStatus.PRIOR_POSE, fuse)
        self.results.append(res)
        self.n_frames += 1
        return res

    def current_map(self) -> GaussianMap:
        """The map as it stands (a live view's snapshot; the baselines' appended points come at finalize)."""
        return self.map

    def _keep_for_refinement(self, index: int, obs, S) -> None:
        n = self.cfg.refine_first
        if self.mode == "full" and len(self._refine) < n:  # the first n frames taken (the initial ones first)
            self._refine[index] = (obs.pts.astype(np.float32), obs.normals.astype(np.float32),
                                   obs.colors.astype(np.float32), np.array(S, np.float64))

    def refine_poses(self) -> dict:
        """``refine_first``: the kept frames' poses re-tracked against the finished map - the same coloured ICP
        as tracking, from the pose tracking gave, rigid (the frame's scale kept). Early frames were tracked
        against a map made of the initial frames alone, placed by the prior's noisy poses; the finished map
        has since been refined by every later frame. A frame whose ICP fails or fits below ``min_fitness``
        keeps its pose (an event). Returns counts and the corrections' median / largest size."""
        moved, failed = [], 0
        by_index = {r.index: r for r in self.results}
        for index, (P, N, C, S) in sorted(self._refine.items()):
            D, fit = self._fine_icp(PointSet(P, N, C).transformed(S), S)  # placed as tracking placed it
            if fit < self.cfg.min_fitness:
                failed += 1
                self.events.append({"frame": index, "event": "refine-failed", "reason": f"fitness {fit:.2f}"})
                continue
            T, _ = sim3_to_rigid(D @ S)
            moved.append(float(np.linalg.norm(T[:3, 3] - self.poses[index][:3, 3])))
            self.poses[index] = T
            if index in by_index:
                by_index[index].T_world_cam = T
        self._refine.clear()
        return {"refined": len(moved), "refine_failed": failed,
                "refine_move_median_m": float(np.median(moved)) if moved else 0.0,
                "refine_move_max_m": float(np.max(moved)) if moved else 0.0}

    def finalize(self, voxel: float = 0.01) -> GaussianMap:
        """The baselines' maps: every appended point, voxel-downsampled, as small isotropic Gaussians
        (the initial map's Gaussians are kept); the full method's kept frames refined first (``refine_first``)."""
        if self.mode == "full" and self._refine:
            t0 = time.perf_counter()
            self.refinement = self.refine_poses()
            self._tick("refine", t0)
        if self.mode == "full" or not self._cloud:
            return self.map
        import torch

        P = np.concatenate([o.pts for o in self._cloud])
        C = np.concatenate([o.colors for o in self._cloud])
        N = np.concatenate([o.normals for o in self._cloud])
        ps = PointSet(P, N, C).voxel_downsample(voxel)
        n = len(ps)
        add = GaussianMap.create(torch.tensor(ps.points, dtype=torch.float32), scales=torch.full((n, 3), voxel / 2),
                                 colors=torch.tensor(ps.colors, dtype=torch.float32), opacities=torch.full((n,), 0.9),
                                 normals=torch.nn.functional.normalize(torch.tensor(ps.normals, dtype=torch.float32), dim=1))
        base = self.map
        if base.features is not None:
            base = GaussianMap(**{**base.__dict__, "features": None})
        self.map = base.concat(add)
        return self.map

    def _push(self, frame):
        if (self.n_frames % self.cfg.input_stride) == 0 or len(self.buffer) < self.cfg.buffer_size:
            self.buffer.push(frame.index, frame)
        else:  # keep the newest tracked frame as the overlap frame of the next batch
            self.buffer.replace_newest(frame.index, frame)
        for i in [i for i in self.world_pts if i not in self.buffer]:
            del self.world_pts[i]

    def _anchor_scale(self, pa) -> float | None:
        """The scale that takes this batch's prediction of the anchor onto the anchor's initial one (the
        same pixels, both in the anchor's camera; a robust Sim(3) as for the overlap frame): the batch's
        scale against a fixed reference, not against the last frame's, whose own scale came the same way
        (a random walk). None when too few pixels are confident in both."""
        if self.anchor_world is None:
            return None
        src = pa.pts_cam.reshape(-1, 3)
        ok = (pa.conf.ravel() >= self.cfg.min_conf) & self._anchor_finite & (src[:, 2] > 0)
        if ok.sum() < 100:
            return None
        sel = self._pairs(ok)
        return _robust_sim3(src[sel], self.anchor_world[sel])[2]

    def _pairs(self, ok: np.ndarray) -> np.ndarray:
        """The pixel pairs a robust Sim(3) uses, as indices: of the ``n`` pixels with ``ok``, every 3rd, or every
        k-th keeping at most ``coarse_pairs`` (a robust Sim(3) gains nothing from more; at 640x480 they cost
        60 ms a frame)."""
        idx = np.flatnonzero(ok)
        return idx[::max(3, -(-len(idx) // self.cfg.coarse_pairs))]

    def _photometric_guess(self, fb, pb, fc, pc, T_b_c):
        """``motion_guess = "photometric"``: direct RGB-D odometry (colour term) of this frame against the overlap
        frame on this batch's depths (confident pixels); of it and ``T_b_c`` (the prior's relative pose or constant
        velocity), the one whose warp of this frame into the overlap frame leaves the smaller photometric residual:
        (motion, "photometric" | "prior", its residual). A plane seen alone fixes only three of the six degrees of
        freedom for the coloured ICP against the map (whose colours are one per Gaussian); the image's own texture
        fixes the rest. Both motions in this batch's units."""
        keep = lambda p: np.where(p.conf >= self.cfg.min_conf, p.depth, 0.0)  # noqa: E731
        dc = keep(pc)
        cands = [(T_b_c, "prior")]
        # from no motion between neighbours (closer than a noisy pose: ~2 cm a frame against the prior's 1-5 cm of
        # noise), from the candidate's where the overlap frame is further away (the frames the initial batch skipped)
        T_odo = rgbd_odometry(fc.rgb, dc, fb.rgb, keep(pb), self.camera,
                              init=None if abs(fc.index - fb.index) <= self.cfg.input_stride else T_b_c,
                              max_width=self.cfg.photometric_width)
        if T_odo is not None:
            cands.append((T_odo, "photometric"))
        scores = [photometric_residual(fc.rgb, dc, fb.rgb, self.camera, T) for T, _ in cands]
        k = int(np.argmin(scores))
        return cands[k][0], cands[k][1], scores[k]

    def _const_velocity(self) -> np.ndarray:
        """The next pose if the camera repeats its last motion (rigid: see ``poses.constant_velocity``)."""
        idx = sorted(self.poses)
        if len(idx) < 2:
            return self.poses[idx[-1]].copy()
        return constant_velocity(self.poses[idx[-2]], self.poses[idx[-1]])

    def _lost(self, frame, why, guess=None) -> FrameResult:
        T = self._const_velocity() if guess is None else sim3_to_rigid(guess)[0]
        self.poses[frame.index] = T
        res = FrameResult(frame.index, T, FrameStatus.LOST, False, stats={"reason": why})
        self.events.append({"frame": frame.index, "event": "lost", "reason": why})
        self.results.append(res)
        self.n_frames += 1
        return res
