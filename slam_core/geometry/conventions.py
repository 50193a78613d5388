"""The one place where other camera conventions (Blender, OpenGL / nerfstudio, COLMAP pixels) meet
blendslam's OpenCV camera axes.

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


#: nerfstudio / NeRF / OpenGL camera axes (+x right, +y up, looking down -z) are Blender's camera axes.
OPENGL_CAM_FROM_OPENCV_CAM = BLENDER_CAM_FROM_OPENCV_CAM
#: COLMAP and nerfstudio put pixel (0, 0)'s centre at (0.5, 0.5) (the image's corner is the origin);
#: blendslam (OpenCV) puts it at (0, 0): their principal point is ours plus this.
CORNER_PIXEL_OFFSET = 0.5


def opengl_c2w_from_T_world_cam(T_world_cam) -> np.ndarray:
    """nerfstudio's ``transform_matrix`` (camera-to-world, OpenGL camera axes) of OpenCV-axes poses [..., 4, 4]."""
    return np.asarray(T_world_cam, dtype=np.float64) @ OPENGL_CAM_FROM_OPENCV_CAM


def T_world_cam_from_opengl_c2w(c2w) -> np.ndarray:
    """OpenCV-axes poses [..., 4, 4] of nerfstudio ``transform_matrix`` values (3x4 or 4x4)."""
    M = np.asarray(c2w, dtype=np.float64)
    if M.shape[-2:] == (3, 4):
        M = np.concatenate([M, np.broadcast_to([0.0, 0.0, 0.0, 1.0], M.shape[:-2] + (1, 4))], -2)
    return M @ OPENGL_CAM_FROM_OPENCV_CAM


#: Blender camera sensor width (mm) that blendslam's cameras use (any value works; it fixes the lens).
SENSOR_WIDTH_MM = 36.0
#: fx and fy may differ by this fraction of fx and still be drawn as a square-pixel Blender camera.
SQUARE_PIXEL_RTOL = 1e-3


def blender_camera_from_intrinsics(camera, sensor_width: float = SENSOR_WIDTH_MM) -> dict:
    """Blender camera-data settings whose projection is the pinhole ``camera`` (square pixels, any
    principal point): sensor_fit HORIZONTAL, sensor width S, then

        fx = lens / S * W,   cx = W/2 - 0.5 - shift_x * W,   cy = H/2 - 0.5 + shift_y * W

    (OpenCV pixel centres; docs/conventions.md). Raises ValueError when fx and fy differ by more than
    ``SQUARE_PIXEL_RTOL`` of fx."""
    if abs(camera.fx - camera.fy) > SQUARE_PIXEL_RTOL * camera.fx:
        raise ValueError(f"Blender cameras have square pixels; this camera has fx {camera.fx:.3f} != fy {camera.fy:.3f}")
    return {"sensor_fit": "HORIZONTAL", "sensor_width": float(sensor_width),
            "lens": float(camera.fx * sensor_width / camera.width),
            "shift_x": float((camera.width / 2 - 0.5 - camera.cx) / camera.width),
            "shift_y": float((camera.cy - (camera.height / 2 - 0.5)) / camera.width)}
