"""S3PO-GS parameters. Upstream defaults (3DAgentWorld/S3PO-GS, a MonoGS fork) where they exist;
iteration budgets scaled for a CPU and marked ``upstream: N`` (docs/s3po.md)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from slam_core.slam.config import SLAMConfig

ABLATIONS = ("scale-alignment", "point-replacement", "geometry-loss", "pose-refinement")
BASELINES = ("naive",)
ALIGN_REFERENCES = ("frame", "keyframe", "keyframe-target")
LIFT_DEPTHS = ("render", "hybrid")


@dataclass(frozen=True)
class PatchScaleParams:
    """What the patch-based scale alignment reads (``align.patch_scale``)."""
    patch: int
    z_correct: float
    align_iters: int
    patch_mean_tol: float
    patch_std_tol: float
    min_correct_frac: float
    align_tol: float


@dataclass
class S3POConfig(SLAMConfig):
    prior_profile: str = "mast3r"
    features: str = "none"
    ablate: tuple = ()               # subset of ABLATIONS
    baseline: str = ""               # "naive": MonoGS + the prior's unaligned pointmaps
    # --- initialisation (frame 0 at its ground-truth pose, only to fix the world frame)
    init_downsample: int = 8         # random 1/n of the first frame's pixels become Gaussians (upstream: 32)
    init_iters: int = 200            # upstream: 1050
    init_densify_every: int = 100
    point_size: float = 0.3          # scale = sqrt(mean sq. 3-NN distance * point_size) (upstream: min(0.05, 0.01 x
    #                                  median depth), filled in by 1050 iterations; larger here so few iterations cover)
    init_opacity: float = 0.5
    w_rgb: float = 0.98              # photometric vs depth weight (0.98 L1 rgb + 0.02 L1 depth)
    # --- tracking (pointmap-anchored pose estimation)
    pnp_iterations: int = 100
    pnp_reproj_px: float = 5.0
    pnp_min_inliers: int = 20        # upstream: 6 (the solver minimum); fewer inliers = tracking failure
    match_min_conf: float = 0.0
    lift_depth: str = "hybrid"       # matches lift with the depth the map renders at the keyframe and, where it
    #                                  renders no solid surface, the keyframe's aligned prior depth; "render": rendered
    #                                  depth only (the prior's fills in only when fewer than 2 x pnp_min_inliers lift)
    refine_iters: int = 5            # photometric refinement after PnP (paper: ~5 suffice; upstream budget 100)
    refine_lr_rot: float = 0.003
    refine_lr_trans: float = 0.001
    refine_lr_exposure: float = 0.01
    refine_converged: float = 1e-4   # stop when |tau| < this
    grad_mask_factor: float = 1.1    # pixels with Scharr gradient > factor * median
    max_refine_step: float = 0.05    # a refinement moving the camera further (x median depth): diverged
    # --- keyframes (MonoGS rules)
    kf_overlap: float = 0.9
    kf_min_translation: float = 0.15  # x median depth (upstream: 0.05; a keyframe per frame on a CPU is too slow)
    kf_translation: float = 0.25      # x median depth (upstream: 0.08)
    window_size: int = 8
    kf_cutoff: float = 0.3           # overlap coefficient below which a window keyframe is evicted
    # --- scale alignment and point replacement
    align_reference: str = "keyframe-target"  # the depth the new batch's prior is scaled to: "frame" (upstream: rendered at
    #                                    the new frame's tracked pose), "keyframe" (rendered at the adjacent keyframe,
    #                                    whose prediction is in the same batch) or "keyframe-target" (that keyframe's
    #                                    aligned prior depth, the map's geometry target there)
    patch: int = 10
    align_iters: int = 4
    align_tol: float = 0.01
    patch_mean_tol: float = 0.3
    patch_std_tol: float = 0.3
    z_correct: float = 0.1
    min_correct_frac: float = 0.01
    replace_rel: float = 0.15
    new_downsample: int = 64          # random 1/n of the hybrid pointmap's pixels become Gaussians
    new_replaced_downsample: int = 8  # denser where the prior replaced the rendered depth (new / wrong surface)
    # --- window mapping
    map_iters: int = 10               # per new keyframe (upstream: 10)
    map_iters_full: int = 60          # when the window first fills (upstream: 300)
    map_views: int = 2                # views per iteration: the newest keyframe + random window / past ones (upstream: all + 2)
    pose_window: int = 0              # the newest keyframes whose poses window mapping optimises (lr x 0.5; upstream: the
    #                                   window's). 0: none; with 3, the poses took a pitch drift of ~0.05 deg a frame on
    #                                   every drive, clean prior too, that tracking alone does not have (docs/s3po.md)
    naive_pose_window: int = 3        # the naive baseline's: MonoGS' window mapping optimises the keyframes' poses
    w_iso: float = 10.0
    lr_means: float = 0.00016         # x the first frame's median depth (3DGS; 10x more let the photometric loss push
    #                                   Gaussians back along the rays, ~1.5% per keyframe, and scale alignment locked it in)
    lr_colors: float = 0.0025 * 4
    lr_opacity: float = 0.05
    lr_scales: float = 0.005
    lr_rotations: float = 0.001
    densify_every: int = 150
    densify_grad: float = 0.0002      # NDC-space gradient norm (3DGS)
    prune_min_opacity: float = 0.005
    prune_min_views: int = 1          # Gaussians of the newest 3 keyframes seen by <= this many keyframes go
    # --- final colour refinement (upstream: 26k iterations, 0.8 L1 + 0.2 (1 - SSIM))
    color_refine_iters: int = 100
    lambda_dssim: float = 0.2         # weight of (1 - SSIM) against L1 in colour refinement (3DGS / MonoGS opt.lambda_dssim)
    # --- naive baseline: MonoGS photometric tracking
    naive_track_iters: int = 30       # upstream MonoGS: 100
    # --- misc
    track_scale: float = 0.5          # photometric pose refinement renders at this x the input resolution (upstream: 1)
    map_scale: float = 1.0            # mapping renders at this x the input resolution (below 1 the rendered depth
    #                                   drifts ~0.5% per keyframe: scale alignment compounds it)
    render_background: tuple = (0.0, 0.0, 0.0)
    solid_alpha: float = 0.9          # rendered depth counts where the opacity exceeds this (alignment, PnP, replacement)
    min_conf: float = 0.3
    sky_scale_cap: float = 0.05       # a sky Gaussian's scales stay <= this x the depth it was lifted at (as they start:
    #                                   ~29 px 3-sigma radius there at 320x240, 80 degrees); 0: unbounded. It does not
    #                                   bound one the camera later comes close to (docs/benchmarks.md, "outdoor")
    point_stride: int = 1

    POSITIVE: ClassVar[tuple] = ("point_stride", "init_downsample", "init_iters", "init_densify_every", "point_size",
                                 "pnp_iterations", "pnp_reproj_px", "pnp_min_inliers", "refine_lr_rot",
                                 "refine_lr_trans", "refine_lr_exposure", "max_refine_step", "kf_translation",
                                 "window_size", "patch", "align_iters", "align_tol", "new_downsample",
                                 "new_replaced_downsample", "map_views", "densify_every",
                                 "track_scale", "map_scale")
    UNIT: ClassVar[tuple] = ("min_conf", "init_opacity", "w_rgb", "match_min_conf", "kf_overlap", "kf_cutoff",
                             "min_correct_frac", "prune_min_opacity", "solid_alpha", "track_scale", "map_scale",
                             "sky_scale_cap")

    def __post_init__(self):
        from slam_core.slam.config import ConfigError

        if isinstance(self.ablate, str):
            self.ablate = tuple(a for a in self.ablate.split(",") if a)
        elif isinstance(self.ablate, list):
            self.ablate = tuple(self.ablate)
        super().__post_init__()
        bad = [a for a in self.ablate if a not in ABLATIONS]
        if bad:
            raise ConfigError(f"unknown ablation(s) {', '.join(map(str, bad))} ({', '.join(ABLATIONS)})")
        if self.align_reference not in ALIGN_REFERENCES:
            raise ConfigError(f"unknown align_reference {self.align_reference!r} ({', '.join(ALIGN_REFERENCES)})")
        if self.lift_depth not in LIFT_DEPTHS:
            raise ConfigError(f"unknown lift_depth {self.lift_depth!r} ({', '.join(LIFT_DEPTHS)})")
        if self.baseline not in ("", *BASELINES):
            raise ConfigError(f"unknown S3PO-GS baseline {self.baseline!r} ({', '.join(BASELINES)})")
        if len(self.render_background) != 3 or not all(
                isinstance(c, (int, float)) and not isinstance(c, bool) and 0 <= c <= 1 for c in self.render_background):
            raise ConfigError(f"S3POConfig option render_background takes three numbers in [0, 1], got "
                              f"{list(self.render_background)!r}")

    def uses(self, part: str) -> bool:
        """Whether a component of the full system is active (not ablated, not replaced by the baseline)."""
        if part in self.ablate:
            return False
        if self.baseline == "naive" and part in ("scale-alignment", "point-replacement", "pnp", "pose-refinement"):
            return False
        return True
