"""MonoEM-GS with the sensor prior against Open3D's frame-to-model RGB-D SLAM, same frames, one run.

    python benchmarks/rgbd_peer.py [--data ../shared/data/7scenes-redkitchen-150-199] [--voxel 0.01]

Both systems get the same 50 real 7-Scenes frames (depth in mm, K = 585 / 320 / 240); ATE is the
SE(3)-aligned RMSE against the reference poses. Last line: JSON with each system's ATE and
seconds per frame.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from slam_core.data import open_sequence  # noqa: E402
from slam_core.metrics.trajectory import evaluate_trajectory  # noqa: E402


def open3d_peer(seq, voxel: float, depth_max: float = 3.0):
    import open3d as o3d
    import open3d.core as o3c

    dev = o3c.Device("CPU:0")
    K = o3c.Tensor(seq.camera.K, o3c.float64)
    T = o3c.Tensor(np.eye(4), o3c.float64)
    model = o3d.t.pipelines.slam.Model(voxel, 16, 40000, T, dev)
    h, w = seq.camera.height, seq.camera.width
    inp = o3d.t.pipelines.slam.Frame(h, w, K, dev)
    ray = o3d.t.pipelines.slam.Frame(h, w, K, dev)
    poses = []
    t0 = time.perf_counter()
    for i in range(len(seq)):
        f = seq[i]
        depth_mm = np.round(f.depth * 1000.0).astype(np.uint16)
        inp.set_data_from_image("depth", o3d.t.geometry.Image(o3c.Tensor(depth_mm)))
        inp.set_data_from_image("color", o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(f.rgb))))
        if i > 0:
            r = model.track_frame_to_model(inp, ray, 1000.0, depth_max, 0.07)
            T = T @ r.transformation
        poses.append(T.cpu().numpy())
        model.update_frame_pose(i, T)
        model.integrate(inp, 1000.0, depth_max, 8.0)
        model.synthesize_model_frame(ray, 1000.0, 0.1, depth_max, 8.0, False)
    return np.stack(poses), (time.perf_counter() - t0) / len(seq)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data" / "7scenes-redkitchen-150-199"))
    ap.add_argument("--voxel", type=float, default=0.01)
    a = ap.parse_args()
    seq = open_sequence(a.data)
    T_gt, t_gt = seq.groundtruth_poses(), seq.timestamps()
    # Open3D's tracker starts at the identity: express the ground truth relative to frame 0 too
    T_gt0 = np.einsum("ij,njk->nik", np.linalg.inv(T_gt[0]), T_gt)
    P_o3d, spf_o3d = open3d_peer(seq, a.voxel)
    m_o3d = evaluate_trajectory(t_gt, T_gt0, t_gt, P_o3d, align="se3", associate=False)

    from slam_core.monoem.config import MonoEMConfig
    from slam_core.monoem.run import run_monoem

    with tempfile.TemporaryDirectory() as tmp:
        cfg = MonoEMConfig(prior="sensor", features="none", input_stride=1)
        t0 = time.perf_counter()
        res = run_monoem(a.data, Path(tmp) / "run", cfg, progress=False, evaluate=False)
        spf_ours = (time.perf_counter() - t0) / len(seq)
        from slam_core.io.tum import read_tum

        t_est, T_est = read_tum(Path(tmp) / "run" / "trajectory.txt")
    m_ours = evaluate_trajectory(t_gt, T_gt, t_est, T_est, align="se3", max_dt=0.01)
    print(f"rgbd_peer: {len(seq)} frames of {Path(a.data).name}, {seq.camera.width}x{seq.camera.height}")
    print(f"{'system':<32}{'ATE (m)':>10}{'s/frame':>10}")
    print(f"{'Open3D frame-to-model (1 cm)':<32}{m_o3d.ate_rmse_m:>10.4f}{spf_o3d:>10.3f}")
    print(f"{'MonoEM-GS, sensor prior':<32}{m_ours.ate_rmse_m:>10.4f}{spf_ours:>10.3f}")
    print(json.dumps({"open3d_ate_m": round(m_o3d.ate_rmse_m, 5), "open3d_s_per_frame": round(spf_o3d, 3),
                      "monoem_ate_m": round(m_ours.ate_rmse_m, 5), "monoem_s_per_frame": round(spf_ours, 3),
                      "monoem_lost": res["lost"], "frames": len(seq),
                      "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)}))


if __name__ == "__main__":
    main()
