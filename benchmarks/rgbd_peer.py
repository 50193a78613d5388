"""MonoEM-GS with the sensor prior against Open3D's frame-to-model RGB-D SLAM, same frames, one run.

    python benchmarks/rgbd_peer.py [--data ../shared/data/7scenes-redkitchen-150-199] [--voxel 0.01]
                                   [--fine-icp native,open3d]

Both systems get the same 50 real 7-Scenes frames (depth in mm, K = 585 / 320 / 240); ATE is the
SE(3)-aligned RMSE against the reference poses. MonoEM-GS runs with the scale held (the default with a
metric prior, ``scale auto``) once per tracking ICP variant (``--fine-icp``), and with a Sim(3) scale
estimated per frame (before) with the first;
the Sim(3) fit's scale and scale drift show what that estimate does. Last line: JSON with each
system's ATE and seconds per frame. Each system's clock covers its frames (reading them included), not its
one-time set-up: Open3D's import and model are made before its clock starts, and so are MonoEM-GS' imports
(torch, the pipeline) and the compiled extension's load, before its first run.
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
    ap.add_argument("--fine-icp", default="native,open3d",
                    help="tracking's coloured ICP variants (comma-separated) run with the scale held; the first also "
                         "with the scale estimated")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a MonoEM-GS option for every variant (e.g. motion_guess=photometric)")
    a = ap.parse_args()
    from blendslam.cli import _parse_sets

    sets = _parse_sets(a.set)
    icps = [v.strip() for v in a.fine_icp.split(",") if v.strip()]
    seq = open_sequence(a.data)
    T_gt, t_gt = seq.groundtruth_poses(), seq.timestamps()
    # Open3D's tracker starts at the identity: express the ground truth relative to frame 0 too
    T_gt0 = np.einsum("ij,njk->nik", np.linalg.inv(T_gt[0]), T_gt)
    P_o3d, spf_o3d = open3d_peer(seq, a.voxel)
    m_o3d = evaluate_trajectory(t_gt, T_gt0, t_gt, P_o3d, align="se3", associate=False)

    import slam_core.monoem.pipeline  # noqa: F401  (the one-time set-up, off the clock as Open3D's is)
    from slam_core.monoem.config import MonoEMConfig
    from slam_core.monoem.run import run_monoem
    from slam_core.raster._ext import load

    load()

    from slam_core.io.tum import read_tum

    ours = {}
    # the default with a sensor (auto = hold) per ICP variant, and per-frame Sim(3) scale as before
    for scale, icp in [("hold", v) for v in icps] + [("estimate", icps[0])]:
        with tempfile.TemporaryDirectory() as tmp:
            cfg = MonoEMConfig(**{"prior": "sensor", "features": "none", "input_stride": 1, "scale": scale,
                                  "fine_icp": icp, **sets})
            t0 = time.perf_counter()
            res = run_monoem(a.data, Path(tmp) / "run", cfg, progress=False, evaluate=False)
            spf = (time.perf_counter() - t0) / len(seq)
            t_est, T_est = read_tum(Path(tmp) / "run" / "trajectory.txt")
        m = evaluate_trajectory(t_gt, T_gt, t_est, T_est, align="se3", max_dt=0.01)
        m_sim3 = evaluate_trajectory(t_gt, T_gt, t_est, T_est, align="sim3", max_dt=0.01)
        ours[scale if scale == "estimate" else icp] = {"ate_m": m.ate_rmse_m, "s_per_frame": spf, "lost": res["lost"],
                       "scale": m_sim3.scale, "scale_drift": m_sim3.summary().get("scale_drift")}
    print(f"rgbd_peer: {len(seq)} frames of {Path(a.data).name}, {seq.camera.width}x{seq.camera.height}")
    print(f"{'system':<56}{'ATE (m)':>10}{'s/frame':>10}{'Sim(3) s':>10}{'drift':>8}")
    print(f"{'Open3D frame-to-model (1 cm)':<56}{m_o3d.ate_rmse_m:>10.4f}{spf_o3d:>10.3f}")
    rows = [(v, f"MonoEM-GS, sensor prior, {v} ICP (scale held)") for v in icps]
    rows.append(("estimate", f"MonoEM-GS, sensor prior, {icps[0]} ICP, scale per frame"))
    for key, label in rows:
        o = ours[key]
        drift = "n/a" if o["scale_drift"] is None else f"{100 * o['scale_drift']:.2f}%"
        print(f"{label:<56}{o['ate_m']:>10.4f}{o['s_per_frame']:>10.3f}{o['scale']:>10.4f}{drift:>8}")
    h, e = ours[icps[0]], ours["estimate"]
    print(json.dumps({"open3d_ate_m": round(m_o3d.ate_rmse_m, 5), "open3d_s_per_frame": round(spf_o3d, 3),
                      "monoem_fine_icp": icps[0], "monoem_set": sets, "monoem_ate_m": round(h["ate_m"], 5),
                      "monoem_s_per_frame": round(h["s_per_frame"], 3), "monoem_lost": h["lost"],
                      "monoem_scale_drift": h["scale_drift"],
                      "monoem_by_fine_icp": {v: {"ate_m": round(ours[v]["ate_m"], 5),
                                                 "s_per_frame": round(ours[v]["s_per_frame"], 3)} for v in icps},
                      "monoem_estimated_scale_ate_m": round(e["ate_m"], 5),
                      "monoem_estimated_scale_drift": e["scale_drift"], "frames": len(seq),
                      "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)}))


if __name__ == "__main__":
    main()
