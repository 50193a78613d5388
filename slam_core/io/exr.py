"""OpenEXR read/write through the ``OpenEXR`` package (single-part scanline, float32)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from slam_core.errors import FormatError
from slam_core.io.quiet import quiet_native_output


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
        with quiet_native_output():  # the OpenEXR library prints its own lines about corrupt files
            f = OpenEXR.File(str(path), separate_channels=True)
            out = {}
            for part in f.parts:
                for name, ch in part.channels.items():
                    out[name] = np.asarray(ch.pixels, dtype=np.float32)
    except Exception as e:  # OpenEXR raises RuntimeError on corrupt / truncated files
        raise FormatError(f"{path}: unreadable EXR ({_one_line(e)})") from None
    return out


def read_exr(path, name: str) -> np.ndarray:
    """One channel (or channel group such as ``N`` for ``N.X/N.Y/N.Z``) as float32."""
    import OpenEXR

    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: EXR file not found")
    try:
        with quiet_native_output():  # the OpenEXR library prints its own lines about corrupt files
            f = OpenEXR.File(str(path))
            chans = f.channels()
            if name not in chans:
                raise FormatError(f"{path}: EXR has no channel {name!r} (has {sorted(chans)})")
            px = np.asarray(chans[name].pixels, dtype=np.float32)
    except FormatError:
        raise
    except Exception as e:
        raise FormatError(f"{path}: unreadable EXR ({_one_line(e)})") from None
    if px.ndim not in (2, 3):
        raise FormatError(f"{path}: EXR channel {name!r} has shape {px.shape}")
    return px


def _one_line(e: Exception) -> str:
    text = " ".join(str(e).split())
    return (text[:200] + "...") if len(text) > 200 else (text or type(e).__name__)
