"""The one output-folder discipline of every command that writes a folder (sequences, runs, priors,
exports): an exclusive lock, a state marker written last, files under temporary names renamed into
place (``slam_core.io.atomic``), and readers that refuse a folder that is not finished.

A folder being written holds two bookkeeping files beside its data:

``.blendslam.lock``
    ``flock``-ed exclusively by the one writer for as long as it writes (the kernel drops the lock
    when the process dies, ``kill -9`` included). It holds the writer's pid, host, command and start
    time, so a second writer is refused with a line naming the holder. It is never removed (removing
    a lock file another process has opened would let two writers in).
``.blendslam-state.json``
    ``{"kind": ..., "state": "writing" | "complete", ...}``: written as ``writing`` before the first
    byte of data and as ``complete`` after the last, atomically both times. A reader accepts the
    folder only when it says ``complete`` (:func:`require_complete`).

Rules (docs/run-format.md "Output folders"): a folder that holds a finished result is refused unless
``force`` (which replaces it whole: every entry but the lock is removed first); an interrupted one is
refused unless ``resume`` (the writer decides what it can keep; a finished folder with ``resume``
is the writer's to confirm) or ``force``; a folder with foreign
content is refused. A writer that fails before writing anything it could resume from removes the
folder it created.
"""

from __future__ import annotations

import datetime as _dt
import errno
import fcntl
import json
import os
import shutil
import socket
import sys
from contextlib import contextmanager
from pathlib import Path

from slam_core.errors import BlendslamError
from slam_core.io.atomic import write_json_atomic

LOCK_NAME = ".blendslam.lock"
STATE_NAME = ".blendslam-state.json"
BOOKKEEPING = (LOCK_NAME, STATE_NAME)


class FolderError(BlendslamError):
    """An output folder cannot be written (locked, finished, foreign, not writable) or read (unfinished)."""


def os_error_line(path, e: OSError) -> str:
    """One line for a failed file operation: the path and what the system said (ENOSPC, EACCES...)."""
    what = e.strerror or str(e)
    if e.errno == errno.ENOSPC:
        what = "no space left on the device"
    where = getattr(e, "filename", None) or path
    return f"{where}: {what}" if where else what


def write_failure_line(path, e: Exception) -> str:
    """One line for a write that a library (torch, numpy) failed without an OSError: a full disk is named."""
    if isinstance(e, OSError):
        return os_error_line(path, e)
    try:
        full = shutil.disk_usage(Path(path).parent).free < (4 << 20)
    except OSError:
        full = False
    return f"{path}: {'no space left on the device' if full else ' '.join(str(e).split())[:200]}"


def read_state(folder) -> dict | None:
    """The folder's state marker, ``None`` when it has none, ``{"state": "corrupt"}`` when unreadable."""
    p = Path(folder) / STATE_NAME
    if not p.is_file():
        return None
    try:
        st = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return {"state": "corrupt"}
    return st if isinstance(st, dict) else {"state": "corrupt"}


def require_complete(folder, kind: str, what: str | None = None) -> dict:
    """Refuse (one line) a folder whose writer has not finished; returns its state marker."""
    folder = Path(folder)
    what = what or kind
    if not folder.is_dir():
        raise FolderError(f"{folder}: {what} folder not found")
    st = read_state(folder)
    if st is None:
        raise FolderError(f"{folder}: not a finished {what} folder (no {STATE_NAME}: interrupted, or written by "
                          f"an older blendslam; rerun the command with --force)")
    if st.get("state") == "corrupt":
        raise FolderError(f"{folder}: {STATE_NAME} is unreadable; rerun the command that wrote it with --force")
    if st.get("kind") != kind:
        raise FolderError(f"{folder}: holds a {st.get('kind')!r} folder, not a {what} folder")
    if st.get("state") != "complete":
        missing = st.get("pending")
        detail = f" (still missing: {', '.join(missing)})" if missing else ""
        raise FolderError(f"{folder}: the {what} was not finished{detail}; "
                          f"rerun it with --resume or --force")
    return st


def _holder(lock_path: Path) -> str:
    try:
        h = json.loads(lock_path.read_text() or "{}")
    except (OSError, ValueError):
        return "another process"
    return (f"pid {h.get('pid')} on {h.get('host')} ({h.get('command', '?')}, since {h.get('started', '?')})"
            if h.get("pid") else "another process")


def _acquire(folder: Path, what: str) -> int:
    """Take the folder's exclusive lock (non-blocking) and record the holder; returns the descriptor."""
    lock = folder / LOCK_NAME
    try:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as e:
        raise FolderError(f"cannot write the {what} folder: {os_error_line(folder, e)}") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise FolderError(f"{folder}: being written by {_holder(lock)}; wait for it or choose another --out") from None
    holder = {"pid": os.getpid(), "host": socket.gethostname(), "command": _command_line(),
              "started": _dt.datetime.now().isoformat(timespec="seconds")}
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps(holder).encode(), 0)
    except OSError as e:
        os.close(fd)
        raise FolderError(f"cannot write the {what} folder: {os_error_line(folder, e)}") from None
    return fd


def _command_line() -> str:
    argv = list(sys.argv)
    if argv and argv[0].endswith(("__main__.py", "/blendslam")):
        argv[0] = "blendslam"
    return " ".join(argv)[:200]


def _unlock(fd: int) -> None:
    try:
        fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


@contextmanager
def locked(folder, what: str):
    """Hold an existing folder's lock while adding to it (``eval`` writing metrics.json into a run)."""
    folder = Path(folder)
    fd = _acquire(folder, what)
    try:
        yield folder
    finally:
        _unlock(fd)


def mark(folder, kind: str, state: str, **info) -> None:
    """Write a state marker into a sub-folder the caller's lock already covers (a run's variants)."""
    try:
        write_json_atomic(Path(folder) / STATE_NAME, {"kind": kind, "state": state, **info})
    except OSError as e:
        raise FolderError(f"cannot write the {kind} folder: {os_error_line(folder, e)}") from None


class OutputFolder:
    """Context manager that owns one output folder while a command writes it.

    ``kind``: "run", "sequence", "prior", "bundle", ... (the marker's kind, checked by readers);
    ``has_content(folder) -> str | None``: for a folder without our marker, whether it holds foreign
    content (a message) or is fine to write into (None; e.g. an empty folder). On entry
    :attr:`previous` is the state found (``None`` for a fresh folder) and :attr:`resuming` says whether
    the writer may keep work from it.
    """

    def __init__(self, path, kind: str, force: bool = False, resume: bool = False, what: str | None = None,
                 info: dict | None = None, explain=None):
        self.path = Path(path)
        self.kind, self.what = kind, what or kind
        self.force, self.resume = force, resume
        self.info = dict(info or {})
        self.explain = explain  # folder -> " (different seed)" etc.: what the found content is, for refusals
        self.previous: dict | None = None
        self.resuming = False
        self.created = False
        self.keep_on_failure = False  # set once something resumable is on disk
        self._fd = None

    # -- entry ------------------------------------------------------------------------------------
    def __enter__(self) -> "OutputFolder":
        p = self.path
        if p.exists() and not p.is_dir():
            raise FolderError(f"{p}: exists and is not a folder; choose another --out")
        try:
            self.created = not p.exists()
            p.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise FolderError(f"cannot write the {self.what} folder: {os_error_line(p, e)}") from None
        self._fd = _acquire(p, self.what)
        try:
            self._decide()
            self._mark("writing")
        except BaseException:
            self._release()
            raise
        return self

    def _entries(self) -> list[Path]:
        return [e for e in self.path.iterdir() if e.name not in BOOKKEEPING]

    def _decide(self) -> None:
        st = read_state(self.path)
        self.previous = st
        entries = self._entries()
        if st is None and not entries:
            return
        if st is not None and st.get("state") != "corrupt" and st.get("kind") != self.kind:
            raise FolderError(f"{self.path}: holds a {st.get('kind')} folder, not a {self.what} folder; "
                              f"choose another --out")
        if self.force:
            self.clear()
            self.previous = None
            return
        if st is None:
            raise FolderError(f"{self.path}: folder is not empty and was not written by blendslam; choose an empty "
                              f"--out (or add --force to replace its content)")
        detail = (self.explain(self.path) or "") if self.explain else ""
        if st.get("state") == "complete" and not self.resume:
            raise FolderError(f"{self.path}: already holds a finished {self.what}{detail}; add --force to replace it")
        if not self.resume:
            raise FolderError(f"{self.path}: holds an interrupted {self.what}{detail}; add --resume to finish it or "
                              f"--force to start over")
        self.resuming = True
        remove_temporaries(self.path)  # we hold the lock: every temporary is a dead writer's

    def clear(self) -> None:
        """Remove every entry but the lock (``--force``: the folder is replaced whole)."""
        for e in self._entries() + [self.path / STATE_NAME]:
            try:
                if e.is_dir() and not e.is_symlink():
                    shutil.rmtree(e)
                elif e.exists() or e.is_symlink():
                    e.unlink()
            except OSError as err:
                raise FolderError(f"cannot replace the {self.what} folder: {os_error_line(e, err)}") from None

    # -- state ------------------------------------------------------------------------------------
    def _mark(self, state: str, **extra) -> None:
        mark(self.path, self.kind, state, **self.info, **extra)

    def progress(self, **extra) -> None:
        """Rewrite the ``writing`` marker with progress details (e.g. ``pending=[...]``)."""
        self._mark("writing", **extra)

    def complete(self, **extra) -> None:
        """The last write: the folder is finished."""
        self._mark("complete", **extra)

    # -- exit -------------------------------------------------------------------------------------
    def _release(self) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            _unlock(fd)

    def __exit__(self, exc_type, exc, tb):
        failed = exc_type is not None and not issubclass(exc_type, KeyboardInterrupt)
        if failed and self.created and not self.keep_on_failure:
            shutil.rmtree(self.path, ignore_errors=True)  # nothing worth resuming: leave no empty --out
        self._release()
        return False


def remove_temporaries(folder: Path) -> None:
    """Delete the half-written temporaries (``.NAME.tmpPID.EXT``) a killed writer left anywhere below."""
    for p in Path(folder).rglob(".*.tmp*"):
        if p.is_file() and p.name != LOCK_NAME:
            p.unlink(missing_ok=True)


def is_bookkeeping(name: str) -> bool:
    """True for the lock, the state marker and temporaries (``.NAME.tmpPID.EXT``): never data."""
    return name in BOOKKEEPING or (name.startswith(".") and ".tmp" in name)
