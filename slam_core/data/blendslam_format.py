"""Reader for the blendslam sequence format (docs/dataset-format.md), importable without bpy."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from slam_core.camera import PinholeCamera
from slam_core.data.sequence import Frame, Sequence
from slam_core.errors import DatasetError, FormatError
from slam_core.io.exr import read_exr
from slam_core.io.images import read_png
from slam_core.io.ply import read_ply
from slam_core.io.tum import read_tum

FORMAT_NAME = "blendslam-sequence"
FORMAT_VERSION = 1

#: Per-frame files: folder -> (suffix, what it holds). ``depth_png`` exists for indoor scenes only.
FRAME_FILES = {
    "rgb": ".png",
    "depth": ".exr",
    "normal": ".exr",
    "instance": ".png",
    "class": ".png",
    "depth_png": ".png",
}


def frame_stem(i: int) -> str:
    return f"{i:06d}"


def frame_path(root, folder: str, i: int) -> Path:
    return Path(root) / folder / (frame_stem(i) + FRAME_FILES[folder])


def _load_json(path: Path) -> dict:
    if not path.is_file():
        raise DatasetError(f"{path}: missing")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise DatasetError(f"{path}: not valid JSON ({e.msg}, line {e.lineno})") from None


class BlendslamSequence(Sequence):
    """A sequence written by ``blendslam generate``.

    ``require_complete``: refuse a sequence whose generation was interrupted (its ``meta.json`` says
    ``complete: false``); with False, the frames finished so far are readable.
    """

    def __init__(self, root, require_complete: bool = True):
        self.root = Path(root)
        if not self.root.is_dir():
            raise DatasetError(f"{self.root}: sequence folder not found")
        self.meta = _load_json(self.root / "meta.json")
        if self.meta.get("format") != FORMAT_NAME:
            raise DatasetError(f"{self.root / 'meta.json'}: not a blendslam sequence (format={self.meta.get('format')!r})")
        if int(self.meta.get("format_version", -1)) > FORMAT_VERSION:
            raise DatasetError(f"{self.root}: format version {self.meta['format_version']} is newer than this reader")
        done, total = int(self.meta.get("frames_done", 0)), int(self.meta.get("frames_total", 0))
        if require_complete and not self.meta.get("complete", False):
            raise DatasetError(
                f"{self.root}: sequence incomplete ({done}/{total} frames); finish it with "
                f"'blendslam generate ... --resume'"
            )
        self.name = self.root.name
        try:
            self.camera = PinholeCamera.from_dict(_load_json(self.root / "intrinsics.json"),
                                                  source=str(self.root / "intrinsics.json"))
        except FormatError as e:
            raise DatasetError(str(e)) from None
        classes = _load_json(self.root / "classes.json")
        self.class_names = {int(k): v for k, v in classes.get("classes", {}).items()}
        self.instances = {int(k): v for k, v in classes.get("instances", {}).items()}
        try:
            stamps, poses = read_tum(self.root / "groundtruth.txt")
        except FormatError as e:
            raise DatasetError(str(e)) from None
        if len(stamps) < done:
            raise DatasetError(f"{self.root / 'groundtruth.txt'}: {len(stamps)} poses for {done} frames")
        self._stamps, self._poses = stamps[:done], poses[:done]
        self._n = done
        self.kind = self.meta.get("kind", "unknown")

    def __len__(self) -> int:
        return self._n

    @property
    def has_groundtruth(self) -> bool:
        return True

    def timestamps(self) -> np.ndarray:
        return self._stamps.copy()

    def groundtruth_poses(self) -> np.ndarray:
        return self._poses.copy()

    def path(self, folder: str, i: int) -> Path:
        return frame_path(self.root, folder, i)

    def _read(self, folder: str, i: int, reader):
        p = self.path(folder, i)
        try:
            return reader(p)
        except FormatError as e:
            raise DatasetError(str(e)) from None

    def __getitem__(self, i: int) -> Frame:
        if not -self._n <= i < self._n:
            raise IndexError(f"frame {i} out of range (sequence has {self._n})")
        i %= self._n
        rgb = self._read("rgb", i, lambda p: read_png(p, np.uint8))
        depth = self._read("depth", i, lambda p: read_exr(p, "Z"))
        normal = self._read("normal", i, lambda p: read_exr(p, "N"))
        inst = self._read("instance", i, lambda p: read_png(p, np.uint16))
        cls = self._read("class", i, lambda p: read_png(p, np.uint16))
        shape = (self.camera.height, self.camera.width)
        for name, arr in (("rgb", rgb), ("depth", depth), ("normal", normal), ("instance", inst), ("class", cls)):
            if arr.shape[:2] != shape:
                raise DatasetError(f"{self.path(name, i)}: size {arr.shape[1]}x{arr.shape[0]} != intrinsics {shape[1]}x{shape[0]}")
        if not np.all(np.isfinite(depth)):
            raise DatasetError(f"{self.path('depth', i)}: non-finite depth values")
        return Frame(index=i, timestamp=float(self._stamps[i]), rgb=rgb, camera=self.camera, depth=depth,
                     T_world_cam=self._poses[i].copy(), normal=normal, instance=inst, class_id=cls)

    def scene_points(self) -> np.ndarray:
        """The true surface samples: structured array with x y z nx ny nz red green blue instance class."""
        try:
            return read_ply(self.root / "scene_points.ply")
        except FormatError as e:
            raise DatasetError(str(e)) from None


def open_sequence(root, require_complete: bool = True, resize=None, kind: str = "auto") -> Sequence:
    """Open a sequence folder of any supported kind (detected from its files unless ``kind`` says)."""
    from slam_core.data import readers as R

    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root}: sequence folder not found")
    if kind == "auto":
        if (root / "meta.json").is_file():
            kind = "blendslam"
        elif (root / "rgb.txt").is_file():
            kind = "tum"
        elif any(root.glob("frame-*.color.png")) or any(root.glob("rgbd-frames/frame-*.color.png")):
            kind = "7scenes"
        elif (root / "calib.txt").is_file():
            kind = "kitti"
        else:
            kind = "folder"
    if kind == "blendslam":
        if resize:
            raise DatasetError("resizing a generated sequence is not supported; generate it at the size you need")
        return BlendslamSequence(root, require_complete=require_complete)
    readers = {"tum": R.TUMSequence, "7scenes": R.SevenScenesSequence, "kitti": R.KITTISequence,
               "folder": R.ImageFolderSequence}
    if kind not in readers:
        raise DatasetError(f"unknown dataset kind {kind!r} (blendslam, tum, 7scenes, kitti, folder)")
    return readers[kind](root, resize=resize)
