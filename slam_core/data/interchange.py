"""Readers for the folders splat and NeRF tools share: nerfstudio (``transforms.json``) and COLMAP
(``sparse/0`` text model, or binary through pycolmap), the layouts ``blendslam export`` writes.

* ``NerfstudioSequence``: one camera (top-level or identical per-frame intrinsics); ``transform_matrix``
  is camera-to-world in OpenGL camera axes and the principal point counts from the image corner
  (docs.nerf.studio "Data conventions"); OPENCV distortion (k1 k2 p1 p2 [k3]) is undone by one remap;
  ``depth_file_path`` PNGs are uint16 x ``depth_unit_scale_factor`` (1e-3, nerfstudio's default).
* ``ColmapSequence``: ``cameras.txt`` / ``images.txt`` (world-to-camera, quaternion w first) with one
  camera: PINHOLE, SIMPLE_PINHOLE, or SIMPLE_RADIAL / RADIAL / OPENCV undistorted; images sorted by
  name; no depth.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from slam_core.camera import PinholeCamera
from slam_core.data.readers import _Base, _check_rotation, _read_color, _read_depth_png, _text, _Undistorter
from slam_core.data.sequence import Frame
from slam_core.errors import DatasetError, FormatError


def _camera(w, h, fx, fy, cx, cy, where: str) -> PinholeCamera:
    from slam_core.geometry.conventions import CORNER_PIXEL_OFFSET

    try:
        return PinholeCamera(int(w), int(h), float(fx), float(fy), float(cx) - CORNER_PIXEL_OFFSET,
                             float(cy) - CORNER_PIXEL_OFFSET)
    except (FormatError, TypeError, ValueError) as e:
        raise DatasetError(f"{where}: bad intrinsics ({e})") from None


class _PosedImages(_Base):
    """A list of image files, each with its pose (camera-to-world, OpenCV axes): ``_files``, ``_poses``."""

    FPS = 30.0
    distortion = None
    _undistort = None

    def __len__(self):
        return len(self._files)

    @property
    def has_groundtruth(self):
        return True

    def groundtruth_poses(self):
        return np.stack(self._poses)

    def _image(self, i: int, what: str) -> np.ndarray:
        rgb = _read_color(self._files[i])
        cam = self.native_camera
        if rgb.shape[:2] != (cam.height, cam.width):
            raise DatasetError(f"{self._files[i]}: size {rgb.shape[1]}x{rgb.shape[0]}, {what} is "
                               f"{cam.width}x{cam.height}")
        return rgb


class NerfstudioSequence(_PosedImages):
    def __init__(self, root, resize=None, undistort: bool = True):
        self.root = Path(root)
        tj = self.root / "transforms.json"
        try:
            meta = json.loads(_text(tj))
        except json.JSONDecodeError as e:
            raise DatasetError(f"{tj}: not valid JSON ({e.msg}, line {e.lineno})") from None
        if not isinstance(meta, dict) or not isinstance(meta.get("frames"), list) or not meta["frames"]:
            raise DatasetError(f"{tj}: expected an object with a non-empty 'frames' list")
        model = meta.get("camera_model", "OPENCV")
        if model != "OPENCV":
            raise DatasetError(f"{tj}: camera_model {model!r} is not supported (OPENCV only: no fisheye / equirectangular)")
        keys = ("w", "h", "fl_x", "fl_y", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
        intr = set()
        self._files, self._depth, self._poses, self._t = [], [], [], []
        from slam_core.geometry.conventions import T_world_cam_from_opengl_c2w

        for k, fr in enumerate(meta["frames"]):
            where = f"{tj}: frames[{k}]"
            if not isinstance(fr, dict) or "file_path" not in fr or "transform_matrix" not in fr:
                raise DatasetError(f"{where}: needs file_path and transform_matrix")
            vals = tuple(fr.get(x, meta.get(x, 0.0 if x[0] in "kp" else None)) for x in keys)
            if any(v is None for v in vals[:6]):
                raise DatasetError(f"{where}: no intrinsics ({', '.join(x for x, v in zip(keys, vals) if v is None)})")
            intr.add(vals)
            try:
                M = np.array(fr["transform_matrix"], dtype=np.float64)
            except (TypeError, ValueError):
                raise DatasetError(f"{where}: transform_matrix is not a matrix of numbers") from None
            if M.shape not in ((4, 4), (3, 4)) or not np.isfinite(M).all():
                raise DatasetError(f"{where}: transform_matrix must be a finite 4x4 (or 3x4) matrix")
            _check_rotation(M[:3, :3], where)
            self._poses.append(T_world_cam_from_opengl_c2w(M))
            self._files.append(self.root / fr["file_path"])
            self._depth.append(self.root / fr["depth_file_path"] if fr.get("depth_file_path") else None)
            self._t.append(float(fr.get("timestamp", k / self.FPS)))
        if len(intr) > 1:
            raise DatasetError(f"{tj}: frames have different intrinsics; blendslam sequences have one camera")
        w, h, fx, fy, cx, cy, *dist = intr.pop()
        self.depth_scale = float(meta.get("blendslam", {}).get("depth_unit_scale_factor", 1e-3))
        cam = _camera(w, h, fx, fy, cx, cy, str(tj))
        if any(float(d) != 0.0 for d in dist):
            k1, k2, p1, p2, k3 = (float(d) for d in dist)
            self.distortion = {"model": "opencv k1 k2 p1 p2 k3", "coeffs": [k1, k2, p1, p2, k3],
                               "source": str(tj), "undistorted": bool(undistort)}
            self._undistort = _Undistorter(cam, (k1, k2, p1, p2, k3)) if undistort else None
        else:
            self._undistort = None
        super().__init__(cam, resize)
        self._t = np.array(self._t)
        self.name = self.root.name

    def timestamps(self):
        return self._t.copy()

    def __getitem__(self, i):
        i = self._index(i)
        rgb, cam = self._image(i, "transforms.json's camera"), self.native_camera
        depth = None
        if self._depth[i] is not None:
            d = _read_depth_png(self._depth[i])
            if d.shape != rgb.shape[:2]:
                raise DatasetError(f"{self._depth[i]}: size {d.shape[1]}x{d.shape[0]} differs from its image")
            depth = d.astype(np.float32) * np.float32(self.depth_scale)
        if self._undistort is not None:
            rgb = self._undistort.color(rgb)
            depth = None if depth is None else self._undistort.depth(depth)
        return self._finish(Frame(i, float(self._t[i]), rgb, cam, depth, self._poses[i].copy()))


#: COLMAP camera models blendslam reads: name -> (parameter count, how to get fx fy cx cy, distortion)
_COLMAP_MODELS = {
    "SIMPLE_PINHOLE": (3, lambda p: ((p[0], p[0], p[1], p[2]), ())),
    "PINHOLE": (4, lambda p: ((p[0], p[1], p[2], p[3]), ())),
    "SIMPLE_RADIAL": (4, lambda p: ((p[0], p[0], p[1], p[2]), (p[3], 0, 0, 0, 0))),
    "RADIAL": (5, lambda p: ((p[0], p[0], p[1], p[2]), (p[3], p[4], 0, 0, 0))),
    "OPENCV": (8, lambda p: ((p[0], p[1], p[2], p[3]), (p[4], p[5], p[6], p[7], 0))),
}


def _colmap_model_dir(root: Path) -> Path | None:
    for d in (root / "sparse" / "0", root / "sparse", root):
        if (d / "cameras.txt").is_file() or (d / "cameras.bin").is_file():
            return d
    return None


def _read_colmap_text(d: Path):
    cams, images = {}, []
    for k, line in enumerate(_text(d / "cameras.txt").splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        parts = line.split()
        try:
            cid, model, w, h = int(parts[0]), parts[1], int(parts[2]), int(parts[3])
            params = [float(x) for x in parts[4:]]
        except (ValueError, IndexError):
            raise DatasetError(f"{d / 'cameras.txt'}:{k}: expected 'CAMERA_ID MODEL WIDTH HEIGHT PARAMS...'") from None
        cams[cid] = (model, w, h, params, f"{d / 'cameras.txt'}:{k}")
    p = d / "images.txt"
    if not p.is_file():
        raise DatasetError(f"{p}: missing (a COLMAP model has cameras, images and points3D)")
    lines = [(k, l) for k, l in enumerate(_text(p).splitlines(), 1) if not l.lstrip().startswith("#")]
    j = 0
    while j < len(lines):
        k, line = lines[j]
        if not line.strip():
            j += 1
            continue
        parts = line.split()
        try:
            q = np.array([float(x) for x in parts[1:5]])
            t = np.array([float(x) for x in parts[5:8]])
            images.append((parts[9], int(parts[8]), q, t, f"{p}:{k}"))
        except (ValueError, IndexError):
            raise DatasetError(f"{p}:{k}: expected 'IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME'") from None
        j += 2  # the next line holds the image's 2-D points
    return cams, images


def _read_colmap_binary(d: Path):
    try:
        import pycolmap
    except ImportError:
        raise DatasetError(f"{d}: a binary COLMAP model needs pycolmap (pip install pycolmap), or convert it: "
                           f"colmap model_converter --input_path {d} --output_path {d} --output_type TXT") from None
    try:
        rec = pycolmap.Reconstruction(str(d))
    except Exception as e:  # pycolmap raises its own exception types
        raise DatasetError(f"{d}: unreadable COLMAP model ({e})") from None
    cams = {cid: (c.model.name, c.width, c.height, list(c.params), f"{d / 'cameras.bin'}: camera {cid}")
            for cid, c in rec.cameras.items()}
    images = []
    for iid, im in rec.images.items():
        T = im.cam_from_world() if callable(im.cam_from_world) else im.cam_from_world
        xyzw = np.asarray(T.rotation.quat, float)
        images.append((im.name, im.camera_id, np.r_[xyzw[3], xyzw[:3]], np.asarray(T.translation, float),
                       f"{d / 'images.bin'}: image {iid}"))
    return cams, images


class ColmapSequence(_PosedImages):
    def __init__(self, root, resize=None, undistort: bool = True, images: str = "images"):
        from slam_core.geometry.poses import inverse
        from slam_core.geometry.rotations import matrix_from_quat_wxyz

        self.root = Path(root)
        d = _colmap_model_dir(self.root)
        if d is None:
            raise DatasetError(f"{self.root}: no COLMAP model (sparse/0/cameras.txt or .bin)")
        cams, ims = _read_colmap_text(d) if (d / "cameras.txt").is_file() else _read_colmap_binary(d)
        if not ims:
            raise DatasetError(f"{d}: the COLMAP model has no images")
        used = {cid for _, cid, *_ in ims}
        missing = used - set(cams)
        if missing:
            raise DatasetError(f"{d}: images refer to camera {sorted(missing)[0]}, which cameras lists not")
        specs = {tuple([cams[c][0], *cams[c][1:3], *cams[c][3]]) for c in used}
        if len(specs) > 1:
            raise DatasetError(f"{d}: {len(specs)} different cameras; blendslam sequences have one camera")
        model, w, h, params, where = cams[next(iter(used))]
        if model not in _COLMAP_MODELS:
            raise DatasetError(f"{where}: camera model {model} is not supported ({', '.join(_COLMAP_MODELS)})")
        n, split = _COLMAP_MODELS[model]
        if len(params) != n:
            raise DatasetError(f"{where}: {model} has {n} parameters, found {len(params)}")
        (fx, fy, cx, cy), dist = split(params)
        cam = _camera(w, h, fx, fy, cx, cy, where)
        self._undistort = None
        if any(float(x) != 0 for x in dist):
            self.distortion = {"model": "opencv k1 k2 p1 p2 k3", "coeffs": [float(x) for x in dist],
                               "source": f"COLMAP {model}", "undistorted": bool(undistort)}
            if undistort:
                self._undistort = _Undistorter(cam, dist)
        super().__init__(cam, resize)
        self._files, self._poses = [], []
        for name, _, q, t, where in sorted(ims, key=lambda x: x[0]):
            if not np.isfinite(q).all() or not np.isfinite(t).all() or np.linalg.norm(q) < 1e-8:
                raise DatasetError(f"{where}: non-finite or zero pose")
            T_cw = np.eye(4)
            T_cw[:3, :3], T_cw[:3, 3] = matrix_from_quat_wxyz(q / np.linalg.norm(q)), t
            self._poses.append(inverse(T_cw))
            self._files.append(self.root / images / name)
        self.name = self.root.name

    def timestamps(self):
        return np.arange(len(self)) / self.FPS

    def __getitem__(self, i):
        i = self._index(i)
        rgb, cam = self._image(i, "the COLMAP camera"), self.native_camera
        if self._undistort is not None:
            rgb = self._undistort.color(rgb)
        return self._finish(Frame(i, i / self.FPS, rgb, cam, None, self._poses[i].copy()))
