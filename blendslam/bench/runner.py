"""``blendslam bench SUITE --out DIR``: a suite's jobs run by local worker processes or Ray tasks,
each job's result written atomically into ``DIR/results/ID.json``; the same command on the same
folder resumes (finished jobs are kept, an interrupted job's run folder continues from its last
checkpoint), and the report is written at the end.

Folder layout (docs/benchmarks.md "The bench folder")::

    DIR/suite.toml      the suite file as it was run     DIR/results/ID.json  one per finished job
    DIR/jobs.json       the expanded jobs                DIR/runs/ID/         the job's run folder
    DIR/logs/ID.log     the job's output                 DIR/report.md, report.html
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from slam_core.errors import BlendslamError
from slam_core.io.outdir import FolderError, OutputFolder

from blendslam.bench.jobs import code_versions, default_cache, set_parent_death_signal, write_result
from blendslam.bench.suite import Job, Suite

#: figures that measure the machine, not the method: left out when two executions are compared
TIMING_KEYS = ("ms_per_frame", "backend_ms_per_frame", "s_per_frame", "wall_s", "peak_rss_mb")


def cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def read_results(out: Path, jobs: list[Job] | None = None) -> dict[str, dict]:
    """{job id: result} for the finished jobs in ``out`` (only ``jobs`` when given); a result file is
    there whole or not at all (atomic writes)."""
    d = Path(out) / "results"
    res = {}
    ids = None if jobs is None else {j.id for j in jobs}
    if d.is_dir():
        for p in sorted(d.glob("*.json")):
            if p.name.startswith(".") or (ids is not None and p.stem not in ids):
                continue
            try:
                res[p.stem] = json.loads(p.read_text())
            except (OSError, ValueError) as e:
                raise BlendslamError(f"{p}: unreadable result ({e}); delete it to run the job again") from None
    return res


def _short(res: dict) -> str:
    if res.get("status") != "ok":
        return f"FAILED: {res.get('error')}"
    parts = []
    vs = res.get("variants", {}).values()
    # one unit for the whole line (variants side by side): % of the path once any ATE reaches 0.5 m
    pct = all(m.get("ate_pct_path") is not None for m in vs if "ate_rmse_m" in m) and any(
        m.get("ate_rmse_m", 0) >= 0.5 for m in vs)
    for name, m in res.get("variants", {}).items():
        bits = []
        if "ate_rmse_m" in m:
            bits.append(f"ATE {m['ate_pct_path']:.2f}%" if pct else f"ATE {100 * m['ate_rmse_m']:.2f} cm")
        for k, lab in (("f1_5cm", "F1@5cm"), ("psnr", "PSNR")):
            if k in m and m[k] == m[k]:
                bits.append(f"{lab} {m[k]:.3g}")
        parts.append(f"{name}: {' '.join(bits)}")
    return " | ".join(parts)


def run_suite(suite: Suite, out, workers: int = 1, ray: str | None = None, use_ray: bool = False,
              threads: int | None = None, cache=None, force: bool = False, retry_failed: bool = False,
              progress: bool = True, ray_retries: int = 3, stream=None) -> dict:
    """Run every job of ``suite`` that ``out`` does not hold a result for; returns
    {"done": n, "failed": f, "ran": r, "jobs": n_jobs, "wall_s": s}."""
    from slam_core.utils.progress import Progress

    stream = stream or sys.stdout
    out = Path(out).absolute()
    cache = Path(cache or default_cache()).absolute()
    if workers < 1:
        raise BlendslamError(f"--workers must be >= 1, got {workers}")
    threads = threads or (1 if use_ray else max(1, cores() // workers))
    code = code_versions()
    ident = {"slam_core": code["slam_core"], "generator": code["generator"]}
    t0 = time.perf_counter()
    with OutputFolder(out, "bench", force=force, resume=True, info={"suite": suite.name, "code": ident}) as od:
        prev = od.previous or {}
        if od.resuming and prev.get("suite") not in (None, suite.name):
            raise FolderError(f"{out}: holds the results of suite {prev.get('suite')!r}, not {suite.name!r}; "
                              f"choose another --out (or --force to replace them)")
        if od.resuming and prev.get("code") not in (None, ident):
            raise FolderError(f"{out}: its results were made by other code (slam_core {prev['code'].get('slam_core')}, "
                              f"generator {prev['code'].get('generator')}; now {ident['slam_core']}, "
                              f"{ident['generator']}); use another --out for this code (or --force to redo every job)")
        from slam_core.io.atomic import write_text_atomic

        for sub in ("results", "runs", "logs"):
            (out / sub).mkdir(exist_ok=True)
        write_text_atomic(out / "suite.toml", suite.source)
        write_text_atomic(out / "jobs.json", json.dumps({"suite": suite.name, "path": suite.path,
                                                         "jobs": [j.to_dict() for j in suite.jobs]}, indent=1) + "\n")
        od.keep_on_failure = True
        have = read_results(out, suite.jobs)
        todo = [j for j in suite.jobs if j.id not in have or (retry_failed and have[j.id].get("status") != "ok")]
        n = len(suite.jobs)
        print(f"bench {suite.name}: {n} jobs, {n - len(todo)} already done, {len(todo)} to run "
              f"({'Ray' if use_ray else f'{workers} local worker' + ('s' if workers > 1 else '')}, {threads} "
              f"thread{'s' if threads > 1 else ''} per job) -> {out}", file=stream, flush=True)
        bar = Progress(n, desc=f"bench {suite.name}", unit="jobs", initial=n - len(todo), enabled=progress)
        state = {"done": n - len(todo)}

        def finished(job: Job, res: dict) -> None:
            write_result(out / "results" / f"{job.id}.json", res)
            state["done"] += 1
            bar.update()
            print(f"[{state['done']}/{n}] {job.id} ({res.get('wall_s', 0):.0f} s): {_short(res)}", file=stream,
                  flush=True)
            od.progress(done=state["done"], jobs=n)

        if todo:
            if use_ray:
                _run_ray(todo, out, cache, threads, ray, ray_retries, finished)
            else:
                _run_local(todo, out, cache, threads, workers, finished)
        bar.close()
        results = read_results(out, suite.jobs)
        failed = sum(r.get("status") != "ok" for r in results.values())
        from blendslam.bench.report import write_report

        write_report(out, complete=len(results) == n)
        od.complete(done=len(results), jobs=n, failed=failed)
    wall = time.perf_counter() - t0
    print(f"bench {suite.name}: {len(results)} of {n} jobs done, {failed} failed, {len(todo)} run now in {wall:.0f} s; "
          f"report: {out / 'report.html'}", file=stream, flush=True)
    return {"suite": suite.name, "jobs": n, "done": len(results), "failed": failed, "ran": len(todo), "wall_s": wall,
            "out": str(out)}


# -- local worker processes -----------------------------------------------------------------------
def _run_local(todo: list[Job], out: Path, cache: Path, threads: int, workers: int, finished) -> None:
    """At most ``workers`` job processes at a time (``python -m blendslam.bench.jobs run``), each
    with ``threads`` threads; a process that dies without a result is the job's failure."""
    pending = list(todo)
    running: dict[int, tuple] = {}
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    try:
        while pending or running:
            while pending and len(running) < workers:
                busy = {json.dumps(j.sequence, sort_keys=True) for _, j, _ in running.values()}
                k = next((i for i, j in enumerate(pending) if json.dumps(j.sequence, sort_keys=True) not in busy), 0)
                job = pending.pop(k)  # prefer a job whose sequence no running job is generating
                res_p = out / "results" / f"{job.id}.json"
                job_p = out / "logs" / f"{job.id}.job.json"
                job_p.write_text(json.dumps(job.to_dict()))
                log = open(out / "logs" / f"{job.id}.log", "a")
                proc = subprocess.Popen([sys.executable, "-m", "blendslam.bench.jobs", "run", str(job_p),
                                         str(res_p) + ".worker", str(threads), str(cache), str(out)],
                                        stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env,
                                        preexec_fn=set_parent_death_signal)
                log.close()
                running[proc.pid] = (proc, job, time.time())
            for pid, (proc, job, t_start) in list(running.items()):
                rc = proc.poll()
                if rc is None:
                    continue
                del running[pid]
                finished(job, _collect(out, job, rc, t_start))
            time.sleep(0.2)
    except KeyboardInterrupt:
        _stop([p for p, _, _ in running.values()])
        raise


def _collect(out: Path, job: Job, rc: int, t_start: float) -> dict:
    wp = out / "results" / f"{job.id}.json.worker"
    if rc == 0 and wp.is_file():
        res = json.loads(wp.read_text())
        wp.unlink()
        return res
    why = f"killed by signal {-rc}" if rc < 0 else f"exit code {rc}"
    last = ""
    try:
        lines = [x for x in (out / "logs" / f"{job.id}.log").read_text(errors="replace").splitlines() if x.strip()]
        last = lines[-1][:300] if lines else ""
    except OSError:
        pass
    return {"job": job.to_dict(), "status": "failed", "error": f"worker process {why}" + (f": {last}" if last else ""),
            "variants": {}, "thumbs": {}, "executor": "local", "wall_s": time.time() - t_start}


def _stop(procs) -> None:
    """Ctrl-C: every job process gets SIGINT (its run folder stays resumable), SIGKILL after 30 s."""
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    deadline = time.time() + 30
    for p in procs:
        try:
            p.wait(timeout=max(0.1, deadline - time.time()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


# -- Ray --------------------------------------------------------------------------------------------
def _run_ray(todo: list[Job], out: Path, cache: Path, threads: int, address: str | None, retries: int, finished) -> None:
    """One Ray task per job (``run_job``, the same function the local workers run), ``threads`` CPUs
    each, a fresh worker process per task (its peak memory is its own), retried by Ray when its worker
    dies (``max_retries``); the task resumes the job's run folder from its last checkpoint."""
    try:
        import ray
    except ImportError:
        raise BlendslamError("--ray needs the ray package: pip install 'blendslam[ray]'") from None
    from blendslam.bench.jobs import run_job

    try:
        ray.init(address=address, log_to_driver=False, include_dashboard=False, ignore_reinit_error=True,
                 logging_level="ERROR")
    except (ConnectionError, RuntimeError, ValueError) as e:
        raise BlendslamError(f"--ray {address or ''}: cannot reach a Ray cluster ({str(e).splitlines()[0]})") from None
    biggest = max((n.get("Resources", {}).get("CPU", 0) for n in ray.nodes() if n.get("Alive")), default=0)
    if threads > biggest:  # Ray would wait forever for a node that can take the task
        ray.shutdown()
        raise BlendslamError(f"--threads {threads}: no node of the Ray cluster has that many CPUs (the largest has "
                             f"{biggest:g}); use --threads {max(1, int(biggest))}")
    env = {"OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
    task = ray.remote(num_cpus=threads, max_retries=retries, max_calls=1, runtime_env={"env_vars": env})(run_job)
    refs = {task.remote(j.to_dict(), str(out), str(cache), threads, "ray", str(out / "logs" / f"{j.id}.log")): j
            for j in todo}
    t_start = time.time()
    try:
        while refs:
            done, _ = ray.wait(list(refs), num_returns=1, timeout=1.0)
            for ref in done:
                job = refs.pop(ref)
                try:
                    res = ray.get(ref)
                except ray.exceptions.RayError as e:  # the worker died more often than Ray retries
                    msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
                    res = {"job": job.to_dict(), "status": "failed", "variants": {}, "thumbs": {}, "executor": "ray",
                           "error": f"ray: {type(e).__name__} after {retries} retries: {msg[:300]}",
                           "wall_s": time.time() - t_start}
                finished(job, res)
    except KeyboardInterrupt:
        for ref in refs:
            ray.cancel(ref, force=True)
        raise
    finally:
        ray.shutdown()
