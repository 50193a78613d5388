"""Open-set queries on a run's map: text -> per-Gaussian cosine scores, or a best-class assignment."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from slam_core.errors import BlendslamError, FormatError
from slam_core.gaussians import GaussianMap
from slam_core.io.run_files import read_run_config


def text_encoder_for(run: Path):
    cfg_p = Path(run) / "config.json"
    feats = read_run_config(run).get("resolved_features")
    if feats is not None and not isinstance(feats, str):
        raise FormatError(f"{cfg_p}: resolved_features must be a string, got {feats!r}")
    if feats == "labels":
        from slam_core.features import MiniLMTextEncoder

        return MiniLMTextEncoder()
    if feats in (None, "none"):
        raise BlendslamError(f"{run}: the map was built without features; rerun with --features labels|dinov3")
    raise BlendslamError(f"{run}: text queries on '{feats}' features need dino.txt (see docs/features.md)")


def load_features(run: Path) -> tuple[GaussianMap, np.ndarray]:
    p = Path(run) / "map.ply"
    if not p.is_file():
        raise BlendslamError(f"{run}: no map.ply (not a run folder)")
    gm = GaussianMap.load_ply(p)
    if gm.features is None:
        raise BlendslamError(f"{run}: the map has no per-Gaussian features")
    return gm, gm.features.numpy()


def score(features: np.ndarray, query_vecs: np.ndarray) -> np.ndarray:
    from slam_core.features import cosine_scores

    return cosine_scores(features, query_vecs)


def assign_classes(features: np.ndarray, encoder, names: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Best class per Gaussian: (index into names [N], its cosine [N])."""
    s = score(features, encoder.encode([n.replace("_", " ") for n in names]))
    return s.argmax(1), s.max(1)
