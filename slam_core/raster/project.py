"""EWA projection of 3D Gaussians to image-plane Gaussians: :func:`project` in torch (differentiable by
autograd; the reference), :func:`project_cpu` the same formulas in the compiled extension with their analytic
backward (``csrc/project_cpu.cpp``), which the ``cpu`` rasterizer backend uses."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from slam_core.errors import BlendslamError
from slam_core.geometry.rotations import matrix_from_quat_wxyz


class RasterError(BlendslamError):
    pass


def covariance_3d(quats: torch.Tensor, scales: torch.Tensor) -> torch.Tensor:
    """Sigma = R S S^T R^T; quats [N, 4] (w first), scales [N, 3] -> [N, 3, 3]."""
    M = matrix_from_quat_wxyz(quats) * scales[:, None, :]
    return M @ M.transpose(-1, -2)


@dataclass
class Projected:
    means2d: torch.Tensor   # [N, 2] pixels (OpenCV: integer = pixel centre)
    conics: torch.Tensor    # [N, 3] inverse 2D covariance (a, b, c) of [[a, b], [b, c]]
    depths: torch.Tensor    # [N] camera z
    radii: torch.Tensor     # [N] int32 pixel radius (3 sigma); 0 = culled


def check_gaussians(means, quats, scales, opacities, colors) -> None:
    n = means.shape[0]
    shapes = {"means": (means, (n, 3)), "quats": (quats, (n, 4)), "scales": (scales, (n, 3)),
              "opacities": (opacities, (n,)), "colors": (colors, (n, None))}
    for name, (t, shape) in shapes.items():
        if t.dim() != len(shape) or any(s is not None and a != s for a, s in zip(t.shape, shape)):
            raise RasterError(f"{name} has shape {tuple(t.shape)}, expected {tuple(s if s else 'C' for s in shape)}")
        if t.numel() and bool(torch.isfinite(t.detach().sum())):
            continue  # a NaN or an infinity would make the sum NaN or infinite (one pass instead of three)
        bad = ~torch.isfinite(t.detach())
        if bool(bad.any()):
            rows = int(bad.reshape(n, -1).any(-1).sum()) if n else 0
            raise RasterError(f"{name}: {rows} Gaussian(s) with NaN or infinite values")
    if n and bool((torch.linalg.norm(quats.detach(), dim=-1) < 1e-12).any()):
        raise RasterError("quats: zero-length rotation quaternion")
    if n and float(scales.detach().min()) < 0:  # finite by now: the min is below 0 iff some scale is
        raise RasterError("scales: negative scale")


def frustum_cull(means, scales, T_cam_world, fx, fy, cx, cy, width, height, near=0.01, dilation=0.3) -> torch.Tensor:
    """[N] bool: the Gaussians :func:`project` could give a radius > 0, found without projecting them (so a
    render's cost follows the Gaussians in view, not the whole map). Conservative: a Gaussian is dropped only
    when the sphere that bounds every footprint ``project`` can give it (3 sigma of its largest scale through
    the largest Jacobian its clamp allows, plus the dilation and the radius' rounding) lies beyond a side
    plane of the view frustum, or its mean is not in front of ``near`` - so rendering the kept ones is
    bit-identical to rendering all."""
    import math

    with torch.no_grad():
        R, t = T_cam_world[:3, :3], T_cam_world[:3, 3]
        p = means @ R.T + t
        z = p[:, 2]
        sigma = scales.abs().max(-1).values
        t_max = 1.3 * max((cx + 0.5) / fx, (width - 0.5 - cx) / fx, (cy + 0.5) / fy, (height - 0.5 - cy) / fy)
        grow = math.sqrt(1.0 + t_max * t_max)
        pix = 3.0 * math.sqrt(dilation) + 2.0  # the dilation's share of the 3-sigma radius, the ceil, slack
        keep = z > near
        for c, f, lo, hi in ((p[:, 0], fx, (cx + 0.5) / fx, (width - 0.5 - cx) / fx),
                             (p[:, 1], fy, (cy + 0.5) / fy, (height - 0.5 - cy) / fy)):
            # the 2D radius (pixels) is at most 3 sigma * |J| <= 3 sigma sqrt(fx^2 + fy^2) grow / z, + pix
            reach = 3.0 * sigma * math.sqrt(fx * fx + fy * fy) * grow / f + pix * z.abs() / f  # in x/z units, * z
            keep &= (c + lo * z + reach >= 0) & (hi * z - c + reach >= 0)
        return keep


def project(means, quats, scales, T_cam_world, fx, fy, cx, cy, width, height, near=0.01, dilation=0.3) -> Projected:
    """Project Gaussians into a camera. T_cam_world [4, 4] (world -> camera, OpenCV axes)."""
    R, t = T_cam_world[:3, :3], T_cam_world[:3, 3]
    p = means @ R.T + t
    x, y, z = p.unbind(-1)
    in_front = z > near
    zc = torch.where(in_front, z, torch.full_like(z, 1.0))
    # bound the Jacobian for Gaussians far outside the view (as 3DGS does: 1.3 x the image extent)
    lim_x = 1.3 * max(cx + 0.5, width - 0.5 - cx) / fx
    lim_y = 1.3 * max(cy + 0.5, height - 0.5 - cy) / fy
    tx = (x / zc).clamp(-lim_x, lim_x) * zc
    ty = (y / zc).clamp(-lim_y, lim_y) * zc
    zero = torch.zeros_like(zc)
    J = torch.stack([fx / zc, zero, -fx * tx / (zc * zc), zero, fy / zc, -fy * ty / (zc * zc)], -1).reshape(-1, 2, 3)
    cov_cam = R @ covariance_3d(quats, scales) @ R.T
    cov2 = J @ cov_cam @ J.transpose(-1, -2)
    a = cov2[:, 0, 0] + dilation
    b = cov2[:, 0, 1]
    c = cov2[:, 1, 1] + dilation
    det = a * c - b * b
    ok = in_front & (det > 1e-12)
    det_safe = torch.where(ok, det, torch.ones_like(det))
    conics = torch.stack([c / det_safe, -b / det_safe, a / det_safe], -1)
    means2d = torch.stack([fx * x / zc + cx, fy * y / zc + cy], -1)
    with torch.no_grad():
        mid = 0.5 * (a + c)
        lam = mid + torch.sqrt((mid * mid - det).clamp(min=0.1))
        radius = torch.ceil(3.0 * torch.sqrt(lam))
        mx, my = means2d[:, 0], means2d[:, 1]
        on_image = (mx + radius > -0.5) & (mx - radius < width - 0.5) & (my + radius > -0.5) & (my - radius < height - 0.5)
        keep = ok & on_image & torch.isfinite(radius)
        radii = torch.where(keep, radius, torch.zeros_like(radius)).to(torch.int32)
    return Projected(means2d, conics, z, radii)


class _ProjectCPU(torch.autograd.Function):
    @staticmethod
    def forward(ctx, means, quats, scales, T_cam_world, cam):
        from slam_core.raster._ext import load

        m, q, s = (x.detach().float().contiguous() for x in (means, quats, scales))
        T = T_cam_world.detach()
        means2d, conics, depths, radii = load().project_forward(m, q, s, T, *cam)
        ctx.save_for_backward(m, q, s, T)
        ctx.cam = cam
        ctx.mark_non_differentiable(radii)
        return means2d, conics, depths, radii

    @staticmethod
    def backward(ctx, g_means2d, g_conics, g_depths, _g_radii):
        from slam_core.raster._ext import load

        m, q, s, T = ctx.saved_tensors
        n = m.shape[0]
        grad = lambda g, shape: m.new_zeros(shape) if g is None else g.float().contiguous()  # noqa: E731
        gm, gq, gs, gT = load().project_backward(m, q, s, T, *ctx.cam, grad(g_means2d, (n, 2)),
                                                 grad(g_conics, (n, 3)), grad(g_depths, (n,)))
        return gm, gq, gs, gT.to(T.dtype), None


def project_cpu(means, quats, scales, T_cam_world, fx, fy, cx, cy, width, height, near=0.01,
                dilation=0.3) -> Projected:
    """:func:`project` in the compiled extension (float32 outputs): each Gaussian in double, the gradients of
    means, quats, scales and ``T_cam_world`` analytic (one pass over the Gaussians, no autograd graph of
    [N, 3, 3] temporaries), the pose's summed in a fixed order (any thread count, the same bits)."""
    cam = (float(fx), float(fy), float(cx), float(cy), int(width), int(height), float(near), float(dilation))
    return Projected(*_ProjectCPU.apply(means, quats, scales, T_cam_world, cam))
