"""Atomic file writes: write to a temporary name in the same folder, then rename over the target.

A reader (or a resumed run) never sees a half-written file: either the old one or the new one.
"""

from __future__ import annotations

import json
import os
from contextlib import contextmanager
from pathlib import Path


def temp_path_for(path: Path) -> Path:
    path = Path(path)
    return path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")


@contextmanager
def atomic_path(path):
    """Yield a temporary path with the same suffix; on success it is renamed onto ``path``."""
    path = Path(path)
    tmp = temp_path_for(path)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_atomic(path, writer) -> None:
    """``writer(tmp)`` writes the file under a temporary name; it is renamed onto ``path`` when done."""
    with atomic_path(path) as tmp:
        writer(tmp)


def write_text_atomic(path, text: str) -> None:
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())


def write_json_atomic(path, obj) -> None:
    write_text_atomic(path, json.dumps(obj, indent=2, sort_keys=False) + "\n")
