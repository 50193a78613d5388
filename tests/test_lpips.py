"""LPIPS: the package's own code and blendslam's torchvision-free network agree on the same weights;
a missing weight file is a one-line error naming it.

The ImageNet backbone weights cannot be downloaded here, so both run on one seeded random backbone in
torchvision's checkpoint layout (saved where torch's hub cache keeps it); the package's linear heads are
the real v0.1 ones from the lpips wheel. torchvision itself does not load beside the CPU torch, so the
package runs on a stand-in `torchvision.models` whose alexnet / vgg16 load that checkpoint."""

import importlib.util
import sys
import types
from pathlib import Path

import numpy as np
import pytest
import torch

from slam_core.metrics.lpips import BACKBONE_FILES, LpipsUnavailable, backbone_features, load_lpips

if importlib.util.find_spec("lpips") is None:
    pytest.skip("the lpips package is not installed (make installs it: pip install --no-deps lpips==0.1.4)",
                allow_module_level=True)


def _hub(tmp_path, net, seed=0):
    torch.manual_seed(seed)
    f = backbone_features(net)
    d = tmp_path / "hub"
    (d / "checkpoints").mkdir(parents=True, exist_ok=True)
    torch.save({f"features.{k}": v for k, v in f.state_dict().items()}, d / "checkpoints" / BACKBONE_FILES[net])
    return d


def _stand_in_torchvision(monkeypatch, hub):
    """`torchvision.models.alexnet / vgg16(pretrained=True)` as torchvision loads them: from the hub cache."""
    def make(net):
        def ctor(pretrained=False, **_):
            m = types.SimpleNamespace(features=backbone_features(net))
            if pretrained:
                sd = torch.load(Path(hub) / "checkpoints" / BACKBONE_FILES[net], weights_only=True)
                m.features.load_state_dict({k[9:]: v for k, v in sd.items()})
            return m
        return ctor

    tv = types.ModuleType("torchvision")
    tv.models = types.SimpleNamespace(alexnet=make("alex"), vgg16=make("vgg"), squeezenet1_1=None)
    monkeypatch.setitem(sys.modules, "torchvision", tv)
    monkeypatch.setitem(sys.modules, "torchvision.models", tv.models)
    for k in [k for k in sys.modules if k == "lpips" or k.startswith("lpips.")]:
        monkeypatch.delitem(sys.modules, k)


def _images():
    rng = np.random.default_rng(5)
    a = rng.random((64, 80, 3))
    out = [(a, np.clip(a + 0.05 * rng.normal(size=a.shape), 0, 1)), (a, a[::-1].copy())]
    real = sorted((Path(__file__).resolve().parents[2] / "shared" / "data" / "7scenes-redkitchen-150-199" /
                   "rgbd-frames").glob("frame-*.color.png"))[:2]
    if len(real) == 2:
        import cv2

        f0, f1 = (cv2.resize(cv2.imread(str(p))[..., ::-1], (160, 120), interpolation=cv2.INTER_AREA) / 255.0
                  for p in real)
        out.append((f1, f0))
    return out


@pytest.mark.parametrize("net", ["alex", "vgg"])
def test_lpips_matches_the_package(tmp_path, monkeypatch, net):
    hub = _hub(tmp_path, net)
    ours = load_lpips(net, hub_dir=hub, prefer_package=False)
    assert ours.impl == "blendslam"
    _stand_in_torchvision(monkeypatch, hub)
    theirs = load_lpips(net, hub_dir=hub)
    assert theirs.impl == "lpips-package"
    import lpips

    pkg = lpips.LPIPS(net=net, version="0.1", verbose=False).eval()
    for x, y in _images():
        d = ours(x, y)
        t = [torch.from_numpy(v).float().permute(2, 0, 1)[None] for v in (x, y)]
        with torch.no_grad():
            want = float(pkg(t[0], t[1], normalize=True))
        assert d > 0 and abs(d - want) < 1e-5 * max(1.0, want), (d, want)
        assert abs(theirs(x, y) - want) < 1e-6 * max(1.0, want)
        assert ours(x, x) == pytest.approx(0.0, abs=1e-7)


def test_lpips_grows_with_noise(tmp_path):
    ours = load_lpips("alex", hub_dir=_hub(tmp_path, "alex"), prefer_package=False)
    rng = np.random.default_rng(2)
    a = rng.random((64, 64, 3))
    d = [ours(np.clip(a + s * rng.normal(size=a.shape), 0, 1), a) for s in (0.02, 0.1, 0.3)]
    assert d[0] < d[1] < d[2]


def test_missing_backbone_is_one_line_naming_the_file(tmp_path):
    with pytest.raises(LpipsUnavailable) as e:
        load_lpips("alex", hub_dir=tmp_path / "empty")
    msg = str(e.value)
    assert "\n" not in msg and str(tmp_path / "empty" / "checkpoints" / "alexnet-owt-7be5be79.pth") in msg
    with pytest.raises(LpipsUnavailable, match="one of"):
        load_lpips("squeeze", hub_dir=tmp_path)
