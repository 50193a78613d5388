"""The simulated IMU (synth/imu.py): its noise-free readings integrate back to the trajectory, the noise
has the stated densities, the files parse, bad ground truth is refused."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from conftest import run_cli
from synth.imu import (DEFAULT_T_CAM_IMU, GRAVITY, ImuConfig, ImuError, ImuTrajectory, imu_for_sequence, integrate,
                       simulate)


def _circle(n=60, fps=20.0, radius=2.0, omega=0.8):
    """A camera on a level circle at constant speed, always looking along its motion: analytic."""
    t = np.arange(n) / fps
    T = np.tile(np.eye(4), (n, 1, 1))
    for k, tk in enumerate(t):
        a = omega * tk
        fwd = np.array([-np.sin(a), np.cos(a), 0.0])  # the tangent
        right = np.cross(fwd, [0.0, 0.0, 1.0])
        R = np.stack([right, -np.array([0.0, 0.0, 1.0]), fwd], 1)  # OpenCV axes: x right, y down, z forward
        T[k, :3, :3], T[k, :3, 3] = R, [radius * np.cos(a), radius * np.sin(a), 1.5]
    return t, T


def test_a_circle_gives_the_analytic_readings():
    t, T = _circle()
    tr = ImuTrajectory(t, T, np.eye(4))  # the IMU at the camera, in camera axes
    ts = np.linspace(t[5], t[-6], 50)  # away from the spline's free ends
    gyro, accel = tr.measurements(ts)
    # yaw rate 0.8 rad/s about world +z = camera -y; centripetal 2 * 0.8^2 towards the centre (camera -x), gravity up (camera -y)
    np.testing.assert_allclose(gyro, np.tile([0.0, -0.8, 0.0], (50, 1)), atol=2e-4)
    np.testing.assert_allclose(accel, np.tile([-2 * 0.8**2, -9.81, 0.0], (50, 1)), atol=2e-3)


def test_noise_free_readings_integrate_back_to_the_ground_truth(indoor_seq):
    from slam_core.data import open_sequence

    seq = open_sequence(indoor_seq)
    t, T = seq.timestamps(), seq.groundtruth_poses()
    tr = ImuTrajectory(t, T)
    np.testing.assert_allclose(tr.pose(t) @ np.linalg.inv(DEFAULT_T_CAM_IMU), T, atol=1e-9)  # through every pose
    errs = []
    for rate in (200.0, 1000.0):
        d = simulate(t, T, ImuConfig(rate=rate, **{k: 0.0 for k in ImuConfig().noise()}))
        assert np.array_equal(d.gyro, d.gyro_true) and np.array_equal(d.accel, d.accel_true)
        P = integrate(d.t, d.gyro, d.accel, tr.pose(d.t[0])[0], tr.velocity(d.t[0])[0])
        # dead reckoning from the first pose, against the trajectory the readings came from (which passes
        # through every ground-truth pose, checked above), at the samples nearest the frames
        idx = np.minimum(np.round((t - t[0]) * rate).astype(int), len(d.t) - 1)
        Tc, Tg = P[idx], tr.pose(d.t[idx])
        pos = np.linalg.norm(Tc[:, :3, 3] - Tg[:, :3, 3], axis=1).max()
        rot = np.degrees(np.linalg.norm(Rotation.from_matrix(np.einsum("nji,njk->nik", Tc[:, :3, :3], Tg[:, :3, :3])).as_rotvec(), axis=1)).max()
        errs.append((pos, rot))
    print("IMU dead reckoning over %.2f s, max error at 200 / 1000 Hz: %.2e / %.2e m, %.3f / %.3f deg"
          % (t[-1] - t[0], errs[0][0], errs[1][0], errs[0][1], errs[1][1]))
    assert errs[0][0] < 1e-3 and errs[0][1] < 0.1  # at 200 Hz: under a millimetre and a tenth of a degree
    assert errs[1][0] < errs[0][0] / 3  # and converging with the rate: the readings are the trajectory's


def test_noise_has_the_stated_densities():
    t, T = _circle(n=200)
    cfg = ImuConfig(rate=400.0, seed=3)
    d = simulate(t, T, cfg)
    dt = 1 / cfg.rate
    white_g = d.gyro - d.gyro_true - d.bias_gyro
    white_a = d.accel - d.accel_true - d.bias_accel
    np.testing.assert_allclose(white_g.std(0), cfg.gyroscope_noise_density / np.sqrt(dt), rtol=0.1)
    np.testing.assert_allclose(white_a.std(0), cfg.accelerometer_noise_density / np.sqrt(dt), rtol=0.1)
    steps = np.diff(d.bias_accel, axis=0)
    np.testing.assert_allclose(steps.std(0), cfg.accelerometer_random_walk * np.sqrt(dt), rtol=0.1)
    again = simulate(t, T, cfg)
    assert np.array_equal(again.gyro, d.gyro)  # seeded


def test_files_and_refusals(indoor_seq, tmp_path):
    import shutil

    seq = tmp_path / "seq"
    shutil.copytree(indoor_seq, seq)
    r = run_cli("imu", seq, "--rate", "100", "--json", timeout=120)
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout.strip().splitlines()[-1])
    rows = np.loadtxt(seq / "imu0" / "data.csv", delimiter=",", comments="#")
    assert rows.shape == (res["samples"], 7) and np.all(np.diff(rows[:, 0]) == 1e7)  # ns, 100 Hz
    assert abs(np.linalg.norm(rows[:, 4:], axis=1).mean() - 9.81) < 0.5  # gravity dominates a hand-held camera
    imu_yaml = (seq / "imu0" / "imu.yaml").read_text()
    assert "accelerometer_noise_density: 0.002" in imu_yaml and "update_rate: 100" in imu_yaml
    cam = (seq / "imu0" / "camchain.yaml").read_text()
    assert "T_cam_imu:" in cam and "intrinsics: [" in cam
    with pytest.raises(ImuError, match="6 or more"):
        simulate(np.arange(4) * 0.1, np.tile(np.eye(4), (4, 1, 1)))
    t, T = _circle()
    T[7] = np.nan
    with pytest.raises(ImuError, match="frames without a pose"):
        simulate(t, T)
    with pytest.raises(ImuError, match="rate must be"):
        simulate(*_circle(), ImuConfig(rate=0.0))
    r = run_cli("imu", tmp_path / "nowhere", timeout=120)
    assert r.returncode == 2 and "not found" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    # generate --imu on fewer frames than the spline needs: one line, exit 2, before anything is rendered
    g = run_cli("generate", "indoor", "--frames", "4", "--imu", "200", "--out", tmp_path / "few", timeout=120)
    assert g.returncode == 2 and "--imu needs 6 or more frames" in g.stderr and not (tmp_path / "few").exists()
    assert "internal error" not in g.stderr and len(g.stderr.strip().splitlines()) == 1
    assert GRAVITY[2] == -9.81 and imu_for_sequence  # the world is z up
