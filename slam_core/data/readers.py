"""Readers for public RGB-D / monocular datasets behind the ``Sequence`` interface.

* ``TUMSequence``: rgb.txt / depth.txt / groundtruth.txt with timestamp association (as TUM's
  associate.py: greedy, nearest first, within ``max_dt``); depth PNG / 5000.
* ``SevenScenesSequence``: frame-XXXXXX.color.png (or .color.jpg) / .depth.png (mm; 0 and 65535 invalid) / .pose.txt
  (camera-to-world 4x4), intrinsics from camera-intrinsics.txt (3x3 K) or 585 / 320 / 240.
* ``KITTISequence``: image_2 (or image_0) folder, calib.txt (P2 / P0), optional poses file
  (12 numbers per line, camera-to-world: poses.txt beside them, or the odometry layout's
  ``sequences/NN`` with ``poses/NN.txt``) and times.txt.
* ``ImageFolderSequence``: a folder of images plus intrinsics.json (or intrinsics.txt: fx fy cx cy);
  no ground truth: what a user's own video becomes.
* ``ReplicaSequence``: NICE-SLAM's Replica renders: results/frame*.jpg / depth*.png (uint16 / scale,
  6553.5 by default), traj.txt (a row-major 4x4 camera-to-world per line), cam_params.json in the scene
  folder or its parent (else the replica.yaml defaults); no timestamps in the format: frame id / fps.
* ``ScanNetSequence``: SensReader's export: color/N.jpg, depth/N.png (mm), pose/N.txt (4x4; all -inf =
  no ground truth for that frame), intrinsic/intrinsic_{color,depth}.txt; frames at the depth's size with
  the depth intrinsics (colour resized), numeric order of N, timestamps N / 30.
* ``EuRoCSequence``: the ASL folder format (mav0/cam0/data.csv, data/<ns>.png, sensor.yaml); frames
  undistorted (radial-tangential); the body ground truth of state_groundtruth_estimate0 interpolated to
  the image times (slerp) and composed with T_BS.

Every reader can resize (``resize=(W, H)``) with K kept exact (``PinholeCamera.resized``).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from slam_core.camera import PinholeCamera
from slam_core.data.sequence import Frame, Sequence
from slam_core.errors import DatasetError, FormatError
from slam_core.io.images import read_color, read_concurrently, read_png
from slam_core.io.tum import read_text_file

TUM_INTRINSICS = {  # published calibrations of the TUM RGB-D cameras (colour, ROS default for depth)
    "freiburg1": (517.3, 516.5, 318.6, 255.3),
    "freiburg2": (520.9, 521.0, 325.1, 249.7),
    "freiburg3": (535.4, 539.2, 320.1, 247.6),
}
#: their published radial-tangential distortion (OpenCV order k1, k2, p1, p2, k3) of the colour camera;
#: freiburg3's images are already undistorted
TUM_DISTORTION = {
    "freiburg1": (0.2624, -0.9531, -0.0054, 0.0026, 1.1633),
    "freiburg2": (0.2312, -0.7849, -0.0033, -0.0001, 0.9172),
}
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def _read_image(path: Path, what: str):
    try:
        return read_png(path)
    except FormatError as e:
        raise DatasetError(f"{path}: {what} frame missing or unreadable ({str(e).removeprefix(f'{path}: ')})") from None


def _read_color(path: Path) -> np.ndarray:
    """An image as 3-channel uint8 (grey images, e.g. KITTI image_0, are repeated; alpha is dropped;
    16-bit colour is refused)."""
    try:
        return read_color(path)
    except FormatError as e:
        raise DatasetError(f"{path}: rgb frame missing or unreadable ({str(e).removeprefix(f'{path}: ')})") from None


def _read_depth_png(path: Path) -> np.ndarray:
    d = _read_image(path, "depth")
    if d.dtype != np.uint16 or d.ndim != 2:
        raise DatasetError(f"{path}: depth must be a one-channel 16-bit PNG")
    return d


def _text(path: Path) -> str:
    try:
        return read_text_file(path)
    except FormatError as e:
        raise DatasetError(str(e)) from None


def _check_rotation(R: np.ndarray, where: str, tol: float = 1e-2) -> None:
    """A pose's rotation block must be a rotation (orthonormal within ``tol``, determinant +1)."""
    if not np.all(np.isfinite(R)):
        raise DatasetError(f"{where}: non-finite pose")
    if np.abs(R.T @ R - np.eye(3)).max() > tol or np.linalg.det(R) <= 0:
        raise DatasetError(f"{where}: the pose's 3x3 block is not a rotation matrix")


def _resize(frame: Frame, cam: PinholeCamera) -> Frame:
    import cv2

    if (frame.camera.width, frame.camera.height) == (cam.width, cam.height):
        return frame
    size = (cam.width, cam.height)
    frame.rgb = cv2.resize(frame.rgb, size, interpolation=cv2.INTER_AREA)
    if frame.depth is not None:
        frame.depth = cv2.resize(frame.depth, size, interpolation=cv2.INTER_NEAREST)
    frame.camera = cam
    return frame


class _Base(Sequence):
    def __init__(self, camera: PinholeCamera, resize=None):
        self.native_camera = camera
        self.camera = camera.resized(*resize) if resize else camera

    def _finish(self, frame: Frame) -> Frame:
        return _resize(frame, self.camera)

    def _index(self, i: int) -> int:
        if not -len(self) <= i < len(self):
            raise IndexError(f"frame {i} out of range (sequence has {len(self)})")
        return i % len(self)


def _read_list(path: Path) -> list[tuple[float, list[str]]]:
    if not path.is_file():
        raise DatasetError(f"{path}: missing")
    rows = []
    for k, line in enumerate(_text(path).splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.replace(",", " ").split()
        try:
            rows.append((float(parts[0]), parts[1:]))
            if not np.isfinite(rows[-1][0]) or not rows[-1][1]:
                raise ValueError
        except (ValueError, IndexError):
            raise DatasetError(f"{path}:{k}: bad line {line[:80]!r} (expected 'timestamp file')") from None
    return rows


def associate(a: np.ndarray, b: np.ndarray, max_dt: float) -> list[tuple[int, int]]:
    """TUM associate.py: all pairs within max_dt, taken greedily by smallest time difference."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if len(a) == 0 or len(b) == 0:
        return []
    order = np.argsort(b, kind="stable")  # b need not be sorted (real ground-truth files are not always)
    bs = b[order]
    j = np.searchsorted(bs, a)
    cand = []
    for i, jj in enumerate(j):
        for k in (jj - 1, jj, jj + 1):
            if 0 <= k < len(bs) and abs(a[i] - bs[k]) < max_dt:
                cand.append((abs(a[i] - bs[k]), i, int(order[k])))
    cand.sort()
    used_a, used_b, out = set(), set(), []
    for _, i, k in cand:
        if i not in used_a and k not in used_b:
            used_a.add(i)
            used_b.add(k)
            out.append((i, k))
    return sorted(out)


def _intrinsics_file(root: Path, width: int, height: int) -> PinholeCamera | None:
    j = root / "intrinsics.json"
    if j.is_file():
        try:
            d = json.loads(_text(j))
        except json.JSONDecodeError as e:
            raise DatasetError(f"{j}: not valid JSON ({e.msg})") from None
        if not isinstance(d, dict):
            raise DatasetError(f"{j}: expected a JSON object with fx, fy, cx, cy")
        d.setdefault("width", width)
        d.setdefault("height", height)
        try:
            cam = PinholeCamera.from_dict(d, str(j))
        except FormatError as e:
            raise DatasetError(str(e)) from None
        if (cam.width, cam.height) != (width, height):
            raise DatasetError(f"{j}: intrinsics are for {cam.width}x{cam.height}, images are {width}x{height}")
        return cam
    t = root / "intrinsics.txt"
    if t.is_file():
        vals = re.findall(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|nan|inf", _text(t), re.IGNORECASE)
        try:
            fx, fy, cx, cy = (float(v) for v in vals[:4])
        except ValueError:
            raise DatasetError(f"{t}: expected four numbers 'fx fy cx cy'") from None
        try:
            return PinholeCamera(width, height, fx, fy, cx, cy)
        except FormatError as e:
            raise DatasetError(f"{t}: {e}") from None
    return None


class _Undistorter:
    """One remap for a camera's radial-tangential distortion: the frame as the pinhole ``K`` would
    see it; colour bilinear, depth nearest (never a depth mixed across an edge); a pixel with no source
    is black / invalid depth (0)."""

    def __init__(self, cam: PinholeCamera, coeffs):
        import cv2

        K = np.array([[cam.fx, 0, cam.cx], [0, cam.fy, cam.cy], [0, 0, 1]])
        self.coeffs = tuple(float(c) for c in coeffs)
        self.mx, self.my = cv2.initUndistortRectifyMap(K, np.array(self.coeffs), None, K, (cam.width, cam.height),
                                                       cv2.CV_32FC1)

    def color(self, rgb):
        import cv2

        return cv2.remap(rgb, self.mx, self.my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    def depth(self, d):
        import cv2

        return cv2.remap(d, self.mx, self.my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


class TUMSequence(_Base):
    """TUM RGB-D. Without an intrinsics file the camera is the published calibration of the folder
    name's freiburg1/2/3 and, for freiburg1 and 2, every frame is undistorted with the published
    coefficients (``self.distortion`` records them; ``undistort=False`` keeps the raw frames)."""

    distortion = None  # {"model", "coeffs", "source", "undistorted"} where a published distortion applies
    _undistort = None

    def __init__(self, root, resize=None, max_dt: float = 0.02, camera: PinholeCamera | None = None,
                 undistort: bool = True):
        self.root = Path(root)
        rgb = _read_list(self.root / "rgb.txt")
        depth = _read_list(self.root / "depth.txt") if (self.root / "depth.txt").is_file() else []
        if not rgb:
            raise DatasetError(f"{self.root / 'rgb.txt'}: lists no images")
        self._rgb_t = np.array([t for t, _ in rgb])
        self._rgb = [p[0] for _, p in rgb]
        self._depth = [None] * len(rgb)
        if depth:
            dt = np.array([t for t, _ in depth])
            for i, k in associate(self._rgb_t, dt, max_dt):
                self._depth[i] = depth[k][1][0]
        first = _read_color(self.root / self._rgb[0])
        h, w = first.shape[:2]
        cam = camera or _intrinsics_file(self.root, w, h)
        if cam is None:
            # the innermost folder name that says freiburg1/2/3 (not any part of the path: a parent may say it too)
            key = next((k for part in reversed(self.root.resolve().parts) for k in TUM_INTRINSICS if k in part), None)
            if key is None:
                raise DatasetError(f"{self.root}: no intrinsics (add intrinsics.json, or a freiburg1/2/3 folder name)")
            cam = PinholeCamera(640, 480, *TUM_INTRINSICS[key])  # calibrated at 640x480
            if (w, h) != (640, 480):
                cam = cam.resized(w, h)
            if key in TUM_DISTORTION:
                self.distortion = {"model": "opencv k1 k2 p1 p2 k3", "coeffs": list(TUM_DISTORTION[key]),
                                   "source": f"published {key} calibration", "undistorted": bool(undistort)}
                if undistort:
                    self._undistort = _Undistorter(cam, TUM_DISTORTION[key])
        super().__init__(cam, resize)
        self._poses = [None] * len(rgb)
        gt = self.root / "groundtruth.txt"
        if gt.is_file():
            from slam_core.io.tum import read_tum

            try:
                ts, T = read_tum(gt)
            except FormatError as e:
                raise DatasetError(str(e)) from None
            for i, k in associate(self._rgb_t, ts, max_dt):
                self._poses[i] = T[k]
        self.name = self.root.name

    def __len__(self):
        return len(self._rgb)

    @property
    def has_groundtruth(self):
        return any(p is not None for p in self._poses)

    def timestamps(self):
        return self._rgb_t.copy()

    def groundtruth_poses(self):
        return np.array([np.full((4, 4), np.nan) if p is None else p for p in self._poses])

    def __getitem__(self, i):
        i = self._index(i)
        reads = [lambda: _read_color(self.root / self._rgb[i])]
        if self._depth[i] is not None:
            reads.append(lambda: _read_depth_png(self.root / self._depth[i]))
        rgb, d = (*read_concurrently(*reads), None)[:2]
        depth = None
        if rgb.shape[:2] != (self.native_camera.height, self.native_camera.width):
            raise DatasetError(f"{self.root / self._rgb[i]}: size {rgb.shape[1]}x{rgb.shape[0]} differs from the sequence")
        if d is not None:
            if d.shape != rgb.shape[:2]:
                raise DatasetError(f"{self.root / self._depth[i]}: size {d.shape[1]}x{d.shape[0]} differs from its "
                                   f"rgb frame {rgb.shape[1]}x{rgb.shape[0]}")
            depth = d.astype(np.float32) / 5000.0  # 0 = invalid
        if self._undistort is not None:
            rgb = self._undistort.color(rgb)
            depth = None if depth is None else self._undistort.depth(depth)
        return self._finish(Frame(i, float(self._rgb_t[i]), rgb, self.native_camera, depth, self._poses[i]))


class SevenScenesSequence(_Base):
    FPS = 30.0

    def __init__(self, root, resize=None):
        self.root = Path(root)
        folder = self.root / "rgbd-frames" if (self.root / "rgbd-frames").is_dir() else self.root
        self.folder = folder
        self._color = {}  # frame id -> its colour file: .color.png (the release) or .color.jpg (re-encoded copies)
        for p in folder.glob("frame-*.color.*"):
            m = re.fullmatch(r"frame-(\d+)\.color\.(png|jpg|jpeg)", p.name, re.IGNORECASE)
            if not m:
                continue
            fid = int(m.group(1))
            if fid in self._color:
                raise DatasetError(f"{folder}: frame {fid} has two colour files ({self._color[fid].name}, {p.name}); "
                                   f"keep one")
            self._color[fid] = p
        self._ids = sorted(self._color)
        if not self._ids:
            raise DatasetError(f"{folder}: no frame-XXXXXX.color.png (or .color.jpg) files")
        for i in self._ids:
            for kind in ("depth.png", "pose.txt"):
                p = folder / f"frame-{i:06d}.{kind}"
                if not p.is_file():
                    raise DatasetError(f"{p}: missing (every colour frame needs its depth and pose)")
        first = _read_color(self._color[self._ids[0]])
        h, w = first.shape[:2]
        kfile = self.root / "camera-intrinsics.txt"
        if kfile.is_file():
            try:
                K = np.array([float(x) for x in _text(kfile).split()]).reshape(3, 3)
                cam = PinholeCamera(w, h, float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]))
            except (ValueError, IndexError) as e:
                raise DatasetError(f"{kfile}: bad intrinsics, expected a 3x3 matrix ({e})") from None
            except FormatError as e:
                raise DatasetError(f"{kfile}: {e}") from None
        else:
            cam = _intrinsics_file(self.root, w, h) or PinholeCamera(w, h, 585.0, 585.0, 320.0, 240.0)
        super().__init__(cam, resize)
        self.name = self.root.name

    def __len__(self):
        return len(self._ids)

    @property
    def has_groundtruth(self):
        return True

    def timestamps(self):
        return np.array(self._ids, float) / self.FPS

    def _pose(self, i):
        p = self.folder / f"frame-{self._ids[i]:06d}.pose.txt"
        try:
            T = np.array([float(x) for x in _text(p).split()]).reshape(4, 4)
        except ValueError:
            raise DatasetError(f"{p}: not a 4x4 matrix") from None
        _check_rotation(T[:3, :3], str(p))
        if not np.all(np.isfinite(T)):
            raise DatasetError(f"{p}: non-finite pose")
        return T

    def groundtruth_poses(self):
        return np.stack([self._pose(i) for i in range(len(self))])

    def __getitem__(self, i):
        i = self._index(i)
        fid = self._ids[i]
        rgb, d = read_concurrently(lambda: _read_color(self._color[fid]),
                                   lambda: _read_depth_png(self.folder / f"frame-{fid:06d}.depth.png"))
        if rgb.shape[:2] != (self.native_camera.height, self.native_camera.width) or d.shape != rgb.shape[:2]:
            raise DatasetError(f"{self.folder / f'frame-{fid:06d}'}: colour {rgb.shape[1]}x{rgb.shape[0]} / depth "
                               f"{d.shape[1]}x{d.shape[0]} differ from the sequence's "
                               f"{self.native_camera.width}x{self.native_camera.height}")
        depth = np.where((d == 0) | (d == 65535), 0, d).astype(np.float32) / 1000.0
        return self._finish(Frame(i, fid / self.FPS, rgb, self.native_camera, depth, self._pose(i)))


def _number_rows(path: Path, n: int, what: str):
    """(line number, [n] float64) of each non-comment line of a text file of ``n`` finite numbers per line."""
    for k, line in enumerate(_text(path).splitlines(), 1):
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        if len(parts) != n:
            raise DatasetError(f"{path}:{k}: {what} need {n} numbers per line, found {len(parts)}")
        try:
            v = np.array([float(x) for x in parts])
        except ValueError:
            raise DatasetError(f"{path}:{k}: not a number in {line.strip()[:80]!r}") from None
        if not np.all(np.isfinite(v)):
            raise DatasetError(f"{path}:{k}: non-finite value")
        yield k, v


def read_kitti_poses(path) -> np.ndarray:
    """KITTI poses: 12 numbers per line (the top 3x4 of camera-to-world), every value finite and the
    3x3 block a rotation (orthonormal within 1e-2, determinant +1)."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: KITTI poses file not found")
    rows = []
    for k, v in _number_rows(path, 12, "KITTI poses"):
        _check_rotation(v.reshape(3, 4)[:, :3], f"{path}:{k}")
        rows.append(v)
    T = np.tile(np.eye(4), (len(rows), 1, 1))
    if rows:
        T[:, :3, :4] = np.array(rows).reshape(-1, 3, 4)
    return T


class KITTISequence(_Base):
    def __init__(self, root, resize=None, poses=None, camera: str = "image_2"):
        self.root = Path(root)
        img_dir = self.root / camera
        if not img_dir.is_dir():
            img_dir = self.root / "image_0"
        if not img_dir.is_dir():
            raise DatasetError(f"{self.root}: no image_2 or image_0 folder")
        self._images = sorted(p for p in img_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self._images:
            raise DatasetError(f"{img_dir}: no images")
        calib = self.root / "calib.txt"
        if not calib.is_file():
            raise DatasetError(f"{calib}: missing")
        key = "P2:" if img_dir.name == "image_2" else "P0:"
        lines = {l.split()[0]: l.split()[1:] for l in _text(calib).splitlines() if l.strip()}
        if key not in lines or len(lines[key]) != 12:
            raise DatasetError(f"{calib}: no 12-number {key} line")
        try:
            P = np.array([float(x) for x in lines[key]]).reshape(3, 4)
        except ValueError:
            raise DatasetError(f"{calib}: the {key} line has a value that is not a number") from None
        first = _read_color(self._images[0])
        h, w = first.shape[:2]
        try:
            cam = PinholeCamera(w, h, P[0, 0], P[1, 1], P[0, 2], P[1, 2])
        except FormatError as e:
            raise DatasetError(f"{calib}: {e}") from None
        super().__init__(cam, resize)
        times = self.root / "times.txt"
        if times.is_file():
            try:
                self._t = np.array([float(x) for x in _text(times).split()])
            except ValueError:
                raise DatasetError(f"{times}: expected one number (seconds) per line") from None
            if not np.all(np.isfinite(self._t)):
                raise DatasetError(f"{times}: non-finite time")
        else:
            self._t = np.arange(len(self._images)) / 10.0
        if len(self._t) != len(self._images):
            raise DatasetError(f"{times}: {len(self._t)} times for {len(self._images)} images")
        # poses.txt beside the images, or the odometry benchmark's layout: sequences/NN/ with poses/NN.txt
        odometry = self.root.parent.parent / "poses" / f"{self.root.name}.txt"
        pose_file = Path(poses) if poses else next((p for p in (self.root / "poses.txt", odometry) if p.is_file()), None)
        self._poses = read_kitti_poses(pose_file) if pose_file else None
        if self._poses is not None and len(self._poses) != len(self._images):
            raise DatasetError(f"{pose_file}: {len(self._poses)} poses for {len(self._images)} images")
        self.name = self.root.name

    def __len__(self):
        return len(self._images)

    @property
    def has_groundtruth(self):
        return self._poses is not None

    def timestamps(self):
        return np.asarray(self._t, float).copy()

    def groundtruth_poses(self):
        if self._poses is None:
            raise DatasetError(f"{self.root}: no ground-truth poses")
        return self._poses.copy()

    def __getitem__(self, i):
        i = self._index(i)
        img = _read_color(self._images[i])
        if img.shape[:2] != (self.native_camera.height, self.native_camera.width):
            raise DatasetError(f"{self._images[i]}: size {img.shape[1]}x{img.shape[0]} differs from the first image")
        T = None if self._poses is None else self._poses[i]
        return self._finish(Frame(i, float(self._t[i]), img, self.native_camera, None, T))


class ImageFolderSequence(_Base):
    def __init__(self, root, resize=None, fps: float = 30.0):
        self.root = Path(root)
        folder = self.root / "images" if (self.root / "images").is_dir() else self.root
        self._images = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self._images:
            raise DatasetError(f"{folder}: no images")
        first = _read_color(self._images[0])
        h, w = first.shape[:2]
        cam = _intrinsics_file(self.root, w, h)
        if cam is None:
            raise DatasetError(f"{self.root}: no intrinsics.json or intrinsics.txt (fx fy cx cy)")
        super().__init__(cam, resize)
        self.fps = fps
        self.name = self.root.name

    def __len__(self):
        return len(self._images)

    def timestamps(self):
        return np.arange(len(self)) / self.fps

    def __getitem__(self, i):
        i = self._index(i)
        img = _read_color(self._images[i])
        if img.shape[:2] != (self.native_camera.height, self.native_camera.width):
            raise DatasetError(f"{self._images[i]}: size {img.shape[1]}x{img.shape[0]} differs from the first image")
        return self._finish(Frame(i, i / self.fps, img, self.native_camera))


# ------------------------------------------------------------------------------------------------ helpers

_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"


def _matrix_file(path: Path, what: str) -> np.ndarray:
    """A 4x4 matrix written as whitespace-separated numbers (4 lines of 4, or 16 on one line); the
    values may be non-finite (the caller decides what that means)."""
    if not path.is_file():
        raise DatasetError(f"{path}: missing ({what})")
    vals = []
    for k, line in enumerate(_text(path).splitlines(), 1):
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        try:
            vals.extend(float(x) for x in parts)
        except ValueError:
            raise DatasetError(f"{path}:{k}: not a number in {line.strip()[:80]!r} ({what})") from None
    if len(vals) != 16:
        raise DatasetError(f"{path}: {what} must be a 4x4 matrix (16 numbers), found {len(vals)}")
    return np.array(vals).reshape(4, 4)


def _check_pose(T: np.ndarray, where: str) -> None:
    """A finite camera-to-world 4x4: rotation block, bottom row 0 0 0 1."""
    if not np.all(np.isfinite(T)):
        raise DatasetError(f"{where}: non-finite pose")
    _check_rotation(T[:3, :3], where)
    if np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-6:
        raise DatasetError(f"{where}: the pose's bottom row is {T[3].tolist()}, not [0, 0, 0, 1]")


def _camera(where, *args) -> PinholeCamera:
    try:
        return PinholeCamera(*args)
    except FormatError as e:
        raise DatasetError(f"{where}: {e}") from None


# ------------------------------------------------------------------------------------------------ Replica

REPLICA_DEFAULTS = {"w": 1200, "h": 680, "fx": 600.0, "fy": 600.0, "cx": 599.5, "cy": 339.5, "scale": 6553.5}
"""NICE-SLAM's configs/Replica/replica.yaml (the renders of every Replica scene in that release)."""


class ReplicaSequence(_Base):
    """Replica as NICE-SLAM / iMAP render it (and MonoGS, SplaTAM, MonoEM-GS read it): a scene folder
    with ``results/frame000000.jpg`` + ``results/depth000000.png`` (uint16, metres = value / scale) and
    ``traj.txt`` (line i: the row-major 4x4 camera-to-world of frame i, OpenCV camera axes).

    Intrinsics and the depth scale come from ``cam_params.json`` (``{"camera": {w, h, fx, fy, cx, cy,
    scale}}``) in the scene folder, else in its parent (where NICE-SLAM's Replica.zip puts it), else the
    replica.yaml defaults (1200x680, f 600, c (599.5, 339.5), scale 6553.5): then the images must be
    1200x680. ``self.intrinsics_source`` says which. The format has no timestamps: frame id / ``fps``.
    Frames must be numbered 0..N-1, each with its depth, and traj.txt must have exactly N poses."""

    def __init__(self, root, resize=None, fps: float = 30.0):
        self.root = Path(root)
        res = self.root / "results"
        if not res.is_dir():
            raise DatasetError(f"{res}: missing (a Replica scene has results/frame*.jpg and depth*.png)")
        color = {}
        for p in res.glob("frame*"):
            m = re.fullmatch(r"frame(\d+)\.(jpg|jpeg|png)", p.name, re.IGNORECASE)
            if m:
                fid = int(m.group(1))
                if fid in color:
                    raise DatasetError(f"{res}: frame {fid} has two colour files ({color[fid].name}, {p.name})")
                color[fid] = p
        if not color:
            raise DatasetError(f"{res}: no frame*.jpg files")
        ids = sorted(color)
        for n, fid in enumerate(ids):
            if fid != n:
                raise DatasetError(f"{res / f'frame{n:06d}.jpg'}: missing (frames must be numbered 0..N-1, one per "
                                   f"traj.txt line; found frame {fid} instead)")
        self._color = [color[i] for i in ids]
        self._depth = []
        for i in ids:
            d = res / f"depth{i:06d}.png"
            if not d.is_file():
                raise DatasetError(f"{d}: missing (every colour frame needs its depth)")
            self._depth.append(d)
        extra = sorted(p.name for p in res.glob("depth*.png")
                       if (m := re.fullmatch(r"depth(\d+)\.png", p.name)) and int(m.group(1)) not in color)
        if extra:
            raise DatasetError(f"{res / extra[0]}: a depth frame with no colour frame ({len(extra)} such)")
        self._poses = self._read_traj(self.root / "traj.txt")
        if len(self._poses) != len(ids):
            raise DatasetError(f"{self.root / 'traj.txt'}: {len(self._poses)} poses for {len(ids)} frames")
        first = _read_color(self._color[0])
        h, w = first.shape[:2]
        cam, self.depth_scale, self.intrinsics_source = self._intrinsics(w, h)
        super().__init__(cam, resize)
        self.fps = float(fps)
        self.name = self.root.name

    @staticmethod
    def _read_traj(path: Path) -> np.ndarray:
        if not path.is_file():
            raise DatasetError(f"{path}: missing (one 4x4 camera-to-world per line)")
        rows = []
        for k, v in _number_rows(path, 16, "poses (row-major 4x4)"):
            T = v.reshape(4, 4)
            _check_pose(T, f"{path}:{k}")
            rows.append(T)
        return np.array(rows).reshape(-1, 4, 4)

    def _intrinsics(self, w: int, h: int):
        for j in (self.root / "cam_params.json", self.root.parent / "cam_params.json"):
            if j.is_file():
                break
        else:
            d = REPLICA_DEFAULTS
            if (w, h) != (d["w"], d["h"]):
                raise DatasetError(f"{self._color[0]}: images are {w}x{h} and there is no cam_params.json (in "
                                   f"{self.root} or its parent) for them; the Replica defaults are for 1200x680")
            return PinholeCamera(w, h, d["fx"], d["fy"], d["cx"], d["cy"]), d["scale"], "NICE-SLAM replica.yaml defaults"
        from slam_core.io.tum import read_json_file

        c = read_json_file(j, DatasetError).get("camera")
        if not isinstance(c, dict):
            raise DatasetError(f"{j}: expected {{\"camera\": {{\"w\", \"h\", \"fx\", \"fy\", \"cx\", \"cy\", \"scale\"}}}}")
        if "scale" in c and "png_depth_scale" in c and c["scale"] != c["png_depth_scale"]:
            raise DatasetError(f"{j}: 'scale' {c['scale']!r} and 'png_depth_scale' {c['png_depth_scale']!r} disagree")
        scale = c.get("scale", c.get("png_depth_scale", REPLICA_DEFAULTS["scale"]))
        if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not np.isfinite(scale) or scale <= 0:
            raise DatasetError(f"{j}: the depth scale must be a positive number, got {scale!r}")
        for k in ("w", "h", "fx", "fy", "cx", "cy"):
            v = c.get(k)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
                raise DatasetError(f"{j}: camera {k!r} must be a finite number, got {v!r}")
            if k in ("w", "h") and v != int(v):
                raise DatasetError(f"{j}: camera {k!r} must be a whole number of pixels, got {v!r}")
        cam = _camera(j, int(c["w"]), int(c["h"]), float(c["fx"]), float(c["fy"]), float(c["cx"]), float(c["cy"]))
        if (cam.width, cam.height) != (w, h):
            raise DatasetError(f"{j}: intrinsics are for {cam.width}x{cam.height}, images are {w}x{h}")
        return cam, float(scale), str(j)

    def __len__(self):
        return len(self._color)

    @property
    def has_groundtruth(self):
        return True

    def timestamps(self):
        return np.arange(len(self)) / self.fps

    def groundtruth_poses(self):
        return self._poses.copy()

    def __getitem__(self, i):
        i = self._index(i)
        rgb, d = read_concurrently(lambda: _read_color(self._color[i]), lambda: _read_depth_png(self._depth[i]))
        cam = self.native_camera
        if rgb.shape[:2] != (cam.height, cam.width):
            raise DatasetError(f"{self._color[i]}: size {rgb.shape[1]}x{rgb.shape[0]} differs from the sequence's "
                               f"{cam.width}x{cam.height}")
        if d.shape != rgb.shape[:2]:
            raise DatasetError(f"{self._depth[i]}: size {d.shape[1]}x{d.shape[0]} differs from its colour frame "
                               f"{rgb.shape[1]}x{rgb.shape[0]}")
        depth = (d / self.depth_scale).astype(np.float32)  # 0 stays 0 (invalid)
        return self._finish(Frame(i, i / self.fps, rgb, cam, depth, self._poses[i].copy()))


# ------------------------------------------------------------------------------------------------ ScanNet

class ScanNetSequence(_Base):
    """ScanNet frames as SensReader's ``reader.py --export_color_images --export_depth_images
    --export_poses --export_intrinsics`` writes them: ``color/N.jpg``, ``depth/N.png`` (uint16 mm, 0
    invalid), ``pose/N.txt`` (4x4 camera-to-world), ``intrinsic/intrinsic_color.txt`` and
    ``intrinsic_depth.txt`` (4x4). N is sorted as a number; the timestamp is N / 30 (the format has none).

    ScanNet's colour (1296x968) is bigger than its depth (640x480): frames are delivered at the depth's
    size with the depth intrinsics and the colour resized (INTER_AREA), as NICE-SLAM / MonoGS do. Where
    colour and depth already have one size the colour intrinsics are used. A pose that is all -inf (or
    otherwise all non-finite: ScanNet's frames where tracking failed) is no ground truth: T_world_cam None
    and NaN in ``groundtruth_poses``; ``self.invalid_pose_frames`` lists those N."""

    FPS = 30.0

    def __init__(self, root, resize=None):
        self.root = Path(root)
        for sub in ("color", "depth", "pose"):
            if not (self.root / sub).is_dir():
                raise DatasetError(f"{self.root / sub}: missing (a ScanNet export has color/, depth/, pose/, intrinsic/)")
        color = {}
        for p in (self.root / "color").iterdir():
            m = re.fullmatch(r"(\d+)\.(jpg|jpeg|png)", p.name, re.IGNORECASE)
            if m:
                fid = int(m.group(1))
                if fid in color:
                    raise DatasetError(f"{self.root / 'color'}: frame {fid} has two colour files "
                                       f"({color[fid].name}, {p.name})")
                color[fid] = p
        self._ids = sorted(color)
        if not self._ids:
            raise DatasetError(f"{self.root / 'color'}: no N.jpg colour frames")
        self._color = [color[i] for i in self._ids]
        self._depth = [self.root / "depth" / f"{i}.png" for i in self._ids]
        pose_files = [self.root / "pose" / f"{i}.txt" for i in self._ids]
        for p in (*self._depth, *pose_files):
            if not p.is_file():
                raise DatasetError(f"{p}: missing (every colour frame needs its depth and pose)")
        self._poses, self.invalid_pose_frames = [], []
        for fid, p in zip(self._ids, pose_files):
            T = _matrix_file(p, "camera-to-world pose")
            if not np.any(np.isfinite(T)):  # -inf everywhere: no ground truth for this frame
                self._poses.append(None)
                self.invalid_pose_frames.append(fid)
                continue
            _check_pose(T, str(p))
            self._poses.append(T)
        c = _read_color(self._color[0])
        d = _read_depth_png(self._depth[0])
        self.color_size = (c.shape[1], c.shape[0])
        self.depth_size = (d.shape[1], d.shape[0])
        kfile = self.root / "intrinsic" / ("intrinsic_color.txt" if self.color_size == self.depth_size
                                           else "intrinsic_depth.txt")
        K = _matrix_file(kfile, "intrinsics")
        if not np.all(np.isfinite(K[:3, :3])):
            raise DatasetError(f"{kfile}: non-finite intrinsics")
        cam = _camera(kfile, *self.depth_size, float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]))
        self.intrinsics_source = str(kfile)
        super().__init__(cam, resize)
        self.name = self.root.name

    def __len__(self):
        return len(self._ids)

    @property
    def has_groundtruth(self):
        return any(p is not None for p in self._poses)

    def timestamps(self):
        return np.array(self._ids, float) / self.FPS

    def groundtruth_poses(self):
        return np.array([np.full((4, 4), np.nan) if p is None else p for p in self._poses])

    def __getitem__(self, i):
        import cv2

        i = self._index(i)
        rgb, d = read_concurrently(lambda: _read_color(self._color[i]), lambda: _read_depth_png(self._depth[i]))
        if (rgb.shape[1], rgb.shape[0]) != self.color_size:
            raise DatasetError(f"{self._color[i]}: size {rgb.shape[1]}x{rgb.shape[0]} differs from the first "
                               f"colour frame's {self.color_size[0]}x{self.color_size[1]}")
        if (d.shape[1], d.shape[0]) != self.depth_size:
            raise DatasetError(f"{self._depth[i]}: size {d.shape[1]}x{d.shape[0]} differs from the first "
                               f"depth frame's {self.depth_size[0]}x{self.depth_size[1]}")
        if self.color_size != self.depth_size:
            rgb = cv2.resize(rgb, self.depth_size, interpolation=cv2.INTER_AREA)
        depth = d.astype(np.float32) / 1000.0  # 0 = invalid
        T = None if self._poses[i] is None else self._poses[i].copy()
        return self._finish(Frame(i, self._ids[i] / self.FPS, rgb, self.native_camera, depth, T))


# ------------------------------------------------------------------------------------------------ EuRoC

def _yaml_value(text: str, where: str):
    text = text.strip()
    if text.startswith("!!"):  # an OpenCV-style tag (!!opencv-matrix): the mapping that follows is what counts
        text = text.split(None, 1)[1] if " " in text else ""
    if text.startswith("["):
        if not text.endswith("]"):
            raise DatasetError(f"{where}: unterminated list {text[:60]!r}")
        items = [s.strip() for s in text[1:-1].split(",")]
        return [_yaml_value(s, where) for s in items if s]
    if len(text) >= 2 and text[0] == text[-1] and text[0] in "'\"":
        return text[1:-1]
    if re.fullmatch(r"[-+]?\d+", text):
        return int(text)
    if re.fullmatch(_NUM, text) or text.lower() in ("nan", ".nan", "inf", ".inf", "-inf", "-.inf"):
        return float(text.replace(".inf", "inf").replace(".nan", "nan"))
    return text


def read_sensor_yaml(path) -> tuple[dict, dict]:
    """The keys of an ASL ``sensor.yaml`` (EuRoC): ``key: value`` lines, flow lists ``[a, b, ...]``
    (which may run over several lines), one level of nested mapping (``T_BS:`` + indented ``cols``,
    ``rows``, ``data``), ``#`` comments. Returns (values, line number of each key). Not a general YAML
    parser: PyYAML is not a dependency of this project, and these files need no more."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: missing (the camera's calibration)")
    lines = _text(path).splitlines()
    out, where, parent = {}, {}, None

    def clean(s):
        return re.sub(r"(^|\s)#.*$", "", s).rstrip()

    k = 0
    while k < len(lines):
        lineno, line = k + 1, clean(lines[k])
        k += 1
        if not line.strip() or line.lstrip().startswith(("%", "---")):
            continue
        m = re.fullmatch(r"(\s*)([A-Za-z_][\w-]*)\s*:(?:\s+(.*))?", line)
        if not m:
            raise DatasetError(f"{path}:{lineno}: cannot read {lines[lineno - 1].strip()[:80]!r} (expected 'key: value')")
        indent, key, val = len(m.group(1)), m.group(2), (m.group(3) or "").strip()
        if val.startswith("["):
            while "]" not in val:
                if k >= len(lines):
                    raise DatasetError(f"{path}:{lineno}: the list of {key!r} is not closed with ']'")
                val += " " + clean(lines[k]).strip()
                k += 1
        value = _yaml_value(val, f"{path}:{lineno}")
        if indent == 0:
            if value == "":
                out[key], parent = {}, key
            else:
                out[key], parent = value, None
            where[key] = lineno
        elif parent is None:
            raise DatasetError(f"{path}:{lineno}: indented {key!r} does not belong to a key")
        else:
            out[parent][key] = value
            where[f"{parent}.{key}"] = lineno
    return out, where


def _numbers(values: dict, where: dict, key: str, n, path: Path) -> list[float]:
    """``values[key]`` as a list of ``n`` (an int or a tuple of allowed counts) finite numbers."""
    v = values
    for part in key.split("."):
        v = v.get(part) if isinstance(v, dict) else None
    at = f"{path}:{where[key]}" if key in where else str(path)
    if v is None:
        raise DatasetError(f"{at}: no {key!r}")
    counts = (n,) if isinstance(n, int) else n
    if (not isinstance(v, list) or len(v) not in counts
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(x) for x in v)):
        raise DatasetError(f"{at}: {key!r} must be a list of {' or '.join(map(str, counts))} finite numbers, got {repr(v)[:80]}")
    return [float(x) for x in v]


def _csv_rows(path: Path, min_cols: int, what: str):
    """(line number, fields) of every data line of an ASL csv; the first field an integer nanosecond
    timestamp."""
    rows = []
    for k, line in enumerate(_text(path).splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = [p.strip() for p in line.split(",")]
        if len(parts) < min_cols:
            raise DatasetError(f"{path}:{k}: expected {what}, found {len(parts)} fields")
        if not re.fullmatch(r"\d+", parts[0]):
            raise DatasetError(f"{path}:{k}: the timestamp {parts[0][:30]!r} is not a whole number of nanoseconds")
        rows.append((k, parts))
    return rows


def _ns_to_s(ns: np.ndarray) -> np.ndarray:
    ns = np.asarray(ns, np.int64)
    return (ns // 10**9).astype(np.float64) + (ns % 10**9).astype(np.float64) * 1e-9


class EuRoCSequence(_Base):
    """EuRoC MAV in the ASL folder format; ``root`` is the ``mav0`` folder or the folder holding it.

    ``cam0/data.csv`` (``#timestamp [ns],filename``) lists ``cam0/data/<ns>.png`` (greyscale, delivered as
    3 equal channels, no depth); ``cam0/sensor.yaml`` gives ``resolution``, ``intrinsics: [fu, fv, cu, cv]``,
    ``distortion_model: radial-tangential`` with ``distortion_coefficients: [k1, k2, p1, p2]`` and ``T_BS``
    (body-from-sensor, row-major 4x4). Frames are undistorted to the pinhole (``self.distortion`` records
    the coefficients; ``undistort=False`` keeps the raw frames). ``camera="cam1"`` reads the other camera.

    Ground truth: ``state_groundtruth_estimate0/data.csv`` (ns, p_RS_R xyz, q_RS w x y z, ...): the body
    (IMU) in the world; T_world_cam = T_world_body @ T_BS. It is at 200 Hz, not at the image times: the body
    pose is interpolated linearly in position and by slerp in rotation between the samples either side; an
    image before the first or after the last sample, or in a gap between samples longer than
    ``max_gap_s``, has no pose (None; NaN in ``groundtruth_poses``). ``leica0/data.csv`` is a position
    only (no orientation) and is not used (``self.groundtruth_note`` says so). Timestamps: seconds since
    the epoch (ns * 1e-9, float64)."""

    distortion = None
    _undistort = None
    groundtruth_note = None

    def __init__(self, root, resize=None, undistort: bool = True, camera: str = "cam0", max_gap_s: float = 0.1):
        self.root = Path(root)
        mav0 = self.root / "mav0" if (self.root / "mav0" / camera / "data.csv").is_file() else self.root
        self.mav0 = mav0
        cam_dir = mav0 / camera
        csv = cam_dir / "data.csv"
        if not csv.is_file():
            raise DatasetError(f"{csv}: missing (a EuRoC sequence has mav0/{camera}/data.csv)")
        ns, files, seen = [], [], {}
        for k, parts in _csv_rows(csv, 2, "'timestamp [ns],filename'"):
            t = int(parts[0])
            if t in seen:
                raise DatasetError(f"{csv}:{k}: timestamp {t} repeats line {seen[t]}")
            seen[t] = k
            p = cam_dir / "data" / parts[1]
            if not p.is_file():
                raise DatasetError(f"{p}: missing (listed at {csv}:{k})")
            ns.append(t)
            files.append(p)
        if not files:
            raise DatasetError(f"{csv}: lists no images")
        order = np.argsort(np.array(ns, np.int64), kind="stable")
        self._ns = np.array(ns, np.int64)[order]
        self._images = [files[j] for j in order]
        cam, T_BS, coeffs = self._calibration(cam_dir / "sensor.yaml")
        self.T_BS = T_BS
        first = _read_color(self._images[0])
        if (first.shape[1], first.shape[0]) != (cam.width, cam.height):
            raise DatasetError(f"{cam_dir / 'sensor.yaml'}: resolution {cam.width}x{cam.height}, but "
                               f"{self._images[0]} is {first.shape[1]}x{first.shape[0]}")
        self.distortion = {"model": "radial-tangential (opencv k1 k2 p1 p2)", "coeffs": list(coeffs),
                           "source": str(cam_dir / "sensor.yaml"), "undistorted": bool(undistort)}
        if undistort and any(coeffs):
            self._undistort = _Undistorter(cam, coeffs)
        super().__init__(cam, resize)
        self._poses = self._groundtruth(mav0, float(max_gap_s))
        self.name = (self.root.parent.name if self.root.name == "mav0" else self.root.name) or "euroc"

    @staticmethod
    def _calibration(path: Path):
        v, where = read_sensor_yaml(path)
        model = v.get("camera_model", "pinhole")
        if model != "pinhole":
            raise DatasetError(f"{path}:{where.get('camera_model', 0)}: camera_model {model!r} is not supported "
                               f"(pinhole only)")
        dmodel = v.get("distortion_model", "radial-tangential")
        if dmodel not in ("radial-tangential", "radtan", "plumb_bob"):
            raise DatasetError(f"{path}:{where.get('distortion_model', 0)}: distortion_model {dmodel!r} is not "
                               f"supported (radial-tangential only)")
        fu, fv, cu, cv = _numbers(v, where, "intrinsics", 4, path)
        res = _numbers(v, where, "resolution", 2, path)
        if not all(r == int(r) and r > 0 for r in res):
            raise DatasetError(f"{path}:{where['resolution']}: resolution must be two positive whole numbers, got {res}")
        coeffs = _numbers(v, where, "distortion_coefficients", (4, 5), path) if "distortion_coefficients" in v \
            else [0.0, 0.0, 0.0, 0.0]
        cam = _camera(f"{path}:{where['intrinsics']}", int(res[0]), int(res[1]), fu, fv, cu, cv)
        if "T_BS" not in v:
            raise DatasetError(f"{path}: no 'T_BS' (the camera's pose in the body frame)")
        if not isinstance(v["T_BS"], dict):
            raise DatasetError(f"{path}:{where['T_BS']}: 'T_BS' must have cols, rows and data")
        for rc in ("rows", "cols"):
            if v["T_BS"].get(rc, 4) != 4:
                raise DatasetError(f"{path}:{where.get('T_BS.' + rc)}: T_BS {rc} is {v['T_BS'][rc]!r}, not 4")
        T_BS = np.array(_numbers(v, where, "T_BS.data", 16, path)).reshape(4, 4)
        _check_pose(T_BS, f"{path}:{where.get('T_BS.data', where['T_BS'])} (T_BS)")
        return cam, T_BS, coeffs

    def _groundtruth(self, mav0: Path, max_gap_s: float):
        from scipy.spatial.transform import Rotation

        n = len(self._images)
        gt = mav0 / "state_groundtruth_estimate0" / "data.csv"
        if not gt.is_file():
            self.groundtruth_note = (f"no {gt}" + ("; leica0/data.csv is a position only (no orientation) and is "
                                                    "not used" if (mav0 / "leica0" / "data.csv").is_file() else ""))
            return None
        rows = _csv_rows(gt, 8, "'timestamp, p_RS_R x y z, q_RS w x y z, ...' (8 or more fields)")
        if not rows:
            raise DatasetError(f"{gt}: no ground-truth samples")
        t, p, q, lines = [], [], [], []
        for k, parts in rows:
            try:
                vals = [float(x) for x in parts[1:8]]
            except ValueError:
                raise DatasetError(f"{gt}:{k}: not a number in the pose fields {','.join(parts[1:8])[:80]!r}") from None
            if not np.all(np.isfinite(vals)):
                raise DatasetError(f"{gt}:{k}: non-finite value")
            qn = np.linalg.norm(vals[3:7])
            if abs(qn - 1.0) > 1e-2:
                raise DatasetError(f"{gt}:{k}: quaternion (q_RS w x y z) has norm {qn:.6g}, not 1")
            t.append(int(parts[0]))
            p.append(vals[:3])
            q.append(np.array(vals[3:7]) / qn)
            lines.append(k)
        t = np.array(t, np.int64)
        order = np.argsort(t, kind="stable")
        t, p, q, lines = t[order], np.array(p)[order], np.array(q)[order], np.array(lines)[order]
        rep = np.flatnonzero(np.diff(t) == 0)
        if len(rep):
            raise DatasetError(f"{gt}:{lines[rep[0] + 1]}: timestamp {t[rep[0]]} repeats line {lines[rep[0]]}")
        rot = Rotation.from_quat(q[:, [1, 2, 3, 0]])  # scipy: x y z w
        poses = [None] * n
        hi = np.searchsorted(t, self._ns, side="left")  # t[hi - 1] < ns <= t[hi]
        for i, (ns, j) in enumerate(zip(self._ns, hi)):
            if j == len(t) or (j == 0 and ns != t[0]):
                continue  # outside the ground truth's time span
            if t[j] == ns:
                R, pos = rot[j].as_matrix(), p[j]
            else:
                a, b = j - 1, j
                if (t[b] - t[a]) * 1e-9 > max_gap_s:
                    continue
                f = float(ns - t[a]) / float(t[b] - t[a])
                rel = (rot[a].inv() * rot[b]).as_rotvec()
                R = (rot[a] * Rotation.from_rotvec(rel * f)).as_matrix()
                pos = (1.0 - f) * p[a] + f * p[b]
            T_wb = np.eye(4)
            T_wb[:3, :3], T_wb[:3, 3] = R, pos
            poses[i] = T_wb @ self.T_BS
        if not any(P is not None for P in poses):
            self.groundtruth_note = f"{gt}: no image lies within the ground truth's time span"
        return poses

    def __len__(self):
        return len(self._images)

    @property
    def has_groundtruth(self):
        return self._poses is not None and any(P is not None for P in self._poses)

    def timestamps(self):
        return _ns_to_s(self._ns)

    def groundtruth_poses(self):
        if self._poses is None:
            raise DatasetError(f"{self.mav0}: no ground-truth poses ({self.groundtruth_note})")
        return np.array([np.full((4, 4), np.nan) if P is None else P for P in self._poses])

    def __getitem__(self, i):
        i = self._index(i)
        img = _read_color(self._images[i])
        cam = self.native_camera
        if img.shape[:2] != (cam.height, cam.width):
            raise DatasetError(f"{self._images[i]}: size {img.shape[1]}x{img.shape[0]} differs from sensor.yaml's "
                               f"resolution {cam.width}x{cam.height}")
        if self._undistort is not None:
            img = self._undistort.color(img)
        T = None if self._poses is None or self._poses[i] is None else self._poses[i].copy()
        return self._finish(Frame(i, float(_ns_to_s(self._ns[i:i + 1])[0]), img, cam, None, T))
