"""The exponential map of SE(3) on torch tensors (differentiable: the rasterizer's pose delta and
S3PO-GS' pose refinement), and Umeyama's closed-form alignment. The numpy pose algebra is in
``slam_core.geometry.poses``.

Tangent vectors put translation first, as in MonoGS: se(3) ``tau = [rho (3), theta (3)]``. Pose
updates are left perturbations: ``T <- Exp(tau) @ T``.
"""

from __future__ import annotations

import numpy as np
import torch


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


def _polar_rotation(H: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rotation R maximising tr(R^T H) (H = U diag(D) V^T, R = U S V^T with S the reflection guard);
    returns R, D, S (tr(R^T H) = tr(diag(D) S): Umeyama's scale numerator)."""
    U, D, Vt = np.linalg.svd(H)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1
    return U @ S @ Vt, D, S


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares (s, R, t) with dst ~ s R src + t (Umeyama 1991). src, dst: [N, 3]. Returns R, t, s."""
    src, dst = np.asarray(src, np.float64), np.asarray(dst, np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3 or len(src) < 3:
        raise ValueError("umeyama needs two [N, 3] arrays with N >= 3")
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    return umeyama_from_moments(mu_s, mu_d, xd.T @ xs / len(src), (xs**2).sum() / len(src), with_scale)


def umeyama_from_moments(mu_s, mu_d, cov, var_s, with_scale: bool) -> tuple[np.ndarray, np.ndarray, float]:
    """Umeyama's (s, R, t) from the pairs' moments: the means, the cross-covariance ``cov`` =
    mean((dst - mu_d)(src - mu_s)^T) and ``var_s`` = mean(|src - mu_s|^2). Returns R, t, s."""
    R, D, S = _polar_rotation(np.asarray(cov, np.float64))
    s = float(np.trace(np.diag(D) @ S) / var_s) if with_scale else 1.0
    t = mu_d - s * R @ mu_s
    return R, t, s


def _angles(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Rotation angles (rad) between [N, 3, 3] stacks A and B."""
    return np.arccos(np.clip((np.einsum("nij,nij->n", A, B) - 1) / 2, -1.0, 1.0))


def umeyama_poses(T_src: np.ndarray, T_dst: np.ndarray, with_scale: bool) -> tuple[np.ndarray, np.ndarray, float, dict]:
    """(s, R, t) taking poses ``T_src`` [N, 4, 4] onto ``T_dst`` (x_dst ~ s R x_src + t, R_dst ~ R R_src),
    the rotation fitted to the positions and the orientations together. Positions alone (Umeyama)
    leave the rotation to noise where the path does not spread beyond its error: a nearly straight
    path pins neither the turn about itself nor, when short, its own direction well, and either turns
    a whole map about the path. The rotation maximises ``tr(R^T (s C + lam M))``, C the positions'
    cross-covariance (Umeyama's), M the mean of ``R_dst_i R_src_i^T``, each term weighted by its own
    scatter (maximum likelihood for independent errors): ``lam = eps^2 / (2 theta^2)``, eps the rms
    residual of the positions-only fit (destination units), theta that of the orientations-only fit
    (radians). The scale is refitted for that rotation, the translation follows. Returns R, t, s and a
    record: ``spread`` (the destination path's singular spreads), ``residual`` (eps),
    ``orientation_residual_deg`` (theta), ``rotation_change_deg`` (the angle from Umeyama's rotation)."""
    T_src, T_dst = np.asarray(T_src, np.float64), np.asarray(T_dst, np.float64)
    if T_src.shape != T_dst.shape or T_src.ndim != 3 or T_src.shape[1:] != (4, 4):
        raise ValueError("umeyama_poses needs two [N, 4, 4] pose arrays of one length")
    ps, pd = T_src[:, :3, 3], T_dst[:, :3, 3]
    Rs, Rd = T_src[:, :3, :3], T_dst[:, :3, :3]
    R0, t0, s0 = umeyama(ps, pd, with_scale)
    eps2 = float(np.mean(np.sum((pd - (s0 * ps @ R0.T + t0)) ** 2, axis=1)))
    M = np.einsum("nij,nkj->ik", Rd, Rs) / len(ps)
    theta2 = float(np.mean(_angles(Rd, _polar_rotation(M)[0] @ Rs) ** 2))
    xs, xd = ps - ps.mean(0), pd - pd.mean(0)
    C = xd.T @ xs / len(ps)
    lam = eps2 / (2 * max(theta2, 1e-12))
    R = _polar_rotation(s0 * C + lam * M)[0]
    var_s = float((xs**2).sum() / len(ps))
    s = max(float(np.trace(R.T @ C) / var_s), 1e-12) if with_scale else 1.0
    t = pd.mean(0) - s * R @ ps.mean(0)
    info = {"spread": (np.linalg.svd(xd, compute_uv=False) / np.sqrt(len(pd))).tolist(),
            "residual": float(np.sqrt(eps2)), "orientation_residual_deg": float(np.degrees(np.sqrt(theta2))),
            "rotation_change_deg": float(np.degrees(_angles(R0[None], R[None])[0]))}
    return R, t, s, info
