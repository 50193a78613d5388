"""Geometry: rotations (quaternions w first), SE(3)/Sim(3) pose algebra, camera-axis conventions."""

from slam_core.geometry.rotations import (
    matrix_from_quat_wxyz,
    quat_wxyz_from_matrix,
    look_at_rotation,
)
from slam_core.geometry.poses import (
    compose,
    constant_velocity,
    inverse,
    inverse_general,
    make_pose,
    relative,
    rigidify,
    sim3,
    sim3_scale,
    sim3_to_rigid,
    transform_points,
)
from slam_core.geometry.conventions import (
    BLENDER_CAM_FROM_OPENCV_CAM,
    T_world_cam_from_blender_matrix_world,
    blender_camera_from_intrinsics,
    blender_matrix_world_from_T_world_cam,
)

__all__ = [
    "matrix_from_quat_wxyz",
    "quat_wxyz_from_matrix",
    "look_at_rotation",
    "compose",
    "constant_velocity",
    "inverse",
    "inverse_general",
    "make_pose",
    "relative",
    "rigidify",
    "sim3",
    "sim3_scale",
    "sim3_to_rigid",
    "transform_points",
    "BLENDER_CAM_FROM_OPENCV_CAM",
    "T_world_cam_from_blender_matrix_world",
    "blender_camera_from_intrinsics",
    "blender_matrix_world_from_T_world_cam",
]
