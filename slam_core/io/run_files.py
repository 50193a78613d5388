"""Small run-folder files read in more than one place: keyframes.txt and config.json (docs/run-format.md)."""

from __future__ import annotations

from pathlib import Path

from slam_core.errors import FormatError
from slam_core.io.tum import read_json_file, read_text_file


def read_keyframes(path, n_frames: int | None = None) -> list[int]:
    """The keyframe indices, in file order: each line one whole number >= 0 (blank lines and ``#``
    comments skipped), no index twice, each < ``n_frames`` when given. Anything else is a FormatError
    naming the file and line."""
    path = Path(path)
    out, seen = [], {}
    for k, line in enumerate(read_text_file(path, "keyframe list").splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        if not line.isdigit() or not line.isascii():
            raise FormatError(f"{path}:{k}: expected one frame index (a whole number >= 0), got {line[:40]!r}")
        i = int(line)
        if n_frames is not None and i >= n_frames:
            raise FormatError(f"{path}:{k}: keyframe {i} is beyond the trajectory's {n_frames} frames")
        if i in seen:
            raise FormatError(f"{path}:{k}: keyframe {i} repeats line {seen[i]}")
        seen[i] = k
        out.append(i)
    return out


def read_run_config(run) -> dict:
    """RUN/config.json as a dict ({} when absent); not JSON or not an object: a FormatError naming it."""
    cfg_p = Path(run) / "config.json"
    if not cfg_p.is_file():
        return {}
    return read_json_file(cfg_p)


def read_tracking(path) -> dict:
    """RUN/tracking.json: ``{"frames": [{"frame": i, "status": s, ...}], "events": [{"frame": i, ...}]}``
    with whole frame numbers >= 0 (each frame once) and statuses from ``FrameStatus``; other per-frame
    values are kept as written (``NaN`` fitness included). Anything else is a FormatError naming the file."""
    from slam_core.slam.results import FrameStatus

    path = Path(path)
    d = read_json_file(path, expect=object)
    if not isinstance(d, dict) or not isinstance(d.get("frames"), list) or not isinstance(d.get("events", []), list):
        raise FormatError(f"{path}: expected {{\"frames\": [...], \"events\": [...]}}")
    statuses = {s.value for s in FrameStatus}
    seen = set()
    for k, f in enumerate(d["frames"]):
        i = f.get("frame") if isinstance(f, dict) else None
        if isinstance(i, bool) or not isinstance(i, int) or i < 0:
            raise FormatError(f"{path}: frames[{k}] needs a whole frame number >= 0, got {i!r}")
        if i in seen:
            raise FormatError(f"{path}: frame {i} appears twice")
        seen.add(i)
        if f.get("status") not in statuses:
            raise FormatError(f"{path}: frame {i} has status {f.get('status')!r} (one of {', '.join(sorted(statuses))})")
    for k, e in enumerate(d.get("events", [])):
        i = e.get("frame") if isinstance(e, dict) else None
        if isinstance(i, bool) or not isinstance(i, int) or i < 0:
            raise FormatError(f"{path}: events[{k}] needs a whole frame number >= 0, got {i!r}")
    d.setdefault("events", [])
    return d
