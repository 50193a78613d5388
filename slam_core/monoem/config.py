"""MonoEM-GS parameters (defaults from the paper where it gives them, docs/monoem.md otherwise)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from slam_core.slam.config import ConfigError, SLAMConfig

#: MonoEM-GS' variants: the method and its two baselines (``blendslam run monoem --baseline``)
MODES = ("full", "naive", "icp-append")
BASELINES = MODES[1:]


@dataclass(frozen=True)
class EMParams:
    """What one EM step reads (``gmm.em_step``); ``MonoEMConfig.params(EMParams)`` fills it."""
    em_knn: int
    min_scale: float
    point_sigma_rel: float
    gate_chi2: float
    gate_normal_deg: float
    w_normal: float
    w_feature: float
    min_quality: float
    eta_min: float
    eta_max: float


@dataclass(frozen=True)
class RasterRefineParams:
    """What the rasterization step reads (``gmm.raster_refine``)."""
    merge_k: int
    coverage_alpha: float
    merge_chi2_2d: float
    merge_depth_rel: float
    min_scale: float
    eta_min: float
    eta_max: float
    new_voxel: float


@dataclass
class MonoEMConfig(SLAMConfig):
    buffer_size: int = 4           # FIFO of past frames fed to the prior with the current one
    input_stride: int = 2          # frames between buffer entries
    map_every: int = 2             # fuse every n-th frame (the others are tracked only: held out)
    points_per_gaussian: int = 128  # C: K = N_points / C at initialisation
    point_stride: int = 2
    em_knn: int = 8
    em_subsample: int = 1          # fuse every n-th observation point (speed)
    gate_chi2: float = 11.34       # chi2_3(0.99)
    gate_normal_deg: float = 45.0
    w_normal: float = 1.0
    w_feature: float = 1.0
    min_quality: float = 1e-3      # exp(-d2/2) of the best candidate; below: the point is suppressed
    eta_min: float = 0.01
    eta_max: float = 0.5
    point_sigma_rel: float = 0.01  # measurement noise: 1% of depth
    min_scale: float = 0.005       # metres
    new_voxel: float = 0.12        # clustering of points in new regions into Gaussians
    coverage_alpha: float = 0.5
    merge_k: int = 4
    merge_chi2_2d: float = 9.21    # chi2_2(0.99)
    merge_depth_rel: float = 0.05
    icp_voxels: tuple = (0.04, 0.02)
    icp_iterations: tuple = (30, 20)
    fine_icp: str = "native"       # tracking's coloured ICP over voxel levels: native (the compiled extension's: Open3D's
    #                                objective, grid neighbours, deterministic on all cores) | open3d (Open3D's own,
    #                                KD-tree, one thread) | projective (correspondences by projection into the submap
    #                                binned in the frame's camera: worse on the indoor suite, one room failed: docs/monoem.md)
    icp_cell: int = 4              # projective: pixels per grid cell of the binned submap
    icp_layers: int = 2            # projective: submap samples kept per cell (nearest the camera first)
    min_fitness: float = 0.3       # coloured-ICP fitness below this: tracking lost
    submap_margin: float = 0.3
    anchor_scale: float = 1.0      # weight (log space) of the scale against the anchor's first prediction vs the
    #                                overlap frame's: 0 = chained frame to frame (the first version), 1 = the anchor
    coarse_pairs: int = 30000      # the coarse Sim(3) fits use every 3rd confident pixel pair, or a sparser stride
    #                                that keeps them at most this many (640x480: every 10th; 320x240 unchanged)
    init_register: bool = False    # the initial frames registered to one another (point-to-plane ICP) from the prior's
    #                                poses (off: on the indoor suite it made seed 3's scale drift worse, docs/monoem.md)
    refine_first: int = 20         # after the last frame, the first n frames' poses re-tracked (coloured ICP, rigid)
    #                                against the finished map (they were tracked against a young one); 0 = off, at
    #                                least the sequence's length = every frame (indoor suite: docs/monoem.md)
    motion_guess: str = "prior"    # the coarse step's motion from the overlap frame to this one: prior (the prior's
    #                                relative pose, or constant velocity without one) | photometric (also direct RGB-D
    #                                odometry on the prior's depth, colour term; the candidate whose warp explains the
    #                                image better is kept; the guess then chained from the overlap frame's pose)
    photometric_width: int = 320   # photometric: the odometry's images halved until at most this wide (0 = as given)
    photometric_tol: float = 1.25  # photometric: a coloured-ICP correction whose photometric residual exceeds the
    #                                guess's by this factor is damped ...
    photometric_alpha: float = 0.2  # ... to this fraction of it (0 = the guess kept, 1 = the ICP's pose)
    scale: str = "auto"            # each frame's Sim(3) scale: estimate | hold (SE(3): the prior's scale as it is);
    #                                auto = hold with a metric prior (sensor depth), estimate otherwise

    POSITIVE: ClassVar[tuple] = ("buffer_size", "input_stride", "map_every", "points_per_gaussian", "point_stride",
                                 "em_knn", "em_subsample", "gate_chi2", "gate_normal_deg", "point_sigma_rel",
                                 "min_scale", "new_voxel", "merge_k", "merge_chi2_2d", "merge_depth_rel", "icp_cell", "icp_layers",
                                 "coarse_pairs", "photometric_tol")
    UNIT: ClassVar[tuple] = ("photometric_alpha", "anchor_scale", "min_quality", "eta_min", "eta_max", "coverage_alpha", "min_fitness")
    CHOICES: ClassVar[dict] = {"scale": ("auto", "estimate", "hold"), "motion_guess": ("prior", "photometric"), "fine_icp": ("native", "open3d", "projective")}

    def __post_init__(self):
        super().__post_init__()
        if self.gate_normal_deg > 180:
            raise ConfigError(f"MonoEMConfig option gate_normal_deg must be <= 180, got {self.gate_normal_deg!r}")
        if self.eta_min > self.eta_max:
            raise ConfigError(f"MonoEMConfig options eta_min {self.eta_min} > eta_max {self.eta_max}")
        for key, kind in (("icp_voxels", float), ("icp_iterations", int)):
            v = getattr(self, key)
            ok = len(v) >= 1 and all(isinstance(x, (int, float)) and not isinstance(x, bool) and x > 0
                                     and (kind is float or isinstance(x, int)) for x in v)
            if not ok:
                raise ConfigError(f"MonoEMConfig option {key} takes a list of positive "
                                  f"{'numbers' if kind is float else 'whole numbers'} (coarse to fine), got {list(v)!r}")
        if len(self.icp_voxels) != len(self.icp_iterations):
            raise ConfigError(f"MonoEMConfig options icp_voxels and icp_iterations need the same length, got "
                              f"{len(self.icp_voxels)} and {len(self.icp_iterations)}")
