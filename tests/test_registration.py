import numpy as np
import pytest

from slam_core.camera import PinholeCamera
from slam_core.geometry.lie import se3_exp
from slam_core.registration import (
    PointSet, ProjectiveTarget, RegistrationError, colored_icp, icp_point_to_plane, pnp_ransac,
    projective_colored_icp,
)
import torch


def known_T(seed=0, rot=0.05, trans=0.05):
    g = torch.Generator().manual_seed(seed)
    tau = torch.cat([torch.randn(3, generator=g) * trans, torch.randn(3, generator=g) * rot]).double()
    return se3_exp(tau).numpy()


def box_scene(n=6000, seed=0):
    """Points on the inside of a 2 x 2 x 2 box with a textured colour pattern."""
    rng = np.random.default_rng(seed)
    face = rng.integers(0, 6, n)
    uv = rng.uniform(-1, 1, (n, 2))
    P = np.zeros((n, 3))
    axis, sign = face // 2, np.where(face % 2 == 0, -1.0, 1.0)
    for k in range(3):
        m = axis == k
        others = [a for a in range(3) if a != k]
        P[m, k] = sign[m]
        P[m, others[0]], P[m, others[1]] = uv[m, 0], uv[m, 1]
    C = 0.5 + 0.5 * np.stack([np.sin(5 * P[:, 0] + 2 * P[:, 1]), np.cos(4 * P[:, 1] - P[:, 2]),
                              np.sin(3 * P[:, 2] + P[:, 0])], 1)
    return PointSet(P, colors=C)


def test_point_to_plane_icp_recovers_transform():
    """Both backends recover the transformation, and the native one (the coloured ICP's level with
    lambda_geometric = 1, no colours needed) is Open3D's registration_icp to a micrometre, with the same fitness and
    RMSE, bitwise the same on 1 and 2 threads; no overlap and an unknown backend are clear errors."""
    tgt = box_scene().with_normals(radius=0.15)
    T = known_T()
    src = box_scene(seed=1).transformed(np.linalg.inv(T))  # source frame: target = T @ source
    src = PointSet(src.points)  # point-to-plane reads neither the source's normals nor any colour
    tgt = PointSet(tgt.points, tgt.normals)
    for dist in (0.2, 0.05):
        nat = icp_point_to_plane(src, tgt, max_dist=dist)
        o3d_r = icp_point_to_plane(src, tgt, max_dist=dist, backend="open3d")
        assert nat.fitness > (0.9 if dist == 0.2 else 0.8)  # (5 cm: the box's corners and edges unmatched)
        np.testing.assert_allclose(nat.T_target_source, T, atol=5e-3)
        np.testing.assert_allclose(nat.T_target_source, o3d_r.T_target_source, atol=1e-6)
        assert nat.fitness == pytest.approx(o3d_r.fitness, abs=2e-4)
        assert nat.inlier_rmse == pytest.approx(o3d_r.inlier_rmse, rel=1e-4)
    prev = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        one = icp_point_to_plane(src, tgt, max_dist=0.05)
    finally:
        torch.set_num_threads(prev)
    assert one.T_target_source.tobytes() == nat.T_target_source.tobytes() and one.fitness == nat.fitness
    with pytest.raises(RegistrationError, match="no overlap"):
        icp_point_to_plane(PointSet(src.points + 10.0), tgt, max_dist=0.05)
    with pytest.raises(ValueError, match="backend"):
        icp_point_to_plane(src, tgt, max_dist=0.05, backend="kdtree")


def test_colored_icp_recovers_transform():
    tgt = box_scene()
    T = known_T(seed=3)
    src = box_scene(seed=4).transformed(np.linalg.inv(T))
    r = colored_icp(src, tgt, voxels=(0.08, 0.04))
    np.testing.assert_allclose(r.T_target_source, T, atol=1e-2)
    with pytest.raises(RegistrationError, match="colours"):
        colored_icp(PointSet(src.points), tgt)


def test_native_colored_icp_matches_open3d_and_ignores_the_thread_count():
    """The compiled coloured ICP (grid neighbours, block-ordered sums) against Open3D's on the same levels:
    the same transformation to a micrometre and the same fitness / RMSE (the objective, the gradients, the
    step and the stopping rule are Open3D's); bitwise the same result on 1 and 2 threads."""
    tgt = box_scene(12000).with_normals(radius=0.15)
    T = known_T(seed=5, rot=0.03, trans=0.03)
    src = box_scene(9000, seed=6).transformed(np.linalg.inv(T))
    o3d_r = colored_icp(src, tgt, voxels=(0.08, 0.04), backend="open3d")
    nat = colored_icp(src, tgt, voxels=(0.08, 0.04), backend="native")
    np.testing.assert_allclose(nat.T_target_source, T, atol=1e-2)
    np.testing.assert_allclose(nat.T_target_source, o3d_r.T_target_source, atol=1e-6)
    assert nat.fitness == pytest.approx(o3d_r.fitness, abs=2e-4) and nat.fitness > 0.8
    assert nat.inlier_rmse == pytest.approx(o3d_r.inlier_rmse, rel=1e-4)
    prev = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        one = colored_icp(src, tgt, voxels=(0.08, 0.04), backend="native")
    finally:
        torch.set_num_threads(prev)
    assert one.T_target_source.tobytes() == nat.T_target_source.tobytes() and one.fitness == nat.fitness
    far = PointSet(src.points + 10.0, src.normals, src.colors)  # no overlap: a clear error, never a pose
    with pytest.raises(RegistrationError, match="no overlap"):
        colored_icp(far, tgt, voxels=(0.08, 0.04), backend="native")
    with pytest.raises(ValueError, match="backend"):
        colored_icp(src, tgt, backend="kdtree")
    bad = PointSet(np.where(np.arange(len(src))[:, None] == 5, np.nan, src.points), src.normals, src.colors)
    with pytest.raises(RegistrationError, match="non-finite"):
        colored_icp(bad, tgt, backend="native")
    huge = PointSet(src.points * 1e7, src.normals, src.colors)  # beyond the voxel grid: one clear line
    with pytest.raises(RegistrationError, match="voxel"):
        colored_icp(huge, tgt, voxels=(0.04,), iterations=(5,), backend="native")


def test_native_colored_icp_correspondences_are_the_exhaustive_search():
    """From its second step on the compiled ICP searches each point's neighbours only within its last
    correspondence's distance, and makes target gradients only for the targets it matches: the last step's
    correspondences must still be every source point's nearest target within max_dist (a KD-tree's count
    and distances at the returned pose), and the pose the same on 1 and 2 threads."""
    from scipy.spatial import cKDTree

    from slam_core.raster._ext import load
    from slam_core.registration import _native_voxels, _tensor

    tgt = box_scene(12000).with_normals(radius=0.15)
    T = known_T(seed=8, rot=0.04, trans=0.04)
    src = box_scene(9000, seed=9).transformed(np.linalg.inv(T))
    v = 0.04
    s, t = _native_voxels(src, v, normals=False), _native_voxels(tgt, v, normals=True)
    args = [_tensor(a) for a in (s.points, s.colors, t.points, t.normals, t.colors, np.eye(4))]
    for iters in (1, 3, 30):
        T_out, stats = load().colored_icp_level(*args, 1.5 * v, iters, 0.968, 1e-6, 1e-6)
        fitness, rmse, count, done = stats.tolist()
        X = s.points @ T_out.numpy()[:3, :3].T + T_out.numpy()[:3, 3]
        d, _ = cKDTree(t.points).query(X, distance_upper_bound=1.5 * v)
        hit = np.isfinite(d)
        assert count == hit.sum() > 0.5 * len(X) and fitness == count / len(X)
        assert rmse == pytest.approx(np.sqrt(np.mean(d[hit] ** 2)), rel=1e-12)
        assert done == iters or iters == 30
    np.testing.assert_allclose(T_out.numpy(), T, atol=2e-2)
    prev = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        T_one, stats_one = load().colored_icp_level(*args, 1.5 * v, 30, 0.968, 1e-6, 1e-6)
    finally:
        torch.set_num_threads(prev)
    assert T_one.numpy().tobytes() == T_out.numpy().tobytes() and stats_one.tolist() == stats.tolist()


def test_native_colored_icp_on_a_target_wider_than_its_grid():
    """A target whose bounding box would need far more grid cells than it has points (a room plus a few
    points a kilometre away) gets a coarser grid, and source points outside the box find nothing there: the
    correspondences must still be the exhaustive search's."""
    from scipy.spatial import cKDTree

    from slam_core.raster._ext import load
    from slam_core.registration import _native_voxels, _tensor

    tgt = box_scene(12000).with_normals(radius=0.15)
    far = np.array([[900.0, -400.0, 50.0], [-800.0, 300.0, -600.0]])
    tgt = PointSet(np.vstack([tgt.points, far]), np.vstack([tgt.normals, [[1, 0, 0], [0, 1, 0]]]),
                   np.vstack([tgt.colors, [[0.5] * 3] * 2]))
    src = box_scene(9000, seed=9).transformed(np.linalg.inv(known_T(seed=8, rot=0.04, trans=0.04)))
    src = PointSet(np.vstack([src.points, [[2000.0, 0, 0]]]), None, np.vstack([src.colors, [[0.5] * 3]]))
    v = 0.04
    s, t = _native_voxels(src, v, normals=False), _native_voxels(tgt, v, normals=True)
    T_out, stats = load().colored_icp_level(*[_tensor(a) for a in (s.points, s.colors, t.points, t.normals, t.colors,
                                                                   np.eye(4))], 1.5 * v, 30, 0.968, 1e-6, 1e-6)
    _, rmse, count, _ = stats.tolist()
    X = s.points @ T_out.numpy()[:3, :3].T + T_out.numpy()[:3, 3]
    d, _ = cKDTree(t.points).query(X, distance_upper_bound=1.5 * v)
    hit = np.isfinite(d)
    assert count == hit.sum() > 0.5 * len(X) and rmse == pytest.approx(np.sqrt(np.mean(d[hit] ** 2)), rel=1e-12)


def test_native_voxel_downsampling_groups_and_averages_as_open3d():
    from slam_core.registration import _native_voxels

    src = box_scene(5000, seed=7).with_normals(radius=0.15)
    for v in (0.08, 0.03):
        o = src.voxel_downsample(v)
        n = _native_voxels(src, v, normals=True)
        key = lambda p: np.lexsort(p.points.T[::-1])  # noqa: E731  (Open3D's voxel order is a hash map's)
        a, b = key(o), key(n)
        np.testing.assert_array_equal(n.points[b], o.points[a])
        np.testing.assert_array_equal(n.colors[b], o.colors[a])
        avg = o.normals[a]  # Open3D averages the normals; coloured ICP then makes them unit (zero stays zero)
        norm = np.linalg.norm(avg, axis=1, keepdims=True)
        np.testing.assert_allclose(n.normals[b], np.divide(avg, norm, out=np.zeros_like(avg), where=norm > 0), atol=1e-12)
        assert _native_voxels(src, v, normals=False).normals is None


def _corner_camera():
    """A 320x240 camera at the box's centre looking into a corner (three faces in view): T_world_cam."""
    d = np.array([1.0, 0.8, 1.2]) / np.linalg.norm([1.0, 0.8, 1.2])
    x = np.cross(d, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(d, x), d], 1)
    return PinholeCamera(320, 240, 200.0, 200.0, 159.5, 119.5), T


def _box_normals(P):
    n = np.zeros_like(P)
    k = np.argmax(np.abs(P), 1)
    n[np.arange(len(P)), k] = -np.sign(P[np.arange(len(P)), k])  # inward: towards the camera at the centre
    return n


def test_projective_colored_icp_recovers_transform_and_matches_open3d():
    cam, T_wc = _corner_camera()
    tgt = box_scene(n=60000, seed=2)
    tgt.normals = _box_normals(tgt.points)
    T = known_T(seed=6, rot=0.02, trans=0.02)
    src0 = box_scene(n=20000, seed=7)
    src = PointSet(src0.points, _box_normals(src0.points), src0.colors).transformed(np.linalg.inv(T))
    grid = ProjectiveTarget.build(tgt, cam, np.linalg.inv(T_wc))
    cells = grid.valid.any(-1)
    assert cells.mean() > 0.6 and len(grid) > cells.sum()  # most cells see a face, some two samples
    # only what the camera sees is registered (as a frame's points): the source points in its image
    pc = src.points @ np.linalg.inv(T_wc)[:3, :3].T + np.linalg.inv(T_wc)[:3, 3]
    z = np.maximum(pc[:, 2], 1e-6)
    u, v = cam.fx * pc[:, 0] / z + cam.cx, cam.fy * pc[:, 1] / z + cam.cy
    vis = (pc[:, 2] > 0.1) & (u > 0) & (u < cam.width - 1) & (v > 0) & (v < cam.height - 1)
    src = PointSet(src.points[vis], src.normals[vis], src.colors[vis])
    r = projective_colored_icp(src, grid, voxels=(0.08, 0.04), iterations=(30, 20))
    assert r.fitness > 0.6 and r.inlier_rmse < 0.03
    np.testing.assert_allclose(r.T_target_source, T, atol=2e-3)
    o3d = colored_icp(src, tgt, voxels=(0.08, 0.04))
    np.testing.assert_allclose(r.T_target_source, o3d.T_target_source, atol=5e-3)
    # nothing of the target in view (the camera turned round): a clear error, not a silent identity
    behind = np.diag([-1.0, 1.0, -1.0, 1.0]) @ np.linalg.inv(T_wc)
    few = PointSet(tgt.points[:2000], tgt.normals[:2000], tgt.colors[:2000])
    front = few.points @ behind[:3, :3].T + behind[:3, 3]
    few = PointSet(few.points[front[:, 2] < 0], few.normals[front[:, 2] < 0], few.colors[front[:, 2] < 0])
    with pytest.raises(RegistrationError, match="target cells in view"):
        projective_colored_icp(src, ProjectiveTarget.build(few, cam, behind))


def test_projective_target_intensity_gradient_on_a_ramp():
    """Park et al.'s tangent-plane gradient of a plane z = 2 whose intensity rises 1/6 per metre along x: the
    fitted gradient is (1/6, 0, 0), tangent to the normal."""
    cam = PinholeCamera(64, 48, 40.0, 40.0, 31.5, 23.5)
    g = np.mgrid[-1.5:1.5:120j, -1.2:1.2:100j].reshape(2, -1).T
    P = np.c_[g, np.full(len(g), 2.0)]
    C = np.repeat((0.3 + 0.5 * (P[:, 0] + 1.5) / 3)[:, None], 3, 1)  # 0.3 to 0.8 across 3 m: 1/6 per metre
    tgt = PointSet(P, np.tile([0.0, 0.0, -1.0], (len(P), 1)), C)
    grid = ProjectiveTarget.build(tgt, cam, np.eye(4), cell=2)
    inner = grid.valid.copy()
    inner[[0, -1], :] = inner[:, [0, -1]] = False
    G = grid.gradient[inner]
    np.testing.assert_allclose(G, np.tile([0.5 / 3, 0.0, 0.0], (len(G), 1)), atol=1e-6)


def test_pnp_ransac_with_outliers():
    cam = PinholeCamera(320, 240, 260.0, 260.0, 159.5, 119.5)
    rng = np.random.default_rng(0)
    Pw = rng.uniform([-2, -1.5, 3], [2, 1.5, 8], (200, 3))
    T_cw = known_T(seed=5, rot=0.1, trans=0.3)
    Pc = Pw @ T_cw[:3, :3].T + T_cw[:3, 3]
    uv, _ = cam.project(Pc)
    uv[:40] += rng.uniform(-60, 60, (40, 2))  # 20% outliers
    r = pnp_ransac(Pw, uv, cam)
    inl = set(r.inliers.tolist())
    assert r.ok and set(range(40, 200)) <= inl
    small = {i for i in range(40) if np.abs(uv[i] - cam.project(Pc[i])[0]).max() < 5.0}
    assert inl & set(range(40)) <= small  # only outliers that landed within the threshold pass
    np.testing.assert_allclose(r.T_cam_world, T_cw, atol=1e-2)  # a few outliers fell inside 5 px
    assert not pnp_ransac(Pw[:4], uv[:4], cam).ok  # too few points: a recorded failure, no exception
    with pytest.raises(RegistrationError):
        pnp_ransac(Pw, uv[:10], cam)


def test_voxel_downsample_and_normals():
    s = box_scene()
    d = s.voxel_downsample(0.1)
    assert 100 < len(d) < len(s) and d.colors is not None
    n = s.with_normals(radius=0.15, toward=np.zeros(3)).normals
    # inside a box, normals oriented towards the centre point inwards: n . p < 0
    assert np.mean(np.sum(n * s.points, 1) < 0) > 0.95


def _textured_plane_pair(shift_px=(3, -2), z=2.0, w=160, h=120, seed=0):
    """Two views of a fronto-parallel textured plane at depth ``z``: the target sees the texture, the source the
    same texture moved by ``shift_px`` pixels - a camera translated in the plane by ``-shift * z / f`` (the motion
    no geometric term can see: the depth images are identical)."""
    import cv2

    rng = np.random.default_rng(seed)
    m = 10  # both views crop one larger texture: whole pixels of shift, no border made up
    big = cv2.GaussianBlur(rng.uniform(0, 255, (h + 2 * m, w + 2 * m)).astype(np.float32), (0, 0), 2.0)
    big = cv2.normalize(big, None, 0, 255, cv2.NORM_MINMAX)
    sx, sy = (int(v) for v in shift_px)
    tex = big[m:m + h, m:m + w]
    src = big[m - sy:m - sy + h, m - sx:m - sx + w]  # src(u) = tex(u - shift)
    rgb = lambda g: np.repeat(g[..., None], 3, 2).astype(np.uint8)  # noqa: E731
    cam = PinholeCamera(w, h, 120.0, 120.0, (w - 1) / 2, (h - 1) / 2)
    depth = np.full((h, w), z, np.float32)
    # source pixel u (texture at u - shift) sees the point the target sees at u - shift: X_tgt = X_src - shift z / f
    t = np.array([-shift_px[0] * z / cam.fx, -shift_px[1] * z / cam.fy, 0.0])
    return rgb(src), rgb(tex), depth, cam, t


def test_rgbd_odometry_finds_the_motion_a_plane_hides_from_geometry():
    """A camera moved in the plane it faces: the depth images are the same, so point-to-plane ICP has nothing to
    fit (it stays where it starts), while the colour-term odometry recovers the image motion from the texture:
    every pixel lands within half a pixel of where the 5 cm / 3.3 cm move (3.6 px) puts it. (On a single plane a
    small rotation and a translation move the pixels nearly alike - the odometry converges slowly along that
    valley - so the split between them is not tested; the warp is.) The photometric residual is lowest at the
    true motion."""
    from slam_core.geometry.poses import transform_points
    from slam_core.registration import PointSet, icp_point_to_plane, photometric_residual, rgbd_odometry

    src, tgt, depth, cam, t = _textured_plane_pair()
    T = rgbd_odometry(src, depth, tgt, depth, cam)
    assert T is not None
    X = cam.backproject_depth(depth).reshape(-1, 3)[::11]
    uv = cam.project(transform_points(T, X))[0]
    uv_true = cam.project(X + t)[0]
    err = np.linalg.norm(uv - uv_true, axis=1)
    assert np.median(err) < 0.4 and err.max() < 0.6, (np.median(err), err.max())  # (measured 0.33 / 0.43)
    assert np.linalg.norm(uv_true - cam.project(X)[0], axis=1).min() > 3.5  # (the move is ~3.6 px everywhere)
    truth = np.eye(4)
    truth[:3, 3] = t
    still = np.eye(4)
    r_true, r_still = (photometric_residual(src, depth, tgt, cam, M) for M in (truth, still))
    assert r_true < 0.3 * r_still, (r_true, r_still)
    # the geometric ICP of the same two views: the planes coincide at any in-plane shift
    pts = cam.backproject_depth(depth).reshape(-1, 3)[::7]
    nrm = np.tile([0, 0, -1.0], (len(pts), 1))
    icp = icp_point_to_plane(PointSet(pts, nrm), PointSet(pts, nrm), 0.05)
    assert np.linalg.norm(icp.T_target_source[:3, 3] - t) > 0.03


def test_photometric_residual_counts_pixels_that_leave_the_image():
    from slam_core.registration import photometric_residual

    src, tgt, depth, cam, _ = _textured_plane_pair(shift_px=(0, 0))
    assert photometric_residual(src, depth, tgt, cam, np.eye(4)) < 1e-6
    away = np.eye(4)
    away[0, 3] = 100.0  # every pixel out of view: the clip value
    assert photometric_residual(src, depth, tgt, cam, away, clip=0.1) == pytest.approx(0.1)
    assert photometric_residual(src, np.zeros_like(depth), tgt, cam, np.eye(4), clip=0.1) == 0.1


def test_partial_correction_takes_a_fraction_about_the_centre():
    from scipy.spatial.transform import Rotation

    from slam_core.registration import partial_correction

    c = np.array([1.0, 2.0, 3.0])
    D = np.eye(4)
    D[:3, :3] = Rotation.from_rotvec([0, 0.1, 0.2]).as_matrix()
    D[:3, 3] = c - D[:3, :3] @ c + [0.04, 0, -0.02]  # rotation about c, then 4.5 cm
    assert np.array_equal(partial_correction(D, c, 1.0), D)
    assert np.array_equal(partial_correction(D, c, 0.0), np.eye(4))
    H = partial_correction(D, c, 0.25)
    np.testing.assert_allclose(Rotation.from_matrix(H[:3, :3]).as_rotvec(), [0, 0.025, 0.05], atol=1e-12)
    np.testing.assert_allclose(H[:3, :3] @ c + H[:3, 3] - c, [0.01, 0, -0.005], atol=1e-12)  # c moves by a quarter
