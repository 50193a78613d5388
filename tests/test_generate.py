"""Rendered sequences: geometry closes, labels agree, TUM tools read them, resume, bad input."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from slam_core.data import BlendslamSequence, open_sequence
from slam_core.errors import DatasetError
from synth.api import generate, plan
from synth.config import GenerateConfig
from tests.conftest import ROOT, run_cli


def _world_points(seq, f):
    m = f.depth > 0
    X = seq.camera.backproject_depth(f.depth)[m]
    return X @ f.T_world_cam[:3, :3].T + f.T_world_cam[:3, 3], m


def test_layout_of_the_sequence_folder(indoor_seq):
    for name in ("meta.json", "intrinsics.json", "classes.json", "groundtruth.txt", "rgb.txt", "depth.txt",
                 "associations.txt", "scene_points.ply"):
        assert (indoor_seq / name).is_file(), name
    for folder in ("rgb", "depth", "normal", "instance", "class", "depth_png"):
        assert len(list((indoor_seq / folder).iterdir())) == 8, folder
    meta = json.loads((indoor_seq / "meta.json").read_text())
    assert meta["complete"] and meta["frames_done"] == 8 and meta["seed"] == 1
    assert meta["blender_version"].startswith("5.0") and meta["params"]["width"] == 160
    intr = json.loads((indoor_seq / "intrinsics.json").read_text())
    assert intr["cx"] == 79.5 and intr["cy"] == 59.5 and intr["fx"] == intr["fy"]


def depth_on_surface(root, frames, min_valid=0.99):
    """Depth of ``frames`` back-projected with the GT pose onto scene_points.ply: per frame the distance
    to the nearest surface sample, the point-to-plane distance to it (also / depth), whether its
    instance is the pixel's, and the normal agreement; -> list of dicts of arrays."""
    seq = BlendslamSequence(root)
    pts = seq.scene_points()
    P = np.stack([pts["x"], pts["y"], pts["z"]], 1)
    N = np.stack([pts["nx"], pts["ny"], pts["nz"]], 1)
    tree = cKDTree(P)
    out = []
    for i in frames:
        f = seq[i]
        Xw, m = _world_points(seq, f)
        assert m.mean() > min_valid
        d, j = tree.query(Xw)
        plane = np.abs(((Xw - P[j]) * N[j]).sum(1))
        n_world = f.normal[m] @ f.T_world_cam[:3, :3].T
        out.append({"nearest": d, "plane": plane, "plane_rel": plane / f.depth[m],
                    "same_instance": pts["instance"][j] == f.instance[m], "normal_dot": (n_world * N[j]).sum(1)})
    return out


def test_depth_backprojects_onto_the_true_surface(indoor_seq):
    seq = BlendslamSequence(indoor_seq)
    for r in depth_on_surface(indoor_seq, (0, len(seq) - 1)):  # a closed room: every pixel sees a surface
        assert np.median(r["nearest"]) < 0.01             # to the nearest surface sample
        assert np.median(r["plane"]) < 0.001               # to the surface itself
        # the nearest true-surface sample belongs to the instance the pixel is labelled with
        assert r["same_instance"].mean() > 0.95
        # normals (camera frame on disk) agree with the true surface normals
        assert np.median(r["normal_dot"]) > 0.99


def warp_agreement(root, i, j):
    """Depth of frame i moved to frame j with the GT poses, against frame j's bilinear depth where all
    four neighbours show the same instance: -> (in-bounds fraction, same-surface fraction, |diff| [m],
    depth there [m])."""
    seq = BlendslamSequence(root)
    fi, fj = seq[i], seq[j]
    Xw, m = _world_points(seq, fi)
    T_cam_world = np.linalg.inv(fj.T_world_cam)
    Xc = Xw @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    uv, z = seq.camera.project(Xc)
    W, H = seq.camera.width, seq.camera.height
    inb = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < W - 1) & (uv[:, 1] >= 0) & (uv[:, 1] < H - 1)
    u, v, z, inst_i = uv[inb, 0], uv[inb, 1], z[inb], fi.instance[m][inb]
    u0, v0 = np.floor(u).astype(int), np.floor(v).astype(int)
    a, b = u - u0, v - v0
    corners = [(v0, u0), (v0, u0 + 1), (v0 + 1, u0), (v0 + 1, u0 + 1)]
    # bilinear depth where all four neighbours show the same surface (same instance, not occluded)
    same = np.all([fj.instance[r, c] == inst_i for r, c in corners], axis=0)
    d = ((1 - a) * (1 - b) * fj.depth[v0, u0] + a * (1 - b) * fj.depth[v0, u0 + 1]
         + (1 - a) * b * fj.depth[v0 + 1, u0] + a * b * fj.depth[v0 + 1, u0 + 1])
    return inb.mean(), same.mean(), np.abs(d - z)[same], z[same]


def test_depth_warps_between_frames(indoor_seq):
    """Depth of frame i, moved to frame j with the GT poses, agrees with frame j's depth."""
    last = len(BlendslamSequence(indoor_seq)) - 1
    inb, same, diff, _ = warp_agreement(indoor_seq, 0, last)
    assert inb > 0.5
    assert same > 0.7
    print(f"warp 0->{last}: median {np.median(diff):.5f} m, p90 {np.percentile(diff, 90):.5f} m, n={diff.size}")
    assert np.median(diff) < 0.002 and np.percentile(diff, 90) < 0.01


def test_planar_depth_reads_constant_on_a_fronto_parallel_plane(tmp_path):
    pytest.importorskip("bpy")
    from slam_core.camera import PinholeCamera
    from slam_core.geometry import look_at_rotation, make_pose
    from synth.blender.render import RenderSettings, configure, render_frame
    from synth.blender.scene import add_camera, build_scene, reset_scene, set_camera_pose
    from synth.layout import Builder, SceneLayout, SceneObject
    from synth.materials import MaterialSpec
    from synth.primitives import quad

    b = Builder()
    b.add(quad([(-20, 3, -20), (-20, 3, 20), (20, 3, 20), (20, 3, -20)]), MaterialSpec("plaster", (0.5,) * 3, (0.7,) * 3))
    layout = SceneLayout("indoor", [SceneObject(5, "wall", "wall", b.mesh(), b.materials)], [], world_strength=1.0)
    scene = reset_scene()
    build_scene(layout)
    cam = PinholeCamera(64, 48, 40.0, 40.0, 31.5, 23.5)
    co = add_camera(scene, cam, 100)
    set_camera_pose(co, make_pose(look_at_rotation([0, 0, 0], [0, 1, 0]), [0, 0, 0]))
    configure(scene, RenderSettings(samples=4, denoise=False))
    fr = render_frame(scene, tmp_path / "x.exr")
    assert np.all(fr.instance == 5)
    np.testing.assert_allclose(fr.depth, 3.0, atol=1e-4)  # planar z, not ray distance


def labels_match_classes(root) -> set:
    """Every instance id of every label image is in classes.json, the class image is the instance's
    class, the class table names each instance's class: -> the class names seen."""
    seq = BlendslamSequence(root)
    classes = json.loads((Path(root) / "classes.json").read_text())
    inst = {int(k): v for k, v in classes["instances"].items()}
    lut = np.zeros(65536, np.uint16)
    for k, v in inst.items():
        lut[k] = v["class_id"]
        assert classes["classes"][str(v["class_id"])] == v["class"]
    seen = set()
    for f in seq:
        ids = np.unique(f.instance)
        assert set(ids.tolist()) <= set(inst)
        np.testing.assert_array_equal(f.class_id, lut[f.instance])
        seen |= {inst[i]["class"] for i in ids}
    return seen


def test_labels_match_classes_json(indoor_seq):
    assert {"wall", "floor"} <= labels_match_classes(indoor_seq)


def test_tum_files_read_by_evo_and_reader_roundtrip(indoor_seq):
    from evo.tools import file_interface

    seq = BlendslamSequence(indoor_seq)
    traj = file_interface.read_tum_trajectory_file(str(indoor_seq / "groundtruth.txt"))
    np.testing.assert_allclose(traj.positions_xyz, seq.groundtruth_poses()[:, :3, 3], atol=1e-8)
    np.testing.assert_allclose(traj.timestamps, seq.timestamps())
    # the same poses the generator planned from the seed
    cfg = GenerateConfig(**json.loads((indoor_seq / "meta.json").read_text())["params"])
    _, camera, planned = plan(cfg)
    np.testing.assert_allclose(seq.groundtruth_poses(), planned.T_world_cam, atol=1e-8)
    assert camera == seq.camera
    # associations point at files that exist; TUM depth PNG = metres x 5000
    for line in (indoor_seq / "associations.txt").read_text().splitlines():
        t1, rgb, t2, depth = line.split()
        assert (indoor_seq / rgb).is_file() and (indoor_seq / depth).is_file()
    from slam_core.io.images import read_png

    d16 = read_png(indoor_seq / "depth_png" / "000000.png", np.uint16)
    np.testing.assert_allclose(d16 / 5000.0, seq[0].depth, atol=1.1e-4)
    f = seq[0]
    assert f.rgb.dtype == np.uint8 and f.rgb.shape == (120, 160, 3) and f.depth.dtype == np.float32


def test_outdoor_sky_invalid_and_far_depth(outdoor_seq):
    seq = open_sequence(outdoor_seq)
    classes = json.loads((outdoor_seq / "classes.json").read_text())
    assert classes["instances"]["0"]["class"] == "sky"
    f = seq[0]
    sky = f.instance == 0
    assert sky.mean() > 0.02
    assert np.all(f.depth[sky] == 0) and np.all(f.depth[~sky] > 0)
    assert f.depth.max() > 100.0
    assert not (outdoor_seq / "depth_png").exists()
    names = {v["class"] for v in classes["instances"].values()}
    assert {"road", "lane_marking", "sidewalk", "building", "car", "tree", "pole", "sign"} <= names


class _Stop(Exception):
    pass


def test_interrupt_resume_equals_uninterrupted_run(tmp_path, indoor_seq):
    cfg = GenerateConfig("indoor", frames=5, seed=7, width=64, height=48, samples=4, denoise=False,
                         surface_density=200.0)
    full = tmp_path / "full"
    generate(cfg, full, progress=False)

    part = tmp_path / "part"

    def interrupt(i):
        if i == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        generate(cfg, part, progress=False, on_frame=interrupt)
    meta = json.loads((part / "meta.json").read_text())
    assert meta["frames_done"] == 2 and not meta["complete"]
    assert len(BlendslamSequence(part, require_complete=False)) == 2
    with pytest.raises(DatasetError, match="incomplete"):
        BlendslamSequence(part)
    r = run_cli("generate", "indoor", "--frames", 5, "--seed", 7, "--resolution", "64x48", "--samples", 4,
                "--no-denoise", "--surface-density", 200, "--out", part)
    assert r.returncode == 2 and "--resume" in r.stderr
    generate(cfg, part, resume=True, progress=False)
    for rel in ("groundtruth.txt", "rgb.txt", "depth.txt", "associations.txt", "classes.json", "intrinsics.json",
                "scene_points.ply"):
        assert (full / rel).read_bytes() == (part / rel).read_bytes(), rel
    a, b = BlendslamSequence(full), BlendslamSequence(part)
    for i in range(5):
        fa, fb = a[i], b[i]
        np.testing.assert_array_equal(fa.depth, fb.depth)
        np.testing.assert_array_equal(fa.instance, fb.instance)
        np.testing.assert_array_equal(fa.normal, fb.normal)
        assert np.abs(fa.rgb.astype(int) - fb.rgb.astype(int)).max() <= 1  # Cycles is seeded: same pixels


def _one_line_error(r):
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr
    lines = [l for l in r.stderr.strip().splitlines() if "error" in l]
    assert len(lines) == 1, r.stderr
    return lines[0]


def test_bad_input_gives_one_line_and_exit_2(tmp_path, indoor_seq):
    assert "unknown scene kind" in _one_line_error(run_cli("generate", "garden", "--out", tmp_path / "a"))
    assert "positive" in _one_line_error(run_cli("generate", "indoor", "--frames", 0, "--out", tmp_path / "b"))
    assert "resolution" in _one_line_error(run_cli("generate", "indoor", "--resolution", "64by48", "--out", tmp_path / "c"))
    assert "invalid int" in _one_line_error(run_cli("generate", "indoor", "--frames", "many", "--out", tmp_path / "c"))
    # a folder holding another sequence (different seed)
    msg = _one_line_error(run_cli("generate", "indoor", "--frames", 8, "--seed", 2, "--resolution", "160x120",
                                  "--out", indoor_seq))
    assert "another sequence" in msg and "seed" in msg
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "notes.txt").write_text("x")
    assert "not empty" in _one_line_error(run_cli("generate", "indoor", "--out", tmp_path / "junk"))
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert "cannot write" in _one_line_error(run_cli("generate", "indoor", "--out", blocker / "sub"))
    assert "not a folder" in _one_line_error(run_cli("generate", "indoor", "--out", blocker))


def test_script_runs_as_plain_python_and_with_blender_style_argv(tmp_path):
    script = ROOT / "synth" / "generate_script.py"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    base = ["outdoor", "--frames", "2", "--resolution", "32x24", "--samples", "1", "--no-denoise", "--quiet"]
    r1 = subprocess.run([sys.executable, str(script), *base, "--out", str(tmp_path / "a")],
                        capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)
    assert r1.returncode == 0, r1.stderr
    # what `blender -b --python generate_script.py -- args` hands the script: args after "--"
    r2 = subprocess.run([sys.executable, str(script), "-b", "--python", "x", "--", *base, "--out", str(tmp_path / "b")],
                        capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)
    assert r2.returncode == 0, r2.stderr
    assert (tmp_path / "a" / "groundtruth.txt").read_text() == (tmp_path / "b" / "groundtruth.txt").read_text()
    r3 = subprocess.run([sys.executable, str(script), "nowhere", "--out", str(tmp_path / "c")],
                        capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    assert r3.returncode == 2 and "unknown scene kind" in r3.stderr


def test_contact_sheet(indoor_seq, tmp_path):
    r = run_cli("contact-sheet", indoor_seq, "--out", tmp_path / "sheet.png", "--frames", 2)
    assert r.returncode == 0, r.stderr
    from slam_core.io.images import read_png

    img = read_png(tmp_path / "sheet.png")
    assert img.shape[1] >= 5 * 160 and img.std() > 10


def test_ctrl_c_leaves_a_resumable_folder(tmp_path):
    """A real SIGINT to a running `blendslam generate`, then --resume finishes the sequence."""
    import signal
    import time

    out = tmp_path / "seq"
    args = [sys.executable, "-m", "blendslam", "generate", "outdoor", "--frames", "300", "--resolution", "48x32",
            "--samples", "2", "--no-denoise", "--quiet", "--out", str(out)]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    # a child of a background job inherits SIGINT ignored; give it the default a terminal would
    proc = subprocess.Popen(args, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 240
    while time.time() < deadline:
        meta = out / "meta.json"
        if meta.is_file():
            try:
                if json.loads(meta.read_text()).get("frames_done", 0) >= 2:
                    break
            except json.JSONDecodeError:
                pass
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    meta = json.loads((out / "meta.json").read_text())
    assert proc.returncode == 130, err
    assert "--resume" in err and "Traceback" not in err
    done = meta["frames_done"]
    assert 2 <= done < 300 and not meta["complete"]
    assert len(BlendslamSequence(out, require_complete=False)) == done
    r = subprocess.run(args + ["--resume"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    seq = BlendslamSequence(out)
    assert len(seq) == 300 and not list(out.glob(".render_*"))


def test_generate_json_reports_what_it_wrote(tmp_path):
    out = tmp_path / "seq"
    p = subprocess.run([sys.executable, "-m", "blendslam", "generate", "indoor", "--frames", "2", "--resolution", "32x24",
                        "--samples", "1", "--no-denoise", "--quiet", "--json", "--out", str(out)], cwd=ROOT,
                       env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout.strip().splitlines()[-1])
    assert res["frames"] == 2 and res["complete"] and res["scene_points"] == json.loads((out / "meta.json").read_text())["scene_points"]
