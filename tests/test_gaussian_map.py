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
    assert not any(k.startswith("f_rest") for k in names) and names.index("opacity") == 9 and "class_id" in names
    assert all(v.dtype[k] == np.float32 for k in names if k != "class_id")
    np.testing.assert_allclose(v["opacity"], np.log(m.opacities / (1 - m.opacities)).numpy(), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(v["scale_0"], np.log(m.scales[:, 0].numpy()), rtol=1e-5)
    np.testing.assert_allclose(v["rot_0"], m.rotations[:, 0].numpy(), rtol=1e-6)  # w first
    back = GaussianMap.load_ply(tmp_path / "map.ply")
    for name in ("means", "scales", "rotations", "colors", "opacities", "normals", "features"):
        torch.testing.assert_close(getattr(back, name), getattr(m, name), atol=1e-5, rtol=1e-5)
    assert torch.equal(back.class_ids, m.class_ids)


def _inria_sh_rest(v, max_sh_degree: int) -> np.ndarray:
    """What the INRIA 3DGS code's GaussianModel.load_ply does with f_rest_*: sorted by their index, the
    count must be 3 ((d + 1)^2 - 1) for its max_sh_degree d, reshaped to [N, 3, (d + 1)^2 - 1]."""
    extra = sorted((k for k in v.dtype.names if k.startswith("f_rest_")), key=lambda k: int(k.split("_")[-1]))
    assert len(extra) == 3 * (max_sh_degree + 1) ** 2 - 3
    return np.stack([v[k] for k in extra], 1).reshape(len(v), 3, -1) if extra else np.zeros((len(v), 3, 0))


@pytest.mark.parametrize("degree", [0, 1, 3])
def test_ply_sh_degree(tmp_path, degree):
    m = make_map(features=False)
    m.save_ply(tmp_path / "map.ply", sh_degree=degree)
    v = read_ply(tmp_path / "map.ply")
    rest = _inria_sh_rest(v, degree)
    assert rest.shape == (len(m), 3, (degree + 1) ** 2 - 1) and not rest.any()
    back = GaussianMap.load_ply(tmp_path / "map.ply")
    torch.testing.assert_close(back.colors, m.colors, atol=1e-5, rtol=1e-5)
    if degree == 0:  # degree 3 stores 45 zero floats more per Gaussian: 3.6x the file of degree 0
        m.save_ply(tmp_path / "d3.ply", sh_degree=3)
        ratio = (tmp_path / "d3.ply").stat().st_size / (tmp_path / "map.ply").stat().st_size
        assert ratio > 3.0
    with pytest.raises(ValueError, match="sh_degree"):
        m.save_ply(tmp_path / "x.ply", sh_degree=4)


def _supersplat_encode(m, path, chunk_colours: bool):
    """A compressed PLY written the way SuperSplat / splat-transform lay it out (coded here from the
    format's description): per 256 splats a chunk with the position and log-scale boxes (and the
    colour range), per splat 11-10-11 bit position and log-scale, 8-8-8-8 colour + opacity, the
    rotation as its largest component's index and the other three in 10 bits."""
    from slam_core.io.ply import SUPERSPLAT_CHUNK

    P, S = m.means.double().numpy(), np.log(m.scales.double().numpy())
    C, A = m.colors.double().numpy(), m.opacities.double().numpy()
    Q = m.rotations.double().numpy()
    Q = Q / np.linalg.norm(Q, axis=1, keepdims=True)
    n, nc = len(m), -(-len(m) // SUPERSPLAT_CHUNK)
    ck = [f"{a}_{x}" for a in ("min", "max") for x in "xyz"] + [f"{a}_scale_{x}" for a in ("min", "max") for x in "xyz"]
    if chunk_colours:
        ck += [f"{a}_{x}" for a in ("min", "max") for x in "rgb"]
    chunks = np.zeros(nc, [(k, "<f4") for k in ck])
    ci = np.arange(n) // SUPERSPLAT_CHUNK

    def norm(x, lo, hi):
        return np.where(hi > lo, (x - lo) / np.where(hi > lo, hi - lo, 1), 0.0)

    def q(x, bits):
        return np.round(np.clip(x, 0, 1) * ((1 << bits) - 1)).astype(np.uint32)

    packed = {}
    for key, X in (("position", P), ("scale", S)):
        pre = "" if key == "position" else "scale_"
        lo = np.array([X[ci == c].min(0) for c in range(nc)])
        hi = np.array([X[ci == c].max(0) for c in range(nc)])
        for j, a in enumerate("xyz"):
            chunks[f"min_{pre}{a}"], chunks[f"max_{pre}{a}"] = lo[:, j], hi[:, j]
        lo32 = np.stack([chunks[f"min_{pre}{a}"] for a in "xyz"], 1).astype(np.float64)[ci]
        hi32 = np.stack([chunks[f"max_{pre}{a}"] for a in "xyz"], 1).astype(np.float64)[ci]
        t = norm(X, lo32, hi32)
        packed[key] = (q(t[:, 0], 11) << 21) | (q(t[:, 1], 10) << 11) | q(t[:, 2], 11)
    if chunk_colours:
        for j, a in enumerate("rgb"):
            chunks[f"min_{a}"] = [C[ci == c, j].min() for c in range(nc)]
            chunks[f"max_{a}"] = [C[ci == c, j].max() for c in range(nc)]
        lo = np.stack([chunks[f"min_{a}"] for a in "rgb"], 1).astype(np.float64)[ci]
        hi = np.stack([chunks[f"max_{a}"] for a in "rgb"], 1).astype(np.float64)[ci]
        C = norm(C, lo, hi)
    packed["color"] = (q(C[:, 0], 8) << 24) | (q(C[:, 1], 8) << 16) | (q(C[:, 2], 8) << 8) | q(A, 8)
    big = np.abs(Q).argmax(1)
    Q = Q * np.where(Q[np.arange(n), big] < 0, -1, 1)[:, None]  # the largest component positive
    rot = big.astype(np.uint32) << 30
    for n_other, shift in enumerate((20, 10, 0)):
        other = np.array([[k for k in range(4) if k != b][n_other] for b in big])
        rot |= q(Q[np.arange(n), other] / np.sqrt(2.0) + 0.5, 10) << shift
    packed["rotation"] = rot
    verts = np.zeros(n, [(f"packed_{k}", "<u4") for k in ("position", "rotation", "scale", "color")])
    for k, x in packed.items():
        verts[f"packed_{k}"] = x
    props = lambda arr, t: "".join(f"property {t} {k}\n" for k in arr.dtype.names)  # noqa: E731
    head = (f"ply\nformat binary_little_endian 1.0\nelement chunk {nc}\n{props(chunks, 'float')}"
            f"element vertex {n}\n{props(verts, 'uint')}end_header\n")
    path.write_bytes(head.encode() + chunks.tobytes() + verts.tobytes())


@pytest.mark.parametrize("chunk_colours", [False, True])
def test_supersplat_compressed_ply(tmp_path, chunk_colours):
    m = make_map(n=700, features=False)  # three chunks, the last one partial
    _supersplat_encode(m, tmp_path / "c.ply", chunk_colours)
    back = GaussianMap.load_ply(tmp_path / "c.ply")
    assert len(back) == len(m)
    box = (m.means.max(0).values - m.means.min(0).values).numpy()
    assert np.all(np.abs(back.means - m.means).numpy() <= box / 1023 + 1e-6)  # 10 bits of a chunk's box at worst
    assert float((back.colors - m.colors).abs().max()) <= 1 / 255 + 1e-6
    assert float((back.opacities - m.opacities).abs().max()) <= 1 / 255 + 1e-6
    assert float((np.log(back.scales) - np.log(m.scales)).abs().max()) <= float(np.log(m.scales).abs().max()) * 2 / 1023
    dots = (back.rotations * m.rotations / m.rotations.norm(dim=1, keepdim=True)).sum(1).abs()
    assert float(dots.min()) > 0.999  # q and -q are one rotation
    raw = (tmp_path / "c.ply").read_bytes()
    (tmp_path / "bad.ply").write_bytes(raw.replace(b"element chunk 3", b"element chunk 2"))
    with pytest.raises(FormatError):
        GaussianMap.load_ply(tmp_path / "bad.ply")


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


def test_sky_flag_round_trips_and_stays_aligned(tmp_path):
    """S3PO-GS' sky Gaussians: a `sky` uchar in map.ply (only for maps that flag them), kept by the state file,
    select, concat (a map without the flag has none) and to(); old state files (no sky) still load."""
    import torch

    rng = np.random.default_rng(0)
    n = 10
    sky = np.zeros(n, bool)
    sky[[1, 4, 9]] = True
    m = GaussianMap.create(rng.normal(size=(n, 3)), scales=np.full((n, 3), 0.1), sky=sky)
    m.save_ply(tmp_path / "m.ply")
    from slam_core.io.ply import read_ply_elements

    v = read_ply_elements(tmp_path / "m.ply")["vertex"]
    assert v.dtype["sky"] == np.uint8 and v["sky"].tolist() == sky.astype(int).tolist()
    back = GaussianMap.load_ply(tmp_path / "m.ply")
    assert back.sky.dtype == torch.bool and back.sky.numpy().tolist() == sky.tolist()
    m.save_state(tmp_path / "m.npz")
    assert GaussianMap.load_state(tmp_path / "m.npz").sky.numpy().tolist() == sky.tolist()
    assert m.select(torch.tensor([1, 2])).sky.tolist() == [True, False]
    plain = GaussianMap.create(rng.normal(size=(3, 3)))
    assert plain.sky is None and plain.sky_mask().tolist() == [False] * 3
    both = m.concat(plain)
    assert both.sky.tolist() == sky.tolist() + [False] * 3 and len(both) == 13
    assert plain.concat(plain).sky is None and m.to(dtype=torch.float64).sky.tolist() == sky.tolist()
    plain.save_ply(tmp_path / "p.ply")  # no flag: no property (the file as before)
    assert "sky" not in read_ply_elements(tmp_path / "p.ply")["vertex"].dtype.names
    plain.save_state(tmp_path / "p.npz")
    assert GaussianMap.load_state(tmp_path / "p.npz").sky is None
