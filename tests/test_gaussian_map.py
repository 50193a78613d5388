import numpy as np
import pytest
import torch

from slam_core.camera import PinholeCamera
from slam_core.errors import FormatError
from slam_core.gaussians import GaussianMap
from slam_core.io.ply import read_ply


def make_map(n=50, features=True):
    g = torch.Generator().manual_seed(0)
    m = GaussianMap.create(
        torch.randn(n, 3, generator=g) + torch.tensor([0, 0, 3.0]),
        scales=torch.rand(n, 3, generator=g) * 0.1 + 0.01,
        rotations=torch.randn(n, 4, generator=g),
        colors=torch.rand(n, 3, generator=g),
        opacities=torch.rand(n, generator=g) * 0.9 + 0.05,
        normals=torch.nn.functional.normalize(torch.randn(n, 3, generator=g), dim=1),
        class_ids=torch.randint(0, 20, (n,), generator=g),
        features=torch.randn(n, 16, generator=g) if features else None,
        kf_birth=3,
    )
    m.n_obs += torch.arange(n)
    m.weight += 0.5
    return m


def test_ply_roundtrip_inria_layout(tmp_path):
    m = make_map()
    m.save_ply(tmp_path / "map.ply")
    v = read_ply(tmp_path / "map.ply")
    names = v.dtype.names
    assert names[:9] == ("x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2")
    assert "f_rest_44" in names and names.index("opacity") == 9 + 45 and "class_id" in names
    assert all(v.dtype[k] == np.float32 for k in names if k != "class_id")
    np.testing.assert_allclose(v["opacity"], np.log(m.opacities / (1 - m.opacities)).numpy(), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(v["scale_0"], np.log(m.scales[:, 0].numpy()), rtol=1e-5)
    np.testing.assert_allclose(v["rot_0"], m.rotations[:, 0].numpy(), rtol=1e-6)  # w first
    back = GaussianMap.load_ply(tmp_path / "map.ply")
    for name in ("means", "scales", "rotations", "colors", "opacities", "normals", "features"):
        torch.testing.assert_close(getattr(back, name), getattr(m, name), atol=1e-5, rtol=1e-5)
    assert torch.equal(back.class_ids, m.class_ids)


def test_state_is_lossless(tmp_path):
    m = make_map()
    m.save_state(tmp_path / "map.state")
    back = GaussianMap.load_state(tmp_path / "map.state")
    for name in ("means", "scales", "rotations", "colors", "opacities", "normals", "class_ids", "n_obs",
                 "weight", "kf_birth", "features"):
        assert torch.equal(getattr(back, name), getattr(m, name)), name


def test_bad_files(tmp_path):
    m = make_map(features=False)
    m.save_ply(tmp_path / "map.ply")
    raw = (tmp_path / "map.ply").read_bytes()
    (tmp_path / "trunc.ply").write_bytes(raw[: len(raw) - 100])
    with pytest.raises(FormatError, match="truncated"):
        GaussianMap.load_ply(tmp_path / "trunc.ply")
    (tmp_path / "cloud.ply").write_text("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
                                        "property float z\nend_header\n0 0 0\n")
    with pytest.raises(FormatError, match="not a 3DGS"):
        GaussianMap.load_ply(tmp_path / "cloud.ply")
    (tmp_path / "junk.state").write_bytes(b"\x00" * 64)
    with pytest.raises(FormatError):
        GaussianMap.load_state(tmp_path / "junk.state")


def test_select_remove_concat_submap_keep_fields_aligned():
    m = make_map()
    sub, idx = m.submap_bbox([-10, -10, 2.5], [10, 10, 10])
    assert len(sub) == len(idx) > 0 and bool((sub.means[:, 2] >= 2.5).all())
    assert torch.equal(sub.features, m.features[idx]) and torch.equal(sub.n_obs, m.n_obs[idx])
    both = m.concat(sub)
    assert len(both) == len(m) + len(sub)
    both.validate()
    kept = both.remove(both.opacities < 0.5)
    kept.validate()
    assert bool((kept.opacities >= 0.5).all())
    assert len(GaussianMap.empty(feature_dim=16).concat(m)) == len(m)
    with pytest.raises(ValueError):
        GaussianMap(**{**m.__dict__, "colors": m.colors[:3]}).validate()
    cov = m.covariances()
    R = cov - cov.transpose(1, 2)
    assert float(R.abs().max()) < 1e-6 and bool((torch.linalg.eigvalsh(cov) > 0).all())


def test_map_renders_through_the_rasterizer():
    m = make_map()
    out = m.render(PinholeCamera(64, 48, 50.0, 50.0, 31.5, 23.5), torch.eye(4), topk=2)
    assert out.color.shape == (48, 64, 3) and float(out.alpha.max()) > 0.5
