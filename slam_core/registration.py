"""Registration on core types: point-to-plane ICP, coloured ICP (open3d), PnP + RANSAC (OpenCV SQPnP),
normals and voxel downsampling. Transforms are ``T_target_source`` (maps source points into the
target frame); camera poses from PnP are ``T_cam_world``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slam_core.camera import PinholeCamera
from slam_core.errors import BlendslamError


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


def icp_point_to_plane(src: PointSet, tgt: PointSet, max_dist: float, init: np.ndarray | None = None,
                       iterations: int = 30) -> RegistrationResult:
    import open3d as o3d

    _check(src, tgt)
    reg = o3d.pipelines.registration
    try:
        r = reg.registration_icp(src.to_o3d(), tgt.to_o3d(), max_dist, np.eye(4) if init is None else init,
                                 reg.TransformationEstimationPointToPlane(),
                                 reg.ICPConvergenceCriteria(1e-6, 1e-6, iterations))
    except RuntimeError as e:
        raise RegistrationError(f"ICP failed: no overlap ({str(e).splitlines()[0][:80]})") from None
    return RegistrationResult(np.asarray(r.transformation), float(r.fitness), float(r.inlier_rmse))


def colored_icp(src: PointSet, tgt: PointSet, voxels=(0.04, 0.02, 0.01), init: np.ndarray | None = None,
                iterations=(30, 20, 14), lambda_geometric: float = 0.968) -> RegistrationResult:
    """Open3D's coloured ICP (Park et al. 2017), coarse to fine over voxel sizes. Normals the point
    sets carry are averaged by the downsampling and kept; missing ones are estimated at each level
    (radius 2 x voxel). Defaults from the MonoEM-GS notes."""
    import open3d as o3d

    _check(src, tgt, need_normals=False, need_colors=True)
    reg = o3d.pipelines.registration
    T = np.eye(4) if init is None else np.asarray(init, np.float64)
    result = None
    for v, it in zip(voxels, iterations):
        s, t = src.to_o3d().voxel_down_sample(v), tgt.to_o3d().voxel_down_sample(v)
        if len(s.points) < 10 or len(t.points) < 10:
            continue
        for pc in (s, t):
            if pc.has_normals():
                pc.normalize_normals()
            else:
                pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * v, max_nn=30))
        try:
            result = reg.registration_colored_icp(s, t, 1.5 * v, T, reg.TransformationEstimationForColoredICP(
                lambda_geometric=lambda_geometric), reg.ICPConvergenceCriteria(1e-6, 1e-6, it))
        except RuntimeError as e:  # open3d: "No correspondences found" when the clouds do not overlap
            raise RegistrationError(f"coloured ICP failed at voxel {v} m: no overlap ({str(e).splitlines()[0][:80]})") from None
        T = np.asarray(result.transformation)
    if result is None:
        raise RegistrationError("too few points left after voxel downsampling for coloured ICP")
    return RegistrationResult(T, float(result.fitness), float(result.inlier_rmse))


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
