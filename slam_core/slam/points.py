"""From a prior's prediction to observation points: subsample, confidence filter, normals, colours."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Observation:
    pts: np.ndarray      # [M, 3] camera frame
    normals: np.ndarray  # [M, 3] camera frame, facing the camera
    colors: np.ndarray   # [M, 3] in [0, 1]
    conf: np.ndarray     # [M]
    uv: np.ndarray       # [M, 2] pixels
    feats: np.ndarray | None = None  # [M, D]
    z: np.ndarray | None = None      # [M] depth in the observing camera (for depth-dependent noise)

    def __len__(self):
        return len(self.pts)

    def transformed(self, T: np.ndarray, scale: float = 1.0) -> "Observation":
        R, t = T[:3, :3], T[:3, 3]
        return Observation(scale * self.pts @ R.T + t, self.normals @ R.T, self.colors, self.conf, self.uv, self.feats,
                           None if self.z is None else self.z * scale)

    def select(self, mask) -> "Observation":
        f = lambda a: None if a is None else a[mask]  # noqa: E731
        return Observation(self.pts[mask], self.normals[mask], self.colors[mask], self.conf[mask], self.uv[mask],
                           f(self.feats), f(self.z))


def pointmap_normals(pts: np.ndarray, stride: int = 1) -> np.ndarray:
    """Normals of a pointmap [H, W, 3] from central differences, oriented towards the camera; with ``stride``
    only at the pixels (s//2 + s*i, s//2 + s*j) -> [ceil((H - s//2) / s), ..., 3], the same values as the full
    map's there."""
    s = max(1, stride)
    H, W = pts.shape[:2]
    o = s // 2
    pts_s = pts[o::s, o::s]
    dx = np.zeros_like(pts_s)
    dy = np.zeros_like(pts_s)
    # central differences exist inside the image: the sampled columns (rows) in [1, W - 2] ([1, H - 2]), as slices
    c0, c1 = _inner(o, s, W)
    if c1 > c0:
        rows = pts[o::s]
        dx[:, c0:c1] = rows[:, o + c0 * s + 1:o + (c1 - 1) * s + 2:s] - rows[:, o + c0 * s - 1:o + (c1 - 1) * s:s]
    r0, r1 = _inner(o, s, H)
    if r1 > r0:
        dy[r0:r1] = pts[o + r0 * s + 1:o + (r1 - 1) * s + 2:s, o::s] - pts[o + r0 * s - 1:o + (r1 - 1) * s:s, o::s]
    pts = pts_s
    n = np.cross(dx, dy)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    n = n / np.maximum(norm, 1e-12)
    flip = np.sum(n * pts, -1) > 0  # camera at the origin: normals point back at it
    np.negative(n, out=n, where=flip[..., None])
    n[norm[..., 0] < 1e-12] = 0
    return n


def _inner(o: int, s: int, n: int) -> tuple[int, int]:
    """Of the samples o, o + s, ... < n, the positions [first, last + 1) of those in [1, n - 2]."""
    first = max(0, -(-(1 - o) // s))
    last = (n - 2 - o) // s if n - 2 >= o else -1
    return first, max(first, last + 1)


def observe(pred, rgb: np.ndarray, stride: int, min_conf: float, max_depth: float = 0.0, features=None) -> Observation:
    """Observation points of one predicted frame (``pred``: a PriorFrame)."""
    s = max(1, stride)
    n = pointmap_normals(pred.pts_cam.astype(np.float64), s)
    sl = (slice(s // 2, None, s), slice(s // 2, None, s))
    P, N, C, Q = pred.pts_cam[sl].reshape(-1, 3), n.reshape(-1, 3), rgb[sl].reshape(-1, 3), pred.conf[sl].ravel()
    h, w = pred.depth.shape
    v, u = np.mgrid[s // 2:h:s, s // 2:w:s]
    uv = np.stack([u.ravel(), v.ravel()], 1).astype(np.float64)
    keep = (Q >= min_conf) & (P[:, 2] > 0) & (np.linalg.norm(N, axis=1) > 0.5)
    if max_depth > 0:
        keep &= P[:, 2] <= max_depth
    feats = features.sample(uv[keep]) if features is not None else None
    Pk = P[keep].astype(np.float64)
    return Observation(Pk, N[keep], C[keep].astype(np.float64) / 255.0, Q[keep], uv[keep], feats, Pk[:, 2].copy())
