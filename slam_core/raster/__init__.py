"""Differentiable Gaussian rasterizer: colour, expected depth, opacity and top-k contributors.

``render(...)`` projects 3D Gaussians and composites them with one of
  * ``"cpu"``: the compiled C++/OpenMP projection and tile rasterizer (default on CPU; float64 inputs are
    projected by the torch reference),
  * ``"reference"``: plain torch (projection by autograd too), for tests and as the speed baseline,
  * ``"gsplat"``: gsplat's CUDA kernels (default on a CUDA device when gsplat is installed).
Gradients reach means, quats, scales, opacities, colours, the 6-dof pose delta and the exposure.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from slam_core.camera import PinholeCamera
from slam_core.geometry.lie import se3_exp
from slam_core.raster.project import Projected, RasterError, check_gaussians, frustum_cull, project, project_cpu
from slam_core.raster.rasterize import rasterize_cpu, rasterize_reference

__all__ = ["render", "RenderOutput", "RasterError", "project"]


@dataclass
class RenderOutput:
    color: torch.Tensor         # [H, W, 3] (after exposure)
    depth: torch.Tensor         # [H, W] expected depth: sum_i w_i z_i (divide by alpha for the mean)
    alpha: torch.Tensor         # [H, W] accumulated opacity, 1 - final transmittance
    topk_ids: torch.Tensor      # [H, W, K] int64, -1 where fewer than K Gaussians contribute
    topk_weights: torch.Tensor  # [H, W, K] w = alpha * T of those Gaussians
    radii: torch.Tensor         # [N] int32 projected radius; 0 = not visible
    projected: Projected | None = None
    index: torch.Tensor | None = None  # the Gaussians ``projected`` holds (frustum-culled render), None: all N

    def mean_depth(self, eps: float = 1e-6) -> torch.Tensor:
        """Depth normalised by opacity; 0 where nothing was rendered."""
        return torch.where(self.alpha > eps, self.depth / self.alpha.clamp(min=eps), torch.zeros_like(self.depth))


def _backend(name: str, device: torch.device) -> str:
    if name != "auto":
        return name
    if device.type == "cuda":
        try:
            import gsplat  # noqa: F401

            return "gsplat"
        except ImportError:
            return "reference"
    return "cpu"


def render(means: torch.Tensor, quats: torch.Tensor, scales: torch.Tensor, opacities: torch.Tensor,
           colors: torch.Tensor, camera: PinholeCamera, T_world_cam: torch.Tensor,
           pose_delta: torch.Tensor | None = None, exposure: torch.Tensor | None = None,
           background: torch.Tensor | None = None, topk: int = 0, backend: str = "auto",
           near: float = 0.01, cull: bool = True, pixels: torch.Tensor | None = None) -> RenderOutput:
    """Render Gaussians seen by ``camera`` at pose ``T_world_cam`` (OpenCV axes).

    means [N, 3], quats [N, 4] (w first, any norm), scales [N, 3] (standard deviations, metres),
    opacities [N] in [0, 1], colors [N, 3]. ``pose_delta`` [6] = (rho, theta) perturbs the pose on the
    left of T_cam_world: T_cam_world <- Exp(pose_delta) @ T_cam_world. ``exposure`` [2] = (a, b):
    color <- exp(a) * color + b. ``topk`` <= 32 contributors per pixel (ids and weights).
    ``cull``: project only the Gaussians :func:`frustum_cull` keeps (the same image, ids and gradients; the
    output's ``projected`` then covers ``index`` of them). ``pixels`` [H, W] bool: the pixels the caller reads;
    the compiled backend composites only those (the same values there) and leaves the others empty, the other
    backends render every pixel.
    """
    if means.dim() != 2 or means.shape[-1] != 3:
        raise RasterError(f"means must be [N, 3], got {tuple(means.shape)}")
    check_gaussians(means, quats, scales, opacities, colors)
    W, H = camera.width, camera.height
    dev, dt = means.device, means.dtype
    T_wc = torch.as_tensor(T_world_cam, dtype=dt, device=dev)
    if T_wc.shape != (4, 4) or not bool(torch.isfinite(T_wc).all()):
        raise RasterError("T_world_cam must be a finite [4, 4] matrix")
    R = T_wc[:3, :3]
    T_cw = torch.eye(4, dtype=dt, device=dev)
    T_cw[:3, :3] = R.T
    T_cw[:3, 3] = -(R.T @ T_wc[:3, 3])
    if pose_delta is not None:
        T_cw = se3_exp(pose_delta.to(dt)) @ T_cw
    bg = torch.zeros(4, dtype=dt, device=dev) if background is None else torch.cat(
        [torch.as_tensor(background, dtype=dt, device=dev).reshape(3), torch.zeros(1, dtype=dt, device=dev)])
    be = _backend(backend, dev)
    n = means.shape[0]
    if n == 0:
        color = bg[:3].expand(H, W, 3).clone()
        zeros = torch.zeros(H, W, dtype=dt, device=dev)
        out = RenderOutput(color, zeros, zeros.clone(), torch.full((H, W, topk), -1, dtype=torch.int64, device=dev),
                           torch.zeros(H, W, topk, dtype=dt, device=dev), torch.zeros(0, dtype=torch.int32, device=dev))
    elif be == "gsplat":
        out = _render_gsplat(means, quats, scales, opacities, colors, camera, T_cw, bg, topk, near)
    else:
        idx = None
        if cull:
            keep = frustum_cull(means.detach(), scales.detach(), T_cw.detach(), camera.fx, camera.fy, camera.cx,
                                camera.cy, W, H, near=near)
            if not bool(keep.all()):
                idx = torch.nonzero(keep).squeeze(1)
                means, quats, scales, opacities, colors = (x[idx] for x in (means, quats, scales, opacities, colors))
        # the compiled projection where the compositing is compiled too (float32); the torch one otherwise
        proj = (project_cpu if be == "cpu" and dt == torch.float32 else project)(
            means, quats, scales, T_cw, camera.fx, camera.fy, camera.cx, camera.cy, W, H, near=near)
        feats = torch.cat([colors, proj.depths[:, None]], 1)
        if be == "cpu":
            if dev.type != "cpu":
                raise RasterError("the 'cpu' backend needs CPU tensors")
            if pixels is not None and tuple(pixels.shape) != (H, W):
                raise RasterError(f"pixels must be [{H}, {W}], got {tuple(pixels.shape)}")
            img, alpha, ids, w = rasterize_cpu(proj.means2d.float(), proj.conics.float(), opacities.float(),
                                               feats.float(), proj.depths, proj.radii, bg.float(), W, H, topk, pixels)
            img, alpha, w = img.to(dt), alpha.to(dt), w.to(dt)
            ids = ids.long()
        elif be == "reference":
            img, alpha, ids, w = rasterize_reference(proj.means2d, proj.conics, opacities, feats, proj.depths,
                                                     proj.radii, bg, W, H, topk)
        else:
            raise RasterError(f"unknown rasterizer backend {backend!r} (cpu, reference, gsplat, auto)")
        radii = proj.radii
        if idx is not None:  # ids and radii of the whole map
            ids = torch.where(ids >= 0, idx[ids.clamp(min=0)], ids)
            radii = torch.zeros(n, dtype=proj.radii.dtype, device=dev).index_put_((idx,), proj.radii)
        out = RenderOutput(img[..., :3], img[..., 3], alpha, ids, w, radii, proj, idx)
    if exposure is not None:
        out.color = torch.exp(exposure[0]) * out.color + exposure[1]
    return out


def _render_gsplat(means, quats, scales, opacities, colors, camera, T_cw, bg, topk, near):
    """gsplat's CUDA rasterization with the same camera model. Top-k contributors are computed by
    re-projecting on the GPU and compositing the visible set with the reference path."""
    import gsplat

    K = torch.tensor([[camera.fx, 0, camera.cx + 0.5], [0, camera.fy, camera.cy + 0.5], [0, 0, 1]],
                     dtype=means.dtype, device=means.device)  # gsplat: pixel centres at +0.5
    colors_d, alphas, meta = gsplat.rasterization(
        means, quats / torch.linalg.norm(quats, dim=-1, keepdim=True), scales, opacities, colors,
        T_cw[None], K[None], camera.width, camera.height, near_plane=near, render_mode="RGB+ED", packed=False)
    img = colors_d[0]
    alpha = alphas[0, ..., 0]
    color = img[..., :3] + (1 - alpha)[..., None] * bg[:3]
    depth = img[..., 3] * alpha  # gsplat's "ED" is normalised by alpha; ours is the plain sum
    radii = meta["radii"][0]
    if radii.dim() > 1:
        radii = radii.max(dim=-1).values
    H, W = camera.height, camera.width
    ids = torch.full((H, W, topk), -1, dtype=torch.int64, device=means.device)
    w = torch.zeros(H, W, topk, dtype=means.dtype, device=means.device)
    if topk:
        proj = project(means, quats, scales, T_cw, camera.fx, camera.fy, camera.cx, camera.cy, W, H, near=near)
        feats = torch.cat([colors, proj.depths[:, None]], 1)
        _, _, ids, w = rasterize_reference(proj.means2d.detach(), proj.conics.detach(), opacities.detach(),
                                           feats.detach(), proj.depths, proj.radii, bg, W, H, topk)
    return RenderOutput(color, depth, alpha, ids, w, radii.to(torch.int32))
