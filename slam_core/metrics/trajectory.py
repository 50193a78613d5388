"""Trajectory metrics with the definitions of evo / the TUM benchmark.

* association: every pose of the shorter trajectory is matched to the nearest timestamp of the
  longer one within ``max_dt`` (evo's nearest-time association);
* ATE: RMSE (and mean, median, max) of the translation error after Umeyama alignment of the
  positions: ``se3`` (rotation + translation), ``sim3`` (+ scale, for monocular), or ``none``;
* RPE over ``delta`` frames: ``E_i = (Q_i^-1 Q_{i+d})^-1 (P_i^-1 P_{i+d})`` with the estimate's
  translations scaled by the alignment scale; RMSE of ``|trans(E_i)|`` and of its rotation angle;
* scale error: ``|s - 1|`` of the Sim(3) fit (against metric ground truth).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from slam_core.errors import BlendslamError
from slam_core.geometry.lie import umeyama
from slam_core.geometry.poses import inverse_general


class EvaluationError(BlendslamError):
    pass


def match_timestamps(t_a: np.ndarray, t_b: np.ndarray, max_dt: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """Indices (ia, ib) pairing each stamp of the shorter list with its nearest stamp in the other."""
    t_a, t_b = np.asarray(t_a, float), np.asarray(t_b, float)
    swap = len(t_b) < len(t_a)
    short, long_ = (t_b, t_a) if swap else (t_a, t_b)
    if len(long_) == 0 or len(short) == 0:
        return np.zeros(0, int), np.zeros(0, int)
    order = np.argsort(long_, kind="stable")
    ls = long_[order]
    j = np.clip(np.searchsorted(ls, short, side="right"), 0, len(ls) - 1)
    up = ls[j] - short
    lo = np.where(j > 0, short - ls[np.maximum(j - 1, 0)], np.inf)
    pick = np.where((np.abs(up) <= lo) & (np.abs(up) <= max_dt), j, np.where(lo <= max_dt, j - 1, -1))
    ok = pick >= 0
    i_short, i_long = np.nonzero(ok)[0], order[pick[ok]]
    return (i_long, i_short) if swap else (i_short, i_long)


@dataclass
class TrajectoryMetrics:
    align: str
    n_pairs: int
    ate_rmse_m: float
    ate_mean_m: float
    ate_median_m: float
    ate_max_m: float
    rpe_trans_m: float
    rpe_rot_deg: float
    scale: float
    scale_error: float
    path_length_m: float       # ground-truth path length over the matched poses
    ate_pct_path: float        # ATE rmse as a percentage of the path length
    scale_drift: float         # |s_last / s_first - 1| of Sim(3) fits to the first and last windows (nan if < 12 poses)
    errors_m: np.ndarray = field(repr=False)         # [M] per matched pose
    timestamps: np.ndarray = field(repr=False)       # [M]
    gt_xyz: np.ndarray = field(repr=False)           # [M, 3]
    est_xyz_aligned: np.ndarray = field(repr=False)  # [M, 3]

    def summary(self) -> dict:
        d = asdict(self)
        for k in ("errors_m", "timestamps", "gt_xyz", "est_xyz_aligned"):
            d.pop(k)
        return d


#: Positions whose RMS distance from their centroid is below this (relative to their magnitude, at
#: least 1 m) do not fix an alignment: a standing camera, or a file of copies of one pose.
SPREAD_TOL = 1e-9


def position_spread(p: np.ndarray) -> float:
    """RMS distance of the positions [M, 3] from their centroid."""
    return float(np.sqrt(np.mean(np.sum((p - p.mean(0)) ** 2, axis=1)))) if len(p) else 0.0


def _check_spread(p: np.ndarray, what: str, align: str) -> None:
    if position_spread(p) <= SPREAD_TOL * max(1.0, float(np.abs(p).max())):
        raise EvaluationError(f"{what}: the trajectory does not move (all {len(p)} matched positions are equal): "
                              f"no {align.upper()} alignment can be fitted")


def _rel(T: np.ndarray, delta: int) -> np.ndarray:
    return np.einsum("nij,njk->nik", inverse_general(T[:-delta]), T[delta:])


def evaluate_trajectory(t_gt, T_gt, t_est, T_est, align: str = "sim3", max_dt: float = 0.01, delta: int = 1,
                        associate: bool = True, names: tuple[str, str] = ("ground truth", "estimate")
                        ) -> TrajectoryMetrics:
    """Compare an estimated trajectory with ground truth (both T_world_cam [N, 4, 4]). Refused with an
    EvaluationError: delta < 1 or >= the matched poses, max_dt <= 0, fewer than 3 matched poses, and
    (with se3 / sim3 alignment) a trajectory whose matched positions do not spread; ``names`` (the
    files) name the trajectories in those messages."""
    if align not in ("se3", "sim3", "none"):
        raise EvaluationError(f"unknown alignment {align!r} (se3, sim3, none)")
    if isinstance(delta, bool) or not isinstance(delta, (int, np.integer)) or delta < 1:
        raise EvaluationError(f"RPE delta must be a whole number of frames >= 1, got {delta!r}")
    if associate and not (max_dt > 0):  # also refuses NaN
        raise EvaluationError(f"max_dt must be > 0 seconds, got {max_dt!r}")
    T_gt, T_est = np.asarray(T_gt, float), np.asarray(T_est, float)
    if associate:
        ig, ie = match_timestamps(t_gt, t_est, max_dt)
    else:
        if len(T_gt) != len(T_est):
            raise EvaluationError(f"{len(T_gt)} ground-truth poses for {len(T_est)} estimated ones")
        ig = ie = np.arange(len(T_gt))
    ok = np.isfinite(T_gt[ig]).all((1, 2)) & np.isfinite(T_est[ie]).all((1, 2))
    ig, ie = ig[ok], ie[ok]
    if len(ig) < 3:
        raise EvaluationError(f"only {len(ig)} matching poses (need 3); check the timestamps and --max-dt")
    if delta >= len(ig):
        raise EvaluationError(f"RPE delta {delta} needs more than {delta} matched poses, there are {len(ig)}")
    G, E = T_gt[ig], T_est[ie]
    pg, pe = G[:, :3, 3], E[:, :3, 3]
    if align != "none":
        _check_spread(pg, names[0], align)
        _check_spread(pe, names[1], align)
    if align == "none":
        R, t, s = np.eye(3), np.zeros(3), 1.0
    else:
        R, t, s = umeyama(pe, pg, with_scale=align == "sim3")
    pe_al = s * pe @ R.T + t
    err = np.linalg.norm(pe_al - pg, axis=1)
    # RPE on the aligned estimate (rotation by R, translations scaled by s)
    E_al = E.copy()
    E_al[:, :3, :3] = R @ E[:, :3, :3]
    E_al[:, :3, 3] = pe_al
    if len(G) > delta:
        D = np.einsum("nij,njk->nik", np.linalg.inv(_rel(G, delta)), _rel(E_al, delta))
        rt = np.linalg.norm(D[:, :3, 3], axis=1)
        cos = np.clip((np.trace(D[:, :3, :3], axis1=1, axis2=2) - 1) / 2, -1, 1)
        rr = np.degrees(np.arccos(cos))
        rpe_t, rpe_r = float(np.sqrt(np.mean(rt**2))), float(np.sqrt(np.mean(rr**2)))
    else:
        rpe_t = rpe_r = float("nan")
    ts = np.asarray(t_gt, float)[ig] if associate else np.arange(len(ig), dtype=float)
    path = float(np.linalg.norm(np.diff(pg, axis=0), axis=1).sum())
    rmse = float(np.sqrt(np.mean(err**2)))
    return TrajectoryMetrics(align, len(ig), rmse, float(err.mean()), float(np.median(err)),
                             float(err.max()), rpe_t, rpe_r, float(s), float(abs(s - 1.0)), path,
                             100.0 * rmse / path if path > 0 else float("nan"), scale_drift(pg, pe), err, ts, pg, pe_al)


def scale_drift(p_gt: np.ndarray, p_est: np.ndarray, window: int = 50) -> float:
    """Scale drift: the Sim(3) scales fitted to the first and the last ``window`` matched positions
    (a quarter of the trajectory when it is shorter than 4 windows), as |s_last / s_first - 1|."""
    n = len(p_gt)
    w = min(window, n // 4)
    if w < 3:
        return float("nan")
    if min(np.ptp(p_est[:w], 0).max(), np.ptp(p_est[-w:], 0).max()) < 1e-9:
        return float("nan")  # a standing camera: no scale to compare
    s0 = umeyama(p_est[:w], p_gt[:w], with_scale=True)[2]
    s1 = umeyama(p_est[-w:], p_gt[-w:], with_scale=True)[2]
    return float(abs(s1 / s0 - 1.0)) if s0 > 0 else float("nan")


def read_trajectory(path, fmt: str = "auto", unique_stamps: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(timestamps, T_world_cam) from a TUM file or a KITTI poses file (timestamps = index). Values
    are checked as they are read (finite, unit quaternions / rotation matrices); ``unique_stamps``
    refuses a TUM timestamp that repeats (an estimate with two poses for one time)."""
    from pathlib import Path

    from slam_core.data.readers import read_kitti_poses
    from slam_core.errors import DatasetError, FormatError
    from slam_core.io.tum import read_tum

    from slam_core.io.tum import read_text_file

    path = Path(path)
    if not path.is_file():
        raise EvaluationError(f"{path}: trajectory file not found")
    try:
        if fmt == "auto":
            text = read_text_file(path, "trajectory file")
            first = next((l for l in text.splitlines() if l.strip() and not l.lstrip().startswith("#")), "")
            fmt = "kitti" if len(first.split()) == 12 else "tum"
        if fmt == "kitti":
            T = read_kitti_poses(path)
            return np.arange(len(T), dtype=float), T
        if fmt == "tum":
            return read_tum(path, unique_stamps=unique_stamps)
    except (FormatError, DatasetError) as e:
        raise EvaluationError(str(e)) from None
    raise EvaluationError(f"unknown trajectory format {fmt!r} (tum, kitti)")
