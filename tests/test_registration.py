import numpy as np
import pytest

from slam_core.camera import PinholeCamera
from slam_core.geometry.lie import se3_exp
from slam_core.registration import (
    PointSet, RegistrationError, colored_icp, icp_point_to_plane, pnp_ransac,
)
import torch


def known_T(seed=0, rot=0.05, trans=0.05):
    g = torch.Generator().manual_seed(seed)
    tau = torch.cat([torch.randn(3, generator=g) * trans, torch.randn(3, generator=g) * rot]).double()
    return se3_exp(tau).numpy()


def box_scene(n=6000, seed=0):
    """Points on the inside of a 2 x 2 x 2 box with a textured colour pattern."""
    rng = np.random.default_rng(seed)
    face = rng.integers(0, 6, n)
    uv = rng.uniform(-1, 1, (n, 2))
    P = np.zeros((n, 3))
    axis, sign = face // 2, np.where(face % 2 == 0, -1.0, 1.0)
    for k in range(3):
        m = axis == k
        others = [a for a in range(3) if a != k]
        P[m, k] = sign[m]
        P[m, others[0]], P[m, others[1]] = uv[m, 0], uv[m, 1]
    C = 0.5 + 0.5 * np.stack([np.sin(5 * P[:, 0] + 2 * P[:, 1]), np.cos(4 * P[:, 1] - P[:, 2]),
                              np.sin(3 * P[:, 2] + P[:, 0])], 1)
    return PointSet(P, colors=C)


def test_point_to_plane_icp_recovers_transform():
    tgt = box_scene().with_normals(radius=0.15)
    T = known_T()
    src = box_scene(seed=1).transformed(np.linalg.inv(T))  # source frame: target = T @ source
    r = icp_point_to_plane(src, tgt, max_dist=0.2)
    assert r.fitness > 0.9
    np.testing.assert_allclose(r.T_target_source, T, atol=5e-3)


def test_colored_icp_recovers_transform():
    tgt = box_scene()
    T = known_T(seed=3)
    src = box_scene(seed=4).transformed(np.linalg.inv(T))
    r = colored_icp(src, tgt, voxels=(0.08, 0.04))
    np.testing.assert_allclose(r.T_target_source, T, atol=1e-2)
    with pytest.raises(RegistrationError, match="colours"):
        colored_icp(PointSet(src.points), tgt)


def test_pnp_ransac_with_outliers():
    cam = PinholeCamera(320, 240, 260.0, 260.0, 159.5, 119.5)
    rng = np.random.default_rng(0)
    Pw = rng.uniform([-2, -1.5, 3], [2, 1.5, 8], (200, 3))
    T_cw = known_T(seed=5, rot=0.1, trans=0.3)
    Pc = Pw @ T_cw[:3, :3].T + T_cw[:3, 3]
    uv, _ = cam.project(Pc)
    uv[:40] += rng.uniform(-60, 60, (40, 2))  # 20% outliers
    r = pnp_ransac(Pw, uv, cam)
    inl = set(r.inliers.tolist())
    assert r.ok and set(range(40, 200)) <= inl
    small = {i for i in range(40) if np.abs(uv[i] - cam.project(Pc[i])[0]).max() < 5.0}
    assert inl & set(range(40)) <= small  # only outliers that landed within the threshold pass
    np.testing.assert_allclose(r.T_cam_world, T_cw, atol=1e-2)  # a few outliers fell inside 5 px
    assert not pnp_ransac(Pw[:4], uv[:4], cam).ok  # too few points: a recorded failure, no exception
    with pytest.raises(RegistrationError):
        pnp_ransac(Pw, uv[:10], cam)


def test_voxel_downsample_and_normals():
    s = box_scene()
    d = s.voxel_downsample(0.1)
    assert 100 < len(d) < len(s) and d.colors is not None
    n = s.with_normals(radius=0.15, toward=np.zeros(3)).normals
    # inside a box, normals oriented towards the centre point inwards: n . p < 0
    assert np.mean(np.sum(n * s.points, 1) < 0) > 0.95
