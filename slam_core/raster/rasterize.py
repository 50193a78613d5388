"""Alpha compositing of projected Gaussians: the compiled CPU path and the pure-torch reference.

Both composite ``feats`` [N, C] (colour and depth channels, in any number) front to back with
3DGS' rules (alpha = min(0.99, o exp(power)); skip alpha < 1/255; stop before transmittance would
drop below 1e-4) and return per pixel the composited features, the accumulated opacity and the
ids / weights (w = alpha T) of the ``topk`` largest contributors.
"""

from __future__ import annotations

import torch

from slam_core.raster._ext import load

ALPHA_MIN = 1.0 / 255.0
ALPHA_MAX = 0.99
T_MIN = 1e-4
TILE = 16


class _RasterizeCPU(torch.autograd.Function):
    @staticmethod
    def forward(ctx, means2d, conics, opacities, feats, depths, radii, bg, width, height, topk, pixel_mask):
        ext = load()
        m, cn, op, f, bgc = (t.detach().float().contiguous() for t in (means2d, conics, opacities, feats, bg))
        radii = radii.contiguous()
        ranges, ids = ext.bin_and_sort(m, cn, op, depths.detach().float().contiguous(), radii, width, height)
        mask = torch.empty(0, dtype=torch.uint8) if pixel_mask is None else pixel_mask.to(torch.uint8).contiguous()
        out, alpha, finalT, ncon, tk_ids, tk_w = ext.rasterize_forward(m, cn, op, f, radii, bgc, ranges, ids, width,
                                                                       height, topk, mask)
        ctx.save_for_backward(m, cn, op, f, radii, bgc, ranges, ids, finalT, ncon)
        ctx.size = (width, height)
        ctx.mark_non_differentiable(tk_ids, tk_w)
        return out, alpha, tk_ids, tk_w

    @staticmethod
    def backward(ctx, g_out, g_alpha, _g_ids, _g_w):
        ext = load()
        m, cn, op, f, radii, bgc, ranges, ids, finalT, ncon = ctx.saved_tensors
        width, height = ctx.size
        g_out = f.new_zeros(height, width, f.shape[1]) if g_out is None else g_out.float().contiguous()
        g_alpha = f.new_zeros(height, width) if g_alpha is None else g_alpha.float().contiguous()
        gm, gc, go, gf = ext.rasterize_backward(m, cn, op, f, radii, bgc, ranges, ids, finalT, ncon, g_out, g_alpha,
                                                width, height)
        return gm, gc, go, gf, None, None, None, None, None, None, None


def rasterize_cpu(means2d, conics, opacities, feats, depths, radii, bg, width, height, topk=0, pixel_mask=None):
    """Compiled tile rasterizer. Returns (image [H, W, C], alpha [H, W], topk_ids [H, W, K], topk_w).
    ``pixel_mask`` [H, W] bool: composite only those pixels (each gets a full render's bits); the others come out
    empty (the background, alpha 0, no contributor) and take no gradient."""
    return _RasterizeCPU.apply(means2d, conics, opacities, feats, depths, radii, bg, width, height, topk, pixel_mask)


def rasterize_reference(means2d, conics, opacities, feats, depths, radii, bg, width, height, topk=0,
                        rows_per_block: int = 16):
    """Plain torch: for each block of pixel rows, every Gaussian whose 3-sigma box touches it, sorted by
    depth, composited densely with a cumulative product. Slow; for tests and as the speed baseline."""
    C = feats.shape[1]
    dev, dt = means2d.device, means2d.dtype
    order = torch.argsort(depths.detach(), stable=True)
    out_rows, alpha_rows, ids_rows, w_rows = [], [], [], []
    vis = radii > 0
    for y0 in range(0, height, rows_per_block):
        y1 = min(height, y0 + rows_per_block)
        r = radii.to(dt)
        my = means2d[:, 1].detach()
        sel = order[(vis & (my + r >= y0 - 0.5) & (my - r <= y1 - 0.5))[order]]
        ys, xs = torch.meshgrid(torch.arange(y0, y1, device=dev, dtype=dt), torch.arange(width, device=dev, dtype=dt),
                                indexing="ij")
        P = ys.numel()
        if sel.numel() == 0:
            out_rows.append(bg.expand(y1 - y0, width, C))
            alpha_rows.append(torch.zeros(y1 - y0, width, dtype=dt, device=dev))
            ids_rows.append(torch.full((y1 - y0, width, topk), -1, dtype=torch.int64, device=dev))
            w_rows.append(torch.zeros(y1 - y0, width, topk, dtype=dt, device=dev))
            continue
        dx = xs.reshape(P, 1) - means2d[sel, 0][None]
        dy = ys.reshape(P, 1) - means2d[sel, 1][None]
        a, b, c = conics[sel, 0][None], conics[sel, 1][None], conics[sel, 2][None]
        power = -0.5 * (a * dx * dx + c * dy * dy) - b * dx * dy
        alpha = torch.clamp(opacities[sel][None] * torch.exp(power), max=ALPHA_MAX)
        # the fast path only looks at Gaussians whose tile box holds the pixel, and only at pixels in
        # their 3-sigma box: the same tests here
        rad = radii[sel].to(dt)[None]
        mx, myy = means2d[sel, 0].detach()[None], means2d[sel, 1].detach()[None]
        tx0 = torch.clamp(torch.floor((mx - rad) / TILE), min=0) * TILE
        tx1 = (torch.floor((mx + rad) / TILE) + 1) * TILE
        ty0 = torch.clamp(torch.floor((myy - rad) / TILE), min=0) * TILE
        ty1 = (torch.floor((myy + rad) / TILE) + 1) * TILE
        px, py = xs.reshape(P, 1), ys.reshape(P, 1)
        in_tile = (px >= tx0) & (px < tx1) & (py >= ty0) & (py < ty1)
        in_tile &= ((px - mx).abs() <= rad) & ((py - myy).abs() <= rad)  # the 3-sigma pixel box
        use = in_tile & (power <= 0) & (alpha >= ALPHA_MIN)
        alpha = torch.where(use, alpha, torch.zeros_like(alpha))
        T_incl = torch.cumprod(1 - alpha, dim=1)
        keep = T_incl >= T_MIN
        alpha = torch.where(keep, alpha, torch.zeros_like(alpha))
        T_incl = torch.cumprod(1 - alpha, dim=1)
        T_excl = torch.cat([torch.ones_like(T_incl[:, :1]), T_incl[:, :-1]], 1)
        w = alpha * T_excl
        img = w @ feats[sel] + T_incl[:, -1:] * bg[None]
        out_rows.append(img.reshape(y1 - y0, width, C))
        alpha_rows.append((1 - T_incl[:, -1]).reshape(y1 - y0, width))
        k = min(topk, sel.numel())
        if topk:
            tw, ti = torch.topk(w.detach(), k, dim=1)
            gid = torch.where(tw > 0, sel[ti], torch.full_like(ti, -1))
            if k < topk:
                gid = torch.cat([gid, torch.full((P, topk - k), -1, dtype=gid.dtype, device=dev)], 1)
                tw = torch.cat([tw, torch.zeros(P, topk - k, dtype=dt, device=dev)], 1)
            ids_rows.append(gid.reshape(y1 - y0, width, topk))
            w_rows.append(tw.reshape(y1 - y0, width, topk))
        else:
            ids_rows.append(torch.zeros(y1 - y0, width, 0, dtype=torch.int64, device=dev))
            w_rows.append(torch.zeros(y1 - y0, width, 0, dtype=dt, device=dev))
    return torch.cat(out_rows), torch.cat(alpha_rows), torch.cat(ids_rows), torch.cat(w_rows)
