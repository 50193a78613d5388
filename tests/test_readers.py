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
    f = seq[3]
    assert f.depth[0, 0] == 4.0 and f.rgb[0, 0, 0] == 60 and abs(f.T_world_cam[0, 3] - 0.3) < 1e-9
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
