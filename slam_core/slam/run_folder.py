"""Writing a run folder (docs/run-format.md): the same files for every SLAM system."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from slam_core.io.atomic import atomic_path, write_atomic, write_text_atomic
from slam_core.io.tum import write_tum


def save_map(gmap, path: Path, sh_degree: int = 0) -> None:
    """map.ply (``sh_degree``: GaussianMap.save_ply) and its features sidecar (map.features.npy), each
    written under a temporary name first."""
    path = Path(path)
    side = path.with_suffix(".features.npy")
    with atomic_path(path) as tmp:
        gmap.save_ply(tmp, sh_degree=sh_degree)  # writes tmp and, with features, tmp's own sidecar
        tmp_side = tmp.with_suffix(".features.npy")
        if tmp_side.exists():
            os.replace(tmp_side, side)
        elif side.exists():
            side.unlink()


def write_run(out: Path, seq, results, gmap, cfg, extra_config: dict, timings_s: dict, wall_s: float,
              events: list | None = None) -> dict:
    """trajectory.txt, keyframes.txt, tracking.json, map.ply / map.state.npz, config.json, timings.json.
    ``results``: FrameResult per processed frame; ``timings_s``: seconds per stage (key "prior" is not
    counted as back-end time). Returns the run's summary (frames, lost, gaussians, timings)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results = sorted(results, key=lambda r: r.index)
    stamps = seq.timestamps()
    write_atomic(out / "trajectory.txt",
        lambda p: write_tum(p, stamps[[r.index for r in results]], np.stack([r.T_world_cam for r in results])))
    write_text_atomic(out / "keyframes.txt", "".join(f"{r.index}\n" for r in results if r.fused))
    lost = [r.index for r in results if r.status.is_lost]
    track = [{"frame": r.index, "status": r.status.value, "fitness": r.fitness, **r.stats} for r in results]
    write_text_atomic(out / "tracking.json", json.dumps({"frames": track, "events": events or []}, indent=1)
                      if events is not None else json.dumps(track, indent=1))
    save_map(gmap, out / "map.ply", sh_degree=getattr(cfg, "sh_degree", 0))
    write_atomic(out / "map.state.npz", gmap.save_state)
    cfg_json = {"system": type(cfg).__name__, **cfg.to_dict(), **extra_config}
    write_text_atomic(out / "config.json", json.dumps(cfg_json, indent=2) + "\n")
    n_proc = max(1, len(results))
    backend = {k: v for k, v in timings_s.items() if k != "prior"}
    timings = {"wall_s": wall_s, "frames": len(results), "ms_per_frame": 1000 * wall_s / n_proc,
               "backend_ms_per_frame": 1000 * sum(backend.values()) / n_proc,
               "stages_ms_per_frame": {k: 1000 * v / n_proc for k, v in timings_s.items()}, "lost_frames": lost}
    write_text_atomic(out / "timings.json", json.dumps(timings, indent=2) + "\n")
    return {"frames": len(results), "lost": len(lost), "gaussians": len(gmap), **timings}


def resolve_prior(cfg, seq):
    """The prior a run uses: ``cfg.prior``, or for "auto" ``simulated:<profile>`` on generated
    sequences and ``sensor`` on RGB-D data. Returns (spec, prior, generated)."""
    from slam_core.data.blendslam_format import BlendslamSequence
    from slam_core.priors import make_prior

    generated = isinstance(seq, BlendslamSequence)
    spec = cfg.prior if cfg.prior != "auto" else (f"simulated:{cfg.prior_profile}" if generated else "sensor")
    return spec, make_prior(spec, seed=cfg.seed), generated
