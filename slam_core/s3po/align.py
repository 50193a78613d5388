"""S3PO-GS' geometric pieces: patch-based scale alignment of a prior depth map to the map's rendered
depth, point replacement into a hybrid depth map, 2D-3D correspondences from rendered depth, and
the edge mask of the photometric refinement."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slam_core.geometry.poses import transform_points
from slam_core.s3po.config import PatchScaleParams


@dataclass
class ScaleAlignment:
    scale: float
    iterations: int
    correct_frac: float     # fraction of valid pixels voted "correct" in the last iteration
    patches_kept: int


def _patches(a: np.ndarray, p: int) -> np.ndarray:
    h, w = a.shape[0] // p * p, a.shape[1] // p * p
    return a[:h, :w].reshape(h // p, p, w // p, p).swapaxes(1, 2).reshape(-1, p * p)


def patch_scale(D_r: np.ndarray, D_p: np.ndarray, valid: np.ndarray, params: PatchScaleParams,
                s0: float | None = None) -> ScaleAlignment:
    """Scale ``s`` such that ``s * D_p`` agrees with ``D_r`` (z-depth maps, [H, W]).

    ``s0``: the starting scale; None = the median ratio D_r / D_p over the valid pixels (upstream
    starts at 1, which needs the prior within 30% of the map's scale to keep any patch).
    Each iteration keeps the patches whose mean and std agree within ``patch_mean_tol`` /
    ``patch_std_tol`` (relative to the scaled prior), z-normalises both depths inside each kept patch,
    calls a pixel correct if the normalised depths differ by less than ``z_correct``, and sets
    s = mean(D_r[correct]) / mean(D_p[correct]). Stops when s changes by less than ``align_tol``.
    """
    p = params.patch
    R, P, V = _patches(D_r, p).astype(np.float64), _patches(D_p, p).astype(np.float64), _patches(valid, p)
    # patches with at least 90% valid pixels (the map renders holes); statistics over the valid ones
    full = V.mean(1) >= 0.9
    R, P, V = R[full], P[full], V[full].astype(np.float64)
    n_valid = max(1, int(valid.sum()))
    if s0 is None:
        ok = valid & (D_p > 0)
        s0 = float(np.median(D_r[ok] / D_p[ok])) if ok.any() else 1.0
    s, it, frac, kept = float(s0), 0, 0.0, 0
    if len(R) == 0:
        return ScaleAlignment(s, 0, 0.0, 0)
    cnt = V.sum(1)
    mean = lambda X: (X * V).sum(1) / cnt  # noqa: E731
    mr, mp0 = mean(R), mean(P)
    sr = np.sqrt(np.maximum(mean(R * R) - mr**2, 0))
    sp0 = np.sqrt(np.maximum(mean(P * P) - mp0**2, 0))
    zr = (R - mr[:, None]) / np.maximum(sr[:, None], 1e-9)
    zp = (P - mp0[:, None]) / np.maximum(sp0[:, None], 1e-9)   # scale-invariant
    correct_all = (np.abs(zr - zp) < params.z_correct) & (V > 0)
    for it in range(1, params.align_iters + 1):
        mp, sp = s * mp0, s * sp0
        keep = (np.abs(mr - mp) < params.patch_mean_tol * mp) & (np.abs(sr - sp) < params.patch_std_tol * np.maximum(sp, 1e-9))
        kept = int(keep.sum())
        c = correct_all & keep[:, None]
        frac = float(c.sum()) / n_valid
        if frac < params.min_correct_frac:
            return ScaleAlignment(s, it, frac, kept)
        s_new = float(R[c].mean() / P[c].mean())
        done = abs(s_new - s) < params.align_tol
        s = s_new
        if done:
            break
    return ScaleAlignment(s, it, frac, kept)


def sample_nearest(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    u = np.clip(np.round(uv[:, 0]).astype(int), 0, img.shape[1] - 1)
    v = np.clip(np.round(uv[:, 1]).astype(int), 0, img.shape[0] - 1)
    return img[v, u]


def match_scale(D_r_prev: np.ndarray, D_p_prev: np.ndarray, uv_prev: np.ndarray, valid_prev: np.ndarray) -> float | None:
    """Fallback scale: median ratio of the map's rendered depth to the prior depth at the previous
    keyframe's matched pixels (its prior depth shares the batch scale of the new keyframe's)."""
    if len(uv_prev) == 0:
        return None
    r, d, ok = sample_nearest(D_r_prev, uv_prev), sample_nearest(D_p_prev, uv_prev), sample_nearest(valid_prev, uv_prev)
    ok = ok & (r > 0) & (d > 0)
    if ok.sum() < 10:
        return None
    return float(np.median(r[ok] / d[ok]))


def point_replacement(D_r: np.ndarray, D_p_scaled: np.ndarray, rendered_valid: np.ndarray, prior_valid: np.ndarray,
                      rel: float) -> tuple[np.ndarray, np.ndarray]:
    """Hybrid depth: the rendered depth where it agrees with the aligned prior within ``rel``, the
    aligned prior where it disagrees or the map renders nothing. Returns (hybrid [H, W], replaced mask)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        bad = np.abs(D_r - D_p_scaled) / np.maximum(D_p_scaled, 1e-9) > rel
    replaced = prior_valid & (~rendered_valid | bad)
    hybrid = np.where(replaced, D_p_scaled, np.where(rendered_valid, D_r, 0.0))
    hybrid[~(prior_valid | rendered_valid)] = 0.0
    return hybrid.astype(np.float32), replaced


def lift_matches(uv_kf: np.ndarray, uv_cur: np.ndarray, depth_kf: np.ndarray, valid_kf: np.ndarray, camera,
                 T_world_kf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """2D-3D correspondences: keyframe pixels lifted with the map's rendered depth into world points,
    paired with their matches in the current frame."""
    ok = sample_nearest(valid_kf, uv_kf).astype(bool)
    z = sample_nearest(depth_kf, uv_kf)
    ok &= z > 0
    Pw = transform_points(T_world_kf, camera.unproject(uv_kf[ok], z[ok]))
    return Pw, uv_cur[ok]


def edge_mask(gray: np.ndarray, factor: float) -> np.ndarray:
    """Pixels whose Scharr gradient magnitude exceeds ``factor`` x the median (upstream's grad mask)."""
    import cv2

    g = gray.astype(np.float32)
    gx = cv2.Scharr(g, cv2.CV_32F, 1, 0)
    gy = cv2.Scharr(g, cv2.CV_32F, 0, 1)
    mag = np.sqrt(gx * gx + gy * gy)
    return mag > factor * float(np.median(mag))
