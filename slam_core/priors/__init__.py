"""Geometry priors. ``make_prior("simulated:mapanything")``, ``"sensor"``, ``"precomputed:DIR"``,
``"mapanything[:CKPT]"``, ``"mast3r[:CKPT]"``, ``"dust3r[:CKPT]"``."""

from __future__ import annotations

from slam_core.priors.base import GeometryPrior, Matches, PriorBatch, PriorError, PriorFrame


def make_prior(spec: str, seed: int = 0) -> GeometryPrior:
    name, _, arg = spec.partition(":")
    if name == "simulated":
        from slam_core.priors.simulated import SimulatedPrior

        return SimulatedPrior(arg or "mapanything", seed=seed)
    if name == "sensor":
        from slam_core.priors.sensor import SensorPrior

        return SensorPrior()
    if name == "precomputed":
        from slam_core.priors.precomputed import PrecomputedPrior

        if not arg:
            raise PriorError("precomputed prior needs a folder: precomputed:DIR")
        return PrecomputedPrior(arg)
    if name in ("mapanything", "mast3r", "dust3r"):
        from slam_core.priors import adapters

        return adapters.make(name, arg or None)
    raise PriorError(f"unknown prior {spec!r} (simulated:PROFILE, sensor, precomputed:DIR, mapanything, mast3r, dust3r)")


__all__ = ["GeometryPrior", "Matches", "PriorBatch", "PriorError", "PriorFrame", "make_prior"]
