"""MonoEM-GS per-stage time and memory at 320x240 on a generated hand-held indoor sequence.

    python benchmarks/monoem_speed.py [--data SEQ] [--frames 40] [--fine-icp native,open3d]

Without --data a 40-frame 320x240 sequence is generated first (fast render preset; the prior is the
simulated `mapanything` profile either way). Each ``--fine-icp`` variant (tracking's coloured ICP: the
default, Open3D's KD-tree one, and the opt-in projective association) runs on the same frames in this
process, one after the other. Prints a table of ms per frame by stage; the last line is JSON with, per
variant, backend_ms_per_frame (everything but the prior), ms_per_frame and the stages, and the first
variant's figures at the top level; peak_rss_mb is the process's peak over all variants.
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
    ap.add_argument("--fine-icp", default="native,open3d",
                    help="comma-separated fine_icp variants (the first: the top-level figures)")
    a = ap.parse_args()
    from slam_core.monoem.config import MonoEMConfig
    from slam_core.monoem.run import run_monoem

    variants = [v.strip() for v in a.fine_icp.split(",") if v.strip()]
    runs = {}
    with tempfile.TemporaryDirectory() as tmp:
        data = a.data
        if data is None:
            from synth.api import generate
            from synth.config import GenerateConfig

            data = Path(tmp) / "seq"
            generate(GenerateConfig("indoor", frames=a.frames, seed=5, width=320, height=240, preset="fast"), data,
                     progress=False)
        rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        for v in variants:
            runs[v] = run_monoem(data, Path(tmp) / f"run-{v}", MonoEMConfig(max_frames=a.frames, fine_icp=v),
                                 progress=False, evaluate=False)
    first = runs[variants[0]]
    stages = list(dict.fromkeys(k for r in runs.values() for k in r["stages_ms_per_frame"]))
    print(f"monoem_speed: {first['frames']} frames, 320x240, ms per frame by stage (fine_icp variants)")
    print(f"  {'stage':<14}" + "".join(f"{v:>12}" for v in variants))
    for k in stages:
        print(f"  {k:<14}" + "".join(f"{runs[v]['stages_ms_per_frame'].get(k, 0.0):>12.1f}" for v in variants))
    for key, label in (("backend_ms_per_frame", "backend"), ("ms_per_frame", "total")):
        print(f"  {label:<14}" + "".join(f"{runs[v][key]:>12.1f}" for v in variants))

    def figures(r):
        return {"backend_ms_per_frame": round(r["backend_ms_per_frame"], 1), "ms_per_frame": round(r["ms_per_frame"], 1),
                "gaussians": r["gaussians"], "stages_ms_per_frame": {k: round(x, 1) for k, x in r["stages_ms_per_frame"].items()}}

    print(json.dumps({"frames": first["frames"], "fine_icp": variants[0], **figures(first),
                      "variants": {v: figures(r) for v, r in runs.items()},
                      "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
                      "rss_before_run_mb": round(rss_before, 1)}))


if __name__ == "__main__":
    main()
