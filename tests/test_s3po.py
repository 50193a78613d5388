"""S3PO-GS: its geometric pieces on constructed inputs, the trainable map, and short end-to-end runs."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from slam_core.camera import PinholeCamera
from slam_core.s3po import align
from slam_core.s3po.config import PatchScaleParams, S3POConfig
from slam_core.s3po.model import TrainableGaussians
from tests.conftest import run_cli

FAST = ["--set", "init_iters=20", "--set", "map_iters=3", "--set", "map_iters_full=4", "--set", "color_refine_iters=5",
        "--set", "naive_track_iters=4"]


def _street_depth(h=120, w=160, seed=0):
    """A depth map with structure: a slanted ground plane, a wall and boxes, plus texture in depth."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:h, 0:w].astype(float)
    D = np.where(v > h / 2, 2.0 * h / np.maximum(v - h / 2, 1), 30.0)
    D = np.minimum(D, 30.0) + 3 * (u > w * 0.7) * (v < h * 0.8)
    for _ in range(6):
        x, y, s = rng.integers(0, w - 20), rng.integers(0, h - 20), rng.uniform(0.5, 2)
        D[y:y + 20, x:x + 20] *= s
    return D + 0.3 * np.sin(u / 3) * np.cos(v / 4)


@pytest.mark.parametrize("true_s", [0.7, 1.0, 1.35])
def test_patch_scale_recovers_the_scale_under_noise_and_outliers(true_s):
    rng = np.random.default_rng(1)
    D_r = _street_depth()
    D_p = D_r / true_s * (1 + 0.01 * rng.normal(size=D_r.shape))
    bad = rng.random(D_r.shape) < 0.1            # 10% wild pixels (flying pixels, wrong depth)
    D_p[bad] *= rng.uniform(0.3, 3.0, bad.sum())
    valid = np.ones_like(D_r, bool)
    sa = align.patch_scale(D_r, D_p, valid, S3POConfig().params(PatchScaleParams))
    assert abs(sa.scale / true_s - 1) < 0.02, sa
    assert sa.patches_kept > 10 and sa.correct_frac >= 0.01
    # a naive global ratio of means is pulled away by the outliers
    assert abs(D_r.mean() / D_p.mean() / true_s - 1) > abs(sa.scale / true_s - 1)


def test_patch_scale_reports_failure_on_unrelated_depth():
    rng = np.random.default_rng(2)
    D_r = _street_depth()
    D_p = rng.uniform(1, 30, D_r.shape)  # nothing in common
    sa = align.patch_scale(D_r, D_p, np.ones_like(D_r, bool), S3POConfig().params(PatchScaleParams))
    assert sa.correct_frac < S3POConfig().min_correct_frac  # the caller falls back to matches


def test_match_scale_fallback():
    D_r = _street_depth()
    uv = np.stack(np.meshgrid(np.arange(4, 160, 8), np.arange(4, 120, 8)), -1).reshape(-1, 2).astype(float)
    s = align.match_scale(D_r, D_r / 1.25, uv, np.ones_like(D_r, bool))
    assert s == pytest.approx(1.25, rel=1e-6)
    assert align.match_scale(D_r, D_r, uv[:3], np.ones_like(D_r, bool)) is None  # too few matches


def test_point_replacement():
    D_r = np.full((4, 4), 10.0)
    D_p = np.full((4, 4), 10.5)       # within 15%: the map's depth stays
    D_p[0, 0] = 13.0                  # 23% off: replaced by the prior
    rv = np.ones((4, 4), bool)
    rv[1, 1] = False                  # the map renders nothing: the prior fills in
    pv = np.ones((4, 4), bool)
    pv[2, 2] = False                  # no confident prior: the map's depth stays
    hybrid, replaced = align.point_replacement(D_r, D_p, rv, pv, 0.15)
    assert hybrid[0, 0] == 13.0 and replaced[0, 0]
    assert hybrid[1, 1] == 10.5 and replaced[1, 1]
    assert hybrid[2, 2] == 10.0 and not replaced[2, 2]
    assert hybrid[3, 3] == 10.0 and replaced.sum() == 2


def test_lift_matches_gives_points_that_project_back():
    cam = PinholeCamera(64, 48, 50.0, 52.0, 31.0, 24.5)
    D = _street_depth(48, 64)
    T = np.eye(4)
    T[:3, 3] = [1.0, -2.0, 0.5]
    uv = np.array([[3.0, 4.0], [40.0, 30.0], [60.0, 45.0]])
    Pw, uv2 = align.lift_matches(uv, uv + 1, D, np.ones_like(D, bool), cam, T)
    pc = Pw - T[:3, 3]
    proj, z = cam.project(pc)
    np.testing.assert_allclose(proj, uv, atol=1e-9)
    np.testing.assert_allclose(z, D[uv[:, 1].astype(int), uv[:, 0].astype(int)])
    np.testing.assert_allclose(uv2, uv + 1)


def test_trainable_gaussians_keep_adam_state_aligned_through_edits():
    tg = TrainableGaussians({"means": 0.01, "scales": 0.01, "rotations": 0.01, "opacities": 0.01, "colors": 0.01})
    tg.add(np.arange(15, dtype=float).reshape(5, 3), np.full(5, 0.1), np.full((5, 3), 0.5), 0.5, kf=0)
    loss = (tg.means * torch.arange(5.0)[:, None]).sum()
    loss.backward()
    tg.step()
    st = tg.opt.state[tg.raw["means"]]["exp_avg"].clone()
    uid = tg.uid.clone()
    tg.remove(torch.tensor([False, True, False, True, False]))
    assert len(tg) == 3 and tg.uid.tolist() == uid[[0, 2, 4]].tolist()
    np.testing.assert_allclose(tg.opt.state[tg.raw["means"]]["exp_avg"].numpy(), st[[0, 2, 4]].numpy())
    tg.add(np.zeros((2, 3)), np.full(2, 0.1), np.zeros((2, 3)), 0.5, kf=1)
    assert len(tg) == 5 and tg.kf_birth.tolist() == [0, 0, 0, 1, 1] and len(set(tg.uid.tolist())) == 5
    assert tg.opt.state[tg.raw["means"]]["exp_avg"].shape == (5, 3)
    assert float(tg.opt.state[tg.raw["means"]]["exp_avg"][3:].abs().sum()) == 0
    # covisibility by uid: the rows whose uids a view saw, as np.isin finds them (removed uids ignored)
    seen = np.array([uid[1].item(), uid[2].item(), tg.uid[4].item()])
    assert tg.seen(seen).tolist() == np.isin(tg.uid.numpy(), seen).tolist() == [False, True, False, False, True]
    assert not tg.seen(np.zeros(0, np.int64)).any()


def test_restarted_optimizer_takes_full_first_steps():
    """After a phase of large gradients Adam's moments keep pushing the old way and damp small new gradients;
    restart_optimizer forgets them, so the next steps move each colour by its learning rate along the new
    gradient's sign (Adam's first steps)."""
    lr = 0.01
    tg = TrainableGaussians({"means": 0.0, "scales": 0.0, "rotations": 0.0, "opacities": 0.0, "colors": lr})
    tg.add(np.zeros((4, 3)), np.full(4, 0.1), np.full((4, 3), 0.5), 0.5, kf=0)
    w = torch.tensor([1.0, -1.0, 2.0, -2.0])[:, None]
    for _ in range(20):  # a phase with gradients 1000x larger
        (1000 * tg.colors * w).sum().backward()
        tg.step()
    before = tg.colors.detach().clone()
    (-1e-3 * tg.colors * w).sum().backward()  # a new phase: small gradients, the other way
    tg.step()
    old = (tg.colors.detach() - before) * torch.sign(w)  # the old moments still push the old way (< 0)
    assert float(old.max()) < -0.5 * lr
    tg.restart_optimizer()
    assert not tg.opt.state
    for _ in range(2):  # the restart also forgets the step count
        before = tg.colors.detach().clone()
        (-1e-3 * tg.colors * w).sum().backward()
        tg.step()
        np.testing.assert_allclose((tg.colors.detach() - before).numpy(), (lr * torch.sign(w)).expand(4, 3).numpy(),
                                   rtol=1e-3)
        assert tg.opt.state[tg.raw["colors"]]["exp_avg"].shape == (4, 3)


def test_densify_clones_small_and_splits_large_hot_gaussians():
    tg = TrainableGaussians({"means": 0.01, "scales": 0.01, "rotations": 0.01, "opacities": 0.01, "colors": 0.01})
    tg.add(np.array([[0, 0, 5.0], [1, 0, 5.0], [2, 0, 5.0]]), np.array([0.01, 1.0, 0.01]), np.full((3, 3), 0.5), 0.5, 0)
    tg.grad_accum[:] = torch.tensor([1.0, 1.0, 0.0])
    tg.grad_count[:] = 1
    cloned, split, pruned = tg.densify_and_prune(0.5, extent=10.0, min_opacity=0.005)
    assert (cloned, split) == (1, 1)
    assert len(tg) == 3 + 1 + 2 - 1  # + clone + two children - the split parent
    s = tg.scales.detach().max(-1).values
    assert float(s.max()) == pytest.approx(1.0 / 1.6, rel=1e-5)


def test_bounded_scales_stay_within_their_bound_through_steps_and_edits():
    """add(max_scale=...) bounds a Gaussian's scales after every step (how sky Gaussians are kept within the view
    they came from, ``sky_scale_cap``); unbounded rows move freely; the bounds follow removal and splitting."""
    tg = TrainableGaussians({"means": 0.0, "scales": 0.5, "rotations": 0.0, "opacities": 0.0, "colors": 0.0})
    tg.add(np.zeros((2, 3)), np.full(2, 0.1), np.full((2, 3), 0.5), 0.5, kf=0)
    tg.add(np.ones((2, 3)), np.full(2, 0.1), np.full((2, 3), 0.5), 0.5, kf=1, far=np.ones(2, bool),
           max_scale=np.array([0.2, 0.3]))
    assert tg.bounded and torch.isinf(tg.max_log_scale[:2]).all()
    for _ in range(5):  # every scale pushed to grow (lr 0.5 in log space: x1.65 a step)
        (-tg.scales.sum()).backward()
        tg.step()
    s = tg.scales.detach().max(-1).values
    assert float(s[0]) > 1.0 and float(s[1]) > 1.0  # unbounded
    np.testing.assert_allclose(s[2:].numpy(), [0.2, 0.3], rtol=1e-5)
    tg.remove(torch.tensor([True, False, True, False]))
    np.testing.assert_allclose(tg.max_log_scale.exp().numpy(), [np.inf, 0.3], rtol=1e-5)
    tg.grad_accum[:] = 1.0
    tg.grad_count[:] = 1
    tg.densify_and_prune(0.5, extent=1.0, min_opacity=0.005)  # both big and hot: split
    assert len(tg) == 4  # each parent's two children (parents removed), in the order [a, b, a, b]
    np.testing.assert_allclose(tg.max_log_scale.exp().numpy(), [np.inf, 0.3, np.inf, 0.3], rtol=1e-5)
    assert not TrainableGaussians({k: 0.0 for k in ("means", "scales", "rotations", "opacities", "colors")}).bounded


def test_config_rejects_unknown_parts():
    from slam_core.slam.config import ConfigError

    with pytest.raises(ConfigError, match="unknown ablation"):
        S3POConfig(ablate=("magic",))
    with pytest.raises(ConfigError, match="unknown align_reference"):
        S3POConfig(align_reference="rendered")
    with pytest.raises(ConfigError, match="unknown lift_depth"):
        S3POConfig(lift_depth="prior")
    assert not S3POConfig(baseline="naive").uses("scale-alignment")
    assert not S3POConfig(ablate=("geometry-loss",)).uses("geometry-loss")
    assert S3POConfig().uses("pnp")


def test_s3po_end_to_end_with_ablations_and_baseline(drive_tiny, tmp_path):
    out = tmp_path / "run"
    r = run_cli("run", "s3po", "--data", drive_tiny, "--out", out, "--ablate", "scale-alignment", "--baseline", "naive",
                "--quiet", "--json", *FAST)
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert set(res) == {"S3PO-GS", "w/o scale-alignment", "naive"}
    for name, m in res.items():
        assert m["frames"] == 6 and np.isfinite(m["ate_rmse_m"]) and m["gaussians"] > 0, name
    for sub in (out, out / "ablations" / "scale-alignment", out / "baselines" / "naive"):
        for f in ("trajectory.txt", "keyframes.txt", "map.ply", "config.json", "timings.json", "tracking.json",
                  "metrics.json"):
            assert (sub / f).is_file(), (sub, f)
        assert len((sub / "trajectory.txt").read_text().split("\n")) >= 6
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["system"] == "S3POConfig" and cfg["resolved_prior"] == "simulated:mast3r"
    assert json.loads((out / "baselines" / "naive" / "config.json").read_text())["baseline"] == "naive"
    assert "s_per_frame" not in res["S3PO-GS"] and res["S3PO-GS"]["ms_per_frame"] > 0
    # the full system tracks the tiny drive: Sim(3) ATE within 10% of the path
    assert res["S3PO-GS"]["ate_pct_path"] < 10.0
    # its sky Gaussians are flagged in map.ply and left out of the map metrics (counted beside them)
    from slam_core.gaussians import GaussianMap

    for sub in (out, out / "baselines" / "naive"):
        gm = GaussianMap.load_ply(sub / "map.ply")
        met = json.loads((sub / "metrics.json").read_text())
        assert gm.sky is not None and met["sky_gaussians"] == int(gm.sky.sum()) and met["map_gaussians"] == len(gm)
    assert json.loads((out / "metrics.json").read_text())["sky_gaussians"] > 0  # a street has sky


class _NoMatchPrior:
    """Wraps a prior and drops every match: PnP must fail and the run fall back, not crash."""

    name = "no-matches"

    def __init__(self, inner):
        self.inner = inner

    def predict(self, frames, pairs=()):
        from slam_core.priors.base import Matches

        b = self.inner.predict(frames, pairs)
        z = np.zeros((0, 2), np.float32)
        b.matches = {k: Matches(z, z, np.zeros(0, np.float32)) for k in b.matches}
        return b


def test_tracking_failure_falls_back_to_constant_velocity(drive_tiny):
    from slam_core.data import open_sequence
    from slam_core.priors import make_prior
    from slam_core.s3po.pipeline import S3POGS

    seq = open_sequence(drive_tiny)
    cfg = S3POConfig(init_iters=10, map_iters=2, map_iters_full=2, color_refine_iters=0, refine_iters=0)
    slam = S3POGS(cfg, seq.camera, _NoMatchPrior(make_prior("simulated:mast3r")))
    slam.run_first(seq[0])
    rs = [slam.step(seq[i]) for i in range(1, 4)]
    assert all(r.status == "pnp-failed" for r in rs)
    assert [e["event"] for e in slam.events if e["event"] == "pnp-failed"] == ["pnp-failed"] * 3
    # constant velocity from a standing start: the pose stays
    np.testing.assert_allclose(rs[0].T_world_cam, seq[0].T_world_cam, atol=1e-9)


@pytest.mark.parametrize("baseline", ["", "naive"])
def test_tracking_moves_the_pose_and_leaves_the_maps_gradients_alone(drive_tiny, baseline):
    """Photometric tracking differentiates only the pose and the exposure: the map's parameters get no gradient
    (a frame's tracking gradients once piled up in .grad and went into the next mapping step)."""
    from slam_core.data import open_sequence
    from slam_core.priors import make_prior
    from slam_core.s3po.pipeline import S3POGS

    seq = open_sequence(drive_tiny)
    cfg = S3POConfig(init_iters=10, map_iters=2, map_iters_full=2, color_refine_iters=0, baseline=baseline)
    slam = S3POGS(cfg, seq.camera, make_prior("simulated:mast3r"))
    slam.run_first(seq[0])
    assert all(p.grad is None for p in slam.model.raw.values())  # the initial mapping's steps clear theirs
    T0 = slam.results[-1].T_world_cam
    from slam_core.s3po.view import rgb_tensor

    rgb, mask = rgb_tensor(seq[1], slam.view.track_size)
    T, expo, rs = slam.tracker.refine(T0, 3, rgb, mask, torch.ones_like(mask))
    assert rs["refine_iters"] >= 1 and not np.allclose(T, T0)  # the pose moved
    assert all(p.grad is None for p in slam.model.raw.values())


@pytest.mark.parametrize("baseline", ["", "naive"])
def test_window_mapping_moves_keyframe_poses_only_where_asked(drive_tiny, baseline):
    """S3PO-GS' window mapping leaves the keyframes' poses as tracking gave them (pose_window=0: optimising them
    put a pitch drift into every drive); the naive baseline, as MonoGS, optimises the newest ones but never
    the first keyframe (it fixes the world frame); pose_window > 0 does the same for S3PO-GS."""
    from slam_core.data import open_sequence
    from slam_core.priors import make_prior
    from slam_core.s3po.pipeline import S3POGS

    seq = open_sequence(drive_tiny)
    for over in ({}, {"pose_window": 3}) if not baseline else ({},):  # naive reads naive_pose_window only
        cfg = S3POConfig(init_iters=10, map_iters=2, map_iters_full=2, color_refine_iters=0, kf_min_translation=0.01,
                         kf_translation=0.02, pnp_min_inliers=6, baseline=baseline, **over)
        slam = S3POGS(cfg, seq.camera, make_prior("simulated:mast3r"))
        slam.run_first(seq[0])
        for i in range(1, len(seq)):
            slam.step(seq[i])
            if len(slam.kfs) >= 3:
                break
        assert len(slam.kfs) >= 3
        before = [kf.T_world_cam.copy() for kf in slam.kfs.keyframes]
        slam.mapper.window_mapping(4)
        moved = [not np.array_equal(kf.T_world_cam, T) for kf, T in zip(slam.kfs.keyframes, before)]
        assert not moved[0]
        optimised = baseline == "naive" or over
        assert any(moved) == bool(optimised), (baseline, over, moved)


@pytest.mark.parametrize("over", [{}, {"align_reference": "keyframe"}, {"align_reference": "frame"},
                                  {"lift_depth": "render"}])
def test_alignment_references_and_lifting_depths_track(drive_tiny, over):
    from slam_core.data import open_sequence
    from slam_core.priors import make_prior
    from slam_core.s3po.pipeline import S3POGS

    seq = open_sequence(drive_tiny)
    cfg = S3POConfig(init_iters=20, map_iters=2, map_iters_full=2, color_refine_iters=0, kf_min_translation=0.01,
                     kf_translation=0.02, pnp_min_inliers=6, **over)
    slam = S3POGS(cfg, seq.camera, make_prior("simulated:mast3r"))
    slam.run_first(seq[0])
    rs = [slam.step(seq[i]) for i in range(1, len(seq))]
    assert all(np.isfinite(r.T_world_cam).all() for r in rs)
    scales = [r.stats["scale"] for r in rs if "scale" in r.stats]
    assert scales and all(0.5 < s_ < 2.0 for s_ in scales)   # the prior's per-batch scale is within ~10-30%
    # the camera moved forward as the ground truth did (within 50% of the distance over the tiny drive)
    d_est = np.linalg.norm(rs[-1].T_world_cam[:3, 3] - seq[0].T_world_cam[:3, 3])
    d_gt = np.linalg.norm(seq[len(seq) - 1].T_world_cam[:3, 3] - seq[0].T_world_cam[:3, 3])
    assert 0.5 * d_gt < d_est < 1.5 * d_gt


def test_constant_velocity_chain_stays_rigid():
    """A tracker that keeps failing extrapolates pose after pose; round-off in R must not compound
    (it once grew ~2.4x per frame until the poses overflowed, 40 frames into the naive baseline)."""
    from slam_core.geometry.rotations import matrix_from_quat_wxyz, nearest_rotation
    from slam_core.s3po.pipeline import S3POGS
    from slam_core.slam.results import FrameResult

    R = matrix_from_quat_wxyz(np.array([0.99, 0.05, -0.1, 0.02]) / np.linalg.norm([0.99, 0.05, -0.1, 0.02]))
    np.testing.assert_allclose(nearest_rotation(R * 1.01 + 1e-4), R, atol=2e-4)
    slam = S3POGS(S3POConfig(), PinholeCamera(64, 48, 100.0, 100.0, 32.0, 24.0), prior=None)
    Ta, Tb = np.eye(4), np.eye(4)
    Tb[:3, :3], Tb[:3, 3] = R @ (np.eye(3) + 1e-7 * np.ones((3, 3))), (0.8, 0.0, 0.05)   # slightly off SO(3)
    slam.results = [FrameResult(0, Ta, "init", True), FrameResult(1, Tb, "tracked", False)]
    for i in range(2, 300):
        slam.results.append(FrameResult(i, slam._constant_velocity(), "pnp-failed", False))
    T = slam.results[-1].T_world_cam
    assert np.isfinite(T).all()
    np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-9)
    # a constant screw motion: every step is the first one
    step = np.linalg.inv(slam.results[-2].T_world_cam) @ T
    np.testing.assert_allclose(step, np.linalg.inv(Ta) @ slam.results[1].T_world_cam, atol=1e-5)


def test_s3po_bad_input_is_one_line(drive_tiny, tmp_path):
    r = run_cli("run", "s3po", "--data", drive_tiny, "--out", tmp_path / "x", "--set", "ablate=warp-drive")
    assert r.returncode == 2 and "unknown ablation" in r.stderr and "Traceback" not in r.stderr
    r = run_cli("run", "s3po", "--data", drive_tiny, "--out", tmp_path / "y", "--baseline", "icp-append")
    assert r.returncode == 2 and "one baseline" in r.stderr
    r = run_cli("run", "s3po", "--data", tmp_path / "missing", "--out", tmp_path / "z")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1


def test_the_trainable_map_speaks_gaussian_maps_vocabulary():
    """Same field names as GaussianMap; each activation in one place; to_map carries the values over."""
    from dataclasses import fields as dc_fields

    from slam_core.gaussians import GaussianMap
    from slam_core.s3po.model import _PARAMS, ACTIVATIONS

    names = {f.name for f in dc_fields(GaussianMap)}
    assert set(_PARAMS) <= names and set(ACTIVATIONS) == set(_PARAMS) and "n_obs" in names
    tg = TrainableGaussians({k: 0.01 for k in _PARAMS})
    tg.add(np.random.default_rng(0).normal(size=(6, 3)), np.full(6, 0.05), np.full((6, 3), 0.7), 0.8, kf=2)
    tg.n_obs += 3
    gm = tg.to_map()
    for k in ("means", "scales", "opacities", "colors"):
        torch.testing.assert_close(getattr(gm, k), getattr(tg, k).detach())
    torch.testing.assert_close(gm.opacities, torch.full((6,), 0.8))
    torch.testing.assert_close(gm.scales, torch.full((6, 3), 0.05))
    assert gm.n_obs.tolist() == [3] * 6 and gm.kf_birth.tolist() == [2] * 6
    for k, (act, inv) in ACTIVATIONS.items():  # raw -> value -> raw is the identity
        torch.testing.assert_close(inv(act(tg.raw[k].detach())), tg.raw[k].detach(), atol=1e-5, rtol=1e-5)
