"""Pinhole camera in the OpenCV convention: pixel (u, v) with (0, 0) the CENTRE of the top-left pixel."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from slam_core.errors import FormatError


@dataclass(frozen=True)
class PinholeCamera:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self):
        vals = (self.fx, self.fy, self.cx, self.cy)
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in vals):
            raise FormatError(f"intrinsics must be finite numbers, got {vals}")
        if self.width <= 0 or self.height <= 0:
            raise FormatError(f"image size must be positive, got {self.width}x{self.height}")
        if self.fx <= 0 or self.fy <= 0:
            raise FormatError(f"focal lengths must be positive, got fx={self.fx} fy={self.fy}")
        if not (-0.5 <= self.cx <= self.width - 0.5 and -0.5 <= self.cy <= self.height - 0.5):
            raise FormatError(
                f"principal point ({self.cx}, {self.cy}) lies outside the {self.width}x{self.height} image"
            )

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict, source: str = "intrinsics") -> "PinholeCamera":
        if not isinstance(d, dict):
            raise FormatError(f"{source}: expected an object with width, height, fx, fy, cx, cy")
        try:
            for k in ("width", "height", "fx", "fy", "cx", "cy"):
                v = d[k]
                if isinstance(v, bool) or not isinstance(v, (int, float)):
                    raise FormatError(f"{source}: {k} must be a number, got {v!r}")
                if k in ("width", "height") and not (math.isfinite(v) and v == int(v)):
                    raise FormatError(f"{source}: {k} must be a whole number of pixels, got {v!r}")
            return cls(int(d["width"]), int(d["height"]), float(d["fx"]), float(d["fy"]),
                       float(d["cx"]), float(d["cy"]))
        except FormatError as e:
            if str(e).startswith(source):
                raise
            raise FormatError(f"{source}: {e}") from None
        except KeyError as e:
            raise FormatError(f"{source}: missing key {e.args[0]!r}") from None
        except (TypeError, ValueError) as e:
            raise FormatError(f"{source}: bad value ({e})") from None

    def resized(self, width: int, height: int) -> "PinholeCamera":
        """The camera of the image resized to ``width`` x ``height`` (pixel-centre exact: the edge of
        the image, at -0.5 and W - 0.5, maps to the new edges)."""
        sx, sy = width / self.width, height / self.height
        return PinholeCamera(int(width), int(height), self.fx * sx, self.fy * sy,
                             (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5)

    def cropped(self, x0: int, y0: int, width: int, height: int) -> "PinholeCamera":
        """The camera of the crop whose top-left pixel is (x0, y0) of this image."""
        if x0 < 0 or y0 < 0 or x0 + width > self.width or y0 + height > self.height:
            raise FormatError(f"crop {width}x{height}+{x0}+{y0} is outside the {self.width}x{self.height} image")
        return PinholeCamera(int(width), int(height), self.fx, self.fy, self.cx - x0, self.cy - y0)

    def pixel_grid(self) -> tuple[np.ndarray, np.ndarray]:
        """u, v of every pixel centre, each [H, W]."""
        return np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))

    def unproject(self, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Pixels [..., 2] at planar depth z [...] -> camera-frame points [..., 3] (the inverse of
        :meth:`project`; the dtype of ``uv`` and ``z`` is kept)."""
        uv = np.asarray(uv)
        return np.stack([(uv[..., 0] - self.cx) / self.fx * z, (uv[..., 1] - self.cy) / self.fy * z, z], axis=-1)

    def backproject_depth(self, depth: np.ndarray, dtype=np.float64) -> np.ndarray:
        """Planar depth z [H, W] -> camera-frame points [H, W, 3] (z = depth; invalid pixels give 0),
        computed in float64 and stored as ``dtype`` (the values :meth:`unproject` gives at the pixel
        centres, from one ray coordinate per column and per row)."""
        z = np.asarray(depth, dtype=np.float64)
        out = np.empty(z.shape + (3,), dtype)
        np.multiply((np.arange(self.width, dtype=np.float64) - self.cx) / self.fx, z, out=out[..., 0])
        np.multiply(((np.arange(self.height, dtype=np.float64) - self.cy) / self.fy)[:, None], z, out=out[..., 1])
        out[..., 2] = z
        return out

    def project(self, p_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Camera-frame points [..., 3] -> pixels [..., 2] and depth z [...] (no visibility test)."""
        p = np.asarray(p_cam, dtype=np.float64)
        z = p[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.stack([self.fx * p[..., 0] / z + self.cx, self.fy * p[..., 1] / z + self.cy], axis=-1)
        return uv, z
