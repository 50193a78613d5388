"""``blendslam run s3po``: run S3PO-GS (or an ablation / the naive baseline) into a run folder."""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

from slam_core.data import open_sequence
from slam_core.errors import BlendslamError
from slam_core.s3po.config import S3POConfig
from slam_core.utils.progress import Progress


def run_s3po(data, out, cfg: S3POConfig, progress: bool = True, evaluate: bool = True) -> dict:
    from slam_core.s3po.pipeline import S3POGS
    from slam_core.slam.run_folder import resolve_prior, write_run

    seq = open_sequence(data)
    spec, prior, _ = resolve_prior(cfg, seq)
    if cfg.features not in ("none", "auto"):
        raise BlendslamError("S3PO-GS carries no per-Gaussian features (use --features none)")
    n = len(seq) if not cfg.max_frames else min(cfg.max_frames, len(seq))
    if n < 2:
        raise BlendslamError(f"S3PO-GS needs at least 2 frames, the sequence has {n}")
    name = cfg.baseline or ("-".join("no-" + a for a in cfg.ablate) if cfg.ablate else "")
    slam = S3POGS(cfg, seq.camera, prior)
    bar = Progress(n, desc=f"s3po{'/' + name if name else ''}", enabled=progress)
    t_start = time.perf_counter()
    slam.run_first(seq[0])
    bar.update()
    for i in range(1, n):
        slam.step(seq[i])
        bar.update()
    slam.finalize()
    wall = time.perf_counter() - t_start
    summary = write_run(Path(out), seq, slam.results, slam.model.to_map(), cfg,
                        {"resolved_prior": spec, "resolved_features": "none", "variant": name or "full",
                         "data": str(data)}, slam.timings, wall, events=slam.events)
    import resource

    summary["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: KiB
    summary["keyframes"] = len(slam.keyframes)
    summary["tracking_failures"] = sum(e["event"] == "pnp-failed" for e in slam.events)
    if evaluate and seq.has_groundtruth:
        from slam_core.metrics.evaluate import evaluate_run

        summary.update(evaluate_run(out, seq))
    return summary


def variants(ablations=(), baseline: bool = False) -> list[tuple[str, dict]]:
    """(name, config overrides) for the full system, each ablation and the naive baseline."""
    out = [("S3PO-GS", {})]
    out += [(f"w/o {a}", {"ablate": (a,)}) for a in ablations]
    if baseline:
        out.append(("naive", {"baseline": "naive"}))
    return out


def run_variants(data, out, cfg: S3POConfig, ablations=(), baseline=False, progress=True) -> dict:
    """The full system into ``out``, ablations into ``out/ablations/<name>``, the baseline into
    ``out/baselines/naive``; every one evaluated."""
    out = Path(out)
    table = {}
    for name, over in variants(ablations, baseline):
        sub = out if not over else out / ("baselines" if "baseline" in over else "ablations") / (
            over.get("baseline") or over["ablate"][0])
        table[name] = run_s3po(data, sub, replace(cfg, **over), progress=progress)
    return table
