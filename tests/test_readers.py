"""Dataset readers: the real 7-Scenes frames in shared/, TUM, KITTI and image folders made here."""

import json
from pathlib import Path

import numpy as np
import pytest

from slam_core.data import open_sequence
from slam_core.data.readers import KITTISequence, SevenScenesSequence, TUMSequence, associate
from slam_core.errors import DatasetError
from slam_core.geometry.warp import depth_warp_residuals
from slam_core.io.images import write_png
from slam_core.io.tum import write_tum

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "7scenes-redkitchen-150-199"
needs_shared = pytest.mark.skipif(not SHARED.is_dir(), reason="shared/data is not beside this checkout")


@needs_shared
def test_seven_scenes_depth_warps_to_about_a_centimetre():
    seq = open_sequence(SHARED)
    assert isinstance(seq, SevenScenesSequence) and len(seq) == 50
    assert (seq.camera.fx, seq.camera.cx, seq.camera.cy) == (585.0, 320.0, 240.0)
    medians = []
    for i in range(0, 45, 5):
        a, b = seq[i], seq[i + 5]
        r = depth_warp_residuals(a.depth, a.T_world_cam, b.depth, b.T_world_cam, seq.camera, stride=4)
        assert len(r) > 5000
        medians.append(np.median(r))
    print("7-Scenes warp medians (m):", np.round(medians, 4))
    assert 0.002 < np.median(medians) < 0.02
    small = open_sequence(SHARED, resize=(320, 240))
    f = small[0]
    assert f.rgb.shape == (240, 320, 3) and f.depth.shape == (240, 320) and small.camera.fx == 292.5
    assert small.camera.cx == (320 + 0.5) / 2 - 0.5


@needs_shared
def test_seven_scenes_jpeg_colour_and_the_default_intrinsics(tmp_path):
    """The real frames re-encoded as frame-*.color.jpg (as some copies of 7-Scenes ship them), without
    camera-intrinsics.txt: detected as 7-Scenes, the dataset's published intrinsics (585, 585, 320, 240),
    the colour within JPEG error of the PNG, depth and poses unchanged."""
    import shutil

    import cv2

    src = SHARED / "rgbd-frames"
    dst = tmp_path / "7s-jpg"
    dst.mkdir()
    ids = sorted(int(p.name[6:12]) for p in src.glob("frame-*.color.png"))[:10]
    for i in ids:
        stem = f"frame-{i:06d}"
        img = cv2.imread(str(src / f"{stem}.color.png"))
        assert cv2.imwrite(str(dst / f"{stem}.color.jpg"), img, [cv2.IMWRITE_JPEG_QUALITY, 95])
        for kind in ("depth.png", "pose.txt"):
            shutil.copy(src / f"{stem}.{kind}", dst / f"{stem}.{kind}")
    seq, ref = open_sequence(dst), open_sequence(SHARED)
    assert isinstance(seq, SevenScenesSequence) and len(seq) == 10
    assert (seq.camera.fx, seq.camera.fy, seq.camera.cx, seq.camera.cy) == (585.0, 585.0, 320.0, 240.0)
    a, b = seq[3], ref[3]
    assert np.abs(a.rgb.astype(float) - b.rgb.astype(float)).mean() < 3.0
    assert np.array_equal(a.depth, b.depth) and np.array_equal(a.T_world_cam, b.T_world_cam)
    (dst / f"frame-{ids[0]:06d}.color.png").write_bytes((src / f"frame-{ids[0]:06d}.color.png").read_bytes())
    with pytest.raises(DatasetError, match="two colour files"):
        open_sequence(dst)


def test_associate_greedy_nearest():
    a = np.array([0.0, 0.033, 0.066, 0.5])
    b = np.array([0.001, 0.030, 0.070, 0.2])
    assert associate(a, b, 0.02) == [(0, 0), (1, 1), (2, 2)]


def _tum_folder(tmp_path, n=5):
    root = tmp_path / "rgbd_dataset_freiburg1_test"
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    rgb_lines, depth_lines = [], []
    for i in range(n):
        t = 100 + i / 30
        write_png(root / "rgb" / f"{t:.6f}.png", np.full((48, 64, 3), i * 20, np.uint8))
        write_png(root / "depth" / f"{t + 0.004:.6f}.png", np.full((48, 64), 5000 * (1 + i), np.uint16))
        rgb_lines.append(f"{t:.6f} rgb/{t:.6f}.png")
        depth_lines.append(f"{t + 0.004:.6f} depth/{t + 0.004:.6f}.png")
    (root / "rgb.txt").write_text("# rgb\n" + "\n".join(rgb_lines) + "\n")
    (root / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, 0, 3] = np.arange(n) * 0.1
    write_tum(root / "groundtruth.txt", 100 + np.arange(n) / 30 + 0.002, T)
    return root


def test_tum_reader(tmp_path):
    root = _tum_folder(tmp_path)
    seq = open_sequence(root)
    assert isinstance(seq, TUMSequence) and len(seq) == 5
    assert abs(seq.camera.fx - 51.73) < 1e-9  # freiburg1 calibration (640x480) from the folder name, scaled
    f = seq[3]  # undistorted (freiburg1): the centre keeps its value, a corner with no source is 0
    assert f.depth[24, 32] == 4.0 and f.rgb[24, 32, 0] == 60 and abs(f.T_world_cam[0, 3] - 0.3) < 1e-9
    assert f.depth[0, 0] == 0.0 and seq.distortion["undistorted"]
    (root / "rgb" / sorted(p.name for p in (root / "rgb").iterdir())[2]).unlink()
    with pytest.raises(DatasetError, match="rgb frame missing"):
        seq[2]
    renamed = tmp_path / "plain"
    root.rename(renamed)
    with pytest.raises(DatasetError, match="no intrinsics"):
        open_sequence(renamed)
    (renamed / "intrinsics.json").write_text(json.dumps({"fx": -5, "fy": 50, "cx": 31.5, "cy": 23.5}))
    with pytest.raises(DatasetError, match="positive"):
        open_sequence(renamed)


def test_tum_freiburg1_frames_are_undistorted_with_the_published_coefficients(tmp_path):
    """A 640x480 freiburg1 folder whose frames were distorted here with the published fr1 coefficients
    (each distorted pixel sampled from an ideal pinhole image at cv2.undistortPoints of itself): the
    reader gives back the pinhole image (colour bilinear, depth nearest), and the raw frames with
    undistort=False; freiburg3 (published undistorted) is left alone."""
    import cv2

    from slam_core.data.readers import TUM_DISTORTION, TUM_INTRINSICS

    fx, fy, cx, cy = TUM_INTRINSICS["freiburg1"]
    K, D = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]]), np.array(TUM_DISTORTION["freiburg1"])
    v, u = np.mgrid[0:480, 0:640].astype(np.float32)
    ideal = np.stack([127 + 100 * np.sin(u / 23.0) * np.cos(v / 31.0), 127 + 90 * np.sin((u + v) / 40.0),
                      (u / 640 * 255)], -1).astype(np.uint8)
    z_ideal = (5000 * (1.0 + u / 640.0 + np.where(u > 320, 0.5, 0.0))).astype(np.uint16)  # a step edge at u = 320
    und = cv2.undistortPoints(np.stack([u.ravel(), v.ravel()], 1)[:, None], K, D, P=K)[:, 0].reshape(480, 640, 2)
    mx, my = und[..., 0].astype(np.float32), und[..., 1].astype(np.float32)
    dist_rgb = cv2.remap(ideal, mx, my, cv2.INTER_LINEAR)
    dist_z = cv2.remap(z_ideal, mx, my, cv2.INTER_NEAREST)
    results = {}
    for name in ("freiburg1", "freiburg3"):
        root = tmp_path / f"rgbd_dataset_{name}_desk"
        (root / "rgb").mkdir(parents=True)
        (root / "depth").mkdir()
        write_png(root / "rgb" / "1.000000.png", dist_rgb)
        write_png(root / "depth" / "1.000000.png", dist_z)
        (root / "rgb.txt").write_text("1.000000 rgb/1.000000.png\n")
        (root / "depth.txt").write_text("1.000000 depth/1.000000.png\n")
        results[name] = root
    seq = open_sequence(results["freiburg1"])
    f = seq[0]
    inner = (slice(60, 420), slice(80, 560))
    err = np.abs(f.rgb[inner].astype(float) - ideal[inner].astype(float))
    raw_err = np.abs(dist_rgb[inner].astype(float) - ideal[inner].astype(float))
    assert err.mean() < 2.0 and raw_err.mean() > 10 * err.mean(), (err.mean(), raw_err.mean())
    zi = z_ideal[inner].astype(np.float32) / 5000.0
    near = np.abs(f.depth[inner] - zi) < 0.01
    assert near.mean() > 0.97  # nearest-neighbour twice: exact but for pixels beside the step and rounding
    step = f.depth[inner][:, 230:250]  # around the step (u 310-330): 1.48-1.52 m left of it, 1.98-2.02 m right
    assert np.all((np.abs(step - 1.5) < 0.04) | (np.abs(step - 2.0) < 0.04)), "a depth mixed across the edge"
    assert seq.distortion == {"model": "opencv k1 k2 p1 p2 k3", "coeffs": list(TUM_DISTORTION["freiburg1"]),
                              "source": "published freiburg1 calibration", "undistorted": True}
    raw = TUMSequence(results["freiburg1"], undistort=False)
    assert np.array_equal(raw[0].rgb, dist_rgb) and raw.distortion["undistorted"] is False
    fr3 = open_sequence(results["freiburg3"])
    assert fr3.distortion is None and np.array_equal(fr3[0].rgb, dist_rgb)


def test_kitti_and_image_folder(tmp_path):
    root = tmp_path / "kitti"
    (root / "image_2").mkdir(parents=True)
    for i in range(4):
        write_png(root / "image_2" / f"{i:06d}.png", np.full((40, 120, 3), i, np.uint8))
    (root / "calib.txt").write_text("P0: " + " ".join(["0"] * 12) + "\nP2: 100 0 59.5 4 0 100 19.5 0 0 0 1 0\n")
    T = np.tile(np.eye(4), (4, 1, 1))
    T[:, 2, 3] = np.arange(4) * 1.0
    np.savetxt(root / "poses.txt", T[:, :3, :].reshape(4, 12))
    seq = open_sequence(root)
    assert isinstance(seq, KITTISequence) and len(seq) == 4 and seq.camera.fx == 100.0
    assert seq[2].T_world_cam[2, 3] == 2.0 and seq.timestamps()[1] == 0.1
    np.savetxt(root / "poses.txt", T[:3, :3, :].reshape(3, 12))
    with pytest.raises(DatasetError, match="3 poses for 4 images"):
        open_sequence(root)
    folder = tmp_path / "video"
    folder.mkdir()
    for i in range(3):
        write_png(folder / f"img{i:03d}.jpg".replace(".jpg", ".png"), np.zeros((30, 40, 3), np.uint8))
    with pytest.raises(DatasetError, match="no intrinsics"):
        open_sequence(folder)
    (folder / "intrinsics.txt").write_text("35 35 19.5 14.5\n")
    seq = open_sequence(folder, resize=(20, 15))
    assert len(seq) == 3 and not seq.has_groundtruth and seq[1].rgb.shape == (15, 20, 3)
    with pytest.raises(DatasetError, match="not found"):
        open_sequence(tmp_path / "nothing")
