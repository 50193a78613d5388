"""MonoEM-GS: the EM step on known geometry, initialisation, a short end-to-end run, tracking loss."""

import json

import numpy as np
import pytest
import torch

from slam_core.gaussians import GaussianMap
from slam_core.monoem import gmm
from slam_core.monoem.config import MonoEMConfig
from slam_core.monoem.run import run_monoem
from slam_core.slam.points import Observation
from tests.conftest import run_cli


def plane_obs(n=4000, z=0.0, seed=0, normal=(0, 0, 1.0)):
    rng = np.random.default_rng(seed)
    P = np.c_[rng.uniform(-1, 1, (n, 2)), np.full(n, z)]
    N = np.tile(normal, (n, 1))
    return Observation(P, N, np.full((n, 3), 0.5), np.ones(n), np.zeros((n, 2)), None, np.full(n, 2.0))


def plane_map(offset=0.02):
    xs = np.arange(-0.9, 0.95, 0.1)
    X, Y = np.meshgrid(xs, xs)
    P = np.c_[X.ravel(), Y.ravel(), np.full(X.size, offset)]
    n = len(P)
    gm = GaussianMap.create(torch.tensor(P, dtype=torch.float32),
                            scales=torch.tensor([[0.05, 0.05, 0.01]]).repeat(n, 1),
                            normals=torch.tensor([[0, 0, 1.0]]).repeat(n, 1))
    gm.weight += 10
    return gm


def test_em_step_pulls_the_map_onto_the_observed_surface():
    from slam_core.monoem.config import EMParams

    cfg = MonoEMConfig().params(EMParams)
    gm = plane_map(0.02)
    for _ in range(5):
        gm, unexplained, st = gmm.em_step(gm, plane_obs(seed=_), cfg)
    z = gm.means[:, 2].numpy()
    assert np.abs(z).max() < 0.012 and st["fused"] > 3000 and unexplained.mean() < 0.05
    # gates: a far-away surface and a wrongly oriented one are not explained by this map
    _, un_far, _ = gmm.em_step(plane_map(0.0), plane_obs(z=0.5), cfg)
    _, un_tilt, _ = gmm.em_step(plane_map(0.0), plane_obs(normal=(1.0, 0, 0)), cfg)
    assert un_far.all() and un_tilt.all()


def test_compiled_em_pairs_equal_the_numpy_formulas():
    """The E-step's per-pair terms (csrc/monoem_cpu.cpp) against the NumPy einsums they replaced: distances
    and cosines to rounding, the feature cosine exactly where both gates pass and 0 elsewhere; any thread count
    gives the same bytes."""
    from slam_core.geometry.rotations import matrix_from_quat_wxyz
    from slam_core.raster._ext import load

    rng = np.random.default_rng(3)
    n, m, k, dim = 3000, 500, 8, 384
    P = rng.normal(size=(n, 3))
    N = rng.normal(size=(n, 3))
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    mu = rng.normal(size=(m, 3))
    nn = rng.integers(0, m, (n, k))
    cand = np.unique(nn)
    at = np.searchsorted(cand, nn)
    q = rng.normal(size=(len(cand), 4))
    Rg = matrix_from_quat_wxyz(torch.tensor(q / np.linalg.norm(q, axis=1, keepdims=True))).numpy()
    lam = rng.uniform(0.01, 1, (len(cand), 3)) ** 2
    nrm = rng.normal(size=(len(cand), 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    sig2 = rng.uniform(1e-4, 1e-2, n)
    fo = rng.normal(size=(n, dim)).astype(np.float32)
    F = rng.normal(size=(m, dim)).astype(np.float32)
    chi2, cosg = 30.0, 0.2

    d = P[:, None, :] - mu[nn]
    dl = np.einsum("nkji,nkj->nki", Rg[at], d)
    d2_ref = np.sum(dl * dl / (lam[at] + sig2[:, None, None]), axis=2)
    ncos_ref = np.einsum("ni,nki->nk", N, nrm[at])
    gate = (d2_ref < chi2) & (ncos_ref > cosg)
    fcos_ref = np.where(gate, np.einsum("nd,nkd->nk", fo.astype(np.float64), F[nn].astype(np.float64)), 0.0)
    assert 0.05 < gate.mean() < 0.95  # both gates matter in this draw

    t = torch.from_numpy
    ext = load()
    outs = []
    for threads in (1, 2):
        prev = torch.get_num_threads()
        torch.set_num_threads(threads)
        try:
            outs.append([o.numpy() for o in ext.em_pairs(t(P), t(N), t(sig2), t(nn), t(at), t(mu), t(Rg), t(lam),
                                                        t(nrm), t(fo), t(F), chi2, cosg)])
        finally:
            torch.set_num_threads(prev)
    d2, ncos, fcos = outs[0]
    assert np.allclose(d2, d2_ref, rtol=1e-12, atol=0) and np.allclose(ncos, ncos_ref, rtol=0, atol=1e-14)
    gate_k = (d2 < chi2) & (ncos > cosg)
    assert np.array_equal(gate_k, gate)
    assert np.all(fcos[~gate] == 0) and np.allclose(fcos, fcos_ref, rtol=0, atol=1e-3)
    assert all(np.array_equal(a, b) for a, b in zip(outs[0], outs[1]))
    # without features: no feature term; a bad index is refused
    empty = torch.empty(0, dtype=torch.float32)
    _, _, f0 = ext.em_pairs(t(P), t(N), t(sig2), t(nn), t(at), t(mu), t(Rg), t(lam), t(nrm), empty, empty, chi2, cosg)
    assert not f0.numpy().any()
    bad = nn.copy()
    bad[5, 2] = m
    with pytest.raises(RuntimeError, match="index out of range"):
        ext.em_pairs(t(P), t(N), t(sig2), t(bad), t(at), t(mu), t(Rg), t(lam), t(nrm), empty, empty, chi2, cosg)


def test_compiled_m_step_sums_are_numpys_bincounts_to_the_bit():
    from slam_core.raster._ext import load

    rng = np.random.default_rng(11)
    n, m, k = 4000, 700, 8
    P, C, N = rng.normal(size=(n, 3)), rng.uniform(0, 1, (n, 3)), rng.normal(size=(n, 3))
    conf = rng.uniform(0.2, 1, n).astype(np.float32)
    fuse = rng.uniform(size=n) < 0.7
    nn = rng.integers(0, m - 50, (n, k))  # the last 50 Gaussians get nothing
    r = rng.dirichlet(np.ones(k), n)
    mu = rng.normal(size=(m, 3))
    # the NumPy code the kernel replaced (gmm.em_step before csrc/monoem_cpu.cpp)
    w = r[fuse] * conf[fuse, None]
    idx, wf = nn[fuse].ravel(), w.ravel()
    X = np.repeat(P[fuse], k, axis=0)
    Dx = X - mu[idx]
    ref = [np.bincount(idx, wf, minlength=m)]
    ref += [np.bincount(idx, wf * X[:, c], minlength=m) for c in range(3)]
    ref += [np.bincount(idx, wf * Dx[:, a] * Dx[:, b], minlength=m) for a, b in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))]
    ref += [np.bincount(idx, wf * np.repeat(C[fuse][:, c], k), minlength=m) for c in range(3)]
    ref += [np.bincount(idx, wf * np.repeat(N[fuse][:, c], k), minlength=m) for c in range(3)]
    t = torch.from_numpy
    out = load().em_accumulate(t(P), t(C), t(N), t(conf.astype(np.float64)), t(fuse), t(nn), t(r), t(mu)).numpy()
    assert out.shape == (m, 16) and np.array_equal(out, np.stack(ref, 1)) and not out[-50:].any()


def test_compiled_robust_sim3_equals_the_numpy_fit():
    """The coarse alignment's trimmed Umeyama (moments and the 80th-percentile trim compiled) against the
    NumPy loop it replaced: the same kept pairs, the same Sim(3) to rounding, with and without scale."""
    from slam_core.geometry.lie import umeyama
    from slam_core.monoem.pipeline import _robust_sim3
    from slam_core.geometry.rotations import matrix_from_quat_wxyz

    rng = np.random.default_rng(7)
    src = rng.normal(size=(20001, 3)) + [0, 0, 3]
    R0 = matrix_from_quat_wxyz(torch.tensor([0.9, 0.1, -0.2, 0.3]) / np.linalg.norm([0.9, 0.1, -0.2, 0.3])).numpy()
    dst = 1.3 * src @ R0.T + [0.2, -0.1, 0.5] + 0.005 * rng.normal(size=src.shape)
    dst[::17] += rng.normal(size=dst[::17].shape)  # flying pixels
    for with_scale in (True, False):
        keep = np.ones(len(src), bool)
        for _ in range(3):
            R, t, s = umeyama(src[keep], dst[keep], with_scale=with_scale)
            r = np.linalg.norm(s * src @ R.T + t - dst, axis=1)
            keep = r <= np.percentile(r, 80)
        Rk, tk, sk = _robust_sim3(src, dst, with_scale=with_scale)
        assert np.allclose(Rk, R, atol=1e-12) and np.allclose(tk, t, atol=1e-12) and abs(sk - s) < 1e-12
    assert abs(sk - 1.0) == 0 and abs(_robust_sim3(src, dst)[2] - 1.3) < 1e-3
    with pytest.raises(ValueError, match="N >= 3"):
        _robust_sim3(src[:2], dst[:2])
    bad = dst.copy()
    bad[5, 1] = np.nan
    with pytest.raises(RuntimeError, match="non-finite point pair"):
        _robust_sim3(src, bad)


def _clusters_one_by_one(obs, labels, k, min_scale):
    """gaussians_from_clusters' rule cluster by cluster (the loop it was before it was vectorised): the reference."""
    out = []
    for j in range(k):
        idx = np.flatnonzero(labels == j)
        if len(idx) < 3:
            continue
        P = obs.pts[idx]
        mu = P.mean(0)
        D = P - mu
        S = D.T @ D / len(idx) + np.eye(3) * min_scale**2
        wk = np.exp(-0.5 * np.einsum("ni,ij,nj->n", D, np.linalg.inv(S), D))
        avg = (wk[:, None] * obs.feats[idx]).sum(0)
        avg /= max(np.linalg.norm(avg), 1e-12)
        n = obs.normals[idx].mean(0)
        out.append((mu, S, obs.colors[idx].mean(0), n / np.linalg.norm(n), obs.feats[idx][np.argmax(obs.feats[idx] @ avg)], len(idx)))
    return out


def test_clusters_become_gaussians_as_one_by_one():
    rng = np.random.default_rng(5)
    n, k = 6000, 400
    labels = rng.integers(0, k, n)
    labels[labels % 37 == 0] = 1  # empty clusters, and some of one or two points
    labels[:3] = [2 * 37, 3 * 37, 3 * 37]
    P = rng.normal(size=(k, 3))[labels] + 0.02 * rng.normal(size=(n, 3))
    N = rng.normal(size=(n, 3)) * 0.1 + [0, 0, 1]
    feats = rng.normal(size=(n, 16)).astype(np.float32)
    feats[labels == 5] = feats[np.flatnonzero(labels == 5)[0]]  # one feature for all members: every score ties
    obs = Observation(P, N / np.linalg.norm(N, axis=1, keepdims=True), rng.uniform(0, 1, (n, 3)), np.ones(n),
                      np.zeros((n, 2)), feats, P[:, 2].copy())
    gm = gmm.gaussians_from_clusters(obs, labels, np.zeros((k, 3)), 0.005, kf=4)
    ref = _clusters_one_by_one(obs, labels, k, 0.005)
    assert len(gm) == len(ref) and len(ref) < k - 10
    mu, S, col, nrm, f, cnt = (np.array(v) for v in zip(*ref))
    np.testing.assert_allclose(gm.means.numpy(), mu, atol=1e-6)
    np.testing.assert_allclose(gm.colors.numpy(), col, atol=1e-6)
    np.testing.assert_array_equal(gm.features.numpy(), f)
    np.testing.assert_array_equal(gm.weight.numpy(), cnt)
    np.testing.assert_allclose(gm.covariances().numpy(), S, atol=1e-7)
    np.testing.assert_allclose(gm.normals.numpy(), gmm._normals_from_cov(S, nrm), atol=1e-5)
    assert np.all(gm.kf_birth.numpy() == 4)
    assert gmm.gaussians_from_clusters(obs, np.arange(n) % (n // 2), np.zeros((n // 2, 3)), 0.005, 0) is None


@pytest.mark.parametrize("threads", [1, 2])
def test_nearest_is_the_exhaustive_search(threads):
    """The grid k-NN against brute force: the same neighbours in ascending distance, exact ties (duplicate points)
    by ascending index, on a volume, a plane, a line, one repeated point and queries far outside the points."""
    rng = np.random.default_rng(11)
    sets = {"volume": rng.uniform(-1, 2, (700, 3)), "plane": np.c_[rng.uniform(0, 4, (900, 2)), np.full(900, 1.5)],
            "line": np.c_[np.linspace(0, 1, 50), np.zeros(50), np.zeros(50)], "one": np.ones((9, 3))}
    sets["duplicates"] = np.repeat(rng.uniform(0, 1, (60, 3)), 3, axis=0)[rng.permutation(180)]
    old = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        for name, P in sets.items():
            Q = np.concatenate([P[:40] + rng.normal(0, 0.01, (min(40, len(P)), 3)), rng.uniform(-20, 20, (60, 3)), P[:5]])
            for k in sorted({1, 8, len(P)}):
                got = gmm.nearest(P, Q, k)
                d2 = ((Q[:, None, :] - P[None]) ** 2).sum(2)
                ref = np.lexsort((np.broadcast_to(np.arange(len(P)), d2.shape), d2), axis=1)[:, :k]
                np.testing.assert_array_equal(got, ref, err_msg=f"{name}, k={k}")
    finally:
        torch.set_num_threads(old)
    with pytest.raises(RuntimeError, match="k = 4 must be in"):
        gmm.nearest(np.zeros((3, 3)), np.zeros((1, 3)), 4)
    with pytest.raises(RuntimeError, match="non-finite query"):
        gmm.nearest(np.zeros((3, 3)), np.full((1, 3), np.nan), 1)


def test_kmeans_initialisation_counts():
    obs = plane_obs(n=2560)
    centres, labels = gmm.kmeans(obs.pts, 2560 // 128, seed=1)
    assert centres.shape == (20, 3) and labels.max() == 19
    gm = gmm.gaussians_from_clusters(obs, labels, centres, 0.005, kf=0)
    assert 15 <= len(gm) <= 20
    s = gm.scales.numpy()
    assert np.all(s.min(1) < 0.01) and np.all(s.max(1) > 0.05)  # flat Gaussians lying in the plane


def test_kmeans_is_lloyds_with_exact_nearest_centres():
    rng = np.random.default_rng(3)
    X = np.concatenate([rng.normal(c, 0.05, (400, 3)) for c in ((0, 0, 0), (1, 0, 0), (0, 1, 2), (3, 3, 3))])
    C, labels = gmm.kmeans(X, 12, iters=200, seed=2)  # to convergence
    d = ((X[:, None, :] - C[None]) ** 2).sum(2)
    np.testing.assert_array_equal(labels, d.argmin(1))  # converged: the labels are the final centres' nearest
    for j in np.unique(labels):
        np.testing.assert_allclose(C[j], X[labels == j].mean(0), atol=1e-12)
    C2, labels2 = gmm.kmeans(X, 12, iters=200, seed=2)
    assert C2.tobytes() == C.tobytes() and labels2.tobytes() == labels.tobytes()


def test_short_end_to_end_run_and_query(indoor_seq, tmp_path):
    run = tmp_path / "run"
    cfg = MonoEMConfig(buffer_size=3, input_stride=1)
    res = run_monoem(indoor_seq, run, cfg, progress=False)
    for name in ("trajectory.txt", "keyframes.txt", "map.ply", "map.state.npz", "config.json", "timings.json",
                 "metrics.json", "tracking.json"):
        assert (run / name).is_file(), name
    assert res["frames"] == 8 and res["lost"] == 0 and res["gaussians"] > 10
    assert res["ate_rmse_m"] < 0.1 and "f1_20cm" in res and "miou" in res
    conf = json.loads((run / "config.json").read_text())
    assert conf["resolved_prior"] == "simulated:mapanything" and conf["resolved_features"] == "labels"
    q = run_cli("query", "--run", run, "wall", "--threshold", "0.6", "--json")
    assert q.returncode == 0, q.stderr
    out = json.loads(q.stdout.strip().splitlines()[-1])
    assert out["matches"] > 0 and out["max_score"] > 0.6
    c = run_cli("query", "--run", run, "--classes", "wall,floor,table", "--json")
    assert c.returncode == 0 and sum(json.loads(c.stdout.strip().splitlines()[-1])["counts"].values()) == res["gaussians"]


class FlakyPrior:
    """Wraps a prior and fails on chosen frames, as an empty prediction would."""

    provides_poses, provides_matches, name = True, False, "flaky"

    def __init__(self, inner, bad):
        self.inner, self.bad = inner, set(bad)

    def predict(self, frames, pairs=()):
        from slam_core.priors import PriorError

        if frames[-1].index in self.bad:
            raise PriorError("empty prediction")
        return self.inner.predict(frames, pairs)


def test_tracking_loss_is_recorded_and_the_map_survives(indoor_seq):
    from slam_core.data import BlendslamSequence
    from slam_core.monoem.pipeline import MonoEMGS
    from slam_core.priors import make_prior

    seq = BlendslamSequence(indoor_seq)
    cfg = MonoEMConfig(buffer_size=3, input_stride=1, map_every=1)
    slam = MonoEMGS(cfg, seq.camera, FlakyPrior(make_prior("simulated:mapanything"), bad=[5]))
    slam.initialize([seq[0], seq[1], seq[2]])
    for i in (3, 4):
        slam.step(seq[i])
    n_before = len(slam.map)
    r = slam.step(seq[5])
    assert r.status == "lost" and not r.fused and "empty prediction" in r.stats["reason"]
    assert len(slam.map) == n_before and bool(torch.isfinite(slam.map.means).all())
    assert slam.step(seq[6]).status in ("tracked", "relocalized")


def test_cli_run_at_64x48_with_baselines(tmp_path):
    """The smallest case through the command line: generate 8 frames at 64x48, run MonoEM-GS and both
    baselines side by side, evaluate."""
    seq = tmp_path / "seq"
    g = run_cli("generate", "indoor", "--frames", 8, "--resolution", "64x48", "--samples", 2, "--no-denoise",
                "--seed", 3, "--surface-density", 300, "--quiet", "--out", seq)
    assert g.returncode == 0, g.stderr
    r = run_cli("run", "monoem", "--data", seq, "--out", tmp_path / "run", "--baseline", "naive", "--baseline",
                "icp-append", "--set", "buffer_size=3", "--set", "input_stride=1", "--set", "point_stride=1",
                "--quiet", "--json")
    assert r.returncode == 0, r.stderr
    table = json.loads(r.stdout.strip().splitlines()[-1])
    assert set(table) == {"MonoEM-GS", "naive", "icp-append"}
    for name, res in table.items():
        assert res["frames"] == 8 and "ate_rmse_m" in res, name
    # the naive baseline takes the prior's poses by design: no frame of it is lost
    assert table["naive"]["lost"] == 0 and table["MonoEM-GS"]["lost"] == 0
    naive_track = json.loads((tmp_path / "run" / "baselines" / "naive" / "tracking.json").read_text())
    assert {f["status"] for f in naive_track["frames"]} == {"init", "prior-pose"}
    assert "MonoEM-GS" in r.stdout and "naive" in r.stdout  # the side-by-side table
    assert (tmp_path / "run" / "baselines" / "naive" / "map.ply").is_file()
    bad = run_cli("run", "monoem", "--data", seq, "--out", tmp_path / "r2", "--set", "nonsense=1")
    assert bad.returncode == 2 and "unknown MonoEMConfig option" in bad.stderr


class _DriftingSensor:
    """Sensor depth whose batches disagree in scale by 0.2 % each (a metric prior as a system sees it: noisy)."""

    metric_exact = True
    name = "drifting-sensor"

    def __init__(self):
        from slam_core.priors import make_prior

        self.inner, self.k = make_prior("sensor"), 0

    def predict(self, frames, pairs=()):
        b = self.inner.predict(frames, pairs)
        f = 1.0 + 0.002 * self.k
        self.k += 1
        for pf in b.frames:
            pf.pts_cam, pf.depth = pf.pts_cam * f, pf.depth * f
        return b


def test_a_metric_prior_holds_the_scale(indoor_seq):
    """With a metric prior (sensor depth) every frame's Sim(3) scale is held at 1 (scale auto), whatever small
    scale disagreements its batches have; scale=estimate follows them and compounds them (what let the scale
    wander by 23 % over a 1000-frame real sequence)."""
    from slam_core.data import BlendslamSequence
    from slam_core.monoem.pipeline import MonoEMGS
    from slam_core.priors import make_prior

    seq = BlendslamSequence(indoor_seq)
    scales = {}
    for mode in ("auto", "estimate"):
        cfg = MonoEMConfig(buffer_size=3, input_stride=1, map_every=1, scale=mode)
        slam = MonoEMGS(cfg, seq.camera, _DriftingSensor())
        slam.initialize([seq[0], seq[1], seq[2]])
        res = [slam.step(seq[i]) for i in range(3, 8)]
        assert all(r.status in ("tracked", "relocalized") for r in res), [(r.status, r.stats) for r in res]
        scales[mode] = [r.stats.get("scale") for r in res]
        assert slam.hold_scale is (mode == "auto")
    assert all(abs(s - 1.0) < 1e-9 for s in scales["auto"]), scales
    assert all(s < 0.999 for s in scales["estimate"]), scales  # follows the batches' 0.2 % steps
    with pytest.raises(Exception, match="scale"):
        MonoEMConfig(scale="sometimes")
    sim = MonoEMGS(MonoEMConfig(), seq.camera, make_prior("simulated:mapanything"))
    assert sim.hold_scale is False  # a network's depth has a scale error: estimated per frame


class _BiasedOverlap(_DriftingSensor):
    """Sensor depth whose prediction of each batch's overlap frame (the newest buffered one) reads 0.5 % short, the
    rest of the batch true: a shape error of one view that a frame-to-frame scale chain compounds."""

    def predict(self, frames, pairs=()):
        b = self.inner.predict(frames, pairs)
        if len(b.frames) > 2:
            pf = b.frames[-2]
            pf.pts_cam, pf.depth = pf.pts_cam * 0.995, pf.depth * 0.995
        return b


def test_the_scale_is_referred_to_the_anchor_and_does_not_chain(indoor_seq):
    """anchor_scale = 0 takes each batch's scale from the overlap frame alone, so a 0.5 % error there compounds
    frame after frame (at 1 % the room is lost by the fifth frame); referred to the anchor's first prediction
    (anchor_scale = 1, the default) it does not move, and a half-and-half weight keeps it bounded (|log s| ->
    0.005) instead of growing."""
    from slam_core.data import BlendslamSequence
    from slam_core.monoem.pipeline import MonoEMGS

    seq = BlendslamSequence(indoor_seq)
    logs = {}
    for w in (0.0, 0.5, 1.0):
        cfg = MonoEMConfig(buffer_size=3, input_stride=1, map_every=1, scale="estimate", anchor_scale=w)
        slam = MonoEMGS(cfg, seq.camera, _BiasedOverlap())
        slam.initialize([seq[0], seq[1], seq[2]])
        res = [slam.step(seq[i]) for i in range(3, 8)]
        assert all(r.status in ("tracked", "relocalized") for r in res), [(r.status, r.stats) for r in res]
        logs[w] = np.log([r.stats["scale"] for r in res])
        if w > 0:
            assert all("scale_anchor" in r.stats and abs(r.stats["scale_anchor"] - 1) < 2e-3 for r in res), res
    assert logs[0.0][-1] > 0.022 and np.all(np.diff(logs[0.0]) > 0.004), logs  # compounds ~0.5 % a frame
    assert np.all(np.abs(logs[1.0]) < 2e-3), logs
    assert np.all(logs[0.5] < 0.0065) and logs[0.5][-1] > 0.004, logs  # bounded at ~0.5 %, not growing
    with pytest.raises(Exception, match="anchor_scale"):
        MonoEMConfig(anchor_scale=1.5)


def test_strided_pointmap_normals_equal_the_full_maps_at_those_pixels():
    """observe() computes normals only at the pixels it keeps: the same numbers as the full map's there."""
    from slam_core.slam.points import pointmap_normals

    rng = np.random.default_rng(0)
    for H, W in ((48, 64), (7, 9), (8, 8), (1, 5), (2, 3), (5, 1)):
        p = rng.normal(size=(H, W, 3))
        p[..., 2] += 5
        full = pointmap_normals(p)
        inner = full[1:-1, 1:-1]
        assert np.allclose(np.linalg.norm(inner, axis=-1), 1) and np.all(full[[0, -1]] == 0) and np.all(full[:, [0, -1]] == 0)
        assert np.all(np.sum(full * p, -1) <= 0)  # facing the camera
        for s in (1, 2, 3, 4, 5):
            assert np.array_equal(pointmap_normals(p, s), full[s // 2::s, s // 2::s]), (H, W, s)


def test_the_initial_frames_are_registered_not_taken_from_the_prior(indoor_seq):
    """The prior's relative poses of the initial batch carry noise (here 2 deg and 5 cm per frame, the mast3r
    profile's, on clean depth); init_register (opt-in) corrects each initial frame by point-to-plane ICP against
    the ones placed before it, so the first map and the trajectory's start hold the true relative poses, and
    without it they keep the prior's errors."""
    from slam_core.data import BlendslamSequence
    from slam_core.monoem.pipeline import MonoEMGS
    from slam_core.priors.simulated import NoiseProfile, SimulatedPrior

    seq = BlendslamSequence(indoor_seq)
    frames = [seq[0], seq[2], seq[4], seq[6]]
    G = seq.groundtruth_poses()
    rel = [np.linalg.inv(G[0]) @ G[f.index] for f in frames]
    errs = {}
    for reg in (False, True):
        prior = SimulatedPrior("clean", seed=1)
        prior.p = NoiseProfile(pose_rot_deg=2.0, pose_trans=0.05)
        slam = MonoEMGS(MonoEMConfig(buffer_size=3, init_register=reg), seq.camera, prior)
        out = slam.initialize(frames)
        t_err = [np.linalg.norm(r.T_world_cam[:3, 3] - g[:3, 3]) for r, g in zip(out, rel)]
        r_err = [np.degrees(np.arccos(np.clip((np.trace(r.T_world_cam[:3, :3].T @ g[:3, :3]) - 1) / 2, -1, 1)))
                 for r, g in zip(out, rel)]
        errs[reg] = (max(t_err), max(r_err))
        assert t_err[0] == 0 and r_err[0] < 1e-4  # the anchor is the world (float32 poses)
        if reg:
            assert all(np.isfinite(r.fitness) and r.fitness >= 0.3 for r in out[1:]), [r.fitness for r in out]
    assert errs[False][0] > 0.03 and errs[False][1] > 1.0, errs  # the prior's noise, kept
    assert errs[True][0] < 0.01 and errs[True][1] < 0.3, errs  # (measured: 2 mm, 0.05 deg)


def test_projective_fine_icp_tracks_as_open3ds(tmp_path):
    """fine_icp = "projective" (correspondences by projection into the submap binned in the frame's camera)
    tracks the same frames as Open3D's KD-tree coloured ICP: every frame tracked by the fine step (none
    relocalised: the relocalisation is Open3D's either way) and both trajectories near the truth (the world is
    the anchor's camera). 320x240: at 160x120 both fall to relocalisation."""
    from slam_core.data import BlendslamSequence
    from slam_core.monoem.pipeline import MonoEMGS
    from slam_core.priors import make_prior
    from synth.api import generate
    from synth.config import GenerateConfig

    n = 10
    generate(GenerateConfig("indoor", frames=n, seed=5, width=320, height=240, preset="fast"), tmp_path / "seq",
             progress=False)
    seq = BlendslamSequence(tmp_path / "seq")
    G = seq.groundtruth_poses()
    traj = {}
    for icp in ("open3d", "projective"):
        slam = MonoEMGS(MonoEMConfig(buffer_size=3, input_stride=1, map_every=1, fine_icp=icp), seq.camera,
                        make_prior("simulated:clean"))
        slam.initialize([seq[0], seq[1], seq[2]])
        res = [slam.step(seq[i]) for i in range(3, n)]
        assert all(r.status == "tracked" and r.fitness >= 0.3 for r in res), (icp, [(r.status, r.fitness) for r in res])
        traj[icp] = np.stack([slam.poses[i][:3, 3] for i in range(n)])
    truth = np.stack([(np.linalg.inv(G[0]) @ G[i])[:3, 3] for i in range(n)])
    err = {icp: float(np.linalg.norm(P - truth, axis=1).max()) for icp, P in traj.items()}
    # measured: Open3D's 2.5 cm at worst (a frame whose coloured ICP stopped short), projective 0.07 cm
    assert err["open3d"] < 0.03 and err["projective"] < 0.01, err
    with pytest.raises(Exception, match="fine_icp"):
        MonoEMConfig(fine_icp="kdtree")


def test_refinement_makes_the_start_consistent_with_the_finished_map(tmp_path):
    """refine_first: the initial frames carry the prior's pose noise (1 deg, 2 cm: the mapanything profile's, on
    clean depth) and the first map inherits it; after the last frame, the first n frames re-tracked against the
    finished map sit where the tracked frames put that map: the trajectory becomes one rigid copy of the truth
    (the world is the noisy first map's), which an aligned trajectory error sees. Off, nothing moves."""
    from slam_core.data import BlendslamSequence
    from slam_core.geometry.lie import umeyama
    from slam_core.monoem.pipeline import MonoEMGS
    from slam_core.priors.simulated import NoiseProfile, SimulatedPrior
    from synth.api import generate
    from synth.config import GenerateConfig

    n = 12
    generate(GenerateConfig("indoor", frames=n, seed=5, width=320, height=240, preset="fast"), tmp_path / "seq",
             progress=False)
    seq = BlendslamSequence(tmp_path / "seq")
    G = seq.groundtruth_poses()
    truth = np.stack([(np.linalg.inv(G[0]) @ G[i])[:3, 3] for i in range(n)])

    def ate(poses):
        P = np.stack([poses[i][:3, 3] for i in range(n)])
        R, t, _ = umeyama(P, truth, with_scale=False)
        return float(np.sqrt(np.mean(np.sum((P @ R.T + t - truth) ** 2, axis=1))))

    out = {}
    for rf in (0, n):
        prior = SimulatedPrior("clean", seed=1)
        prior.p = NoiseProfile(pose_rot_deg=1.0, pose_trans=0.02)
        slam = MonoEMGS(MonoEMConfig(buffer_size=3, input_stride=1, map_every=1, refine_first=rf), seq.camera, prior)
        slam.initialize([seq[0], seq[1], seq[2]])
        for i in range(3, n):
            assert slam.step(seq[i]).status == "tracked"
        before = ate(slam.poses)
        slam.finalize()
        res = {r.index: r.T_world_cam for r in slam.results}
        assert all(np.array_equal(res[i], slam.poses[i]) for i in range(n))  # what the run folder gets
        out[rf] = (before, ate(slam.poses), slam.refinement)
    assert out[0][0] == out[0][1] and out[0][2] == {}
    before, after, info = out[n]
    assert info["refined"] == n and info["refine_failed"] == 0, info
    # measured: 1.04 cm before (the initial frames 1-2 cm off the rest), 0.03 cm after
    assert before > 0.006 and after < 0.3 * before, (before, after)


def test_an_icp_that_slides_off_a_fitting_guess_keeps_the_guess(indoor_seq):
    """Where tracking's ICP ends below ``min_fitness`` (it can slide along a wall, pulled by shading: the rendered
    rooms with sensor depth), the frame keeps the guess it started from if the guess itself fits (an event records
    it); a guess that does not fit goes on to relocalisation as before. ``_fitness_at`` is the finest level's
    correspondence fraction where the points are: 1 for the map's own samples, near 0 a metre away."""
    from slam_core.data import BlendslamSequence
    from slam_core.monoem.pipeline import MonoEMGS
    from slam_core.priors import make_prior
    from slam_core.registration import PointSet

    seq = BlendslamSequence(indoor_seq)
    slide = np.eye(4)
    slide[0, 3] = 0.3
    for guess_fit in (0.8, 0.1):
        cfg = MonoEMConfig(buffer_size=3, input_stride=1, map_every=1)
        slam = MonoEMGS(cfg, seq.camera, make_prior("simulated:mapanything"))
        slam.initialize([seq[0], seq[1], seq[2]])
        own = PointSet(*slam.map.surface_samples(np.arange(len(slam.map))))
        away = np.eye(4)
        away[0, 3] = 1.0
        assert slam._fitness_at(own) == 1.0 and slam._fitness_at(own.transformed(away)) < 0.1
        slam.step(seq[3])
        guesses = []
        slam._fine_icp = lambda src, S: (guesses.append(S.copy()), (slide, 0.05))[1]  # slid 30 cm, lost its matches
        slam._fitness_at = lambda src: guess_fit
        r = slam.step(seq[4])
        events = [e for e in slam.events if e["event"] == "icp-diverged"]
        if guess_fit >= cfg.min_fitness:
            assert r.status == "tracked" and r.fitness == guess_fit and len(events) == 1
            assert events[0] == {"frame": seq[4].index, "event": "icp-diverged", "fitness": 0.05, "guess_fitness": 0.8}
            np.testing.assert_allclose(r.T_world_cam[:3, 3], guesses[0][:3, 3], atol=1e-9)  # the guess, not slid
        else:
            assert not events and r.status in ("relocalized", "lost")


def test_photometric_motion_guess_beats_a_noisy_prior_pose_and_damps_a_sliding_icp(indoor_seq):
    """motion_guess = "photometric": with the prior's relative poses 2 deg / 5 cm off (on clean depth), the initial
    frames placed by the odometry from one to the next sit much closer to the truth than the prior's poses put
    them; a tracking ICP correction that explains the image worse than the guess (here a forced 6 cm slide) is
    damped to ``photometric_alpha`` of itself (an event), where the default guess takes it whole."""
    from slam_core.data import BlendslamSequence
    from slam_core.monoem.pipeline import MonoEMGS
    from slam_core.priors.simulated import NoiseProfile, SimulatedPrior

    seq = BlendslamSequence(indoor_seq)
    G = seq.groundtruth_poses()
    slide = np.eye(4)
    slide[1, 3] = 0.06
    out = {}
    for guess in ("prior", "photometric"):
        prior = SimulatedPrior("clean", seed=3)
        prior.p = NoiseProfile(pose_rot_deg=2.0, pose_trans=0.05)
        cfg = MonoEMConfig(buffer_size=3, input_stride=1, map_every=1, motion_guess=guess, refine_first=0)
        slam = MonoEMGS(cfg, seq.camera, prior)
        init = slam.initialize([seq[0], seq[1], seq[2]])
        init_err = max(np.linalg.norm(r.T_world_cam[:3, 3] - (np.linalg.inv(G[0]) @ G[r.index])[:3, 3]) for r in init)
        slam.step(seq[3])
        guesses = []
        slam._fine_icp = lambda src, S: (guesses.append(S.copy()), (slide, 0.9))[1]
        r = slam.step(seq[4])
        assert r.status == "tracked" and (r.stats.get("guess") == "photometric") is (guess == "photometric"), r.stats
        moved = np.linalg.norm(r.T_world_cam[:3, 3] - guesses[0][:3, 3])
        out[guess] = (init_err, moved, [e for e in slam.events if e["event"] == "icp-damped"])
    assert out["prior"][1] == pytest.approx(0.06, abs=1e-6) and not out["prior"][2], out
    assert out["photometric"][1] == pytest.approx(0.2 * 0.06, abs=1e-6), out  # a translation: exactly a fifth
    assert [e["frame"] for e in out["photometric"][2]] == [seq[4].index], out
    assert out["photometric"][0] < 0.5 * out["prior"][0], out  # (measured 4.1 against 14.3 cm)
    with pytest.raises(Exception, match="motion_guess"):
        MonoEMConfig(motion_guess="imu")
