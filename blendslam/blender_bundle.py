"""The hand-over from the core to the Blender add-on: a run folder (and its sequence) as plain arrays.

The add-on imports only numpy and bpy. Everything that needs the core happens here: reading the
3DGS PLY (``GaussianMap.load_ply``, the one place its activations are decoded), the TUM trajectory,
the sequence's intrinsics and ground truth, the run's alignment to the ground-truth world; and
every camera pose is converted to Blender axes here, by
``slam_core.geometry.conventions.blender_matrix_world_from_T_world_cam`` (the one conversion
function). The add-on never flips an axis: it receives Blender ``matrix_world``s and world points.

The result is a dict of numpy arrays, written as an uncompressed ``.npz`` ("bundle") by
``blendslam blender export`` for the add-on (which reads it with numpy alone,
``blender_addon/bundle.py``), or handed over in memory by ``blendslam blender import``.

Bundle keys (F trajectory rows, K keyframes, N Gaussians, G ground-truth poses, P scene points):

    info                 str (JSON)   run, name, data, kind, system, has_gt, camera, metrics, messages, ...
    means [N, 3] f4      scales [N, 3] f4 (std devs, m)   rotations [N, 4] f4 (w, x, y, z)
    colors [N, 3] f4     (sRGB in [0, 1])                 opacities [N] f4   class_ids [N] i4
    sky [N] u1           (optional: 1 = a sky Gaussian of S3PO-GS, map.ply's ``sky``; absent = none)
    frame_ids [F] i4     camera_matrix_world [F, 4, 4] f8 (Blender camera matrix_world, estimate world)
    T_world_cam [F, 4, 4] f8 (OpenCV axes, as in trajectory.txt)
    keyframe_rows [K] i4 frustums [K, 5, 3] f8 (apex + 4 image corners at frustum depth, estimate world)
    alignment [4, 4] f8  (estimate -> ground-truth world: x_gt = s R x + t; identity without ground truth)
    gt_frame_ids [G] i4  gt_positions [G, 3] f8  gt_camera_matrix_world [G, 4, 4] f8
    scene_points [P, 3] f4  scene_colors [P, 3] u1   (only with scene_points=True and a generated sequence)
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from slam_core.errors import BlendslamError, FormatError

BUNDLE_FORMAT = "blendslam-blender-bundle"
BUNDLE_VERSION = 1
#: config.json's "system" (the config class) -> the system's name
SYSTEM_NAMES = {"MonoEMConfig": "MonoEM-GS", "S3POConfig": "S3PO-GS"}
METRIC_KEYS = ("ate_rmse_m", "scale_error", "accuracy_m", "completion_m", "f1_5cm", "f1_20cm", "psnr", "ssim",
               "miou")


def blender_camera_params(camera) -> dict:
    """Blender camera settings whose projection is the pinhole ``camera`` (square pixels).

    sensor_fit HORIZONTAL, sensor width S: fx = lens / S * W, cx = W/2 - 0.5 - shift_x * W,
    cy = H/2 - 0.5 + shift_y * W (docs/conventions.md).
    """
    from slam_core.geometry.conventions import blender_camera_from_intrinsics

    try:
        params = blender_camera_from_intrinsics(camera)
    except ValueError as e:
        raise BlendslamError(str(e)) from None
    params.pop("sensor_fit")
    return {"width": int(camera.width), "height": int(camera.height), "fx": float(camera.fx), "fy": float(camera.fy),
            "cx": float(camera.cx), "cy": float(camera.cy), **params}


def blender_matrices(T_world_cam: np.ndarray) -> np.ndarray:
    """[F, 4, 4] OpenCV-axes poses -> [F, 4, 4] Blender camera matrix_world (one conversion function)."""
    from slam_core.geometry.conventions import blender_matrix_world_from_T_world_cam

    return np.stack([blender_matrix_world_from_T_world_cam(T) for T in T_world_cam]) if len(T_world_cam) \
        else np.zeros((0, 4, 4))


def frustum_points(T_world_cam: np.ndarray, camera, depth: float) -> np.ndarray:
    """[K, 5, 3]: each camera's centre and its image corners (pixel edges) at planar ``depth``."""
    u = np.array([-0.5, camera.width - 0.5, camera.width - 0.5, -0.5])
    v = np.array([-0.5, -0.5, camera.height - 0.5, camera.height - 0.5])
    corners = camera.unproject(np.stack([u, v], 1), np.full(4, float(depth)))
    local = np.concatenate([np.zeros((1, 3)), corners])                    # [5, 3] camera frame (OpenCV)
    return np.einsum("kij,pj->kpi", T_world_cam[:, :3, :3], local) + T_world_cam[:, None, :3, 3]


def _resolve_data(run: Path, data, cfg: dict):
    """The sequence folder: --data, else config.json's "data" (as given, or relative to the run)."""
    if data is not None:
        return Path(data), True
    rec = cfg.get("data")
    if not rec:
        return None, False
    for cand in (Path(rec), run / rec, run.parent / rec):
        if cand.is_dir():
            return cand, False
    return Path(rec), False


def _alignment(run: Path, seq, stamps: np.ndarray, T_est: np.ndarray) -> tuple[np.ndarray, str]:
    """Sim(3) estimate -> ground-truth world from metrics.json, else fitted as eval fits it (align_to_groundtruth)."""
    M = np.eye(4)
    mp = run / "metrics.json"
    al = None
    if mp.is_file():
        try:
            al = json.loads(mp.read_text()).get("alignment")
            R, t, s = np.asarray(al["R"], float), np.asarray(al["t"], float), float(al["s"])
            if R.shape != (3, 3) or t.shape != (3,) or not (np.isfinite(R).all() and np.isfinite(t).all() and s > 0):
                raise ValueError
        except (ValueError, TypeError, KeyError, AttributeError, UnicodeDecodeError):
            al = None  # unreadable metrics.json: fit the alignment afresh
    if al:
        kind = f"{al.get('kind', 'sim3')} (metrics.json)"
    else:
        from slam_core.metrics.evaluate import align_to_groundtruth
        from slam_core.metrics.trajectory import EvaluationError

        try:  # the fit eval reports
            R, t, s, *_ = align_to_groundtruth(seq.timestamps(), seq.groundtruth_poses(), stamps, T_est, "sim3")
        except EvaluationError:
            return M, "none (fewer than 3 ground-truth poses matched)"
        kind = "sim3 (fitted)"
    M[:3, :3], M[:3, 3] = s * R, t
    return M, kind


def _map_arrays(run: Path, map_p: Path | None = None) -> dict:
    """The run's Gaussian map (or the PLY ``map_p``) as float32 / int32 arrays (every value finite, or a
    FormatError)."""
    from slam_core.gaussians import GaussianMap

    map_p = map_p or run / "map.ply"
    if not map_p.is_file():
        raise BlendslamError(f"{run}: no map.ply (not a finished run folder)")
    try:
        gm = GaussianMap.load_ply(map_p)
    except (ValueError, OSError, EOFError) as e:  # a corrupt file that fails past the header checks
        raise FormatError(f"{map_p}: unreadable Gaussian map ({e})") from None
    c = lambda t: t.detach().cpu().numpy()  # noqa: E731
    means, scales, rots = c(gm.means).astype(np.float32), c(gm.scales).astype(np.float32), c(gm.rotations)
    cols, opas = np.clip(c(gm.colors), 0, 1).astype(np.float32), c(gm.opacities).astype(np.float32)
    bad = ~(np.isfinite(means).all(1) & np.isfinite(scales).all(1) & np.isfinite(rots).all(1) & np.isfinite(opas))
    if bad.any():
        raise FormatError(f"{map_p}: {int(bad.sum())} of {len(gm)} Gaussians have non-finite values")
    out = {"means": means, "scales": scales, "rotations": rots.astype(np.float32), "colors": cols, "opacities": opas,
           "class_ids": c(gm.class_ids).astype(np.int32)}
    if gm.sky is not None:
        out["sky"] = c(gm.sky).astype(np.uint8)
    return out


def _trajectory(run: Path, seq, messages: list) -> tuple:
    """(stamps, T_world_cam, the sequence frame of each pose, the rows that are keyframes)."""
    from slam_core.io.tum import read_tum

    traj_p = run / "trajectory.txt"
    stamps, T = (read_tum(traj_p, unique_stamps=True) if traj_p.is_file() else (np.zeros(0), np.zeros((0, 4, 4))))
    if not traj_p.is_file():
        messages.append(f"{run}: no trajectory.txt")
    if len(T) and not np.isfinite(T).all():
        raise FormatError(f"{traj_p}: non-finite poses")
    if seq is not None and len(stamps):
        st = seq.timestamps()
        frame_ids = np.abs(st[None, :] - stamps[:, None]).argmin(1)
    else:
        frame_ids = np.arange(len(stamps))
    from slam_core.io.run_files import read_keyframes

    kf_p = run / "keyframes.txt"
    # keyframes are sequence frame indices: a live snapshot's may lie beyond its rows so far (a system's
    # initial frames are spread over the start of the sequence)
    n_frames = len(seq) if seq is not None else (len(stamps) if len(stamps) else None)
    kfs = set(read_keyframes(kf_p, n_frames)) if kf_p.is_file() else set()
    kf_rows = np.array([r for r, f in enumerate(frame_ids) if f in kfs], dtype=np.int32)
    return stamps, T, frame_ids, kf_rows


def _scene_points(seq, max_scene_points: int) -> tuple[dict, float]:
    """The sequence's true surface (at most ``max_scene_points``, a fixed random subset) and the spacing
    of its samples in metres."""
    sp = seq.scene_points()
    idx = idx0 = np.arange(len(sp))
    if len(sp) > max_scene_points:
        idx = np.sort(np.random.default_rng(0).choice(len(sp), max_scene_points, replace=False))
    sp = sp[idx]
    density = (getattr(seq, "meta", {}).get("params", {}).get("surface_density") or 2000.0) * len(idx) / len(idx0)
    return ({"scene_points": np.stack([sp["x"], sp["y"], sp["z"]], 1).astype(np.float32),
             "scene_colors": np.stack([sp["red"], sp["green"], sp["blue"]], 1).astype(np.uint8)},
            float(1.0 / np.sqrt(density)))


def _ply_bundle(path: Path) -> dict:
    """A bare 3DGS PLY (any INRIA-layout file, or SuperSplat's compressed one) as a map-only bundle."""
    out = _map_arrays(path.parent, path)
    info = {"run": str(path.resolve()), "name": path.stem, "data": None, "system": None, "baseline": None,
            "kind": None, "has_gt": False, "camera": None, "alignment": "none", "fps": None, "class_names": {},
            "messages": [], "metrics": {}, "gaussians": int(len(out["means"])), "source": "ply"}
    out.update(frame_ids=np.zeros(0, np.int32), T_world_cam=np.zeros((0, 4, 4)), camera_matrix_world=np.zeros((0, 4, 4)),
               keyframe_rows=np.zeros(0, np.int32), frustums=np.zeros((0, 5, 3)), alignment=np.eye(4),
               gt_frame_ids=np.zeros(0, np.int32), gt_positions=np.zeros((0, 3)), gt_camera_matrix_world=np.zeros((0, 4, 4)))
    out["info"] = np.array(json.dumps(info))
    out["__format__"] = np.array(BUNDLE_FORMAT)
    out["__version__"] = np.array(BUNDLE_VERSION)
    return out


def ply_from_map_bundle(bundle_path, out, sh_degree: int = 0) -> int:
    """The Gaussians the add-on exported (``means scales rotations colors opacities [class_ids]`` in an
    .npz, world coordinates, colours sRGB) as a map PLY the core loads; returns how many."""
    import torch

    from slam_core.gaussians import GaussianMap
    from slam_core.io.atomic import atomic_path

    bundle_path = Path(bundle_path)
    try:
        z = np.load(bundle_path)
        arrays = {k: np.asarray(z[k], np.float64) for k in ("means", "scales", "rotations", "colors", "opacities")}
        cid = np.asarray(z["class_ids"], np.int64) if "class_ids" in z.files else None
        sky = np.asarray(z["sky"]) != 0 if "sky" in z.files else None
    except (OSError, ValueError, KeyError) as e:
        raise FormatError(f"{bundle_path}: not a map bundle from the add-on ({e})") from None
    n = len(arrays["means"])
    shapes = {"means": (n, 3), "scales": (n, 3), "rotations": (n, 4), "colors": (n, 3), "opacities": (n,)}
    for k, shape in shapes.items():
        if arrays[k].shape != shape or not np.isfinite(arrays[k]).all():
            raise FormatError(f"{bundle_path}: {k} must be finite with shape {shape}, got {arrays[k].shape}")
    if (arrays["scales"] <= 0).any() or (np.linalg.norm(arrays["rotations"], axis=1) < 1e-8).any():
        raise FormatError(f"{bundle_path}: Gaussians with a scale <= 0 or a zero rotation")
    t = lambda k: torch.tensor(arrays[k], dtype=torch.float32)  # noqa: E731
    gm = GaussianMap.create(t("means"), scales=t("scales"), rotations=t("rotations"),
                            colors=t("colors").clamp(0, 1), opacities=t("opacities").clamp(1e-6, 1 - 1e-6),
                            class_ids=torch.tensor(cid) if cid is not None else None,
                            sky=torch.from_numpy(sky) if sky is not None and sky.shape == (n,) else None)
    with atomic_path(Path(out)) as tmp:
        gm.save_ply(tmp, sh_degree=sh_degree)
    return n


def export_bundle(run, data=None, scene_points: bool = False, max_scene_points: int = 400_000,
                  frustum_depth: float | None = None) -> dict:
    """The arrays the add-on imports (see the module docstring); ``run`` may also be a bare .ply file
    (the map alone). Raises BlendslamError with one line."""
    from slam_core.data import open_sequence

    from slam_core.io.outdir import require_complete

    run = Path(run)
    if run.suffix.lower() == ".ply":
        if not run.is_file():
            raise BlendslamError(f"{run}: PLY file not found")
        return _ply_bundle(run)
    require_complete(run, "run")
    out = _map_arrays(run)
    cfg = {}
    if (run / "config.json").is_file():
        from slam_core.io.run_files import read_run_config

        cfg = read_run_config(run)
    messages = []

    seq_dir, explicit = _resolve_data(run, data, cfg)
    seq = None
    if seq_dir is not None and (explicit or seq_dir.is_dir()):
        seq = open_sequence(seq_dir)  # an explicit --data that is not a sequence is an error
    elif seq_dir is not None:
        messages.append(f"the run's sequence {seq_dir} was not found (pass --data): no camera or ground truth")
    else:
        messages.append("the run names no sequence (pass --data): no camera or ground truth")

    stamps, T, frame_ids, kf_rows = _trajectory(run, seq, messages)
    out.update(frame_ids=frame_ids.astype(np.int32), T_world_cam=T, camera_matrix_world=blender_matrices(T),
               keyframe_rows=kf_rows)

    info = {"run": str(run.resolve()), "name": run.name, "data": str(seq_dir.resolve()) if seq is not None else None,
            "system": SYSTEM_NAMES.get(cfg.get("system"), cfg.get("system")), "baseline": cfg.get("baseline"), "kind": None, "has_gt": False,
            "camera": None, "alignment": "none", "fps": None, "class_names": {}, "messages": messages}
    metrics = {}
    if (run / "metrics.json").is_file():
        try:
            metrics = json.loads((run / "metrics.json").read_text())
            if not isinstance(metrics, dict):
                raise ValueError
        except (ValueError, UnicodeDecodeError):  # JSONDecodeError is a ValueError
            metrics = {}
            messages.append(f"{run / 'metrics.json'}: unreadable, ignored")
    info["metrics"] = {k: float(metrics[k]) for k in METRIC_KEYS if isinstance(metrics.get(k), (int, float))}
    M = np.eye(4)
    gt_ids, gt_P, gt_M = np.zeros(0, np.int32), np.zeros((0, 3)), np.zeros((0, 4, 4))
    frust = np.zeros((0, 5, 3))
    if seq is not None:
        info["camera"] = blender_camera_params(seq.camera)
        info["kind"] = getattr(seq, "kind", None)
        info["class_names"] = {str(k): v for k, v in getattr(seq, "class_names", {}).items()}
        st = seq.timestamps()
        if len(st) > 1:
            info["fps"] = float(1.0 / np.median(np.diff(st)))
        if len(T):
            extent = float(np.ptp(T[:, :3, 3], axis=0).max()) if len(T) > 1 else 1.0
            depth = frustum_depth or float(np.clip(0.08 * extent, 0.05, 2.0))
            frust = frustum_points(T[kf_rows], seq.camera, depth)
        if seq.has_groundtruth:
            info["has_gt"] = True
            Tg = seq.groundtruth_poses()
            ok = np.isfinite(Tg).all((1, 2))
            gt_ids = np.nonzero(ok)[0].astype(np.int32)
            gt_P, gt_M = Tg[ok, :3, 3], blender_matrices(Tg[ok])
            if len(T):
                M, info["alignment"] = _alignment(run, seq, stamps, T)
        else:
            messages.append(f"{seq_dir}: the sequence has no ground truth: the estimate is shown unaligned, "
                            "without a ground-truth path")
        if scene_points and hasattr(seq, "scene_points"):
            pts, info["scene_point_spacing"] = _scene_points(seq, max_scene_points)
            out.update(pts)
    out.update(frustums=frust, alignment=M, gt_frame_ids=gt_ids, gt_positions=gt_P, gt_camera_matrix_world=gt_M)
    info["gaussians"] = int(len(out["means"]))
    out["info"] = np.array(json.dumps(info))
    out["__format__"] = np.array(BUNDLE_FORMAT)
    out["__version__"] = np.array(BUNDLE_VERSION)
    return out


def write_bundle(bundle: dict, path) -> Path:
    """Write atomically (a temporary name renamed into place): the add-on never reads half a bundle."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        with open(tmp, "wb") as fh:
            np.savez(fh, **bundle)
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
