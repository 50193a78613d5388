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
