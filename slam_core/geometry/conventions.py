"""The one place where Blender camera axes meet blendslam's OpenCV camera axes.

Inside blendslam a camera looks down +z with +x right and +y down (OpenCV). Poses are named
``T_<to>_<from>``: ``T_world_cam`` maps camera coordinates into world coordinates. The world frame is
the Blender world frame (right-handed, +z up, metres). A Blender camera object looks down its local
-z with +y up, so

    T_world_cam = matrix_world @ diag(1, -1, -1, 1).

See docs/conventions.md.
"""

from __future__ import annotations

import numpy as np

#: Maps OpenCV camera coordinates to Blender camera coordinates (and back: it is its own inverse).
BLENDER_CAM_FROM_OPENCV_CAM = np.diag([1.0, -1.0, -1.0, 1.0])


def T_world_cam_from_blender_matrix_world(matrix_world) -> np.ndarray:
    """OpenCV-axes camera pose [4, 4] from a Blender camera object's ``matrix_world``."""
    M = np.asarray(matrix_world, dtype=np.float64).reshape(4, 4)
    return M @ BLENDER_CAM_FROM_OPENCV_CAM


def blender_matrix_world_from_T_world_cam(T_world_cam) -> np.ndarray:
    """Blender camera ``matrix_world`` [4, 4] that realises the OpenCV-axes pose ``T_world_cam``."""
    T = np.asarray(T_world_cam, dtype=np.float64).reshape(4, 4)
    return T @ BLENDER_CAM_FROM_OPENCV_CAM


def make_pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Homogeneous [4, 4] transform from rotation R [3, 3] and translation t [3]."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, float).reshape(3)
    return T
