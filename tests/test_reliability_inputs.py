"""Bad inputs give one line on stderr (``blendslam CMD: error: ...`` naming the file or argument) and
exit code 2, never a traceback or a silently wrong result.

One case per bad input: per reader per field (sequence, run folder, trajectories) and per command per
bad argument. The CLI runs in-process (``blendslam.cli.main``) with file-descriptor capture, so what C
libraries print (libpng, OpenEXR) counts too; a few cases run ``python -m blendslam`` for real.
"""

from __future__ import annotations

import json
import pickle
import re
import shutil
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from blendslam.cli import main
from tests.conftest import run_cli

pytestmark = pytest.mark.reliability

FRAME = 3  # the frame the per-frame cases corrupt (not the first: every frame is read)


# ----------------------------------------------------------------------------------------- helpers
def _json(path: Path, fn):
    d = json.loads(path.read_text())
    out = fn(d)
    path.write_text(json.dumps(out if isinstance(out, (dict, list)) else d))


def _set(key, value):
    def fn(d):
        d[key] = value

    return fn


def _lines(path: Path, fn):
    lines = path.read_text().splitlines()
    path.write_text("\n".join(fn(lines)) + "\n")


def _tum_row(path: Path, row: int, fn):
    """Apply fn to the numbers of the row-th data line of a TUM file (comments skipped)."""
    def edit(lines):
        k = [i for i, l in enumerate(lines) if l.strip() and not l.startswith("#")][row]
        v = lines[k].split()
        lines[k] = " ".join(fn(v))
        return lines

    _lines(path, edit)


def _exr(path: Path, name: str, fn):
    from slam_core.io.exr import read_exr, write_exr

    a = read_exr(path, name).copy()
    out = fn(a)
    write_exr(path, {name: out if isinstance(out, np.ndarray) else a})


def _png(path: Path, fn):
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    out = fn(img)
    cv2.imwrite(str(path), out if isinstance(out, np.ndarray) else img)


def _ply(path: Path, fn):
    from slam_core.io.ply import read_ply, write_ply

    v = read_ply(path)
    out = fn(v)
    write_ply(path, out if isinstance(out, np.ndarray) else v)


def _truncate(path: Path, frac=0.5):
    raw = path.read_bytes()
    path.write_bytes(raw[: int(len(raw) * frac)])


def _garbage(path: Path):
    path.write_bytes(bytes(np.random.default_rng(0).integers(0, 256, 600, dtype=np.uint8)))


def _f(name, i=FRAME):
    return {"rgb": f"rgb/{i:06d}.png", "depth": f"depth/{i:06d}.exr", "normal": f"normal/{i:06d}.exr",
            "instance": f"instance/{i:06d}.png", "class": f"class/{i:06d}.png"}[name]


@dataclass
class Case:
    id: str
    argv: Callable          # ctx -> argv list
    mutate: Callable | None = None  # ctx -> None
    expect: str = ""        # a substring the error line must hold (the file or the argument)
    code: int = 2


class Ctx:
    def __init__(self, seq, run, tmp):
        self.seq, self.run, self.tmp = seq, run, tmp

    def s(self, rel=""):
        return self.seq / rel if rel else self.seq

    def r(self, rel=""):
        return self.run / rel if rel else self.run


SHEET = lambda c: ["contact-sheet", str(c.s()), "--out", str(c.tmp / "sheet.png"), "--frames", "6"]  # noqa: E731
EVAL = lambda c: ["eval", "--run", str(c.r()), "--data", str(c.s())]  # noqa: E731
QUERY = lambda c: ["query", "--run", str(c.r()), "chair"]  # noqa: E731


def seq_case(id, mutate, expect, argv=SHEET):
    return Case(f"seq-{id}", argv, mutate, expect)


def run_case(id, mutate, expect, argv=EVAL):
    return Case(f"run-{id}", argv, mutate, expect)


# ------------------------------------------------------------------ the sequence, file by file, field by field
SEQ_CASES = [
    seq_case("meta-missing", lambda c: c.s("meta.json").unlink(), "meta.json: missing"),
    seq_case("meta-not-json", lambda c: c.s("meta.json").write_text("{format: blendslam"), "meta.json: not valid JSON"),
    seq_case("meta-binary", lambda c: _garbage(c.s("meta.json")), "meta.json"),
    seq_case("meta-list", lambda c: c.s("meta.json").write_text("[1, 2]"), "meta.json: expected a JSON object"),
    seq_case("meta-format", lambda c: _json(c.s("meta.json"), _set("format", "tum")), "not a blendslam sequence"),
    seq_case("meta-version-str", lambda c: _json(c.s("meta.json"), _set("format_version", "x")), "format_version"),
    seq_case("meta-version-new", lambda c: _json(c.s("meta.json"), _set("format_version", 99)), "newer"),
    seq_case("meta-done-str", lambda c: _json(c.s("meta.json"), _set("frames_done", "abc")), "frames_done"),
    seq_case("meta-done-negative", lambda c: _json(c.s("meta.json"), _set("frames_done", -1)), "frames_done"),
    seq_case("meta-done-gt-total", lambda c: _json(c.s("meta.json"), _set("frames_done", 9)), "frames_done 9"),
    seq_case("meta-incomplete", lambda c: _json(c.s("meta.json"), lambda d: d.update(complete=False, frames_done=3)),
             "incomplete"),
    seq_case("meta-complete-str", lambda c: _json(c.s("meta.json"), _set("complete", "yes")), "'complete'"),
    seq_case("meta-zero-frames", lambda c: _json(c.s("meta.json"), lambda d: d.update(frames_done=0, frames_total=0)),
             "no finished frames"),
    seq_case("meta-kind", lambda c: _json(c.s("meta.json"), _set("kind", "kitchen")), "kitchen"),
    seq_case("meta-params-list", lambda c: _json(c.s("meta.json"), _set("params", [1])), "'params'"),
    seq_case("intrinsics-missing", lambda c: c.s("intrinsics.json").unlink(), "intrinsics.json: missing"),
    seq_case("intrinsics-not-json", lambda c: c.s("intrinsics.json").write_text("fx=50"), "intrinsics.json: not valid"),
    seq_case("intrinsics-fx-negative", lambda c: _json(c.s("intrinsics.json"), _set("fx", -5)), "intrinsics.json"),
    seq_case("intrinsics-fx-str", lambda c: _json(c.s("intrinsics.json"), _set("fx", "abc")), "intrinsics.json: fx"),
    seq_case("intrinsics-fx-nan", lambda c: _json(c.s("intrinsics.json"), _set("fx", float("nan"))),
             "intrinsics.json"),
    seq_case("intrinsics-width-frac", lambda c: _json(c.s("intrinsics.json"), _set("width", 64.5)), "whole number"),
    seq_case("intrinsics-no-cy", lambda c: _json(c.s("intrinsics.json"), lambda d: d.pop("cy")), "'cy'"),
    seq_case("intrinsics-cx-outside", lambda c: _json(c.s("intrinsics.json"), _set("cx", 500.0)), "principal point"),
    seq_case("intrinsics-size-mismatch", lambda c: _json(c.s("intrinsics.json"), lambda d: d.update(width=80, cx=39.5)),
             "rgb/000000.png: size 64x48 != intrinsics 80x48"),
    seq_case("classes-missing", lambda c: c.s("classes.json").unlink(), "classes.json: missing"),
    seq_case("classes-not-json", lambda c: c.s("classes.json").write_text("{{"), "classes.json: not valid JSON"),
    seq_case("classes-list", lambda c: c.s("classes.json").write_text("[]"), "classes.json: expected a JSON object"),
    seq_case("classes-bad-id", lambda c: _json(c.s("classes.json"), lambda d: d["classes"].update(abc="x")), "'abc'"),
    seq_case("classes-no-table", lambda c: _json(c.s("classes.json"), lambda d: d.pop("classes")), "'classes'"),
    seq_case("classes-instance-unknown-class", lambda c: _json(
        c.s("classes.json"), lambda d: d["instances"]["1"].update(class_id=999)), "instance 1 has class_id 999"),
    seq_case("classes-name-missing", lambda c: _json(c.s("classes.json"), lambda d: d["classes"].update({"1": None})),
             "class 1 needs a name"),
    seq_case("gt-missing", lambda c: c.s("groundtruth.txt").unlink(), "groundtruth.txt"),
    seq_case("gt-zero-quaternion", lambda c: _tum_row(c.s("groundtruth.txt"), 2, lambda v: v[:4] + ["0"] * 4),
             "groundtruth.txt:4: quaternion (qx qy qz qw) has norm 0"),
    seq_case("gt-scaled-quaternion", lambda c: _tum_row(
        c.s("groundtruth.txt"), 2, lambda v: v[:4] + [str(0.5 * float(x)) for x in v[4:]]), "groundtruth.txt:4"),
    seq_case("gt-nan", lambda c: _tum_row(c.s("groundtruth.txt"), 1, lambda v: v[:2] + ["nan"] + v[3:]),
             "groundtruth.txt:3: non-finite"),
    seq_case("gt-garbage-line", lambda c: _tum_row(c.s("groundtruth.txt"), 1, lambda v: ["hello"]), "groundtruth.txt:3"),
    seq_case("gt-not-number", lambda c: _tum_row(c.s("groundtruth.txt"), 1, lambda v: v[:7] + ["x"]),
             "groundtruth.txt:3: not a number"),
    seq_case("gt-too-few", lambda c: _lines(c.s("groundtruth.txt"), lambda ls: ls[:4]), "3 poses for 6 frames"),
    seq_case("gt-duplicate-time", lambda c: _tum_row(c.s("groundtruth.txt"), 2, lambda v: ["0.066667"] + v[1:]),
             "groundtruth.txt:4: timestamp 0.066667 repeats line 3"),
    seq_case("gt-binary", lambda c: _garbage(c.s("groundtruth.txt")), "groundtruth.txt"),
    seq_case("rgb-missing", lambda c: c.s(_f("rgb")).unlink(), _f("rgb")),
    seq_case("rgb-truncated", lambda c: _truncate(c.s(_f("rgb"))), _f("rgb")),
    seq_case("rgb-garbage", lambda c: _garbage(c.s(_f("rgb"))), _f("rgb")),
    seq_case("rgb-16bit", lambda c: _png(c.s(_f("rgb")), lambda a: a.astype(np.uint16) * 257), _f("rgb") + ": colour"),
    seq_case("rgb-size", lambda c: _png(c.s(_f("rgb")), lambda a: a[:40]), _f("rgb") + ": size 64x40"),
    seq_case("depth-missing", lambda c: c.s(_f("depth")).unlink(), _f("depth") + ": EXR file not found"),
    seq_case("depth-truncated", lambda c: _truncate(c.s(_f("depth"))), _f("depth") + ": unreadable EXR"),
    seq_case("depth-garbage", lambda c: _garbage(c.s(_f("depth"))), _f("depth") + ": unreadable EXR"),
    seq_case("depth-nan", lambda c: _exr(c.s(_f("depth")), "Z", lambda a: a.__setitem__((5, 5), np.nan)),
             _f("depth") + ": 1 pixel(s) with NaN or inf depth"),
    seq_case("depth-inf", lambda c: _exr(c.s(_f("depth")), "Z", lambda a: a.__setitem__((5, 5), np.inf)),
             _f("depth") + ": 1 pixel(s) with NaN or inf depth"),
    seq_case("depth-negative", lambda c: _exr(c.s(_f("depth")), "Z", lambda a: a.__setitem__((5, 5), -1.0)),
             _f("depth") + ": 1 pixel(s) with negative depth"),
    seq_case("depth-channel", lambda c: _exr_rename(c.s(_f("depth")), "Z", "D"), _f("depth") + ": EXR has no channel 'Z'"),
    seq_case("depth-size", lambda c: _exr(c.s(_f("depth")), "Z", lambda a: a[:, :32]), _f("depth") + ": size 32x48"),
    seq_case("normal-missing", lambda c: c.s(_f("normal")).unlink(), _f("normal")),
    seq_case("normal-truncated", lambda c: _truncate(c.s(_f("normal")), 0.7), _f("normal") + ": unreadable EXR"),
    seq_case("normal-nan", lambda c: _exr(c.s(_f("normal")), "RGB", lambda a: a.__setitem__((1, 1, 0), np.nan)),
             _f("normal") + ": non-finite"),
    seq_case("normal-long", lambda c: _exr(c.s(_f("normal")), "RGB", lambda a: a * 5), _f("normal") + ": normals longer"),
    seq_case("normal-size", lambda c: _exr(c.s(_f("normal")), "RGB", lambda a: a[:20]), _f("normal") + ": size 64x20"),
    seq_case("instance-missing", lambda c: c.s(_f("instance")).unlink(), _f("instance") + ": image not found"),
    seq_case("instance-8bit", lambda c: _png(c.s(_f("instance")), lambda a: a.astype(np.uint8)), _f("instance")),
    seq_case("instance-unknown", lambda c: _png(c.s(_f("instance")), lambda a: a.__setitem__((0, 0), 4000)),
             _f("instance") + ": instance id 4000 is not in classes.json"),
    seq_case("instance-size", lambda c: _png(c.s(_f("instance")), lambda a: a[:, :10]), _f("instance") + ": size 10x48"),
    seq_case("class-unknown", lambda c: _png(c.s(_f("class")), lambda a: a.__setitem__((2, 2), 99)),
             _f("class") + ": class id 99 is not in classes.json"),
    seq_case("class-8bit", lambda c: _png(c.s(_f("class")), lambda a: a.astype(np.uint8)), _f("class")),
    seq_case("class-3-channel", lambda c: _png(c.s(_f("class")), lambda a: np.repeat(a[..., None], 3, 2)),
             _f("class") + ": label images must have one channel"),
    seq_case("class-truncated", lambda c: _truncate(c.s(_f("class"))), _f("class") + ": unreadable image"),
    seq_case("folder-empty", lambda c: [shutil.rmtree(p) if p.is_dir() else p.unlink() for p in c.s().iterdir()],
             "not a sequence folder"),
    seq_case("folder-missing", lambda c: shutil.rmtree(c.s()), "sequence folder not found"),
    # scene_points.ply is read by eval (the map metrics)
    seq_case("points-truncated", lambda c: _truncate(c.s("scene_points.ply"), 0.8), "scene_points.ply: truncated",
             argv=EVAL),
    seq_case("points-nan", lambda c: _ply(c.s("scene_points.ply"), lambda v: v["x"].__setitem__(3, np.nan)),
             "scene_points.ply: non-finite x", argv=EVAL),
    seq_case("points-header", lambda c: c.s("scene_points.ply").write_bytes(
        c.s("scene_points.ply").read_bytes().replace(b"element vertex ", b"element vertex x", 1)),
        "scene_points.ply: bad PLY header", argv=EVAL),
    seq_case("points-no-class", lambda c: _ply(c.s("scene_points.ply"), lambda v: _drop_field(v, "class")),
             "scene_points.ply: vertex lacks class", argv=EVAL),
    seq_case("points-unknown-class", lambda c: _ply(c.s("scene_points.ply"), lambda v: v["class"].__setitem__(0, 777)),
             "scene_points.ply: class id 777", argv=EVAL),
    seq_case("points-not-ply", lambda c: c.s("scene_points.ply").write_text("hello\n"), "scene_points.ply: not a PLY",
             argv=EVAL),
]


def _exr_rename(path, old, new):
    from slam_core.io.exr import read_exr, write_exr

    write_exr(path, {new: read_exr(path, old)})


def _drop_field(v, name):
    keep = [n for n in v.dtype.names if n != name]
    return np.array(v[keep].tolist(), dtype=[(n, v.dtype[n]) for n in keep])


# ------------------------------------------------------------------ the other readers (TUM RGB-D, KITTI, 7-Scenes, images)
BLENDSLAM_ONLY = ("meta.json", "classes.json", "scene_points.ply", "normal", "instance", "class", "depth")


def as_tum(c):
    """The generated sequence as a TUM RGB-D folder: rgb.txt / depth.txt (depth_png) / groundtruth.txt."""
    for name in BLENDSLAM_ONLY:
        p = c.s(name)
        shutil.rmtree(p) if p.is_dir() else p.unlink()


def as_kitti(c):
    import cv2

    from slam_core.io.tum import read_tum

    cam = json.loads(c.s("intrinsics.json").read_text())
    _, T = read_tum(c.s("groundtruth.txt"))
    (c.s("image_2")).mkdir()
    for p in sorted(c.s("rgb").glob("*.png")):
        cv2.imwrite(str(c.s("image_2") / p.name), cv2.imread(str(p)))
    for p in list(c.s().iterdir()):
        if p.name != "image_2":
            shutil.rmtree(p) if p.is_dir() else p.unlink()
    P = [cam["fx"], 0, cam["cx"], 0, 0, cam["fy"], cam["cy"], 0, 0, 0, 1, 0]
    c.s("calib.txt").write_text("P2: " + " ".join(map(str, P)) + "\n")
    c.s("poses.txt").write_text("".join(" ".join(f"{x:.9f}" for x in Ti[:3].ravel()) + "\n" for Ti in T))
    c.s("times.txt").write_text("".join(f"{i / 10:.6f}\n" for i in range(len(T))))


def as_7scenes(c):
    import cv2

    from slam_core.io.tum import read_tum

    _, T = read_tum(c.s("groundtruth.txt"))
    for i, Ti in enumerate(T):
        cv2.imwrite(str(c.s(f"frame-{i:06d}.color.png")), cv2.imread(str(c.s(f"rgb/{i:06d}.png"))))
        depth = cv2.imread(str(c.s(f"depth_png/{i:06d}.png")), cv2.IMREAD_UNCHANGED)
        cv2.imwrite(str(c.s(f"frame-{i:06d}.depth.png")), (depth // 5).astype(np.uint16))  # TUM 1/5000 m -> mm
        np.savetxt(c.s(f"frame-{i:06d}.pose.txt"), Ti)
    for p in list(c.s().iterdir()):
        if not p.name.startswith("frame-") and p.name != "intrinsics.json":
            shutil.rmtree(p) if p.is_dir() else p.unlink()


def as_images(c):
    c.s("rgb").rename(c.s("images"))
    for p in list(c.s().iterdir()):
        if p.name not in ("images", "intrinsics.json"):
            shutil.rmtree(p) if p.is_dir() else p.unlink()


def other_case(id, convert, mutate, expect):
    return Case(f"{id}", SHEET, lambda c: (convert(c), mutate(c)), expect)


OTHER_CASES = [
    other_case("tum-gt-zero-quaternion", as_tum, lambda c: _tum_row(c.s("groundtruth.txt"), 1, lambda v: v[:4] + ["0"] * 4),
               "groundtruth.txt:3: quaternion (qx qy qz qw) has norm 0"),
    other_case("tum-gt-nan", as_tum, lambda c: _tum_row(c.s("groundtruth.txt"), 1, lambda v: v[:3] + ["nan"] + v[4:]),
               "groundtruth.txt:3: non-finite"),
    other_case("tum-rgb-list-garbage", as_tum, lambda c: _lines(c.s("rgb.txt"), lambda ls: ls + ["abc def"]),
               "rgb.txt:"),
    other_case("tum-rgb-list-no-file", as_tum, lambda c: _lines(c.s("rgb.txt"), lambda ls: ls + ["0.9"]), "rgb.txt:"),
    other_case("tum-rgb-list-binary", as_tum, lambda c: _garbage(c.s("rgb.txt")), "rgb.txt"),
    other_case("tum-rgb-missing", as_tum, lambda c: c.s(_f("rgb")).unlink(), _f("rgb") + ": rgb frame missing"),
    other_case("tum-rgb-16bit", as_tum, lambda c: _png(c.s(_f("rgb")), lambda a: a.astype(np.uint16) * 257),
               "colour frames must be 8-bit"),
    other_case("tum-rgb-size", as_tum, lambda c: _png(c.s(_f("rgb")), lambda a: a[:30]), "differs from the sequence"),
    other_case("tum-depth-8bit", as_tum, lambda c: _png(c.s(f"depth_png/{FRAME:06d}.png"), lambda a: (a // 256).astype(
        np.uint8)), f"depth_png/{FRAME:06d}.png: depth must be a one-channel 16-bit PNG"),
    other_case("tum-depth-size", as_tum, lambda c: _png(c.s(f"depth_png/{FRAME:06d}.png"), lambda a: a[:, :50]),
               "differs from its rgb frame"),
    other_case("tum-intrinsics-list", as_tum, lambda c: c.s("intrinsics.json").write_text("[50, 50]"),
               "intrinsics.json: expected a JSON object"),
    other_case("tum-intrinsics-fx-str", as_tum, lambda c: _json(c.s("intrinsics.json"), _set("fx", "fifty")),
               "intrinsics.json: fx must be a number"),
    other_case("kitti-calib-word", as_kitti, lambda c: c.s("calib.txt").write_text("P2: " + "x " * 12 + "\n"),
               "calib.txt: the P2: line has a value that is not a number"),
    other_case("kitti-calib-short", as_kitti, lambda c: c.s("calib.txt").write_text("P2: 1 2 3\n"),
               "calib.txt: no 12-number P2: line"),
    other_case("kitti-poses-not-rotation", as_kitti, lambda c: _lines(
        c.s("poses.txt"), lambda ls: [ls[0], " ".join(["2"] * 12), *ls[2:]]), "poses.txt:2: the pose's 3x3 block"),
    other_case("kitti-poses-nan", as_kitti, lambda c: _lines(c.s("poses.txt"), lambda ls: [*ls[:3], "nan " * 12, *ls[4:]]),
               "poses.txt:4: non-finite"),
    other_case("kitti-poses-count", as_kitti, lambda c: _lines(c.s("poses.txt"), lambda ls: ls[:4]), "4 poses for 6 images"),
    other_case("kitti-times-word", as_kitti, lambda c: c.s("times.txt").write_text("soon\n"), "times.txt: expected one number"),
    other_case("kitti-image-size", as_kitti, lambda c: _png(c.s(f"image_2/{FRAME:06d}.png"), lambda a: a[:20]),
               "differs from the first image"),
    other_case("7scenes-pose-not-rotation", as_7scenes, lambda c: np.savetxt(c.s(f"frame-{FRAME:06d}.pose.txt"),
                                                                             np.eye(4) * 3),
               f"frame-{FRAME:06d}.pose.txt: the pose's 3x3 block is not a rotation"),
    other_case("7scenes-pose-garbage", as_7scenes, lambda c: c.s(f"frame-{FRAME:06d}.pose.txt").write_text("1 2 3\n"),
               f"frame-{FRAME:06d}.pose.txt: not a 4x4 matrix"),
    other_case("7scenes-depth-8bit", as_7scenes, lambda c: _png(c.s(f"frame-{FRAME:06d}.depth.png"),
                                                                lambda a: a.astype(np.uint8)),
               f"frame-{FRAME:06d}.depth.png: depth must be a one-channel 16-bit PNG"),
    other_case("7scenes-pose-missing", as_7scenes, lambda c: c.s(f"frame-{FRAME:06d}.pose.txt").unlink(),
               f"frame-{FRAME:06d}.pose.txt: missing"),
    other_case("images-intrinsics-txt-short", as_images, lambda c: (c.s("intrinsics.json").unlink(),
                                                                    c.s("intrinsics.txt").write_text("50 50\n")),
               "intrinsics.txt: expected four numbers"),
    other_case("images-no-intrinsics", as_images, lambda c: c.s("intrinsics.json").unlink(),
               "no intrinsics.json or intrinsics.txt"),
    other_case("images-intrinsics-size", as_images, lambda c: _json(c.s("intrinsics.json"), _set("width", 100)),
               "intrinsics are for 100x48, images are 64x48"),
    other_case("images-size", as_images, lambda c: _png(c.s(f"images/{FRAME:06d}.png"), lambda a: a[:, :40]),
               "differs from the first image"),
]


# ------------------------------------------------------------------ the run folder, file by file
def _map_field(name, fn):
    return lambda c: _ply(c.r("map.ply"), lambda v: fn(v[name]))


def _features(c, arr):
    np.save(c.r("map.features.npy"), arr)


RUN_CASES = [
    run_case("traj-missing", lambda c: c.r("trajectory.txt").unlink(), "no trajectory.txt"),
    run_case("traj-garbage", lambda c: c.r("trajectory.txt").write_text("this is not a trajectory\n"), "trajectory.txt:1"),
    run_case("traj-binary", lambda c: _garbage(c.r("trajectory.txt")), "trajectory.txt"),
    run_case("traj-nan", lambda c: _tum_row(c.r("trajectory.txt"), 2, lambda v: v[:3] + ["nan"] + v[4:]),
             "trajectory.txt:3: non-finite"),
    run_case("traj-zero-quaternion", lambda c: _tum_row(c.r("trajectory.txt"), 1, lambda v: v[:4] + ["0"] * 4),
             "trajectory.txt:2: quaternion"),
    run_case("traj-duplicate-time", lambda c: _tum_row(c.r("trajectory.txt"), 1, lambda v: ["0.000000"] + v[1:]),
             "trajectory.txt:2: timestamp 0.000000 repeats"),
    run_case("traj-standing", lambda c: _lines(c.r("trajectory.txt"), lambda ls: [
        " ".join([l.split()[0], "1", "2", "3", "0", "0", "0", "1"]) for l in ls if l.strip() and l[0] != "#"]),
        "trajectory.txt: the trajectory does not move"),
    run_case("keyframes-garbage", lambda c: c.r("keyframes.txt").write_text("zero\n"), "keyframes.txt:1"),
    run_case("keyframes-negative", lambda c: c.r("keyframes.txt").write_text("0\n-2\n"), "keyframes.txt:2"),
    run_case("keyframes-beyond", lambda c: c.r("keyframes.txt").write_text("0\n60\n"), "keyframes.txt:2: keyframe 60"),
    run_case("keyframes-float", lambda c: c.r("keyframes.txt").write_text("0\n1.5\n"), "keyframes.txt:2"),
    run_case("keyframes-repeat", lambda c: c.r("keyframes.txt").write_text("0\n2\n2\n"), "keyframes.txt:3"),
    run_case("keyframes-binary", lambda c: _garbage(c.r("keyframes.txt")), "keyframes.txt"),
    run_case("map-nan-mean", _map_field("x", lambda a: a.__setitem__(0, np.nan)), "map.ply: 1 of"),
    run_case("map-inf-opacity", _map_field("opacity", lambda a: a.__setitem__(0, np.inf)), "non-finite opacity"),
    run_case("map-zero-rotation", lambda c: _ply(c.r("map.ply"), lambda v: [v[f"rot_{i}"].__setitem__(1, 0)
                                                                           for i in range(4)]), "zero rotation"),
    run_case("map-huge-scale", _map_field("scale_0", lambda a: a.__setitem__(0, 1e4)), "map.ply: Gaussian scales"),
    run_case("map-bad-class", _map_field("class_id", lambda a: a.__setitem__(0, -7)), "map.ply: class_id -7"),
    run_case("map-truncated", lambda c: _truncate(c.r("map.ply"), 0.7), "map.ply: truncated"),
    run_case("map-header", lambda c: c.r("map.ply").write_bytes(
        c.r("map.ply").read_bytes().replace(b"property float x", b"property floot x", 1)), "map.ply: unknown PLY type"),
    run_case("map-not-3dgs", lambda c: _ply(c.r("map.ply"), lambda v: _drop_field(v, "opacity")),
             "map.ply: not a 3DGS Gaussian PLY"),
    run_case("map-not-ply", lambda c: c.r("map.ply").write_text("solid cube\n"), "map.ply: not a PLY file"),
    # the feature sidecar and config.json, through query
    run_case("features-truncated", lambda c: _truncate(c.r("map.features.npy"), 0.5), "map.features.npy", argv=QUERY),
    run_case("features-pickle", lambda c: _features(c, np.array([{"a": 1}] * 3, dtype=object)),
             "map.features.npy: unreadable features (pickled objects", argv=QUERY),
    run_case("features-pickle-raw", lambda c: c.r("map.features.npy").write_bytes(pickle.dumps([1, 2, 3])),
             "map.features.npy", argv=QUERY),
    run_case("features-rows", lambda c: _features(c, np.zeros((3, 384), np.float32)), "feature rows", argv=QUERY),
    run_case("features-nan", lambda c: _features(c, np.full_like(np.load(c.r("map.features.npy")), np.nan)),
             "map.features.npy: non-finite", argv=QUERY),
    run_case("features-1d", lambda c: _features(c, np.zeros(7, np.float32)), "map.features.npy: expected", argv=QUERY),
    run_case("features-zip", lambda c: _zip(c.r("map.features.npy")), "map.features.npy", argv=QUERY),
    run_case("config-garbage", lambda c: c.r("config.json").write_text("{resolved"), "config.json", argv=QUERY),
    run_case("config-list", lambda c: c.r("config.json").write_text("[]"), "config.json", argv=QUERY),
    run_case("map-nan-query", _map_field("y", lambda a: a.__setitem__(2, np.nan)), "map.ply", argv=QUERY),
    run_case("run-missing", lambda c: shutil.rmtree(c.r()), "run folder not found", argv=QUERY),
]


def _zip(path):
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("a.npy", b"x")


# ------------------------------------------------------------------ arguments, command by command
def gen(*args):
    return lambda c: ["generate", *args, "--out", str(c.tmp / "g"), "--quiet"]


def query(*args):
    return lambda c: ["query", "--run", str(c.r()), *args]


def run(*args, system="monoem"):
    return lambda c: ["run", system, "--data", str(c.s()), "--out", str(c.tmp / "r"), "--quiet", *args]


def sheet(*args):
    return lambda c: ["contact-sheet", str(c.s()), "--out", str(c.tmp / "s.png"), *args]


ARG_CASES = [
    Case("generate-outdoor-frames-1", gen("outdoor", "--frames", "1"), expect="--frames"),
    Case("generate-frames-0", gen("indoor", "--frames", "0"), expect="--frames"),
    Case("generate-frames-negative", gen("indoor", "--frames", "-4"), expect="--frames"),
    Case("generate-threads-negative", gen("indoor", "--frames", "2", "--threads", "-5"), expect="--threads"),
    Case("generate-samples-0", gen("indoor", "--samples", "0"), expect="--samples"),
    Case("generate-resolution-word", gen("indoor", "--resolution", "big"), expect="resolution 'big'"),
    Case("generate-resolution-one-number", gen("indoor", "--resolution", "64"), expect="resolution '64'"),
    Case("generate-resolution-zero", gen("indoor", "--resolution", "0x0"), expect="resolution '0x0'"),
    Case("generate-resolution-tiny", gen("indoor", "--resolution", "8x8"), expect="resolution '8x8'"),
    Case("generate-fps-0", gen("indoor", "--fps", "0"), expect="--fps"),
    Case("generate-fps-negative", gen("indoor", "--fps", "-3"), expect="--fps"),
    Case("generate-fps-nan", gen("indoor", "--fps", "nan"), expect="--fps"),
    Case("generate-hfov-0", gen("indoor", "--hfov", "0"), expect="--hfov"),
    Case("generate-hfov-180", gen("indoor", "--hfov", "180"), expect="--hfov"),
    Case("generate-hfov-nan", gen("indoor", "--hfov", "nan"), expect="--hfov"),
    Case("generate-density-negative", gen("indoor", "--surface-density", "-1"), expect="--surface-density"),
    Case("generate-density-inf", gen("indoor", "--surface-density", "inf"), expect="--surface-density"),
    Case("generate-preset", gen("indoor", "--preset", "ultra"), expect="preset 'ultra'"),
    Case("generate-trajectory", gen("outdoor", "--trajectory", "orbit"), expect="trajectory 'orbit'"),
    Case("generate-texture", gen("indoor", "--texture", "shiny"), expect="--texture"),
    Case("generate-seed-negative", gen("indoor", "--seed", "-1"), expect="--seed"),
    Case("generate-kind", gen("kitchen"), expect="kitchen"),
    Case("contact-sheet-frames-0", sheet("--frames", "0"), expect="--frames"),
    Case("contact-sheet-frames-negative", sheet("--frames", "-1"), expect="--frames"),
    Case("contact-sheet-frames-word", sheet("--frames", "all"), expect="--frames"),
    Case("query-classes-comma", query("--classes", ","), expect="--classes"),
    Case("query-classes-blank", query("--classes", " , ,"), expect="--classes"),
    Case("query-classes-twice", query("--classes", "wall,wall"), expect="'wall' twice"),
    Case("query-threshold-nan", query("chair", "--threshold", "nan"), expect="--threshold"),
    Case("query-threshold-big", query("chair", "--threshold", "2"), expect="--threshold"),
    Case("query-threshold-word", query("chair", "--threshold", "high"), expect="--threshold"),
    Case("query-nothing", query(), expect="give a text query or --classes"),
    Case("query-text-and-classes", query("chair", "--classes", "wall"), expect="not both"),
    Case("query-text-twice", query("chair", "--text", "sofa"), expect="--text"),
    Case("query-empty-text", query(""), expect="empty"),
    Case("query-dash-text-unquoted", query("-chair"), expect="-chair"),
    Case("run-buffer-size-0", run("--set", "buffer_size=0"), expect="buffer_size"),
    Case("run-buffer-size-word", run("--set", "buffer_size=abc"), expect="buffer_size"),
    Case("run-buffer-size-float", run("--set", "buffer_size=1.5"), expect="buffer_size"),
    Case("run-unknown-key", run("--set", "bufer_size=3"), expect="did you mean buffer_size? valid: prior"),
    Case("run-set-no-equals", run("--set", "buffer_size"), expect="--set"),
    Case("run-set-empty-key", run("--set", "=3"), expect="--set"),
    Case("run-min-conf-big", run("--set", "min_conf=2"), expect="min_conf"),
    Case("run-min-conf-nan", run("--set", "min_conf=NaN"), expect="min_conf"),
    Case("run-icp-mismatch", run("--set", "icp_voxels=[0.1]"), expect="icp_voxels"),
    Case("run-frames-negative", run("--frames", "-1"), expect="max_frames"),
    Case("run-s3po-unknown-key", run("--set", "buffer_size=2", system="s3po"), expect="S3POConfig"),
    Case("run-data-missing", lambda c: ["run", "monoem", "--data", str(c.tmp / "nope"), "--out", str(c.tmp / "r"),
                                        "--quiet"], expect="nope"),
    Case("run-too-few-frames", run("--set", "buffer_size=40"), expect="frames"),
]


# ------------------------------------------------------------------ eval-traj
def _traj(c, name, rows):
    p = c.tmp / name
    p.write_text("".join(" ".join(str(x) for x in r) + "\n" for r in rows))
    return str(p)


def _good(n=8, offset=0.0):
    t = np.arange(n) / 10.0
    return [[f"{ti:.6f}", np.cos(ti) + offset, np.sin(ti), 0.1 * ti, 0, 0, np.sin(ti / 4), np.cos(ti / 4)]
            for ti in t]


def _kitti(c, name, mats):
    p = c.tmp / name
    p.write_text("".join(" ".join(str(x) for x in np.asarray(m, float).ravel()[:12]) + "\n" for m in mats))
    return str(p)


def et(gt, est, *args):
    """eval-traj on two trajectories made by functions of ctx."""
    return lambda c: ["eval-traj", gt(c), est(c), *args]


GOOD = lambda c: _traj(c, "gt.txt", _good())  # noqa: E731
STAND = lambda c: _traj(c, "stand.txt", [[r[0], 1, 2, 3, 0, 0, 0, 1] for r in _good()])  # noqa: E731


def _edit(rows, i, **kw):
    rows = [list(r) for r in rows]
    for k, v in kw.items():
        rows[i]["t x y z qx qy qz qw".split().index(k)] = v
    return rows


def _eye_kitti(n, move=True):
    out = []
    for i in range(n):
        m = np.eye(4)[:3]
        m[0, 3] = i if move else 0
        out.append(m)
    return out


TRAJ_CASES = [
    Case("eval-traj-standing-est-sim3", et(GOOD, STAND), expect="stand.txt: the trajectory does not move"),
    Case("eval-traj-standing-est-se3", et(GOOD, STAND, "--align", "se3"), expect="stand.txt"),
    Case("eval-traj-standing-gt", et(STAND, GOOD), expect="stand.txt: the trajectory does not move"),
    Case("eval-traj-duplicate-time", et(GOOD, lambda c: _traj(c, "dup.txt", _edit(_good(), 3, t="0.200000"))),
         expect="dup.txt:4: timestamp 0.200000 repeats line 3"),
    Case("eval-traj-zero-quaternion-est", et(GOOD, lambda c: _traj(c, "zq.txt", _edit(_good(), 2, qz=0, qw=0))),
         expect="zq.txt:3: quaternion"),
    Case("eval-traj-zero-quaternion-gt", et(lambda c: _traj(c, "zqg.txt", _edit(_good(), 0, qz=0, qw=0)), GOOD),
         expect="zqg.txt:1: quaternion"),
    Case("eval-traj-scaled-quaternion", et(GOOD, lambda c: _traj(c, "sq.txt", _edit(_good(), 1, qw=3.0))),
         expect="sq.txt:2: quaternion"),
    Case("eval-traj-nan-quaternion", et(GOOD, lambda c: _traj(c, "nq.txt", _edit(_good(), 1, qx="nan"))),
         expect="nq.txt:2: non-finite"),
    Case("eval-traj-delta-0", et(GOOD, GOOD, "--delta", "0"), expect="--delta"),
    Case("eval-traj-delta-negative", et(GOOD, GOOD, "--delta", "-2"), expect="--delta"),
    Case("eval-traj-delta-too-big", et(GOOD, GOOD, "--delta", "8"), expect="delta 8"),
    Case("eval-traj-max-dt-0", et(GOOD, GOOD, "--max-dt", "0"), expect="--max-dt"),
    Case("eval-traj-max-dt-negative", et(GOOD, GOOD, "--max-dt", "-1"), expect="--max-dt"),
    Case("eval-traj-max-dt-nan", et(GOOD, GOOD, "--max-dt", "nan"), expect="--max-dt"),
    Case("eval-traj-two-pairs", et(GOOD, lambda c: _traj(c, "two.txt", _good()[:2])), expect="only 2 matching poses"),
    Case("eval-traj-no-overlap", et(GOOD, lambda c: _traj(c, "late.txt", [[f"{float(r[0]) + 50:.6f}", *r[1:]]
                                                                        for r in _good()])), expect="only 0 matching"),
    Case("eval-traj-binary", et(GOOD, lambda c: (_garbage(c.tmp / "bin.txt"), str(c.tmp / "bin.txt"))[1]),
         expect="bin.txt"),
    Case("eval-traj-empty", et(GOOD, lambda c: _traj(c, "empty.txt", [])), expect="only 0 matching"),
    Case("eval-traj-short-line", et(GOOD, lambda c: _traj(c, "short.txt", [r[:5] for r in _good()])),
         expect="short.txt:1: expected 8 numbers"),
    Case("eval-traj-missing", et(GOOD, lambda c: str(c.tmp / "nope.txt")), expect="nope.txt: trajectory file not found"),
    Case("eval-traj-kitti-nan", et(lambda c: _kitti(c, "k.txt", _eye_kitti(5)),
                                   lambda c: _kitti(c, "kn.txt", [*_eye_kitti(4), np.full((3, 4), np.nan)])),
         expect="kn.txt:5: non-finite"),
    Case("eval-traj-kitti-not-rotation", et(lambda c: _kitti(c, "k.txt", _eye_kitti(5)),
                                            lambda c: _kitti(c, "kz.txt", [np.zeros((3, 4))] * 5)),
         expect="kz.txt:1: the pose's 3x3 block is not a rotation"),
    Case("eval-traj-kitti-standing", et(lambda c: _kitti(c, "k.txt", _eye_kitti(5)),
                                        lambda c: _kitti(c, "ks.txt", _eye_kitti(5, move=False))),
         expect="ks.txt: the trajectory does not move"),
    Case("eval-traj-kitti-ragged", et(lambda c: _kitti(c, "k.txt", _eye_kitti(5)),
                                      lambda c: (_kitti(c, "kr.txt", _eye_kitti(5)),
                                                 (c.tmp / "kr.txt").write_text((c.tmp / "kr.txt").read_text()
                                                                              + "1 0 0\n"), str(c.tmp / "kr.txt"))[2]),
         expect="kr.txt:6: KITTI poses need 12 numbers"),
]

CASES = SEQ_CASES + OTHER_CASES + RUN_CASES + ARG_CASES + TRAJ_CASES


# ----------------------------------------------------------------------------------------- the test
def _call(argv, capfd) -> tuple[int, list[str]]:
    capfd.readouterr()
    try:
        code = main(argv)
    except SystemExit as e:  # argparse's own errors
        code = e.code
    err = capfd.readouterr().err
    return code, [l for l in err.splitlines() if l.strip()]


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input_one_line_error(case, tiny_room, tiny_run, tmp_path, capfd):
    seq, run = tmp_path / "seq", tmp_path / "run"
    shutil.copytree(tiny_room, seq)
    shutil.copytree(tiny_run, run)
    ctx = Ctx(seq, run, tmp_path)
    if case.mutate is not None:
        case.mutate(ctx)
    argv = case.argv(ctx)
    code, lines = _call(argv, capfd)
    cmd = argv[0]
    assert code == case.code, (code, lines)
    assert not any("Traceback" in l for l in lines), lines
    assert len(lines) == 1, lines
    assert "internal error" not in lines[0], lines[0]  # what the CLI makes of an exception that is a bug
    assert re.match(rf"blendslam {re.escape(cmd)}: error: \S", lines[0]), lines[0]
    assert case.expect in lines[0], (case.expect, lines[0])


# ----------------------------------------------------------------------------------------- beyond the table
def test_grayscale_and_rgba_frames_become_rgb(tiny_room, tmp_path, capfd):
    """The documented rule: a one-channel 8-bit colour frame is repeated into R = G = B, alpha is
    dropped; the run on such a sequence works (exit 0)."""
    import cv2

    from slam_core.data import open_sequence

    seq = tmp_path / "seq"
    shutil.copytree(tiny_room, seq)
    for i, p in enumerate(sorted((seq / "rgb").glob("*.png"))):
        img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        out = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if i % 2 == 0 else cv2.cvtColor(img, cv2.COLOR_BGR2BGRA)
        cv2.imwrite(str(p), out)
    s = open_sequence(seq)
    for f in s:
        assert f.rgb.shape == (48, 64, 3) and f.rgb.dtype == np.uint8
    grey = s[0].rgb
    assert np.array_equal(grey[..., 0], grey[..., 1]) and np.array_equal(grey[..., 1], grey[..., 2])
    code, lines = _call(["run", "monoem", "--data", str(seq), "--out", str(tmp_path / "run"), "--quiet"], capfd)
    assert code == 0, lines


@pytest.mark.parametrize("convert", [as_tum, as_kitti, as_7scenes, as_images], ids=["tum", "kitti", "7scenes", "images"])
def test_the_other_readers_take_the_converted_sequence(convert, tiny_room, tmp_path, capfd):
    """The folders the cases above corrupt read cleanly before they are corrupted (grey frames too)."""
    import cv2

    c = Ctx(tmp_path / "seq", None, tmp_path)
    shutil.copytree(tiny_room, c.seq)
    convert(c)
    first = sorted(p for p in c.seq.rglob("*.png") if "depth" not in p.name and "depth" not in p.parent.name)[0]
    cv2.imwrite(str(first), cv2.cvtColor(cv2.imread(str(first)), cv2.COLOR_BGR2GRAY))  # one grey frame
    code, lines = _call(["contact-sheet", str(c.seq), "--out", str(tmp_path / "s.png"), "--frames", "6"], capfd)
    assert code == 0, lines


def test_query_text_with_leading_dash(tiny_run, tmp_path, capfd):
    """``query --run RUN -- -text`` and ``--text=-text`` both take a text that starts with '-'."""
    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    for argv in (["query", "--run", str(run), "--json", "--", "-chair"],
                 ["query", "--run", str(run), "--json", "--text=-chair"]):
        capfd.readouterr()
        assert main(argv) == 0
        out = capfd.readouterr().out
        assert json.loads(out.strip().splitlines()[-1])["query"] == "-chair"


def test_map_state_file_errors(tiny_run, tmp_path):
    """map.state.npz (read by GaussianMap.load_state, no command reads it): one-line FormatErrors."""
    from slam_core.errors import FormatError
    from slam_core.gaussians import GaussianMap

    src = tiny_run / "map.state.npz"
    good = GaussianMap.load_state(src)
    assert len(good) > 0

    def bad(name, write):
        p = tmp_path / name
        write(p)
        with pytest.raises(FormatError) as e:
            GaussianMap.load_state(p)
        msg = str(e.value)
        assert "\n" not in msg and str(p) in msg, msg

    z = dict(np.load(src))
    bad("trunc.npz", lambda p: p.write_bytes(src.read_bytes()[:1000]))
    bad("text.npz", lambda p: p.write_text("not a zip"))
    bad("array.npz", lambda p: np.save(open(p, "wb"), np.zeros(3)))
    bad("pickled.npz", lambda p: np.savez(open(p, "wb"), **{**z, "means": np.array([object()] * 2)}))
    bad("nomeans.npz", lambda p: np.savez(open(p, "wb"), **{k: v for k, v in z.items() if k != "means"}))
    bad("shape.npz", lambda p: np.savez(open(p, "wb"), **{**z, "means": z["means"][:1]}))
    bad("nan.npz", lambda p: np.savez(open(p, "wb"), **{**z, "scales": np.full_like(z["scales"], np.nan)}))
    bad("zeroq.npz", lambda p: np.savez(open(p, "wb"), **{**z, "rotations": np.zeros_like(z["rotations"])}))
    bad("format.npz", lambda p: np.savez(open(p, "wb"), **{**z, "__format__": np.array("other")}))


def test_precomputed_prior_errors(tiny_room, tmp_path):
    """A precomputed prior folder: bad prior.json / frame files are one-line PriorErrors naming the file."""
    from slam_core.data import open_sequence
    from slam_core.priors import make_prior
    from slam_core.priors.base import PriorError
    from slam_core.priors.export import export_prior
    from slam_core.priors.precomputed import PrecomputedPrior

    seq = open_sequence(tiny_room)
    root = tmp_path / "prior"
    export_prior(seq, make_prior("simulated:clean", seed=0), root, progress=False)
    f0 = root / "frames" / "000000.npz"
    z = dict(np.load(f0))

    def expect_error(fn, what):
        with pytest.raises(PriorError) as e:
            fn()
        assert "\n" not in str(e.value) and what in str(e.value), str(e.value)

    PrecomputedPrior(root).load_frame(0)
    meta = (root / "prior.json").read_text()
    (root / "prior.json").write_text("[]")
    expect_error(lambda: PrecomputedPrior(root), "prior.json")
    (root / "prior.json").write_text(json.dumps({**json.loads(meta), "width": "64"}))
    expect_error(lambda: PrecomputedPrior(root), "prior.json: 'width'")
    (root / "prior.json").write_text(meta)
    for name, arrays in [("nan", {**z, "depth": np.full_like(z["depth"], np.nan)}),
                         ("negative", {**z, "depth": -np.abs(z["depth"]) - 1}),
                         ("conf", {**z, "conf": z["conf"] + 5}),
                         ("shape", {**z, "depth": z["depth"][:5]}),
                         ("pose", {**z, "T_world_cam": np.zeros(3)}),
                         ("missing", {k: v for k, v in z.items() if k != "conf"})]:
        with open(f0, "wb") as fh:
            np.savez(fh, **arrays)
        expect_error(lambda: PrecomputedPrior(root).load_frame(0), "000000.npz")
    f0.write_bytes(b"PK\x03\x04 truncated")
    expect_error(lambda: PrecomputedPrior(root).load_frame(0), "000000.npz: unreadable")


@pytest.mark.parametrize("case", ["nan-depth", "corrupt-exr", "missing-frame"])
def test_real_process_one_line(case, tiny_room, tmp_path):
    """The same through ``python -m blendslam`` (what the C libraries print on fd 2 included)."""
    seq = tmp_path / "seq"
    shutil.copytree(tiny_room, seq)
    if case == "nan-depth":
        _exr(seq / _f("depth"), "Z", lambda a: a.__setitem__((0, 0), np.nan))
    elif case == "corrupt-exr":
        _truncate(seq / _f("normal"), 0.6)
    else:
        (seq / _f("rgb")).unlink()
    r = run_cli("contact-sheet", seq, "--out", tmp_path / "s.png", "--frames", "6", timeout=120)
    lines = [l for l in r.stderr.splitlines() if l.strip()]
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert lines[0].startswith("blendslam contact-sheet: error: ") and "000003" in lines[0], lines[0]
