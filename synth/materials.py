"""Material descriptions as plain data; ``synth.blender.materials`` turns them into node trees.

Colours are linear RGB in [0, 1]. ``mean_color`` is what ``scene_points.ply`` stores for a surface:
procedural textures are not evaluated per point, so a point carries its material's mean albedo.
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass

import numpy as np

#: kinds the Blender builder knows; each has a textured and a flat ("poor") version.
KINDS = ("wood", "fabric", "plaster", "tiles", "poster", "metal", "plastic", "glass", "asphalt",
         "brick", "concrete", "foliage", "paint", "bark", "grass", "marking", "screen", "paper")


@dataclass(frozen=True)
class MaterialSpec:
    kind: str
    color_a: tuple[float, float, float]
    color_b: tuple[float, float, float]
    scale: float = 4.0          # texture frequency, cycles per metre
    roughness: float = 0.6
    metallic: float = 0.0
    seed: float = 0.0           # offsets the procedural texture so two objects never look identical

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"unknown material kind {self.kind!r}")

    @property
    def mean_color(self) -> np.ndarray:
        return 0.5 * (np.asarray(self.color_a) + np.asarray(self.color_b))

    @property
    def key(self) -> str:
        """Identity of the material, used to share one Blender material between equal specs."""
        a = ",".join(f"{c:.4f}" for c in self.color_a)
        b = ",".join(f"{c:.4f}" for c in self.color_b)
        return f"{self.kind}|{a}|{b}|{self.scale:.3f}|{self.roughness:.2f}|{self.metallic:.2f}|{self.seed:.3f}"


def hsv(h: float, s: float, v: float) -> tuple[float, float, float]:
    """HSV in [0, 1] to linear RGB (the HSV is read as sRGB, then linearised)."""
    r, g, b = colorsys.hsv_to_rgb(h % 1.0, float(np.clip(s, 0, 1)), float(np.clip(v, 0, 1)))
    return tuple(float(srgb_to_linear(c)) for c in (r, g, b))


def srgb_to_linear(c):
    c = np.asarray(c, float)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(c):
    c = np.clip(np.asarray(c, float), 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * np.power(c, 1 / 2.4) - 0.055)


def _pair(rng, h, s, v, dh=0.03, ds=0.1, dv=0.25):
    a = hsv(h + rng.uniform(-dh, dh), s + rng.uniform(-ds, ds), v)
    b = hsv(h + rng.uniform(-dh, dh), s + rng.uniform(-ds, ds), v * (1 - dv))
    return a, b


def wood(rng) -> MaterialSpec:
    a, b = _pair(rng, rng.uniform(0.06, 0.1), rng.uniform(0.45, 0.7), rng.uniform(0.45, 0.8), dv=0.45)
    return MaterialSpec("wood", a, b, scale=rng.uniform(3, 8), roughness=0.45, seed=rng.uniform(0, 100))


def fabric(rng) -> MaterialSpec:
    a, b = _pair(rng, rng.random(), rng.uniform(0.2, 0.7), rng.uniform(0.35, 0.8), dh=0.05, dv=0.4)
    return MaterialSpec("fabric", a, b, scale=rng.uniform(20, 45), roughness=0.9, seed=rng.uniform(0, 100))


def plaster(rng) -> MaterialSpec:
    a, b = _pair(rng, rng.random(), rng.uniform(0.05, 0.3), rng.uniform(0.7, 0.92), dv=0.2)
    return MaterialSpec("plaster", a, b, scale=rng.uniform(2, 5), roughness=0.85, seed=rng.uniform(0, 100))


def tiles(rng) -> MaterialSpec:
    a, b = _pair(rng, rng.random(), rng.uniform(0.05, 0.4), rng.uniform(0.55, 0.9), dv=0.5)
    return MaterialSpec("tiles", a, b, scale=rng.uniform(2.5, 4), roughness=0.3, seed=rng.uniform(0, 100))


def poster(rng) -> MaterialSpec:
    a = hsv(rng.random(), rng.uniform(0.6, 1.0), rng.uniform(0.7, 1.0))
    b = hsv(rng.random(), rng.uniform(0.6, 1.0), rng.uniform(0.3, 0.7))
    return MaterialSpec("poster", a, b, scale=rng.uniform(3, 9), roughness=0.5, seed=rng.uniform(0, 100))


def simple(kind: str, rng, h, s, v, scale=6.0, roughness=0.5, metallic=0.0, dv=0.3) -> MaterialSpec:
    a, b = _pair(rng, h, s, v, dv=dv)
    return MaterialSpec(kind, a, b, scale=scale, roughness=roughness, metallic=metallic, seed=rng.uniform(0, 100))
