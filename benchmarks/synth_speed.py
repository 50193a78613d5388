"""Generator speed and memory: indoor and outdoor at 320x240 (16 spp + OpenImageDenoise) and at the
fast preset (4 spp + denoise, 2 bounces). Each case runs in its own process (fresh Blender state,
its own peak RSS). Frames per second count the whole per-frame loop (render, read passes, write
PNG/EXR files) after the scene is built; set-up time is reported apart.

    python benchmarks/synth_speed.py [--frames 10] [--resolution 320x240]

Last line: JSON with indoor_fps, outdoor_fps (320x240 standard), *_fast_fps and peak_rss_mb.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _child(kind, preset, frames, resolution, out):
    sys.path.insert(0, str(ROOT))
    from synth.api import generate
    from synth.config import GenerateConfig, parse_resolution

    w, h = parse_resolution(resolution)
    cfg = GenerateConfig(kind, frames=frames, seed=11, width=w, height=h, preset=preset)
    t0 = time.perf_counter()
    done = []

    def mark(i):
        done.append(time.perf_counter())

    generate(cfg, out, progress=False, on_frame=mark)
    total = time.perf_counter() - t0
    # the first frame pays for the BVH build and shader compilation: time frames 2..N
    steady = (done[-1] - done[0]) / (len(done) - 1) if len(done) > 1 else total
    setup = done[0] - t0 - steady
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(json.dumps({"fps": 1.0 / steady, "s_per_frame": steady, "setup_s": setup, "total_s": total,
                      "peak_rss_mb": rss}))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--resolution", default="320x240")
    ap.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        _child(a.child[0], a.child[1], a.frames, a.resolution, a.out)
        return
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for kind in ("indoor", "outdoor"):
            for preset in ("standard", "fast"):
                out = Path(tmp) / f"{kind}-{preset}"
                r = subprocess.run([sys.executable, __file__, "--child", kind, preset, "--frames", str(a.frames),
                                    "--resolution", a.resolution, "--out", str(out)],
                                   capture_output=True, text=True, cwd=ROOT)
                if r.returncode != 0:
                    sys.exit(f"benchmark case {kind}/{preset} failed:\n{r.stderr[-2000:]}")
                results[(kind, preset)] = json.loads(r.stdout.strip().splitlines()[-1])
    print(f"synth_speed: {a.frames} frames per case at {a.resolution}, {os.cpu_count()} cores")
    print(f"{'case':<20}{'frames/s':>10}{'s/frame':>10}{'setup s':>10}{'peak MB':>10}")
    for (kind, preset), r in results.items():
        print(f"{kind + '/' + preset:<20}{r['fps']:>10.2f}{r['s_per_frame']:>10.2f}{r['setup_s']:>10.2f}{r['peak_rss_mb']:>10.0f}")
    summary = {
        "resolution": a.resolution,
        "frames": a.frames,
        "indoor_fps": round(results[("indoor", "standard")]["fps"], 3),
        "outdoor_fps": round(results[("outdoor", "standard")]["fps"], 3),
        "indoor_fast_fps": round(results[("indoor", "fast")]["fps"], 3),
        "outdoor_fast_fps": round(results[("outdoor", "fast")]["fps"], 3),
        "peak_rss_mb": round(max(r["peak_rss_mb"] for r in results.values()), 1),
        "indoor_peak_rss_mb": round(results[("indoor", "standard")]["peak_rss_mb"], 1),
        "outdoor_peak_rss_mb": round(results[("outdoor", "standard")]["peak_rss_mb"], 1),
    }
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
