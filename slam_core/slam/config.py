"""Typed configuration: a base shared by MonoEM-GS and S3PO-GS; each system extends it."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import ClassVar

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

    # Value rules, checked in __post_init__ (each subclass adds its own): every number is finite and
    # >= 0; POSITIVE ones > 0 (ints >= 1); UNIT ones in [0, 1]; CHOICES name the allowed strings.
    POSITIVE: ClassVar[tuple] = ("point_stride",)
    UNIT: ClassVar[tuple] = ("min_conf",)
    CHOICES: ClassVar[dict] = {}

    def __post_init__(self):
        self._check_types()

    def _check_types(self) -> None:
        """Type-check (with the one lossless coercion int -> float) and range-check every field; a
        wrong value is a one-line ConfigError naming the option, what it got and what it takes."""
        name = type(self).__name__
        positive = {n for c in type(self).__mro__ for n in getattr(c, "POSITIVE", ())}
        unit = {n for c in type(self).__mro__ for n in getattr(c, "UNIT", ())}
        choices = {k: v for c in reversed(type(self).__mro__) for k, v in getattr(c, "CHOICES", {}).items()}
        for f in fields(self):
            v, kind = getattr(self, f.name), str(f.type)
            where = f"{name} option {f.name}"
            if kind == "bool":
                if not isinstance(v, bool):
                    raise ConfigError(f"{where} takes true or false, got {v!r}")
            elif kind == "int":
                if isinstance(v, bool) or not isinstance(v, int):
                    raise ConfigError(f"{where} takes a whole number, got {v!r}")
            elif kind == "float":
                if isinstance(v, bool) or not isinstance(v, (int, float)):
                    raise ConfigError(f"{where} takes a number, got {v!r}")
                v = float(v)
                setattr(self, f.name, v)
            elif kind == "str":
                if not isinstance(v, str):
                    raise ConfigError(f"{where} takes a string, got {v!r}")
                if f.name in choices and v not in choices[f.name]:
                    raise ConfigError(f"{where} takes one of {', '.join(choices[f.name])}, got {v!r}")
                continue
            elif kind == "tuple":
                if isinstance(v, list):
                    v = tuple(v)
                    setattr(self, f.name, v)
                if not isinstance(v, tuple):
                    raise ConfigError(f"{where} takes a list, got {v!r}")
                continue
            else:
                continue
            if not math.isfinite(v) or v < 0:
                raise ConfigError(f"{where} must be a finite number >= 0, got {v!r}")
            if f.name in positive and v <= 0:
                raise ConfigError(f"{where} must be > 0, got {v!r}")
            if f.name in unit and v > 1:
                raise ConfigError(f"{where} must lie in [0, 1], got {v!r}")

    def params(self, cls):
        """The narrow parameter object ``cls`` (a dataclass whose fields are some of this config's),
        filled from this config: an algorithm function takes only what it reads."""
        return cls(**{f.name: getattr(self, f.name) for f in fields(cls)})

    def to_dict(self) -> dict:
        return asdict(self)

    def save(self, path) -> None:
        Path(path).write_text(json.dumps({"system": type(self).__name__, **self.to_dict()}, indent=2) + "\n")

    @classmethod
    def from_overrides(cls, overrides: dict | None = None):
        names = {f.name for f in fields(cls)}
        bad = sorted(set(overrides or {}) - names)
        if bad:
            import difflib

            near = difflib.get_close_matches(bad[0], sorted(names), n=1)
            hint = f"did you mean {near[0]}? " if near else ""
            raise ConfigError(f"unknown {cls.__name__} option(s): {', '.join(bad)} ({hint}valid: "
                              f"{', '.join(f.name for f in fields(cls))})")
        return cls(**(overrides or {}))
