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


def read_tum(path) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM trajectory. Returns (timestamps [N], T_world_cam [N, 4, 4])."""
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: trajectory file not found")
    stamps, poses = [], []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.replace(",", " ").split()
        if len(parts) != 8:
            raise FormatError(f"{path}:{lineno}: expected 8 numbers (t tx ty tz qx qy qz qw), got {len(parts)}")
        try:
            v = np.array([float(p) for p in parts])
        except ValueError:
            raise FormatError(f"{path}:{lineno}: not a number in {line!r}") from None
        if not np.all(np.isfinite(v)):
            raise FormatError(f"{path}:{lineno}: non-finite value")
        T = np.eye(4)
        T[:3, :3] = matrix_from_quat_wxyz(np.array([v[7], v[4], v[5], v[6]]))
        T[:3, 3] = v[1:4]
        stamps.append(v[0])
        poses.append(T)
    return np.array(stamps), np.array(poses).reshape(-1, 4, 4)
