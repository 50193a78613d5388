"""SE(3) and Sim(3) on torch tensors (also used from numpy through ``torch.from_numpy``).

Tangent vectors put translation first, as in MonoGS: se(3) ``tau = [rho (3), theta (3)]``,
sim(3) ``[rho (3), theta (3), sigma (1)]`` with scale ``s = exp(sigma)``. Pose updates are left
perturbations: ``T <- Exp(tau) @ T``.
"""

from __future__ import annotations

import numpy as np
import torch

_EPS = 1e-8


def hat(w: torch.Tensor) -> torch.Tensor:
    """[..., 3] -> skew-symmetric [..., 3, 3]."""
    z = torch.zeros_like(w[..., 0])
    return torch.stack([z, -w[..., 2], w[..., 1], w[..., 2], z, -w[..., 0], -w[..., 1], w[..., 0], z],
                       -1).reshape(*w.shape[:-1], 3, 3)


def _coeffs(theta2: torch.Tensor):
    """A = sin t / t, B = (1 - cos t) / t^2, C = (t - sin t) / t^3, with Taylor series near 0."""
    small = theta2 < 1e-6
    t2 = torch.where(small, torch.ones_like(theta2), theta2)
    t = torch.sqrt(t2)
    A = torch.where(small, 1 - theta2 / 6 + theta2**2 / 120, torch.sin(t) / t)
    B = torch.where(small, 0.5 - theta2 / 24 + theta2**2 / 720, (1 - torch.cos(t)) / t2)
    C = torch.where(small, 1.0 / 6 - theta2 / 120 + theta2**2 / 5040, (t - torch.sin(t)) / (t2 * t))
    return A, B, C


def so3_exp(w: torch.Tensor) -> torch.Tensor:
    W = hat(w)
    A, B, _ = _coeffs((w * w).sum(-1))
    I = torch.eye(3, dtype=w.dtype, device=w.device).expand(W.shape)
    return I + A[..., None, None] * W + B[..., None, None] * (W @ W)


def so3_log(R: torch.Tensor) -> torch.Tensor:
    """Rotation matrix [..., 3, 3] -> axis-angle [..., 3] (angles up to pi)."""
    tr = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    cos = ((tr - 1) / 2).clamp(-1.0, 1.0)
    theta = torch.acos(cos)
    v = torch.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    sin = torch.sin(theta)
    small = theta < 1e-4
    scale = torch.where(small, 0.5 + theta**2 / 12, theta / (2 * torch.where(small, torch.ones_like(sin), sin)))
    w = v * scale[..., None]
    # near pi: recover the axis from the symmetric part
    near_pi = theta > np.pi - 1e-3
    if bool(near_pi.any()):
        S = (R + R.transpose(-1, -2)) / 2 - cos[..., None, None] * torch.eye(3, dtype=R.dtype, device=R.device)
        d = torch.diagonal(S, dim1=-2, dim2=-1).clamp(min=0)
        axis = torch.sqrt(d / (1 - cos[..., None]).clamp(min=_EPS))
        k = torch.argmax(d, dim=-1, keepdim=True)
        row = torch.gather(S, -2, k[..., None].expand(*S.shape[:-2], 1, 3)).squeeze(-2)
        axis = row / torch.linalg.norm(row, dim=-1, keepdim=True).clamp(min=_EPS)
        axis = axis * torch.sign((axis * v).sum(-1, keepdim=True) + 1e-12)
        w = torch.where(near_pi[..., None], axis * theta[..., None], w)
    return w


def se3_exp(tau: torch.Tensor) -> torch.Tensor:
    """[..., 6] (rho, theta) -> [..., 4, 4]."""
    rho, w = tau[..., :3], tau[..., 3:]
    W = hat(w)
    A, B, C = _coeffs((w * w).sum(-1))
    I = torch.eye(3, dtype=tau.dtype, device=tau.device).expand(W.shape)
    R = I + A[..., None, None] * W + B[..., None, None] * (W @ W)
    V = I + B[..., None, None] * W + C[..., None, None] * (W @ W)
    T = torch.zeros(*tau.shape[:-1], 4, 4, dtype=tau.dtype, device=tau.device)
    T[..., :3, :3] = R
    T[..., :3, 3] = (V @ rho[..., None])[..., 0]
    T[..., 3, 3] = 1
    return T


def se3_log(T: torch.Tensor) -> torch.Tensor:
    R, t = T[..., :3, :3], T[..., :3, 3]
    w = so3_log(R)
    W = hat(w)
    theta2 = (w * w).sum(-1)
    A, B, _ = _coeffs(theta2)
    small = theta2 < 1e-6
    D = torch.where(small, 1.0 / 12 + theta2 / 720, (1 - A / (2 * B)) / torch.where(small, torch.ones_like(theta2), theta2))
    I = torch.eye(3, dtype=T.dtype, device=T.device).expand(W.shape)
    Vinv = I - 0.5 * W + D[..., None, None] * (W @ W)
    return torch.cat([(Vinv @ t[..., None])[..., 0], w], -1)


def se3_inverse(T: torch.Tensor) -> torch.Tensor:
    R, t = T[..., :3, :3], T[..., :3, 3]
    out = torch.zeros_like(T)
    out[..., :3, :3] = R.transpose(-1, -2)
    out[..., :3, 3] = -(R.transpose(-1, -2) @ t[..., None])[..., 0]
    out[..., 3, 3] = 1
    return out


def se3_left_update(T: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
    """T <- Exp(tau) @ T (MonoGS' pose update)."""
    return se3_exp(tau) @ T


def sim3_exp(xi: torch.Tensor) -> torch.Tensor:
    """[..., 7] (rho, theta, sigma) -> [..., 4, 4] with top-left block s R."""
    rho, w, sigma = xi[..., :3], xi[..., 3:6], xi[..., 6]
    W = hat(w)
    theta2 = (w * w).sum(-1)
    A, B, C = _coeffs(theta2)
    I = torch.eye(3, dtype=xi.dtype, device=xi.device).expand(W.shape)
    R = I + A[..., None, None] * W + B[..., None, None] * (W @ W)
    s = torch.exp(sigma)
    V = _sim3_V(W, theta2, sigma)
    T = torch.zeros(*xi.shape[:-1], 4, 4, dtype=xi.dtype, device=xi.device)
    T[..., :3, :3] = s[..., None, None] * R
    T[..., :3, 3] = (V @ rho[..., None])[..., 0]
    T[..., 3, 3] = 1
    return T


def _sim3_V(W, theta2, sigma):
    """V = sum_k (sigma I + W)^k / (k+1)!  evaluated by a series (accurate for |sigma|, theta < ~3)."""
    I = torch.eye(3, dtype=W.dtype, device=W.device).expand(W.shape)
    X = sigma[..., None, None] * I + W
    V = I.clone()
    term = I.clone()
    for k in range(1, 30):
        term = term @ X / (k + 1)
        V = V + term
    return V


def sim3_log(T: torch.Tensor) -> torch.Tensor:
    sR, t = T[..., :3, :3], T[..., :3, 3]
    s = torch.linalg.det(sR).clamp(min=1e-12) ** (1.0 / 3.0)
    R = sR / s[..., None, None]
    w = so3_log(R)
    sigma = torch.log(s)
    V = _sim3_V(hat(w), (w * w).sum(-1), sigma)
    rho = torch.linalg.solve(V, t[..., None])[..., 0]
    return torch.cat([rho, w, sigma[..., None]], -1)


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares (s, R, t) with dst ~ s R src + t (Umeyama 1991). src, dst: [N, 3]. Returns R, t, s."""
    src, dst = np.asarray(src, np.float64), np.asarray(dst, np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3 or len(src) < 3:
        raise ValueError("umeyama needs two [N, 3] arrays with N >= 3")
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / len(src)
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1
    R = U @ S @ Vt
    var_s = (xs**2).sum() / len(src)
    s = float(np.trace(np.diag(D) @ S) / var_s) if with_scale else 1.0
    t = mu_d - s * R @ mu_s
    return R, t, s
