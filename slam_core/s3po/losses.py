"""Differentiable image losses for the Gaussian map (torch)."""

from __future__ import annotations

import torch
import torch.nn.functional as F


def _gauss_window(size: int = 11, sigma: float = 1.5) -> torch.Tensor:
    x = torch.arange(size, dtype=torch.float32) - size // 2
    g = torch.exp(-x * x / (2 * sigma * sigma))
    g = g / g.sum()
    return (g[:, None] @ g[None, :])[None, None]


def ssim_map(img: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    """SSIM of [H, W, 3] images in [0, 1], per pixel and channel, as the 3DGS / MonoGS training loss computes
    it: 11x11 Gaussian window, sigma 1.5, zero padding (their conv2d's padding=5), K1 0.01, K2 0.03. The same
    formula as the evaluation's `slam_core.metrics.geometry.ssim` (tested against each other)."""
    x = img.permute(2, 0, 1)[None]
    y = ref.permute(2, 0, 1)[None]
    C = x.shape[1]
    w = _gauss_window().to(img.dtype).expand(C, 1, 11, 11).contiguous()
    # the channels as one depthwise (grouped) convolution: per channel the same bits, forward and backward, as
    # the [C, 1, H, W] batch through one 1-channel kernel, whose backward is ~20x slower on CPU
    f = lambda a: F.conv2d(a, w, padding=5, groups=C).transpose(0, 1)  # noqa: E731  [C, 1, H, W]
    mx, my = f(x), f(y)
    sxx, syy, sxy = f(x * x) - mx * mx, f(y * y) - my * my, f(x * y) - mx * my
    c1, c2 = 0.01**2, 0.03**2
    return ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx * mx + my * my + c1) * (sxx + syy + c2))


def dssim(img: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    """1 - SSIM, the structural term of the 3DGS / MonoGS loss `(1 - lambda_dssim) L1 + lambda_dssim (1 - SSIM)`
    (their train.py / slam_utils.py; not (1 - SSIM) / 2)."""
    return 1 - ssim_map(img, ref).mean()


def photometric_loss(img: torch.Tensor, ref: torch.Tensor, lambda_dssim: float, keep: torch.Tensor | None = None
                     ) -> torch.Tensor:
    """(1 - lambda_dssim) L1 + lambda_dssim (1 - SSIM): the 3DGS / MonoGS colour loss (lambda_dssim 0.2 upstream);
    with ``keep`` ([H, W] bool) both means are over those pixels only (the SSIM windows still see every pixel)."""
    if keep is None:
        return (1 - lambda_dssim) * (img - ref).abs().mean() + lambda_dssim * dssim(img, ref)
    k = keep[..., None].expand_as(img)
    ssim_hwc = ssim_map(img, ref)[:, 0].permute(1, 2, 0)  # [3, 1, H, W] -> [H, W, 3]
    return (1 - lambda_dssim) * (img - ref).abs()[k].mean() + lambda_dssim * (1 - ssim_hwc[k].mean())
