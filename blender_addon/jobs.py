"""Long jobs (generate, run SLAM, export a run) in subprocesses, never in Blender's UI thread.

A ``Job`` runs its steps (command lines) one after another. Two reader threads per process move
stdout / stderr lines into a queue; ``poll()``, called from the operator's modal timer (or in a
loop in background mode, where Blender has no event loop), parses ``@progress N TOTAL DESC`` lines
(``BLENDSLAM_PROGRESS=lines``) into a fraction and a status line, and starts the next step when one
ends. A failing step's last ``...: error: ...`` line (or its last stderr line) is the job's one-line
error. ``cancel()`` terminates the running process. Nothing here touches bpy.
"""

from __future__ import annotations

import os
import queue
import subprocess
import threading
import time
from collections import deque
from dataclasses import dataclass


@dataclass
class Step:
    argv: list
    label: str
    weight: float = 1.0


class Job:
    def __init__(self, title: str, steps: list[Step], env: dict | None = None):
        self.title, self.steps = title, steps
        self.env = {**os.environ, "BLENDSLAM_PROGRESS": "lines", "PYTHONUNBUFFERED": "1", **(env or {})}
        self.index = -1
        self.proc = None
        self._q: queue.Queue = queue.Queue()
        self._readers: list[threading.Thread] = []
        self.fraction, self.status = 0.0, "starting"
        self.stdout: list[str] = []
        self.stderr_tail: deque = deque(maxlen=60)
        self.error: str | None = None
        self.done = self.cancelled = False
        self._step_fraction = 0.0
        self._kill_at = None

    # ------------------------------------------------------------------ running
    def start(self) -> "Job":
        self._next()
        return self

    def _next(self) -> None:
        self.index += 1
        self._step_fraction = 0.0
        if self.index >= len(self.steps):
            self.done, self.fraction, self.status = True, 1.0, "done"
            return
        step = self.steps[self.index]
        self.status = step.label
        try:
            self.proc = subprocess.Popen([str(a) for a in step.argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                         stdin=subprocess.DEVNULL, text=True, bufsize=1, env=self.env,
                                         errors="replace")
        except OSError as e:
            self.error, self.done = f"{step.label}: cannot start {step.argv[0]} ({e.strerror or e})", True
            return
        self._readers = [threading.Thread(target=self._read, args=(s, name), daemon=True)
                         for s, name in ((self.proc.stdout, "out"), (self.proc.stderr, "err"))]
        for t in self._readers:
            t.start()

    def _read(self, stream, name) -> None:
        for line in stream:
            self._q.put((name, line.rstrip("\n")))
        stream.close()

    def _take(self, name: str, line: str) -> None:
        if name == "err" and line.startswith("@progress "):
            parts = line.split(" ", 3)
            try:
                n, total = int(parts[1]), int(parts[2])
            except (IndexError, ValueError):
                return
            self._step_fraction = min(1.0, n / total) if total > 0 else 0.0
            self.status = f"{self.steps[self.index].label}: {n}/{total}"
            return
        (self.stdout if name == "out" else self.stderr_tail).append(line)

    def poll(self) -> bool:
        """Advance; True once the job has ended (finished, failed or cancelled)."""
        if self.done:
            return True
        while True:
            try:
                self._take(*self._q.get_nowait())
            except queue.Empty:
                break
        w = [s.weight for s in self.steps]
        self.fraction = (sum(w[:self.index]) + w[self.index] * self._step_fraction) / sum(w)
        if self.proc.poll() is None:
            if self._kill_at is not None and time.monotonic() > self._kill_at:
                self.proc.kill()
            return False
        if any(t.is_alive() for t in self._readers):
            return False
        while not self._q.empty():
            self._take(*self._q.get_nowait())
        if self.cancelled:
            self.done, self.status = True, "cancelled"
        elif self.proc.returncode != 0:
            self.error, self.done = self.one_line_error(), True
            self.status = f"failed: {self.error}"
        else:
            self._next()
        return self.done

    def one_line_error(self) -> str:
        lines = [ln.strip() for ln in self.stderr_tail if ln.strip()]
        hit = next((ln for ln in reversed(lines) if ": error:" in ln), None)
        if hit is None:
            hit = lines[-1] if lines else f"exit status {self.proc.returncode}"
        label = self.steps[self.index].label
        return (hit if hit.startswith("blendslam") else f"{label}: {hit}")[:300]

    def cancel(self) -> None:
        if self.done or self.proc is None:
            return
        self.cancelled = True
        if self.proc.poll() is None:
            self.proc.terminate()
            self._kill_at = time.monotonic() + 5.0

    def run_sync(self, timeout: float | None = None) -> "Job":
        """Run to the end in this thread (background mode)."""
        t0 = time.monotonic()
        self.start()
        while not self.poll():
            if timeout is not None and time.monotonic() - t0 > timeout:
                self.cancel()
            time.sleep(0.02)
        return self


#: The job the panel shows (one at a time).
current: Job | None = None
