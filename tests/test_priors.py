"""Geometry priors: the simulated noise model, sensor, precomputed round trip, model adapters."""

import json
import sys
import types

import numpy as np
import pytest
import torch

from slam_core.camera import PinholeCamera
from slam_core.data import BlendslamSequence
from slam_core.data.sequence import Frame
from slam_core.priors import PriorError, make_prior
from slam_core.priors.adapters import dust3r_geometry, mapanything_geometry
from slam_core.priors.precomputed import PrecomputedPrior
from tests.conftest import run_cli


def test_clean_profile_is_ground_truth(indoor_seq):
    seq = BlendslamSequence(indoor_seq)
    frames = [seq[0], seq[3], seq[7]]
    b = make_prior("simulated:clean").predict(frames, pairs=[(1, 2)])
    for f, p in zip(frames, b.frames):
        np.testing.assert_allclose(p.depth, f.depth, rtol=1e-6)
        np.testing.assert_allclose(p.T_anchor_cam, np.linalg.inv(frames[0].T_world_cam) @ f.T_world_cam, atol=1e-9)
    m = b.matches[(1, 2)]
    assert len(m.uv_a) > 50
    # clean matches are exact reprojections: check a few against the geometry
    fa, fb = frames[1], frames[2]
    z = fa.depth[m.uv_a[:, 1].astype(int), m.uv_a[:, 0].astype(int)]
    P = fa.camera.backproject_depth(fa.depth)[m.uv_a[:, 1].astype(int), m.uv_a[:, 0].astype(int)]
    T = np.linalg.inv(fb.T_world_cam) @ fa.T_world_cam
    uv, _ = fb.camera.project(P @ T[:3, :3].T + T[:3, 3])
    assert np.median(np.linalg.norm(uv - m.uv_b, axis=1)) < 1e-3 and (z > 0).all()


def test_mapanything_profile_failure_modes(indoor_seq):
    seq = BlendslamSequence(indoor_seq)
    frames = [seq[0], seq[4], seq[7]]
    prior = make_prior("simulated:mapanything", seed=3)
    b1 = prior.predict(frames, pairs=[(1, 2)])
    b2 = prior.predict(frames)
    gt = frames[2].depth
    valid = gt > 0
    s1 = np.median(b1.frames[2].depth[valid] / gt[valid])
    s2 = np.median(b2.frames[2].depth[valid] / gt[valid])
    assert 0.8 < s1 < 1.2 and abs(s1 - s2) > 1e-4  # a scale error, different per batch
    # consecutive predictions of the same frame disagree beyond the scale (the low-frequency warp)
    ratio = (b1.frames[2].depth / s1) / (b2.frames[2].depth / s2)
    assert np.std(ratio[valid]) > 1e-3
    # confidence correlates with error: the most confident half is more accurate
    err = np.abs(b1.frames[2].depth / s1 - gt)[valid]
    conf = b1.frames[2].conf[valid]
    hi = conf > np.median(conf)
    assert err[hi].mean() < err[~hi].mean()
    # prior poses are noisy but close
    T_true = np.linalg.inv(frames[0].T_world_cam) @ frames[2].T_world_cam
    dt = np.linalg.norm(b1.frames[2].T_anchor_cam[:3, 3] / s1 - T_true[:3, 3])
    assert 1e-4 < dt < 0.3
    m = b1.matches[(1, 2)]
    assert len(m.uv_a) > 30 and m.conf.min() >= 0 and m.conf.max() <= 1
    # same seed, same outputs
    again = make_prior("simulated:mapanything", seed=3).predict(frames)
    np.testing.assert_array_equal(again.frames[1].depth, b1.frames[1].depth)


def test_simulated_needs_ground_truth_and_unknown_profile():
    cam = PinholeCamera(16, 12, 10.0, 10.0, 7.5, 5.5)
    f = Frame(0, 0.0, np.zeros((12, 16, 3), np.uint8), cam)
    with pytest.raises(PriorError, match="ground-truth depth"):
        make_prior("simulated:mast3r").predict([f])
    with pytest.raises(PriorError, match="unknown simulated-prior profile"):
        make_prior("simulated:perfect")
    with pytest.raises(PriorError, match="no sensor depth"):
        make_prior("sensor").predict([f])
    f.depth = np.zeros((12, 16), np.float32)
    with pytest.raises(PriorError, match="empty"):
        make_prior("sensor").predict([f])


def test_export_prior_reads_back_identically(indoor_seq, tmp_path):
    out = tmp_path / "prior"
    r = run_cli("export-prior", "--data", indoor_seq, "--prior", "simulated:mapanything", "--out", out, "--quiet")
    assert r.returncode == 0, r.stderr
    meta = json.loads((out / "prior.json").read_text())
    assert meta["frames"] == list(range(8)) and meta["source"]["profile"] == "mapanything"
    # the same export in-process (same seed) gives what the files hold, bit for bit
    from slam_core.priors.export import export_prior

    seq = BlendslamSequence(indoor_seq)
    written = export_prior(seq, make_prior("simulated:mapanything"), tmp_path / "again", progress=False)
    pre = PrecomputedPrior(out)
    for pf in written:
        back, T = pre.load_frame(pf.index)
        np.testing.assert_array_equal(back.depth, pf.depth)
        np.testing.assert_array_equal(back.conf, pf.conf)
        np.testing.assert_array_equal(back.pts_cam, pf.pts_cam)
        np.testing.assert_array_equal(T, pf.T_anchor_cam)
    b = pre.predict([seq[3], seq[4]], pairs=[(0, 1)])
    assert (0, 1) in b.matches and len(b.matches[(0, 1)].uv_a) > 0
    with pytest.raises(PriorError, match="no precomputed prior for frame"):
        pre.load_frame(99)
    with pytest.raises(PriorError, match="missing"):
        PrecomputedPrior(tmp_path)


# ---------------------------------------------------------------- adapters against stand-in modules

def plane_depth(cam: PinholeCamera):
    """A slanted plane n . p = c seen by ``cam``: depth at every pixel centre."""
    n = np.array([0.2, -0.1, 1.0])
    c = 2.0
    u, v = cam.pixel_grid()
    d = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u)], -1)
    return c / (d @ n)


def plane_points(cam):
    z = plane_depth(cam)
    return cam.backproject_depth(z).astype(np.float32)


@pytest.fixture
def stand_ins(monkeypatch, tmp_path):
    """Fake upstream packages with the exact keys and shapes of dust3r / mast3r / mapanything."""
    orig = PinholeCamera(640, 480, 500.0, 500.0, 319.5, 239.5)
    ckpt = tmp_path / "weights.pth"
    ckpt.write_bytes(b"fake")

    class FakeModel:
        @classmethod
        def from_pretrained(cls, path):
            assert path == str(ckpt)
            return cls()

        def to(self, device):
            return self

        def eval(self):
            return self

        def infer(self, views, memory_efficient_inference=False):
            out = []
            for k, v in enumerate(views):
                assert v["img"].shape == (1, 3, 392, 518) and v["data_norm_type"] == ["dinov2"]
                cam = mapanything_geometry(orig).camera
                pts = torch.from_numpy(plane_points(cam))[None]
                T = torch.eye(4)[None]
                T[0, 0, 3] = 0.1 * k
                out.append({"pts3d": pts, "pts3d_cam": pts, "depth_z": pts[..., 2:], "intrinsics": torch.from_numpy(cam.K)[None],
                            "camera_poses": T, "conf": torch.full((1, 392, 518), 5.0), "mask": torch.ones(1, 392, 518, 1),
                            "metric_scaling_factor": torch.ones(1)})
            return out

    def inference(pairs, model, device, batch_size=1, verbose=True):
        (v1, v2), = pairs
        H, W = v1["true_shape"][0]
        assert v1["img"].shape == (1, 3, H, W) and float(v1["img"].min()) >= -1 and float(v1["img"].max()) <= 1
        cam = dust3r_geometry(orig).camera  # the test's own copy of the documented preprocessing
        assert (W, H) == (cam.width, cam.height) == (512, 384)
        pts = torch.from_numpy(plane_points(cam))[None]
        desc = torch.randn(1, H, W, 24)
        pred = {"pts3d": pts, "conf": torch.full((1, H, W), 3.0), "desc": desc, "desc_conf": torch.full((1, H, W), 2.0)}
        return {"view1": v1, "view2": v2, "pred1": pred, "pred2": {**pred, "pts3d_in_other_view": pts}}

    def fast_reciprocal_NNs(d1, d2, subsample_or_initxy1=8, device="cpu", dist="dot", block_size=2**13):
        H, W = d1.shape[:2]
        y, x = np.mgrid[subsample_or_initxy1 // 2:H:subsample_or_initxy1, subsample_or_initxy1 // 2:W:subsample_or_initxy1]
        xy = np.stack([x.ravel(), y.ravel()], 1)
        return xy, xy.copy()

    mods = {
        "dust3r": types.ModuleType("dust3r"), "dust3r.inference": types.ModuleType("dust3r.inference"),
        "dust3r.model": types.ModuleType("dust3r.model"), "mast3r": types.ModuleType("mast3r"),
        "mast3r.model": types.ModuleType("mast3r.model"), "mast3r.fast_nn": types.ModuleType("mast3r.fast_nn"),
        "mapanything": types.ModuleType("mapanything"), "mapanything.models": types.ModuleType("mapanything.models"),
    }
    mods["dust3r.inference"].inference = inference
    mods["dust3r.model"].AsymmetricCroCo3DStereo = FakeModel
    mods["mast3r.model"].AsymmetricMASt3R = FakeModel
    mods["mast3r.fast_nn"].fast_reciprocal_NNs = fast_reciprocal_NNs
    mods["mapanything.models"].MapAnything = FakeModel
    for k, m in mods.items():
        monkeypatch.setitem(sys.modules, k, m)
    rgb = (np.random.default_rng(0).random((480, 640, 3)) * 255).astype(np.uint8)
    return orig, ckpt, Frame(5, 0.0, rgb, orig), Frame(6, 0.1, rgb, orig)


def test_dust3r_preprocessing_rule():
    g = dust3r_geometry(PinholeCamera(640, 480, 500.0, 500.0, 319.5, 239.5))
    assert (g.rw, g.rh, g.x0, g.y0, g.w, g.h) == (512, 384, 0, 0, 512, 384)
    g = dust3r_geometry(PinholeCamera(1241, 376, 718.0, 718.0, 607.0, 185.0))  # KITTI: crop both ways
    assert (g.rw, g.rh) == (512, 155) and (g.w, g.h) == (512, 144) and g.y0 == 5
    x, y = g.to_net(*g.to_orig(np.array([3.0, 100.0]), np.array([7.0, 50.0])))
    np.testing.assert_allclose(x, [3.0, 100.0]) and np.testing.assert_allclose(y, [7.0, 50.0])
    sq = dust3r_geometry(PinholeCamera(600, 600, 500.0, 500.0, 299.5, 299.5))
    assert (sq.w, sq.h) == (512, 384)


@pytest.mark.parametrize("name", ["mast3r", "dust3r", "mapanything"])
def test_adapters_convert_exactly(stand_ins, name):
    orig, ckpt, fa, fb = stand_ins
    prior = make_prior(f"{name}:{ckpt}")
    b = prior.predict([fa, fb], pairs=[(0, 1)] if prior.provides_matches else [])
    truth = plane_depth(orig)
    p = b.frames[0]
    covered = p.conf > 0
    assert covered.mean() > 0.95
    err = np.abs(p.depth - truth)[covered]
    assert np.percentile(err, 99) < 1e-3, np.percentile(err, 99)  # bilinear on a plane: exact up to rounding
    np.testing.assert_allclose(p.pts_cam[covered][:, 2], p.depth[covered])
    if name == "mapanything":
        assert abs(b.frames[1].T_anchor_cam[0, 3] - 0.1) < 1e-6
    if name == "mast3r":
        m = b.matches[(0, 1)]
        g = dust3r_geometry(orig)
        x, y = g.to_net(m.uv_a[:, 0], m.uv_a[:, 1])
        np.testing.assert_allclose(x % 8, 4, atol=1e-3)  # net-grid samples mapped back to original pixels
        np.testing.assert_allclose(m.uv_a, m.uv_b)
        assert ((m.conf > 0) & (m.conf < 1)).all()


def test_adapter_errors(monkeypatch, tmp_path):
    monkeypatch.delenv("BLENDSLAM_MAST3R_CKPT", raising=False)
    with pytest.raises(PriorError, match="no checkpoint"):
        make_prior("mast3r")
    with pytest.raises(PriorError, match="not found"):
        make_prior(f"dust3r:{tmp_path / 'nope.pth'}")
    (tmp_path / "w.pth").write_bytes(b"x")
    monkeypatch.setenv("BLENDSLAM_MAPANYTHING_CKPT", str(tmp_path / "w.pth"))
    monkeypatch.setitem(sys.modules, "mapanything", None)
    monkeypatch.setitem(sys.modules, "mapanything.models", None)
    with pytest.raises(PriorError, match="upstream package"):
        make_prior("mapanything")
    with pytest.raises(PriorError, match="unknown prior"):
        make_prior("vggt")


def test_simulated_batch_is_made_lazily_with_the_same_outputs():
    """A batch's frames are made when first read, each from its own seed: reading only the last gives the
    values of making all, an empty prediction fails when read, and slicing / iterating works."""
    from slam_core.camera import PinholeCamera
    from slam_core.data.sequence import Frame
    from slam_core.priors import make_prior
    from slam_core.priors.base import LazyFrames

    cam = PinholeCamera(32, 24, 30.0, 30.0, 15.5, 11.5)
    rng = np.random.default_rng(0)

    def frame(i, depth=None):
        T = np.eye(4)
        T[:3, 3] = [0.05 * i, 0, 0]
        d = rng.uniform(1.0, 3.0, (24, 32)).astype(np.float32) if depth is None else depth
        return Frame(i, 0.1 * i, np.zeros((24, 32, 3), np.uint8), cam, depth=d, T_world_cam=T)

    frames = [frame(i) for i in range(5)]
    lazy = make_prior("simulated:mapanything", seed=3).predict(frames)
    assert isinstance(lazy.frames, LazyFrames) and len(lazy.frames) == 5
    last = lazy.frames[-1]
    full = make_prior("simulated:mapanything", seed=3).predict(frames)
    every = list(full.frames)
    np.testing.assert_array_equal(last.depth, every[-1].depth)
    np.testing.assert_array_equal(last.conf, every[-1].conf)
    np.testing.assert_array_equal(last.T_anchor_cam, every[-1].T_anchor_cam)
    assert [f.index for f in full.frames[1:3]] == [1, 2]
    with pytest.raises(IndexError):
        full.frames[5]
    from slam_core.priors.base import PriorFrame

    made = []

    def make(k):
        made.append(k)
        conf = np.zeros((24, 32), np.float32) if k == 1 else np.ones((24, 32), np.float32)
        return PriorFrame(k, np.zeros((24, 32, 3), np.float32), np.ones((24, 32), np.float32), conf)

    frames_lazy = LazyFrames(3, make)
    frames_lazy[2], frames_lazy[2]
    assert made == [2]                                   # made once, on first read
    with pytest.raises(PriorError, match="empty"):      # and checked when made
        frames_lazy[1]


def test_noise_terms_equal_their_direct_forms():
    """The simulated prior's fast forms give the direct ones' values: the separable plane waves of the smooth
    field (cos(a + b) = cos a cos b - sin a sin b) to rounding, the edge-only flying-pixel mix and the
    per-row / per-column backprojection exactly."""
    from slam_core.priors.simulated import _smooth_field
    from slam_core.raster._ext import load

    h, w = 48, 64
    r1, r2 = np.random.default_rng(7), np.random.default_rng(7)
    y, x = np.mgrid[0:h, 0:w]
    direct = np.zeros((h, w))
    for _ in range(4):
        kx, ky = r2.uniform(0.3, 1.5) / w, r2.uniform(0.3, 1.5) / h
        direct += np.cos(2 * np.pi * (kx * x * r2.choice([-1, 1]) + ky * y) + r2.uniform(0, 2 * np.pi))
    direct /= 4
    fast = _smooth_field(r1, h, w)
    np.testing.assert_allclose(fast, direct, rtol=0, atol=1e-12)
    assert fast.std() > 0.1 and r1.random() == r2.random()  # a real field, and the stream left where it was

    z = np.full((h, w), 2.0)
    z[:, 30:] = 3.0          # a vertical edge (jumps to the left neighbour)
    z[20:, :10] = 1.0        # a horizontal one (jumps to the one above)
    z[20:, 30:] = 1.05       # both meet at (20, 30)
    r1, r2 = np.random.default_rng(3), np.random.default_rng(3)
    gx, gy = np.zeros_like(z, bool), np.zeros_like(z, bool)
    gx[:, 1:] = np.abs(np.diff(z, axis=1)) / np.minimum(z[:, 1:], z[:, :-1]) > 0.05
    gy[1:] = np.abs(np.diff(z, axis=0)) / np.minimum(z[1:], z[:-1]) > 0.05
    edge = (gx | gy) & (r2.random(z.shape) < 0.5)
    t = r2.uniform(0.2, 0.8, z.shape)
    other = np.where(gx, np.roll(z, 1, axis=1), np.roll(z, 1, axis=0))
    ref = np.where(edge, t * z + (1 - t) * other, z)
    ext = load()
    zc, code, n = ext.prior_base(torch.from_numpy(z), torch.from_numpy(r1.random(z.shape)), 0.5)
    e = torch.empty(0, dtype=torch.float64)
    out = ext.prior_depth(zc, code, torch.from_numpy(r1.uniform(0.2, 0.8, z.shape)), torch.from_numpy(z), e, e, e, e,
                          0.0, e, e, 0.0, 0.0, 0.1)[0].numpy()
    assert n == edge.sum() > 20 and np.array_equal(out, ref) and r1.random() == r2.random()
    assert (out[edge] > np.minimum(z, other)[edge]).all() and (out[edge] < np.maximum(z, other)[edge]).all()

    cam = PinholeCamera(w, h, 50.0, 52.0, 31.2, 23.7)
    d = np.random.default_rng(0).uniform(0.5, 4.0, (h, w)).astype(np.float32)
    u, v = cam.pixel_grid()
    ref = cam.unproject(np.stack([u, v], -1), d.astype(np.float64))
    assert np.array_equal(cam.backproject_depth(d), ref)
    assert np.array_equal(cam.backproject_depth(d, np.float32), ref.astype(np.float32))


# ---------------------------------------------------------------- the compiled prior against NumPy's
def _numpy_smooth_field(rng, h, w, n=4, periods=(0.3, 1.5)):
    x, y = np.arange(w), np.arange(h)
    f = np.zeros((h, w))
    t1, t2 = np.empty((h, w)), np.empty((h, w))
    for _ in range(n):
        kx, ky = rng.uniform(*periods) / w, rng.uniform(*periods) / h
        sx = rng.choice([-1, 1])
        a = 2 * np.pi * (kx * x * sx) + rng.uniform(0, 2 * np.pi)
        b = 2 * np.pi * (ky * y)
        np.multiply(np.cos(b)[:, None], np.cos(a), out=t1)
        np.multiply(np.sin(b)[:, None], np.sin(a), out=t2)
        np.subtract(t1, t2, out=t1)
        f += t1
    f /= n
    return f


def _numpy_flying(r, z, frac):
    h, w = z.shape
    gx = np.zeros((h, w), bool)
    gy = np.zeros((h, w), bool)
    for g, a, b in ((gx[:, 1:], z[:, 1:], z[:, :-1]), (gy[1:], z[1:], z[:-1])):
        jump, near = np.subtract(a, b), np.minimum(a, b)
        np.abs(jump, out=jump)
        np.divide(jump, near, out=jump)
        np.greater(jump, 0.05, out=g)
    edge = r.random(z.shape) < frac
    edge &= gx | gy
    if not edge.any():
        return z
    t = r.uniform(0.2, 0.8, z.shape)
    i, j = np.nonzero(edge)
    other = np.where(gx[i, j], z[i, j - 1], z[i - 1, j])
    out = z.copy()
    out[i, j] = t[i, j] * z[i, j] + (1 - t[i, j]) * other
    return out


def _numpy_frame(prior, f, first, b, s, T_anchor_world):
    """SimulatedPrior._frame as NumPy computed it before its per-pixel arithmetic was compiled: the reference."""
    from slam_core.priors.simulated import _small_pose

    p = prior.p
    r = prior._rng(b, 1, f.index)
    z_true = f.depth.astype(np.float64)
    valid = z_true > 0
    zmax = float(np.max(z_true, where=valid, initial=0.0)) if valid.any() else 10.0
    z = np.where(valid, z_true, 2.0 * zmax)
    h, w = z.shape
    if p.flying:
        z = _numpy_flying(r, z, p.flying)
    if p.warp:
        warp = _numpy_smooth_field(r, h, w)
        warp *= p.warp
        warp += 1.0
        z *= warp
    if p.region_frac:
        blobs = _numpy_smooth_field(r, h, w, 6, periods=(1.0, 4.0))
        sign = np.sign(_numpy_smooth_field(r, h, w, 2, periods=(0.5, 2.0)))
        z *= np.exp(np.where(blobs > np.quantile(blobs, 1.0 - p.region_frac), p.region_err * sign, 0.0))
    if p.noise or p.noise_z2:
        sd = p.noise * z + p.noise_z2 * z * z if p.noise_z2 else p.noise * z
        g = r.normal(size=z.shape)
        g *= sd
        z += g
    np.maximum(z, 1e-3, out=z)
    conf = np.where(valid, z_true, z)
    np.subtract(z, conf, out=conf)
    np.abs(conf, out=conf)
    np.divide(conf, p.conf_scale * z, out=conf)
    np.negative(conf, out=conf)
    np.exp(conf, out=conf)
    g = r.normal(size=conf.shape)
    g *= 0.1
    g += 1
    conf *= g
    np.clip(conf, 0.0, 1.0, out=conf)
    np.maximum(conf, 1e-3, out=conf)
    conf[~valid] = 0.05
    depth = (s * z).astype(np.float32)
    pts = f.camera.backproject_depth(depth, np.float32)
    T = T_anchor_world @ f.T_world_cam
    if not first and (p.pose_rot_deg or p.pose_trans):
        T = T @ _small_pose(r, p.pose_rot_deg, p.pose_trans)
    T = T.copy()
    T[:3, 3] *= s
    return pts, depth, conf.astype(np.float32), T


@pytest.mark.parametrize("profile", ["mapanything", "mast3r", "harsh", "mast3r-cal", "dust3r-cal", "clean"])
def test_compiled_prior_is_numpy_to_the_bit(profile):
    """Every output of the simulated prior (points, depth, confidence, pose) equals the NumPy code's bit for
    bit, on frames with sky (invalid) pixels, NaN depth, depth edges (flying pixels), float32 and float64 depth
    and an all-invalid frame, in a batch's first and later frames; and the random stream ends where NumPy's did."""
    from slam_core.priors.simulated import SimulatedPrior

    cam = PinholeCamera(64, 48, 55.0, 57.0, 31.7, 23.2)
    rng = np.random.default_rng(11)
    depths = []
    d = rng.uniform(1.0, 4.0, (48, 64)).astype(np.float32)
    d[:, 40:] += 2.5                 # an edge: flying-pixel candidates
    d[:8] = 0.0                      # sky
    d[30, 5] = np.nan                # a NaN pixel (invalid)
    depths.append(d)
    depths.append(rng.uniform(0.3, 9.0, (48, 64)))              # float64, all valid
    depths.append(np.zeros((48, 64), np.float32))               # nothing valid
    prior = SimulatedPrior(profile, seed=4)
    for b in range(2):
        s = 1.0 + 0.07 * b
        T_aw = np.linalg.inv(np.eye(4))
        for k, dep in enumerate(depths):
            T = np.eye(4)
            T[:3, 3] = [0.1 * k, -0.05, 0.02 * b]
            f = Frame(k, 0.1 * k, np.zeros((48, 64, 3), np.uint8), cam, depth=dep, T_world_cam=T)
            got = prior._frame(f, k == 0, b, s, T_aw)
            pts, depth, conf, T_ref = _numpy_frame(prior, f, k == 0, b, s, T_aw)
            assert got.pts_cam.dtype == np.float32 and got.depth.dtype == np.float32 and got.conf.dtype == np.float32
            assert np.array_equal(got.pts_cam, pts) and np.array_equal(got.depth, depth)
            assert np.array_equal(got.conf, conf) and np.array_equal(got.T_anchor_cam, T_ref)
    # the prediction is a real one: noisy where the profile adds noise, the sky marked unconfident
    out = prior._frame(Frame(0, 0.0, np.zeros((48, 64, 3), np.uint8), cam, depth=depths[0], T_world_cam=np.eye(4)),
                       True, 0, 1.0, np.eye(4))
    assert (out.conf[:8] == np.float32(0.05)).all() and (out.conf[9:] > 0.05).mean() > 0.5
    assert np.median(out.depth[:8]) > 1.5 * np.nanmax(depths[0])  # the sky placed far
    if profile != "clean":
        assert not np.array_equal(out.depth[9:], depths[0][9:])


def test_compiled_prior_kernels_refuse_bad_shapes():
    """A depth map that does not fit its camera is refused, and the kernels name the argument that does not fit (a
    one-line error, never a read past the buffer)."""
    from slam_core.priors.simulated import SimulatedPrior

    cam = PinholeCamera(64, 48, 55.0, 57.0, 31.7, 23.2)
    f = Frame(0, 0.0, np.zeros((48, 64, 3), np.uint8), cam, depth=np.ones((40, 64), np.float32), T_world_cam=np.eye(4))
    with pytest.raises(PriorError, match="depth is 64x40, its camera 64x48"):
        SimulatedPrior("mapanything")._frame(f, True, 0, 1.0, np.eye(4))
    ext = __import__("slam_core.raster._ext", fromlist=["load"]).load()
    z = torch.ones(4, 5, dtype=torch.float64)
    with pytest.raises(RuntimeError, match="rnd must have the depth's shape"):
        ext.prior_base(z, torch.ones(5, 4, dtype=torch.float64), 0.5)
    with pytest.raises(RuntimeError, match="depth must be a contiguous CPU Double"):
        ext.prior_base(z.float(), torch.empty(0, dtype=torch.float64), 0.5)
    w = torch.ones(4, 5, dtype=torch.float64)
    with pytest.raises(RuntimeError, match=r"ca, sa \[K, W\]"):
        ext.prior_depth(z, torch.empty(0), torch.empty(0), z, w, w, w, w, 0.01, torch.empty(0), torch.empty(0), 0.0, 0.0,
                        0.1)
    with pytest.raises(RuntimeError, match="code and t must have z's shape"):
        ext.prior_depth(z, torch.zeros(4, 4, dtype=torch.uint8), z, z, w, w, w, w, 0.0, torch.empty(0), torch.empty(0),
                        0.0, 0.0, 0.1)
