"""Readers for public RGB-D / monocular datasets behind the ``Sequence`` interface.

* ``TUMSequence``: rgb.txt / depth.txt / groundtruth.txt with timestamp association (as TUM's
  associate.py: greedy, nearest first, within ``max_dt``); depth PNG / 5000.
* ``SevenScenesSequence``: frame-XXXXXX.color.png (or .color.jpg) / .depth.png (mm; 0 and 65535 invalid) / .pose.txt
  (camera-to-world 4x4), intrinsics from camera-intrinsics.txt (3x3 K) or 585 / 320 / 240.
* ``KITTISequence``: image_2 (or image_0) folder, calib.txt (P2 / P0), optional poses file
  (12 numbers per line, camera-to-world) and times.txt.
* ``ImageFolderSequence``: a folder of images plus intrinsics.json (or intrinsics.txt: fx fy cx cy);
  no ground truth: what a user's own video becomes.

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
from slam_core.io.images import read_color, read_png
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
        rgb = _read_color(self.root / self._rgb[i])
        depth = None
        if rgb.shape[:2] != (self.native_camera.height, self.native_camera.width):
            raise DatasetError(f"{self.root / self._rgb[i]}: size {rgb.shape[1]}x{rgb.shape[0]} differs from the sequence")
        if self._depth[i] is not None:
            d = _read_depth_png(self.root / self._depth[i])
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
        rgb = _read_color(self._color[fid])
        d = _read_depth_png(self.folder / f"frame-{fid:06d}.depth.png")
        if rgb.shape[:2] != (self.native_camera.height, self.native_camera.width) or d.shape != rgb.shape[:2]:
            raise DatasetError(f"{self.folder / f'frame-{fid:06d}'}: colour {rgb.shape[1]}x{rgb.shape[0]} / depth "
                               f"{d.shape[1]}x{d.shape[0]} differ from the sequence's "
                               f"{self.native_camera.width}x{self.native_camera.height}")
        depth = np.where((d == 0) | (d == 65535), 0, d).astype(np.float32) / 1000.0
        return self._finish(Frame(i, fid / self.FPS, rgb, self.native_camera, depth, self._pose(i)))


def read_kitti_poses(path) -> np.ndarray:
    """KITTI poses: 12 numbers per line (the top 3x4 of camera-to-world), every value finite and the
    3x3 block a rotation (orthonormal within 1e-2, determinant +1)."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: KITTI poses file not found")
    rows = []
    for k, line in enumerate(_text(path).splitlines(), 1):
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        if len(parts) != 12:
            raise DatasetError(f"{path}:{k}: KITTI poses need 12 numbers per line, found {len(parts)}")
        try:
            v = np.array([float(x) for x in parts])
        except ValueError:
            raise DatasetError(f"{path}:{k}: not a number in {line[:80]!r}") from None
        if not np.all(np.isfinite(v)):
            raise DatasetError(f"{path}:{k}: non-finite value")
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
        pose_file = Path(poses) if poses else next((p for p in (self.root / "poses.txt",) if p.is_file()), None)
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
