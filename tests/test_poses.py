"""The one copy of pose algebra (slam_core.geometry.poses), projection / unprojection, frame statuses."""

from __future__ import annotations

import builtins
import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from slam_core.camera import PinholeCamera
from slam_core.geometry import poses
from slam_core.geometry.rotations import matrix_from_quat_wxyz
from slam_core.slam.results import FrameResult, FrameStatus
from tests.conftest import ROOT


def _random_poses(n, seed=0, scale=None):
    rng = np.random.default_rng(seed)
    R = Rotation.random(n, random_state=seed).as_matrix()
    t = rng.normal(0, 3, (n, 3))
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3], T[:, :3, 3] = R, t
    if scale is not None:
        T[:, :3, :3] *= scale
    return T


def test_inverse_compose_relative_and_transform_points():
    T = _random_poses(20)
    I4 = np.tile(np.eye(4), (20, 1, 1))
    np.testing.assert_allclose(T @ poses.inverse(T), I4, atol=1e-12)
    for a, b in zip(T[:-1], T[1:]):
        np.testing.assert_allclose(a @ poses.inverse(a), np.eye(4), atol=1e-12)
        np.testing.assert_allclose(poses.compose(a, poses.relative(a, b)), b, atol=1e-12)
        p = np.random.default_rng(1).normal(size=(7, 3))
        np.testing.assert_allclose(poses.transform_points(poses.inverse(a), poses.transform_points(a, p)), p, atol=1e-12)
    # the batched closed form equals the 2-D one and LU
    np.testing.assert_allclose(poses.inverse(T), np.stack([poses.inverse(x) for x in T]), atol=1e-15)
    np.testing.assert_allclose(poses.inverse(T), poses.inverse_general(T), atol=1e-12)


def test_sim3_scale_split_and_general_inverse():
    R = Rotation.from_rotvec([0.3, -0.2, 0.9]).as_matrix()
    S = poses.sim3(R, np.array([1.0, 2.0, -3.0]), 2.5)
    assert abs(poses.sim3_scale(S) - 2.5) < 1e-12
    T, s = poses.sim3_to_rigid(S)
    assert abs(s - 2.5) < 1e-12 and np.allclose(T[:3, :3], R) and np.allclose(T[:3, 3], [1.0, 2.0, -3.0])
    np.testing.assert_allclose(S @ poses.inverse_general(S), np.eye(4), atol=1e-12)
    assert not np.allclose(S @ poses.inverse(S), np.eye(4), atol=1e-3)  # the closed form is for rigid poses only
    p = np.array([[0.5, -1.0, 2.0]])
    np.testing.assert_allclose(poses.transform_points(S, p), 2.5 * p @ R.T + [1.0, 2.0, -3.0], atol=1e-12)


def test_constant_velocity_repeats_the_motion_and_stays_rigid():
    a, b = _random_poses(2, seed=3)
    c = poses.constant_velocity(a, b)
    np.testing.assert_allclose(poses.relative(b, c), poses.relative(a, b), atol=1e-10)
    # 300 extrapolations from a slightly non-orthonormal start stay rigid with a constant step
    b_bad = b.copy()
    b_bad[:3, :3] *= 1.0 + 1e-6
    prev, last = a, b_bad
    for _ in range(300):
        prev, last = last, poses.constant_velocity(prev, last)
    assert np.all(np.isfinite(last))
    np.testing.assert_allclose(last[:3, :3] @ last[:3, :3].T, np.eye(3), atol=1e-9)


def test_monoem_constant_velocity_is_rigid():
    """MonoEM-GS extrapolated with an unprojected b (a^-1 b) b: round-off grew pose after pose."""
    from slam_core.monoem.pipeline import MonoEMGS

    slam = MonoEMGS.__new__(MonoEMGS)
    a, b = _random_poses(2, seed=4)
    b[:3, :3] *= 1.0 + 1e-4
    slam.poses = {0: a, 1: b}
    for i in range(2, 200):
        slam.poses[i] = slam._const_velocity()
    R = slam.poses[199][:3, :3]
    assert np.all(np.isfinite(R))
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)


def test_unproject_is_the_inverse_of_project():
    cam = PinholeCamera(64, 48, 50.0, 52.0, 31.2, 24.7)
    rng = np.random.default_rng(0)
    uv = rng.uniform([-0.5, -0.5], [63.5, 47.5], (100, 2))
    z = rng.uniform(0.2, 30.0, 100)
    P = cam.unproject(uv, z)
    uv2, z2 = cam.project(P)
    np.testing.assert_allclose(uv2, uv, atol=1e-9)
    np.testing.assert_allclose(z2, z, atol=0)
    depth = rng.uniform(1, 2, (48, 64))
    B = cam.backproject_depth(depth)
    u, v = cam.pixel_grid()
    np.testing.assert_array_equal(B, cam.unproject(np.stack([u, v], -1), depth))
    # float32 input stays float32 (the SLAM systems rely on it)
    assert cam.unproject(uv.astype(np.float32), z.astype(np.float32)).dtype == np.float32


def test_quaternion_matrix_is_one_formula_for_numpy_and_torch():
    q = np.random.default_rng(2).normal(size=(50, 4))
    Rn = matrix_from_quat_wxyz(q)
    np.testing.assert_allclose(Rn, Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix(), atol=1e-12)
    qt = torch.tensor(q, requires_grad=True)
    Rt = matrix_from_quat_wxyz(qt)
    assert isinstance(Rt, torch.Tensor) and Rt.dtype == torch.float64
    np.testing.assert_array_equal(Rt.detach().numpy(), Rn)
    Rt.sum().backward()
    assert torch.isfinite(qt.grad).all()


# ----------------------------------------------------------------------------- frame statuses
@pytest.mark.parametrize("status,lost", [
    (FrameStatus.INIT, False), (FrameStatus.TRACKED, False), (FrameStatus.RELOCALIZED, False),
    (FrameStatus.PRIOR_POSE, False), (FrameStatus.PNP_FAILED, True), (FrameStatus.LOST, True),
])
def test_each_status_is_counted_lost_or_not(status, lost, tmp_path):
    from slam_core.slam.run_folder import write_run

    assert status.is_lost is lost
    r = FrameResult(3, np.eye(4), status.value, False)  # the string form converts
    assert r.status is status and json.dumps(r.status) == json.dumps(status.value)

    class Seq:
        def timestamps(self):
            return np.arange(5, dtype=float)

    class Map:
        def __len__(self):
            return 1

        def save_ply(self, p, sh_degree=0):
            p.write_text("ply")

        def save_state(self, p):
            p.write_text("state")

    class Cfg:
        def to_dict(self):
            return {}

    results = [FrameResult(0, np.eye(4), FrameStatus.INIT, True), r]
    summary = write_run(tmp_path, Seq(), results, Map(), Cfg(), {}, {}, 1.0)
    assert summary["lost"] == int(lost)
    assert json.loads((tmp_path / "timings.json").read_text())["lost_frames"] == ([3] if lost else [])
    assert json.loads((tmp_path / "tracking.json").read_text())[1]["status"] == status.value


def test_an_unknown_status_is_refused():
    with pytest.raises(ValueError):
        FrameResult(0, np.eye(4), "kinda-tracked", False)


def test_slam_core_imports_without_bpy():
    """slam_core never imports bpy: every module imports with bpy made unimportable."""
    code = r"""
import builtins, importlib, pkgutil, sys
real = builtins.__import__
def guard(name, *a, **k):
    if name == "bpy" or name.startswith("bpy.") or name in ("mathutils", "addon_utils"):
        raise ImportError("bpy is blocked in this test")
    return real(name, *a, **k)
builtins.__import__ = guard
import slam_core
names = [m.name for m in pkgutil.walk_packages(slam_core.__path__, "slam_core.")]
for n in names:
    importlib.import_module(n)
print(len(names))
"""
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    assert int(p.stdout.strip()) > 30
    assert builtins.__import__ is not None
