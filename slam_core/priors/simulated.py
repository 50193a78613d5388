"""``simulated``: a geometry prior made from ground truth with a seeded noise model.

It reproduces the failure modes the MonoEM-GS and S3PO-GS papers attribute to feed-forward
foundation models (parameters per profile in docs/priors.md):

1. a per-batch metric scale error ``s_b = exp(N(0, scale_sigma)) * exp(drift_b)``, where ``drift_b``
   is a random walk over batches (``scale_drift`` per batch) - the whole batch shares it;
2. a smooth low-frequency multiplicative warp per frame and batch (a few random 2D cosines of
   amplitude ``warp``), so two predictions of the same frame in consecutive batches disagree;
3. depth-dependent Gaussian noise ``sigma = noise * z`` (and ``noise_z2 * z^2``);
4. flying pixels: at depth discontinuities (relative jump > 5%) a fraction ``flying`` of pixels
   gets a depth between the two sides;
5. region errors (``region_frac`` > 0): a fraction ``region_frac`` of the image, in blobs a few per
   image wide, is off by a factor ``exp(+-region_err)`` - the heavy tail of the real models' errors
   (whole surfaces wrong) that the smooth terms cannot give;
6. confidence that falls with the (known) error: ``conf = exp(-|err| / (conf_scale * z))``, with
   a little noise, so thresholding it removes most of the bad pixels;
7. noisy prior poses relative to the anchor (``pose_rot_deg``, ``pose_trans`` of noise, and the
   batch scale applied to the translations);
8. matches between requested pairs: a grid of pixels in frame a (every ``match_step`` pixels)
   moved into frame b with the true geometry (a pixel on a moving object with that object's motion,
   as a matcher follows its texture), with pixel noise ``match_px`` and a fraction
   ``outliers`` replaced by random pixels (their confidence drawn lower, overlapping the inliers').

Pixels without ground-truth depth (sky) get a large depth (2x the frame's farthest valid depth)
and confidence 0.05, as a real model would still predict something there. ``unit_scale`` replaces
the metric scale by DUSt3R's normalisation: the batch is divided by the anchor frame's mean point
distance (times the scale error above), so the outputs have no metric scale at all.

The ``*-cal`` profiles are calibrated to published zero-shot errors of the real models
(slam_core.priors.calibration measures them; docs/priors.md "Calibration" has the tables).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from slam_core.geometry.poses import inverse_general, transform_points
from slam_core.priors.base import GeometryPrior, LazyFrames, Matches, PriorBatch, PriorError, PriorFrame


@dataclass(frozen=True)
class NoiseProfile:
    scale_sigma: float = 0.0
    scale_drift: float = 0.0
    warp: float = 0.0
    noise: float = 0.0
    noise_z2: float = 0.0
    flying: float = 0.0
    conf_scale: float = 0.02
    pose_rot_deg: float = 0.0
    pose_trans: float = 0.0
    match_step: int = 8
    match_px: float = 0.0
    outliers: float = 0.0
    region_frac: float = 0.0
    region_err: float = 0.0
    unit_scale: bool = False


PROFILES = {
    "clean": NoiseProfile(),
    "mapanything": NoiseProfile(scale_sigma=0.03, scale_drift=0.005, warp=0.01, noise=0.005, flying=0.5,
                                pose_rot_deg=1.0, pose_trans=0.02, match_px=0.7, outliers=0.1),
    "mast3r": NoiseProfile(scale_sigma=0.10, scale_drift=0.01, warp=0.02, noise=0.01, noise_z2=0.0005, flying=0.5,
                           pose_rot_deg=2.0, pose_trans=0.05, match_px=1.0, outliers=0.15),
    "harsh": NoiseProfile(scale_sigma=0.25, scale_drift=0.03, warp=0.05, noise=0.03, noise_z2=0.001, flying=0.8,
                          conf_scale=0.05, pose_rot_deg=5.0, pose_trans=0.15, match_px=2.0, outliers=0.4),
    # Calibrated profiles (docs/priors.md "Calibration"; measured by benchmarks/prior_calibration.py).
    # Only the depth and scale terms are calibrated; poses, matches and confidence keep the
    # uncalibrated profile's values, as no paper gives comparable numbers for them. Flying pixels are
    # off: their share of the pixels depends on the image resolution; the region errors carry the tail.
    # MapAnything (arXiv 2509.13414): Table 2 (two views, images only) scale rel 0.13; Table 4 (Robust
    # MVD, multi-view, images only, median-aligned) ScanNet rel 3.47 % / tau(1.03) 67.0 %, KITTI 4.04 / 60.3.
    "mapanything-cal": NoiseProfile(scale_sigma=0.16, scale_drift=0.005, warp=0.025, noise=0.025,
                                    noise_z2=0.0004, flying=0.0, region_frac=0.04, region_err=0.35,
                                    pose_rot_deg=1.0, pose_trans=0.02, match_px=0.7, outliers=0.1),
    # MASt3R (as a baseline in arXiv 2509.13414): Table 2 scale rel 0.38; Table 4 (multi-view,
    # median-aligned) ScanNet rel 4.30 % / tau(1.03) 64.0 %, KITTI 3.30 / 67.7 (a compromise: the noise
    # model is never better outdoors, MASt3R is). No depth table of MASt3R's own paper (arXiv 2406.09756) was found.
    "mast3r-cal": NoiseProfile(scale_sigma=0.45, scale_drift=0.01, warp=0.026, noise=0.026,
                               noise_z2=0.0, flying=0.0, region_frac=0.04, region_err=0.35,
                               pose_rot_deg=2.0, pose_trans=0.05, match_px=1.0, outliers=0.15),
    # DUSt3R 512 (arXiv 2312.14132): Table 2 left (monocular, zero-shot) NYUD-v2 AbsRel 6.50 % / delta
    # 94.09 %, KITTI 10.74 / 86.60; no metric scale (normalised pointmaps).
    "dust3r-cal": NoiseProfile(unit_scale=True, scale_drift=0.0, warp=0.04, noise=0.04,
                               noise_z2=0.0055, flying=0.0, region_frac=0.06, region_err=0.35,
                               pose_rot_deg=2.0, pose_trans=0.05, match_px=1.0, outliers=0.15),
}


def _waves(rng, h, w, n, periods):
    """The ``n`` random plane waves cos(a(x) + b(y)) of :func:`_smooth_field` (``periods`` across the image),
    as their per-column cosines and sines [n, w] and per-row ones [n, h] (cos a, sin a, cos b, sin b)."""
    x, y = np.arange(w), np.arange(h)
    ca, sa, cb, sb = np.empty((n, w)), np.empty((n, w)), np.empty((n, h)), np.empty((n, h))
    for k in range(n):
        kx, ky = rng.uniform(*periods) / w, rng.uniform(*periods) / h
        sx = (-1, 1)[rng.integers(0, 2)]  # rng.choice([-1, 1])'s draw, without its overhead
        a = 2 * np.pi * (kx * x * sx) + rng.uniform(0, 2 * np.pi)
        b = 2 * np.pi * (ky * y)
        ca[k], sa[k], cb[k], sb[k] = np.cos(a), np.sin(a), np.cos(b), np.sin(b)
    return ca, sa, cb, sb


def _smooth_field(rng, h, w, n=4, periods=(0.3, 1.5)):
    """Zero-mean field in about [-1, 1] from ``n`` random low-frequency cosines (``periods`` across).

    Each plane wave cos(a(x) + b(y)) is evaluated separably, cos a cos b - sin a sin b, from one cosine and
    sine per column and per row (the image's H x W cosines were most of the prior's time)."""
    ca, sa, cb, sb = _waves(rng, h, w, n, periods)
    f = np.zeros((h, w))
    t1, t2 = np.empty((h, w)), np.empty((h, w))
    for k in range(n):
        np.multiply(cb[k][:, None], ca[k], out=t1)
        np.multiply(sb[k][:, None], sa[k], out=t2)
        np.subtract(t1, t2, out=t1)
        f += t1
    f /= n
    return f


def _region_error(rng, h, w, frac, err):
    """Log-depth error: ``+-err`` on blobs covering a fraction ``frac`` of the image, 0 elsewhere."""
    blobs = _smooth_field(rng, h, w, 6, periods=(1.0, 4.0))
    sign = np.sign(_smooth_field(rng, h, w, 2, periods=(0.5, 2.0)))
    return np.where(blobs > np.quantile(blobs, 1.0 - frac), err * sign, 0.0)


def _small_pose(rng, rot_deg, trans):
    from slam_core.geometry.rotations import matrix_from_quat_wxyz

    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    ang = np.radians(rng.normal(0, rot_deg)) if rot_deg else 0.0
    T = np.eye(4)
    T[:3, :3] = matrix_from_quat_wxyz(np.r_[np.cos(ang / 2), np.sin(ang / 2) * axis])
    T[:3, 3] = rng.normal(0, trans, 3) if trans else 0.0
    return T


class SimulatedPrior(GeometryPrior):
    name = "simulated"
    provides_poses = True
    provides_matches = True

    def __init__(self, profile: str = "mapanything", seed: int = 0):
        if profile not in PROFILES:
            raise PriorError(f"unknown simulated-prior profile {profile!r} ({', '.join(PROFILES)})")
        self.profile_name, self.p, self.seed = profile, PROFILES[profile], seed
        self._drift = 0.0
        self._batch = 0

    def describe(self) -> dict:
        # the region / unit-scale terms only where used: the other profiles describe themselves as before
        terms = {k: v for k, v in asdict(self.p).items() if v or k not in ("region_frac", "region_err", "unit_scale")}
        return {"prior": "simulated", "profile": self.profile_name, "seed": self.seed, **terms}

    def _rng(self, *keys):
        return np.random.default_rng(np.random.SeedSequence([self.seed, *keys]))

    def predict(self, frames, pairs=()) -> PriorBatch:
        if not frames:
            raise PriorError("the prior needs at least one frame")
        for f in frames:
            if f.depth is None or f.T_world_cam is None:
                raise PriorError(f"the simulated prior needs ground-truth depth and poses (frame {f.index} has none)")
        p = self.p
        b = self._batch
        self._batch += 1
        rb = self._rng(b, 0)
        self._drift += rb.normal(0, p.scale_drift) if p.scale_drift else 0.0
        s = float(np.exp(rb.normal(0, p.scale_sigma) if p.scale_sigma else 0.0) * np.exp(self._drift))
        if p.unit_scale and (frames[0].depth > 0).any():  # DUSt3R: normalised by the anchor's mean point distance
            a = frames[0]
            s /= float(np.linalg.norm(a.camera.backproject_depth(a.depth)[a.depth > 0], axis=1).mean())
        T_anchor_world = np.linalg.inv(frames[0].T_world_cam)

        def make(k: int) -> PriorFrame:
            return self._frame(frames[k], k == 0, b, s, T_anchor_world)

        matches = {(a, c): self._matches(self._rng(b, 2, frames[a].index, frames[c].index), frames[a], frames[c])
                   for a, c in pairs}
        return PriorBatch(LazyFrames(len(frames), make), matches).check()

    def _frame(self, f, first: bool, b: int, s: float, T_anchor_world) -> PriorFrame:
        """Frame ``f``'s prediction in batch ``b`` (scale ``s``); its randomness is its own (seed, batch, index).

        The draws are made here, in the order the terms apply (flying pixels, warp, region error, noise,
        confidence, pose); the per-pixel arithmetic runs in the compiled extension (csrc/prior_cpu.cpp), the
        same operations in the same order as the NumPy code it replaced, so the prediction is that code's to
        the bit (tests/test_priors.py keeps the NumPy code and compares)."""
        import torch

        from slam_core.raster._ext import load

        p, ext = self.p, load()
        r = self._rng(b, 1, f.index)
        d = np.ascontiguousarray(f.depth, np.float64)
        depth = torch.from_numpy(d if d.flags.writeable else d.copy())  # (read only; torch wants writable memory)
        h, w = depth.shape
        cam = f.camera
        if (h, w) != (cam.height, cam.width):
            raise PriorError(f"frame {f.index}: depth is {w}x{h}, its camera {cam.width}x{cam.height}")
        empty = torch.empty(0, dtype=torch.float64)
        rnd = torch.from_numpy(r.random((h, w))) if p.flying else empty
        z, code, n_flying = ext.prior_base(depth, rnd, float(p.flying))
        # drawn for every pixel: the stream the later terms draw from stays put
        t = torch.from_numpy(r.uniform(0.2, 0.8, (h, w))) if n_flying else empty
        waves = [torch.from_numpy(v) for v in _waves(r, h, w, 4, (0.3, 1.5))] if p.warp else [empty] * 4
        region = torch.from_numpy(np.exp(_region_error(r, h, w, p.region_frac, p.region_err))) if p.region_frac else empty
        # (standard_normal: normal()'s draws, 0 + 1 z, without the loc / scale pass)
        g = torch.from_numpy(r.standard_normal((h, w))) if (p.noise or p.noise_z2) else empty
        z, c = ext.prior_depth(z, code, t, depth, *waves, float(p.warp), region, g, float(p.noise), float(p.noise_z2),
                               float(p.conf_scale))
        c = c.numpy()
        # confidence falls with the error: exp(-|z - z*| / (conf_scale z)), times 1 + 10 % noise; NumPy's exp
        # (its SIMD version's last bits differ from libm's on some CPUs)
        np.exp(c, out=c)
        g = torch.from_numpy(r.standard_normal((h, w)))
        out, pts, conf = (t.numpy() for t in ext.prior_outputs(z, torch.from_numpy(c), g, depth, float(s), float(cam.fx),
                                                                float(cam.fy), float(cam.cx), float(cam.cy)))
        T = T_anchor_world @ f.T_world_cam
        if not first and (p.pose_rot_deg or p.pose_trans):
            T = T @ _small_pose(r, p.pose_rot_deg, p.pose_trans)
        T = T.copy()
        T[:3, 3] *= s
        return PriorFrame(f.index, pts, out, conf, T)

    def _matches(self, r, fa, fb) -> Matches:
        p = self.p
        cam = fa.camera
        step = max(1, p.match_step)
        v, u = np.mgrid[step // 2:cam.height:step, step // 2:cam.width:step]
        u, v = u.ravel().astype(float), v.ravel().astype(float)
        z = fa.depth[v.astype(int), u.astype(int)].astype(np.float64)
        ok = z > 0
        X = cam.unproject(np.stack([u, v], 1), z)
        Q = transform_points(inverse_general(fb.T_world_cam) @ fa.T_world_cam, X)
        movers_a, movers_b = fa.extras.get("object_poses") or {}, fb.extras.get("object_poses") or {}
        if movers_a and fa.instance is not None:  # a point on a moving object is matched where the object took it
            inst = fa.instance[v.astype(int), u.astype(int)]
            for k, T_a in movers_a.items():
                on = inst == k
                if on.any() and k in movers_b:
                    M = inverse_general(fb.T_world_cam) @ movers_b[k] @ inverse_general(T_a) @ fa.T_world_cam
                    Q[on] = transform_points(M, X[on])
        uv, zq = fb.camera.project(Q)
        inb = ok & (zq > 0) & (uv[:, 0] >= 0) & (uv[:, 0] <= fb.camera.width - 1) & (uv[:, 1] >= 0) & (
            uv[:, 1] <= fb.camera.height - 1)
        # visibility: the point must not be hidden behind b's own surface
        ub, vb = np.round(uv[inb, 0]).astype(int), np.round(uv[inb, 1]).astype(int)
        zb = fb.depth[vb, ub]
        vis = np.zeros(len(u), bool)
        vis[np.nonzero(inb)[0]] = (zb > 0) & (np.abs(zb - zq[inb]) < 0.05 * zq[inb] + 0.02)
        ua, ubb = np.stack([u, v], 1)[vis], uv[vis]
        m = len(ua)
        if m == 0:
            return Matches(np.zeros((0, 2), np.float32), np.zeros((0, 2), np.float32), np.zeros(0, np.float32))
        ubb = ubb + r.normal(0, p.match_px, ubb.shape) if p.match_px else ubb
        conf = np.clip(r.uniform(0.5, 1.0, m), 0, 1)
        out = r.random(m) < p.outliers
        ubb[out] = np.stack([r.uniform(0, fb.camera.width - 1, out.sum()), r.uniform(0, fb.camera.height - 1, out.sum())], 1)
        conf[out] = r.uniform(0.1, 0.7, out.sum())
        return Matches(ua.astype(np.float32), ubb.astype(np.float32), conf.astype(np.float32))
