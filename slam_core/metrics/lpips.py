"""LPIPS (Zhang et al. 2018, v0.1) as the `lpips` package computes it, for renders against frames.

The perceptual distance needs two sets of weights that cannot ship here: the ImageNet backbone
(torchvision's AlexNet / VGG16 files, normally downloaded into torch's hub cache) and the package's
small linear heads (``lpips/weights/v0.1/{alex,vgg}.pth``, inside the `lpips` wheel). With both
present:

- if ``import lpips`` works (torchvision importable), the package's own ``lpips.LPIPS`` is used;
- otherwise (no torchvision, or a torchvision build that does not load with this torch, e.g. PyPI's
  CUDA wheel beside a CPU torch) the same network is built here: the backbone's layers in
  torchvision's layout (so its checkpoint loads unchanged), the package's ScalingLayer constants,
  channel-unit normalisation, squared differences, its 1x1 linear heads, spatial mean, sum over
  layers. ``tests/test_lpips.py`` runs the package's own code beside it on the same weights.

A missing file is a one-line :class:`LpipsUnavailable` naming it, never a silent zero. MonoGS (and so
S3PO-GS) report LPIPS with AlexNet on [0, 1] images (torchmetrics ``normalize=True``); 3DGS's
metrics.py uses VGG. Both are offered; ``alex`` is the default.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

from slam_core.errors import BlendslamError

# torchvision's checkpoint names (torch.hub cache: $TORCH_HOME/hub/checkpoints/), and the package's heads
BACKBONE_FILES = {"alex": "alexnet-owt-7be5be79.pth", "vgg": "vgg16-397923af.pth"}
CHANNELS = {"alex": (64, 192, 384, 256, 256), "vgg": (64, 128, 256, 512, 512)}
# the layer index in torchvision's `features` after which each LPIPS tap is taken (relu1..relu5)
TAPS = {"alex": (1, 4, 7, 9, 11), "vgg": (3, 8, 15, 22, 29)}
SHIFT = (-0.030, -0.088, -0.188)  # lpips.ScalingLayer
SCALE = (0.458, 0.448, 0.450)


class LpipsUnavailable(BlendslamError):
    """LPIPS cannot be computed here (a missing weight file or package); the message names what is missing."""


def backbone_path(net: str, hub_dir: str | Path | None = None) -> Path:
    import torch

    if net not in BACKBONE_FILES:
        raise LpipsUnavailable(f"LPIPS net must be one of {sorted(BACKBONE_FILES)}, got {net!r}")
    return Path(hub_dir or torch.hub.get_dir()) / "checkpoints" / BACKBONE_FILES[net]


def heads_path(net: str) -> Path:
    """The package's v0.1 linear heads, found without importing the package (its import needs torchvision)."""
    spec = importlib.util.find_spec("lpips")
    if spec is None or not spec.submodule_search_locations:
        raise LpipsUnavailable(f"LPIPS needs the 'lpips' package for its linear heads (weights/v0.1/{net}.pth): "
                               "pip install --no-deps lpips==0.1.4")
    p = Path(list(spec.submodule_search_locations)[0]) / "weights" / "v0.1" / f"{net}.pth"
    if not p.is_file():
        raise LpipsUnavailable(f"LPIPS linear heads not found: {p}")
    return p


def backbone_features(net: str):
    """torchvision's ``alexnet().features`` / ``vgg16().features`` layer for layer (same indices, same shapes)."""
    import torch.nn as nn

    if net == "alex":
        return nn.Sequential(
            nn.Conv2d(3, 64, 11, stride=4, padding=2), nn.ReLU(inplace=True), nn.MaxPool2d(3, 2),
            nn.Conv2d(64, 192, 5, padding=2), nn.ReLU(inplace=True), nn.MaxPool2d(3, 2),
            nn.Conv2d(192, 384, 3, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(384, 256, 3, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(256, 256, 3, padding=1), nn.ReLU(inplace=True), nn.MaxPool2d(3, 2))
    layers, c = [], 3
    for v in (64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M", 512, 512, 512, "M"):
        if v == "M":
            layers.append(nn.MaxPool2d(2, 2))
        else:
            layers += [nn.Conv2d(c, v, 3, padding=1), nn.ReLU(inplace=True)]
            c = v
    return nn.Sequential(*layers)


class _Lpips:
    """The LPIPS v0.1 network on backbone + head state dicts (eval mode, no grad)."""

    def __init__(self, net: str, backbone_state: dict, heads_state: dict):
        import torch

        self.net = net
        self.features = backbone_features(net).eval()
        feats = {k[len("features."):]: v for k, v in backbone_state.items() if k.startswith("features.")}
        self.features.load_state_dict(feats)  # strict: a checkpoint of another layout is an error here
        self.heads = [heads_state[f"lin{i}.model.1.weight"].float() for i in range(5)]
        for i, (h, c) in enumerate(zip(self.heads, CHANNELS[net])):
            if tuple(h.shape) != (1, c, 1, 1):
                raise LpipsUnavailable(f"LPIPS head lin{i} has shape {tuple(h.shape)}, expected (1, {c}, 1, 1)")
        self.shift = torch.tensor(SHIFT)[None, :, None, None]
        self.scale = torch.tensor(SCALE)[None, :, None, None]

    def _taps(self, x):
        out, taps = x, set(TAPS[self.net])
        res = []
        for i, layer in enumerate(self.features):
            out = layer(out)
            if i in taps:
                res.append(out)
            if i >= max(taps):
                break
        return res

    def __call__(self, a, b):
        """a, b: [N, 3, H, W] in [-1, 1]; the distance per image, [N]."""
        import torch
        import torch.nn.functional as F

        with torch.no_grad():
            fa = self._taps((a - self.shift) / self.scale)
            fb = self._taps((b - self.shift) / self.scale)
            val = 0
            for x, y, w in zip(fa, fb, self.heads):
                x = x / (torch.sqrt((x * x).sum(1, keepdim=True)) + 1e-10)
                y = y / (torch.sqrt((y * y).sum(1, keepdim=True)) + 1e-10)
                val = val + F.conv2d((x - y) ** 2, w).mean((2, 3), keepdim=True)
            return val.reshape(-1)


def load_lpips(net: str = "alex", hub_dir: str | Path | None = None, prefer_package: bool = True):
    """A callable ``f(img, ref) -> float`` on [H, W, 3] images in [0, 1] (numpy or torch).
    Raises :class:`LpipsUnavailable` (one line, naming the file) when a weight file is missing."""
    import torch

    bb = backbone_path(net, hub_dir)
    if not bb.is_file():
        raise LpipsUnavailable(f"LPIPS ({net}) needs torchvision's ImageNet backbone weights at {bb} "
                               f"(download {BACKBONE_FILES[net]} there where there is internet; not shipped)")
    heads = heads_path(net)
    model = None
    if prefer_package:
        prev = torch.hub.get_dir()
        try:  # the package itself, when it imports (it needs a working torchvision, which reads the hub dir)
            import lpips as _lp

            torch.hub.set_dir(str(bb.parent.parent))
            model = _lp.LPIPS(net=net, version="0.1", verbose=False).eval()
        except Exception:  # noqa: BLE001  (ImportError, or torchvision's ops failing to register)
            model = None
        finally:
            torch.hub.set_dir(prev)  # the caller's torch keeps its own hub folder
    if model is None:
        model = _Lpips(net, torch.load(bb, map_location="cpu", weights_only=True),
                       torch.load(heads, map_location="cpu", weights_only=True))

    def dist(img, ref) -> float:
        t = [torch.as_tensor(np.asarray(x, np.float32)).permute(2, 0, 1)[None] * 2 - 1 for x in (img, ref)]
        with torch.no_grad():
            return float(model(t[0], t[1]).reshape(-1)[0])

    dist.impl = "lpips-package" if not isinstance(model, _Lpips) else "blendslam"
    return dist
