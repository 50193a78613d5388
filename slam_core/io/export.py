"""``blendslam export``: a sequence or a run folder in the layouts other tools read.

* ``nerfstudio``: ``transforms.json`` (camera-to-world in OpenGL camera axes, pixel centres at +0.5, as
  docs.nerf.studio "Data conventions"), ``images/frame_00001.png``, ``depth/frame_00001.png`` (uint16
  millimetres: nerfstudio's default ``depth_unit_scale_factor`` 1e-3) and ``points.ply`` named by
  ``ply_file_path`` (splatfacto's initial points).
* ``colmap``: ``sparse/0/{cameras,images,points3D}.txt`` (one PINHOLE camera, world-to-camera
  quaternions w first, principal point + 0.5) and ``images/``; the points' tracks (which images see
  them, by a depth test) with ``tracks=True``.
* ``kitti``: the odometry layout ``sequences/00/{image_2/000000.png, calib.txt, times.txt}`` and
  ``poses/00.txt`` (3x4 camera-to-world relative to the first frame, as KITTI's poses are).
* ``tum``: the TUM RGB-D layout ``rgb/``, ``depth/`` (uint16, metres x 5000), ``rgb.txt``, ``depth.txt``,
  ``groundtruth.txt`` and ``intrinsics.json`` (TUM itself has none; blendslam's readers use it).

A sequence exports its ground-truth poses. A run exports its estimated poses (``trajectory.txt``) with
its frames (from the sequence it was made on) and its map's means as the point cloud; ``align`` sim3 /
se3 moves both into the ground-truth world first. Metric depth goes out only where it agrees with the
poses: a sequence, or a run aligned by sim3. For KITTI and TUM a run's estimate is written next to
the sequence's ground truth (``results/00.txt``, the devkit's name; ``trajectory.txt``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from slam_core.errors import BlendslamError

FORMATS = ("nerfstudio", "colmap", "kitti", "tum")
ALIGNS = ("none", "se3", "sim3")


class ExportError(BlendslamError):
    pass


@dataclass
class ExportSource:
    seq: object
    frames: list[int]                # the sequence frames exported
    T_world_cam: np.ndarray          # [len(frames), 4, 4] the poses written; NaN rows: no pose
    poses: str                       # what the poses are, for people
    metric: bool                     # depth agrees with the poses
    points: tuple | None             # (xyz [N, 3] float64, rgb [N, 3] uint8) in the poses' world
    run: Path | None = None
    estimate: tuple | None = None    # (timestamps, T_world_cam) of a run, aligned as the poses
    notes: list[str] = field(default_factory=list)


def is_run_folder(path: Path) -> bool:
    return (path / "trajectory.txt").is_file() and (path / "config.json").is_file()


def _subsample(xyz, rgb, max_points: int, seed: int = 0):
    if max_points and len(xyz) > max_points:
        keep = np.sort(np.random.default_rng(seed).choice(len(xyz), max_points, replace=False))
        xyz, rgb = xyz[keep], rgb[keep]
    return xyz, rgb


def _fused_points(seq, frames: list[int], voxel: float = 0.02):
    """A coloured cloud from the depth of up to 30 of ``frames`` (one point per ``voxel`` cube)."""
    from slam_core.geometry.poses import transform_points

    xyz, rgb = [], []
    for i in frames[:: max(1, len(frames) // 30)]:
        f = seq[i]
        if f.depth is None or f.T_world_cam is None or not np.isfinite(f.T_world_cam).all():
            continue
        ok = f.depth > 0
        xyz.append(transform_points(f.T_world_cam, seq.camera.backproject_depth(f.depth)[ok]))
        rgb.append(f.rgb[ok])
    if not xyz:
        return None
    X, C = np.concatenate(xyz), np.concatenate(rgb)
    _, first = np.unique(np.floor(X / voxel).astype(np.int64), axis=0, return_index=True)
    return X[first], C[first]


def open_source(src, data=None, align: str = "none", every: int = 1, max_points: int = 200_000) -> ExportSource:
    """The frames, poses and points ``src`` (a sequence folder or a run folder) exports."""
    from slam_core.data import open_sequence

    src = Path(src)
    if align not in ALIGNS:
        raise ExportError(f"unknown alignment {align!r} ({', '.join(ALIGNS)})")
    if not src.is_dir():
        raise ExportError(f"{src}: not found (a sequence folder or a run folder)")
    if not is_run_folder(src):
        if data is not None:
            raise ExportError(f"{src}: --data is for a run folder; this is a sequence")
        if align != "none":
            raise ExportError("--align is for a run folder (a sequence's poses are its ground truth)")
        seq = open_sequence(src)
        frames = list(range(0, len(seq), every))
        T = seq.groundtruth_poses()[frames] if seq.has_groundtruth else np.full((len(frames), 4, 4), np.nan)
        points = None
        if hasattr(seq, "scene_points"):
            sp = seq.scene_points()
            points = (np.stack([sp["x"], sp["y"], sp["z"]], 1).astype(np.float64),
                      np.stack([sp["red"], sp["green"], sp["blue"]], 1).astype(np.uint8))
        elif seq.has_groundtruth:
            points = _fused_points(seq, frames)
        if points is not None:
            points = _subsample(*points, max_points)
        return ExportSource(seq, frames, T, "ground truth" if seq.has_groundtruth else "none", True, points)
    return _run_source(src, data, align, every, max_points)


def _run_source(run: Path, data, align: str, every: int, max_points: int) -> ExportSource:
    from slam_core.data import open_sequence
    from slam_core.io.outdir import require_complete
    from slam_core.io.run_files import read_run_config
    from slam_core.metrics.evaluate import align_to_groundtruth, check_run_sequence, frame_match_dt
    from slam_core.metrics.trajectory import match_timestamps, read_trajectory

    require_complete(run, "run")
    cfg = read_run_config(run)
    data = data or cfg.get("data")
    if not data:
        raise ExportError(f"{run / 'config.json'}: does not name its sequence; give --data")
    seq = open_sequence(data)
    check_run_sequence(run, seq)
    t_est, T_est = read_trajectory(run / "trajectory.txt", unique_stamps=True)
    t_seq = seq.timestamps()
    notes = []
    R, t, s = np.eye(3), np.zeros(3), 1.0
    if align != "none":
        if not seq.has_groundtruth:
            raise ExportError(f"{data}: --align {align} needs the sequence's ground truth, and it has none")
        R, t, s, ig, _, _ = align_to_groundtruth(t_seq, seq.groundtruth_poses(), t_est, T_est, align)
        notes.append(f"estimate {align}-aligned to the ground truth on {len(ig)} poses (scale {s:.4f})")
    S = np.eye(4)
    S[:3, :3], S[:3, 3] = s * R, t
    T_al = S @ T_est
    T_al[:, :3, :3] /= s  # the rotation block stays a rotation; the centre moved by s R c + t
    frames = list(range(0, len(seq), every))
    T = np.full((len(frames), 4, 4), np.nan)
    i_seq, i_est = match_timestamps(t_seq[frames], t_est, max_dt=frame_match_dt(t_seq))
    T[i_seq] = T_al[i_est]
    if len(i_seq) < len(frames):
        notes.append(f"{len(frames) - len(i_seq)} of {len(frames)} frames have no estimated pose")
    points = None
    if (run / "map.ply").is_file():
        from slam_core.gaussians import GaussianMap

        gm = GaussianMap.load_ply(run / "map.ply")
        if len(gm):
            xyz = s * gm.means.double().numpy() @ R.T + t
            rgb = np.round(gm.colors.clamp(0, 1).double().numpy() * 255).astype(np.uint8)
            points = _subsample(xyz, rgb, max_points)
    poses = "estimate" + ("" if align == "none" else f", {align}-aligned to the ground truth")
    metric = align == "sim3"
    if not metric:
        notes.append("no depth written: the estimate's scale is not the sequence's (use --align sim3)")
    return ExportSource(seq, frames, T, poses, metric, points, run=run, estimate=(t_est, T_al), notes=notes)


# ---------------------------------------------------------------------------------------------- writers
def _depth_png(depth: np.ndarray, per_metre: float) -> tuple[np.ndarray, int]:
    """uint16 depth (0 = invalid) and how many valid pixels did not fit (beyond 65535 / per_metre m)."""
    d = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0) * per_metre
    over = d > 65535
    return np.where(over, 0, np.round(d)).astype(np.uint16), int(over.sum())


def _write_frames(src: ExportSource, out: Path, names, depth_folder: str | None, per_metre: float, bar) -> dict:
    """Colour (and depth) PNGs of the exported frames under ``out`` at ``names[k]``."""
    from slam_core.io.images import write_png

    info = {"depth_frames": 0, "depth_clipped_px": 0}
    for k, i in enumerate(src.frames):
        f = src.seq[i]
        p = out / names[k]
        p.parent.mkdir(parents=True, exist_ok=True)
        write_png(p, f.rgb)
        if depth_folder and f.depth is not None:
            d, over = _depth_png(f.depth, per_metre)
            q = out / depth_folder / Path(names[k]).name
            q.parent.mkdir(parents=True, exist_ok=True)
            write_png(q, d)
            info["depth_frames"] += 1
            info["depth_clipped_px"] += over
        bar.update()
    return info


def _write_points_ply(path: Path, xyz, rgb) -> None:
    from slam_core.io.ply import write_ply

    v = np.zeros(len(xyz), [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    for k, c in enumerate("xyz"):
        v[c] = xyz[:, k]
    for k, c in enumerate(("red", "green", "blue")):
        v[c] = rgb[:, k]
    write_ply(path, v, comments=["blendslam export: points in the poses' world"])


def write_nerfstudio(src: ExportSource, out: Path, bar) -> dict:
    from slam_core.geometry.conventions import CORNER_PIXEL_OFFSET, opengl_c2w_from_T_world_cam

    cam = src.seq.camera
    src = _posed_only(src, "nerfstudio")
    names = [f"images/frame_{k + 1:05d}.png" for k in range(len(src.frames))]
    info = _write_frames(src, out, names, "depth" if src.metric else None, 1000.0, bar)
    meta = {"camera_model": "OPENCV", "fl_x": cam.fx, "fl_y": cam.fy, "cx": cam.cx + CORNER_PIXEL_OFFSET,
            "cy": cam.cy + CORNER_PIXEL_OFFSET, "w": cam.width, "h": cam.height,
            "k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0, "frames": []}
    c2w = opengl_c2w_from_T_world_cam(src.T_world_cam)
    ts = src.seq.timestamps()
    for k, i in enumerate(src.frames):
        fr = {"file_path": names[k], "transform_matrix": c2w[k].tolist(), "timestamp": float(ts[i])}
        if (out / "depth" / Path(names[k]).name).is_file():
            fr["depth_file_path"] = f"depth/{Path(names[k]).name}"
        meta["frames"].append(fr)
    if src.points is not None:
        _write_points_ply(out / "points.ply", *src.points)
        meta["ply_file_path"] = "points.ply"
    meta["blendslam"] = {"poses": src.poses, "depth_unit_scale_factor": 1e-3,
                         "sequence_frames": [int(i) for i in src.frames]}
    _write_json(out / "transforms.json", meta)
    return {**info, "frames": len(src.frames), "skipped_no_pose": _skipped(src),
            "points": 0 if src.points is None else len(src.points[0])}


def _posed_only(src: ExportSource, what: str) -> ExportSource:
    """The exported frames that have a pose (``what`` needs one per image)."""
    keep = [k for k in range(len(src.frames)) if np.isfinite(src.T_world_cam[k]).all()]
    if not keep:
        raise ExportError(f"no exported frame has a pose: {what} needs one per image")
    skipped = len(src.frames) - len(keep)
    out = ExportSource(src.seq, [src.frames[k] for k in keep], src.T_world_cam[keep], src.poses, src.metric,
                       src.points, src.run, src.estimate, list(src.notes))
    out.skipped = skipped
    return out


def _skipped(src) -> int:
    return getattr(src, "skipped", 0)


def _write_json(path: Path, obj) -> None:
    from slam_core.io.atomic import write_text_atomic

    write_text_atomic(path, json.dumps(obj, indent=2) + "\n")


def _visible(src: ExportSource, k: int, xyz: np.ndarray):
    """Indices of ``xyz`` that frame k sees (projected inside the image, depth within 5 cm + 2 %) and
    their pixels (OpenCV convention)."""
    from slam_core.geometry.poses import inverse, transform_points

    f = src.seq[src.frames[k]]
    if f.depth is None:
        return np.zeros(0, int), np.zeros((0, 2))
    cam = src.seq.camera
    uv, z = cam.project(transform_points(inverse(src.T_world_cam[k]), xyz))
    u, v = np.round(uv[:, 0]), np.round(uv[:, 1])
    ok = (z > 1e-3) & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
    idx = np.nonzero(ok)[0]
    d = f.depth[v[idx].astype(int), u[idx].astype(int)]
    vis = (d > 0) & (np.abs(d - z[idx]) < 0.05 + 0.02 * z[idx])
    return idx[vis], uv[idx[vis]]


def write_colmap(src: ExportSource, out: Path, bar, tracks: bool = False) -> dict:
    from slam_core.geometry.conventions import CORNER_PIXEL_OFFSET
    from slam_core.geometry.poses import inverse
    from slam_core.geometry.rotations import quat_wxyz_from_matrix

    cam = src.seq.camera
    src = _posed_only(src, "a COLMAP model")
    names = [f"frame_{k + 1:05d}.png" for k in range(len(src.frames))]
    info = _write_frames(src, out / "images", names, None, 0, bar)
    sparse = out / "sparse" / "0"
    sparse.mkdir(parents=True, exist_ok=True)
    o = CORNER_PIXEL_OFFSET
    cams = ["# Camera list with one line of data per camera:", "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
            "# Number of cameras: 1",
            f"1 PINHOLE {cam.width} {cam.height} {cam.fx!r} {cam.fy!r} {cam.cx + o!r} {cam.cy + o!r}"]
    xyz, rgb = src.points if src.points is not None else (np.zeros((0, 3)), np.zeros((0, 3), np.uint8))
    track = [[] for _ in range(len(xyz))]
    do_tracks = tracks and src.metric and len(xyz)
    lines = ["# Image list with two lines of data per image:",
             "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
             "#   POINTS2D[] as (X, Y, POINT3D_ID)", f"# Number of images: {len(names)}"]
    n_obs = 0
    for k, name in enumerate(names):
        T_cw = inverse(src.T_world_cam[k])
        q = quat_wxyz_from_matrix(T_cw[:3, :3])
        lines.append(f"{k + 1} {' '.join(repr(float(x)) for x in q)} {' '.join(repr(float(x)) for x in T_cw[:3, 3])} "
                     f"1 {name}")
        obs = ""
        if do_tracks:
            idx, uv = _visible(src, k, xyz)
            obs = " ".join(f"{u + o:.3f} {v + o:.3f} {j + 1}" for (u, v), j in zip(uv, idx))
            for m, j in enumerate(idx):
                track[j].append((k + 1, m))
            n_obs += len(idx)
        lines.append(obs)
    pts = ["# 3D point list with one line of data per point:",
           "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)",
           f"# Number of points: {len(xyz)}"]
    for j in range(len(xyz)):
        tr = "".join(f" {a} {b}" for a, b in track[j])
        pts.append(f"{j + 1} {xyz[j, 0]:.6f} {xyz[j, 1]:.6f} {xyz[j, 2]:.6f} {rgb[j, 0]} {rgb[j, 1]} {rgb[j, 2]} 0{tr}")
    from slam_core.io.atomic import write_text_atomic

    for fname, body in (("cameras.txt", cams), ("images.txt", lines), ("points3D.txt", pts)):
        write_text_atomic(sparse / fname, "\n".join(body) + "\n")
    return {**info, "frames": len(names), "skipped_no_pose": _skipped(src), "points": len(xyz),
            "observations": n_obs}


def write_kitti(src: ExportSource, out: Path, bar, name: str = "00") -> dict:
    from slam_core.geometry.poses import inverse

    cam = src.seq.camera
    seq_dir = out / "sequences" / name
    names = [f"image_2/{k:06d}.png" for k in range(len(src.frames))]
    info = _write_frames(src, seq_dir, names, None, 0, bar)
    P = f"{cam.fx!r} 0 {cam.cx!r} 0 0 {cam.fy!r} {cam.cy!r} 0 0 0 1 0"
    from slam_core.io.atomic import write_text_atomic

    write_text_atomic(seq_dir / "calib.txt", "".join(f"P{k}: {P}\n" for k in range(4)) + "Tr: 1 0 0 0 0 1 0 0 0 0 1 0\n")
    ts = src.seq.timestamps()[src.frames]
    write_text_atomic(seq_dir / "times.txt", "".join(f"{t - ts[0]:.6e}\n" for t in ts))

    def kitti_lines(T):
        rel = inverse(T[0]) @ T  # KITTI poses: relative to the first frame's camera
        return "".join(" ".join(f"{x:.9e}" for x in r[:3, :4].reshape(-1)) + "\n" for r in rel)

    res = {**info, "frames": len(names)}
    gt = src.seq.groundtruth_poses()[src.frames] if src.seq.has_groundtruth else None
    poses = src.T_world_cam if src.run is None else gt
    if poses is not None and np.isfinite(poses).all():
        (out / "poses").mkdir(exist_ok=True)
        write_text_atomic(out / "poses" / f"{name}.txt", kitti_lines(poses))
        res["poses_file"] = f"poses/{name}.txt"
    elif poses is not None:
        src.notes.append(f"poses/{name}.txt not written: {int((~np.isfinite(poses).all((1, 2))).sum())} frames "
                         f"have no ground truth (KITTI needs a pose per image)")
    if src.run is not None:
        if np.isfinite(src.T_world_cam).all():
            (out / "results").mkdir(exist_ok=True)
            write_text_atomic(out / "results" / f"{name}.txt", kitti_lines(src.T_world_cam))
            res["estimate"] = f"results/{name}.txt"
        else:
            src.notes.append(f"results/{name}.txt not written: some frames have no estimated pose")
    return res


def write_tum(src: ExportSource, out: Path, bar) -> dict:
    from slam_core.io.atomic import write_text_atomic
    from slam_core.io.tum import write_tum as write_tum_file

    cam = src.seq.camera
    ts = src.seq.timestamps()[src.frames]
    names = [f"rgb/{t:.6f}.png" for t in ts]
    if len(set(names)) < len(names):
        raise ExportError("two exported frames share a timestamp to the microsecond (TUM names files by it)")
    info = _write_frames(src, out, names, "depth", 5000.0, bar)
    head = "# blendslam export\n# timestamp filename\n"
    write_text_atomic(out / "rgb.txt", head + "".join(f"{t:.6f} {n}\n" for t, n in zip(ts, names)))
    depth = [(t, f"depth/{Path(n).name}") for t, n in zip(ts, names) if (out / "depth" / Path(n).name).is_file()]
    if depth:
        write_text_atomic(out / "depth.txt", head + "".join(f"{t:.6f} {n}\n" for t, n in depth))
    _write_json(out / "intrinsics.json", {**cam.to_dict(), "pixel_convention": "opencv (0,0) = centre of top-left pixel"})
    res = {**info, "frames": len(names)}
    gt = src.seq.groundtruth_poses()[src.frames] if src.seq.has_groundtruth else None
    if gt is not None:
        ok = np.isfinite(gt).all((1, 2))
        write_tum_file(out / "groundtruth.txt", ts[ok], gt[ok], header="timestamp tx ty tz qx qy qz qw")
        res["groundtruth_poses"] = int(ok.sum())
    if src.run is not None:
        ok = np.isfinite(src.T_world_cam).all((1, 2))
        write_tum_file(out / "trajectory.txt", ts[ok], src.T_world_cam[ok],
                       header=f"blendslam {src.poses}: timestamp tx ty tz qx qy qz qw")
        res["estimate"] = "trajectory.txt"
    return res


def export(src, fmt: str, out, data=None, align: str = "none", every: int = 1, max_points: int = 200_000,
           tracks: bool = False, kitti_name: str = "00", force: bool = False, progress: bool = True) -> dict:
    """Export ``src`` (a sequence or run folder) as ``fmt`` into the folder ``out``; returns a summary."""
    from slam_core.io.outdir import OutputFolder
    from slam_core.utils.progress import Progress

    if fmt not in FORMATS:
        raise ExportError(f"unknown export format {fmt!r} ({', '.join(FORMATS)})")
    if every < 1:
        raise ExportError(f"--every must be >= 1, got {every}")
    source = open_source(src, data=data, align=align, every=every, max_points=max_points)
    out = Path(out)
    with OutputFolder(out, "export", force=force, info={"format": fmt, "source": str(src)}) as od:
        bar = Progress(len(source.frames), desc=f"export {fmt}", enabled=progress)
        if fmt == "nerfstudio":
            res = write_nerfstudio(source, out, bar)
        elif fmt == "colmap":
            res = write_colmap(source, out, bar, tracks=tracks)
        elif fmt == "kitti":
            res = write_kitti(source, out, bar, name=kitti_name)
        else:
            res = write_tum(source, out, bar)
        if res.get("skipped_no_pose") and source.run is None:  # a run's notes already count its frames
            source.notes.append(f"{res['skipped_no_pose']} frames without a pose left out")
        res.update({"format": fmt, "source": str(src), "out": str(out), "poses": source.poses,
                    "points": res.get("points", 0), "notes": source.notes})
        od.complete(frames=res["frames"])
    return res
