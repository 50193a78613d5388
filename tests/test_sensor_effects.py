"""Sensor effects of ``blendslam generate`` (synth/effects.py): noise, exposure / white balance, lens
distortion, motion blur, rolling shutter. The math is tested without rendering; each effect also on a
tiny rendered sequence (64x48, 2 spp) against the same sequence without it."""

import json

import numpy as np
import pytest

from synth import effects as E
from synth.config import GenerateConfig, GenerateError
from synth.materials import srgb_to_linear

BASE = dict(frames=3, seed=5, width=64, height=48, samples=2, denoise=False, surface_density=50.0)


def _generate(tmp_path_factory, name, **kw):
    pytest.importorskip("bpy")
    from synth.api import generate

    out = tmp_path_factory.mktemp(name) / "seq"
    generate(GenerateConfig("indoor", **BASE, **kw), out, progress=False)
    return out


@pytest.fixture(scope="module")
def plain_seq(tmp_path_factory):
    return _generate(tmp_path_factory, "plain")


def _frames(seq):
    from slam_core.data import BlendslamSequence

    return list(BlendslamSequence(seq))


def _lin(rgb8):
    return srgb_to_linear(rgb8.astype(np.float64) / 255.0)


# ------------------------------------------------------------------------------------- configuration

def test_effects_are_off_by_default_and_left_out_of_params():
    p = GenerateConfig("indoor").resolved().to_dict()
    assert not set(E_FIELDS) & set(p)
    q = GenerateConfig("indoor", noise="4000:3", exposure="1", distortion="-0.2,0.05", motion_blur=0.5).resolved()
    d = q.to_dict()
    assert d["noise"] == [4000.0, 3.0] and d["exposure"] == [1.0, 0.05] and d["motion_blur"] == 0.5
    assert d["distortion"] == [-0.2, 0.05, 0.0, 0.0, 0.0]
    # what meta.json holds (lists from JSON) resolves to the same params: resume recognises it
    assert GenerateConfig(**json.loads(json.dumps(d))).resolved().to_dict() == d


E_FIELDS = ("noise", "exposure", "distortion", "motion_blur", "rolling_shutter")


@pytest.mark.parametrize("kw, msg", [
    (dict(noise="lots"), "--noise"), (dict(noise="0:3"), "full well"), (dict(noise="4000:-1"), "read noise"),
    (dict(exposure="9"), "STOPS"), (dict(exposure="1:0.9"), "WB"), (dict(distortion="0.1"), "distortion"),
    (dict(distortion="0.1,0.1,0.1"), "k1,k2"), (dict(distortion="0,0"), "all coefficients are 0"),
    (dict(distortion="-2.5,0"), "not invertible"), (dict(distortion="-0.2,0.02", hfov_deg=100.0), "pinhole render"),
    (dict(motion_blur=0.0), "--motion-blur"), (dict(motion_blur=1.5), "--motion-blur"),
    (dict(rolling_shutter=-0.1), "--rolling-shutter"),
    (dict(rolling_shutter=0.5, distortion="-0.1,0"), "not supported"),
])
def test_bad_effect_values_are_one_line_errors(kw, msg):
    with pytest.raises(GenerateError, match=msg) as e:
        GenerateConfig("indoor", width=64, height=48, **kw).resolved()
    assert "\n" not in str(e.value)


def test_cli_flags_reach_the_config():
    import argparse

    from synth.cli import add_generate_arguments, config_from_args

    p = argparse.ArgumentParser()
    add_generate_arguments(p)
    a = p.parse_args(["indoor", "--out", "x", "--noise", "2000:4", "--exposure", "0.5:0.1",
                      "--distortion=-0.1,0.01,0.001,0.002", "--motion-blur", "0.3", "--rolling-shutter", "0.6"])
    c = config_from_args(a)
    assert (c.noise, c.exposure, c.distortion, c.motion_blur, c.rolling_shutter) == \
        ("2000:4", "0.5:0.1", "-0.1,0.01,0.001,0.002", 0.3, 0.6)
    with pytest.raises(GenerateError, match="not supported"):
        c.resolved()  # distortion with a rolling shutter


# ------------------------------------------------------------------------------------- 1. noise

FW, READ = 4000.0, 3.0


def test_noise_variance_per_level_matches_shot_plus_read_model():
    rng = np.random.default_rng(0)
    for level in (0.01, 0.05, 0.2, 0.5, 0.8):
        img = np.full((400, 400, 3), level, np.float32)
        out = E.add_sensor_noise(img, FW, READ, rng).astype(np.float64)
        model = E.noise_variance(level, FW, READ)
        assert abs(out.mean() - level) < 4 * np.sqrt(model / out.size)  # unbiased
        assert abs(out.var() / model - 1) < 0.03, (level, out.var(), model)  # sd of the estimate: 0.3 %
        # after sRGB + 8 bits, back in linear light: the model plus the quantisation step's variance
        if level >= 0.05:
            q = _lin(E.srgb8(out))
            step = 1.0 / (255.0 * (1.055 / 2.4) * level ** (1 / 2.4 - 1))  # d linear / d code at the level
            assert abs(q.var() / (model + step ** 2 / 12) - 1) < 0.05, (level, q.var(), model)
    # read noise alone: dark frame variance = (read / full well)^2
    dark = E.add_sensor_noise(np.zeros((400, 400)), FW, READ, rng)
    assert abs(dark.var() / (READ / FW) ** 2 - 1) < 0.03


def test_noise_is_seeded_by_sequence_seed_and_frame():
    img = np.full((8, 8, 3), 0.3, np.float32)
    a = E.add_sensor_noise(img, FW, READ, E.noise_rng(5, 2))
    b = E.add_sensor_noise(img, FW, READ, E.noise_rng(5, 2))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, E.add_sensor_noise(img, FW, READ, E.noise_rng(5, 3)))
    assert not np.array_equal(a, E.add_sensor_noise(img, FW, READ, E.noise_rng(6, 2)))


@pytest.fixture(scope="module")
def noise_seq(tmp_path_factory):
    return _generate(tmp_path_factory, "noise", noise=f"{FW:g}:{READ:g}")


def test_noise_changes_only_rgb(plain_seq, noise_seq):
    diffs, levels = [], []
    for a, b in zip(_frames(plain_seq), _frames(noise_seq)):
        np.testing.assert_array_equal(a.depth, b.depth)
        np.testing.assert_array_equal(a.normal, b.normal)
        np.testing.assert_array_equal(a.instance, b.instance)
        np.testing.assert_array_equal(a.class_id, b.class_id)
        assert not np.array_equal(a.rgb, b.rgb)
        diffs.append(_lin(b.rgb) - _lin(a.rgb))
        levels.append(_lin(a.rgb))
    for name in ("groundtruth.txt", "intrinsics.json", "classes.json", "scene_points.ply"):
        assert (plain_seq / name).read_bytes() == (noise_seq / name).read_bytes(), name
    meta = json.loads((noise_seq / "meta.json").read_text())
    assert meta["params"]["noise"] == [FW, READ] and meta["sensor_effects"]["noise"]["full_well_e"] == FW
    # the rendered difference has the model's variance (both renders share Cycles' seed: only the sensor
    # noise differs), measured on mid-tone pixels where quantisation (2 steps' variance) is small
    d, lv = np.concatenate([x.ravel() for x in diffs]), np.concatenate([x.ravel() for x in levels])
    m = (lv > 0.05) & (lv < 0.6)
    step = 1.0 / (255.0 * (1.055 / 2.4) * lv[m] ** (1 / 2.4 - 1))
    ratio = d[m].var() / np.mean(E.noise_variance(lv[m], FW, READ) + 2 * step ** 2 / 12)
    print(f"rendered noise variance / model: {ratio:.3f} over {m.sum()} values")
    assert 0.85 < ratio < 1.15


# ------------------------------------------------------------------------------------- 2. exposure

def test_exposure_curve_is_smooth_bounded_and_seeded():
    g, wb = E.exposure_curve(600, 15.0, 1.0, 0.05, seed=3)
    lg = np.log2(g)
    assert np.all(np.abs(lg) <= 1.0) and lg.max() - lg.min() > 0.3  # it moves, within +-1 stop
    # smooth: at most ~1.5 stops/s, and the rate itself changes gradually (no kinks)
    assert np.abs(np.diff(lg)).max() < 0.1 and np.abs(np.diff(lg, 2)).max() < 0.02
    assert np.all(wb[:, 1] == 1.0) and np.all(np.abs(wb[:, [0, 2]] - 1) <= 0.05)
    assert np.abs(np.diff(wb, axis=0)).max() < 0.002
    g2, wb2 = E.exposure_curve(600, 15.0, 1.0, 0.05, seed=3)
    np.testing.assert_array_equal(g, g2)
    np.testing.assert_array_equal(wb, wb2)
    assert not np.allclose(g, E.exposure_curve(600, 15.0, 1.0, 0.05, seed=4)[0])


@pytest.fixture(scope="module")
def exposure_seq(tmp_path_factory):
    return _generate(tmp_path_factory, "exposure", exposure="1.5:0.1")


def test_exposure_factors_reproduce_the_image_from_the_effect_free_render(plain_seq, exposure_seq):
    rows = np.loadtxt(exposure_seq / "exposure.txt")
    assert rows.shape == (BASE["frames"], 6)
    np.testing.assert_array_equal(rows[:, 0], np.arange(BASE["frames"]))
    from slam_core.data import BlendslamSequence

    np.testing.assert_allclose(rows[:, 1], BlendslamSequence(exposure_seq).timestamps(), atol=1e-6)
    meta = json.loads((exposure_seq / "meta.json").read_text())
    assert meta["params"]["exposure"] == [1.5, 0.1] and meta["sensor_effects"]["exposure"]["file"] == "exposure.txt"
    worst, fits = 0, []
    for a, b, r in zip(_frames(plain_seq), _frames(exposure_seq), rows):
        np.testing.assert_array_equal(a.depth, b.depth)
        np.testing.assert_array_equal(a.instance, b.instance)
        f = r[2] * r[3:6]  # gain x white balance per channel
        # the effect-free linear value lies in its 8-bit code's interval; scaled by f it must give
        # the exposed frame's code (up to that interval's width after scaling: "within quantisation")
        q = a.rgb.astype(np.float64)
        lo = E.srgb8(srgb_to_linear((q - 0.5).clip(0) / 255.0) * f).astype(int)
        hi = E.srgb8(srgb_to_linear((q + 0.5).clip(max=255) / 255.0) * f).astype(int)
        got = b.rgb.astype(int)
        known = q < 255  # a saturated effect-free pixel's linear value is not known (lamps: > 1)
        worst = max(worst, int(np.maximum(lo - got, got - hi)[known].max()))
        # and the ratio in linear light on mid-tones is the written factor
        la, lb = _lin(a.rgb), _lin(b.rgb)
        for c in range(3):
            m = (la[..., c] > 0.05) & (la[..., c] < 0.9) & (lb[..., c] > 0.05) & (lb[..., c] < 0.9)
            fits.append(np.sum(la[..., c][m] * lb[..., c][m]) / np.sum(la[..., c][m] ** 2) / f[c])
    print(f"exposure: codes outside the predicted interval by at most {worst}; ratio / factor "
          f"{min(fits):.4f}..{max(fits):.4f}")
    assert worst <= 0
    assert np.all(np.abs(np.array(fits) - 1) < 0.01)


# ------------------------------------------------------------------------------------- 3. distortion

DIST = [-0.25, 0.06, 0.001, -0.002, 0.01]


def _dist_model():
    return GenerateConfig("indoor", **BASE, distortion=DIST).resolved().distortion_model()


def test_distortion_matches_opencv_and_round_trips():
    import cv2

    d = _dist_model()
    K = np.array([[d.fx, 0, d.cx], [0, d.fx, d.cy], [0, 0, 1.0]])
    u, v = np.meshgrid(np.linspace(-0.5, d.width - 0.5, 41), np.linspace(-0.5, d.height - 0.5, 31))
    uv = np.stack([u.ravel(), v.ravel()], -1)
    # our inverse, then OpenCV's forward model (projectPoints) lands back on the pixel
    xy, res = E.undistort((uv - [d.cx, d.cy]) / d.fx, d.coeffs)
    P = np.concatenate([xy, np.ones((len(xy), 1))], 1)
    back, _ = cv2.projectPoints(P, np.zeros(3), np.zeros(3), K, np.array(d.coeffs))
    err_ours = np.abs(back.reshape(-1, 2) - uv).max()
    # OpenCV's inverse (undistortPointsIter, tight criteria) of our forward model
    pin = np.stack([u.ravel(), v.ravel()], -1)
    xy_pin = (pin - [d.cx, d.cy]) / d.fx * 0.9  # undistorted points well inside the view
    uv_d = E.distort(xy_pin, d.coeffs) * d.fx + [d.cx, d.cy]
    und = cv2.undistortPointsIter(uv_d.reshape(-1, 1, 2), K, np.array(d.coeffs), None, K,
                                  (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)).reshape(-1, 2)
    err_cv = np.abs(und - (xy_pin * d.fx + [d.cx, d.cy])).max()
    print(f"distortion round trip: ours -> cv2.projectPoints {err_ours:.2e} px, ours -> cv2.undistortPointsIter "
          f"{err_cv:.2e} px; render {d.render_width}x{d.render_height} for {d.width}x{d.height}")
    assert err_ours < 0.05 and err_cv < 0.05 and res.max() * d.fx < 1e-6
    # every output pixel's ray hits the render, with a bilinear neighbour to spare
    assert d.map_x.min() >= 1 and d.map_x.max() <= d.render_width - 2
    assert d.map_y.min() >= 1 and d.map_y.max() <= d.render_height - 2


def test_distortion_resampling_keeps_labels_and_depth_unmixed():
    d = _dist_model()
    H, W = d.render_height, d.render_width
    inst = np.zeros((H, W), np.uint16)
    inst[:, W // 2:] = 7
    depth = np.where(inst == 7, 2.0, 5.0).astype(np.float32)
    normal = np.zeros((H, W, 3), np.float32)
    normal[..., 2] = 1
    out = d.depth(depth, normal, inst)
    assert set(np.unique(out)) <= {2.0, 5.0}  # never a depth between the two surfaces
    lab = d.nearest(inst)
    np.testing.assert_array_equal(out == 2.0, lab == 7)  # depth and label from the same surface
    # a slanted plane n . X = 2 (camera frame): 1/z = n . ((u - cx) / f, (v - cy) / f, 1) / 2 is affine in
    # render pixels, so the interpolated depth is the plane's own along each output ray
    n = np.array([0.4, -0.2, 1.0]) / np.linalg.norm([0.4, -0.2, 1.0])
    uu, vv = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))

    def inv_z(x, y):
        return (n[0] * (x - d.render_cx) / d.fx + n[1] * (y - d.render_cy) / d.fx + n[2]) / 2.0

    plane = (1.0 / inv_z(uu, vv)).astype(np.float32)
    got = d.depth(plane, np.broadcast_to(n, (H, W, 3)).astype(np.float32), np.ones((H, W), np.uint16))
    want = 1.0 / inv_z(d.map_x, d.map_y)
    err_nearest = np.abs(d.nearest(plane) / want - 1).max()
    print(f"slanted plane: depth along the ray within {np.abs(got / want - 1).max():.1e} (nearest: {err_nearest:.1e})")
    assert np.abs(got / want - 1).max() < 1e-5 < err_nearest


@pytest.fixture(scope="module")
def distortion_seq(tmp_path_factory):
    return _generate(tmp_path_factory, "distortion", distortion=",".join(map(str, DIST)))


def test_distorted_frame_depth_is_the_pinhole_depth_along_the_same_ray(plain_seq, distortion_seq):
    from slam_core.data import BlendslamSequence

    intr = json.loads((distortion_seq / "intrinsics.json").read_text())
    assert intr["model"] == "radial-tangential" and intr["distortion_coeffs"] == DIST
    assert intr["fx"] == json.loads((plain_seq / "intrinsics.json").read_text())["fx"]
    seq = BlendslamSequence(distortion_seq, undistort=False)  # the frames as written (distorted)
    d = _dist_model()
    H, W = d.height, d.width
    v, u = np.mgrid[0:H, 0:W]
    pu, pv = E.pinhole_pixels_of(d, u, v)  # where each distorted pixel's ray is in the pinhole image
    rel, lab_ok, n = [], [], 0
    for a, b in zip(_frames(plain_seq), list(seq)):
        assert not np.array_equal(a.rgb, b.rgb)
        inside = (pu >= 0) & (pu <= W - 1.001) & (pv >= 0) & (pv <= H - 1.001)
        x0, y0 = np.floor(pu).astype(int).clip(0, W - 2), np.floor(pv).astype(int).clip(0, H - 2)
        fa, fb = pu - x0, pv - y0
        c = [(y0, x0), (y0, x0 + 1), (y0 + 1, x0), (y0 + 1, x0 + 1)]
        # rays inside one planar facet, a pixel away from its edges: the render's pixel filter (1.5 px)
        # blends the normal pass across an edge, and the resampling then (rightly) takes nearest depth
        blk = [((y0 + dy).clip(0, H - 1), (x0 + dx).clip(0, W - 1)) for dy in (-1, 0, 1, 2) for dx in (-1, 0, 1, 2)]
        same = inside & (x0 >= 1) & (y0 >= 1) & (x0 <= W - 3) & (y0 <= H - 3)
        same &= np.all([a.instance[r, k] == a.instance[y0, x0] for r, k in blk], 0)
        same &= np.all([(a.normal[r, k] * a.normal[y0, x0]).sum(-1) > 0.9999 for r, k in blk], 0)
        same &= np.all([a.depth[r, k] > 0 for r, k in c], 0)
        # one plane: the four inverse depths are affine (a parallel face of the same object is not)
        iz = [1.0 / np.where(a.depth[r, k] > 0, a.depth[r, k], 1) for r, k in c]
        same &= np.abs(iz[0] + iz[3] - iz[1] - iz[2]) < 1e-4 * iz[0]
        same &= np.abs(iz[0] - iz[1]) < 0.05 * iz[0]
        same &= np.abs(iz[0] - iz[2]) < 0.05 * iz[0]
        w = [(1 - fa) * (1 - fb), fa * (1 - fb), (1 - fa) * fb, fa * fb]
        z = 1.0 / sum(wk / np.where(a.depth[r, k] > 0, a.depth[r, k], 1) for wk, (r, k) in zip(w, c))
        rel.append(np.abs(b.depth[same] / z[same] - 1))
        lab_ok.append(b.instance[same] == a.instance[y0, x0][same])
        n += same.sum()
        # pixels whose ray leaves the pinhole view are rendered too (the larger canvas)
        assert np.all(b.depth[~inside] > 0)
    rel, lab_ok = np.concatenate(rel), np.concatenate(lab_ok)
    print(f"distorted vs pinhole depth along the ray: max rel {rel.max():.2e}, median {np.median(rel):.2e} "
          f"over {n} pixels; labels agree {lab_ok.mean():.4f}")
    assert n > 0.3 * H * W * BASE["frames"]
    # exact on one plane (float32 rounding); up to ~1e-4 where a neighbourhood spans two facets of a
    # faceted curved object that pass the 0.8 deg / 1e-4 plane test
    assert rel.max() < 5e-4 and np.median(rel) < 1e-6 and lab_ok.all()


# ------------------------------------------------------------------------------------- 4./5. shutter

EDGE_Z, EDGE_V, EDGE_FPS = 3.0, 12.5, 10.0  # plane 3 m ahead, camera 12.5 m/s sideways, 10 Hz


def _edge_scene_render(tmp_path, samples, **shutter):
    """A bright and a dark flat wall meeting at world x = 0, 3 m ahead; the camera looks along +y and
    moves along +x (its own +x) at EDGE_V through 5 frames; frame 2 (t = 0.2 s, camera at x = 2.5 m...)
    is rendered through api._render_one. Returns (frame, row rotations, cfg, traj, camera)."""
    pytest.importorskip("bpy")
    from slam_core.camera import PinholeCamera
    from slam_core.geometry import look_at_rotation, make_pose
    from synth.api import _render_one
    from synth.blender.render import RenderSettings, configure, configure_shutter
    from synth.blender.scene import add_camera, build_scene, reset_scene
    from synth.layout import Builder, SceneLayout, SceneObject
    from synth.materials import MaterialSpec
    from synth.primitives import quad
    from synth.trajectory import Trajectory

    cfg = GenerateConfig("indoor", frames=5, width=96, height=48, fps=EDGE_FPS, **shutter).resolved()
    t = np.arange(5) / EDGE_FPS
    R = look_at_rotation([0, 0, 0], [0, 1, 0])
    traj = Trajectory(t, np.stack([make_pose(R, [EDGE_V * (ti - 0.2), 0, 0]) for ti in t]))
    objs = []
    for k, (x0, x1, alb) in enumerate(((-40, 0, 0.8), (0, 40, 0.05))):
        b = Builder()
        b.add(quad([(x0, EDGE_Z, -20), (x0, EDGE_Z, 20), (x1, EDGE_Z, 20), (x1, EDGE_Z, -20)]),
              MaterialSpec("paint", (alb,) * 3, (alb,) * 3))
        objs.append(SceneObject(k + 1, f"wall{k}", "wall", b.mesh(), b.materials))
    scene = reset_scene()
    build_scene(SceneLayout("indoor", objs, [], world_color=(1.0, 1.0, 1.0), world_strength=1.0))
    fx = 96 / (2 * np.tan(np.radians(cfg.hfov_deg) / 2))
    cam = PinholeCamera(96, 48, fx, fx, 47.5, 23.5)
    co = add_camera(scene, cam, 100)
    configure(scene, RenderSettings(samples=samples, denoise=False, seed=1))
    configure_shutter(scene, cfg.shutter().cycles())
    from synth.effects import PoseSpline

    fr, R_rows = _render_one(cfg, 2, traj, PoseSpline(traj.timestamps, traj.T_world_cam), scene, co, tmp_path)
    return fr, R_rows, cfg, traj, cam


def _edge_profiles(rgb_lin):
    """Per row: centroid and variance (px^2) of the bright -> dark step's derivative."""
    p = rgb_lin.mean(-1).astype(np.float64)
    g = -np.diff(p, axis=1)
    g /= g.sum(1, keepdims=True)
    u = np.arange(p.shape[1] - 1) + 0.5
    c = (g * u).sum(1)
    var = (g * (u - c[:, None]) ** 2).sum(1)
    return c, var


def test_motion_blur_width_is_velocity_x_shutter_x_focal_over_depth(tmp_path):
    sharp, _, _, _, cam = _edge_scene_render(tmp_path, 32)
    blur, R_rows, cfg, _, _ = _edge_scene_render(tmp_path, 32, motion_blur=0.5)
    c0, var0 = _edge_profiles(sharp.rgb_linear)
    c, var = _edge_profiles(blur.rgb_linear)
    # a step swept at constant speed is a box of width w convolved with the sharp edge's profile:
    # variance w^2 / 12 + the sharp edge's (pixel filter)
    w = np.sqrt(12 * (var.mean() - var0.mean()))
    want = EDGE_V * 0.5 / EDGE_FPS * cam.fx / EDGE_Z
    print(f"motion blur: width {w:.2f} px, expected {want:.2f} px; edge centre {c.mean():.3f} "
          f"(sharp {c0.mean():.3f}, cx {cam.cx})")
    # 3 %: the time samples (32 per pixel, 48 rows) leave ~1 % noise on the variance
    assert abs(w / want - 1) < 0.03
    # the pose in groundtruth.txt is mid-exposure: the blurred edge is centred where the sharp one is
    assert abs(c.mean() - c0.mean()) < 0.15 and abs(c0.mean() - cam.cx) < 0.1
    # depth and labels are the unblurred mid-exposure instant: the label edge sits at cx exactly
    np.testing.assert_allclose(blur.depth, EDGE_Z, rtol=1e-5)
    assert np.all(blur.instance[:, :48] == 1) and np.all(blur.instance[:, 48:] == 2)
    assert len(R_rows) == 1


def test_rolling_shutter_row_offset_is_velocity_x_readout(tmp_path):
    fr, R_rows, cfg, traj, cam = _edge_scene_render(tmp_path, 32, rolling_shutter=0.5)
    c, _ = _edge_profiles(fr.rgb_linear)
    H = cam.height
    slope = np.polyfit(np.arange(H), c, 1)[0]
    # row v is exposed at t_i + R / fps * ((v + 0.5) / H - 0.5): the edge moves left by fx V dt / Z
    want = -cam.fx * EDGE_V * (0.5 / EDGE_FPS) / EDGE_Z / H
    print(f"rolling shutter: top-to-bottom edge offset {slope * (H - 1):.3f} px, expected {want * (H - 1):.3f} px; "
          f"middle rows' edge at {c[H // 2 - 1:H // 2 + 1].mean():.3f} (cx {cam.cx})")
    assert abs(slope / want - 1) < 0.02
    # the per-row poses (synth.effects.row_poses) predict each row's edge
    rows = E.row_poses(traj.timestamps, traj.T_world_cam, 2, cfg.shutter(), cfg.fps)
    pred = cam.cx + cam.fx * (0.0 - rows[:, 0, 3]) / EDGE_Z
    print(f"per-row poses predict the edge within {np.abs(pred - c).max():.3f} px")
    assert np.abs(pred - c).max() < 0.15  # per-row edge noise at 32 spp: ~0.03 px sd, no trend
    assert len(R_rows) == H
    # labels follow the rows too: instance 1 left of each row's edge
    edge_lab = (fr.instance == 1).sum(1)  # columns of wall 1 per row
    assert np.abs(edge_lab - (pred + 0.5)).max() <= 1.0


@pytest.fixture(scope="module")
def blur_seq(tmp_path_factory):
    return _generate(tmp_path_factory, "blur", motion_blur=0.5)


def test_generated_motion_blur_keeps_mid_exposure_geometry(plain_seq, blur_seq):
    meta = json.loads((blur_seq / "meta.json").read_text())
    sh = meta["sensor_effects"]["shutter"]
    assert meta["params"]["motion_blur"] == 0.5 and sh["exposure_fraction"] == 0.5 and sh["readout_fraction"] == 0
    assert "mid-exposure" in sh["pose_instant"]
    assert (plain_seq / "groundtruth.txt").read_bytes() == (blur_seq / "groundtruth.txt").read_bytes()
    for a, b in zip(_frames(plain_seq), _frames(blur_seq)):
        # the colour differs (a walk moves ~1 cm in half a frame: under a pixel at 64x48; the blur's
        # width is measured on the edge scene above)
        assert np.abs(a.rgb.astype(int) - b.rgb.astype(int)).mean() > 0.1
        # depth and labels: the unblurred render at the mid-exposure pose, i.e. the pinhole frame's
        np.testing.assert_allclose(b.depth, a.depth, rtol=1e-5)
        assert (a.instance == b.instance).mean() > 0.999


def test_generated_rolling_shutter_rows_have_their_own_poses(tmp_path_factory):
    seq = _generate(tmp_path_factory, "rolling", rolling_shutter=0.8)
    meta = json.loads((seq / "meta.json").read_text())
    assert meta["sensor_effects"]["shutter"]["readout_fraction"] == 0.8
    f = _frames(seq)[1]
    rows = E.sequence_row_poses(seq, 1)
    assert rows.shape == (BASE["height"], 4, 4)
    # the middle of the image is the frame's pose; the top and bottom rows are +-0.4 frame away
    mid = 0.5 * (rows[BASE["height"] // 2 - 1] + rows[BASE["height"] // 2])
    np.testing.assert_allclose(mid[:3, 3], f.T_world_cam[:3, 3], atol=2e-3)
    from synth.api import plan

    _, _, traj = plan(GenerateConfig("indoor", **BASE))
    spline = E.PoseSpline(traj.timestamps, traj.T_world_cam)
    t_top = f.timestamp + 0.8 / meta["params"]["fps"] * (0.5 / BASE["height"] - 0.5)
    np.testing.assert_allclose(rows[0], spline(t_top)[0], atol=1e-6)
    # normals are in each row's own camera frame: still unit length
    n = np.linalg.norm(f.normal, axis=-1)
    assert np.abs(n[f.depth > 0] - 1).max() < 0.01 or np.median(n[f.depth > 0]) > 0.99


def test_reader_undistorts_a_distorted_sequence_to_the_pinhole_geometry(plain_seq, distortion_seq):
    """BlendslamSequence reads intrinsics.json's radial-tangential coefficients and (by default) remaps every
    image to the pinhole K: colour bilinear, depth / normals / labels nearest. The result agrees with the same
    scene rendered by a pinhole camera (away from the border the remap leaves empty)."""
    from slam_core.data import BlendslamSequence

    seq = BlendslamSequence(distortion_seq)
    assert seq.distortion == {"model": "radial-tangential", "coeffs": DIST, "undistorted": True}
    raw = BlendslamSequence(distortion_seq, undistort=False)
    labels, rel, psnrs = [], [], []
    for a, b, r in zip(_frames(plain_seq), list(seq), list(raw)):
        ok = (b.depth > 0) & (a.depth > 0)
        assert ok.mean() > 0.8  # the border the distorted image does not cover is invalid (0), not guessed
        ok_r = (r.depth > 0) & (a.depth > 0)
        labels.append(((a.instance[ok] == b.instance[ok]).mean(), (a.instance[ok_r] == r.instance[ok_r]).mean()))
        rel.append(np.median(np.abs(b.depth[ok] - a.depth[ok]) / a.depth[ok]))
        # colour through a blur: the few-sample renders' noise would dominate a pixel comparison
        from scipy.ndimage import gaussian_filter

        f = lambda x: gaussian_filter(x.astype(float), (2, 2, 0))  # noqa: E731
        m = ok[..., None] & np.ones(3, bool)
        mse = np.mean((f(a.rgb)[m] - f(b.rgb)[m]) ** 2)
        mse_raw = np.mean((f(a.rgb)[m] - f(r.rgb)[m]) ** 2)
        psnrs.append((10 * np.log10(255**2 / mse), 10 * np.log10(255**2 / mse_raw)))
    lab, lab_raw = np.mean([x[0] for x in labels]), np.mean([x[1] for x in labels])
    print(f"undistorted vs pinhole: labels agree {lab:.3f} (raw distorted frames: {lab_raw:.3f}), median depth error "
          f"{np.median(rel):.2e}, blurred PSNR {np.mean([p[0] for p in psnrs]):.1f} dB (raw: {np.mean([p[1] for p in psnrs]):.1f})")
    assert lab > 0.97 and np.median(rel) < 1e-2
    assert lab > lab_raw + 0.02 and all(p[0] > p[1] + 1 for p in psnrs)  # closer to the pinhole frame than raw
