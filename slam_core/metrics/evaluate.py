"""``blendslam eval``: every metric that applies to a run folder (docs/run-format.md) and its sequence."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from slam_core.geometry.poses import inverse_general, transform_points
from slam_core.io.run_files import read_keyframes
from slam_core.io.atomic import write_atomic, write_text_atomic
from slam_core.metrics.geometry import psnr, reconstruction_metrics, semantic_metrics, ssim
from slam_core.metrics.trajectory import EvaluationError, evaluate_trajectory, read_trajectory


def _visible_gt_points(seq, P: np.ndarray, frames: list[int]) -> np.ndarray:
    """Mask of GT points seen by at least one of ``frames`` (depth-consistent projection)."""
    seen = np.zeros(len(P), bool)
    cam = seq.camera
    for i in frames:
        f = seq[i]
        if f.depth is None or f.T_world_cam is None:
            continue
        Q = transform_points(inverse_general(f.T_world_cam), P)
        uv, z = cam.project(Q)
        u, v = np.round(uv[:, 0]), np.round(uv[:, 1])
        ok = (z > 0.05) & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
        idx = np.nonzero(ok)[0]
        d = f.depth[v[idx].astype(int), u[idx].astype(int)]
        vis = (d > 0) & (np.abs(d - z[idx]) < 0.05 + 0.02 * z[idx])
        seen[idx[vis]] = True
    return seen


def _fused_gt(seq, frames: list[int], voxel=0.01):
    from slam_core.registration import PointSet

    pts = []
    for i in frames:
        f = seq[i]
        if f.depth is None or f.T_world_cam is None:
            continue
        X = seq.camera.backproject_depth(f.depth)[f.depth > 0]
        pts.append(transform_points(f.T_world_cam, X))
    if not pts:
        return None
    ps = PointSet(np.concatenate(pts)).voxel_downsample(voxel).with_normals(radius=3 * voxel)
    return ps.points, ps.normals, None


def plot_trajectory(m, out_dir: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    g, e, err = m.gt_xyz, m.est_xyz_aligned, m.errors_m
    # the two axes with the largest spread give "from above" for any world-up convention
    ax_ids = np.argsort(-np.ptp(g, axis=0))[:2]
    fig, ax = plt.subplots(figsize=(6, 5))
    ax.plot(g[:, ax_ids[0]], g[:, ax_ids[1]], "k--", lw=1, label="ground truth")
    sc = ax.scatter(e[:, ax_ids[0]], e[:, ax_ids[1]], c=err, cmap="viridis", s=8, label="estimate")
    fig.colorbar(sc, ax=ax, label="position error (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("xyz"[ax_ids[0]] + " (m)")
    ax.set_ylabel("xyz"[ax_ids[1]] + " (m)")
    ax.set_title(f"trajectory ({m.align}-aligned), ATE {m.ate_rmse_m * 100:.2f} cm")
    ax.legend(loc="best")
    p1 = out_dir / "trajectory_top.png"
    fig.tight_layout()
    write_atomic(p1, lambda p: fig.savefig(p, dpi=110))
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(7, 3))
    ax.plot(m.timestamps - m.timestamps[0], err * 100, "b-", lw=1)
    ax.axhline(m.ate_rmse_m * 100, color="r", ls="--", lw=1, label=f"RMSE {m.ate_rmse_m * 100:.2f} cm")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("position error (cm)")
    ax.legend(loc="best")
    p2 = out_dir / "error_over_time.png"
    fig.tight_layout()
    write_atomic(p2, lambda p: fig.savefig(p, dpi=110))
    plt.close(fig)
    return [p1, p2]


def frame_match_dt(t_gt: np.ndarray) -> float:
    """The tolerance that pairs an estimated pose with a sequence frame: half a frame interval."""
    return 0.5 * float(np.median(np.diff(t_gt))) if len(t_gt) > 1 else 0.01


def align_to_groundtruth(t_gt, T_gt, t_est, T_est, align: str):
    """The transform taking an estimate (and its map) into the ground-truth world, x_gt = s R x + t
    (``align`` none / se3 / sim3), the matched indices (ig into the ground truth, ie into the estimate;
    frames without ground truth left out) and a record of the fit. The matched positions and orientations
    fitted together, each weighted by its own scatter (``umeyama_poses``): the orientations pin the rotation
    about a nearly straight path, which positions alone leave to noise and which turns the whole map about
    it; on the indoor suite's rooms within 0.2-1.4 degrees of the ATE's positions-only alignment."""
    from slam_core.geometry.lie import umeyama_poses
    from slam_core.metrics.trajectory import match_timestamps

    ig, ie = match_timestamps(t_gt, t_est, max_dt=frame_match_dt(t_gt))
    ok = np.isfinite(T_gt[ig]).all((1, 2)) & np.isfinite(T_est[ie]).all((1, 2))
    ig, ie = ig[ok], ie[ok]
    if align == "none":
        return np.eye(3), np.zeros(3), 1.0, ig, ie, {}
    if len(ig) < 3:
        raise EvaluationError(f"{align} alignment needs 3 or more poses with ground truth, found {len(ig)}")
    R, t, s, info = umeyama_poses(T_est[ie], T_gt[ig], with_scale=align == "sim3")
    return R, t, s, ig, ie, info


def check_run_sequence(run: Path, seq) -> None:
    """Refuse to evaluate a run against another sequence than the one it was made on (config.json's
    ``sequence``: frame count, first / last timestamp and, for generated ones, the generation params)."""
    from slam_core.slam.driver import sequence_fingerprint

    if not (run / "config.json").is_file():  # a hand-made run folder: nothing recorded to check
        return
    try:
        made_on = json.loads((run / "config.json").read_text()).get("sequence")
    except (OSError, ValueError, AttributeError):
        raise EvaluationError(f"{run / 'config.json'}: unreadable run configuration") from None
    if made_on is None:
        return
    now = sequence_fingerprint(seq)
    diff = [k for k in ("frames", "t_first", "t_last", "params") if made_on.get(k) != now.get(k)]
    if diff:
        raise EvaluationError(f"{run}: was made on another sequence than {getattr(seq, 'root', seq)} "
                              f"(different {', '.join(diff)})")


def evenly_spaced(candidates: list[int], n: int) -> list[int]:
    """At most ``n`` of ``candidates``, evenly spaced over them (first and last included). The held-out renders
    take their non-keyframes so: the first ``n`` alone would measure the map only where the run began (a
    200-frame drive's first 30 non-keyframes lie in its first ~60 frames)."""
    if n <= 0 or not candidates:
        return []
    if len(candidates) <= n:
        return list(candidates)
    pick = np.unique(np.round(np.linspace(0, len(candidates) - 1, n)).astype(int))
    return [candidates[i] for i in pick]


def evaluate_run(run: Path, seq, align: str = "sim3", max_render_frames: int = 30, plots: bool = True,
                 check_complete: bool = True, lpips: str | None = None) -> dict:
    """Evaluate a finished run folder against its sequence; writes metrics.json (and plots/).
    ``lpips`` ("alex" | "vgg") adds LPIPS over the held-out renders (slam_core.metrics.lpips; its weights
    must be present: a one-line LpipsUnavailable before anything is computed otherwise).
    ``check_complete=False`` only for the writer itself, before it marks the folder complete."""
    run = Path(run)
    lpips_fn = None
    if lpips:
        from slam_core.metrics.lpips import load_lpips

        lpips_fn = load_lpips(lpips)
    if check_complete:
        from slam_core.io.outdir import require_complete

        require_complete(run, "run")
        check_run_sequence(run, seq)
    traj_p = run / "trajectory.txt"
    if not traj_p.is_file():
        raise EvaluationError(f"{run}: no trajectory.txt (not a run folder)")
    if not seq.has_groundtruth:
        raise EvaluationError(f"{getattr(seq, 'root', seq)}: the sequence has no ground truth to evaluate against")
    t_est, T_est = read_trajectory(traj_p, unique_stamps=True)
    t_gt, T_gt = seq.timestamps(), seq.groundtruth_poses()
    m = evaluate_trajectory(t_gt, T_gt, t_est, T_est, align=align, max_dt=frame_match_dt(t_gt),
                            names=(f"{getattr(seq, 'root', 'the sequence')} (ground truth)", str(traj_p)))
    res = m.summary()
    # the same alignment (estimate -> ground-truth world) moves the map
    R, t, s, ig, ie, fit = align_to_groundtruth(t_gt, T_gt, t_est, T_est, align)
    res["alignment"] = {"kind": align, "R": np.asarray(R).tolist(), "t": np.asarray(t).tolist(), "s": float(s),
                        "rotation": "positions + orientations", **fit}
    frame_of_est = dict(zip(ie.tolist(), ig.tolist()))
    kf_p = run / "keyframes.txt"
    keyframes = set(read_keyframes(kf_p, len(t_est))) if kf_p.is_file() else set()
    map_p = run / "map.ply"
    if map_p.is_file():
        from slam_core.gaussians import GaussianMap

        gm = GaussianMap.load_ply(map_p)
        # sky Gaussians (flagged in map.ply by S3PO-GS) are drawn but have no surface: left out of the map metrics
        sky = gm.sky_mask()
        surf = gm.remove(sky) if bool(sky.any()) else gm
        res["sky_gaussians"] = int(sky.sum())
        # the reconstruction: each Gaussian's mean and 8 points at 1 sigma in its plane (a GMM map's
        # surface; for point-sized Gaussians these collapse onto the mean)
        P0, N0, _ = surf.surface_samples()
        P = s * P0 @ R.T + t
        N = N0 @ R.T
        eval_frames = sorted(set(ig.tolist()))[:: max(1, len(ig) // 50)]
        gt = None
        if hasattr(seq, "scene_points"):
            sp = seq.scene_points()
            G = np.stack([sp["x"], sp["y"], sp["z"]], 1).astype(np.float64)
            GN = np.stack([sp["nx"], sp["ny"], sp["nz"]], 1).astype(np.float64)
            seen = _visible_gt_points(seq, G, eval_frames)
            gt = (G, GN, sp["class"].astype(np.int64), seen)
        else:
            fused = _fused_gt(seq, eval_frames)
            gt = None if fused is None else (*fused, None)
        if gt is not None and len(gt[0]) and len(P):
            rec = reconstruction_metrics(P, gt[0], N, gt[1], complete_mask=gt[3])
            res.update(rec)
            res["map_gaussians"] = len(gm)
            if gt[2] is not None and bool((surf.class_ids >= 0).any()):
                from scipy.spatial import cKDTree

                labelled = np.tile(surf.class_ids.numpy() >= 0, 9)
                cls_rep = np.tile(surf.class_ids.numpy(), 9)
                G_seen = gt[0] if gt[3] is None else gt[0][gt[3]]
                cls_seen = gt[2] if gt[3] is None else gt[2][gt[3]]
                _, j = cKDTree(P[labelled]).query(G_seen, workers=-1)  # each seen GT point takes its nearest Gaussian's class
                res.update(semantic_metrics(cls_rep[labelled][j], cls_seen))
        # held-out frames rendered from the estimated poses
        import torch

        held = evenly_spaced([k for k in range(len(t_est)) if k not in keyframes and k in frame_of_est],
                               max_render_frames)
        if held and len(gm):
            ps, ss, lp = [], [], []
            for k in held:
                f = seq[frame_of_est[k]]
                out = gm.render(seq.camera, torch.from_numpy(T_est[k]).float())
                img = out.color.clamp(0, 1).numpy()
                ref = f.rgb.astype(np.float64) / 255.0
                # a static map cannot show the moving objects: their pixels are left out (generate --dynamic)
                static = ~f.extras["dynamic"] if "dynamic" in f.extras else None
                ps.append(psnr(img, ref, mask=static))
                ss.append(ssim(img, ref, mask=static))
                if lpips_fn is not None:
                    lp.append(lpips_fn(img, ref))
            res["psnr"], res["ssim"], res["render_frames"] = float(np.mean(ps)), float(np.mean(ss)), len(held)
            if getattr(seq, "movers", None):
                res["render_pixels"] = "static (moving objects left out)"
            if lp:
                res["lpips"], res["lpips_net"] = float(np.mean(lp)), lpips
    if plots:
        res["plots"] = [str(p.relative_to(run)) for p in plot_trajectory(m, run / "plots")]  # relocatable
    write_text_atomic(run / "metrics.json", json.dumps(res, indent=2) + "\n")
    return res
