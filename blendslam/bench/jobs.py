"""One benchmark job, the same function wherever it runs (a local worker process or a Ray task):
the sequence from the cache (generated once, in a child process, under the cache's lock), every
variant of the system run and evaluated into the job's run folder (resumed when a previous attempt
was killed), and a result dict: the per-variant metrics, thumbnails, timings and versions.

``python -m blendslam.bench.jobs run JOB.json RESULT.json THREADS CACHE OUT`` is how the local
executor starts a job; the result file is written atomically, so it is there whole or not at all.
Nothing heavy is imported at module level: the thread count is set before torch loads.
"""

from __future__ import annotations

import base64
import datetime as _dt
import fcntl
import hashlib
import io
import json
import math
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

#: summary keys that are figures (everything numeric); these are not (or not per-variant figures)
_NOT_METRICS = {"frames_evaluated"}


def set_threads(threads: int) -> None:
    """Before torch / OpenMP load (and again after, for torch): ``threads`` per job."""
    for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[k] = str(threads)
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(threads)


def set_parent_death_signal() -> None:
    """Linux: this process gets SIGKILL when its parent dies (a ``kill -9``-ed bench leaves no orphans
    writing into its folder); elsewhere nothing."""
    try:
        import ctypes
        import signal

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


# -- versions ---------------------------------------------------------------------------------------
def generator_version() -> str:
    """What a cached sequence is keyed by besides its config: synth's version, a hash of its sources
    and the bpy version (a generator change never reuses an old render)."""
    import synth

    try:
        from importlib.metadata import version

        bpy_v = version("bpy")
    except Exception:
        bpy_v = "?"
    from slam_core.slam.driver import source_hash

    return f"{synth.__version__}+{source_hash(Path(synth.__file__).parent)[:12]}+bpy{bpy_v}"


def code_versions() -> dict:
    """The code a result was made by: hashes of slam_core (as run checkpoints use) and synth, and the
    git commit where there is one."""
    from slam_core.slam.driver import _code_version

    return {"slam_core": _code_version()[:16], "generator": generator_version(), "commit": git_commit()}


def git_commit() -> str:
    """``git describe`` of the checkout blendslam runs from ("" outside one)."""
    root = Path(__file__).resolve().parents[2]
    try:
        return subprocess.run(["git", "-C", str(root), "describe", "--always", "--dirty", "--abbrev=10"],
                              capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


# -- the sequence cache -----------------------------------------------------------------------------
def sequence_key(seq: dict, gen_version: str) -> str:
    digest = hashlib.sha256(json.dumps({"config": seq, "generator": gen_version}, sort_keys=True).encode())
    return f"{seq['kind']}-s{seq['seed']}-{seq['width']}x{seq['height']}-{seq['frames']}f-{digest.hexdigest()[:16]}"


def default_cache() -> Path:
    return Path(os.environ.get("BLENDSLAM_CACHE") or Path.home() / ".cache" / "blendslam" / "sequences")


def ensure_sequence(seq: dict, cache: Path, threads: int, log=None) -> tuple[Path, float]:
    """The cached sequence for ``seq`` (generated, or finished, in a child process when missing);
    returns (folder, seconds spent generating). Concurrent jobs needing the same sequence wait on the
    cache entry's lock: it is generated once."""
    from slam_core.errors import BlendslamError
    from slam_core.io.outdir import read_state

    cache = Path(cache)
    cache.mkdir(parents=True, exist_ok=True)
    key = sequence_key(seq, generator_version())
    folder = cache / key
    with open(cache / f".{key}.lock", "a+") as lk:
        fcntl.flock(lk, fcntl.LOCK_EX)  # blocking: another job may be generating it right now
        st = read_state(folder) if folder.exists() else None
        if st is not None and st.get("state") == "complete":
            return folder, 0.0
        t0 = time.perf_counter()
        cmd = [sys.executable, "-m", "blendslam.bench.jobs", "generate", json.dumps(seq), str(folder), str(threads)]
        p = subprocess.run(cmd, stdout=log or subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                           preexec_fn=set_parent_death_signal)
        if p.returncode != 0:
            lines = [x for x in (p.stderr or "").strip().splitlines() if x.strip()]
            if log is not None and p.stderr:
                log.write(p.stderr)
            raise BlendslamError(f"generating {key}: " + (lines[-1] if lines else f"exit code {p.returncode}"))
        return folder, time.perf_counter() - t0


def _generate_child(seq_json: str, folder: str, threads: int) -> int:
    from slam_core.errors import error_line
    from synth.api import generate
    from synth.config import GenerateConfig

    try:
        cfg = GenerateConfig(**json.loads(seq_json))
        resume = Path(folder).exists()
        generate(cfg, folder, resume=resume, progress=False, threads=threads)
    except KeyboardInterrupt:
        return 130
    except Exception as e:  # one line on stderr: the job's error
        if os.environ.get("BLENDSLAM_DEBUG"):
            raise
        print(error_line(e, folder)[1], file=sys.stderr)
        return 2
    return 0


# -- the job ----------------------------------------------------------------------------------------
def _metrics(summary: dict) -> dict:
    m = {k: float(v) for k, v in summary.items()
         if isinstance(v, (int, float)) and not isinstance(v, bool) and k not in _NOT_METRICS}
    if "ms_per_frame" in m:
        m["s_per_frame"] = m["ms_per_frame"] / 1000.0
    return m


def _png_b64(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=fig.dpi)
    return base64.b64encode(buf.getvalue()).decode()


def thumbnails(seq_dir: Path, run_dir: Path) -> dict:
    """Small PNGs (base64) for the report: the sequence's middle frame and the method's trajectory,
    aligned as the evaluation aligned it, over the ground truth (top view along the least-spread axis)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from slam_core.data import open_sequence
    from slam_core.metrics.trajectory import read_trajectory

    out = {}
    seq = open_sequence(seq_dir)
    rgb = seq[len(seq) // 2].rgb
    h, w = rgb.shape[:2]
    fig = plt.figure(figsize=(1.6, 1.6 * h / w), dpi=100)
    ax = fig.add_axes([0, 0, 1, 1])
    ax.imshow(rgb, interpolation="bilinear")
    ax.axis("off")
    out["sequence"] = _png_b64(fig)
    plt.close(fig)
    mfile = run_dir / "metrics.json"
    if mfile.is_file() and (run_dir / "trajectory.txt").is_file():
        al = json.loads(mfile.read_text()).get("alignment")
        _, T = read_trajectory(run_dir / "trajectory.txt", unique_stamps=True)
        G = seq.groundtruth_poses()[:, :3, 3]
        G = G[np.isfinite(G).all(1)]
        P = T[:, :3, 3]
        if al:
            P = al["s"] * P @ np.asarray(al["R"]).T + np.asarray(al["t"])
        c = G.mean(0)
        _, _, vt = np.linalg.svd(G - c, full_matrices=False)
        a, b = vt[0], vt[1]
        fig = plt.figure(figsize=(1.6, 1.6), dpi=100)
        ax = fig.add_axes([0.02, 0.02, 0.96, 0.96])
        ax.plot((G - c) @ a, (G - c) @ b, "-", color="0.55", lw=2.2)
        ax.plot((P - c) @ a, (P - c) @ b, "-", color="tab:red", lw=0.9)
        ax.set_aspect("equal", "datalim")
        ax.set_xticks([])
        ax.set_yticks([])
        out["trajectory"] = _png_b64(fig)
        plt.close(fig)
    return out


def run_job(job: dict, out: str, cache: str, threads: int, executor: str = "local", log_path: str | None = None) -> dict:
    """Run one job (a dict of :class:`blendslam.bench.suite.Job`) into ``out/runs/ID``; never raises:
    a failure is a result with ``status: failed`` and its one-line error."""
    set_threads(threads)
    t0 = time.perf_counter()
    res = {"job": job, "status": "ok", "error": None, "variants": {}, "thumbs": {}, "threads": threads,
           "executor": executor, "host": socket.gethostname(), "pid": os.getpid()}
    log = open(log_path, "a") if log_path else None
    try:
        from slam_core.errors import error_line

        try:
            import torch

            torch.set_num_threads(threads)
            res["code"] = code_versions()
            seq_dir, gen_s = ensure_sequence(job["sequence"], Path(cache), threads, log=log)
            res["sequence_dir"], res["generate_s"] = str(seq_dir), gen_s
            res.update(_run_and_check(job, Path(out), seq_dir))
            try:
                res["thumbs"] = thumbnails(seq_dir, Path(out) / "runs" / job["id"])
            except Exception as e:  # a thumbnail is not worth a failed job
                res["thumb_error"] = error_line(e, None)[1]
        except KeyboardInterrupt:
            raise
        except BaseException as e:  # noqa: BLE001 - a job's failure is its result
            if os.environ.get("BLENDSLAM_DEBUG"):
                import traceback

                traceback.print_exc(file=log or sys.stderr)
            res["status"], res["error"] = "failed", error_line(e, None)[1] if isinstance(e, Exception) else repr(e)
    finally:
        if log is not None:
            log.close()
    res["wall_s"] = time.perf_counter() - t0
    res["finished"] = _dt.datetime.now().isoformat(timespec="seconds")
    return res


def _run_and_check(job: dict, out: Path, seq_dir: Path) -> dict:
    from slam_core.errors import BlendslamError
    from slam_core.slam.driver import make_config, run_variants

    r = job["run"]
    cfg = make_config(job["system"], prior=r["prior"], features=r["features"], max_frames=r["frames"],
                      seed=r["seed"], sets=r["set"])
    run_dir = out / "runs" / job["id"]
    t0 = time.perf_counter()
    table = run_variants(job["system"], seq_dir, run_dir, cfg, baselines=r["baselines"], ablations=r["ablations"],
                         progress=False, resume=True, checkpoint_every=10)
    variants = {name: _metrics(s) for name, s in table.items()}
    for name, m in variants.items():  # a run that "finished" with a non-finite trajectory error did not
        v = m.get("ate_rmse_m")
        if v is None or not math.isfinite(v):
            raise BlendslamError(f"{name}: non-finite or missing ATE ({v})")
    return {"variants": variants, "run_dir": str(Path("runs") / job["id"]), "run_s": time.perf_counter() - t0}


def write_result(path: Path, result: dict) -> None:
    from slam_core.io.atomic import write_text_atomic

    write_text_atomic(Path(path), json.dumps(result, indent=1, default=float) + "\n")


def _main(argv: list[str]) -> int:
    set_parent_death_signal()
    if argv[0] == "generate":
        set_threads(int(argv[3]))
        return _generate_child(argv[1], argv[2], int(argv[3]))
    if argv[0] == "run":
        job_file, result_file, threads, cache, out = argv[1:6]
        set_threads(int(threads))
        job = json.loads(Path(job_file).read_text())
        try:
            res = run_job(job, out, cache, int(threads), "local", log_path=None)
        except KeyboardInterrupt:
            return 130
        write_result(Path(result_file), res)
        return 0
    print(f"unknown job command {argv[0]!r}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
