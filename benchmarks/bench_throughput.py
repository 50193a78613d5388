"""Throughput of ``blendslam bench``: the same suite's jobs with ``--workers 1`` and ``--workers 2``
(threads per job: the cores / workers), one after the other in one sitting, on a warm sequence
cache (every sequence is generated first, outside the timing), so the ratio measures running and
evaluating SLAM only.

    python benchmarks/bench_throughput.py [--suite indoor] [--cache DIR] [--workers 1,2]

Prints a table and, as its last line, JSON: the wall time per worker count, jobs per hour and the
ratio of the first to the last (the speed-up), plus the median s/frame of each system's method.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--suite", default="indoor")
    ap.add_argument("--cache", default=None, help="the sequence cache (default: blendslam's)")
    ap.add_argument("--workers", default="1,2", help="comma-separated worker counts, run in this order")
    ap.add_argument("--out", default=None, help="keep the bench folders here (default: a temporary folder)")
    a = ap.parse_args()

    from blendslam.bench.jobs import default_cache, ensure_sequence
    from blendslam.bench.runner import cores
    from blendslam.bench.suite import load_suite

    suite = load_suite(a.suite)
    cache = Path(a.cache or default_cache())
    t0 = time.perf_counter()
    seen = set()
    for j in suite.jobs:  # warm the cache: generation is not what this measures
        key = json.dumps(j.sequence, sort_keys=True)
        if key not in seen:
            seen.add(key)
            ensure_sequence(j.sequence, cache, cores())
    warm_s = time.perf_counter() - t0
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(a.out or tmp)
        for w in [int(x) for x in a.workers.split(",")]:
            out = base / f"{suite.name}-w{w}"
            t = time.perf_counter()
            p = subprocess.run([sys.executable, "-m", "blendslam", "bench", a.suite, "--out", str(out), "--workers",
                                str(w), "--cache", str(cache), "--quiet", "--force"], capture_output=True, text=True,
                               cwd=ROOT)
            wall = time.perf_counter() - t
            if p.returncode != 0:
                print(p.stdout[-2000:] + p.stderr[-2000:], file=sys.stderr)
                return 1
            res = [json.loads(f.read_text()) for f in sorted((out / "results").glob("*.json"))]
            spf = {}
            for r in res:
                for v, m in r["variants"].items():
                    spf.setdefault(v, []).append(m["s_per_frame"])
            rows.append({"workers": w, "threads_per_job": max(1, cores() // w), "jobs": len(res), "wall_s": round(wall, 1),
                         "jobs_per_hour": round(3600 * len(res) / wall, 2),
                         "s_per_frame_median": {v: round(statistics.median(x), 3) for v, x in spf.items()}})
    print(f"suite {suite.name}: {len(suite.jobs)} jobs, {cores()} cores, cache warmed in {warm_s:.0f} s")
    print(f"{'workers':>8}{'threads/job':>13}{'jobs':>6}{'wall s':>9}{'jobs/h':>9}  median s/frame")
    for r in rows:
        print(f"{r['workers']:>8}{r['threads_per_job']:>13}{r['jobs']:>6}{r['wall_s']:>9}{r['jobs_per_hour']:>9}  "
              + ", ".join(f"{v} {x}" for v, x in r["s_per_frame_median"].items()))
    ratio = rows[0]["wall_s"] / rows[-1]["wall_s"] if len(rows) > 1 else 1.0
    print(f"speed-up {rows[-1]['workers']} vs {rows[0]['workers']} workers: {ratio:.2f}x")
    print(json.dumps({"suite": suite.name, "cores": cores(), "runs": rows, "speedup": round(ratio, 3)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
