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
    """SSIM (11x11 Gaussian window, sigma 1.5) of [H, W, 3] images in [0, 1], per pixel and channel."""
    x = img.permute(2, 0, 1)[:, None]
    y = ref.permute(2, 0, 1)[:, None]
    w = _gauss_window().to(img.dtype)
    f = lambda a: F.conv2d(F.pad(a, (5, 5, 5, 5), mode="reflect"), w)  # noqa: E731
    mx, my = f(x), f(y)
    sxx, syy, sxy = f(x * x) - mx * mx, f(y * y) - my * my, f(x * y) - mx * my
    c1, c2 = 0.01**2, 0.03**2
    return ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx * mx + my * my + c1) * (sxx + syy + c2))


def dssim(img: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    """(1 - SSIM) / 2, the 3DGS structural loss."""
    return (1 - ssim_map(img, ref).mean()) / 2
