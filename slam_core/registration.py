"""Registration on core types: point-to-plane ICP, coloured ICP (open3d), PnP + RANSAC (OpenCV SQPnP),
normals and voxel downsampling. Transforms are ``T_target_source`` (maps source points into the
target frame); camera poses from PnP are ``T_cam_world``.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from slam_core.camera import PinholeCamera
from slam_core.errors import BlendslamError
from slam_core.geometry.poses import transform_points


class RegistrationError(BlendslamError):
    pass


@dataclass
class PointSet:
    points: np.ndarray                 # [N, 3] float64
    normals: np.ndarray | None = None  # [N, 3]
    colors: np.ndarray | None = None   # [N, 3] in [0, 1]

    def __post_init__(self):
        self.points = np.asarray(self.points, np.float64).reshape(-1, 3)
        for name in ("normals", "colors"):
            v = getattr(self, name)
            if v is not None:
                v = np.asarray(v, np.float64).reshape(-1, 3)
                if len(v) != len(self.points):
                    raise ValueError(f"PointSet.{name} has {len(v)} rows for {len(self.points)} points")
                setattr(self, name, v)

    def __len__(self):
        return len(self.points)

    def to_o3d(self):
        import open3d as o3d

        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(self.points))
        if self.normals is not None:
            pc.normals = o3d.utility.Vector3dVector(self.normals)
        if self.colors is not None:
            pc.colors = o3d.utility.Vector3dVector(self.colors)
        return pc

    @staticmethod
    def from_o3d(pc) -> "PointSet":
        return PointSet(np.asarray(pc.points), np.asarray(pc.normals) if pc.has_normals() else None,
                        np.asarray(pc.colors) if pc.has_colors() else None)

    def transformed(self, T: np.ndarray) -> "PointSet":
        R, t = T[:3, :3], T[:3, 3]
        return PointSet(self.points @ R.T + t, None if self.normals is None else self.normals @ R.T, self.colors)

    def voxel_downsample(self, voxel: float) -> "PointSet":
        if voxel <= 0:
            raise ValueError("voxel size must be positive")
        return PointSet.from_o3d(self.to_o3d().voxel_down_sample(voxel))

    def with_normals(self, radius: float, max_nn: int = 30, toward: np.ndarray | None = None) -> "PointSet":
        """Normals from local PCA, oriented towards ``toward`` (e.g. the camera centre) when given."""
        import open3d as o3d

        pc = self.to_o3d()
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=max_nn))
        if toward is not None:
            pc.orient_normals_towards_camera_location(np.asarray(toward, np.float64))
        return PointSet(self.points, np.asarray(pc.normals), self.colors)


@dataclass
class RegistrationResult:
    T_target_source: np.ndarray  # [4, 4]
    fitness: float               # fraction of source points with a correspondence
    inlier_rmse: float


def _check(src: PointSet, tgt: PointSet, need_normals=True, need_colors=False):
    if len(src) < 3 or len(tgt) < 3:
        raise RegistrationError(f"registration needs at least 3 points (source {len(src)}, target {len(tgt)})")
    if need_normals and tgt.normals is None:
        raise RegistrationError("target needs normals (PointSet.with_normals)")
    if need_colors and (src.colors is None or tgt.colors is None):
        raise RegistrationError("coloured ICP needs colours on both point sets")
    for name, ps in (("source", src), ("target", tgt)):
        if not np.isfinite(ps.points).all():
            raise RegistrationError(f"the {name} point set has non-finite points")


def icp_point_to_plane(src: PointSet, tgt: PointSet, max_dist: float, init: np.ndarray | None = None,
                       iterations: int = 30, backend: str = "native") -> RegistrationResult:
    """Point-to-plane ICP of ``src`` onto ``tgt`` (which carries normals), correspondences up to ``max_dist``.
    ``backend``: "native" (the compiled coloured ICP's level with lambda_geometric = 1: Open3D's point-to-plane
    objective, Gauss-Newton step and stopping rule, grid neighbours, deterministic on any number of threads; no
    colours needed) or "open3d" (``registration_icp`` with ``TransformationEstimationPointToPlane``)."""
    if backend not in ("native", "open3d"):
        raise ValueError(f"unknown point-to-plane ICP backend {backend!r} (native, open3d)")
    _check(src, tgt)
    T0 = np.eye(4) if init is None else np.asarray(init, np.float64)
    if backend == "native":
        grey = lambda n: np.zeros((n, 3))  # noqa: E731  (no photometric term: the colours are not read)
        return _native_icp(PointSet(src.points, None, grey(len(src))), PointSet(tgt.points, tgt.normals, grey(len(tgt))),
                           T0, max_dist, iterations, 1.0, "ICP failed")
    import open3d as o3d

    reg = o3d.pipelines.registration
    try:
        r = reg.registration_icp(src.to_o3d(), tgt.to_o3d(), max_dist, T0, reg.TransformationEstimationPointToPlane(),
                                 reg.ICPConvergenceCriteria(1e-6, 1e-6, iterations))
    except RuntimeError as e:
        raise RegistrationError(f"ICP failed: no overlap ({str(e).splitlines()[0][:80]})") from None
    return RegistrationResult(np.asarray(r.transformation), float(r.fitness), float(r.inlier_rmse))


def colored_icp(src: PointSet, tgt: PointSet, voxels=(0.04, 0.02, 0.01), init: np.ndarray | None = None,
                iterations=(30, 20, 14), lambda_geometric: float = 0.968, backend: str = "native") -> RegistrationResult:
    """Coloured ICP (Park et al. 2017), coarse to fine over voxel sizes: at each level both clouds are
    voxel-downsampled (Open3D's grouping and averages), the normals they carry averaged and kept (missing ones
    estimated, radius 2 x voxel), and the level registered with correspondences up to 1.5 x voxel; a level
    with fewer than 10 points on either side is skipped. ``backend``: "native" (the compiled extension,
    csrc/icp_cpu.cpp: Open3D's objective and update, grid neighbour search, deterministic on any number of
    threads) or "open3d" (``registration_colored_icp``). Defaults from the MonoEM-GS notes."""
    levels = {"native": _native_level, "open3d": _open3d_level}
    if backend not in levels:
        raise ValueError(f"unknown coloured-ICP backend {backend!r} (native, open3d)")
    _check(src, tgt, need_normals=False, need_colors=True)
    T = np.eye(4) if init is None else np.asarray(init, np.float64)
    result = None
    for v, it in zip(voxels, iterations):
        r = levels[backend](src, tgt, v, T, it, lambda_geometric)
        if r is not None:
            result, T = r, r.T_target_source
    if result is None:
        raise RegistrationError("too few points left after voxel downsampling for coloured ICP")
    return result


def _open3d_level(src: PointSet, tgt: PointSet, v: float, T: np.ndarray, iterations: int, lambda_geometric: float):
    """One level by Open3D's ``registration_colored_icp``; None when a downsampled cloud is too small."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    s, t = src.to_o3d().voxel_down_sample(v), tgt.to_o3d().voxel_down_sample(v)
    if len(s.points) < 10 or len(t.points) < 10:
        return None
    for pc in (s, t):
        if pc.has_normals():
            pc.normalize_normals()
        else:
            pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * v, max_nn=30))
    try:
        r = reg.registration_colored_icp(s, t, 1.5 * v, T, reg.TransformationEstimationForColoredICP(
            lambda_geometric=lambda_geometric), reg.ICPConvergenceCriteria(1e-6, 1e-6, iterations))
    except RuntimeError as e:  # open3d: "No correspondences found" when the clouds do not overlap
        raise RegistrationError(f"coloured ICP failed at voxel {v} m: no overlap ({str(e).splitlines()[0][:80]})") from None
    return RegistrationResult(np.asarray(r.transformation), float(r.fitness), float(r.inlier_rmse))


def _native_level(src: PointSet, tgt: PointSet, v: float, T: np.ndarray, iterations: int, lambda_geometric: float):
    """One level on the compiled extension (its downsampling, then its ICP); None when a downsampled cloud is
    too small."""
    s, t = _native_voxels(src, v, normals=False), _native_voxels(tgt, v, normals=True)
    if len(s) < 10 or len(t) < 10:
        return None
    return _native_icp(s, t, T, 1.5 * v, iterations, lambda_geometric, f"coloured ICP failed at voxel {v} m")


def _native_icp(s: PointSet, t: PointSet, T: np.ndarray, max_dist: float, iterations: int, lambda_geometric: float,
                what: str) -> RegistrationResult:
    """One ICP level on the compiled extension (``lambda_geometric`` 1: point-to-plane); no correspondence is
    a RegistrationError naming ``what``."""
    from slam_core.raster._ext import load

    try:
        T_out, stats = load().colored_icp_level(_tensor(s.points), _tensor(s.colors), _tensor(t.points),
                                                _tensor(t.normals), _tensor(t.colors), _tensor(T), float(max_dist),
                                                int(iterations), float(lambda_geometric), 1e-6, 1e-6)
    except RuntimeError as e:  # the extension's checks (points beyond the neighbour grid's range)
        raise RegistrationError(str(e).splitlines()[0]) from None
    fitness, rmse, count, _ = stats.tolist()
    if count == 0:
        raise RegistrationError(f"{what}: no overlap (no correspondences within {max_dist:.3f} m)")
    return RegistrationResult(T_out.numpy().copy(), float(fitness), float(rmse))


def _tensor(a):
    import torch

    return torch.from_numpy(np.ascontiguousarray(a, np.float64))


def _native_voxels(ps: PointSet, voxel: float, normals: bool) -> PointSet:
    """Open3D's voxel grouping and averages on the compiled extension (the same values, voxels in a fixed
    order); the averaged normals made unit (estimated, radius 2 x voxel, where the set has none) when
    ``normals``, left out otherwise (the source of coloured ICP needs none)."""
    import torch

    from slam_core.raster._ext import load

    empty = torch.zeros((0, 3), dtype=torch.float64)
    carry_n = normals and ps.normals is not None
    try:
        P, N, C = load().voxel_downsample(_tensor(ps.points), _tensor(ps.normals) if carry_n else empty,
                                          _tensor(ps.colors) if ps.colors is not None else empty, float(voxel))
    except RuntimeError as e:  # the extension's checks (a cloud too large for the voxel grid)
        raise RegistrationError(str(e).splitlines()[0]) from None
    out = PointSet(P.numpy(), None, C.numpy() if ps.colors is not None else None)
    if carry_n:
        n = N.numpy()
        norm = np.sqrt((n * n).sum(1, keepdims=True))
        out.normals = np.divide(n, norm, out=n, where=norm > 0)
    elif normals:
        out = out.with_normals(2 * voxel)
    return out


@dataclass
class PnPResult:
    ok: bool
    T_cam_world: np.ndarray  # [4, 4]
    inliers: np.ndarray      # [M] indices into the correspondences


def pnp_ransac(points_world: np.ndarray, pixels: np.ndarray, camera: PinholeCamera, reprojection_error: float = 5.0,
               iterations: int = 100, min_inliers: int = 6, refine: bool = True) -> PnPResult:
    """cv2.solvePnPRansac with SQPnP (S3PO-GS' settings), then (``refine``) Levenberg-Marquardt on the
    inliers' reprojection error. points_world [N, 3], pixels [N, 2] (OpenCV)."""
    import cv2

    P = np.ascontiguousarray(points_world, np.float64).reshape(-1, 3)
    uv = np.ascontiguousarray(pixels, np.float64).reshape(-1, 2)
    if len(P) != len(uv):
        raise RegistrationError(f"{len(P)} 3D points for {len(uv)} pixels")
    fail = PnPResult(False, np.eye(4), np.zeros(0, np.int64))
    good = np.isfinite(P).all(1) & np.isfinite(uv).all(1)
    if good.sum() < max(min_inliers, 6):
        return fail
    idx = np.nonzero(good)[0]
    ok, rvec, tvec, inl = cv2.solvePnPRansac(P[idx], uv[idx], camera.K, None, iterationsCount=iterations,
                                             reprojectionError=reprojection_error, flags=cv2.SOLVEPNP_SQPNP)
    if not ok or inl is None or len(inl) < min_inliers:
        return fail
    if refine:
        # SQPnP minimises an object-space error, which favours poses nearer the points when the
        # matches are noisy; Levenberg-Marquardt on the inliers' reprojection error removes that pull
        ii = idx[inl.ravel()]
        rvec, tvec = cv2.solvePnPRefineLM(P[ii], uv[ii], camera.K, None, rvec, tvec)
    R, _ = cv2.Rodrigues(rvec)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, tvec.ravel()
    return PnPResult(True, T, idx[inl.ravel()])


# ---------------------------------------------------------------------------------------------------------
# coloured ICP with projective association (a frame registered to a model seen from the frame's camera)


def _intensity(colors: np.ndarray) -> np.ndarray:
    """Open3D's intensity of an RGB colour in [0, 1]: the channels' mean."""
    return np.asarray(colors, np.float64).mean(1)


def _grid_cells(camera: PinholeCamera, S_cam_world: np.ndarray, cell: int, pts: np.ndarray):
    """World points -> (grid row, grid column, in front of the camera, depth) in ``cell``-pixel cells."""
    uv, z = camera.project(transform_points(S_cam_world, pts))
    front = z > 1e-6
    uv = np.where(front[:, None], uv, -1e9)  # behind the camera: outside every grid
    return (np.floor((uv[:, 1] + 0.5) / cell).astype(np.int64), np.floor((uv[:, 0] + 0.5) / cell).astype(np.int64),
            front, z)


@dataclass
class ProjectiveTarget:
    """A target point set binned into the image grid of one camera (``cell`` x ``cell`` pixels per grid
    cell, up to ``layers`` points per cell, nearest the camera first), with each kept point's normal,
    intensity and intensity gradient in its tangent plane (Park et al. 2017, eq. 10, from the points of the
    neighbouring cells instead of a KD-tree radius). ``S_cam_world`` takes target points into that camera
    (a Sim(3) allowed: a frame's prediction placed in the world with its scale). Keeping only the point
    nearest the camera per cell (a z-buffer) biases the target towards the camera by the spread of the
    surface's points (a frame registered to it sits too near): several layers leave the choice to the
    3D nearest-point search, as a KD-tree's."""

    camera: PinholeCamera
    S_cam_world: np.ndarray
    cell: int
    points: np.ndarray     # [Hc, Wc, L, 3]
    normals: np.ndarray    # [Hc, Wc, L, 3]
    intensity: np.ndarray  # [Hc, Wc, L]
    gradient: np.ndarray   # [Hc, Wc, L, 3], tangent to the normal
    valid: np.ndarray      # [Hc, Wc, L] bool
    candidates: np.ndarray  # [Hc * Wc + 1, 9 L]: per cell the valid slots of the 3 x 3 cells around it, -1 padded
    #                         (the last row, all -1, for points outside the grid)
    points32: tuple         # the points' x, y, z as float32 [Hc * Wc * L + 1], the last entry far away (slot -1)

    @classmethod
    def build(cls, target: PointSet, camera: PinholeCamera, S_cam_world: np.ndarray, cell: int = 4,
              layers: int = 2, gradient_reach: float = 4.0) -> "ProjectiveTarget":
        """``gradient_reach``: a neighbouring point counts for the gradient within this many cells'
        footprints (cell x depth / focal length) of the point: across a depth edge it does not."""
        _check(target, target, need_normals=True, need_colors=True)
        hc, wc, L = -(-camera.height // cell), -(-camera.width // cell), layers
        S = np.asarray(S_cam_world, np.float64)
        cv, cu, front, z = _grid_cells(camera, S, cell, target.points)
        ok = np.nonzero(front & (cu >= 0) & (cu < wc) & (cv >= 0) & (cv < hc))[0]
        lin = cv[ok] * wc + cu[ok]
        order = np.lexsort((z[ok], lin))
        ls = lin[order]
        start = np.searchsorted(ls, ls)           # the first sorted position of each point's cell
        rank = np.arange(len(ls)) - start         # 0 = nearest the camera in its cell
        sel = rank < L
        keep, slots = ok[order[sel]], ls[sel] * L + rank[sel]
        n = hc * wc * L
        P, N, intensity, valid = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n), np.zeros(n, bool)
        P[slots], valid[slots] = target.points[keep], True
        N[slots] = target.normals[keep] / np.maximum(np.linalg.norm(target.normals[keep], axis=1, keepdims=True), 1e-12)
        intensity[slots] = _intensity(target.colors[keep])
        reach = np.zeros(n)
        reach[slots] = gradient_reach * cell * z[keep] / min(camera.fx, camera.fy)
        shape = (hc, wc, L)
        P, N, intensity, valid, reach = (P.reshape(*shape, 3), N.reshape(*shape, 3), intensity.reshape(shape),
                                         valid.reshape(shape), reach.reshape(shape))
        grad = _tangent_gradients(P, N, intensity, valid, reach)
        pts32 = tuple(np.append(P[..., a].ravel(), 1e6).astype(np.float32) for a in range(3))
        return cls(camera, S, cell, P, N, intensity, grad, valid, _candidate_slots(valid), pts32)

    def __len__(self):
        return int(self.valid.sum())

    def nearest(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For each world point the nearest (3D) target point among the 3 x 3 cells around the one it projects
        into: (flat slot index or -1, distance; inf where none)."""
        hc, wc, _ = self.valid.shape
        cv, cu, front, _ = _grid_cells(self.camera, self.S_cam_world, self.cell, pts)
        inside = front & (cv >= 0) & (cv < hc) & (cu >= 0) & (cu < wc)
        cand = self.candidates[np.where(inside, cv * wc + cu, hc * wc)]  # [N, 9 L]
        d2 = None
        for axis, Pa in enumerate(self.points32):  # per axis (a reduction over a length-3 axis is slow in numpy)
            da = Pa[cand] - pts[:, axis, None].astype(np.float32)  # entry -1 of Pa: far away
            d2 = da * da if d2 is None else d2 + da * da
        j = np.argmin(d2, axis=1)
        best = np.take_along_axis(cand, j[:, None], 1)[:, 0]
        dist = np.sqrt(np.take_along_axis(d2, j[:, None], 1)[:, 0].astype(np.float64))
        dist[best < 0] = np.inf
        return best, dist


def _candidate_slots(valid: np.ndarray) -> np.ndarray:
    """Per grid cell the flat slot indices of the valid points in the 3 x 3 cells around it (-1 padding), and
    one extra row of -1 for points outside the grid."""
    hc, wc, L = valid.shape
    r, c = np.mgrid[0:hc, 0:wc]
    flat_valid = valid.ravel()
    cols = []
    for dv in (-1, 0, 1):
        for du in (-1, 0, 1):
            rr, cc = r + dv, c + du
            ok = ((rr >= 0) & (rr < hc) & (cc >= 0) & (cc < wc)).ravel()
            cell = np.where(ok, (rr * wc + cc).ravel(), 0)
            for layer in range(L):
                slot = cell * L + layer
                cols.append(np.where(ok & flat_valid[slot], slot, -1))
    return np.concatenate([np.stack(cols, 1), np.full((1, len(cols)), -1)]).astype(np.int64)


def _tangent_gradients(P, N, intensity, valid, radius):
    """Park et al.'s per-point intensity gradient d_p in the tangent plane: least squares of d . (q' - p) =
    I(q) - I(p) over the neighbours q (the points of the 3 x 3 surrounding grid cells within ``radius`` of p;
    q' is q projected on p's tangent plane) with d . n = 0; zero where fewer than 3 neighbours. Arrays
    [Hc, Wc, L(, 3)]."""
    hc, wc, L = valid.shape
    A = np.zeros((hc, wc, L, 3, 3))
    b = np.zeros((hc, wc, L, 3))
    cnt = np.zeros((hc, wc, L))
    pad = lambda x, fill: np.pad(x, [(1, 1), (1, 1)] + [(0, 0)] * (x.ndim - 2), constant_values=fill)  # noqa: E731
    Pp, Ip, Vp = pad(P, 0.0), pad(intensity, 0.0), pad(valid, False)
    r2 = radius * radius
    for dv in (-1, 0, 1):
        for du in (-1, 0, 1):
            win = (slice(1 + dv, 1 + dv + hc), slice(1 + du, 1 + du + wc))
            for k in range(L):
                Q, Vq, Iq = Pp[win][:, :, k:k + 1], Vp[win][:, :, k:k + 1], Ip[win][:, :, k:k + 1]
                d = Q - P
                ok = valid & Vq & (np.sum(d * d, axis=-1) < r2)
                if dv == 0 and du == 0:
                    ok[:, :, k] = False  # not the point itself
                dt = d - np.sum(d * N, axis=-1, keepdims=True) * N
                dt = np.where(ok[..., None], dt, 0.0)
                di = np.where(ok, Iq - intensity, 0.0)
                A += dt[..., :, None] * dt[..., None, :]
                b += dt * di[..., None]
                cnt += ok
    A += N[..., :, None] * N[..., None, :] * np.maximum(cnt, 1)[..., None, None]  # d . n = 0
    A += np.eye(3) * 1e-10
    g = np.linalg.solve(A, b[..., None])[..., 0]
    g[~valid | (cnt < 3)] = 0.0
    return g - np.sum(g * N, axis=-1, keepdims=True) * N


def projective_colored_icp(src: PointSet, target: ProjectiveTarget, voxels=(0.04, 0.02), iterations=(30, 20),
                           init: np.ndarray | None = None, lambda_geometric: float = 0.968,
                           min_step: float = 1e-4) -> RegistrationResult:
    """Coloured ICP (Park et al. 2017: point-to-plane plus the intensity term of the target's tangent-plane
    colour gradient, weights lambda and 1 - lambda, Gauss-Newton on SE(3)) with correspondences found by
    projecting each source point into the target's grid (the nearest target point of the surrounding
    cells) instead of a KD-tree search. Coarse to fine as ``colored_icp``: at each level the source is
    voxel-downsampled to ``voxels`` (its normals and colours averaged) and correspondences lie within 1.5 x
    the voxel. A level stops after an update below ``min_step`` (radians and metres) or, as Open3D's, when
    fitness and RMSE change by < 1e-6. ``fitness``: the fraction of the (downsampled) source points with a
    correspondence at the last level."""
    if len(src) < 3:
        raise RegistrationError(f"registration needs at least 3 points (source {len(src)})")
    if src.colors is None:
        raise RegistrationError("coloured ICP needs colours on both point sets")
    if len(target) < 10:
        raise RegistrationError(f"projective coloured ICP: {len(target)} target cells in view (needs 10)")
    T = np.eye(4) if init is None else np.asarray(init, np.float64).copy()
    flatP, flatN = target.points.reshape(-1, 3), target.normals.reshape(-1, 3)
    flatI, flatG = target.intensity.ravel(), target.gradient.reshape(-1, 3)
    wg, wc = np.sqrt(lambda_geometric), np.sqrt(1.0 - lambda_geometric)
    import cv2

    fitness = rmse = None

    def associate(X, max_d):
        p = transform_points(T, X)
        idx, dist = target.nearest(p)
        c = dist < max_d
        return p, idx, c, float(c.mean()), float(np.sqrt(np.mean(dist[c] ** 2))) if c.any() else 0.0

    for voxel, iters in zip(voxels, iterations):
        level = src.voxel_downsample(voxel)
        if len(level) < 10:
            continue
        X, Isrc, max_d = level.points, _intensity(level.colors), 1.5 * voxel
        p, idx, c, fitness, rmse = associate(X, max_d)
        for _ in range(iters):
            if c.sum() < 6:
                raise RegistrationError(f"projective coloured ICP: {int(c.sum())} correspondences within {max_d} m")
            ic = idx[c]
            pc, n, g = p[c], flatN[ic], flatG[ic]
            diff = pc - flatP[ic]
            m = len(ic)
            J = np.empty((2 * m, 6))
            r = np.empty(2 * m)
            r[:m] = wg * np.einsum("ij,ij->i", diff, n)
            # g is tangent: d . (p_proj - q) = d . (p - q)
            r[m:] = wc * (flatI[ic] + np.einsum("ij,ij->i", g, diff) - Isrc[c])
            for rows, a, w in ((slice(0, m), n, wg), (slice(m, None), g, wc)):
                J[rows, 0] = w * (pc[:, 1] * a[:, 2] - pc[:, 2] * a[:, 1])  # (p x a): the rotation columns
                J[rows, 1] = w * (pc[:, 2] * a[:, 0] - pc[:, 0] * a[:, 2])
                J[rows, 2] = w * (pc[:, 0] * a[:, 1] - pc[:, 1] * a[:, 0])
                J[rows, 3:] = w * a
            H, gvec = J.T @ J, J.T @ r
            try:
                xi = -np.linalg.solve(H + np.eye(6) * 1e-12 * np.trace(H), gvec)
            except np.linalg.LinAlgError:
                raise RegistrationError("projective coloured ICP: singular normal equations") from None
            D = np.eye(4)
            D[:3, :3], D[:3, 3] = cv2.Rodrigues(xi[:3])[0], xi[3:]
            T = D @ T
            before = (fitness, rmse)
            p, idx, c, fitness, rmse = associate(X, max_d)
            if (np.linalg.norm(xi[:3]) < min_step and np.linalg.norm(xi[3:]) < min_step) or \
                    (abs(before[0] - fitness) < 1e-6 and abs(before[1] - rmse) < 1e-6):
                break
    if fitness is None:
        raise RegistrationError("too few points left after voxel downsampling for coloured ICP")
    return RegistrationResult(T, fitness, rmse)


@contextmanager
def open3d_serial():
    """Open3D (0.20) parallelises with TBB, and its coloured ICP (and RGB-D odometry) sums the normal equations
    over the threads in a schedule-dependent order: the same clouds gave poses differing in the last bits from
    run to run, even with OMP_NUM_THREADS=1 (TBB ignores it). One TBB thread makes the reduction order fixed, so
    a run is byte-identical run to run and for any thread count."""
    import open3d as o3d

    prev = o3d.utility.get_max_threads()
    o3d.utility.set_max_threads(1)
    try:
        yield
    finally:
        o3d.utility.set_max_threads(prev)


def _gray(rgb: np.ndarray) -> np.ndarray:
    """[H, W] float32 intensity in [0, 1] of an RGB image (uint8 or float in [0, 1]), Open3D's weights."""
    c = np.asarray(rgb)
    c = c[..., :3].astype(np.float32) / (255.0 if c.dtype == np.uint8 else 1.0)
    return c @ np.array([0.2990, 0.5870, 0.1140], np.float32)


def photometric_residual(rgb_src: np.ndarray, depth_src: np.ndarray, rgb_tgt: np.ndarray, camera: PinholeCamera,
                         T_target_source: np.ndarray, stride: int = 4, clip: float = 0.1) -> float:
    """How well ``T_target_source`` explains the target image from the source image and depth: the source's
    pixels (every ``stride``-th, with depth > 0) lifted, moved into the target camera, projected and compared in
    intensity (bilinear); the mean of |difference| clipped at ``clip``, a pixel that leaves the target image or
    lands behind it counting ``clip``. Lower is better; ``clip`` where nothing is valid."""
    import cv2

    h, w = depth_src.shape
    v, u = np.mgrid[stride // 2:h:stride, stride // 2:w:stride]
    z = depth_src[v, u].astype(np.float64)
    ok = np.isfinite(z) & (z > 0)
    if not ok.any():
        return clip
    u, v, z = u[ok], v[ok], z[ok]
    uvt, zt = camera.project(transform_points(T_target_source, camera.unproject(np.stack([u, v], 1), z)))
    ut, vt = uvt[:, 0], uvt[:, 1]
    inside = (zt > 1e-6) & (ut >= 0) & (ut <= w - 1) & (vt >= 0) & (vt <= h - 1)
    g_src, g_tgt = _gray(rgb_src), _gray(rgb_tgt)
    r = np.full(len(z), clip, np.float64)
    if inside.any():
        mu = np.float32(ut[inside]).reshape(-1, 1)
        mv = np.float32(vt[inside]).reshape(-1, 1)
        it = cv2.remap(g_tgt, mu, mv, cv2.INTER_LINEAR).ravel()
        r[inside] = np.minimum(np.abs(it - g_src[v[inside], u[inside]]), clip)
    return float(r.mean())


def rgbd_odometry(rgb_src: np.ndarray, depth_src: np.ndarray, rgb_tgt: np.ndarray, depth_tgt: np.ndarray,
                  camera: PinholeCamera, init: np.ndarray | None = None, iterations=(20, 10, 5),
                  max_depth_diff: float = 0.07, max_depth: float = 10.0, max_width: int = 0) -> np.ndarray | None:
    """Direct photometric frame-to-frame motion (Open3D's ``compute_rgbd_odometry`` with the colour term of
    Steinbruecker et al. 2011: intensity differences only, so a single plane - where every geometric term is
    blind to three degrees of freedom - still fixes the motion wherever it has texture): ``T_target_source``,
    or None where Open3D reports failure. ``max_width`` > 0: the images halved (area average; depth by its
    top-left sample of each 2 x 2 block, so no depth is invented at edges) until at most that wide, the
    intrinsics with them. Run on one Open3D thread (its reductions are then in a fixed order)."""
    import cv2
    import open3d as o3d

    odo = o3d.pipelines.odometry
    fx, fy, cx, cy, w, h = camera.fx, camera.fy, camera.cx, camera.cy, camera.width, camera.height
    while max_width and w > max_width and w % 2 == 0 and h % 2 == 0:
        rgb_src, rgb_tgt = (cv2.resize(np.asarray(c), (w // 2, h // 2), interpolation=cv2.INTER_AREA) for c in (rgb_src, rgb_tgt))
        depth_src, depth_tgt = depth_src[::2, ::2], depth_tgt[::2, ::2]
        fx, fy, cx, cy, w, h = fx / 2, fy / 2, (cx + 0.5) / 2 - 0.5, (cy + 0.5) / 2 - 0.5, w // 2, h // 2
    K = o3d.camera.PinholeCameraIntrinsic(w, h, fx, fy, cx, cy)

    def image(rgb, depth):
        c = np.asarray(rgb)
        c = c[..., :3] if c.dtype == np.uint8 else (np.clip(c[..., :3], 0, 1) * 255).astype(np.uint8)
        d = np.where(np.isfinite(depth) & (depth > 0), depth, 0).astype(np.float32)
        return o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(np.ascontiguousarray(c)), o3d.geometry.Image(np.ascontiguousarray(d)),
            depth_scale=1.0, depth_trunc=max_depth, convert_rgb_to_intensity=True)

    opt = odo.OdometryOption(o3d.utility.IntVector(list(iterations)), max_depth_diff, 0.0, max_depth)
    with open3d_serial():
        ok, T, _ = odo.compute_rgbd_odometry(image(rgb_src, depth_src), image(rgb_tgt, depth_tgt), K,
                                             np.eye(4) if init is None else np.asarray(init, np.float64),
                                             odo.RGBDOdometryJacobianFromColorTerm(), opt)
    return np.asarray(T, np.float64).copy() if ok else None


def partial_correction(D: np.ndarray, centre: np.ndarray, alpha: float) -> np.ndarray:
    """A fraction ``alpha`` of the rigid correction ``D``: its rotation vector and its translation (written about
    ``centre``, where the correction applies) scaled by ``alpha``; 0 = none, 1 = ``D``."""
    from scipy.spatial.transform import Rotation

    if alpha >= 1:
        return D
    out = np.eye(4)
    if alpha <= 0:
        return out
    c = np.asarray(centre, np.float64)
    R = Rotation.from_rotvec(alpha * Rotation.from_matrix(D[:3, :3]).as_rotvec()).as_matrix()
    v = alpha * (D[:3, :3] @ c + D[:3, 3] - c)
    out[:3, :3] = R
    out[:3, 3] = v + c - R @ c
    return out
