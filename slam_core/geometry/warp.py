"""Depth consistency between two views with known poses."""

from __future__ import annotations

import numpy as np

from slam_core.camera import PinholeCamera
from slam_core.geometry.poses import inverse_general, transform_points


def depth_warp_residuals(depth_i: np.ndarray, T_world_i: np.ndarray, depth_j: np.ndarray, T_world_j: np.ndarray,
                         camera: PinholeCamera, stride: int = 1) -> np.ndarray:
    """|z_j(bilinear at the projection) - z of the point| for every valid pixel of view i that lands
    inside view j where all four neighbouring depths are valid. Returns the residuals [M] in metres.
    """
    d = depth_i[::stride, ::stride]
    u, v = camera.pixel_grid()
    u, v = u[::stride, ::stride], v[::stride, ::stride]
    m = d > 0
    z = d[m]
    P = camera.unproject(np.stack([u[m], v[m]], 1), z)
    Q = transform_points(inverse_general(T_world_j) @ T_world_i, P)
    uv, zq = camera.project(Q)
    W, H = camera.width, camera.height
    ok = (zq > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < W - 1) & (uv[:, 1] >= 0) & (uv[:, 1] < H - 1)
    uq, vq, zq = uv[ok, 0], uv[ok, 1], zq[ok]
    x0, y0 = np.floor(uq).astype(int), np.floor(vq).astype(int)
    a, b = uq - x0, vq - y0
    n = [depth_j[y0, x0], depth_j[y0, x0 + 1], depth_j[y0 + 1, x0], depth_j[y0 + 1, x0 + 1]]
    valid = np.all([c > 0 for c in n], axis=0)
    dj = (1 - a) * (1 - b) * n[0] + a * (1 - b) * n[1] + (1 - a) * b * n[2] + a * b * n[3]
    return np.abs(dj - zq)[valid]
