"""A simulated IMU from a sequence's ground-truth camera trajectory (numpy / scipy only, no bpy).

The IMU is rigidly attached to the camera (``T_cam_imu``: IMU coordinates -> camera coordinates).
Its trajectory ``T_world_imu = T_world_cam @ T_cam_imu`` is made smooth by a quintic spline through
the positions and a cubic rotation spline (scipy ``RotationSpline``) through the orientations, both
passing exactly through every ground-truth pose. At ``rate`` Hz:

    gyroscope      w = omega_imu(t) + b_g(t) + n_g          (rad/s, IMU frame)
    accelerometer  a = R_world_imu(t)^T (a_world(t) - g) + b_a(t) + n_a   (m/s^2, specific force)

with g = (0, 0, -9.81) m/s^2 in the world frame (blendslam's world is Blender's: +z up). The noise
follows Kalibr's continuous-time model: white noise of density sigma (discrete std sigma / sqrt(dt))
and biases doing a random walk of density sigma_b (per step sigma_b sqrt(dt)), seeded. The defaults
are the EuRoC MAV's ADIS16448 (its imu0/sensor.yaml).

Files, in ``SEQ/imu0/`` (EuRoC's layout for an IMU):
    data.csv         #timestamp [ns], w_RS_S_x/y/z [rad s^-1], a_RS_S_x/y/z [m s^-2]
    sensor.yaml      EuRoC-style: rate_hz, T_BS (identity: the IMU is the body), the noise densities
    imu.yaml         Kalibr's imu.yaml (accelerometer_noise_density, ..., update_rate)
    camchain.yaml    Kalibr-style: cam0 T_cam_imu and its intrinsics
    truth.csv        the noise-free gyro / accel and the true biases at every sample (for evaluation)
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from slam_core.errors import BlendslamError
from synth.effects import PoseSpline

GRAVITY = np.array([0.0, 0.0, -9.81])
#: EuRoC MAV imu0 (ADIS16448), Kalibr convention
EUROC_NOISE = {"gyroscope_noise_density": 1.6968e-04, "gyroscope_random_walk": 1.9393e-05,
               "accelerometer_noise_density": 2.0000e-3, "accelerometer_random_walk": 3.0000e-3}


MIN_POSES = 6  # the quintic position spline's minimum


class ImuError(BlendslamError, ValueError):
    """Input an IMU cannot be simulated from (one line, exit 2)."""


@dataclass
class ImuConfig:
    rate: float = 200.0
    gyroscope_noise_density: float = EUROC_NOISE["gyroscope_noise_density"]
    gyroscope_random_walk: float = EUROC_NOISE["gyroscope_random_walk"]
    accelerometer_noise_density: float = EUROC_NOISE["accelerometer_noise_density"]
    accelerometer_random_walk: float = EUROC_NOISE["accelerometer_random_walk"]
    seed: int = 0

    def noise(self) -> dict:
        return {k: v for k, v in asdict(self).items() if k not in ("rate", "seed")}


#: the default mounting: the IMU 5 cm below and 2 cm behind the camera's centre, its axes rotated
#: to a body frame with x forward, y left, z up (camera: x right, y down, z forward)
DEFAULT_T_CAM_IMU = np.array([[0.0, -1.0, 0.0, 0.0],
                              [0.0, 0.0, -1.0, 0.05],
                              [1.0, 0.0, 0.0, -0.02],
                              [0.0, 0.0, 0.0, 1.0]])


@dataclass
class ImuData:
    t: np.ndarray          # [M] seconds
    gyro: np.ndarray       # [M, 3] measured
    accel: np.ndarray      # [M, 3] measured
    gyro_true: np.ndarray  # [M, 3] noise-free, bias-free
    accel_true: np.ndarray
    bias_gyro: np.ndarray  # [M, 3]
    bias_accel: np.ndarray
    T_cam_imu: np.ndarray
    config: ImuConfig


class ImuTrajectory(PoseSpline):
    """The smooth IMU trajectory through the ground-truth poses: pose, velocity, acceleration, rate
    (a quintic position spline and a cubic rotation spline: ``PoseSpline`` from 6 poses on)."""

    def __init__(self, t: np.ndarray, T_world_cam: np.ndarray, T_cam_imu: np.ndarray = DEFAULT_T_CAM_IMU):
        t = np.asarray(t, np.float64)
        T = np.asarray(T_world_cam, np.float64)
        if len(t) < MIN_POSES:
            raise ImuError(f"an IMU needs {MIN_POSES} or more ground-truth poses, the sequence has {len(t)}")
        if not np.all(np.diff(t) > 0):
            raise ImuError("the ground-truth timestamps must increase strictly")
        if not np.isfinite(T).all():
            raise ImuError("the ground truth has frames without a pose: no IMU can be simulated through them")
        Ti = T @ np.asarray(T_cam_imu, np.float64)
        self.t0, self.t1 = float(t[0]), float(t[-1])
        super().__init__(t, Ti)

    def pose(self, t) -> np.ndarray:
        return self(t)

    def velocity(self, t) -> np.ndarray:
        return self.pos(np.atleast_1d(t), 1)

    def measurements(self, t) -> tuple[np.ndarray, np.ndarray]:
        """Noise-free gyroscope (IMU frame) and accelerometer (specific force, IMU frame) at ``t``."""
        t = np.atleast_1d(np.asarray(t, np.float64))
        R = self.rot(t).as_matrix()
        gyro = self.rot(t, 1)  # RotationSpline's rate is in the moving (IMU) frame
        acc_w = self.pos(t, 2)
        accel = np.einsum("nji,nj->ni", R, acc_w - GRAVITY)
        return gyro, accel


def simulate(t: np.ndarray, T_world_cam: np.ndarray, config: ImuConfig | None = None,
             T_cam_imu: np.ndarray = DEFAULT_T_CAM_IMU) -> ImuData:
    cfg = config or ImuConfig()
    for k, v in asdict(cfg).items():
        if not np.isfinite(v) or v < 0 or (k == "rate" and v <= 0):
            raise ImuError(f"IMU {k} must be a finite number {'> 0' if k == 'rate' else '>= 0'}, got {v}")
    traj = ImuTrajectory(t, T_world_cam, T_cam_imu)
    n = int(np.floor((traj.t1 - traj.t0) * cfg.rate + 1e-9)) + 1
    ts = traj.t0 + np.arange(n) / cfg.rate
    g_true, a_true = traj.measurements(ts)
    dt = 1.0 / cfg.rate
    rng = np.random.default_rng(cfg.seed)
    bg = np.cumsum(rng.normal(size=(n, 3)) * cfg.gyroscope_random_walk * np.sqrt(dt), axis=0)
    ba = np.cumsum(rng.normal(size=(n, 3)) * cfg.accelerometer_random_walk * np.sqrt(dt), axis=0)
    ng = rng.normal(size=(n, 3)) * cfg.gyroscope_noise_density / np.sqrt(dt)
    na = rng.normal(size=(n, 3)) * cfg.accelerometer_noise_density / np.sqrt(dt)
    return ImuData(ts, g_true + bg + ng, a_true + ba + na, g_true, a_true, bg, ba, np.asarray(T_cam_imu, float), cfg)


def integrate(t: np.ndarray, gyro: np.ndarray, accel: np.ndarray, T0: np.ndarray, v0: np.ndarray) -> np.ndarray:
    """Dead-reckon T_world_imu [M, 4, 4] from the first pose and velocity (gravity as ``GRAVITY``):
    midpoint rotation updates, accelerations averaged over each step (the test's check)."""
    from scipy.spatial.transform import Rotation

    n = len(t)
    out = np.tile(np.eye(4), (n, 1, 1))
    R, p, v = T0[:3, :3].copy(), T0[:3, 3].copy(), np.asarray(v0, float).copy()
    out[0] = T0
    for k in range(n - 1):
        dt = t[k + 1] - t[k]
        w = 0.5 * (gyro[k] + gyro[k + 1])
        R1 = R @ Rotation.from_rotvec(w * dt).as_matrix()
        a = 0.5 * (R @ accel[k] + R1 @ accel[k + 1]) + GRAVITY
        p = p + v * dt + 0.5 * a * dt * dt
        v = v + a * dt
        R = R1
        out[k + 1, :3, :3], out[k + 1, :3, 3] = R, p
    return out


def _yaml_matrix(M: np.ndarray, indent: str = "  ") -> str:
    return "\n".join(f"{indent}- [{', '.join(f'{x:.12g}' for x in row)}]" for row in np.asarray(M))


def write_imu(seq_root, data: ImuData, camera=None) -> Path:
    """The files of the module docstring into ``seq_root/imu0``; returns that folder."""
    from slam_core.io.atomic import write_text_atomic

    d = Path(seq_root) / "imu0"
    d.mkdir(parents=True, exist_ok=True)
    ns = np.round(data.t * 1e9).astype(np.int64)
    head = "#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]\n"
    rows = "".join(f"{n}," + ",".join(f"{x:.9g}" for x in (*g, *a)) + "\n" for n, g, a in zip(ns, data.gyro, data.accel))
    write_text_atomic(d / "data.csv", head + rows)
    thead = ("#timestamp [ns],w_x,w_y,w_z,a_x,a_y,a_z (noise- and bias-free),b_w_x,b_w_y,b_w_z,b_a_x,b_a_y,b_a_z "
             "(the biases in the measurements)\n")
    trows = "".join(f"{n}," + ",".join(f"{x:.9g}" for x in row) + "\n" for n, row in
                    zip(ns, np.hstack([data.gyro_true, data.accel_true, data.bias_gyro, data.bias_accel])))
    write_text_atomic(d / "truth.csv", thead + trows)
    c = data.config
    noise = "".join(f"{k}: {v:.6g}\n" for k, v in c.noise().items())
    write_text_atomic(d / "sensor.yaml", (
        "# blendslam simulated IMU (EuRoC sensor.yaml layout; the IMU is the body frame)\n"
        "sensor_type: imu\ncomment: simulated from the sequence's ground-truth trajectory (synth/imu.py)\n"
        "T_BS:\n  cols: 4\n  rows: 4\n  data: [" + ", ".join("1.0" if i % 5 == 0 else "0.0" for i in range(16)) + "]\n"
        f"rate_hz: {c.rate:g}\n" + noise + f"seed: {c.seed}\n"))
    write_text_atomic(d / "imu.yaml", "# Kalibr imu.yaml\nrostopic: /imu0\n" + noise + f"update_rate: {c.rate:g}\n")
    intr = ""
    if camera is not None:
        intr = (f"  camera_model: pinhole\n  intrinsics: [{camera.fx!r}, {camera.fy!r}, {camera.cx!r}, {camera.cy!r}]\n"
                f"  distortion_model: radtan\n  distortion_coeffs: [0.0, 0.0, 0.0, 0.0]\n"
                f"  resolution: [{camera.width}, {camera.height}]\n")
    write_text_atomic(d / "camchain.yaml", "# Kalibr camchain: T_cam_imu maps IMU coordinates into the camera's (OpenCV axes)\n"
                      "cam0:\n  T_cam_imu:\n" + _yaml_matrix(data.T_cam_imu, "  ") + "\n" + intr + "  rostopic: /cam0/image_raw\n")
    return d


def imu_for_sequence(seq_root, config: ImuConfig | None = None, T_cam_imu: np.ndarray = DEFAULT_T_CAM_IMU) -> ImuData:
    """Simulate and write ``seq_root/imu0`` from the sequence's ground truth."""
    from slam_core.data import open_sequence

    seq = open_sequence(seq_root)
    if not seq.has_groundtruth:
        raise ImuError(f"{seq_root}: the sequence has no ground-truth poses to simulate an IMU from")
    data = simulate(seq.timestamps(), seq.groundtruth_poses(), config, T_cam_imu)
    write_imu(seq_root, data, seq.camera)
    return data
