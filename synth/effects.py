"""Sensor effects of ``blendslam generate``, in numpy (no bpy): the math, unit-testable without rendering.

The rendering hooks are in synth/api.py and synth/blender/*. Every effect is off by default; the
order of a frame's processing is (docs/dataset-format.md, "Sensor effects"):

1. Cycles renders a pinhole image in linear light, with motion blur / rolling shutter when asked
   (``Shutter``: camera keyframes from ``PoseSpline``, the Cycles shutter settings);
2. ``Distortion.remap`` resamples it into the distorted (radial-tangential) image geometry;
3. ``exposure_curve`` gain and white balance multiply the linear image;
4. ``add_sensor_noise`` adds shot (Poisson) and read (Gaussian) noise in electrons;
5. ``srgb8``: sRGB transfer and 8-bit quantisation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from synth.materials import linear_to_srgb

#: SeedSequence keys (with the sequence seed) of the effects' random streams; the scene uses 1001..3003
NOISE_KEY = 5005
EXPOSURE_KEY = 5006


class EffectError(ValueError):
    """A bad effect parameter (synth.config turns it into a one-line GenerateError)."""


def srgb8(lin: np.ndarray) -> np.ndarray:
    """Linear light [..., 3] -> 8-bit sRGB (clipped to [0, 1], rounded): what every rgb/ PNG holds."""
    return np.round(linear_to_srgb(lin) * 255.0).astype(np.uint8)


# --------------------------------------------------------------------------- parsing CLI values

def _numbers(text, name: str, lo: int, hi: int, sep: str) -> list[float]:
    parts = [p for p in str(text).replace(" ", "").split(sep)]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise EffectError(f"--{name} {text!r}: expected {lo}..{hi} numbers separated by {sep!r}") from None
    if not lo <= len(vals) <= hi or not all(math.isfinite(v) for v in vals):
        raise EffectError(f"--{name} {text!r}: expected {lo}..{hi} finite numbers separated by {sep!r}")
    return vals


def _pair(v, name: str, default: float, ok, what: str) -> list[float]:
    """``A[:B]`` text or a list of one or two numbers -> [A, B] (B = ``default`` when left out)."""
    try:
        v = _numbers(v, name, 1, 2, ":") if isinstance(v, str) else [float(x) for x in v]
    except (TypeError, ValueError):
        raise EffectError(f"--{name} {v!r}: expected one or two numbers") from None
    if len(v) == 1:
        v.append(default)
    if len(v) != 2 or not ok(*v):
        raise EffectError(f"--{name} {v}: {what}")
    return v


def parse_noise(v) -> list[float]:
    """``FULL_WELL[:READ]`` (electrons at linear 1.0, read noise sd in electrons; READ default 2)."""
    return _pair(v, "noise", 2.0, lambda fw, r: 1.0 <= fw <= 1e7 and 0.0 <= r <= 1e4,
                 "full well must be 1..1e7 electrons and read noise 0..1e4 electrons")


def parse_exposure(v) -> list[float]:
    """``STOPS[:WB]``: log2 gain within +-STOPS, white-balance gains within 1 +- WB (default 0.05)."""
    return _pair(v, "exposure", 0.05, lambda st, wb: 0.0 < st <= 4.0 and 0.0 <= wb <= 0.5,
                 "STOPS must be in (0, 4] and WB in [0, 0.5]")


def parse_distortion(text) -> list[float]:
    """``k1,k2[,p1,p2[,k3]]`` (OpenCV order); returned as all five."""
    v = _numbers(text, "distortion", 2, 5, ",")
    if len(v) == 3:
        raise EffectError(f"--distortion {text!r}: give k1,k2 or k1,k2,p1,p2 or k1,k2,p1,p2,k3")
    return v + [0.0] * (5 - len(v))


def check_fraction(v, name: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0.0 < float(v) <= 1.0):
        raise EffectError(f"--{name} must be a fraction of the frame interval in (0, 1], got {v!r}")
    return float(v)


# --------------------------------------------------------------------------- 1. sensor noise

def add_sensor_noise(lin: np.ndarray, full_well: float, read_e: float, rng: np.random.Generator) -> np.ndarray:
    """Shot and read noise in linear light: electrons = value x full_well, observed = Poisson(electrons)
    + Normal(0, read_e), back to value = observed / full_well. Variance per level v:
    ``v / full_well + (read_e / full_well)^2``. Saturation (> 1) and negatives clip later, in ``srgb8``."""
    e = np.clip(np.asarray(lin, np.float64), 0.0, None) * full_well
    n = rng.poisson(e).astype(np.float64)
    if read_e > 0:
        n += rng.normal(0.0, read_e, e.shape)
    return (n / full_well).astype(np.float32)


def noise_variance(level, full_well: float, read_e: float):
    """The model's variance (linear light) at mean level ``level``."""
    return np.asarray(level, float) / full_well + (read_e / full_well) ** 2


def noise_rng(seed: int, frame: int) -> np.random.Generator:
    """One stream per (sequence seed, frame): a resumed run draws the same noise."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), NOISE_KEY, int(frame)]))


# --------------------------------------------------------------------------- 2. exposure, white balance

#: time constants (s): the scene-brightness random walk, the auto-exposure loop's lag; white balance's
EXPOSURE_TAU_S, AE_LAG_S, WB_TAU_S, AWB_LAG_S = 3.0, 0.5, 10.0, 2.0


def _ou(rng, n: int, dt: float, tau: float) -> np.ndarray:
    """Ornstein-Uhlenbeck process (stationary sd 1, correlation time ``tau``) at ``n`` steps of ``dt``."""
    a = math.exp(-dt / tau)
    x = np.empty(n)
    x[0] = rng.normal()
    for k in range(1, n):
        x[k] = a * x[k - 1] + math.sqrt(1 - a * a) * rng.normal()
    return x


def _lag(x: np.ndarray, dt: float, tau: float, stages: int = 2) -> np.ndarray:
    """``stages`` cascaded first-order lags (a control loop's response), starting settled on x[0]."""
    b = math.exp(-dt / tau)
    for _ in range(stages):
        y = np.empty_like(x)
        y[0] = x[0]
        for k in range(1, len(x)):
            y[k] = b * y[k - 1] + (1 - b) * x[k]
        x = y
    return x


def exposure_curve(n: int, fps: float, stops: float, wb: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame gain [n] and white-balance gains [n, 3] (green 1): an auto-exposure-like smooth curve.

    log2 gain = STOPS * tanh(y), y = the AE loop's response (two 0.5 s lags) to a mean-reverting random
    walk (OU, 3 s) of scene brightness, so the gain stays within 2^-STOPS .. 2^STOPS; red and blue
    gains = 1 + WB * tanh(the AWB loop's response (two 2 s lags) to an OU walk of 10 s).
    """
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), EXPOSURE_KEY]))
    dt = 1.0 / fps
    gain = 2.0 ** (stops * np.tanh(_lag(_ou(rng, n, dt, EXPOSURE_TAU_S), dt, AE_LAG_S)))
    wbg = np.ones((n, 3))
    for c in (0, 2):
        wbg[:, c] = 1.0 + wb * np.tanh(_lag(_ou(rng, n, dt, WB_TAU_S), dt, AWB_LAG_S))
    return gain, wbg


def format_exposure_lines(timestamps, gain, wb, n_done: int) -> str:
    hdr = ("# blendslam exposure: frame timestamp gain wb_r wb_g wb_b; linear rgb = effect-free linear rgb "
           "x gain x wb_c (before noise)\n")
    return hdr + "".join(f"{i} {timestamps[i]:.6f} {gain[i]:.9f} {wb[i, 0]:.9f} {wb[i, 1]:.9f} {wb[i, 2]:.9f}\n"
                         for i in range(n_done))


# --------------------------------------------------------------------------- 3. lens distortion

def distort(xy: np.ndarray, c) -> np.ndarray:
    """OpenCV radial-tangential model on normalised coordinates [..., 2]; ``c`` = k1, k2, p1, p2, k3."""
    k1, k2, p1, p2, k3 = c
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    rad = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    return np.stack([x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                     y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y], -1)


def _distort_jacobian(xy, c):
    k1, k2, p1, p2, k3 = c
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    rad = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    drad = k1 + r2 * (2 * k2 + 3 * k3 * r2)  # d rad / d r2
    a = rad + 2 * x * x * drad + 2 * p1 * y + 6 * p2 * x
    b = 2 * x * y * drad + 2 * p1 * x + 2 * p2 * y
    d = rad + 2 * y * y * drad + 6 * p1 * y + 2 * p2 * x
    return a, b, b, d


def undistort(xyd: np.ndarray, c, iters: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of ``distort`` by Newton's method from xy = xyd; returns (xy, residual [...])."""
    xy = np.array(xyd, np.float64)
    for _ in range(iters):
        f = distort(xy, c) - xyd
        a, b, cc, d = _distort_jacobian(xy, c)
        det = a * d - b * cc
        det = np.where(np.abs(det) < 1e-12, 1e-12, det)
        xy[..., 0] -= (d * f[..., 0] - b * f[..., 1]) / det
        xy[..., 1] -= (-cc * f[..., 0] + a * f[..., 1]) / det
    res = np.linalg.norm(distort(xy, c) - xyd, axis=-1)
    return xy, res


#: a distorted image may need at most this many times the output's pixels rendered
MAX_RENDER_AREA = 4.0


class Distortion:
    """Radial-tangential distortion of a ``width`` x ``height`` camera with pinhole part ``fx cx cy``.

    The pinhole image is rendered with the same focal length on a larger canvas (``render_camera``):
    the output's own pixel grid plus whole-pixel margins, so that (a) pixel (u, v) of the undistorted
    W x H pinhole image is render pixel (u + left, v + top), the same ray, and (b) the render's sampling
    near the principal point equals the output's (no resampling blur there, unlike a wider FOV at
    the same size). ``map_x, map_y`` are the render-pixel coordinates each output pixel's ray hits.
    """

    def __init__(self, width: int, height: int, fx: float, cx: float, cy: float, coeffs):
        self.width, self.height, self.fx, self.cx, self.cy = int(width), int(height), float(fx), float(cx), float(cy)
        self.coeffs = [float(v) for v in coeffs]
        if len(self.coeffs) != 5:
            raise EffectError(f"--distortion needs 2, 4 or 5 coefficients, got {len(self.coeffs)}")
        u, v = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))
        xyd = np.stack([(u - self.cx) / self.fx, (v - self.cy) / self.fx], -1)
        xy, res = undistort(xyd, self.coeffs)
        a, b, c, d = _distort_jacobian(xy, self.coeffs)
        if not (np.all(np.isfinite(xy)) and res.max() * self.fx < 1e-6 and np.all(a * d - b * c > 0)
                and self._radially_monotonic(float(np.sqrt((xy ** 2).sum(-1)).max()))):
            raise EffectError(f"--distortion {self.coeffs}: not invertible over the {width}x{height} image "
                              f"(the model folds back); use smaller coefficients")
        pu, pv = self.fx * xy[..., 0] + self.cx, self.fx * xy[..., 1] + self.cy  # pinhole pixel coordinates
        self.left = max(0, math.ceil(-pu.min()) + 1)
        self.top = max(0, math.ceil(-pv.min()) + 1)
        right = max(0, math.ceil(pu.max() - (self.width - 1)) + 1)
        bottom = max(0, math.ceil(pv.max() - (self.height - 1)) + 1)
        self.render_width, self.render_height = self.width + self.left + right, self.height + self.top + bottom
        if self.render_width * self.render_height > MAX_RENDER_AREA * self.width * self.height or \
                max(self.render_width, self.render_height) > 8192:
            raise EffectError(f"--distortion {self.coeffs}: needs a {self.render_width}x{self.render_height} pinhole "
                              f"render (over {MAX_RENDER_AREA:g}x the image); use smaller coefficients")
        self.map_x = (pu + self.left).astype(np.float64)
        self.map_y = (pv + self.top).astype(np.float64)

    def _radially_monotonic(self, r_max: float) -> bool:
        """The radial factor r (1 + k1 r^2 + k2 r^4 + k3 r^6) increases on [0, r_max] (no fold)."""
        k1, k2, _, _, k3 = self.coeffs
        r = np.linspace(0.0, r_max * 1.02 + 1e-9, 2000)
        r2 = r * r
        return bool(np.all(1 + 3 * k1 * r2 + 5 * k2 * r2 ** 2 + 7 * k3 * r2 ** 3 > 0))

    @property
    def render_cx(self) -> float:
        return self.cx + self.left

    @property
    def render_cy(self) -> float:
        return self.cy + self.top

    def intrinsics(self) -> dict:
        """What intrinsics.json gains beside K."""
        return {"model": "radial-tangential", "distortion_model": "opencv k1 k2 p1 p2 k3",
                "distortion_coeffs": list(self.coeffs),
                "distortion_note": "rgb/ depth/ normal/ instance/ class/ are distorted images; fx fy cx cy are "
                                   "the pinhole part (undistort with cv2.undistortPoints or initUndistortRectifyMap)"}

    # ------------------------------------------------------------------ resampling
    def _corners(self):
        x0 = np.clip(np.floor(self.map_x).astype(np.int64), 0, self.render_width - 2)
        y0 = np.clip(np.floor(self.map_y).astype(np.int64), 0, self.render_height - 2)
        return x0, y0, self.map_x - x0, self.map_y - y0

    def _nearest_index(self):
        xi = np.clip(np.floor(self.map_x + 0.5).astype(np.int64), 0, self.render_width - 1)
        yi = np.clip(np.floor(self.map_y + 0.5).astype(np.int64), 0, self.render_height - 1)
        return yi, xi

    def bilinear(self, img: np.ndarray) -> np.ndarray:
        x0, y0, a, b = self._corners()
        if img.ndim == 3:
            a, b = a[..., None], b[..., None]
        out = ((1 - a) * (1 - b) * img[y0, x0] + a * (1 - b) * img[y0, x0 + 1]
               + (1 - a) * b * img[y0 + 1, x0] + a * b * img[y0 + 1, x0 + 1])
        return out.astype(img.dtype)

    def nearest(self, img: np.ndarray) -> np.ndarray:
        yi, xi = self._nearest_index()
        return img[yi, xi]

    def depth(self, depth: np.ndarray, normal: np.ndarray, instance: np.ndarray, R_world_cam=None) -> np.ndarray:
        """Planar depth of the surface point on each output pixel's ray.

        Where the four render pixels around the ray see one plane (same instance, valid depth, normals
        within 0.8 deg, and the same plane offset n . X within 1e-4 of the depth, so two parallel faces
        of one object do not count) inverse depth is interpolated bilinearly, which is exact on a plane
        (1/z is affine in pixel coordinates there); elsewhere (edges, depth steps, sky) the nearest render
        pixel's depth is taken, so no depth is ever mixed across an edge. ``normal`` is in the world
        frame, rotated into the camera by ``R_world_cam`` (identity: already camera frame)."""
        x0, y0, a, b = self._corners()
        R = np.eye(3) if R_world_cam is None else np.asarray(R_world_cam, np.float64)
        corners = [(y0, x0), (y0, x0 + 1), (y0 + 1, x0), (y0 + 1, x0 + 1)]
        zs = [depth[r, c].astype(np.float64) for r, c in corners]
        ns = [normal[r, c].astype(np.float64) @ R for r, c in corners]
        # n . X with X = z (u - cx, v - cy, f) / f of the render pixel: the plane's offset
        offs = [z * (n[..., 0] * (c - self.render_cx) / self.fx + n[..., 1] * (r - self.render_cy) / self.fx
                     + n[..., 2]) for z, n, (r, c) in zip(zs, ns, corners)]
        ids = [instance[r, c] for r, c in corners]
        same = np.all([z > 0 for z in zs], 0) & np.all([i == ids[0] for i in ids[1:]], 0)
        same &= np.all([(n * ns[0]).sum(-1) > 0.9999 for n in ns[1:]], 0)
        same &= np.all([np.abs(o - offs[0]) < 1e-4 * zs[0] for o in offs[1:]], 0)
        w = [(1 - a) * (1 - b), a * (1 - b), (1 - a) * b, a * b]
        inv = sum(wk / np.where(zk > 0, zk, 1.0) for wk, zk in zip(w, zs))
        return np.where(same, 1.0 / inv, self.nearest(depth)).astype(np.float32)


class FrameEffects:
    """The per-frame image effects of a sequence (distortion, exposure, noise) on a rendered frame."""

    def __init__(self, cfg, timestamps):
        self.seed = cfg.seed
        self.noise = cfg.noise
        self.distortion = cfg.distortion_model()
        self.gain = self.wb = None
        if cfg.exposure is not None:
            self.gain, self.wb = exposure_curve(len(timestamps), cfg.fps, cfg.exposure[0], cfg.exposure[1], cfg.seed)

    @property
    def any(self) -> bool:
        return self.noise is not None or self.distortion is not None or self.gain is not None

    def apply(self, i: int, rgb_lin, depth, normal_world, instance, R_world_cam=None):
        """-> (rgb uint8, depth, normal_world, instance) of frame ``i`` in the output geometry."""
        d = self.distortion
        if d is not None:
            depth = d.depth(depth, normal_world, instance, R_world_cam)
            rgb_lin, normal_world, instance = d.bilinear(rgb_lin), d.nearest(normal_world), d.nearest(instance)
        if self.gain is not None:
            rgb_lin = rgb_lin * (self.gain[i] * self.wb[i]).astype(np.float32)
        if self.noise is not None:
            rgb_lin = add_sensor_noise(rgb_lin, self.noise[0], self.noise[1], noise_rng(self.seed, i))
        return srgb8(rgb_lin), depth, normal_world, instance


def pinhole_pixels_of(dist: Distortion, u, v) -> tuple[np.ndarray, np.ndarray]:
    """Where the distorted pixels (u, v) lie in the undistorted W x H pinhole image with the same K."""
    xy, _ = undistort(np.stack([(np.asarray(u, float) - dist.cx) / dist.fx,
                                (np.asarray(v, float) - dist.cy) / dist.fx], -1), dist.coeffs)
    return dist.fx * xy[..., 0] + dist.cx, dist.fx * xy[..., 1] + dist.cy


# --------------------------------------------------------------------------- 4./5. shutter

class PoseSpline:
    """A smooth camera path through poses at times ``t``: position spline (quintic from 6 poses on,
    lower degree for fewer), cubic rotation spline (scipy RotationSpline). Both extrapolate past the
    ends (the shutter of the first and last frames)."""

    def __init__(self, t, T_world_cam):
        from scipy.interpolate import make_interp_spline
        from scipy.spatial.transform import Rotation, RotationSpline

        t = np.asarray(t, np.float64)
        T = np.asarray(T_world_cam, np.float64)
        k = min(5, len(t) - 1)
        k = 3 if k == 4 else k
        self.pos = make_interp_spline(t, T[:, :3, 3], k=k)
        self.rot = RotationSpline(t, Rotation.from_matrix(T[:, :3, :3]))

    def __call__(self, t) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, np.float64))
        out = np.tile(np.eye(4), (len(t), 1, 1))
        out[:, :3, :3] = self.rot(t).as_matrix()
        out[:, :3, 3] = self.pos(t)
        return out


#: Cycles' camera motion samples per shutter (the camera object's cycles.motion_steps = 3 -> 2^3 + 1)
MOTION_STEPS = 3
MOTION_SAMPLES = (2 << (MOTION_STEPS - 1)) + 1


@dataclass(frozen=True)
class Shutter:
    """Exposure and readout of one frame, both as fractions of the frame interval 1/fps.

    ``exposure`` E: how long each row integrates (motion blur); ``readout`` R: rolling-shutter readout,
    row v (0 = top) of an H-row image is exposed centred at ``t_i + R / fps * ((v + 0.5) / H - 0.5)``
    (the image's middle at the frame's timestamp t_i), global shutter when R = 0.

    In Cycles (position CENTER, shutter S = E + R frames, rolling type TOP, duration d = E / S) a ray of
    raster row y (0 = bottom) has time ``((rand - 0.5) d + ((1 - y / H) - 0.5)(1 - d) + 0.5)`` of the
    shutter, i.e. row v is centred at frame offset ``R ((v + 1) / H - 0.5)``: half a row late, which
    ``time_shift`` takes out of the camera keyframes.
    """

    exposure: float = 0.0
    readout: float = 0.0
    height: int = 1

    @property
    def active(self) -> bool:
        return self.exposure > 0 or self.readout > 0

    @property
    def blurred(self) -> bool:
        return self.exposure > 0

    @property
    def shutter(self) -> float:
        return self.exposure + self.readout

    @property
    def time_shift(self) -> float:
        """Frames: the camera keyed at Blender frame i + tau holds the pose of time t_i + (tau + shift)/fps."""
        return -0.5 * self.readout / self.height

    def sharp(self) -> "Shutter":
        """The shutter of the geometry (depth, normals, labels) pass: the same row timing, no blur."""
        return Shutter(0.0, self.readout, self.height)

    def cycles(self) -> dict:
        """scene.render / scene.cycles settings for this shutter."""
        if not self.active:
            return {"use_motion_blur": False, "rolling_shutter_type": "NONE"}
        return {"use_motion_blur": True, "motion_blur_shutter": self.shutter, "motion_blur_position": "CENTER",
                "rolling_shutter_type": "TOP" if self.readout > 0 else "NONE",
                "rolling_shutter_duration": self.exposure / self.shutter if self.readout > 0 else 0.0}

    def key_offsets(self) -> np.ndarray:
        """Frame offsets (Blender) at which Cycles samples the camera's motion: its motion steps."""
        if not self.active:
            return np.zeros(1)
        return np.linspace(-1.0, 1.0, MOTION_SAMPLES) * self.shutter / 2

    def key_times(self, t_frame: float, fps: float) -> np.ndarray:
        """Sequence times of the poses keyed at ``key_offsets``."""
        return t_frame + (self.key_offsets() + self.time_shift) / fps

    def row_offsets(self) -> np.ndarray:
        """[H] seconds x fps: each row's mid-exposure relative to the frame's timestamp."""
        v = np.arange(self.height, dtype=np.float64)
        return self.readout * ((v + 0.5) / self.height - 0.5)

    def row_times(self, t_frame: float, fps: float) -> np.ndarray:
        return t_frame + self.row_offsets() / fps

    def describe(self, fps: float) -> dict:
        return {"exposure_fraction": self.exposure, "exposure_s": self.exposure / fps,
                "readout_fraction": self.readout, "readout_s": self.readout / fps,
                "rows": self.height, "pose_instant": "mid-exposure of the middle of the image (row (H-1)/2)",
                "row_time": "t_i + readout_s * ((v + 0.5) / H - 0.5), v = 0 at the top",
                "cycles_motion_samples": MOTION_SAMPLES}


def row_poses(timestamps, T_world_cam, frame: int, shutter: Shutter, fps: float) -> np.ndarray:
    """[H, 4, 4] T_world_cam of every row of ``frame`` (its mid-exposure), from the spline through the
    frame poses that the render used (groundtruth.txt's poses give the same spline)."""
    spline = PoseSpline(timestamps, T_world_cam)
    return spline(shutter.row_times(float(np.asarray(timestamps)[frame]), fps))


def sequence_row_poses(seq_root, frame: int) -> np.ndarray:
    """``row_poses`` of a generated sequence folder (reads meta.json and groundtruth.txt)."""
    import json
    from pathlib import Path

    from slam_core.io.tum import read_tum

    meta = json.loads((Path(seq_root) / "meta.json").read_text())
    p = meta["params"]
    t, T = read_tum(Path(seq_root) / "groundtruth.txt", unique_stamps=True)
    sh = Shutter(float(p.get("motion_blur") or 0.0), float(p.get("rolling_shutter") or 0.0), int(p["height"]))
    return row_poses(t, T, frame, sh, float(p["fps"]))
