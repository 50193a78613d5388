import numpy as np
import pytest

from slam_core.geometry import (
    T_world_cam_from_blender_matrix_world,
    blender_matrix_world_from_T_world_cam,
    look_at_rotation,
    make_pose,
    matrix_from_quat_wxyz,
    quat_wxyz_from_matrix,
)


def random_rotation(rng):
    q = rng.normal(size=4)
    return matrix_from_quat_wxyz(q / np.linalg.norm(q))


def test_quaternion_roundtrip_w_first():
    rng = np.random.default_rng(0)
    for _ in range(50):
        R = random_rotation(rng)
        q = quat_wxyz_from_matrix(R)
        assert q[0] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-12
        np.testing.assert_allclose(matrix_from_quat_wxyz(q), R, atol=1e-12)
    # 90 degrees about z: w = cos 45, z = sin 45 (w first)
    Rz = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
    np.testing.assert_allclose(quat_wxyz_from_matrix(Rz), [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-12)


def test_look_at_is_opencv():
    R = look_at_rotation([0, 0, 0], [0, 5, 0])  # look along world +y, z up
    np.testing.assert_allclose(R[:, 2], [0, 1, 0], atol=1e-12)  # optical axis
    np.testing.assert_allclose(R[:, 1], [0, 0, -1], atol=1e-12)  # image y points down in the world
    assert np.isclose(np.linalg.det(R), 1.0)
    with pytest.raises(ValueError):
        look_at_rotation([1, 1, 1], [1, 1, 1])


def test_blender_conversion_is_an_involution_and_flips_y_z():
    rng = np.random.default_rng(1)
    T = make_pose(random_rotation(rng), rng.normal(size=3))
    M = blender_matrix_world_from_T_world_cam(T)
    np.testing.assert_allclose(T_world_cam_from_blender_matrix_world(M), T, atol=1e-12)
    # Blender's camera looks down its local -z: that is OpenCV's +z
    np.testing.assert_allclose(-M[:3, 2], T[:3, 2], atol=1e-12)
    # its local +y is the image's up, OpenCV's +y the image's down; x is right in both
    np.testing.assert_allclose(M[:3, 1], -T[:3, 1], atol=1e-12)
    np.testing.assert_allclose(M[:3, 0], T[:3, 0], atol=1e-12)
    np.testing.assert_allclose(M[:3, 3], T[:3, 3])
    assert np.isclose(np.linalg.det(M[:3, :3]), 1.0)


def test_a_world_point_lands_where_both_camera_models_see_it():
    """No bpy: a point at OpenCV pixel (u, v) (right of and below the principal point) seen from the
    Blender camera's local frame is right (+x) and up-negative (-y), in front (-z)."""
    from slam_core.camera import PinholeCamera
    from slam_core.geometry.poses import inverse, transform_points

    rng = np.random.default_rng(2)
    cam = PinholeCamera(160, 120, 140.0, 140.0, 79.5, 59.5)
    T = make_pose(random_rotation(rng), rng.normal(size=3))
    uv, z = np.array([[130.0, 100.0]]), np.array([3.0])
    X = transform_points(T, cam.unproject(uv, z))          # the world point
    p_b = transform_points(inverse(blender_matrix_world_from_T_world_cam(T)), X)[0]
    assert p_b[2] < 0                                       # in front of a Blender camera
    np.testing.assert_allclose(p_b[0] / -p_b[2], (uv[0, 0] - cam.cx) / cam.fx, atol=1e-12)
    np.testing.assert_allclose(p_b[1] / -p_b[2], -(uv[0, 1] - cam.cy) / cam.fy, atol=1e-12)


def test_blender_camera_projects_like_the_pinhole_model():
    """A Blender camera built from K and T_world_cam puts world points where K projects them."""
    bpy = pytest.importorskip("bpy")
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector

    from slam_core.camera import PinholeCamera
    from synth.blender.scene import add_camera, reset_scene, set_camera_pose

    scene = reset_scene()
    cam = PinholeCamera(200, 120, 150.0, 150.0, 93.7, 64.2)  # principal point off centre
    co = add_camera(scene, cam, clip_end=100)
    rng = np.random.default_rng(3)
    T = make_pose(look_at_rotation([1.0, -2.0, 1.5], [0.3, 1.0, 0.8]), [1.0, -2.0, 1.5])
    set_camera_pose(co, T)
    bpy.context.view_layer.update()
    np.testing.assert_allclose(T_world_cam_from_blender_matrix_world(co.matrix_world), T, atol=1e-5)
    for _ in range(20):
        p_cam = np.array([rng.uniform(-1, 1), rng.uniform(-0.6, 0.6), rng.uniform(1, 6)])
        p_world = T[:3, :3] @ p_cam + T[:3, 3]
        uv, z = cam.project(p_cam)
        ndc = world_to_camera_view(scene, co, Vector(p_world.tolist()))
        # Blender: x right from the left edge, y up from the bottom edge, continuous coordinates
        u_bl = ndc.x * cam.width - 0.5
        v_bl = (1 - ndc.y) * cam.height - 0.5
        assert abs(u_bl - uv[0]) < 1e-3 and abs(v_bl - uv[1]) < 1e-3
        assert abs(ndc.z - z) < 1e-4
