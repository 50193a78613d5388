"""Map, image and semantic metrics on cases with known answers; blendslam eval on a synthetic run."""

import json

from pathlib import Path

import numpy as np
import pytest
import torch

from slam_core.data import BlendslamSequence
from slam_core.gaussians import GaussianMap
from slam_core.io.outdir import mark
from slam_core.io.tum import write_tum
from slam_core.metrics.geometry import psnr, reconstruction_metrics, semantic_metrics, ssim
from tests.conftest import run_cli


def test_reconstruction_metrics_known_answers():
    rng = np.random.default_rng(0)
    gt = rng.uniform(-1, 1, (4000, 3))
    same = reconstruction_metrics(gt, gt, np.tile([0, 0, 1.0], (4000, 1)), np.tile([0, 0, -1.0], (4000, 1)))
    assert same["accuracy_m"] == 0 and same["f1_5cm"] == 1 and same["normal_consistency"] == 1
    x, y = np.meshgrid(np.arange(-0.5, 0.5, 0.01), np.arange(-0.5, 0.5, 0.01))
    plane = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], 1)
    half = plane[plane[:, 0] < 0] + [0, 0, 0.1]  # half the plane, 10 cm off
    m = reconstruction_metrics(half, plane)
    assert m["accuracy_m"] == pytest.approx(0.1) and m["precision_5cm"] == 0 and m["precision_20cm"] == 1
    assert 0.6 < m["recall_20cm"] < 0.75 and m["f1_5cm"] == 0
    seen = plane[:, 0] < 0
    m2 = reconstruction_metrics(half, plane, complete_mask=seen)
    assert m2["recall_20cm"] == 1 and m2["completion_m"] == pytest.approx(0.1)
    with pytest.raises(ValueError):
        reconstruction_metrics(np.zeros((0, 3)), gt)


def test_psnr_ssim():
    a = np.full((32, 32, 3), 0.5)
    b = a + 0.1
    assert abs(psnr(b, a) - 20.0) < 1e-9 and psnr(a, a) == float("inf")
    rng = np.random.default_rng(1)
    img = rng.random((40, 40, 3))
    assert ssim(img, img) == pytest.approx(1.0) and ssim(np.clip(img + 0.2 * rng.normal(size=img.shape), 0, 1), img) < 0.9


def _ssim_3dgs(img1, img2, window_size=11, sigma=1.5):
    """SSIM as the 3DGS code (utils/loss_utils.py) and MonoGS's evaluation compute it, written here from
    its formula: a normalised 11-tap Gaussian (sigma 1.5) outer product, conv2d per channel with
    zero padding window_size // 2, C1 = 0.01^2, C2 = 0.03^2, the mean of the map."""
    import torch
    import torch.nn.functional as F

    x = torch.arange(window_size, dtype=torch.float64) - window_size // 2
    g = torch.exp(-x**2 / (2 * sigma**2))
    g = g / g.sum()
    w = (g[:, None] @ g[None, :]).expand(3, 1, window_size, window_size)
    t1 = torch.from_numpy(np.asarray(img1, np.float64)).permute(2, 0, 1)[None]
    t2 = torch.from_numpy(np.asarray(img2, np.float64)).permute(2, 0, 1)[None]
    conv = lambda a: F.conv2d(a, w, padding=window_size // 2, groups=3)  # noqa: E731
    mu1, mu2 = conv(t1), conv(t2)
    s11, s22, s12 = conv(t1 * t1) - mu1**2, conv(t2 * t2) - mu2**2, conv(t1 * t2) - mu1 * mu2
    C1, C2 = 0.01**2, 0.03**2
    m = ((2 * mu1 * mu2 + C1) * (2 * s12 + C2)) / ((mu1**2 + mu2**2 + C1) * (s11 + s22 + C2))
    return float(m.mean())


def test_ssim_equals_the_3dgs_implementation():
    rng = np.random.default_rng(3)
    a = rng.random((48, 64, 3))
    pairs = [(np.full((32, 32, 3), 0.6), np.full((32, 32, 3), 0.5)),  # the borders count, as upstream
             (np.clip(a + 0.1 * rng.normal(size=a.shape), 0, 1), a), (a[::-1].copy(), a)]
    import cv2

    from slam_core.data.readers import _read_color

    real = sorted((Path(__file__).resolve().parents[2] / "shared" / "data" / "7scenes-redkitchen-150-199" /
                   "rgbd-frames").glob("frame-*.color.png"))[:2]
    if len(real) == 2:  # a real frame against its neighbour (the shared data, where it is beside the checkout)
        f0, f1 = (cv2.resize(_read_color(p), (160, 120), interpolation=cv2.INTER_AREA) / 255.0 for p in real)
        pairs.append((f1, f0))
    for x, y in pairs:
        assert abs(ssim(x, y) - _ssim_3dgs(x, y)) < 1e-4


def test_training_loss_is_the_upstream_one():
    """The S3PO-GS colour loss: its SSIM is the 3DGS one (zero padding) and its D-SSIM term is upstream's
    (1 - lambda) L1 + lambda (1 - SSIM), lambda 0.2 by default, not (1 - SSIM) / 2."""
    import torch

    from slam_core.s3po.config import S3POConfig
    from slam_core.s3po.losses import dssim, photometric_loss

    rng = np.random.default_rng(4)
    a = rng.random((48, 64, 3))
    b = np.clip(a + 0.1 * rng.normal(size=a.shape), 0, 1)
    flat = (np.full((32, 32, 3), 0.6), np.full((32, 32, 3), 0.5))  # differs from reflect padding at the borders
    for x, y in [(b, a), flat]:
        tx, ty = torch.from_numpy(x), torch.from_numpy(y)  # float64: the comparison, not float32 rounding
        s = _ssim_3dgs(x, y)
        assert abs(float(dssim(tx, ty)) - (1 - s)) < 1e-4
        want = 0.8 * np.abs(x - y).mean() + 0.2 * (1 - s)
        assert abs(float(photometric_loss(tx, ty, 0.2)) - want) < 1e-4
    assert S3POConfig().lambda_dssim == 0.2


def test_ssim_loss_grouped_convolution_is_the_per_channel_one_to_the_bit():
    """ssim_map blurs the channels as one depthwise convolution: its value and its gradient equal, bit for bit,
    those of the channels as a batch through one 1-channel kernel (the 3DGS layout, ~20x slower backward)."""
    import torch
    import torch.nn.functional as F

    from slam_core.s3po.losses import _gauss_window, ssim_map

    def per_channel(img, ref):
        x, y = img.permute(2, 0, 1)[:, None], ref.permute(2, 0, 1)[:, None]
        w = _gauss_window()
        f = lambda a: F.conv2d(a, w, padding=5)  # noqa: E731
        mx, my = f(x), f(y)
        sxx, syy, sxy = f(x * x) - mx * mx, f(y * y) - my * my, f(x * y) - mx * my
        c1, c2 = 0.01**2, 0.03**2
        return ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx * mx + my * my + c1) * (sxx + syy + c2))

    torch.manual_seed(2)
    ref = torch.rand(40, 56, 3)
    grads = []
    for fn in (ssim_map, per_channel):
        img = (ref + 0.1 * torch.randn(40, 56, 3, generator=torch.Generator().manual_seed(3))).requires_grad_()
        s = fn(img, ref)
        assert s.shape == (3, 1, 40, 56)
        (s * torch.linspace(0, 1, s.numel()).reshape(s.shape)).sum().backward()
        grads.append((s.detach(), img.grad))
    assert torch.equal(grads[0][0], grads[1][0]) and torch.equal(grads[0][1], grads[1][1])


def test_semantic_metrics():
    gt = np.array([1, 1, 1, 2, 2, 3, 0])
    pred = np.array([1, 1, 2, 2, 2, 1, 5])
    m = semantic_metrics(pred, gt)  # class 0 ignored
    iou = [2 / 4, 2 / 3, 0.0]
    assert m["miou"] == pytest.approx(np.mean(iou))
    assert m["fmiou"] == pytest.approx((3 * iou[0] + 2 * iou[1] + 1 * iou[2]) / 6)
    assert m["semantic_accuracy"] == pytest.approx(4 / 6)


def test_blendslam_eval_on_a_synthetic_run(indoor_seq, tmp_path):
    """A 'run' whose trajectory is the ground truth in another similarity frame and whose map is
    the true surface: near-zero errors, F1 near 1, semantics exact; plots written."""
    seq = BlendslamSequence(indoor_seq)
    T = seq.groundtruth_poses()
    S = np.eye(4)
    S[:3, :3] = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
    S[:3, 3] = [2.0, -1.0, 0.5]
    scale = 0.5
    T_est = np.einsum("ij,njk->nik", S, T)
    T_est[:, :3, 3] *= scale
    run = tmp_path / "run"
    run.mkdir()
    write_tum(run / "trajectory.txt", seq.timestamps(), T_est)
    (run / "keyframes.txt").write_text("0\n2\n4\n6\n")
    sp = seq.scene_points()[::40]
    P = np.stack([sp["x"], sp["y"], sp["z"]], 1).astype(np.float64)
    N = np.stack([sp["nx"], sp["ny"], sp["nz"]], 1)
    Pe = scale * (P @ S[:3, :3].T + S[:3, 3])
    gm = GaussianMap.create(torch.tensor(Pe, dtype=torch.float32), scales=torch.full((len(P), 3), 1e-5),
                            colors=torch.tensor(np.stack([sp["red"], sp["green"], sp["blue"]], 1) / 255.0, dtype=torch.float32),
                            opacities=torch.full((len(P),), 0.9), normals=torch.tensor(N @ S[:3, :3].T, dtype=torch.float32),
                            class_ids=torch.tensor(sp["class"].astype(np.int64)))
    gm.save_ply(run / "map.ply")
    mark(run, "run", "complete")  # a hand-made run folder: its writer declares it finished
    r = run_cli("eval", "--run", run, "--data", indoor_seq, "--json")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["ate_rmse_m"] < 1e-6 and abs(res["scale"] - 1 / scale) < 1e-6 and res["scale_error"] > 0.9
    assert res["accuracy_m"] < 1e-4 and res["f1_20cm"] > 0.99 and res["normal_consistency"] > 0.9
    assert res["miou"] > 0.8 and 5 < res["psnr"] < 60 and res["render_frames"] == 4
    for p in res["plots"]:
        from slam_core.io.images import read_png

        assert read_png(run / p).shape[0] > 100
    assert json.loads((run / "metrics.json").read_text())["ate_rmse_m"] == res["ate_rmse_m"]
    bad = run_cli("eval", "--run", tmp_path, "--data", indoor_seq)
    assert bad.returncode == 2 and "not a finished run folder" in bad.stderr
    # LPIPS on request: a one-line error naming the missing backbone file, else a figure over the same renders
    no = run_cli("eval", "--run", run, "--data", indoor_seq, "--lpips", "alex", env={"TORCH_HOME": str(tmp_path / "th")})
    assert no.returncode == 2 and len(no.stderr.strip().splitlines()) == 1 and "internal error" not in no.stderr
    assert str(tmp_path / "th" / "hub" / "checkpoints" / "alexnet-owt-7be5be79.pth") in no.stderr
    import importlib.util

    if importlib.util.find_spec("lpips") is not None:  # make installs it (its linear heads)
        from slam_core.metrics.lpips import BACKBONE_FILES, backbone_features

        (tmp_path / "th" / "hub" / "checkpoints").mkdir(parents=True)
        torch.manual_seed(0)  # a random backbone in torchvision's layout: the ImageNet weights cannot be downloaded here
        torch.save({f"features.{k}": v for k, v in backbone_features("alex").state_dict().items()},
                   tmp_path / "th" / "hub" / "checkpoints" / BACKBONE_FILES["alex"])
        ok = run_cli("eval", "--run", run, "--data", indoor_seq, "--lpips", "alex", "--json",
                     env={"TORCH_HOME": str(tmp_path / "th")})
        assert ok.returncode == 0, ok.stderr
        lp = json.loads(ok.stdout.strip().splitlines()[-1])
        assert 0 < lp["lpips"] < 1 and lp["lpips_net"] == "alex" and lp["psnr"] == pytest.approx(res["psnr"])
    # sky Gaussians far behind the scene: flagged, they leave the map metrics alone; unflagged, they count
    from slam_core.metrics.evaluate import evaluate_run

    far = GaussianMap.create(torch.tensor(Pe[:50] * 40.0, dtype=torch.float32), scales=torch.full((50, 3), 1e-5),
                             sky=torch.ones(50, dtype=torch.bool))
    gm.concat(far).save_ply(run / "map.ply")
    flagged = evaluate_run(run, BlendslamSequence(indoor_seq), plots=False)
    assert flagged["sky_gaussians"] == 50 and flagged["map_gaussians"] == len(P) + 50
    assert flagged["accuracy_m"] == pytest.approx(res["accuracy_m"], abs=1e-9) and flagged["f1_20cm"] == res["f1_20cm"]
    unflagged = gm.concat(GaussianMap.create(far.means, scales=far.scales))
    unflagged.save_ply(run / "map.ply")
    counted = evaluate_run(run, BlendslamSequence(indoor_seq), plots=False)
    assert counted["sky_gaussians"] == 0 and counted["accuracy_m"] > 10 * max(res["accuracy_m"], 1e-3)


def test_the_map_is_aligned_with_the_orientations_where_a_straight_path_leaves_its_roll_free(indoor_seq, tmp_path):
    """An 8-frame, nearly straight path whose estimated positions carry 1 cm of noise (more than the
    path's spread off its line) and whose map is the true surface: aligned by positions alone the map
    turns about the path by whatever the noise says; the orientations pin that turn, and the map
    lands on the surface. The ATE stays the standard, positions-only one."""
    import slam_core.geometry.lie as lie
    from slam_core.metrics.evaluate import evaluate_run

    seq = BlendslamSequence(indoor_seq)
    T = seq.groundtruth_poses()
    rng = np.random.default_rng(3)
    T_est = T.copy()
    T_est[:, :3, 3] += rng.normal(scale=0.01, size=(len(T), 3))
    run = tmp_path / "run"
    run.mkdir()
    write_tum(run / "trajectory.txt", seq.timestamps(), T_est)
    sp = seq.scene_points()[::40]
    P = np.stack([sp["x"], sp["y"], sp["z"]], 1).astype(np.float64)
    GaussianMap.create(torch.tensor(P, dtype=torch.float32), scales=torch.full((len(P), 3), 1e-5)).save_ply(run / "map.ply")
    mark(run, "run", "complete")
    res = evaluate_run(run, seq, align="se3", plots=False, max_render_frames=0)  # (sim3: a scale from 8 noisy positions)
    al = res["alignment"]
    assert al["rotation"] == "positions + orientations" and al["spread"][1] < al["residual"]
    assert res["accuracy_m"] < 0.02 and res["precision_5cm"] > 0.95
    R0, t0, _ = lie.umeyama(T_est[:, :3, 3], T[:, :3, 3], False)  # what positions alone would have done
    P0 = P @ R0.T + t0
    off = np.linalg.norm(P0 - P, axis=1)
    assert np.median(off) > 5 * res["accuracy_m"] and al["rotation_change_deg"] > 1.0
    from slam_core.metrics.trajectory import evaluate_trajectory

    m = evaluate_trajectory(seq.timestamps(), T, seq.timestamps(), T_est, align="se3", max_dt=0.01)
    assert res["ate_rmse_m"] == pytest.approx(m.ate_rmse_m)
    assert res["ate_rmse_m"] == pytest.approx(np.sqrt(np.mean(np.sum((T_est[:, :3, 3] @ R0.T + t0 - T[:, :3, 3]) ** 2, 1))))


def test_evenly_spaced_spread_over_the_whole_sequence():
    from slam_core.metrics.evaluate import evenly_spaced

    cands = [k for k in range(200) if k % 3]  # 133 non-keyframes
    pick = evenly_spaced(cands, 30)
    assert len(pick) == 30 and pick[0] == cands[0] and pick[-1] == cands[-1]
    assert all(p in cands for p in pick) and pick == sorted(set(pick))
    gaps = np.diff([cands.index(p) for p in pick])
    assert gaps.min() >= 4 and gaps.max() <= 5  # even steps of 132 / 29 candidates
    assert evenly_spaced(cands[:7], 30) == cands[:7]
    assert evenly_spaced(cands, 0) == [] and evenly_spaced([], 5) == []
    assert evenly_spaced([4, 9], 1) == [4]
