"""MonoEM-GS as a system of the one driver (``slam_core.slam.driver``): how it is built for a sequence,
its variants (the method, the ``naive`` and ``icp-append`` baselines) and its map's class labels."""

from __future__ import annotations

import numpy as np

from slam_core.errors import BlendslamError
from slam_core.monoem.config import BASELINES, MonoEMConfig
from slam_core.slam.driver import SystemSpec, Variant, run_system


def _features(cfg: MonoEMConfig, seq):
    """(resolved name, feature extractor or None): labels on generated sequences, none elsewhere."""
    from slam_core.data.blendslam_format import BlendslamSequence

    generated = isinstance(seq, BlendslamSequence)
    feats_spec = cfg.features if cfg.features != "auto" else ("labels" if generated else "none")
    if cfg.features == "auto" and feats_spec == "labels":
        from slam_core.features import QUERY_EXTRA, text_encoder_available

        if not text_encoder_available():  # a base install: the run goes on without text features, and says so
            import sys

            print(f"note: features auto -> none ({QUERY_EXTRA})", file=sys.stderr)
            feats_spec = "none"
    if feats_spec == "labels":
        from slam_core.features import LabelFeatures

        if not generated:
            raise BlendslamError("label features need a generated sequence (ground-truth classes)")
        return feats_spec, LabelFeatures(seq.class_names, seed=cfg.seed)
    if feats_spec == "dinov3":
        from slam_core.features import DINOv3Features

        return feats_spec, DINOv3Features()
    if feats_spec != "none":
        raise BlendslamError(f"unknown features {feats_spec!r} (labels, dinov3, none)")
    return feats_spec, None


def _build(cfg: MonoEMConfig, seq, prior, variant: Variant):
    from slam_core.monoem.pipeline import MonoEMGS

    feats_spec, features = _features(cfg, seq)
    mode = variant.tag or "full"
    slam = MonoEMGS(cfg, seq.camera, prior, features if mode == "full" else None, mode=mode)
    return slam, {"resolved_features": feats_spec, "baseline": variant.tag or None}


def _class_labels(slam, seq, gmap):
    """Per-Gaussian classes: the scene's class names queried through the features' own text encoder."""
    if slam.features is None or gmap.features is None or not hasattr(seq, "class_names"):
        return gmap
    import torch

    from slam_core.monoem.query import assign_classes

    ids = [c for c, nm in sorted(seq.class_names.items()) if nm not in ("void", "sky")]
    best, _ = assign_classes(gmap.features.numpy(), slam.features.text, [seq.class_names[c] for c in ids])
    gmap.class_ids = torch.tensor(np.array(ids)[best], dtype=torch.int64)
    return gmap


def _variants(cfg, baselines, ablations) -> list[Variant]:
    if ablations:
        raise BlendslamError("--ablate is for s3po; MonoEM-GS compares against --baseline naive / icp-append")
    bad = [b for b in baselines if b not in BASELINES]
    if bad:
        raise BlendslamError(f"unknown MonoEM-GS baseline(s) {', '.join(bad)} ({', '.join(BASELINES)})")
    return [Variant("MonoEM-GS")] + [Variant(b, tag=b, subdir=f"baselines/{b}") for b in baselines]


SPEC = SystemSpec(
    key="monoem", title="MonoEM-GS", config=MonoEMConfig, build=_build,
    init_indices=lambda cfg, n: [i * cfg.input_stride for i in range(cfg.buffer_size) if i * cfg.input_stride < n],
    min_frames=lambda cfg: cfg.buffer_size + 1, variants=_variants, after=_class_labels,
    summary=lambda slam: {"init_register_failures": sum(e["event"] == "init-register-failed" for e in slam.events),
                          **slam.refinement})


def run_monoem(data, out, cfg: MonoEMConfig, baseline: str | None = None, progress: bool = True,
               evaluate: bool = True, **folder) -> dict:
    """MonoEM-GS (or one baseline) over a sequence into the run folder ``out``; ``folder``: ``force`` /
    ``resume`` / ``checkpoint_every`` (slam_core.io.outdir)."""
    variant = next(v for v in _variants(cfg, (baseline,) if baseline else (), ()) if v.tag == (baseline or ""))
    return run_system("monoem", data, out, cfg, variant, progress=progress, evaluate=evaluate, **folder)
