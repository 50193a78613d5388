"""MonoEM-GS per-stage time and memory at 320x240 on a generated hand-held indoor sequence.

    python benchmarks/monoem_speed.py [--data SEQ] [--frames 40]

Without --data a 40-frame 320x240 sequence is generated first (fast render preset; the prior is the
simulated `mapanything` profile either way). Prints a table of ms per frame by stage; the last line
is JSON with backend_ms_per_frame (everything but the prior), ms_per_frame and peak_rss_mb.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default=None)
    ap.add_argument("--frames", type=int, default=40)
    a = ap.parse_args()
    from slam_core.monoem.config import MonoEMConfig
    from slam_core.monoem.run import run_monoem

    with tempfile.TemporaryDirectory() as tmp:
        data = a.data
        if data is None:
            from synth.api import generate
            from synth.config import GenerateConfig

            data = Path(tmp) / "seq"
            generate(GenerateConfig("indoor", frames=a.frames, seed=5, width=320, height=240, preset="fast"), data,
                     progress=False)
        rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        r = run_monoem(data, Path(tmp) / "run", MonoEMConfig(max_frames=a.frames), progress=False, evaluate=False)
    stages = r["stages_ms_per_frame"]
    print(f"monoem_speed: {r['frames']} frames, 320x240, ms per frame by stage")
    for k, v in stages.items():
        print(f"  {k:<14}{v:>9.1f}")
    print(f"  {'backend':<14}{r['backend_ms_per_frame']:>9.1f}")
    print(f"  {'total':<14}{r['ms_per_frame']:>9.1f}")
    print(json.dumps({"frames": r["frames"], "backend_ms_per_frame": round(r["backend_ms_per_frame"], 1),
                      "ms_per_frame": round(r["ms_per_frame"], 1), "gaussians": r["gaussians"],
                      "stages_ms_per_frame": {k: round(v, 1) for k, v in stages.items()},
                      "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
                      "rss_before_run_mb": round(rss_before, 1)}))


if __name__ == "__main__":
    main()
