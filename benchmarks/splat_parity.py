"""How closely a Cycles render of the imported map resembles the core's own render of it.

    python benchmarks/splat_parity.py --run demo_out/run --data demo_out/indoor [--frames 5] [--samples 32]
                                      [--scale 1.0] [--out parity.png]

Imports the run with the add-on's importer (the bpy module, no window), renders through the imported
camera at evenly spaced frames with Cycles, and compares each render with ``slam_core.raster``'s render
of map.ply at the same estimated pose (PSNR, the core's as the reference). Three ways of drawing the map:
``splats`` (the falloff material with sRGB blending and the view transform Raw: what Import > Draw >
Splats sets up), ``splats-linear`` (the same material blending linear colours, Standard view), and the
baseline ``ellipsoids`` (the default draw: ellipsoids to 1.5 sigma at constant opacity). ``--out``
writes the images side by side (core | splats | splats-linear | ellipsoids, one row per frame).
Prints a table; the last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

MODES = ("splats", "splats-linear", "ellipsoids")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", required=True)
    ap.add_argument("--data", default=None)
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--samples", type=int, default=32)
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--out", default=None, help="PNG of the renders side by side")
    a = ap.parse_args(argv)
    from blendslam.blender_headless import render_parity

    t0 = time.perf_counter()
    r = render_parity(a.run, a.data, frames=a.frames, samples=a.samples, scale=a.scale)
    wall = time.perf_counter() - t0
    print(f"\nsplat parity: {r['run']}, {r['gaussians']} Gaussians, {r['width']}x{r['height']}, "
          f"{r['samples']} samples, {len(r['frames'])} frames, {wall:.1f} s")
    print(f"{'frame':>6} " + " ".join(f"{m:>14}" for m in MODES) + "   (PSNR dB against the core's render)")
    for f in r["frames"]:
        print(f"{f['frame']:>6} " + " ".join(f"{f[m]:>14.2f}" for m in MODES))
    med = {m: float(np.median([f[m] for f in r["frames"]])) for m in MODES}
    worst = {m: float(np.min([f[m] for f in r["frames"]])) for m in MODES}
    print(f"{'median':>6} " + " ".join(f"{med[m]:>14.2f}" for m in MODES))
    print(f"{'worst':>6} " + " ".join(f"{worst[m]:>14.2f}" for m in MODES))
    if a.out:
        from slam_core.io.images import write_png

        rows = [np.concatenate([f["core_image"]] + [f[f"{m}_image"] for m in MODES], 1) for f in r["frames"]]
        write_png(a.out, (np.clip(np.concatenate(rows, 0), 0, 1) * 255 + 0.5).astype(np.uint8))
        print(f"images: {a.out}")
    print(json.dumps({"run": r["run"], "gaussians": r["gaussians"], "width": r["width"], "height": r["height"],
                      "samples": r["samples"], "frames": [f["frame"] for f in r["frames"]],
                      "psnr_median": med, "psnr_worst": worst, "wall_s": wall}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
