"""The rasterizer: compiled CPU path against the pure-torch reference, gradients, bad input."""

import numpy as np
import pytest
import torch

from slam_core.camera import PinholeCamera
from slam_core.raster import RasterError, render

CAM = PinholeCamera(70, 45, 50.0, 50.0, 33.5, 21.5)


def scene(n=400, seed=3, dtype=torch.float32):
    g = torch.Generator().manual_seed(seed)
    means = torch.randn(n, 3, generator=g) * 0.5 + torch.tensor([0.0, 0.0, 2.5])
    quats = torch.randn(n, 4, generator=g)
    scales = torch.rand(n, 3, generator=g) * 0.12 + 0.03
    opac = torch.rand(n, generator=g) * 0.7 + 0.2
    col = torch.rand(n, 3, generator=g)
    return [t.to(dtype) for t in (means, quats, scales, opac, col)]


def T_at(x=0.0):
    T = torch.eye(4)
    T[0, 3] = x
    return T


def test_fast_path_equals_reference():
    params = scene()
    bg = torch.tensor([0.1, 0.2, 0.3])
    a = render(*params, CAM, T_at(0.05), topk=6, backend="cpu", background=bg)
    b = render(*[p.double() for p in params], CAM, T_at(0.05), topk=6, backend="reference", background=bg)
    for k in ("color", "depth", "alpha", "topk_weights"):
        torch.testing.assert_close(getattr(a, k).double(), getattr(b, k), atol=5e-6, rtol=1e-5)
    distinct = b.topk_weights > 1e-3
    assert (a.topk_ids == b.topk_ids)[distinct].float().mean() > 0.999
    assert a.alpha.mean() > 0.3 and (a.topk_ids[..., 0] >= 0).float().mean() > 0.3
    # weights sorted descending, and ids are real Gaussians
    assert bool((a.topk_weights[..., :-1] >= a.topk_weights[..., 1:]).all())
    assert int(a.topk_ids.max()) < len(params[0])
    # background shows where nothing is: colour = (1 - alpha) * bg there
    empty = a.alpha < 1e-6
    torch.testing.assert_close(a.color[empty], bg.expand(int(empty.sum()), 3))


def test_a_pixel_mask_gives_the_full_renders_bits_there_and_nothing_elsewhere():
    """``pixels``: the compiled backend composites only the masked pixels (a tile stops once they are done):
    they hold the full render's bits, every other pixel is empty (background, alpha 0, no contributor)."""
    params = scene(n=900, seed=5)  # many opaque layers: unmasked pixels keep tiles busy after the masked ones end
    bg = torch.tensor([0.1, 0.2, 0.3])
    full = render(*params, CAM, T_at(0.02), topk=4, backend="cpu", background=bg)
    g = torch.Generator().manual_seed(1)
    mask = torch.rand(CAM.height, CAM.width, generator=g) < 0.05
    mask[1::2] = False  # whole rows without a masked pixel too
    part = render(*params, CAM, T_at(0.02), topk=4, backend="cpu", background=bg, pixels=mask)
    for k in ("color", "depth", "alpha", "topk_ids", "topk_weights"):
        a, b = getattr(full, k)[mask], getattr(part, k)[mask]
        assert a.numpy().tobytes() == b.numpy().tobytes(), k
    off = ~mask
    assert bool((part.alpha[off] == 0).all()) and bool((part.topk_ids[off] == -1).all())
    torch.testing.assert_close(part.color[off], bg.expand(int(off.sum()), 3))
    assert full.alpha[mask].mean() > 0.3  # the masked pixels do see Gaussians
    with pytest.raises(RasterError, match="pixels"):
        render(*params, CAM, T_at(0.02), backend="cpu", pixels=mask[:-1])


def test_gradients_of_fast_path_match_reference_autograd():
    res = {}
    for be, dt in (("cpu", torch.float32), ("reference", torch.float64)):
        ps = [p.clone().requires_grad_() for p in scene(dtype=dt)]
        tau = torch.zeros(6, dtype=dt, requires_grad=True)
        ex = torch.zeros(2, dtype=dt, requires_grad=True)
        out = render(*ps, CAM, T_at(), pose_delta=tau, exposure=ex, backend=be)
        w = torch.linspace(0, 1, out.color.numel(), dtype=dt).reshape(out.color.shape)
        ((out.color * w).sum() + 0.3 * out.depth.sum() + 0.7 * out.alpha.sum()).backward()
        res[be] = [p.grad.double() for p in ps] + [tau.grad.double(), ex.grad.double()]
    for name, a, b in zip(("means", "quats", "scales", "opacities", "colors", "pose", "exposure"), *res.values()):
        err = float((a - b).abs().max() / b.abs().max())
        assert err < 1e-4, (name, err)


def test_fast_path_skips_only_what_alpha_would_skip():
    """The compiled path bins and evaluates a Gaussian only where alpha can reach 1/255 (an ellipse inside
    its 3-sigma box); thin, flat, faint and opaque splats, some as large as the image, must composite as
    the reference does over the whole box (a wrongly skipped pixel or tile would be off by >= 1/255)."""
    cam = PinholeCamera(83, 61, 60.0, 64.0, 40.3, 29.8)
    for seed in range(6):
        g = torch.Generator().manual_seed(seed)
        n = 600
        means = torch.randn(n, 3, generator=g) * torch.tensor([1.2, 0.8, 0.4]) + torch.tensor([0.0, 0.0, 2.5])
        quats = torch.randn(n, 4, generator=g)
        scales = torch.exp(torch.randn(n, 3, generator=g) - 3.0)
        scales[seed % 3::3, seed % 3] *= 1e-3           # flat discs / needles
        scales[::17] *= 20                               # splats covering most of the image
        opac = torch.rand(n, generator=g) ** (1 + seed)  # from opaque to barely above 1/255
        opac[::5] = 0.99
        col = torch.rand(n, 3, generator=g)
        res = {}
        for be, dt in (("cpu", torch.float32), ("reference", torch.float64)):
            ps = [p.to(dt).clone().requires_grad_() for p in (means, quats, scales, opac, col)]
            out = render(*ps, cam, T_at(0.02 * seed), topk=3, backend=be)
            w = torch.linspace(0, 1, out.color.numel(), dtype=dt).reshape(out.color.shape)
            ((out.color * w).sum() + 0.3 * out.depth.sum() + 0.7 * out.alpha.sum()).backward()
            res[be] = (out, [p.grad.double() for p in ps])
        (a, ga), (b, gb) = res["cpu"], res["reference"]
        for k in ("color", "depth", "alpha", "topk_weights"):
            # float32 against float64: a few pixels where a Gaussian's alpha sits at 1/255 may differ
            # (the same with the whole-box loop); a skipped contributor would be off by ~1/255
            x, y = getattr(a, k).double(), getattr(b, k)
            torch.testing.assert_close(x, y, atol=1e-4, rtol=1e-5)
            assert float(((x - y).abs() > 2e-5).double().mean()) < 1e-3, (seed, k)
        for name, x, y in zip(("means", "quats", "scales", "opacities", "colors"), ga, gb):
            assert float((x - y).abs().max() / y.abs().max()) < 1e-3, (seed, name)


def test_reference_gradients_by_finite_differences():
    ps = [p.clone().requires_grad_() for p in scene(n=30, seed=5, dtype=torch.float64)]
    tau = torch.zeros(6, dtype=torch.float64, requires_grad=True)
    cam = PinholeCamera(24, 18, 20.0, 20.0, 11.5, 8.5)

    def loss():
        out = render(*ps, cam, T_at(), pose_delta=tau, backend="reference")
        w = torch.linspace(0, 1, out.color.numel(), dtype=torch.float64).reshape(out.color.shape)
        return (out.color * w).sum() + 0.3 * out.depth.sum() + 0.5 * out.alpha.sum()

    loss().backward()
    rng = np.random.default_rng(0)
    eps = 1e-6
    for t in ps + [tau]:
        for _ in range(3):
            idx = tuple(int(rng.integers(s)) for s in t.shape)
            with torch.no_grad():
                t[idx] += eps
                lp = loss().item()
                t[idx] -= 2 * eps
                lm = loss().item()
                t[idx] += eps
            fd = (lp - lm) / (2 * eps)
            assert abs(fd - t.grad[idx].item()) < 1e-5 + 1e-4 * abs(fd), (idx, fd, t.grad[idx].item())


def test_depth_of_a_single_opaque_splat():
    means = torch.tensor([[0.0, 0.0, 2.0]])
    out = render(means, torch.tensor([[1.0, 0, 0, 0]]), torch.full((1, 3), 0.2), torch.tensor([0.99]),
                 torch.tensor([[1.0, 0.5, 0.25]]), CAM, torch.eye(4), topk=2)
    v, u = 21, 33  # principal point pixel (cx = 33.5 -> the Gaussian sits between two pixel centres)
    assert out.alpha[v, u] > 0.95
    assert abs(float(out.mean_depth()[v, u]) - 2.0) < 1e-5
    assert int(out.topk_ids[v, u, 0]) == 0 and int(out.topk_ids[v, u, 1]) == -1


def test_bad_input():
    m, q, s, o, c = scene(n=10)
    empty = render(m[:0], q[:0], s[:0], o[:0], c[:0], CAM, torch.eye(4), topk=3,
                   background=torch.tensor([0.5, 0.5, 0.5]))
    assert float(empty.alpha.abs().max()) == 0 and bool((empty.topk_ids == -1).all())
    torch.testing.assert_close(empty.color, torch.full((45, 70, 3), 0.5))
    behind = render(m * torch.tensor([1.0, 1.0, -1.0]), q, s, o, c, CAM, torch.eye(4))
    assert float(behind.alpha.max()) == 0 and int(behind.radii.max()) == 0
    away = torch.eye(4)
    away[:3, :3] = torch.diag(torch.tensor([-1.0, 1.0, -1.0]))  # camera turned around: sees nothing
    assert float(render(m, q, s, o, c, CAM, away).alpha.max()) == 0
    flat = render(m, q, torch.zeros_like(s), o, c, CAM, torch.eye(4))  # degenerate covariances
    assert bool(torch.isfinite(flat.color).all()) and float(flat.alpha.max()) > 0
    bad = m.clone()
    bad[3, 1] = float("nan")
    with pytest.raises(RasterError, match="NaN"):
        render(bad, q, s, o, c, CAM, torch.eye(4))
    for field, value in ((0, float("inf")), (4, float("-inf"))):  # an infinity is caught too, in any field
        args = [t.clone() for t in (m, q, s, o, c)]
        args[field].view(-1)[2] = value
        with pytest.raises(RasterError, match="NaN or infinite"):
            render(*args, CAM, torch.eye(4))
    huge = m.clone()
    huge[:, 0] = 3e38  # finite values whose sum overflows: not an error (the check's fast path falls back)
    assert render(huge, q, s, o, c, CAM, torch.eye(4)).color.shape == (45, 70, 3)
    with pytest.raises(RasterError, match="negative scale"):
        render(m, q, -s, o, c, CAM, torch.eye(4))
    with pytest.raises(RasterError, match="quaternion"):
        render(m, torch.zeros_like(q), s, o, c, CAM, torch.eye(4))
    with pytest.raises(RasterError, match="shape"):
        render(m, q[:5], s, o, c, CAM, torch.eye(4))
    with pytest.raises(RasterError, match="T_world_cam"):
        render(m, q, s, o, c, CAM, torch.full((4, 4), float("nan")))


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_gsplat_backend_matches_cpu():
    pytest.importorskip("gsplat")
    params = scene()
    a = render(*params, CAM, T_at(0.05), topk=4, backend="cpu")
    b = render(*[p.cuda() for p in params], CAM, T_at(0.05).cuda(), topk=4, backend="gsplat")
    for k in ("color", "alpha"):
        torch.testing.assert_close(getattr(b, k).cpu(), getattr(a, k), atol=2e-2, rtol=0)


def test_frustum_culling_changes_nothing_but_the_work():
    """render(cull=True) projects only what frustum_cull keeps: colour, depth, opacity, top-k ids and weights,
    radii and the Gaussians' gradients are bit for bit those of projecting everything (the pose gradient to
    float rounding: it sums fewer terms), on scenes
    from tight to wide, with huge Gaussians and Gaussians behind the camera; the cull keeps few beyond those
    visible."""
    import torch

    from slam_core.camera import PinholeCamera
    from slam_core.geometry.lie import se3_exp
    from slam_core.raster import render

    torch.manual_seed(0)
    cam = PinholeCamera(64, 48, 50.0, 52.0, 30.5, 25.0)
    ratios = []
    for trial in range(8):
        n = 2000
        means = torch.randn(n, 3) * [0.5, 2.0, 6.0, 20.0][trial % 4]
        s = torch.rand(n, 3) * 0.5 + 1e-3
        s[::7] *= 8
        params = [means, torch.randn(n, 4), s, torch.rand(n), torch.rand(n, 3)]
        T = se3_exp(torch.cat([torch.randn(3), torch.randn(3) * 0.5])).float()
        outs, grads = [], []
        for cull in (False, True):
            leaves = [p.clone().requires_grad_(True) for p in params]
            delta = torch.zeros(6, requires_grad=True)
            out = render(*leaves, cam, T, pose_delta=delta, topk=4, cull=cull)
            (out.color.sum() + out.depth.sum() * 0.1 + out.alpha.sum()).backward()
            outs.append(out)
            grads.append([p.grad for p in leaves] + [delta.grad])
        a, b = outs
        for k in ("color", "depth", "alpha", "topk_ids", "topk_weights", "radii"):
            assert torch.equal(getattr(a, k), getattr(b, k)), (trial, k)
        for ga, gb in zip(*grads):
            assert torch.allclose(ga, gb, rtol=1e-5, atol=1e-6), trial  # the pose gradient sums fewer terms
        visible = int((a.radii > 0).sum())
        if b.index is not None and visible:
            ratios.append(len(b.index) / visible)
    assert ratios and max(ratios) < 2.5


def test_compiled_projection_and_its_backward_match_torch_autograd():
    """project_cpu (the cpu backend's projection, analytic backward in the extension) against the torch
    projection differentiated by autograd in float64: values, radii and the gradients of means, quats,
    scales and the pose, with Gaussians behind the camera, far outside the view (the clamped Jacobian) and
    degenerate (det <= 1e-12) among them; the pose gradient the same bits on 1 and 2 threads."""
    from slam_core.geometry.lie import se3_exp
    from slam_core.raster.project import project, project_cpu

    g = torch.Generator().manual_seed(0)
    n = 3000
    means = torch.randn(n, 3, generator=g) * torch.tensor([3.0, 2.0, 2.0]) + torch.tensor([0.0, 0.0, 3.0])
    means[:50, 2] = -1.0
    means[50:100, 0] = 40.0
    quats = torch.randn(n, 4, generator=g)
    scales = torch.exp(torch.randn(n, 3, generator=g) - 3)
    scales[100:150] = 1e-6
    T0 = torch.eye(4)
    T0[:3, 3] = torch.tensor([0.1, -0.2, 0.3])
    cam = (60.0, 62.0, 40.3, 29.8, 83, 61)
    w = [torch.rand(n, k, generator=g) for k in (2, 3, 1)]

    def run(fn, dt):
        ps = [x.to(dt).clone().requires_grad_() for x in (means, quats, scales)]
        delta = torch.zeros(6, dtype=dt, requires_grad=True)
        pr = fn(*ps, se3_exp(delta) @ T0.to(dt), *cam)
        vis = (pr.radii > 0).to(dt)
        loss = (((pr.means2d * w[0].to(dt)).sum(1) + 10 * (pr.conics * w[1].to(dt)).sum(1)) * vis).sum() + (
            pr.depths * w[2][:, 0].to(dt)).sum()
        loss.backward()
        return pr, [p.grad.double() for p in ps] + [delta.grad.double()]

    (a, ga), (b, gb) = run(project_cpu, torch.float32), run(project, torch.float64)
    assert a.means2d.dtype == torch.float32 and a.radii.dtype == torch.int32
    assert torch.equal(a.radii, b.radii.to(torch.int32)) and 600 < int((a.radii > 0).sum()) < n - 150
    v = b.radii > 0
    for k, tol in (("means2d", 1e-6), ("conics", 1e-5), ("depths", 1e-6)):
        x, y = getattr(a, k).detach().double()[v], getattr(b, k).detach()[v]
        assert float(((x - y).abs() / (y.abs() + 1e-6)).max()) < tol, k
    for name, x, y in zip(("means", "quats", "scales", "pose"), ga, gb):
        assert float(y.abs().max()) > 0, name
        assert float((x - y).abs().max() / y.abs().max()) < 1e-6, name
    prev = torch.get_num_threads()
    torch.set_num_threads(1)  # reaches the extension (the one libgomp torch loads)
    try:
        one = run(project_cpu, torch.float32)[1]
    finally:
        torch.set_num_threads(prev)
    assert all(torch.equal(x, y) for x, y in zip(one, ga))
