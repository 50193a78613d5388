"""Rasterizer speed: the compiled CPU path against the pure-torch reference, same scene, same run.

Scene: Gaussians spread through a room-sized volume (a 6 x 5 x 2.8 m room: 70% on the walls, floor
and ceiling, 30% on boxes and floating clutter inside), 2-6 cm scales, opacities 0.3-1, seen from
inside at 320x240. Forward renders colour + depth + opacity (+ top-8 ids); forward + backward
differentiates a photometric + depth loss w.r.t. the pose delta, exposure and every Gaussian
parameter.

    python benchmarks/raster_speed.py [--sizes 20000,100000] [--repeats 5]

Last line: JSON with forward_ms, forward_backward_ms, reference_forward_backward_ms (20k case),
speedup, peak_rss_mb (the process after the compiled path's runs, 20k and 100k) and
reference_peak_rss_mb (after the reference too).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from slam_core.camera import PinholeCamera  # noqa: E402
from slam_core.geometry.rotations import look_at_rotation  # noqa: E402
from slam_core.raster import render  # noqa: E402


def room_gaussians(n: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    W, D, H = 6.0, 5.0, 2.8
    n_surf = int(0.7 * n)
    face = torch.randint(0, 6, (n_surf,), generator=g)
    u, v = torch.rand(n_surf, generator=g), torch.rand(n_surf, generator=g)
    p = torch.empty(n_surf, 3)
    p[:, 0], p[:, 1], p[:, 2] = u * W, v * D, torch.where(face == 0, 0.0, H)
    for k, (axis, val) in enumerate([(0, 0.0), (0, W), (1, 0.0), (1, D)]):
        m = face == k + 2
        p[m, axis] = val
        other = 1 - axis
        p[m, other] = (u[m] * (W if other == 0 else D))
        p[m, 2] = v[m] * H
    q = torch.rand(n - n_surf, 3, generator=g) * torch.tensor([W - 1, D - 1, 1.5]) + torch.tensor([0.5, 0.5, 0.1])
    means = torch.cat([p, q])
    quats = torch.randn(n, 4, generator=g)
    scales = torch.rand(n, 3, generator=g) * 0.04 + 0.02
    opac = torch.rand(n, generator=g) * 0.7 + 0.3
    colors = torch.rand(n, 3, generator=g)
    return means, quats, scales, opac, colors


def make_fns(params, cam, T, target):
    """Forward and forward+backward closures bound to this scene's tensors."""
    tau = torch.zeros(6, requires_grad=True)
    ex = torch.zeros(2, requires_grad=True)

    def fwd(backend):
        with torch.no_grad():
            return render(*params, cam, T, topk=8, backend=backend)

    def fwd_bwd(backend):
        out = render(*params, cam, T, pose_delta=tau, exposure=ex, backend=backend)
        loss = (out.color - target).abs().mean() + 0.1 * out.depth.mean()
        loss.backward()

    return fwd, fwd_bwd


def timed(fn, repeats):
    fn()  # warm-up (and, for the compiled path, the extension load)
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    ts.sort()
    return 1000 * ts[len(ts) // 2]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="20000,100000")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--reference-repeats", type=int, default=1)
    a = ap.parse_args()
    cam = PinholeCamera(320, 240, 260.0, 260.0, 159.5, 119.5)
    eye = torch.tensor([1.2, 1.0, 1.5], dtype=torch.float64)
    T = torch.eye(4)
    T[:3, :3] = torch.from_numpy(look_at_rotation(eye.numpy(), [4.5, 3.8, 1.0])).float()
    T[:3, 3] = eye.float()
    target = torch.rand(240, 320, 3, generator=torch.Generator().manual_seed(1))
    rows = []
    for n in [int(s) for s in a.sizes.split(",")]:
        fwd, fwd_bwd = make_fns([t.clone().requires_grad_() for t in room_gaussians(n)], cam, T, target)

        out = fwd("cpu")
        visible = int((out.radii > 0).sum())
        row = {"n": n, "visible": visible, "coverage": float(out.alpha.mean()),
               "forward_ms": timed(lambda: fwd("cpu"), a.repeats),
               "forward_backward_ms": timed(lambda: fwd_bwd("cpu"), a.repeats)}
        row["_fns"] = (fwd, fwd_bwd)
        rows.append(row)
    # the compiled path's memory is read before the reference runs (its dense blocks need far more)
    fast_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    for row in rows:
        fwd, fwd_bwd = row.pop("_fns")
        if row["n"] <= 20000:
            row["reference_forward_ms"] = timed(lambda: fwd("reference"), a.reference_repeats)
            row["reference_forward_backward_ms"] = timed(lambda: fwd_bwd("reference"), a.reference_repeats)
    print(f"raster_speed: 320x240, torch {torch.__version__}, {torch.get_num_threads()} threads, {os.cpu_count()} cores")
    print(f"{'gaussians':>10}{'visible':>9}{'cover':>7}{'fwd ms':>9}{'fwd+bwd ms':>12}{'ref fwd ms':>12}{'ref f+b ms':>12}{'speedup f+b':>13}")
    for r in rows:
        ref_f = r.get("reference_forward_ms")
        ref_fb = r.get("reference_forward_backward_ms")
        sp = f"{ref_fb / r['forward_backward_ms']:.1f}x" if ref_fb else "-"
        print(f"{r['n']:>10}{r['visible']:>9}{r['coverage']:>7.2f}{r['forward_ms']:>9.1f}{r['forward_backward_ms']:>12.1f}"
              f"{(f'{ref_f:.0f}' if ref_f else '-'):>12}{(f'{ref_fb:.0f}' if ref_fb else '-'):>12}{sp:>13}")
    first = rows[0]
    summary = {
        "n_gaussians": first["n"],
        "forward_ms": round(first["forward_ms"], 2),
        "forward_backward_ms": round(first["forward_backward_ms"], 2),
        "reference_forward_ms": round(first.get("reference_forward_ms", float("nan")), 1),
        "reference_forward_backward_ms": round(first.get("reference_forward_backward_ms", float("nan")), 1),
        "speedup_forward_backward": round(first.get("reference_forward_backward_ms", float("nan")) / first["forward_backward_ms"], 1),
        "forward_ms_100k": round(rows[-1]["forward_ms"], 2) if len(rows) > 1 else None,
        "forward_backward_ms_100k": round(rows[-1]["forward_backward_ms"], 2) if len(rows) > 1 else None,
        "peak_rss_mb": round(fast_rss, 1),
        "reference_peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1),
    }
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
