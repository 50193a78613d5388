"""PNG images through OpenCV, in RGB order (OpenCV's BGR stays inside this module)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from slam_core.errors import FormatError


def write_png(path, img: np.ndarray) -> None:
    """uint8 RGB [H, W, 3], uint8/uint16 gray [H, W]."""
    import cv2

    img = np.asarray(img)
    if img.ndim == 3:
        img = img[..., ::-1]
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img))
    if not ok:
        raise FormatError(f"{path}: PNG encoding failed")
    Path(path).write_bytes(buf.tobytes())


def read_png(path, dtype=None) -> np.ndarray:
    """Read a PNG (or JPEG) as stored: RGB uint8 [H, W, 3] or gray uint8/uint16 [H, W]."""
    import cv2

    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: image not found")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise FormatError(f"{path}: unreadable image")
    if img.ndim == 3:
        img = img[..., :3][..., ::-1]
    img = np.ascontiguousarray(img)
    if dtype is not None and img.dtype != np.dtype(dtype):
        raise FormatError(f"{path}: expected {np.dtype(dtype)} pixels, found {img.dtype}")
    return img
