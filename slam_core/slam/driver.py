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


def make_config(key: str, prior: str | None = "auto", features: str | None = "auto", max_frames: int | None = 0,
                seed: int | None = 0, sets: dict | None = None, base: dict | None = None):
    """The system's config (``blendslam run`` and ``blendslam bench`` alike): ``base`` (the options
    of a config file), then the run's settings that are not None, then the ``--set`` overrides;
    S3PO-GS has no features unless asked."""
    spec = get_system(key)
    given = {k: v for k, v in (("prior", prior), ("features", features), ("max_frames", max_frames), ("seed", seed))
             if v is not None}
    merged = {**(base or {}), **given, **(sets or {})}
    if key == "s3po" and merged.get("features", "auto") == "auto":
        merged["features"] = "none"
    return spec.config.from_overrides(merged)


#: a variant's in-progress state (the system object and the RNG states), for --resume
CHECKPOINT_NAME = ".checkpoint.pt"


def _rng_states() -> dict:
    import random

    import numpy as np
    import torch

    return {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}


def _set_rng_states(st: dict) -> None:
    import random

    import numpy as np
    import torch

    torch.set_rng_state(st["torch"])
    np.random.set_state(st["numpy"])
    random.setstate(st["python"])


def _save_checkpoint(path: Path, slam, done: int, wall: float, fingerprint: dict) -> None:
    import torch

    from slam_core.io.atomic import write_atomic

    from slam_core.io.outdir import FolderError, write_failure_line

    state = {"fingerprint": fingerprint, "done": done, "wall_s": wall, "slam": slam, "rng": _rng_states()}
    try:
        write_atomic(path, lambda p: torch.save(state, p))
    except (RuntimeError, OSError) as e:
        raise FolderError(write_failure_line(path, e)) from None


def _load_checkpoint(path: Path, fingerprint: dict):
    """The checkpoint at ``path`` when it was made by this very configuration, else None."""
    import torch

    if not path.is_file():
        return None
    try:
        state = torch.load(path, weights_only=False)
    except Exception:  # a torn or foreign file is not a checkpoint: the variant restarts
        return None
    if not isinstance(state, dict) or state.get("fingerprint") != fingerprint:
        return None
    return state


def _code_version() -> str:
    """SHA-256 of slam_core's Python sources and the rasterizer's C++: a checkpoint is a pickle of live
    objects, so one made by other code is never resumed (the variant restarts instead)."""
    return source_hash(Path(__file__).resolve().parents[1], ("*.py", "*.cpp"))


def source_hash(root: Path, patterns=("*.py",)) -> str:
    """SHA-256 over the paths and bytes of the files below ``root`` matching ``patterns``."""
    import hashlib

    h = hashlib.sha256()
    for p in sorted(p for pat in patterns for p in Path(root).rglob(pat)):
        h.update(str(p.relative_to(root)).encode())
        h.update(p.read_bytes())
    return h.hexdigest()


def _fingerprint(key: str, cfg, variant: Variant, data) -> dict:
    return {"system": key, "config": cfg.to_dict(), "variant": variant.tag, "data": str(Path(data).resolve()),
            "code": _code_version()}


LIVE_NAME = "live"


def write_live(folder: Path, key: str, seq, slam, cfg, data, frames_done: int) -> bool:
    """A snapshot of the running system for a live view (the add-on refreshes the viewport from it):
    ``folder`` is a small run folder (map.ply, trajectory.txt, keyframes.txt, config.json, a complete
    marker) of the frames so far, every file renamed into place, the marker last. False when the system
    cannot show its map mid-run."""
    import json

    import numpy as np

    from slam_core.io.atomic import write_atomic, write_text_atomic
    from slam_core.io.outdir import mark
    from slam_core.io.tum import write_tum
    from slam_core.slam.run_folder import save_map

    current = getattr(slam, "current_map", None)
    if current is None or not slam.results:
        return False
    folder.mkdir(exist_ok=True)
    res = sorted(slam.results, key=lambda r: r.index)
    stamps = seq.timestamps()
    save_map(current(), folder / "map.ply")
    write_atomic(folder / "trajectory.txt",
                 lambda p: write_tum(p, stamps[[r.index for r in res]], np.stack([r.T_world_cam for r in res])))
    write_text_atomic(folder / "keyframes.txt", "".join(f"{r.index}\n" for r in res if r.fused))
    write_text_atomic(folder / "config.json", json.dumps({"system": type(cfg).__name__, "data": str(data),
                                                          "live": True, "frames_done": frames_done}) + "\n")
    mark(folder, "run", "complete", system=key, live=True, frames=frames_done)
    return True


def run_system(key: str, data, out, cfg, variant: Variant | None = None, progress: bool = True,
               evaluate: bool = True, force: bool = False, resume: bool = False, checkpoint_every: int = 0) -> dict:
    """Run one variant of a system over a sequence into the run folder ``out`` (locked, marked complete
    when finished: slam_core.io.outdir); returns its summary (frames, lost, gaussians, timings, and the
    evaluation where the sequence has ground truth)."""
    from slam_core.io.outdir import OutputFolder

    spec = get_system(key)
    variant = variant or spec.variants(cfg, (), ())[0]
    with OutputFolder(out, "run", force=force, resume=resume, info={"system": key}) as od:
        prev = od.previous or {}
        if od.resuming and prev.get("state") == "complete" and "summary" in prev:
            od.complete(summary=prev["summary"])
            return prev["summary"]
        summary = _run_variant(key, data, Path(out), cfg, variant, progress, evaluate, od, checkpoint_every)
        od.complete(summary=_jsonable(summary))
    return summary


def _jsonable(summary: dict) -> dict:
    import json

    return json.loads(json.dumps({k: v for k, v in summary.items() if k != "plots"}, default=float))


def _run_variant(key: str, data, out: Path, cfg, variant: Variant, progress: bool, evaluate: bool, od,
                 checkpoint_every: int, live_every: int = 0) -> dict:
    """The frame loop of one variant into ``out`` (a folder ``od`` holds locked). Every
    ``checkpoint_every`` frames the system's whole state goes to ``.checkpoint.pt``; a resumed run
    picks up there and gives the same bytes as an uninterrupted one (docs/run-format.md). Every
    ``live_every`` frames a snapshot goes to ``out/live`` (:func:`write_live`), removed at the end."""
    from slam_core.data import open_sequence
    from slam_core.slam.run_folder import resolve_prior, write_run
    from slam_core.utils.progress import Progress
    from slam_core.utils.threads import serial_blas

    spec = get_system(key)
    seq = open_sequence(data)
    prior_spec, prior, _ = resolve_prior(cfg, seq)
    frame = seq.__getitem__
    if cfg.mask == "oracle":  # the moving objects' pixels withheld (slam_core.slam.masking)
        from slam_core.slam.masking import MaskedPrior, check_maskable, oracle_frame

        check_maskable(seq, cfg.mask)
        prior, frame = MaskedPrior(prior), (lambda i: oracle_frame(seq[i]))
    n = len(seq) if not cfg.max_frames else min(cfg.max_frames, len(seq))
    if n < spec.min_frames(cfg):
        raise BlendslamError(f"{spec.title} needs at least {spec.min_frames(cfg)} frames, the sequence has {n}")
    init = spec.init_indices(cfg, n)
    order = list(init) + [i for i in range(n) if i not in set(init)]  # the order frames are consumed in
    ck_path, fp = out / CHECKPOINT_NAME, _fingerprint(key, cfg, variant, data)
    state = _load_checkpoint(ck_path, fp) if od.resuming else None
    bar = Progress(n, desc=f"{key}{'/' + variant.tag if variant.tag else ''}", enabled=progress,
                   initial=state["done"] if state else 0)
    reset_peak_rss()  # each variant's own peak (the variants of a run share one process)
    t_start = time.perf_counter()
    with serial_blas():  # the loop's NumPy BLAS calls are small: its thread pool only contends (utils.threads)
        if state is not None:
            slam, done, wall_before = state["slam"], state["done"], state["wall_s"]
            _set_rng_states(state["rng"])
            _, extra = spec.build(cfg, seq, prior, variant)  # the extra config.json entries only
        else:
            slam, extra = spec.build(cfg, seq, prior, variant)
            slam.initialize([frame(i) for i in init])
            bar.update(len(init))
            done, wall_before = len(init), 0.0
        for k in range(done, n):
            slam.step(frame(order[k]))
            bar.update()
            if checkpoint_every > 0 and (k + 1) % checkpoint_every == 0 and k + 1 < n:
                _save_checkpoint(ck_path, slam, k + 1, wall_before + time.perf_counter() - t_start, fp)
                od.keep_on_failure = True
            if live_every > 0 and (k + 1) % live_every == 0 and k + 1 < n:
                write_live(out / LIVE_NAME, key, seq, slam, cfg, data, k + 1)
        gmap = slam.finalize()
    wall = wall_before + time.perf_counter() - t_start
    if spec.after is not None:
        gmap = spec.after(slam, seq, gmap)
    summary = write_run(out, seq, slam.results, gmap, cfg,
                        {"resolved_prior": prior_spec, **extra, "variant": variant.tag or "full", "data": str(data),
                         "sequence": sequence_fingerprint(seq)},
                        slam.timings, wall, events=slam.events)
    summary["peak_rss_mb"] = peak_rss_mb()
    summary["keyframes"] = sum(r.fused for r in slam.results)
    if spec.summary is not None:
        summary.update(spec.summary(slam))
    if evaluate and seq.has_groundtruth:
        from slam_core.metrics.evaluate import evaluate_run

        summary.update(evaluate_run(out, seq, check_complete=False))
    ck_path.unlink(missing_ok=True)
    if (out / LIVE_NAME).exists():  # the finished run replaces its live snapshot
        import shutil

        shutil.rmtree(out / LIVE_NAME, ignore_errors=True)
    return summary


def reset_peak_rss() -> bool:
    """Reset this process's peak resident set (Linux >= 4.0: ``5 > /proc/self/clear_refs``), so that
    :func:`peak_rss_mb` is the peak from here on; False where the system does not allow it."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def peak_rss_mb() -> float:
    """The peak resident set since the last :func:`reset_peak_rss` (VmHWM), else the process's lifetime peak."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024  # kB
    except (OSError, ValueError, IndexError):
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: KiB


def sequence_fingerprint(seq) -> dict:
    """What identifies the sequence a run was made on (``eval`` refuses another one)."""
    t = seq.timestamps()
    meta = getattr(seq, "meta", None) or {}
    fp = {"frames": len(seq), "t_first": float(t[0]) if len(t) else None, "t_last": float(t[-1]) if len(t) else None}
    if meta.get("params"):
        fp["params"] = meta["params"]
    return fp


def run_variants(key: str, data, out, cfg, baselines=(), ablations=(), progress: bool = True, force: bool = False,
                 resume: bool = False, checkpoint_every: int = 0, live_every: int = 0) -> dict:
    """The method into ``out`` and each baseline / ablation into its sub-folder (``baselines/NAME``,
    ``ablations/NAME``), each evaluated; returns {variant name: summary}. ``out`` is locked for the
    whole run and marked complete after the last variant; each variant's folder gets its own marker, and
    ``resume`` keeps the variants already finished with this configuration (and a variant's checkpoint)."""
    from slam_core.io.outdir import OutputFolder, mark, read_state

    spec = get_system(key)
    variants = spec.variants(cfg, tuple(baselines), tuple(ablations))
    out = Path(out)
    table = {}
    plan = {v.name: {"subdir": v.subdir, "config": _jsonable(replace(cfg, **dict(v.overrides)).to_dict())}
            for v in variants}
    with OutputFolder(out, "run", force=force, resume=resume, info={"system": key, "data": str(data)}) as od:
        prev = (od.previous or {}).get("variants", {}) if od.resuming else {}
        if od.resuming and (od.previous or {}).get("system") not in (None, key):
            raise BlendslamError(f"{out}: holds an interrupted {od.previous.get('system')} run; use --force")
        changed = sorted(name for name, p in prev.items() if name in plan and p.get("config") != plan[name]["config"])
        if od.resuming and (changed or (od.previous or {}).get("data") not in (None, str(data))):
            raise BlendslamError(f"{out}: holds an interrupted run of another configuration or sequence "
                                 f"({', '.join(changed) or 'data'}); add --force to replace it")
        status = {name: dict(p, state="pending") for name, p in plan.items()}
        for v in variants:
            vcfg = replace(cfg, **dict(v.overrides))
            vout = out / v.subdir if v.subdir else out
            old = prev.get(v.name, {})
            if (old.get("state") == "complete" and old.get("config") == plan[v.name]["config"]
                    and (v.subdir == "" or (read_state(vout) or {}).get("state") == "complete")):
                table[v.name] = old["summary"]
                status[v.name] = old
                continue
            if v.subdir:
                if vout.exists() and not od.resuming:
                    import shutil

                    shutil.rmtree(vout)
                vout.mkdir(parents=True, exist_ok=True)
                mark(vout, "run", "writing", system=key)
            od.progress(variants=status)
            summary = _run_variant(key, data, vout, vcfg, v, progress, True, od, checkpoint_every,
                                   live_every if not v.subdir else 0)  # the live view shows the method
            table[v.name] = summary
            status[v.name] = dict(plan[v.name], state="complete", summary=_jsonable(summary))
            od.keep_on_failure = True
            if v.subdir:
                mark(vout, "run", "complete", system=key, summary=status[v.name]["summary"])
        od.complete(variants=status)
    return table
