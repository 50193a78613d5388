"""Keep C libraries quiet: libpng and OpenEXR print their own messages about a corrupt file (on file
descriptors 2 and 1) before blendslam turns the failure into its one-line error.
``BLENDSLAM_DEBUG=1`` lets them through."""

from __future__ import annotations

import os
import sys
import threading
from contextlib import contextmanager

_lock = threading.Lock()
_state = {"depth": 0, "saved": {}, "null": None}


@contextmanager
def quiet_native_output():
    """Send what native code writes to fds 1 and 2 to /dev/null while the block runs (Python's
    ``sys.stdout`` / ``sys.stderr`` are flushed first). Blocks in several threads at once share one
    redirection (counted under a lock): the first to enter makes it, the last to leave undoes it, so two
    images decoding side by side (``images.read_concurrently``) are both quiet and the descriptors come back."""
    if os.environ.get("BLENDSLAM_DEBUG"):
        yield
        return
    with _lock:
        if _state["depth"] == 0:
            saved = {}
            for fd, stream in ((1, sys.stdout), (2, sys.stderr)):
                try:
                    stream.flush()
                except (AttributeError, OSError, ValueError):
                    pass
                try:
                    saved[fd] = os.dup(fd)
                except OSError:  # no such descriptor (a detached process): nothing to silence
                    pass
            null = os.open(os.devnull, os.O_WRONLY)
            for fd in saved:
                os.dup2(null, fd)
            _state.update(saved=saved, null=null)
        _state["depth"] += 1
    try:
        yield
    finally:
        with _lock:
            _state["depth"] -= 1
            if _state["depth"] == 0:
                for fd, keep in _state["saved"].items():
                    os.dup2(keep, fd)
                    os.close(keep)
                os.close(_state["null"])
                _state.update(saved={}, null=None)
