"""Readers of the public benchmarks' layouts: Replica (NICE-SLAM), ScanNet (SensReader export) and EuRoC
(ASL folders): tiny folders written here to the documented layout, plus the real EuRoC cam0 sensor.yaml
in tests/data/readers (sources in tests/data/readers/SOURCES.md)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from slam_core.data import open_sequence
from slam_core.data.readers import (EuRoCSequence, ReplicaSequence, ScanNetSequence, _Undistorter,
                                    read_sensor_yaml)
from slam_core.errors import DatasetError
from slam_core.io.images import read_color, write_png

DATA = Path(__file__).resolve().parent / "data" / "readers"
W, H = 64, 48


def _pose(k: int) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [0.1 * k, -0.2 + 0.05 * k, 0.3 * k]).as_matrix()
    T[:3, 3] = [0.5 * k, -0.25 * k, 1.0 + 0.125 * k]
    return T


def _row(T) -> str:
    return " ".join(repr(float(x)) for x in np.asarray(T).ravel())


def _image(k: int, w=W, h=H) -> np.ndarray:
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    return np.stack([(u * 4 + k * 10) % 256, (v * 5) % 256, np.full_like(u, 40 * k % 256)], -1).astype(np.uint8)


def _depth_u16(k: int, w=W, h=H) -> np.ndarray:
    d = (1000 + 37 * np.arange(w * h).reshape(h, w) + 100 * k).astype(np.uint16)
    d[0, :5] = 0  # invalid
    return d


def _write_jpg(path: Path, rgb: np.ndarray) -> None:
    assert cv2.imwrite(str(path), rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])


# ------------------------------------------------------------------------------------------------ Replica

def _replica(tmp_path, n=3, params="parent", w=W, h=H) -> Path:
    base = tmp_path / "Replica"
    root = base / "room0"
    (root / "results").mkdir(parents=True)
    for k in range(n):
        _write_jpg(root / "results" / f"frame{k:06d}.jpg", _image(k, w, h))
        write_png(root / "results" / f"depth{k:06d}.png", _depth_u16(k, w, h))
    (root / "traj.txt").write_text("".join(_row(_pose(k)) + "\n" for k in range(n)))
    cam = {"camera": {"w": w, "h": h, "fx": 60.0, "fy": 61.0, "cx": 31.5, "cy": 23.5, "scale": 6553.5}}
    if params == "parent":
        (base / "cam_params.json").write_text(json.dumps(cam, indent=4))
    return root


def test_replica_reads_depth_intrinsics_and_poses_as_written(tmp_path):
    root = _replica(tmp_path)
    seq = open_sequence(root)
    assert isinstance(seq, ReplicaSequence) and len(seq) == 3 and seq.has_groundtruth and seq.name == "room0"
    c = seq.camera
    assert (c.width, c.height, c.fx, c.fy, c.cx, c.cy) == (W, H, 60.0, 61.0, 31.5, 23.5)
    assert seq.depth_scale == 6553.5 and seq.intrinsics_source == str(tmp_path / "Replica" / "cam_params.json")
    assert np.array_equal(seq.timestamps(), np.arange(3) / 30.0)
    gt = seq.groundtruth_poses()
    for k in range(3):
        f = seq[k]
        assert f.rgb.shape == (H, W, 3) and f.rgb.dtype == np.uint8
        assert np.abs(f.rgb.astype(int) - _image(k)).mean() < 3  # JPEG
        assert f.depth.dtype == np.float32
        assert np.array_equal(f.depth, (_depth_u16(k) / 6553.5).astype(np.float32))
        assert f.depth[0, 0] == 0
        assert np.array_equal(f.T_world_cam, _pose(k)) and np.array_equal(gt[k], _pose(k))
        assert f.timestamp == k / 30.0
    # a cam_params.json in the scene folder wins over the parent's; its scale is used
    (root / "cam_params.json").write_text(json.dumps(
        {"camera": {"w": W, "h": H, "fx": 70.0, "fy": 70.0, "cx": 30.0, "cy": 20.0, "scale": 1000.0}}))
    seq = ReplicaSequence(root)
    assert seq.camera.fx == 70.0 and seq.depth_scale == 1000.0
    assert np.array_equal(seq[1].depth, (_depth_u16(1) / 1000.0).astype(np.float32))
    small = ReplicaSequence(root, resize=(32, 24))
    assert small[0].rgb.shape == (24, 32, 3) and small.camera.fx == 35.0


def test_replica_defaults_are_nice_slam_replica_yaml(tmp_path):
    root = _replica(tmp_path, n=1, params=None, w=1200, h=680)
    seq = open_sequence(root)
    c = seq.camera
    assert (c.width, c.height, c.fx, c.fy, c.cx, c.cy) == (1200, 680, 600.0, 600.0, 599.5, 339.5)
    assert seq.depth_scale == 6553.5 and "defaults" in seq.intrinsics_source
    assert np.array_equal(seq[0].depth, (_depth_u16(0, 1200, 680) / 6553.5).astype(np.float32))


def _err(fn, *names):
    with pytest.raises(DatasetError) as e:
        fn()
    msg = str(e.value)
    assert "\n" not in msg, msg
    for n in names:
        assert str(n) in msg, msg
    return msg


def test_replica_bad_inputs_name_the_file(tmp_path):
    root = _replica(tmp_path)
    res, traj = root / "results", root / "traj.txt"
    # the defaults only fit 1200x680 images: other sizes without cam_params.json are refused
    shutil.move(tmp_path / "Replica" / "cam_params.json", tmp_path / "cp.json")
    _err(lambda: ReplicaSequence(root), res / "frame000000.jpg", "1200x680")
    shutil.move(tmp_path / "cp.json", tmp_path / "Replica" / "cam_params.json")
    good = traj.read_text()
    traj.write_text("\n".join(good.splitlines()[:2]) + "\n")
    _err(lambda: open_sequence(root), traj, "2 poses for 3 frames")
    lines = good.splitlines()
    traj.write_text("\n".join([lines[0], " ".join(lines[1].split()[:15]), lines[2]]) + "\n")
    _err(lambda: ReplicaSequence(root), f"{traj}:2:", "16 numbers")
    bad = _pose(1)
    bad[:3, :3] *= 2.0
    traj.write_text("\n".join([lines[0], _row(bad), lines[2]]) + "\n")
    _err(lambda: ReplicaSequence(root), f"{traj}:2:", "not a rotation")
    parts = lines[1].split()
    parts[3] = "nan"
    traj.write_text("\n".join([lines[0], " ".join(parts), lines[2]]) + "\n")
    _err(lambda: ReplicaSequence(root), f"{traj}:2:", "non-finite")
    traj.write_text(good)
    (res / "depth000001.png").unlink()
    _err(lambda: open_sequence(root), res / "depth000001.png", "missing")
    write_png(res / "depth000001.png", _depth_u16(1)[:, :10])
    _err(lambda: ReplicaSequence(root)[1], res / "depth000001.png", "size 10x48")
    write_png(res / "depth000001.png", _depth_u16(1).astype(np.uint8))
    _err(lambda: ReplicaSequence(root)[1], res / "depth000001.png", "16-bit")
    write_png(res / "depth000001.png", _depth_u16(1))
    write_png(res / "depth000007.png", _depth_u16(1))
    _err(lambda: ReplicaSequence(root), res / "depth000007.png", "no colour frame")
    (res / "depth000007.png").unlink()
    (res / "frame000001.jpg").unlink()
    _err(lambda: ReplicaSequence(root), res / "frame000001.jpg", "0..N-1")
    _write_jpg(res / "frame000001.jpg", _image(1))
    cp = tmp_path / "Replica" / "cam_params.json"
    for camera, what in [({"w": W, "h": H, "fx": -1.0, "fy": 60.0, "cx": 31.5, "cy": 23.5}, "focal"),
                         ({"w": W, "h": H, "fy": 60.0, "cx": 31.5, "cy": 23.5}, "'fx'"),
                         ({"w": 640, "h": 480, "fx": 60.0, "fy": 60.0, "cx": 31.5, "cy": 23.5}, "640x480"),
                         ({"w": W, "h": H, "fx": 60.0, "fy": 60.0, "cx": 31.5, "cy": 23.5, "scale": 0}, "scale")]:
        cp.write_text(json.dumps({"camera": camera}))
        _err(lambda: ReplicaSequence(root), cp, what)
    cp.write_text("{not json")
    _err(lambda: ReplicaSequence(root), cp, "JSON")


# ------------------------------------------------------------------------------------------------ ScanNet

CW, CH = 96, 72  # colour bigger than depth, as ScanNet's 1296x968 / 640x480
K_COLOR = np.array([[90.0, 0, 47.5, 0], [0, 91.0, 35.5, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
K_DEPTH = np.array([[58.5, 0, 31.25, 0], [0, 59.25, 23.75, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
SCANNET_IDS = [0, 1, 2, 10]  # 10 after 2: numeric order, not lexicographic


def _scannet(tmp_path, colour=(CW, CH)) -> Path:
    root = tmp_path / "scene0000_00"
    for d in ("color", "depth", "pose", "intrinsic"):
        (root / d).mkdir(parents=True)
    for k in SCANNET_IDS:
        _write_jpg(root / "color" / f"{k}.jpg", _image(k, *colour))
        write_png(root / "depth" / f"{k}.png", _depth_u16(k))
        T = np.full((4, 4), -np.inf) if k == 2 else _pose(k)
        (root / "pose" / f"{k}.txt").write_text("\n".join(" ".join(repr(float(x)) for x in r) for r in T) + "\n")
    for name, K in (("intrinsic_color.txt", K_COLOR), ("intrinsic_depth.txt", K_DEPTH)):
        (root / "intrinsic" / name).write_text("\n".join(" ".join(f"{x:f}" for x in r) for r in K) + "\n")
    return root


def test_scannet_frames_at_depth_size_with_depth_intrinsics(tmp_path):
    root = _scannet(tmp_path)
    seq = open_sequence(root)
    assert isinstance(seq, ScanNetSequence) and len(seq) == 4 and seq.has_groundtruth
    c = seq.camera
    assert (c.width, c.height, c.fx, c.fy, c.cx, c.cy) == (W, H, 58.5, 59.25, 31.25, 23.75)
    assert seq.intrinsics_source.endswith("intrinsic_depth.txt")
    assert np.array_equal(seq.timestamps(), np.array(SCANNET_IDS) / 30.0)
    assert seq.invalid_pose_frames == [2]
    gt = seq.groundtruth_poses()
    assert gt.shape == (4, 4, 4) and np.isnan(gt[2]).all()
    for i, k in enumerate(SCANNET_IDS):
        f = seq[i]
        colour = read_color(root / "color" / f"{k}.jpg")
        assert colour.shape == (CH, CW, 3)
        assert np.array_equal(f.rgb, cv2.resize(colour, (W, H), interpolation=cv2.INTER_AREA))
        assert f.depth.dtype == np.float32 and f.depth.shape == (H, W)
        assert np.array_equal(f.depth, _depth_u16(k).astype(np.float32) / 1000.0) and f.depth[0, 0] == 0
        assert f.timestamp == k / 30.0
        if k == 2:
            assert f.T_world_cam is None
        else:
            assert np.array_equal(f.T_world_cam, _pose(k)) and np.array_equal(gt[i], _pose(k))


def test_scannet_same_size_uses_colour_intrinsics(tmp_path):
    root = _scannet(tmp_path, colour=(W, H))
    K = K_COLOR.copy()
    K[0, 2], K[1, 2] = 30.0, 22.0
    (root / "intrinsic" / "intrinsic_color.txt").write_text(" ".join(map(str, K.ravel())))
    seq = ScanNetSequence(root)
    assert (seq.camera.fx, seq.camera.fy, seq.camera.cx, seq.camera.cy) == (90.0, 91.0, 30.0, 22.0)
    assert np.array_equal(seq[3].rgb, read_color(root / "color" / "10.jpg"))


def test_scannet_published_intrinsics_format(tmp_path):
    """SensReader writes the 4x4 with '%f' numbers; the values of scene0000_00's depth camera as quoted
    in public code (no real file of it was found to copy)."""
    root = _scannet(tmp_path)
    text = ("577.590698 0.000000 318.905426 0.000000\n0.000000 578.729797 242.683609 0.000000\n"
            "0.000000 0.000000 1.000000 0.000000\n0.000000 0.000000 0.000000 1.000000\n")
    (root / "intrinsic" / "intrinsic_depth.txt").write_text(text)
    for k in SCANNET_IDS:
        write_png(root / "depth" / f"{k}.png", np.zeros((480, 640), np.uint16))
    seq = ScanNetSequence(root)
    c = seq.camera
    assert (c.width, c.height, c.fx, c.fy, c.cx, c.cy) == (640, 480, 577.590698, 578.729797, 318.905426, 242.683609)


def test_scannet_bad_inputs_name_the_file(tmp_path):
    root = _scannet(tmp_path)
    (root / "depth" / "1.png").unlink()
    _err(lambda: open_sequence(root), root / "depth" / "1.png", "missing")
    write_png(root / "depth" / "1.png", _depth_u16(1))
    (root / "pose" / "10.txt").unlink()
    _err(lambda: ScanNetSequence(root), root / "pose" / "10.txt", "missing")
    p = root / "pose" / "10.txt"
    bad = _pose(10)
    bad[:3, :3] *= 1.5
    p.write_text(_row(bad))
    _err(lambda: ScanNetSequence(root), p, "not a rotation")
    half = _pose(10)
    half[0, 0] = -np.inf
    p.write_text(_row(half))
    _err(lambda: ScanNetSequence(root), p, "non-finite")
    p.write_text("1 0 0 0\n0 1 0 0\n0 0 1\n")
    _err(lambda: ScanNetSequence(root), p, "16 numbers")
    p.write_text("1 0 0 0\n0 1 x 0\n0 0 1 0\n0 0 0 1\n")
    _err(lambda: ScanNetSequence(root), f"{p}:2:", "not a number")
    p.write_text(_row(_pose(10)))
    kd = root / "intrinsic" / "intrinsic_depth.txt"
    good = kd.read_text()
    kd.unlink()
    _err(lambda: ScanNetSequence(root), kd, "missing")
    kd.write_text("577.59 0 318.9 0\n0 578.7 242.6 0\n0 0 1 0\n")
    _err(lambda: ScanNetSequence(root), kd, "16 numbers")
    kd.write_text(good.replace("31.25", "331.25"))  # principal point outside the 64x48 depth image
    _err(lambda: ScanNetSequence(root), kd, "principal point")
    kd.write_text(good.replace("58.500000", "nan"))
    _err(lambda: ScanNetSequence(root), kd, "non-finite")
    kd.write_text(good)
    write_png(root / "depth" / "10.png", _depth_u16(10)[:20])
    _err(lambda: ScanNetSequence(root)[3], root / "depth" / "10.png", "size 64x20")


# ------------------------------------------------------------------------------------------------ EuRoC

T0 = 1403636579763555584  # a EuRoC MH_01-like epoch in ns
T_BS = np.eye(4)
T_BS[:3, :3] = Rotation.from_euler("zyx", [90.0, 2.0, -1.0], degrees=True).as_matrix()
T_BS[:3, 3] = [-0.0216, -0.0647, 0.0098]
V, OMEGA = np.array([0.8, -0.3, 0.1]), 0.7  # body: constant velocity, constant yaw rate (interpolation is exact)
GT_HEADER = ("#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], "
             "v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], b_w_RS_S_x [rad s^-1], "
             "b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], "
             "b_a_RS_S_z [m s^-2]")
# image times (s after T0): before the ground truth, exactly on a sample, between samples, after it
IMG_DT_NS = [0, 50_000_000, 100_000_000 + 1_234_567, 152_500_000, 200_000_000, 350_000_000]
GT_FROM_NS, GT_TO_NS, GT_STEP_NS = 10_000_000, 300_000_000, 5_000_000  # 200 Hz


def _body(dt_ns: int) -> np.ndarray:
    t = dt_ns * 1e-9
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", 0.3 + OMEGA * t).as_matrix() @ Rotation.from_euler("x", 0.2).as_matrix()
    T[:3, 3] = np.array([1.0, 2.0, 0.5]) + V * t
    return T


def _sensor_yaml(intrinsics="[60.0, 61.0, 31.5, 23.5]", coeffs="[0.0, 0.0, 0.0, 0.0]", T=T_BS, res="[64, 48]"):
    rows = [", ".join(repr(float(x)) for x in r) for r in T]
    data = ",\n         ".join(rows)
    return (f"# General sensor definitions.\nsensor_type: camera\ncomment: test cam0\n\n"
            f"# Sensor extrinsics wrt. the body-frame.\nT_BS:\n  cols: 4\n  rows: 4\n  data: [{data}]\n\n"
            f"rate_hz: 20\nresolution: {res}\ncamera_model: pinhole\nintrinsics: {intrinsics} #fu, fv, cu, cv\n"
            f"distortion_model: radial-tangential\ndistortion_coefficients: {coeffs}\n")


def _euroc(tmp_path, yaml_text=None, w=W, h=H, gt=True) -> Path:
    root = tmp_path / "MH_01_easy"
    cam = root / "mav0" / "cam0"
    (cam / "data").mkdir(parents=True)
    rows = ["#timestamp [ns],filename"]
    for k, dt in enumerate(IMG_DT_NS):
        name = f"{T0 + dt}.png"
        write_png(cam / "data" / name, _image(k, w, h)[..., 0])  # greyscale, as EuRoC's
        rows.append(f"{T0 + dt},{name}")
    (cam / "data.csv").write_text("\n".join(rows) + "\n")
    (cam / "sensor.yaml").write_text(yaml_text or _sensor_yaml())
    if gt:
        g = root / "mav0" / "state_groundtruth_estimate0"
        g.mkdir()
        lines = [GT_HEADER]
        for dt in range(GT_FROM_NS, GT_TO_NS + 1, GT_STEP_NS):
            T = _body(dt)
            x, y, z, wq = Rotation.from_matrix(T[:3, :3]).as_quat()
            vals = [*T[:3, 3], wq, x, y, z, *V, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
            lines.append(f"{T0 + dt}," + ",".join(repr(float(v)) for v in vals))
        (g / "data.csv").write_text("\n".join(lines) + "\n")
    return root


def test_euroc_interpolated_body_pose_composed_with_T_BS(tmp_path):
    root = _euroc(tmp_path)
    for where in (root, root / "mav0"):
        seq = open_sequence(where)
        assert isinstance(seq, EuRoCSequence) and len(seq) == len(IMG_DT_NS) and seq.name == "MH_01_easy"
    c = seq.camera
    assert (c.width, c.height, c.fx, c.fy, c.cx, c.cy) == (W, H, 60.0, 61.0, 31.5, 23.5)
    assert np.array_equal(seq.T_BS, T_BS)
    assert seq.distortion["coeffs"] == [0.0, 0.0, 0.0, 0.0]
    ts = seq.timestamps()
    assert ts.dtype == np.float64
    assert np.allclose(ts - T0 * 1e-9, np.array(IMG_DT_NS) * 1e-9, rtol=0, atol=1e-6)
    assert np.allclose(np.diff(ts), np.diff(IMG_DT_NS) * 1e-9, rtol=0, atol=1e-6)
    gt = seq.groundtruth_poses()
    assert seq.has_groundtruth
    for i, dt in enumerate(IMG_DT_NS):
        f = seq[i]
        assert f.rgb.shape == (H, W, 3) and f.depth is None
        assert np.array_equal(f.rgb, np.repeat(_image(i)[..., :1], 3, 2))  # no distortion: the raw grey image
        assert f.timestamp == ts[i]
        if not GT_FROM_NS <= dt <= GT_TO_NS:
            assert f.T_world_cam is None and np.isnan(gt[i]).all(), dt
            continue
        expect = _body(dt) @ T_BS
        assert np.allclose(f.T_world_cam, expect, rtol=0, atol=1e-9), (dt, f.T_world_cam - expect)
        assert np.allclose(gt[i], expect, rtol=0, atol=1e-9)
        # the camera pose is not the body pose: T_BS is applied
        assert np.abs(f.T_world_cam - _body(dt)).max() > 0.01
    # the interpolated ones really lie between samples
    assert (IMG_DT_NS[2] - GT_FROM_NS) % GT_STEP_NS and (IMG_DT_NS[3] - GT_FROM_NS) % GT_STEP_NS


def test_euroc_undistorts_with_the_sensor_yaml_coefficients(tmp_path):
    coeffs = [-0.28, 0.07, 0.0002, 0.00002]
    root = _euroc(tmp_path, _sensor_yaml(coeffs=str(coeffs)), gt=False)
    seq = EuRoCSequence(root)
    assert seq.distortion["coeffs"] == coeffs and seq.distortion["undistorted"] is True
    assert seq.distortion["source"] == str(root / "mav0" / "cam0" / "sensor.yaml")
    raw = np.repeat(_image(1)[..., :1], 3, 2)
    assert np.array_equal(seq[1].rgb, _Undistorter(seq.camera, coeffs).color(raw))
    assert not np.array_equal(seq[1].rgb, raw)
    keep = EuRoCSequence(root, undistort=False)
    assert np.array_equal(keep[1].rgb, raw) and keep.distortion["undistorted"] is False


def test_euroc_without_state_groundtruth_ignores_leica_positions(tmp_path):
    root = _euroc(tmp_path, gt=False)
    (root / "mav0" / "leica0").mkdir()
    (root / "mav0" / "leica0" / "data.csv").write_text("#timestamp [ns], p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m]\n"
                                                         f"{T0},1.0,2.0,3.0\n")
    seq = open_sequence(root)
    assert not seq.has_groundtruth and "leica0" in seq.groundtruth_note
    assert seq[0].T_world_cam is None
    _err(seq.groundtruth_poses, "no ground-truth poses")


def test_euroc_real_sensor_yaml(tmp_path):
    """The EuRoC cam0 sensor.yaml as the dataset ships it (tests/data/readers/SOURCES.md)."""
    real = DATA / "euroc" / "mav0" / "cam0" / "sensor.yaml"
    values, lines = read_sensor_yaml(real)
    assert values["intrinsics"] == [458.654, 457.296, 367.215, 248.375]
    assert values["resolution"] == [752, 480] and values["rate_hz"] == 20
    assert values["distortion_model"] == "radial-tangential" and values["camera_model"] == "pinhole"
    assert values["distortion_coefficients"] == [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]
    assert values["T_BS"]["rows"] == 4 and values["T_BS"]["cols"] == 4 and len(values["T_BS"]["data"]) == 16
    assert values["T_BS"]["data"][:4] == [0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975]
    assert values["comment"] == "VI-Sensor cam0 (MT9M034)" and lines["intrinsics"] == 18
    try:  # the small parser agrees with PyYAML where it happens to be installed (not a dependency)
        import yaml
    except ImportError:
        yaml = None
    if yaml is not None:
        assert yaml.safe_load(real.read_text()) == values
    # a whole sequence with it: 752x480 frames, undistorted, T_BS the published extrinsics
    root = _euroc(tmp_path, real.read_text(), w=752, h=480)
    seq = open_sequence(root)
    c = seq.camera
    assert (c.width, c.height, c.fx, c.fy, c.cx, c.cy) == (752, 480, 458.654, 457.296, 367.215, 248.375)
    assert seq.distortion["coeffs"] == [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]
    assert np.array_equal(seq.T_BS, np.array(values["T_BS"]["data"]).reshape(4, 4))
    f = seq[2]
    assert f.rgb.shape == (480, 752, 3)
    assert np.allclose(f.T_world_cam, _body(IMG_DT_NS[2]) @ seq.T_BS, rtol=0, atol=1e-9)


def test_euroc_bad_inputs_name_the_file(tmp_path):
    root = _euroc(tmp_path)
    cam = root / "mav0" / "cam0"
    y = cam / "sensor.yaml"
    y.unlink()
    _err(lambda: open_sequence(root), y, "missing")  # mav0/cam0/data.csv without sensor.yaml: still EuRoC
    _err(lambda: EuRoCSequence(root), y, "missing")
    y.write_text(_sensor_yaml(intrinsics="[60.0, 61.0, 31.5]"))
    _err(lambda: EuRoCSequence(root), f"{y}:17:", "'intrinsics'")
    y.write_text(_sensor_yaml(intrinsics="[-60.0, 61.0, 31.5, 23.5]"))
    _err(lambda: EuRoCSequence(root), f"{y}:17:", "focal")
    y.write_text(_sensor_yaml(intrinsics="[60.0, 61.0, 31.5, oops]"))
    _err(lambda: EuRoCSequence(root), f"{y}:17:", "'intrinsics'")
    y.write_text(_sensor_yaml(res="[640, 480]"))
    _err(lambda: EuRoCSequence(root), y, "640x480", "64x48")
    bad = T_BS.copy()
    bad[:3, :3] *= 1.1
    y.write_text(_sensor_yaml(T=bad))
    _err(lambda: EuRoCSequence(root), y, "T_BS", "not a rotation")
    y.write_text(_sensor_yaml().replace("  data: [", "  data: [1.0, "))
    _err(lambda: EuRoCSequence(root), y, "'T_BS.data'", "16")
    y.write_text(_sensor_yaml().replace("  data: [", "  data: ").replace("1.0]\n", "1.0\n"))
    _err(lambda: EuRoCSequence(root), y)
    y.write_text(_sensor_yaml().replace("distortion_model: radial-tangential", "distortion_model: equidistant"))
    _err(lambda: EuRoCSequence(root), f"{y}:18:", "equidistant")
    y.write_text(_sensor_yaml().replace("T_BS:\n  cols: 4\n  rows: 4\n", "T_BS:\n  cols: 4\n  rows: 3\n"))
    _err(lambda: EuRoCSequence(root), y, "rows")
    y.write_text(_sensor_yaml())
    csv = cam / "data.csv"
    good = csv.read_text()
    first = cam / "data" / f"{T0}.png"
    first.unlink()
    _err(lambda: EuRoCSequence(root), first, f"{csv}:2")
    write_png(first, _image(0)[..., 0])
    csv.write_text(good.replace(f"{T0},", "1.5e18,", 1))
    _err(lambda: EuRoCSequence(root), f"{csv}:2:", "nanoseconds")
    csv.write_text(good + f"{T0},{T0}.png\n")
    _err(lambda: EuRoCSequence(root), f"{csv}:8:", "repeats line 2")
    csv.write_text(good)
    write_png(first, _image(0)[:20, :, 0])
    _err(lambda: EuRoCSequence(root), y, "64x48", first)
    write_png(first, _image(0)[..., 0])
    g = root / "mav0" / "state_groundtruth_estimate0" / "data.csv"
    lines = g.read_text().splitlines()
    q_bad = lines[3].split(",")
    q_bad[4:8] = ["0.5", "0.0", "0.0", "0.0"]
    g.write_text("\n".join(lines[:3] + [",".join(q_bad)] + lines[4:]) + "\n")
    _err(lambda: EuRoCSequence(root), f"{g}:4:", "quaternion")
    g.write_text("\n".join(lines[:3] + [",".join(lines[3].split(",")[:5])] + lines[4:]) + "\n")
    _err(lambda: EuRoCSequence(root), f"{g}:4:", "fields")
    g.write_text("\n".join(lines[:3] + [lines[3].replace(lines[3].split(",")[1], "x", 1)] + lines[4:]) + "\n")
    _err(lambda: EuRoCSequence(root), f"{g}:4:", "not a number")
    g.write_text("\n".join(lines + [lines[5]]) + "\n")
    _err(lambda: EuRoCSequence(root), g, "repeats line 6")
