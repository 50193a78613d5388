"""``blendslam run monoem``: run MonoEM-GS (or a baseline) over a sequence into a run folder."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from slam_core.data import open_sequence
from slam_core.errors import BlendslamError
from slam_core.io.tum import write_tum
from slam_core.monoem.config import MonoEMConfig
from slam_core.utils.progress import Progress


def _resolve(cfg: MonoEMConfig, seq):
    from slam_core.slam.run_folder import resolve_prior

    spec, prior, generated = resolve_prior(cfg, seq)
    feats_spec = cfg.features if cfg.features != "auto" else ("labels" if generated else "none")
    features = None
    if feats_spec == "labels":
        from slam_core.features import LabelFeatures

        if not generated:
            raise BlendslamError("label features need a generated sequence (ground-truth classes)")
        features = LabelFeatures(seq.class_names, seed=cfg.seed)
    elif feats_spec == "dinov3":
        from slam_core.features import DINOv3Features

        features = DINOv3Features()
    elif feats_spec != "none":
        raise BlendslamError(f"unknown features {feats_spec!r} (labels, dinov3, none)")
    return spec, prior, feats_spec, features


def run_monoem(data, out, cfg: MonoEMConfig, baseline: str | None = None, progress: bool = True,
               evaluate: bool = True) -> dict:
    from slam_core.monoem.pipeline import MonoEMGS

    seq = open_sequence(data)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    spec, prior, feats_spec, features = _resolve(cfg, seq)
    n = len(seq) if not cfg.max_frames else min(cfg.max_frames, len(seq))
    if n < cfg.buffer_size + 1:
        raise BlendslamError(f"MonoEM-GS needs at least {cfg.buffer_size + 1} frames, the sequence has {n}")
    mode = baseline or "full"
    slam = MonoEMGS(cfg, seq.camera, prior, features if mode == "full" else None, mode=mode)
    bar = Progress(n, desc=f"monoem{'/' + baseline if baseline else ''}", enabled=progress)
    t_start = time.perf_counter()
    init_idx = [i * cfg.input_stride for i in range(cfg.buffer_size) if i * cfg.input_stride < n]
    slam.initialize([seq[i] for i in init_idx])
    bar.update(len(init_idx))
    for i in range(n):
        if i in init_idx:
            continue
        slam.step(seq[i])
        bar.update()
    slam.finalize()
    wall = time.perf_counter() - t_start
    if features is not None and slam.map.features is not None and hasattr(seq, "class_names"):
        # per-Gaussian classes by querying the scene's class names through the same text encoder
        import torch

        from slam_core.monoem.query import assign_classes

        ids = [c for c, nm in sorted(seq.class_names.items()) if nm not in ("void", "sky")]
        best, _ = assign_classes(slam.map.features.numpy(), features.text, [seq.class_names[c] for c in ids])
        slam.map.class_ids = torch.tensor(np.array(ids)[best], dtype=torch.int64)
    from slam_core.slam.run_folder import write_run

    summary = write_run(out, seq, slam.results, slam.map, cfg, {"resolved_prior": spec, "resolved_features": feats_spec,
                                                              "baseline": baseline, "data": str(data)},
                        slam.timings, wall)
    if evaluate and seq.has_groundtruth:
        from slam_core.metrics.evaluate import evaluate_run

        summary.update(evaluate_run(out, seq))
    return summary


def run_with_baselines(data, out, cfg: MonoEMConfig, baselines=("naive", "icp-append"), progress=True) -> dict:
    """The full system and each baseline into sub-folders of ``out``, evaluated side by side."""
    from dataclasses import replace

    out = Path(out)
    res = {"full": run_monoem(data, out, cfg, progress=progress)}
    for b in baselines:
        res[b] = run_monoem(data, out / "baselines" / b, replace(cfg), baseline=b, progress=progress)
    return res
