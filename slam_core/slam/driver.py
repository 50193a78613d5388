"""One driver for every SLAM system: the frame loop, progress, stage timings, the tracking log and
events, the variants (baselines, ablations) and the run folder.

A system is a class with the :class:`SLAMSystem` protocol plus a :class:`SystemSpec` that says how
to build it for a sequence. ``SYSTEMS`` names each spec by module path, so adding a system is one new
module and one line here; ``blendslam run KEY`` then works for it.
"""

from __future__ import annotations

import importlib
import resource
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Protocol

from slam_core.errors import BlendslamError
from slam_core.slam.results import FrameResult

#: key -> "module:attribute" of its SystemSpec (imported only when used)
SYSTEMS = {
    "monoem": "slam_core.monoem.run:SPEC",
    "s3po": "slam_core.s3po.run:SPEC",
}


class SLAMSystem(Protocol):
    results: list[FrameResult]   # one per processed frame, in order
    timings: dict[str, float]    # seconds per stage ("prior" is not counted as back-end time)
    events: list[dict]           # notable events (tracking failures, reverted steps), with their frame

    def initialize(self, frames: list) -> list[FrameResult]: ...

    def step(self, frame) -> FrameResult: ...

    def finalize(self): ...      # -> GaussianMap (the map the run folder gets)


@dataclass(frozen=True)
class Variant:
    """One configuration of a system in a side-by-side run."""
    name: str                    # the table's row ("MonoEM-GS", "naive", "w/o scale-alignment")
    tag: str = ""                # "" for the method itself, else e.g. "naive", "no-scale-alignment"
    subdir: str = ""             # "" = the run folder itself, else e.g. "baselines/naive"
    overrides: tuple = ()        # config overrides, as (key, value) pairs


@dataclass(frozen=True)
class SystemSpec:
    key: str
    title: str
    config: type
    #: (cfg, seq, prior, variant) -> (the system, extra config.json entries)
    build: Callable
    #: (cfg, n) -> frame indices the system initialises on (the others go through step())
    init_indices: Callable
    #: cfg -> the fewest frames a run needs
    min_frames: Callable
    #: (cfg, baselines, ablations) -> the variants to run, the method (as ``cfg`` configures it) first
    variants: Callable
    #: (system, seq, map) -> map: work on the finished map outside the timed loop (e.g. class labels)
    after: Callable | None = None
    #: system -> dict: the system's own figures for the run summary
    summary: Callable | None = None


def get_system(key: str) -> SystemSpec:
    if key not in SYSTEMS:
        raise BlendslamError(f"unknown SLAM system {key!r} ({', '.join(SYSTEMS)})")
    mod, attr = SYSTEMS[key].split(":")
    return getattr(importlib.import_module(mod), attr)


def run_system(key: str, data, out, cfg, variant: Variant | None = None, progress: bool = True,
               evaluate: bool = True) -> dict:
    """Run one variant of a system over a sequence into the run folder ``out``; returns its summary
    (frames, lost, gaussians, timings, and the evaluation where the sequence has ground truth)."""
    from slam_core.data import open_sequence
    from slam_core.slam.run_folder import resolve_prior, write_run
    from slam_core.utils.progress import Progress

    spec = get_system(key)
    variant = variant or spec.variants(cfg, (), ())[0]
    seq = open_sequence(data)
    prior_spec, prior, _ = resolve_prior(cfg, seq)
    n = len(seq) if not cfg.max_frames else min(cfg.max_frames, len(seq))
    if n < spec.min_frames(cfg):
        raise BlendslamError(f"{spec.title} needs at least {spec.min_frames(cfg)} frames, the sequence has {n}")
    slam, extra = spec.build(cfg, seq, prior, variant)
    bar = Progress(n, desc=f"{key}{'/' + variant.tag if variant.tag else ''}", enabled=progress)
    t_start = time.perf_counter()
    init = spec.init_indices(cfg, n)
    slam.initialize([seq[i] for i in init])
    bar.update(len(init))
    skip = set(init)
    for i in range(n):
        if i in skip:
            continue
        slam.step(seq[i])
        bar.update()
    gmap = slam.finalize()
    wall = time.perf_counter() - t_start
    if spec.after is not None:
        gmap = spec.after(slam, seq, gmap)
    summary = write_run(Path(out), seq, slam.results, gmap, cfg,
                        {"resolved_prior": prior_spec, **extra, "variant": variant.tag or "full", "data": str(data)},
                        slam.timings, wall, events=slam.events)
    summary["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: KiB
    summary["keyframes"] = sum(r.fused for r in slam.results)
    if spec.summary is not None:
        summary.update(spec.summary(slam))
    if evaluate and seq.has_groundtruth:
        from slam_core.metrics.evaluate import evaluate_run

        summary.update(evaluate_run(out, seq))
    return summary


def run_variants(key: str, data, out, cfg, baselines=(), ablations=(), progress: bool = True) -> dict:
    """The method into ``out`` and each baseline / ablation into its sub-folder (``baselines/NAME``,
    ``ablations/NAME``), each evaluated; returns {variant name: summary}."""
    spec = get_system(key)
    table = {}
    for v in spec.variants(cfg, tuple(baselines), tuple(ablations)):
        vcfg = replace(cfg, **dict(v.overrides))
        table[v.name] = run_system(key, data, Path(out) / v.subdir if v.subdir else Path(out), vcfg, v,
                                   progress=progress)
    return table
