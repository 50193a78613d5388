"""Rotation helpers. Inside blendslam quaternions are always ``(w, x, y, z)``."""

from __future__ import annotations

import numpy as np


def quat_wxyz_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w >= 0, from a rotation matrix.

    R: [..., 3, 3] -> [..., 4]. Uses the numerically stable branch on the largest diagonal term.
    """
    R = np.asarray(R, dtype=np.float64)
    batch = R.shape[:-2]
    R = R.reshape(-1, 3, 3)
    m = lambda r, c: R[:, r, c]  # noqa: E731
    tr = m(0, 0) + m(1, 1) + m(2, 2)
    b0 = tr > 0
    b1 = ~b0 & (m(0, 0) > m(1, 1)) & (m(0, 0) > m(2, 2))
    b2 = ~b0 & ~b1 & (m(1, 1) > m(2, 2))
    b3 = ~(b0 | b1 | b2)  # (also where R holds NaN, as the comparisons are false)
    q = np.empty((R.shape[0], 4))
    # each branch over its matrices at once: the same operations in the same order as one matrix at a time
    for b, big, rest in ((b0, None, None), (b1, 0, (1, 2)), (b2, 1, (0, 2)), (b3, 2, (0, 1))):
        if not b.any():
            continue
        M = R[b]
        e = lambda r, c: M[:, r, c]  # noqa: E731
        if big is None:
            s = np.sqrt(tr[b] + 1.0) * 2.0
            q[b] = np.stack([0.25 * s, (e(2, 1) - e(1, 2)) / s, (e(0, 2) - e(2, 0)) / s, (e(1, 0) - e(0, 1)) / s], 1)
            continue
        s = np.sqrt(1.0 + e(big, big) - e(rest[0], rest[0]) - e(rest[1], rest[1])) * 2.0
        if big == 0:
            q[b] = np.stack([(e(2, 1) - e(1, 2)) / s, 0.25 * s, (e(0, 1) + e(1, 0)) / s, (e(0, 2) + e(2, 0)) / s], 1)
        elif big == 1:
            q[b] = np.stack([(e(0, 2) - e(2, 0)) / s, (e(0, 1) + e(1, 0)) / s, 0.25 * s, (e(1, 2) + e(2, 1)) / s], 1)
        else:
            q[b] = np.stack([(e(1, 0) - e(0, 1)) / s, (e(0, 2) + e(2, 0)) / s, (e(1, 2) + e(2, 1)) / s, 0.25 * s], 1)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1.0
    return q.reshape(*batch, 4)


def matrix_from_quat_wxyz(q):
    """Rotation matrix from a quaternion (w, x, y, z); q: [..., 4] -> [..., 3, 3]. Normalises q (any
    norm > 0). A numpy input gives float64 numpy; a torch tensor gives a tensor of its dtype, and the
    result is differentiable (the rasterizer's projection uses this one formula too)."""
    if type(q).__module__.startswith("torch"):
        import torch

        q = q / torch.linalg.norm(q, dim=-1, keepdim=True)
        stack = lambda parts: torch.stack(parts, -1)  # noqa: E731
    else:
        q = np.asarray(q, dtype=np.float64)
        q = q / np.linalg.norm(q, axis=-1, keepdims=True)
        stack = lambda parts: np.stack(parts, axis=-1)  # noqa: E731
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
    ])
    return R.reshape(*q.shape[:-1], 3, 3)


def look_at_rotation(eye: np.ndarray, target: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0),
                     roll: float = 0.0) -> np.ndarray:
    """R_world_cam for an OpenCV camera (x right, y down, z forward) at ``eye`` looking at ``target``.

    ``up`` is the world up direction; ``roll`` (radians) turns the camera about its optical axis.
    """
    eye = np.asarray(eye, float)
    z = np.asarray(target, float) - eye
    n = np.linalg.norm(z)
    if n < 1e-9:
        raise ValueError("look_at_rotation: eye and target coincide")
    z /= n
    up = np.asarray(up, float)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6:  # looking straight up or down: pick any perpendicular
        x = np.cross(z, [1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=1)
    if roll:
        c, s = np.cos(roll), np.sin(roll)
        R = R @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return R


def nearest_rotation(R: np.ndarray) -> np.ndarray:
    """The rotation closest to a 3x3 matrix in the Frobenius norm (SVD, det +1). Composing poses
    (a constant-velocity chain, repeated left updates) lets round-off grow geometrically; this
    keeps R^T the inverse of R."""
    U, _, Vt = np.linalg.svd(np.asarray(R, np.float64))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt
