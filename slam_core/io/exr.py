"""OpenEXR read/write through the ``OpenEXR`` package (single-part scanline, float32)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from slam_core.errors import FormatError


def write_exr(path, channels: dict[str, np.ndarray]) -> None:
    """Write float32 channels: {name: [H, W]} or {name: [H, W, C]} (a C-channel group)."""
    import OpenEXR

    data = {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in channels.items()}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    OpenEXR.File(header, data).write(str(path))


def read_exr_channels(path) -> dict[str, np.ndarray]:
    """All channels of every part, by full channel name, as float32 arrays [H, W] (or [H, W, C])."""
    import OpenEXR

    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: EXR file not found")
    try:
        f = OpenEXR.File(str(path), separate_channels=True)
        out = {}
        for part in f.parts:
            for name, ch in part.channels.items():
                out[name] = np.asarray(ch.pixels, dtype=np.float32)
    except Exception as e:  # OpenEXR raises RuntimeError on corrupt / truncated files
        raise FormatError(f"{path}: unreadable EXR ({e})") from None
    return out


def read_exr(path, name: str) -> np.ndarray:
    """One channel (or channel group such as ``N`` for ``N.X/N.Y/N.Z``) as float32."""
    import OpenEXR

    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: EXR file not found")
    try:
        f = OpenEXR.File(str(path))
        chans = f.channels()
    except Exception as e:
        raise FormatError(f"{path}: unreadable EXR ({e})") from None
    if name not in chans:
        raise FormatError(f"{path}: EXR has no channel {name!r} (has {sorted(chans)})")
    return np.asarray(chans[name].pixels, dtype=np.float32)
