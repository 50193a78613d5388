"""Adapters for the real foundation models: MapAnything, MASt3R, DUSt3R.

Each loads a local checkpoint (argument, or ``$BLENDSLAM_<NAME>_CKPT``), runs the upstream model
through its own API and converts the outputs exactly into blendslam's frame: the network sees the
image resized (and, for DUSt3R / MASt3R, centre-cropped to multiples of 16); predictions are
resampled back onto the original pixel grid (bilinear, pixel-centre exact), pixels outside the
crop get confidence 0, and match coordinates are mapped back the same way. The network-resolution
intrinsics are ``K.resized(...).cropped(offset)``.

The upstream packages and weights are not installable on the project's machines; tests drive these
adapters with stand-in modules that have the upstream APIs' exact keys and shapes.
"""

from __future__ import annotations

import importlib
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from slam_core.camera import PinholeCamera
from slam_core.priors.base import GeometryPrior, Matches, PriorBatch, PriorError, PriorFrame

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406])
IMAGENET_STD = np.array([0.229, 0.224, 0.225])


def _import(module: str, what: str):
    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise PriorError(f"{what} needs the upstream package providing '{module}' ({e.msg}); install it where "
                         f"its weights are, or export its outputs with 'blendslam export-prior' and use "
                         f"'precomputed:DIR'") from None


def _checkpoint(name: str, ckpt: str | None) -> Path:
    env = f"BLENDSLAM_{name.upper()}_CKPT"
    path = ckpt or os.environ.get(env)
    if not path:
        raise PriorError(f"{name}: no checkpoint given (use '{name}:PATH' or set ${env})")
    p = Path(path)
    if not p.exists():
        raise PriorError(f"{name}: checkpoint {p} not found")
    return p


@dataclass
class NetGeometry:
    """How an original image maps onto the network input: resize to (rw, rh), then crop (x0, y0, w, h)."""

    orig: PinholeCamera
    rw: int
    rh: int
    x0: int
    y0: int
    w: int
    h: int

    @property
    def camera(self) -> PinholeCamera:
        """Intrinsics of the network input (resize, then the crop offset)."""
        return self.orig.resized(self.rw, self.rh).cropped(self.x0, self.y0, self.w, self.h)

    def to_net(self, u, v):
        sx, sy = self.rw / self.orig.width, self.rh / self.orig.height
        return (np.asarray(u) + 0.5) * sx - 0.5 - self.x0, (np.asarray(v) + 0.5) * sy - 0.5 - self.y0

    def to_orig(self, x, y):
        sx, sy = self.rw / self.orig.width, self.rh / self.orig.height
        return (np.asarray(x) + self.x0 + 0.5) / sx - 0.5, (np.asarray(y) + self.y0 + 0.5) / sy - 0.5

    def image(self, rgb: np.ndarray) -> np.ndarray:
        import cv2

        interp = cv2.INTER_AREA if self.rw < self.orig.width else cv2.INTER_CUBIC
        r = cv2.resize(rgb, (self.rw, self.rh), interpolation=interp)
        return r[self.y0:self.y0 + self.h, self.x0:self.x0 + self.w]

    def resample(self, arr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Network-grid array [h, w, ...] -> original grid (bilinear) and a mask of covered pixels."""
        import cv2

        u, v = self.orig.pixel_grid()
        x, y = self.to_net(u, v)
        inside = (x >= 0) & (x <= self.w - 1) & (y >= 0) & (y <= self.h - 1)
        a = np.ascontiguousarray(arr, np.float32)
        out = cv2.remap(a, x.astype(np.float32), y.astype(np.float32), cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        if a.ndim == 3 and out.ndim == 2:
            out = out[..., None]
        return out, inside


def dust3r_geometry(cam: PinholeCamera, size: int = 512, square_ok: bool = False) -> NetGeometry:
    """dust3r.utils.image.load_images(size=512): long edge to 512 (rounded), centre crop to
    multiples of 16 (height to 3/4 of the width for square images unless square_ok)."""
    S = max(cam.width, cam.height)
    rw, rh = (int(round(x * size / S)) for x in (cam.width, cam.height))
    cx, cy = rw // 2, rh // 2
    halfw, halfh = ((2 * cx) // 16) * 8, ((2 * cy) // 16) * 8
    if not square_ok and rw == rh:
        halfh = 3 * halfw // 4
    return NetGeometry(cam, rw, rh, cx - halfw, cy - halfh, 2 * halfw, 2 * halfh)


def mapanything_geometry(cam: PinholeCamera, width: int = 518, patch: int = 14) -> NetGeometry:
    """MapAnything's 518 resolution set: width 518, height the nearest multiple of 14 keeping the
    aspect (4:3 -> 518 x 392); no crop."""
    h = int(round(width * cam.height / cam.width / patch)) * patch
    return NetGeometry(cam, width, h, 0, 0, width, h)


def _conf01(conf: np.ndarray) -> np.ndarray:
    """DUSt3R-family confidences are 1 + exp(x) >= 1: map to [0, 1) as 1 - 1/conf."""
    c = np.asarray(conf, np.float64)
    return np.clip(1.0 - 1.0 / np.maximum(c, 1.0), 0.0, 1.0).astype(np.float32)


def _to_numpy(t):
    return t.detach().cpu().numpy() if hasattr(t, "detach") else np.asarray(t)


def _frame_from_net(index, geo: NetGeometry, pts_net, conf_net, T=None) -> PriorFrame:
    pts, inside = geo.resample(pts_net)
    conf, _ = geo.resample(conf_net)
    conf = np.where(inside, conf.reshape(inside.shape), 0).astype(np.float32)
    pts = np.where(inside[..., None], pts.reshape(*inside.shape, 3), 0).astype(np.float32)
    depth = np.where(inside & (pts[..., 2] > 0), pts[..., 2], 0).astype(np.float32)
    conf = np.where(depth > 0, conf, 0).astype(np.float32)
    return PriorFrame(index, pts, depth, conf, T)


class _Dust3rFamily(GeometryPrior):
    name = "dust3r"
    model_module, model_class = "dust3r.model", "AsymmetricCroCo3DStereo"

    def __init__(self, ckpt=None, device: str = "cpu"):
        self.ckpt = _checkpoint(self.name, ckpt)
        mod = _import(self.model_module, self.name)
        self.inference = _import("dust3r.inference", self.name).inference
        self.model = getattr(mod, self.model_class).from_pretrained(str(self.ckpt)).to(device).eval()
        self.device = device

    def describe(self):
        return {"prior": self.name, "checkpoint": str(self.ckpt)}

    def __reduce__(self):  # a checkpoint-loaded network pickles as where it came from (run checkpoints)
        return (type(self), (self.ckpt, self.device))

    def _view(self, rgb, geo: NetGeometry, idx: int) -> dict:
        import torch

        img = geo.image(rgb).astype(np.float32) / 255.0 * 2.0 - 1.0  # ImgNorm: [-1, 1]
        return {"img": torch.from_numpy(img).permute(2, 0, 1)[None], "true_shape": np.int32([[geo.h, geo.w]]),
                "idx": idx, "instance": str(idx)}

    def _pair(self, fa, fb, ia, ib):
        ga, gb = dust3r_geometry(fa.camera), dust3r_geometry(fb.camera)
        out = self.inference([(self._view(fa.rgb, ga, ia), self._view(fb.rgb, gb, ib))], self.model, self.device,
                             batch_size=1, verbose=False)
        return out, ga, gb

    def predict(self, frames, pairs=()) -> PriorBatch:
        res = []
        for k, f in enumerate(frames):
            out, g, _ = self._pair(f, f, k, k)  # a frame's own depth: the pair (img, img), as S3PO-GS does
            p1 = out["pred1"]
            res.append(_frame_from_net(f.index, g, _to_numpy(p1["pts3d"])[0], _conf01(_to_numpy(p1["conf"])[0])))
        matches = {(a, b): self._matches(frames[a], frames[b], a, b) for a, b in pairs} if self.provides_matches else {}
        return PriorBatch(res, matches).check()

    def _matches(self, fa, fb, a, b):  # pragma: no cover - DUSt3R has no descriptors
        return None


class DUSt3RPrior(_Dust3rFamily):
    name = "dust3r"


class MASt3RPrior(_Dust3rFamily):
    name = "mast3r"
    model_module, model_class = "mast3r.model", "AsymmetricMASt3R"
    provides_matches = True

    def __init__(self, ckpt=None, device="cpu", subsample: int = 8):
        super().__init__(ckpt, device)
        self.fast_nn = _import("mast3r.fast_nn", self.name).fast_reciprocal_NNs
        self.subsample = subsample

    def __reduce__(self):
        return (type(self), (self.ckpt, self.device, self.subsample))

    def _matches(self, fa, fb, a, b) -> Matches:
        out, ga, gb = self._pair(fa, fb, a, b)
        d1, d2 = out["pred1"]["desc"][0], out["pred2"]["desc"][0]
        xy1, xy2 = self.fast_nn(d1, d2, subsample_or_initxy1=self.subsample, device=self.device, dist="dot",
                                block_size=2**13)
        xy1, xy2 = np.asarray(_to_numpy(xy1), float), np.asarray(_to_numpy(xy2), float)
        c1 = _to_numpy(out["pred1"].get("desc_conf", out["pred1"]["conf"]))[0]
        c2 = _to_numpy(out["pred2"].get("desc_conf", out["pred2"]["conf"]))[0]
        conf = _conf01(c1[xy1[:, 1].astype(int), xy1[:, 0].astype(int)] * c2[xy2[:, 1].astype(int), xy2[:, 0].astype(int)])
        ua = np.stack(ga.to_orig(xy1[:, 0], xy1[:, 1]), 1)
        ub = np.stack(gb.to_orig(xy2[:, 0], xy2[:, 1]), 1)
        return Matches(ua.astype(np.float32), ub.astype(np.float32), conf)


class MapAnythingPrior(GeometryPrior):
    name = "mapanything"
    provides_poses = True

    def __init__(self, ckpt=None, device: str = "cpu"):
        self.ckpt = _checkpoint(self.name, ckpt)
        mod = _import("mapanything.models", self.name)
        self.model = mod.MapAnything.from_pretrained(str(self.ckpt)).to(device).eval()
        self.device = device

    def describe(self):
        return {"prior": self.name, "checkpoint": str(self.ckpt)}

    def __reduce__(self):  # a checkpoint-loaded network pickles as where it came from (run checkpoints)
        return (type(self), (self.ckpt, self.device))

    def predict(self, frames, pairs=()) -> PriorBatch:
        import torch

        geos, views = [], []
        for f in frames:
            g = mapanything_geometry(f.camera)
            img = (g.image(f.rgb).astype(np.float64) / 255.0 - IMAGENET_MEAN) / IMAGENET_STD
            views.append({"img": torch.from_numpy(img.astype(np.float32)).permute(2, 0, 1)[None],
                          "true_shape": np.int32([[g.h, g.w]]), "data_norm_type": ["dinov2"]})
            geos.append(g)
        with torch.no_grad():
            preds = self.model.infer(views, memory_efficient_inference=False)
        out = []
        for f, g, p in zip(frames, geos, preds):
            pts = _to_numpy(p["pts3d_cam"])[0]
            conf = _to_numpy(p["conf"])[0]
            if "mask" in p:
                conf = conf * _to_numpy(p["mask"])[0].reshape(conf.shape)
            T = _to_numpy(p["camera_poses"])[0].astype(np.float64)  # cam2world, world = view 0
            out.append(_frame_from_net(f.index, g, pts, _conf01(conf), T))
        return PriorBatch(out).check()


def make(name: str, ckpt: str | None) -> GeometryPrior:
    return {"mapanything": MapAnythingPrior, "mast3r": MASt3RPrior, "dust3r": DUSt3RPrior}[name](ckpt)
