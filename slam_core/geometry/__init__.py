"""Geometry: rotations (quaternions w first), camera-axis conventions."""

from slam_core.geometry.rotations import (
    matrix_from_quat_wxyz,
    quat_wxyz_from_matrix,
    look_at_rotation,
)
from slam_core.geometry.conventions import (
    BLENDER_CAM_FROM_OPENCV_CAM,
    T_world_cam_from_blender_matrix_world,
    blender_matrix_world_from_T_world_cam,
    make_pose,
)

__all__ = [
    "matrix_from_quat_wxyz",
    "quat_wxyz_from_matrix",
    "look_at_rotation",
    "BLENDER_CAM_FROM_OPENCV_CAM",
    "T_world_cam_from_blender_matrix_world",
    "blender_matrix_world_from_T_world_cam",
    "make_pose",
]
