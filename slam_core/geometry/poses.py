"""SE(3) / Sim(3) pose algebra on homogeneous [..., 4, 4] numpy matrices: the one copy.

Poses are named ``T_<to>_<from>`` (``T_world_cam`` maps camera coordinates into the world). A Sim(3)
is stored as ``[[s R, t], [0, 1]]``: it maps ``x -> s R x + t``. Every SLAM system, reader, metric
and exporter composes, inverts and applies poses through these functions, so they agree to the bit.
"""

from __future__ import annotations

import numpy as np

from slam_core.geometry.rotations import nearest_rotation


def make_pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Homogeneous [4, 4] transform from rotation R [3, 3] and translation t [3]."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, float).reshape(3)
    return T


def sim3(R: np.ndarray, t: np.ndarray, s: float) -> np.ndarray:
    """[4, 4] similarity ``x -> s R x + t``."""
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = s * R, t
    return T


def sim3_scale(S: np.ndarray) -> float:
    """The scale s of a Sim(3) ``[[s R, t], [0, 1]]`` (cube root of det(s R); 1 for a rigid pose)."""
    return float(np.cbrt(np.linalg.det(S[:3, :3])))


def sim3_to_rigid(S: np.ndarray) -> tuple[np.ndarray, float]:
    """Split a Sim(3) into the rigid pose with the same rotation and translation, and its scale."""
    s = sim3_scale(S)
    T = np.array(S, dtype=np.float64, copy=True)
    T[:3, :3] /= s
    return T, s


def inverse(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid pose [4, 4] or [N, 4, 4] in closed form (R^T, -R^T t). For a Sim(3) (or a
    pose whose rotation may have drifted off SO(3)) use :func:`inverse_general`."""
    T = np.asarray(T, dtype=np.float64)
    if T.ndim == 2:
        R, t = T[:3, :3], T[:3, 3]
        out = np.eye(4)
        out[:3, :3], out[:3, 3] = R.T, -R.T @ t
        return out
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def inverse_general(T: np.ndarray) -> np.ndarray:
    """Inverse of any invertible [..., 4, 4] transform (Sim(3), affine): LU, not a closed form."""
    return np.linalg.inv(T)


def compose(*Ts: np.ndarray) -> np.ndarray:
    """``Ts[0] @ Ts[1] @ ...`` (e.g. ``compose(T_world_a, T_a_b) == T_world_b``)."""
    out = Ts[0]
    for T in Ts[1:]:
        out = out @ T
    return out


def relative(T_world_a: np.ndarray, T_world_b: np.ndarray) -> np.ndarray:
    """``T_a_b = T_world_a^-1 T_world_b`` for rigid poses."""
    return inverse(T_world_a) @ T_world_b


def rigidify(T: np.ndarray) -> np.ndarray:
    """A copy of the pose [4, 4] with its rotation projected onto SO(3) (SVD). Composing poses (a
    constant-velocity chain, repeated updates) lets round-off in R grow geometrically; this keeps
    R^T the inverse of R."""
    out = np.array(T, dtype=np.float64, copy=True)
    out[:3, :3] = nearest_rotation(out[:3, :3])
    return out


def transform_points(T_dst_src: np.ndarray, p_src: np.ndarray) -> np.ndarray:
    """Points [..., 3] in frame ``src`` -> frame ``dst`` (``p @ A^T + t``, A = R or s R; the points cast to the
    result's type first and ``t`` added in place: the same values with two fewer temporaries)."""
    T = np.asarray(T_dst_src)
    p = np.asarray(p_src)
    out = p.astype(np.result_type(p.dtype, T.dtype), copy=False) @ T[:3, :3].T
    out += T[:3, 3]
    return out


def constant_velocity(T_world_prev: np.ndarray, T_world_last: np.ndarray) -> np.ndarray:
    """The next pose if the camera repeats its last motion, ``T_last (T_prev^-1 T_last)``, made rigid
    (round-off in R is otherwise amplified pose after pose, see :func:`rigidify`)."""
    return rigidify(T_world_last @ (inverse(T_world_prev) @ T_world_last))
