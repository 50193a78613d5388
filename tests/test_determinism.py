"""Reproducibility: the same run twice at 2 threads gives byte-identical outputs, and the rasterizer's
gradients do not depend on the thread count (docs/raster.md, "Determinism")."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import pytest
import torch

from tests.conftest import ROOT

pytestmark = pytest.mark.reliability

OUTPUTS = ("trajectory.txt", "keyframes.txt", "map.ply", "map.state.npz")
_TIMING_KEY = re.compile(r"(^|_)(ms|s|sec|seconds|time|times|timing|timings|wall|elapsed)($|_)")


def _without_timings(o):
    """tracking.json minus wall-clock fields (keys such as "time_ms", "em_s", "timings")."""
    if isinstance(o, dict):
        return {k: _without_timings(v) for k, v in o.items() if not _TIMING_KEY.search(k.lower())}
    if isinstance(o, list):
        return [_without_timings(v) for v in o]
    return o


def _run_twice(system: str, data, tmp_path, *extra, threads: int = 2) -> tuple:
    """Two runs of ``blendslam run SYSTEM`` side by side (so the two also compete for the cores)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": str(threads)}
    outs = [tmp_path / f"{system}-{k}" for k in (1, 2)]
    procs = [subprocess.Popen([sys.executable, "-m", "blendslam", "run", system, "--data", str(data), "--out",
                               str(o), "--quiet", *extra], cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for o in outs]
    for p in procs:
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err[-2000:]
    return tuple(outs)


def _assert_identical(a, b):
    for name in OUTPUTS:
        assert (a / name).read_bytes() == (b / name).read_bytes(), f"{name} differs between two identical runs"
    ta, tb = (_without_timings(json.loads((d / "tracking.json").read_text())) for d in (a, b))
    assert ta == tb, "tracking.json (timings aside) differs between two identical runs"


def test_s3po_is_byte_identical_run_to_run_at_two_threads(drive_tiny, tmp_path):
    # shorter initialisation and colour refinement (the once-per-run stages) keep the test quick;
    # tracking, keyframes, window mapping, densification and pruning all still run
    _assert_identical(*_run_twice("s3po", drive_tiny, tmp_path, "--set", "init_iters=100", "--set",
                                  "color_refine_iters=20"))


def test_monoem_is_byte_identical_run_to_run_at_two_threads(indoor_seq, tmp_path):
    _assert_identical(*_run_twice("monoem", indoor_seq, tmp_path))


def _random_splats(n=3000, width=96, height=80, channels=4, seed=0):
    """2D Gaussians over the image, radii up to ~3 tiles, so most overlap several tiles."""
    g = torch.Generator().manual_seed(seed)
    means2d = torch.rand(n, 2, generator=g) * torch.tensor([width + 20.0, height + 20.0]) - 10.0
    sig = torch.rand(n, 2, generator=g) * 9.0 + 1.0
    rho = (torch.rand(n, generator=g) - 0.5) * 1.2
    a, c, b = sig[:, 0] ** 2, sig[:, 1] ** 2, rho * sig[:, 0] * sig[:, 1]
    det = a * c - b * b
    conics = torch.stack([c / det, -b / det, a / det], -1)
    radii = torch.ceil(3.0 * sig.max(-1).values).to(torch.int32)
    opac = torch.rand(n, generator=g) * 0.9 + 0.05
    feats = torch.rand(n, channels, generator=g)
    depths = torch.rand(n, generator=g) * 5.0 + 0.5
    depths[: n // 4] = depths[n // 4: n // 2]  # equal depths: their order must not depend on threads
    return means2d, conics, opac, feats, depths, radii


def _forward_backward():
    from slam_core.raster.rasterize import rasterize_cpu

    W, H = 96, 80
    m, cn, op, f, d, r = _random_splats(width=W, height=H)
    leaves = [t.clone().requires_grad_() for t in (m, cn, op, f)]
    out, alpha, ids, w = rasterize_cpu(*leaves, d, r, torch.zeros(f.shape[1]), W, H, 4)
    g = torch.Generator().manual_seed(1)
    loss = (out * torch.randn(out.shape, generator=g)).sum() + (alpha * torch.randn(alpha.shape, generator=g)).sum()
    loss.backward()
    return [t.detach() for t in (out, alpha, ids, w)] + [t.grad for t in leaves]


def test_rasterizer_is_bitwise_independent_of_the_thread_count():
    # torch.set_num_threads reaches the extension: both use the one libgomp that torch loads
    before = torch.get_num_threads()
    try:
        runs = {}
        for nt in (1, 2, 3, 2):
            torch.set_num_threads(nt)
            runs.setdefault(nt, []).extend(_forward_backward() for _ in range(3))
    finally:
        torch.set_num_threads(before)
    ref = runs[1][0]
    assert all(float(t.abs().sum()) > 0 for t in ref[4:]), "the gradients should not be all zero"
    for nt, results in runs.items():
        for res in results:
            for x, y in zip(ref, res):
                assert torch.equal(x, y), f"rasterizer output or gradient at {nt} threads differs from 1 thread"
