"""The trainable 3DGS map of S3PO-GS: a parameter view of ``GaussianMap`` (the same field names:
means, scales, rotations, opacities, colors, n_obs, kf_birth), one Adam optimiser whose state follows
every insertion and removal, 3DGS densification (clone / split by view-space gradient) and pruning.

Each field is optimised as a raw parameter (``raw[field]``); ``ACTIVATIONS`` is the one place that
says how a raw parameter becomes the field's value and back (scales: exp / log, opacities: sigmoid /
logit, colours: clamped to [0, 1]; rotations stay unnormalised quaternions, which the rasterizer
normalises, and are normalised on export)."""

from __future__ import annotations

import numpy as np
import torch

from slam_core.gaussians import GaussianMap

_PARAMS = ("means", "scales", "rotations", "opacities", "colors")


def _logit(p):
    p = torch.as_tensor(p).clamp(1e-4, 1 - 1e-4)
    return torch.log(p / (1 - p))


def _same(x):
    return x


#: field -> (raw parameter -> value, value -> raw parameter)
ACTIVATIONS = {
    "means": (_same, _same),
    "scales": (torch.exp, lambda s: s.clamp(min=1e-6).log()),
    "rotations": (_same, _same),
    "opacities": (torch.sigmoid, _logit),
    "colors": (lambda c: c.clamp(0, 1), _same),
}


def knn_scales(points: np.ndarray, point_size: float, k: int = 3) -> np.ndarray:
    """Isotropic start scale per point: sqrt(mean squared distance to its k nearest neighbours * point_size)."""
    from scipy.spatial import cKDTree

    if len(points) <= k:
        return np.full(len(points), 0.01)
    d, _ = cKDTree(points).query(points, k + 1, workers=-1)
    return np.sqrt(np.maximum((d[:, 1:] ** 2).mean(1) * point_size, 1e-10))


class TrainableGaussians:
    """Parameters as leaf tensors in one ``torch.optim.Adam``; per-Gaussian bookkeeping beside them."""

    def __init__(self, lrs: dict[str, float]):
        """``lrs``: the learning rate of each field's raw parameter (keys: the fields of ``_PARAMS``)."""
        self.lrs = dict(lrs)
        self.raw = {k: torch.zeros((0,) + s, requires_grad=True) for k, s in
                    zip(_PARAMS, [(3,), (3,), (4,), (), (3,)])}
        self.kf_birth = torch.zeros(0, dtype=torch.int64)
        self.n_obs = torch.zeros(0, dtype=torch.int64)     # keyframes that saw the Gaussian
        self.far = torch.zeros(0, dtype=torch.bool)       # sky / background Gaussians (no geometry)
        self.max_log_scale = torch.zeros(0)               # bound of each raw (log) scale after a step; inf: none
        self.grad_accum = torch.zeros(0)
        self.grad_count = torch.zeros(0)
        self.uid = torch.zeros(0, dtype=torch.int64)      # stable identity across edits (covisibility)
        self._next_uid = 0
        # fused: one pass over each parameter and its moments (the same update as the per-op loop, rounded
        # differently): 1.4-1.7 ms a step of a 208k-Gaussian map on CPU against 5.7-10.7 (1 or 2 threads)
        self.opt = torch.optim.Adam([{"params": [self.raw[k]], "lr": self.lrs[k], "name": k} for k in _PARAMS],
                                    eps=1e-15, fused=True)

    def __len__(self):
        return int(self.raw["means"].shape[0])

    # ---------------------------------------------------------------- the fields (differentiable)
    def value(self, field: str, raw: dict | None = None) -> torch.Tensor:
        """A field's value from its raw parameter (``raw``: another set of raw rows, e.g. a subset)."""
        return ACTIVATIONS[field][0]((raw or self.raw)[field])

    means = property(lambda self: self.value("means"))
    scales = property(lambda self: self.value("scales"))
    rotations = property(lambda self: self.value("rotations"))
    opacities = property(lambda self: self.value("opacities"))
    colors = property(lambda self: self.value("colors"))

    def render(self, camera, T_world_cam, subset: torch.Tensor | None = None, detach: bool = False, **kw):
        """Render the map (or the Gaussians in the bool mask ``subset``; topk ids then index the subset).
        ``detach``: the parameters as constants (gradients reach only the pose and the exposure)."""
        from slam_core.raster import render

        raw = self.raw if subset is None else {k: v[subset] for k, v in self.raw.items()}
        if detach:
            raw = {k: v.detach() for k, v in raw.items()}
        return render(*(self.value(k, raw) for k in ("means", "rotations", "scales", "opacities", "colors")),
                      camera, T_world_cam, **kw)

    # ---------------------------------------------------------------- editing (keeps Adam state aligned)
    def _replace(self, new: dict[str, torch.Tensor], keep: torch.Tensor | None, n_new: int):
        """Set each parameter to ``new[k]`` (old rows ``keep`` then ``n_new`` fresh rows); Adam moments of
        kept rows survive, fresh rows start at zero."""
        for group in self.opt.param_groups:
            k = group["name"]
            old = group["params"][0]
            param = new[k].detach().clone().requires_grad_(True)
            st = self.opt.state.pop(old, None)
            if st:
                for m in ("exp_avg", "exp_avg_sq"):
                    kept = st[m][keep] if keep is not None else st[m]
                    st[m] = torch.cat([kept, torch.zeros((n_new,) + kept.shape[1:], dtype=kept.dtype)])
                self.opt.state[param] = st
            group["params"][0] = param
            self.raw[k] = param

    def add(self, means, scales, colors, opacity: float, kf: int, far=None, rotations=None, max_scale=None):
        """Append Gaussians; ``max_scale`` [n] (or None: unbounded): the largest scale each may grow to."""
        means = torch.as_tensor(means, dtype=torch.float32).reshape(-1, 3)
        n = len(means)
        if n == 0:
            return
        scales = torch.as_tensor(scales, dtype=torch.float32).reshape(n, -1).expand(n, 3)
        q = torch.tensor([1.0, 0, 0, 0]).repeat(n, 1) if rotations is None else torch.as_tensor(rotations, dtype=torch.float32)
        values = {"means": means, "scales": scales, "rotations": q, "opacities": torch.full((n,), float(opacity)),
                  "colors": torch.as_tensor(colors, dtype=torch.float32).reshape(n, 3)}
        fresh = {k: ACTIVATIONS[k][1](v) for k, v in values.items()}
        self._replace({k: torch.cat([self.raw[k].detach(), fresh[k]]) for k in _PARAMS}, None, n)
        self.kf_birth = torch.cat([self.kf_birth, torch.full((n,), int(kf), dtype=torch.int64)])
        self.n_obs = torch.cat([self.n_obs, torch.zeros(n, dtype=torch.int64)])
        self.far = torch.cat([self.far, torch.zeros(n, dtype=torch.bool) if far is None else torch.as_tensor(far).bool()])
        cap = torch.full((n,), float("inf")) if max_scale is None else torch.as_tensor(
            max_scale, dtype=torch.float32).reshape(n).clamp(min=1e-6).log()
        self.max_log_scale = torch.cat([self.max_log_scale, cap])
        self.grad_accum = torch.cat([self.grad_accum, torch.zeros(n)])
        self.grad_count = torch.cat([self.grad_count, torch.zeros(n)])
        self.uid = torch.cat([self.uid, self._new_uids(n)])

    def seen(self, uids: np.ndarray) -> np.ndarray:
        """Rows whose uid is in ``uids`` (a bool mask, ``np.isin(self.uid, uids)``): uids are counters below
        ``_next_uid``, so one lookup table instead of isin's sort of the whole map (8 per prune)."""
        lut = np.zeros(self._next_uid, bool)
        lut[np.asarray(uids, np.int64)] = True
        return lut[self.uid.numpy()]

    def _new_uids(self, n: int) -> torch.Tensor:
        u = torch.arange(self._next_uid, self._next_uid + n, dtype=torch.int64)
        self._next_uid += n
        return u

    def _extend_rows(self, idx: torch.Tensor, overrides: dict[str, torch.Tensor] | None = None):
        """Append copies of rows ``idx`` (with some raw parameters overridden)."""
        fresh = {k: (overrides or {}).get(k, self.raw[k].detach()[idx]) for k in _PARAMS}
        self._replace({k: torch.cat([self.raw[k].detach(), fresh[k]]) for k in _PARAMS}, None, len(idx))
        for name in ("kf_birth", "n_obs", "far", "max_log_scale"):
            t = getattr(self, name)
            setattr(self, name, torch.cat([t, t[idx]]))
        self.grad_accum = torch.cat([self.grad_accum, torch.zeros(len(idx))])
        self.grad_count = torch.cat([self.grad_count, torch.zeros(len(idx))])
        self.uid = torch.cat([self.uid, self._new_uids(len(idx))])

    def remove(self, mask: torch.Tensor) -> int:
        mask = torch.as_tensor(mask, dtype=torch.bool)
        if not bool(mask.any()):
            return 0
        keep = ~mask
        self._replace({k: self.raw[k].detach()[keep] for k in _PARAMS}, keep, 0)
        for name in ("kf_birth", "n_obs", "far", "max_log_scale", "grad_accum", "grad_count", "uid"):
            setattr(self, name, getattr(self, name)[keep])
        return int(mask.sum())

    # ---------------------------------------------------------------- optimisation helpers
    def step(self):
        self.opt.step()
        self.opt.zero_grad(set_to_none=True)
        with torch.no_grad():
            self.raw["colors"].clamp_(0, 1)
            if self.bounded:
                torch.minimum(self.raw["scales"], self.max_log_scale[:, None], out=self.raw["scales"])

    @property
    def bounded(self) -> bool:
        """Whether any Gaussian's scale is bounded (``add(max_scale=...)``)."""
        return bool(torch.isfinite(self.max_log_scale).any())

    def restart_optimizer(self):
        """Forget Adam's moments (a new optimisation phase): its first step then moves each raw parameter by
        its learning rate along the gradient's sign, whatever the earlier gradients were."""
        self.opt.state.clear()

    def accumulate_grad(self, projected, width: int, height: int, index=None):
        """3DGS densification statistic: the norm of the NDC-space gradient of each visible 2D mean
        (``index``: the Gaussians ``projected`` holds, a frustum-culled render's ``RenderOutput.index``)."""
        g = projected.means2d.grad
        if g is None:
            return
        vis = projected.radii > 0
        ndc = g.detach() * torch.tensor([width / 2.0, height / 2.0])
        rows = torch.nonzero(vis).squeeze(1) if index is None else index[vis]
        self.grad_accum[rows] += ndc[vis].norm(dim=-1)
        self.grad_count[rows] += 1

    def densify_and_prune(self, grad_thresh: float, extent: float, min_opacity: float, max_screen_frac: float = 0.0):
        """Clone small Gaussians and split large ones whose mean gradient exceeds the threshold; prune
        transparent ones. Returns (cloned, split, pruned)."""
        from slam_core.geometry.rotations import matrix_from_quat_wxyz as quat_to_rotmat

        avg = torch.where(self.grad_count > 0, self.grad_accum / self.grad_count.clamp(min=1), torch.zeros_like(self.grad_accum))
        hot = avg >= grad_thresh
        big = self.scales.detach().max(-1).values > 0.01 * extent
        clone_idx = torch.nonzero(hot & ~big & ~self.far).squeeze(-1)
        split_idx = torch.nonzero(hot & big).squeeze(-1)
        n0 = len(self)
        if len(clone_idx):
            self._extend_rows(clone_idx)
        if len(split_idx):
            s = self.scales.detach()[split_idx]
            R = quat_to_rotmat(self.raw["rotations"].detach()[split_idx])
            new_means, new_log_s = [], []
            for _ in range(2):
                off = (R @ (torch.randn_like(s) * s)[..., None])[..., 0]
                new_means.append(self.raw["means"].detach()[split_idx] + off)
                new_log_s.append((s / 1.6).log())
            idx2 = torch.cat([split_idx, split_idx])
            self._extend_rows(idx2, {"means": torch.cat(new_means), "scales": torch.cat(new_log_s)})
        drop = torch.zeros(len(self), dtype=torch.bool)
        drop[split_idx] = True  # the parents of split Gaussians
        drop |= self.opacities.detach() < min_opacity
        pruned = self.remove(drop)
        self.grad_accum.zero_()
        self.grad_count.zero_()
        return len(clone_idx), len(split_idx), pruned - len(split_idx) if n0 else pruned

    def reset_opacity(self, value: float = 0.01):
        with torch.no_grad():
            self.raw["opacities"].clamp_(max=float(_logit(value)))

    # ---------------------------------------------------------------- export
    def to_map(self) -> GaussianMap:
        from slam_core.geometry.rotations import matrix_from_quat_wxyz as quat_to_rotmat

        q = self.raw["rotations"].detach()
        q = q / q.norm(dim=-1, keepdim=True).clamp(min=1e-12)
        s = self.scales.detach()
        # normal = the axis of the smallest scale (a flat Gaussian's surface normal)
        R = quat_to_rotmat(q)
        n = torch.gather(R, 2, s.argmin(-1)[:, None, None].expand(-1, 3, 1))[..., 0]
        gm = GaussianMap.create(self.raw["means"].detach().clone(), s.clone(), q, self.colors.detach(),
                                self.opacities.detach(), normals=n, kf_birth=self.kf_birth.clone(),
                                sky=self.far.clone())  # flagged in map.ply ("sky"): the evaluation leaves them out
        gm.n_obs = self.n_obs.clone()
        return gm
