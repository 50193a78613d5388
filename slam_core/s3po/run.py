"""S3PO-GS as a system of the one driver (``slam_core.slam.driver``): how it is built, its variants
(the method, each ablation, the naive baseline) and its own summary figures."""

from __future__ import annotations

from slam_core.errors import BlendslamError
from slam_core.s3po.config import BASELINES, S3POConfig
from slam_core.slam.driver import SystemSpec, Variant, run_system, run_variants as _run_variants


def _build(cfg: S3POConfig, seq, prior, variant: Variant):
    from slam_core.s3po.pipeline import S3POGS

    if cfg.features not in ("none", "auto"):
        raise BlendslamError("S3PO-GS carries no per-Gaussian features (use --features none)")
    return S3POGS(cfg, seq.camera, prior), {"resolved_features": "none"}


def _tag(cfg: S3POConfig) -> str:
    return cfg.baseline or ("-".join("no-" + a for a in cfg.ablate) if cfg.ablate else "")


def _variants(cfg, baselines, ablations) -> list[Variant]:
    bad = [b for b in baselines if b not in BASELINES]
    if bad:
        raise BlendslamError("s3po has one baseline: --baseline naive (MonoGS with the prior's unaligned pointmaps)")
    out = [Variant("S3PO-GS", tag=_tag(cfg))]
    out += [Variant(f"w/o {a}", tag=f"no-{a}", subdir=f"ablations/{a}", overrides=(("ablate", (a,)),)) for a in ablations]
    out += [Variant(b, tag=b, subdir=f"baselines/{b}", overrides=(("baseline", b),)) for b in baselines]
    return out


SPEC = SystemSpec(
    key="s3po", title="S3PO-GS", config=S3POConfig, build=_build, init_indices=lambda cfg, n: [0],
    min_frames=lambda cfg: 2, variants=_variants,
    summary=lambda slam: {"tracking_failures": sum(e["event"] == "pnp-failed" for e in slam.events)})


def run_s3po(data, out, cfg: S3POConfig, progress: bool = True, evaluate: bool = True, **folder) -> dict:
    """S3PO-GS as ``cfg`` configures it (ablations and the baseline included) into ``out``; ``folder``:
    ``force`` / ``resume`` / ``checkpoint_every`` (slam_core.io.outdir)."""
    return run_system("s3po", data, out, cfg, progress=progress, evaluate=evaluate, **folder)


def run_variants(data, out, cfg: S3POConfig, ablations=(), baseline=False, progress=True) -> dict:
    """The full system into ``out``, ablations into ``out/ablations/<name>``, the baseline into
    ``out/baselines/naive``; every one evaluated."""
    return _run_variants("s3po", data, out, cfg, baselines=("naive",) if baseline else (), ablations=ablations,
                         progress=progress)
