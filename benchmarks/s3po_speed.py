"""S3PO-GS per-stage time and peak memory at 320x240 on a generated drive, beside its baseline.

    python benchmarks/s3po_speed.py [--data SEQ] [--frames 40]

Without --data a 40-frame 320x240 outdoor drive is generated first (fast render preset). Runs, each
in its own process (so peak RSS is per system): S3PO-GS, and as the baseline in the same run the
naive "MonoGS + prior" variant (photometric tracking, unaligned pointmaps), both on the simulated
`mast3r` prior. Prints ms per frame by stage; the last line is JSON with s_per_frame and
peak_rss_mb of S3PO-GS, and the baseline's figures beside them.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run(data, out, frames, extra):
    cmd = [sys.executable, "-m", "blendslam", "run", "s3po", "--data", str(data), "--out", str(out), "--frames",
           str(frames), "--quiet", "--json", *extra]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, env=env)
    stdout, stderr = p.communicate()
    if p.returncode:
        sys.exit(f"s3po_speed: the run failed: {stderr.strip().splitlines()[-1] if stderr.strip() else p.returncode}")
    res = json.loads(stdout.strip().splitlines()[-1])
    return next(iter(res.values()))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default=None)
    ap.add_argument("--frames", type=int, default=40)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        data = a.data
        if data is None:
            sys.path.insert(0, str(ROOT))
            from synth.api import generate
            from synth.config import GenerateConfig

            data = Path(tmp) / "seq"
            generate(GenerateConfig("outdoor", frames=a.frames, seed=3, width=320, height=240, preset="fast"), data,
                     progress=False)
        rows = {}
        for name, extra in (("S3PO-GS", []), ("naive (baseline)", ["--set", "baseline=naive"])):
            rows[name] = _run(data, Path(tmp) / name.split()[0], a.frames, extra)  # reports its own peak RSS
    stages = sorted({k for r in rows.values() for k in r["stages_ms_per_frame"]},
                    key=lambda k: -rows["S3PO-GS"]["stages_ms_per_frame"].get(k, 0))
    names = list(rows)
    print(f"s3po_speed: {rows['S3PO-GS']['frames']} frames at 320x240, ms per frame by stage, 2 threads per run")
    print(f"  {'stage':<16}" + "".join(f"{n:>20}" for n in names))
    for k in stages:
        print(f"  {k:<16}" + "".join(f"{rows[n]['stages_ms_per_frame'].get(k, 0.0):>20.1f}" for n in names))
    for label, key, f in (("total ms/frame", "ms_per_frame", 1), ("keyframes", "keyframes", 1), ("gaussians", "gaussians", 1),
                          ("peak RSS (MB)", "peak_rss_mb", 1)):
        print(f"  {label:<16}" + "".join(f"{rows[n].get(key, float('nan')) * f:>20.1f}" for n in names))
    full, base = rows["S3PO-GS"], rows["naive (baseline)"]
    print(json.dumps({"frames": full["frames"], "s_per_frame": round(full["ms_per_frame"] / 1000, 3),
                      "peak_rss_mb": round(full["peak_rss_mb"], 1), "keyframes": full["keyframes"],
                      "gaussians": full["gaussians"],
                      "stages_s_per_frame": {k: round(v / 1000, 3) for k, v in full["stages_ms_per_frame"].items()},
                      "baseline": {"name": "naive", "s_per_frame": round(base["ms_per_frame"] / 1000, 3),
                                   "peak_rss_mb": round(base["peak_rss_mb"], 1)}}))


if __name__ == "__main__":
    main()
