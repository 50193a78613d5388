"""Typed configuration: a base shared by MonoEM-GS and S3PO-GS; each system extends it."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields
from pathlib import Path

from slam_core.errors import BlendslamError


class ConfigError(BlendslamError):
    pass


@dataclass
class SLAMConfig:
    prior: str = "auto"            # auto: simulated:<profile> on generated sequences, sensor on RGB-D data
    prior_profile: str = "mapanything"
    features: str = "auto"         # auto: labels on generated sequences, none elsewhere
    seed: int = 0
    max_frames: int = 0            # 0: the whole sequence
    point_stride: int = 4          # use every n-th pixel of a prediction
    min_conf: float = 0.3          # prediction pixels below this confidence are dropped
    max_depth: float = 0.0         # 0: no limit

    def to_dict(self) -> dict:
        return asdict(self)

    def save(self, path) -> None:
        Path(path).write_text(json.dumps({"system": type(self).__name__, **self.to_dict()}, indent=2) + "\n")

    @classmethod
    def from_overrides(cls, overrides: dict | None = None):
        names = {f.name for f in fields(cls)}
        bad = sorted(set(overrides or {}) - names)
        if bad:
            raise ConfigError(f"unknown {cls.__name__} option(s): {', '.join(bad)}")
        return cls(**(overrides or {}))
