"""A small progress bar on stderr: count, rate and ETA; line-per-update when stderr is not a TTY.

With the environment variable ``BLENDSLAM_PROGRESS=lines`` every update is instead one
machine-readable line ``@progress N TOTAL DESC`` (unthrottled), which the Blender add-on parses for
its progress bar.
"""

from __future__ import annotations

import os
import sys
import time


class Progress:
    def __init__(self, total: int, desc: str = "", unit: str = "frames", initial: int = 0, stream=None,
                 enabled: bool = True):
        self.total, self.desc, self.unit = total, desc, unit
        self.n = self.start_n = initial
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.t0 = time.perf_counter()
        self.machine = os.environ.get("BLENDSLAM_PROGRESS") == "lines"
        self.tty = not self.machine and hasattr(self.stream, "isatty") and self.stream.isatty()
        self._last_print = 0.0
        self._draw(force=True)

    def rate(self) -> float:
        dt = time.perf_counter() - self.t0
        return (self.n - self.start_n) / dt if dt > 0 else 0.0

    def update(self, k: int = 1) -> None:
        self.n += k
        self._draw(force=self.n >= self.total)

    def _draw(self, force=False):
        if not self.enabled:
            return
        if self.machine:
            self.stream.write(f"@progress {self.n} {self.total} {self.desc}\n")
            self.stream.flush()
            return
        now = time.perf_counter()
        if not self.tty and not force and now - self._last_print < 10.0:
            return
        self._last_print = now
        r = self.rate()
        eta = (self.total - self.n) / r if r > 0 else float("nan")
        eta_s = f"{eta:5.0f}s" if eta == eta else "    ?"
        frac = self.n / self.total if self.total else 1.0
        bar = "#" * int(24 * frac) + "-" * (24 - int(24 * frac))
        line = f"{self.desc} [{bar}] {self.n}/{self.total} {self.unit}  {r:5.2f} {self.unit}/s  ETA {eta_s}"
        if self.tty:
            self.stream.write("\r" + line + ("\n" if self.n >= self.total else ""))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self):
        if self.enabled and self.tty and self.n < self.total:
            self.stream.write("\n")
            self.stream.flush()
