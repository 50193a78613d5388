"""Reconstruction, rendering and semantic metrics."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def reconstruction_metrics(rec: np.ndarray, gt: np.ndarray, rec_normals: np.ndarray | None = None,
                           gt_normals: np.ndarray | None = None, thresholds=(0.05, 0.2),
                           complete_mask: np.ndarray | None = None) -> dict:
    """Accuracy = mean distance rec -> gt, completion = mean distance gt -> rec, chamfer = their mean,
    precision / recall / F1 at each threshold, normal consistency = mean |n_rec . n_gt| over nearest
    pairs both ways (only where both normals are known). ``complete_mask`` [len(gt)] restricts the
    ground truth that completion and recall ask for (e.g. to surfaces the camera saw); accuracy
    and precision always measure against all of it."""
    rec, gt = np.asarray(rec, np.float64).reshape(-1, 3), np.asarray(gt, np.float64).reshape(-1, 3)
    if complete_mask is not None:
        complete_mask = np.asarray(complete_mask, bool)
    gt_c = gt if complete_mask is None else gt[complete_mask]
    if len(rec) == 0 or len(gt_c) == 0:
        raise ValueError(f"reconstruction metrics need points on both sides (rec {len(rec)}, gt {len(gt_c)})")
    d_rg, i_rg = cKDTree(gt).query(rec, workers=-1)
    d_gr, i_gr = cKDTree(rec).query(gt_c, workers=-1)
    out = {"accuracy_m": float(d_rg.mean()), "completion_m": float(d_gr.mean()),
           "chamfer_m": float(0.5 * (d_rg.mean() + d_gr.mean())), "n_rec": int(len(rec)), "n_gt": int(len(gt_c))}
    for t in thresholds:
        p, r = float((d_rg < t).mean()), float((d_gr < t).mean())
        key = f"{int(round(t * 100))}cm"
        out[f"precision_{key}"], out[f"recall_{key}"] = p, r
        out[f"f1_{key}"] = 2 * p * r / (p + r) if p + r > 0 else 0.0
    if rec_normals is not None and gt_normals is not None:
        rn, gn = np.asarray(rec_normals, np.float64), np.asarray(gt_normals, np.float64)
        gn_c = gn if complete_mask is None else gn[complete_mask]
        ok_r = np.linalg.norm(rn, axis=1) > 0.5
        a = np.abs(np.sum(rn[ok_r] * gn[i_rg[ok_r]], 1))
        ok_g = ok_r[i_gr]
        b = np.abs(np.sum(gn_c[ok_g] * rn[i_gr[ok_g]], 1))
        out["normal_consistency"] = float(0.5 * (a.mean() + b.mean())) if len(a) and len(b) else float("nan")
    return out


def psnr(img: np.ndarray, ref: np.ndarray, max_val: float = 1.0, mask: np.ndarray | None = None) -> float:
    """PSNR over every pixel, or over the pixels of ``mask`` ([H, W] bool)."""
    d2 = (np.asarray(img, np.float64) - np.asarray(ref, np.float64)) ** 2
    mse = float(np.mean(d2 if mask is None else d2[np.asarray(mask, bool)]))
    return float("inf") if mse == 0 else float(10 * np.log10(max_val**2 / mse))


def ssim(img: np.ndarray, ref: np.ndarray, max_val: float = 1.0, mask: np.ndarray | None = None) -> float:
    """SSIM as the 3DGS / MonoGS evaluation computes it (Wang et al. 2004): 11x11 Gaussian window,
    sigma 1.5, K1 0.01, K2 0.03, zero padding at the borders (their conv2d's padding), the mean of the
    map over pixels and channels (over the pixels of ``mask`` [H, W] only, if given)."""
    from scipy.ndimage import gaussian_filter

    x, y = np.asarray(img, np.float64), np.asarray(ref, np.float64)
    if x.ndim == 2:
        x, y = x[..., None], y[..., None]
    c1, c2 = (0.01 * max_val) ** 2, (0.03 * max_val) ** 2
    f = lambda a: gaussian_filter(a, sigma=(1.5, 1.5, 0), truncate=3.5, mode="constant", cval=0.0)  # noqa: E731 (11 taps)
    mx, my = f(x), f(y)
    sxx, syy, sxy = f(x * x) - mx**2, f(y * y) - my**2, f(x * y) - mx * my
    s = ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx**2 + my**2 + c1) * (sxx + syy + c2))
    return float(s.mean() if mask is None else s[np.asarray(mask, bool)].mean())


def semantic_metrics(pred: np.ndarray, gt: np.ndarray, classes=None, ignore=(0,)) -> dict:
    """mIoU, frequency-weighted mIoU and accuracy of integer labels (per point)."""
    pred, gt = np.asarray(pred).ravel(), np.asarray(gt).ravel()
    keep = ~np.isin(gt, ignore)
    pred, gt = pred[keep], gt[keep]
    if len(gt) == 0:
        raise ValueError("no labelled ground-truth points")
    cls = np.unique(gt) if classes is None else np.asarray([c for c in classes if c not in ignore])
    ious, freqs = [], []
    for c in cls:
        inter = np.sum((pred == c) & (gt == c))
        union = np.sum((pred == c) | (gt == c))
        if union:
            ious.append(inter / union)
            freqs.append(np.sum(gt == c))
    ious, freqs = np.array(ious), np.array(freqs, float)
    return {"miou": float(ious.mean()), "fmiou": float((ious * freqs).sum() / freqs.sum()),
            "semantic_accuracy": float((pred == gt).mean()), "n_classes": int(len(ious))}
