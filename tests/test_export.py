"""``blendslam export``: each format read back by its own client (pycolmap; nerfstudio's documented
camera conventions re-implemented here; blendslam's KITTI / TUM / nerfstudio / COLMAP readers)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import run_cli
from slam_core.data import open_sequence
from slam_core.geometry.poses import inverse, transform_points


def _export(src, fmt, out, *extra):
    r = run_cli("export", src, "--format", fmt, "--out", out, "--quiet", "--json", *extra)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def _scene_points(seq):
    sp = seq.scene_points()
    return np.stack([sp["x"], sp["y"], sp["z"]], 1).astype(np.float64)


def test_nerfstudio_conventions_reproject_scene_points(indoor_seq, tmp_path):
    """transforms.json read as docs.nerf.studio defines it (camera-to-world, OpenGL camera axes: +y up,
    looking down -z; pixel (i, j)'s centre at (i + 0.5, j + 0.5)): the true surface projects onto the
    pixels whose exported depth is its distance."""
    from slam_core.io.images import read_png

    out = tmp_path / "ns"
    res = _export(indoor_seq, "nerfstudio", out)
    seq = open_sequence(indoor_seq)
    assert res["frames"] == len(seq) and res["depth_frames"] == len(seq) and res["poses"] == "ground truth"
    meta = json.loads((out / "transforms.json").read_text())
    assert meta["camera_model"] == "OPENCV" and (meta["w"], meta["h"]) == (seq.camera.width, seq.camera.height)
    P = _scene_points(seq)
    checked = 0
    for fr in meta["frames"]:
        c2w = np.array(fr["transform_matrix"])
        X = (np.linalg.inv(c2w) @ np.c_[P, np.ones(len(P))].T).T[:, :3]
        front = X[:, 2] < -0.05  # in front of an OpenGL camera
        x, y, z = X[front].T
        u = meta["fl_x"] * x / -z + meta["cx"]   # +x right
        v = meta["fl_y"] * -y / -z + meta["cy"]  # +y up: image rows grow downwards
        col, row = np.floor(u).astype(int), np.floor(v).astype(int)
        inside = (col >= 0) & (col < meta["w"]) & (row >= 0) & (row < meta["h"])
        depth = read_png(out / fr["depth_file_path"]).astype(np.float64) * 1e-3
        d = depth[row[inside], col[inside]]
        err = np.abs(d - (-z[inside]))
        # much of the true surface a camera frames is visible (the rest is behind furniture), and there
        # the depth is its distance; the image upside down (+y taken as down) would not be
        good = (err < 0.01 + 0.01 * -z[inside]).mean()
        v_flip = np.floor(meta["fl_y"] * y / -z + meta["cy"]).astype(int)
        ok_f = (col >= 0) & (col < meta["w"]) & (v_flip >= 0) & (v_flip < meta["h"])
        flipped = (np.abs(depth[v_flip[ok_f], col[ok_f]] - (-z[ok_f])) < 0.01 + 0.01 * -z[ok_f]).mean()
        assert good > 0.4 and flipped < good / 2, fr["file_path"]
        checked += int(inside.sum())
        # the same pixels blendslam's own (OpenCV) projection picks
        i = int(fr["file_path"].split("_")[-1].split(".")[0]) - 1
        uv, _ = seq.camera.project(transform_points(inverse(seq[i].T_world_cam), P[front]))
        same = (np.round(uv[inside, 0]) == col[inside]) & (np.round(uv[inside, 1]) == row[inside])
        assert same.mean() > 0.999
    assert checked > 1000
    # the seed points splatfacto loads
    import open3d as o3d

    pc = o3d.io.read_point_cloud(str(out / meta["ply_file_path"]))
    assert len(pc.points) == res["points"] > 0 and pc.has_colors()


def test_nerfstudio_round_trip(indoor_seq, tmp_path):
    from slam_core.data.interchange import NerfstudioSequence

    out = tmp_path / "ns"
    _export(indoor_seq, "nerfstudio", out, "--every", "2")
    seq, back = open_sequence(indoor_seq), open_sequence(out)
    assert isinstance(back, NerfstudioSequence) and len(back) == 4
    assert back.camera == seq.camera
    np.testing.assert_allclose(back.groundtruth_poses(), seq.groundtruth_poses()[::2], atol=1e-12)
    np.testing.assert_allclose(back.timestamps(), seq.timestamps()[::2])
    f, g = back[1], seq[2]
    assert np.array_equal(f.rgb, g.rgb)
    ok = g.depth < 65
    assert np.abs(f.depth[ok] - g.depth[ok]).max() <= 0.0005 + 1e-6  # millimetre PNG


def test_colmap_read_by_pycolmap(indoor_seq, tmp_path):
    pycolmap = pytest.importorskip("pycolmap")
    out = tmp_path / "colmap"
    res = _export(indoor_seq, "colmap", out, "--tracks", "--max-points", "3000")
    seq = open_sequence(indoor_seq)
    rec = pycolmap.Reconstruction(str(out / "sparse" / "0"))
    assert len(rec.images) == len(seq) and len(rec.points3D) == res["points"] == 3000
    cam = rec.cameras[1]
    assert cam.model.name == "PINHOLE" and (cam.width, cam.height) == (seq.camera.width, seq.camera.height)
    # COLMAP counts pixels from the image corner: its principal point is ours + 0.5
    np.testing.assert_allclose(cam.params, [seq.camera.fx, seq.camera.fy, seq.camera.cx + 0.5, seq.camera.cy + 0.5])
    P = np.array([p.xyz for p in rec.points3D.values()])
    n_obs = 0
    for im in rec.images.values():
        i = int(im.name.split("_")[1].split(".")[0]) - 1
        T = im.cam_from_world() if callable(im.cam_from_world) else im.cam_from_world
        T_cw = np.eye(4)
        T_cw[:3, :4] = T.matrix()
        np.testing.assert_allclose(T_cw, inverse(seq[i].T_world_cam), atol=1e-9)
        Pc = transform_points(T_cw, P)
        front = Pc[:, 2] > 0.05
        uv_colmap = np.array(cam.img_from_cam(Pc[front]))
        uv_ours, _ = seq.camera.project(Pc[front])
        np.testing.assert_allclose(uv_colmap, uv_ours + 0.5, atol=1e-6)
        # every observation is where its point projects
        for p2d in im.points2D:
            if p2d.has_point3D():
                X = rec.points3D[p2d.point3D_id].xyz
                uv = np.array(cam.img_from_cam(transform_points(T_cw, X[None])))[0]
                assert np.abs(uv - p2d.xy).max() < 2e-3
                n_obs += 1
    assert n_obs == res["observations"] > 100


def test_colmap_round_trip(indoor_seq, tmp_path):
    out = tmp_path / "colmap"
    _export(indoor_seq, "colmap", out, "--every", "3")
    seq, back = open_sequence(indoor_seq), open_sequence(out)
    assert type(back).__name__ == "ColmapSequence" and back.camera == seq.camera and len(back) == 3
    np.testing.assert_allclose(back.groundtruth_poses(), seq.groundtruth_poses()[::3], atol=1e-9)
    assert np.array_equal(back[2].rgb, seq[6].rgb)


def test_kitti_layout(outdoor_seq, tmp_path):
    out = tmp_path / "kitti"
    res = _export(outdoor_seq, "kitti", out)
    seq = open_sequence(outdoor_seq)
    assert res["poses_file"] == "poses/00.txt"
    back = open_sequence(out / "sequences" / "00")
    assert type(back).__name__ == "KITTISequence" and back.camera == seq.camera
    gt = seq.groundtruth_poses()
    rel = inverse(gt[0]) @ gt  # KITTI's poses start at the identity
    np.testing.assert_allclose(back.groundtruth_poses(), rel, atol=1e-8)
    np.testing.assert_allclose(back.timestamps(), seq.timestamps() - seq.timestamps()[0], atol=1e-9)
    assert np.array_equal(back[1].rgb, seq[1].rgb)
    lines = (out / "sequences" / "00" / "calib.txt").read_text().splitlines()
    assert [line.split(":")[0] for line in lines] == ["P0", "P1", "P2", "P3", "Tr"]


def test_tum_layout(outdoor_seq, tmp_path):
    out = tmp_path / "tum"
    res = _export(outdoor_seq, "tum", out)
    seq, back = open_sequence(outdoor_seq), open_sequence(out)
    assert type(back).__name__ == "TUMSequence" and back.camera == seq.camera
    np.testing.assert_allclose(back.groundtruth_poses(), seq.groundtruth_poses(), atol=1e-6)
    f, g = back[2], seq[2]
    assert np.array_equal(f.rgb, g.rgb)
    fits = (g.depth > 0) & (g.depth < 65535 / 5000)
    assert np.abs(f.depth[fits] - g.depth[fits]).max() <= 1 / 10000 + 1e-6
    # what did not fit in 16 bits is invalid (0), and counted, never wrapped around
    far = g.depth >= 65535 / 5000 + 1e-3
    assert (f.depth[far] == 0).all()
    assert res["depth_clipped_px"] >= int(far.sum())


def test_run_export_estimate_and_alignment(tiny_run, tiny_room, tmp_path):
    from slam_core.geometry.conventions import T_world_cam_from_opengl_c2w
    from slam_core.metrics.trajectory import read_trajectory

    t_est, T_est = read_trajectory(tiny_run / "trajectory.txt")
    raw = _export(tiny_run, "nerfstudio", tmp_path / "raw")
    meta = json.loads((tmp_path / "raw" / "transforms.json").read_text())
    assert raw["poses"] == "estimate" and raw["depth_frames"] == 0 and "depth_file_path" not in meta["frames"][0]
    assert any("no depth written" in n for n in raw["notes"])
    np.testing.assert_allclose(T_world_cam_from_opengl_c2w(np.array([f["transform_matrix"] for f in meta["frames"]])),
                               T_est, atol=1e-9)
    al = _export(tiny_run, "nerfstudio", tmp_path / "sim3", "--align", "sim3")
    assert al["depth_frames"] == len(T_est) and al["poses"] == "estimate, sim3-aligned to the ground truth"
    # the alignment is the one eval reports in metrics.json
    A = json.loads((tiny_run / "metrics.json").read_text())["alignment"]
    R, t, s = np.array(A["R"]), np.array(A["t"]), A["s"]
    meta = json.loads((tmp_path / "sim3" / "transforms.json").read_text())
    T_al = T_world_cam_from_opengl_c2w(np.array([f["transform_matrix"] for f in meta["frames"]]))
    np.testing.assert_allclose(T_al[:, :3, 3], s * T_est[:, :3, 3] @ R.T + t, atol=1e-6)
    np.testing.assert_allclose(T_al[:, :3, :3], R @ T_est[:, :3, :3], atol=1e-6)
    # TUM: the frames with the ground truth, and the estimate beside it; KITTI: results/00.txt
    tum = _export(tiny_run, "tum", tmp_path / "tum")
    assert tum["estimate"] == "trajectory.txt" and tum["groundtruth_poses"] == len(T_est)
    t2, T2 = read_trajectory(tmp_path / "tum" / "trajectory.txt")
    np.testing.assert_allclose(T2, T_est, atol=1e-6)
    kit = _export(tiny_run, "kitti", tmp_path / "kitti")
    assert kit["estimate"] == "results/00.txt" and kit["poses_file"] == "poses/00.txt"


def test_export_refusals(tiny_room, tiny_run, tmp_path):
    r = run_cli("export", tiny_room, "--format", "colmap", "--out", tmp_path / "a", "--align", "sim3")
    assert r.returncode == 2 and "--align is for a run folder" in r.stderr and len(r.stderr.splitlines()) == 1
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "mine.txt").write_text("user data")
    r = run_cli("export", tiny_room, "--format", "tum", "--out", tmp_path / "b")
    assert r.returncode == 2 and "not empty" in r.stderr and (tmp_path / "b" / "mine.txt").is_file()
    _export(tiny_room, "tum", tmp_path / "c")
    r = run_cli("export", tiny_room, "--format", "tum", "--out", tmp_path / "c")
    assert r.returncode == 2 and "--force" in r.stderr
    r = run_cli("export", tiny_run, "--format", "tum", "--out", tmp_path / "d", "--data", tmp_path / "nowhere")
    assert r.returncode == 2 and "nowhere" in r.stderr and not (tmp_path / "d").exists()


def test_interchange_reader_errors(tmp_path):
    from slam_core.errors import DatasetError

    d = tmp_path / "ns"
    d.mkdir()
    (d / "transforms.json").write_text(json.dumps({"camera_model": "OPENCV_FISHEYE", "frames": [{}]}))
    with pytest.raises(DatasetError, match="OPENCV_FISHEYE"):
        open_sequence(d)
    (d / "transforms.json").write_text(json.dumps({"fl_x": 50, "fl_y": 50, "cx": 32, "cy": 24, "w": 64, "h": 48,
                                                   "frames": [{"file_path": "a.png", "transform_matrix": [[2, 0, 0, 0],
                                                              [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}]}))
    with pytest.raises(DatasetError, match=r"frames\[0\].*rotation"):
        open_sequence(d)
    c = tmp_path / "colmap" / "sparse" / "0"
    c.mkdir(parents=True)
    (c / "cameras.txt").write_text("1 OPENCV_FISHEYE 64 48 50 50 32 24 0 0 0 0\n")
    (c / "images.txt").write_text("1 1 0 0 0 0 0 0 1 a.png\n\n")
    with pytest.raises(DatasetError, match="cameras.txt:1: camera model OPENCV_FISHEYE"):
        open_sequence(tmp_path / "colmap")
    (c / "cameras.txt").write_text("1 PINHOLE 64 48 50 50\n")
    with pytest.raises(DatasetError, match="PINHOLE has 4 parameters, found 2"):
        open_sequence(tmp_path / "colmap")
