"""Trajectory metrics against evo on the same inputs, and on evo's published test pairs."""

import json
from pathlib import Path

import numpy as np
import pytest

from slam_core.geometry.lie import se3_exp
from slam_core.metrics.trajectory import evaluate_trajectory, match_timestamps, read_trajectory
from tests.conftest import run_cli

TRAJ = Path(__file__).resolve().parents[2] / "shared" / "data" / "trajectories"


def synthetic(n=120, seed=0):
    import torch

    rng = np.random.default_rng(seed)
    tau = torch.tensor(np.cumsum(rng.normal(scale=[0.02, 0.02, 0.02, 0.01, 0.01, 0.01], size=(n, 6)), 0))
    T_gt = se3_exp(tau).numpy()
    noise = se3_exp(torch.tensor(rng.normal(scale=[0.01] * 3 + [0.005] * 3, size=(n, 6)))).numpy()
    T_est = T_gt @ noise
    # the estimate lives in another frame and at another scale
    S = np.eye(4)
    S[:3, :3] = se3_exp(torch.tensor([0, 0, 0, 0.3, -0.2, 0.9], dtype=torch.float64)).numpy()[:3, :3]
    S[:3, 3] = [1.0, 2.0, -0.5]
    T_est = np.einsum("ij,njk->nik", S, T_est)
    T_est[:, :3, 3] *= 0.7
    t = np.arange(n) / 30.0
    return t, T_gt, t + 0.003, T_est


def evo_metrics(t_gt, T_gt, t_est, T_est, correct_scale, align=True):
    from evo.core import metrics, sync
    from evo.core.trajectory import PoseTrajectory3D

    ref = PoseTrajectory3D(poses_se3=list(T_gt), timestamps=np.asarray(t_gt))
    est = PoseTrajectory3D(poses_se3=list(T_est), timestamps=np.asarray(t_est))
    ref, est = sync.associate_trajectories(ref, est, max_diff=0.01)
    if align:
        est.align(ref, correct_scale=correct_scale)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    rpe = metrics.RPE(metrics.PoseRelation.translation_part, 1, metrics.Unit.frames, all_pairs=False)
    rpe.process_data((ref, est))
    rpe_r = metrics.RPE(metrics.PoseRelation.rotation_angle_deg, 1, metrics.Unit.frames, all_pairs=False)
    rpe_r.process_data((ref, est))
    S = metrics.StatisticsType
    return ape.get_statistic(S.rmse), ape.get_statistic(S.max), rpe.get_statistic(S.rmse), rpe_r.get_statistic(S.rmse)


@pytest.mark.parametrize("align", ["se3", "sim3"])
def test_agrees_with_evo(align):
    t_gt, T_gt, t_est, T_est = synthetic()
    m = evaluate_trajectory(t_gt, T_gt, t_est, T_est, align=align)
    ate, amax, rpe_t, rpe_r = evo_metrics(t_gt, T_gt, t_est, T_est, correct_scale=align == "sim3")
    assert abs(m.ate_rmse_m - ate) < 1e-6 and abs(m.ate_max_m - amax) < 1e-6
    assert abs(m.rpe_trans_m - rpe_t) < 1e-6 and abs(m.rpe_rot_deg - rpe_r) < 1e-6
    if align == "sim3":
        assert abs(m.scale - 1 / 0.7) < 0.05 and m.ate_rmse_m < 0.05


@pytest.mark.skipif(not TRAJ.is_dir(), reason="shared/data is not beside this checkout")
def test_published_evo_figures():
    cases = [("fr2_desk_groundtruth.txt", "fr2_desk_ORB.txt", "se3", 0.008119),
             ("freiburg1_xyz-groundtruth.txt", "freiburg1_xyz-ORB_kf_mono.txt", "sim3", 0.009755),
             ("KITTI_00_gt.txt", "KITTI_00_ORB.txt", "se3", 1.303450)]
    for gt, est, align, ref in cases:
        tg, Tg = read_trajectory(TRAJ / gt)
        te, Te = read_trajectory(TRAJ / est)
        m = evaluate_trajectory(tg, Tg, te, Te, align=align, associate=not gt.startswith("KITTI"))
        assert abs(m.ate_rmse_m - ref) < 5e-7, (gt, m.ate_rmse_m)


def test_match_timestamps_nearest_within_max_dt():
    ia, ib = match_timestamps([0.0, 0.1, 0.2, 0.3], [0.004, 0.096, 0.5], max_dt=0.01)
    assert ia.tolist() == [0, 1] and ib.tolist() == [0, 1]


def test_eval_traj_cli(tmp_path):
    from slam_core.io.tum import write_tum

    t_gt, T_gt, t_est, T_est = synthetic()
    write_tum(tmp_path / "gt.txt", t_gt, T_gt)
    write_tum(tmp_path / "est.txt", t_est, T_est)
    r = run_cli("eval-traj", tmp_path / "gt.txt", tmp_path / "est.txt", "--align", "sim3", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    m = evaluate_trajectory(t_gt, T_gt, t_est, T_est, align="sim3")
    assert abs(out["ate_rmse_m"] - m.ate_rmse_m) < 1e-9 and "rpe_trans_m" in out and "scale_error" in out
    assert "ATE" in r.stdout
    bad = run_cli("eval-traj", tmp_path / "gt.txt", tmp_path / "nope.txt")
    assert bad.returncode == 2 and "not found" in bad.stderr and "Traceback" not in bad.stderr
