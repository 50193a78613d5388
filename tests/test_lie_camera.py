import numpy as np
import pytest
import torch

from slam_core.camera import PinholeCamera
from slam_core.errors import FormatError
from slam_core.geometry.lie import se3_exp, so3_exp, umeyama


def test_se3_exp_against_scipy_translation_first():
    """Exp([rho, theta]) = [[R, V rho], [0, 1]], R = scipy's rotation of the rotation vector theta (tiny
    angles through the series), V = I + B [theta]x + C [theta]x^2."""
    from scipy.spatial.transform import Rotation

    g = torch.Generator().manual_seed(0)
    tau = torch.randn(50, 6, generator=g, dtype=torch.float64)
    tau[:, 3:] = tau[:, 3:] / torch.linalg.norm(tau[:, 3:], dim=1, keepdim=True) * torch.rand(50, 1, generator=g, dtype=torch.float64) * 3.0
    tau[:5, 3:] *= 1e-9
    T = se3_exp(tau).numpy()
    R_ref = Rotation.from_rotvec(tau[:, 3:].numpy()).as_matrix()
    np.testing.assert_allclose(T[:, :3, :3], R_ref, atol=1e-12)
    np.testing.assert_allclose(so3_exp(tau[:, 3:]).numpy(), R_ref, atol=1e-12)
    for k in range(50):
        w, rho = tau[k, 3:].numpy(), tau[k, :3].numpy()
        th = np.linalg.norm(w)
        W = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        B = (1 - np.cos(th)) / th**2 if th > 1e-6 else 0.5
        C = (th - np.sin(th)) / th**3 if th > 1e-6 else 1 / 6
        np.testing.assert_allclose(T[k, :3, 3], (np.eye(3) + B * W + C * W @ W) @ rho, atol=1e-12)
        np.testing.assert_allclose(T[k, 3], [0, 0, 0, 1])
    # translation first: a pure translation tangent moves the origin by rho
    t = se3_exp(torch.tensor([1.0, 2.0, 3.0, 0, 0, 0], dtype=torch.float64))
    torch.testing.assert_close(t[:3, 3], torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64))


def test_pose_gradient_matches_monogs_jacobian():
    """d p_c / d rho = I and d p_c / d theta = -[p_c]x for T <- Exp(tau) T at tau = 0."""
    p = torch.tensor([0.3, -0.2, 2.0], dtype=torch.float64)
    tau = torch.zeros(6, dtype=torch.float64, requires_grad=True)
    J = torch.autograd.functional.jacobian(lambda t: (se3_exp(t) @ torch.cat([p, torch.ones(1, dtype=p.dtype)]))[:3], tau)
    torch.testing.assert_close(J[:, :3], torch.eye(3, dtype=torch.float64))
    px = torch.tensor([[0, -p[2], p[1]], [p[2], 0, -p[0]], [-p[1], p[0], 0]], dtype=torch.float64)
    torch.testing.assert_close(J[:, 3:], -px)


@pytest.mark.parametrize("with_scale", [False, True])
def test_umeyama_recovers_known_transform(with_scale):
    rng = np.random.default_rng(2)
    src = rng.normal(size=(100, 3))
    R = so3_exp(torch.tensor([0.3, -0.5, 1.1], dtype=torch.float64)).numpy()
    s = 2.5 if with_scale else 1.0
    t = np.array([1.0, -2.0, 0.5])
    dst = s * src @ R.T + t + rng.normal(scale=1e-9, size=src.shape)
    R2, t2, s2 = umeyama(src, dst, with_scale)
    np.testing.assert_allclose(R2, R, atol=1e-8)
    np.testing.assert_allclose(t2, t, atol=1e-8)
    assert abs(s2 - s) < 1e-8
    with pytest.raises(ValueError):
        umeyama(src[:2], dst[:2], True)


def test_camera_resize_and_crop_keep_pixel_centres():
    cam = PinholeCamera(640, 480, 525.0, 525.0, 319.5, 239.5)
    half = cam.resized(320, 240)
    assert (half.fx, half.cx, half.cy) == (262.5, 159.5, 119.5)
    # a 3D point projects to the same place in the resized image (up to the scale)
    p = np.array([0.3, -0.1, 2.0])
    uv, _ = cam.project(p)
    uv2, _ = half.project(p)
    np.testing.assert_allclose((uv + 0.5) / 2 - 0.5, uv2)
    crop = cam.cropped(10, 20, 600, 400)
    uv3, _ = crop.project(p)
    np.testing.assert_allclose(uv - [10, 20], uv3)
    with pytest.raises(FormatError):
        cam.cropped(100, 0, 600, 480)
    with pytest.raises(FormatError, match="positive"):
        PinholeCamera(64, 48, -1.0, 1.0, 31.5, 23.5)
    with pytest.raises(FormatError, match="outside"):
        PinholeCamera(64, 48, 50.0, 50.0, 100.0, 23.5)


def _angle_deg(A, B):
    return float(np.degrees(np.arccos(np.clip((np.trace(A.T @ B) - 1) / 2, -1, 1))))


def _poses_and_estimate(P, R_true, s_true, t_true, rng, pos_noise, rot_noise):
    """Ground-truth poses at P (each looking a random way) and an estimate in another frame,
    x_gt = s R x_est + t, with noise on the estimate's positions and orientations."""
    def rotation_from_axis_angle(w):
        return so3_exp(torch.as_tensor(w, dtype=torch.float64)).numpy()

    n = len(P)
    G = np.tile(np.eye(4), (n, 1, 1))
    G[:, :3, 3] = P
    G[:, :3, :3] = [rotation_from_axis_angle(rng.normal(size=3)) for _ in range(n)]
    E = np.tile(np.eye(4), (n, 1, 1))
    E[:, :3, 3] = ((P + rng.normal(scale=pos_noise, size=P.shape)) - t_true) @ R_true / s_true
    E[:, :3, :3] = [R_true.T @ rotation_from_axis_angle(rng.normal(scale=rot_noise, size=3)) @ g for g in G[:, :3, :3]]
    return G, E


def test_umeyama_poses_pins_the_rotation_about_a_straight_path():
    """Ten poses on a 25 cm line with 1.4 cm of position noise: the positions leave the turn about the
    line to noise (Umeyama tens of degrees off), the orientations pin it; on a well-spread path the
    answer is Umeyama's."""
    from slam_core.geometry.lie import umeyama_poses

    rng = np.random.default_rng(0)
    R_true = so3_exp(torch.tensor([0.4, 1.0, -0.3], dtype=torch.float64)).numpy()
    s_true, t_true = 1.7, np.array([0.5, -1.0, 2.0])
    line = np.stack([np.linspace(0, 0.25, 10), np.zeros(10), np.zeros(10)], 1)
    G, E = _poses_and_estimate(line, R_true, s_true, t_true, rng, 0.014, np.radians(0.5))
    R0, _, _ = umeyama(E[:, :3, 3], G[:, :3, 3], True)
    R, t, s, info = umeyama_poses(E, G, True)
    assert _angle_deg(R0, R_true) > 10  # what positions alone give here
    assert _angle_deg(R, R_true) < 1.0 and abs(s / s_true - 1) < 0.2
    assert info["spread"][1] < info["residual"] and info["rotation_change_deg"] > 10
    # a well-spread path (1 m, 1 cm noise): the positions decide, the orientations barely move it
    cloud = rng.normal(size=(50, 3))
    G, E = _poses_and_estimate(cloud, R_true, s_true, t_true, rng, 0.01, np.radians(2.0))
    R0, t0, s0 = umeyama(E[:, :3, 3], G[:, :3, 3], True)
    R, t, s, info = umeyama_poses(E, G, True)
    assert info["rotation_change_deg"] < 0.1 and abs(s - s0) < 1e-3 * s0
    np.testing.assert_allclose(t, t0, atol=1e-3)
    # exact poses: the exact transform, with or without scale
    G, E = _poses_and_estimate(line, R_true, 1.0, t_true, rng, 0.0, 0.0)
    for with_scale in (False, True):
        R, t, s, _ = umeyama_poses(E, G, with_scale)
        np.testing.assert_allclose(R, R_true, atol=1e-8)
        np.testing.assert_allclose(t, t_true, atol=1e-8)
        assert abs(s - 1) < 1e-8
    with pytest.raises(ValueError):
        umeyama_poses(E[:, :3], G[:, :3], True)
