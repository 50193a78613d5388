"""Reader for the blendslam sequence format (docs/dataset-format.md), importable without bpy."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from slam_core.camera import PinholeCamera
from slam_core.data.sequence import Frame, Sequence
from slam_core.errors import DatasetError, FormatError
from slam_core.io.exr import read_depth_exr, read_normal_exr
from slam_core.io.images import read_color, read_concurrently, read_label_image, read_mask_image
from slam_core.io.ply import read_ply
from slam_core.io.tum import read_json_file, read_tum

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
    "dynamic": ".png",   # generate --dynamic only: 255 where a moving object is seen
}


def frame_stem(i: int) -> str:
    return f"{i:06d}"


def frame_path(root, folder: str, i: int) -> Path:
    return Path(root) / folder / (frame_stem(i) + FRAME_FILES[folder])


def _load_json(path: Path) -> dict:
    """A JSON object from ``path``; missing, unreadable, not JSON or not an object: DatasetError."""
    if not path.is_file():
        raise DatasetError(f"{path}: missing")
    return read_json_file(path, DatasetError)


def _count(meta: dict, key: str, where: Path) -> int:
    v = meta.get(key)
    if isinstance(v, bool) or not isinstance(v, int) or v < 0:
        raise DatasetError(f"{where}: {key!r} must be a whole number >= 0, got {v!r}")
    return v


def _id_table(d, key: str, where: Path) -> dict:
    """``{"0": value, ...}`` -> {0: value}; keys must be integers 0..65535 (the labels are uint16)."""
    table = d.get(key)
    if not isinstance(table, dict) or not table:
        raise DatasetError(f"{where}: {key!r} must be a non-empty object of id -> entry")
    out = {}
    for k, v in table.items():
        try:
            i = int(k)
        except ValueError:
            raise DatasetError(f"{where}: {key} id {k!r} is not an integer") from None
        if not 0 <= i <= 65535:
            raise DatasetError(f"{where}: {key} id {i} is outside 0..65535")
        out[i] = v
    return out


def _lookup(ids) -> np.ndarray:
    lut = np.zeros(max(ids) + 1, bool)
    lut[list(ids)] = True
    return lut


def check_labels(arr: np.ndarray, lut: np.ndarray, path, what: str) -> None:
    """Every id of ``arr`` must be in the table ``lut`` (bool per id); else a DatasetError naming one."""
    top = int(arr.max()) if arr.size else 0
    ok = top < len(lut) and bool(lut[arr].all())
    if not ok:
        vals = np.unique(arr)
        bad = [int(v) for v in vals if v >= len(lut) or not lut[v]]
        raise DatasetError(f"{path}: {what} id {bad[0]} is not in classes.json"
                           + (f" ({len(bad)} unknown ids)" if len(bad) > 1 else ""))


def check_depth(depth: np.ndarray, path) -> None:
    """Metric depth: finite and >= 0 (0 = invalid); anything else is a DatasetError naming the file."""
    fin = np.isfinite(depth)
    if not fin.all():
        raise DatasetError(f"{path}: {int((~fin).sum())} pixel(s) with NaN or inf depth (the invalid marker is 0)")
    if depth.size and float(depth.min()) < 0:
        raise DatasetError(f"{path}: {int((depth < 0).sum())} pixel(s) with negative depth (min {float(depth.min()):.4g} m)")


class BlendslamSequence(Sequence):
    """A sequence written by ``blendslam generate``.

    ``require_complete``: refuse a sequence whose generation was interrupted (its ``meta.json`` says
    ``complete: false``); with False, the frames finished so far are readable.

    Every field is checked where it is read (docs/dataset-format.md, "What the readers check"); a
    violation is a one-line DatasetError naming the file.
    """

    distortion = None  # {"model", "coeffs", "undistorted"} for a sequence generated with --distortion

    def __init__(self, root, require_complete: bool = True, undistort: bool = True):
        self.root = Path(root)
        if not self.root.is_dir():
            raise DatasetError(f"{self.root}: sequence folder not found")
        meta_p = self.root / "meta.json"
        self.meta = _load_json(meta_p)
        if self.meta.get("format") != FORMAT_NAME:
            raise DatasetError(f"{meta_p}: not a blendslam sequence (format={self.meta.get('format')!r})")
        version = self.meta.get("format_version")
        if isinstance(version, bool) or not isinstance(version, int) or version < 1:
            raise DatasetError(f"{meta_p}: format_version must be a whole number >= 1, got {version!r}")
        if version > FORMAT_VERSION:
            raise DatasetError(f"{self.root}: format version {version} is newer than this reader")
        done, total = _count(self.meta, "frames_done", meta_p), _count(self.meta, "frames_total", meta_p)
        complete = self.meta.get("complete", False)
        if not isinstance(complete, bool):
            raise DatasetError(f"{meta_p}: 'complete' must be true or false, got {complete!r}")
        if done > total or (complete and done != total):
            raise DatasetError(f"{meta_p}: frames_done {done} does not fit frames_total {total} (complete={complete})")
        if not isinstance(self.meta.get("params", {}), dict):
            raise DatasetError(f"{meta_p}: 'params' must be an object")
        self.kind = self.meta.get("kind", "unknown")
        if self.kind not in ("indoor", "outdoor", "unknown"):
            raise DatasetError(f"{meta_p}: unknown kind {self.kind!r} (indoor, outdoor)")
        if require_complete and not complete:
            raise DatasetError(
                f"{self.root}: sequence incomplete ({done}/{total} frames); finish it with "
                f"'blendslam generate ... --resume'"
            )
        if done == 0:
            raise DatasetError(f"{meta_p}: the sequence has no finished frames")
        self.name = self.root.name
        intr_p = self.root / "intrinsics.json"
        intr = _load_json(intr_p)
        try:
            self.camera = PinholeCamera.from_dict(intr, source=str(intr_p))
        except FormatError as e:
            raise DatasetError(str(e)) from None
        self._undistort = None
        if intr.get("model", "pinhole") not in ("pinhole", "radial-tangential"):
            raise DatasetError(f"{intr_p}: camera model {intr.get('model')!r} is not pinhole or radial-tangential")
        if intr.get("model") == "radial-tangential":  # generate --distortion: frames in the distorted geometry
            coeffs = intr.get("distortion_coeffs")
            if not (isinstance(coeffs, list) and 4 <= len(coeffs) <= 5 and all(
                    isinstance(c, (int, float)) and not isinstance(c, bool) and np.isfinite(c) for c in coeffs)):
                raise DatasetError(f"{intr_p}: distortion_coeffs must be 4 or 5 finite numbers (k1 k2 p1 p2 [k3]), "
                                   f"got {coeffs!r}")
            self.distortion = {"model": "radial-tangential", "coeffs": [float(c) for c in coeffs],
                               "undistorted": bool(undistort)}
            if undistort:  # every image remapped to the pinhole K, so the systems (pinhole) see true geometry
                from slam_core.data.readers import _Undistorter

                self._undistort = _Undistorter(self.camera, coeffs)
        cls_p = self.root / "classes.json"
        classes = _load_json(cls_p)
        self.class_names = _id_table(classes, "classes", cls_p)
        bad = next((k for k, v in self.class_names.items() if not isinstance(v, str) or not v), None)
        if bad is not None:
            raise DatasetError(f"{cls_p}: class {bad} needs a name, got {self.class_names[bad]!r}")
        self.instances = _id_table(classes, "instances", cls_p)
        for k, v in self.instances.items():
            cid = v.get("class_id") if isinstance(v, dict) else None
            if isinstance(cid, bool) or not isinstance(cid, int) or cid not in self.class_names:
                raise DatasetError(f"{cls_p}: instance {k} has class_id {cid!r}, not a class of the table")
        self._class_lut, self._instance_lut = _lookup(self.class_names), _lookup(self.instances)
        try:
            stamps, poses = read_tum(self.root / "groundtruth.txt", unique_stamps=True)
        except FormatError as e:
            raise DatasetError(str(e)) from None
        if len(stamps) < done:
            raise DatasetError(f"{self.root / 'groundtruth.txt'}: {len(stamps)} poses for {done} frames")
        if done > 1 and not np.all(np.diff(stamps[:done]) > 0):
            raise DatasetError(f"{self.root / 'groundtruth.txt'}: timestamps are not increasing")
        self._stamps, self._poses = stamps[:done], poses[:done]
        self._n = done
        self.movers = self._read_movers(done)

    def _read_movers(self, done: int) -> dict:
        """generate --dynamic: {instance id: T_world_obj [N, 4, 4]} from meta.json's ``dynamic`` and objects/;
        {} for a static scene. Every mover must be a dynamic instance of classes.json with a pose per frame."""
        dyn = self.meta.get("dynamic")
        if dyn is None:
            return {}
        meta_p = self.root / "meta.json"
        objs = dyn.get("objects") if isinstance(dyn, dict) else None
        if not isinstance(objs, list) or not objs:
            raise DatasetError(f"{meta_p}: 'dynamic' must list its moving objects")
        out = {}
        for o in objs:
            iid, rel = (o.get("instance"), o.get("poses")) if isinstance(o, dict) else (None, None)
            if isinstance(iid, bool) or not isinstance(iid, int) or not isinstance(self.instances.get(iid), dict) \
                    or not self.instances[iid].get("dynamic"):
                raise DatasetError(f"{meta_p}: moving object {o!r} is not a dynamic instance of classes.json")
            try:
                st, T = read_tum(self.root / str(rel), unique_stamps=True)
            except FormatError as e:
                raise DatasetError(str(e)) from None
            if len(st) < done or not np.allclose(st[:done], self._stamps, atol=1e-6):
                raise DatasetError(f"{self.root / str(rel)}: {len(st)} poses that do not match the {done} frames' "
                                   f"timestamps")
            out[iid] = T[:done]
        return out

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
        rgb, depth, normal, inst, cls = read_concurrently(  # grey rgb frames repeated into 3 channels, alpha dropped
            *(lambda name=name, reader=reader: self._read(name, i, reader) for name, reader in (
                ("rgb", read_color), ("depth", read_depth_exr), ("normal", read_normal_exr), ("instance", read_label_image),
                ("class", read_label_image))))
        if self._undistort is not None:  # colour bilinear; depth, normals, labels nearest (never mixed)
            u = self._undistort
            rgb, depth, normal, inst, cls = u.color(rgb), u.depth(depth), u.depth(normal), u.depth(inst), u.depth(cls)
        shape = (self.camera.height, self.camera.width)
        for name, arr, nd in (("rgb", rgb, 3), ("depth", depth, 2), ("normal", normal, 3), ("instance", inst, 2),
                              ("class", cls, 2)):
            if arr.shape[:2] != shape:
                raise DatasetError(f"{self.path(name, i)}: size {arr.shape[1]}x{arr.shape[0]} != intrinsics {shape[1]}x{shape[0]}")
            if arr.ndim != nd or (nd == 3 and arr.shape[2] != 3):
                raise DatasetError(f"{self.path(name, i)}: expected {'3 channels' if nd == 3 else 'one channel'}, "
                                   f"found shape {arr.shape}")
        check_depth(depth, self.path("depth", i))
        if not np.all(np.isfinite(normal)):
            raise DatasetError(f"{self.path('normal', i)}: non-finite normals")
        if float(np.einsum("...i,...i->...", normal, normal).max()) > 1.0 + 1e-2:
            raise DatasetError(f"{self.path('normal', i)}: normals longer than 1")
        check_labels(inst, self._instance_lut, self.path("instance", i), "instance")
        check_labels(cls, self._class_lut, self.path("class", i), "class")
        extras = {}
        if self.movers:  # the dynamic mask (True where a moving object is seen) and the objects' poses
            dyn = self._read("dynamic", i, read_mask_image)
            if self._undistort is not None:
                dyn = self._undistort.depth(dyn)
            if dyn.shape != shape:
                raise DatasetError(f"{self.path('dynamic', i)}: size {dyn.shape[1]}x{dyn.shape[0]} != intrinsics "
                                   f"{shape[1]}x{shape[0]}")
            extras["dynamic"] = dyn > 0
            extras["object_poses"] = {k: T[i].copy() for k, T in self.movers.items()}
        return Frame(index=i, timestamp=float(self._stamps[i]), rgb=rgb, camera=self.camera, depth=depth,
                     T_world_cam=self._poses[i].copy(), normal=normal, instance=inst, class_id=cls, extras=extras)

    def dynamic_points(self) -> np.ndarray | None:
        """The moving objects' surfaces (dynamic_points.ply: each point in its object's own frame, with its
        instance id), or None for a static scene."""
        if not self.movers:
            return None
        p = self.root / "dynamic_points.ply"
        try:
            return read_ply(p)
        except FormatError as e:
            raise DatasetError(str(e)) from None

    def scene_points(self) -> np.ndarray:
        """The true surface samples: structured array with x y z nx ny nz red green blue instance class
        (positions and normals finite, classes in classes.json)."""
        p = self.root / "scene_points.ply"
        try:
            sp = read_ply(p)
        except FormatError as e:
            raise DatasetError(str(e)) from None
        need = ("x", "y", "z", "nx", "ny", "nz", "red", "green", "blue", "instance", "class")
        missing = [k for k in need if k not in (sp.dtype.names or ())]
        if missing:
            raise DatasetError(f"{p}: vertex lacks {', '.join(missing)}")
        for k in ("x", "y", "z", "nx", "ny", "nz"):
            if sp.dtype[k].kind == "f" and not np.all(np.isfinite(sp[k])):
                raise DatasetError(f"{p}: non-finite {k} values")
        cls = sp["class"]
        if cls.dtype.kind not in "ui" or (cls.size and int(cls.min()) < 0):
            raise DatasetError(f"{p}: class ids must be non-negative integers")
        check_labels(cls.astype(np.int64), self._class_lut, p, "class")
        return sp


def looks_like_blendslam(root: Path) -> list[str]:
    """The files only a generated sequence has, of those a folder holds (without meta.json it is
    probably a damaged or half-copied one)."""
    marks = ["classes.json", "scene_points.ply", "normal", "instance", "class", "depth_png"]
    return [m for m in marks if (root / m).exists()]


def open_sequence(root, require_complete: bool = True, resize=None, kind: str = "auto") -> Sequence:
    """Open a sequence folder of any supported kind (detected from its files unless ``kind`` says)."""
    from slam_core.data import readers as R

    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root}: sequence folder not found")
    if kind == "auto":
        if (root / "meta.json").is_file():
            kind = "blendslam"
        elif len(marks := looks_like_blendslam(root)) >= 2:
            raise DatasetError(f"{root / 'meta.json'}: missing; the folder has a blendslam sequence's "
                               f"{', '.join(marks)} but no meta.json (an unfinished copy?)")
        elif (root / "rgb.txt").is_file():
            kind = "tum"
        elif any(p.suffix.lower() in (".png", ".jpg", ".jpeg") for g in ("frame-*.color.*", "rgbd-frames/frame-*.color.*")
                 for p in root.glob(g)):
            kind = "7scenes"
        elif (root / "calib.txt").is_file():
            kind = "kitti"
        elif (root / "traj.txt").is_file() and any((root / "results").glob("frame*.jpg")):
            kind = "replica"
        elif all((root / d).is_dir() for d in ("color", "depth", "pose")):
            kind = "scannet"
        elif (root / "mav0" / "cam0" / "data.csv").is_file() or (
                (root / "cam0" / "data.csv").is_file() and (root / "cam0" / "sensor.yaml").is_file()):
            kind = "euroc"
        elif (root / "transforms.json").is_file():
            kind = "nerfstudio"
        elif any((d / f).is_file() for d in (root / "sparse" / "0", root / "sparse", root)
                 for f in ("cameras.txt", "cameras.bin")):
            kind = "colmap"
        else:
            kind = "folder"
            from slam_core.data.readers import IMAGE_SUFFIXES

            folder = root / "images" if (root / "images").is_dir() else root
            if not any(p.suffix.lower() in IMAGE_SUFFIXES for p in folder.iterdir()):
                raise DatasetError(f"{root}: not a sequence folder: expected meta.json (blendslam), rgb.txt (TUM RGB-D), "
                                   f"frame-*.color.png / .jpg (7-Scenes), calib.txt (KITTI), results/ + traj.txt (Replica), "
                                   f"color/ depth/ pose/ (ScanNet), mav0/cam0/data.csv (EuRoC), transforms.json "
                                   f"(nerfstudio), sparse/0 (COLMAP) or images with intrinsics.json")
    if kind == "blendslam":
        if resize:
            raise DatasetError("resizing a generated sequence is not supported; generate it at the size you need")
        return BlendslamSequence(root, require_complete=require_complete)
    from slam_core.data import interchange as X

    readers = {"tum": R.TUMSequence, "7scenes": R.SevenScenesSequence, "kitti": R.KITTISequence,
               "replica": R.ReplicaSequence, "scannet": R.ScanNetSequence, "euroc": R.EuRoCSequence,
               "nerfstudio": X.NerfstudioSequence, "colmap": X.ColmapSequence, "folder": R.ImageFolderSequence}
    if kind not in readers:
        raise DatasetError(f"unknown dataset kind {kind!r} (blendslam, tum, 7scenes, kitti, replica, scannet, euroc, "
                           f"nerfstudio, colmap, folder)")
    return readers[kind](root, resize=resize)
