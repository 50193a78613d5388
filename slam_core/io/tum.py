"""TUM trajectory files: ``timestamp tx ty tz qx qy qz qw`` (camera-to-world, quaternion w LAST).

Inside blendslam quaternions are w first; the reorder happens here and nowhere else.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from slam_core.errors import FormatError
from slam_core.geometry.rotations import matrix_from_quat_wxyz, quat_wxyz_from_matrix


def format_tum_lines(timestamps: np.ndarray, T_world_cam: np.ndarray) -> list[str]:
    """One TUM line per pose. timestamps: [N]; T_world_cam: [N, 4, 4]."""
    T = np.asarray(T_world_cam, dtype=np.float64).reshape(-1, 4, 4)
    q = quat_wxyz_from_matrix(T[:, :3, :3])
    lines = []
    for t, Ti, qi in zip(np.asarray(timestamps, float), T, q):
        x, y, z = Ti[:3, 3]
        lines.append(f"{t:.6f} {x:.9f} {y:.9f} {z:.9f} {qi[1]:.9f} {qi[2]:.9f} {qi[3]:.9f} {qi[0]:.9f}")
    return lines


def write_tum(path, timestamps: np.ndarray, T_world_cam: np.ndarray, header: str | None = None) -> None:
    lines = ([f"# {header}"] if header else []) + format_tum_lines(timestamps, T_world_cam)
    Path(path).write_text("\n".join(lines) + "\n")


#: A quaternion whose norm is within this of 1 is normalised; further off (zero included) it is refused.
QUAT_NORM_TOL = 1e-2


def read_text_file(path, what: str = "text file") -> str:
    """The whole file as text; a missing, unreadable or binary file is a one-line FormatError."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise FormatError(f"{path}: cannot read {what} ({e.strerror or e})") from None
    if b"\0" in raw:
        raise FormatError(f"{path}: not a {what} (binary data)")
    try:
        return raw.decode("utf-8-sig")  # a byte-order mark (Windows editors) is not part of the text
    except UnicodeDecodeError as e:
        raise FormatError(f"{path}: not a {what} (invalid UTF-8 at byte {e.start})") from None


def read_json_file(path, error=FormatError, expect: type = dict):
    """A JSON file's value (of type ``expect``); missing, unreadable, binary, not JSON, nested too deeply
    or of another type: one line naming the file, as ``error`` (FormatError, or DatasetError for a
    sequence's own files)."""
    import json

    path = Path(path)
    try:
        d = json.loads(read_text_file(path, "JSON file"))
    except FormatError as e:
        raise error(str(e)) from None
    except json.JSONDecodeError as e:
        raise error(f"{path}: not valid JSON ({e.msg}, line {e.lineno})") from None
    except RecursionError:
        raise error(f"{path}: JSON nested too deeply") from None
    if not isinstance(d, expect):
        raise error(f"{path}: expected a JSON {'object' if expect is dict else expect.__name__}, "
                    f"found {type(d).__name__}")
    return d


def unit_quaternion(q_wxyz: np.ndarray, where: str) -> np.ndarray:
    """``q`` normalised; a non-finite quaternion or one whose norm is not 1 within QUAT_NORM_TOL
    (a zero quaternion, a scaled one) is a FormatError naming ``where`` (file:line)."""
    q = np.asarray(q_wxyz, float)
    n = float(np.linalg.norm(q))
    if not np.all(np.isfinite(q)):
        raise FormatError(f"{where}: non-finite quaternion")
    if abs(n - 1.0) > QUAT_NORM_TOL:
        raise FormatError(f"{where}: quaternion (qx qy qz qw) has norm {n:.6g}, not 1")
    return q / n


def read_tum(path, unique_stamps: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM trajectory. Returns (timestamps [N], T_world_cam [N, 4, 4]).

    Every value must be finite and every quaternion unit (within QUAT_NORM_TOL; it is normalised).
    ``unique_stamps``: refuse a timestamp that repeats (two poses for one time). Real motion-capture
    ground truth has a few millisecond-rounded repeats, so the default keeps them."""
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: trajectory file not found")
    stamps, poses, seen = [], [], {}
    for lineno, line in enumerate(read_text_file(path, "TUM trajectory").splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.replace(",", " ").split()
        if len(parts) != 8:
            raise FormatError(f"{path}:{lineno}: expected 8 numbers (t tx ty tz qx qy qz qw), got {len(parts)}")
        try:
            v = np.array([float(p) for p in parts])
        except ValueError:
            raise FormatError(f"{path}:{lineno}: not a number in {line[:80]!r}") from None
        if not np.all(np.isfinite(v)):
            raise FormatError(f"{path}:{lineno}: non-finite value")
        if unique_stamps:
            if v[0] in seen:
                raise FormatError(f"{path}:{lineno}: timestamp {parts[0]} repeats line {seen[v[0]]}")
            seen[v[0]] = lineno
        q = unit_quaternion(np.array([v[7], v[4], v[5], v[6]]), f"{path}:{lineno}")
        T = np.eye(4)
        T[:3, :3] = matrix_from_quat_wxyz(q)
        T[:3, 3] = v[1:4]
        stamps.append(v[0])
        poses.append(T)
    return np.array(stamps), np.array(poses).reshape(-1, 4, 4)
