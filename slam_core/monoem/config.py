"""MonoEM-GS parameters (defaults from the paper where it gives them, docs/monoem.md otherwise)."""

from __future__ import annotations

from dataclasses import dataclass

from slam_core.slam.config import SLAMConfig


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
    min_fitness: float = 0.3       # coloured-ICP fitness below this: tracking lost
    submap_margin: float = 0.3
