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


#: A blendslam depth EXR holds the depth twice, losslessly compressed together: ``Y`` (the one grey
#: channel OpenCV's imread, imageio and image viewers read) and ``Z`` (the depth-pass name of Blender
#: and compositing tools). A normal EXR holds the camera-frame x y z as ``R G B`` (OpenCV returns them
#: as B G R, as for any colour image; imageio as R G B). Sequences written before these layouts have
#: depth in ``Z`` only and normals as ``N.R N.G N.B``: both are still read.
DEPTH_CHANNELS = ("Z", "Y")
NORMAL_CHANNELS = ("RGB", "N")


def write_depth_exr(path, depth: np.ndarray) -> None:
    d = np.asarray(depth, np.float32)
    write_exr(path, {"Y": d, "Z": d})


def write_normal_exr(path, normal: np.ndarray) -> None:
    write_exr(path, {"RGB": np.asarray(normal, np.float32)})


def read_depth_exr(path) -> np.ndarray:
    return read_exr(path, DEPTH_CHANNELS)


def read_normal_exr(path) -> np.ndarray:
    return read_exr(path, NORMAL_CHANNELS)


def read_exr(path, name) -> np.ndarray:
    """One channel (or channel group such as ``N`` for ``N.X/N.Y/N.Z``) as float32; ``name`` may be
    a tuple of names, the first one present is read."""
    import OpenEXR

    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: EXR file not found")
    try:
        with quiet_native_output():  # the OpenEXR library prints its own lines about corrupt files
            f = OpenEXR.File(str(path))
            chans = f.channels()
            names = (name,) if isinstance(name, str) else tuple(name)
            found = next((n for n in names if n in chans), None)
            if found is None:
                alt = "".join(f" (or {n!r})" for n in names[1:])
                raise FormatError(f"{path}: EXR has no channel {names[0]!r}{alt} (has {sorted(chans)})")
            px = np.asarray(chans[found].pixels, dtype=np.float32)
    except FormatError:
        raise
    except Exception as e:
        raise FormatError(f"{path}: unreadable EXR ({_one_line(e)})") from None
    if px.ndim not in (2, 3):
        raise FormatError(f"{path}: EXR channel {found!r} has shape {px.shape}")
    return px


def _one_line(e: Exception) -> str:
    text = " ".join(str(e).split())
    return (text[:200] + "...") if len(text) > 200 else (text or type(e).__name__)
