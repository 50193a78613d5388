"""``python -m slam_core.raster.build``: compile the CPU rasterizer now (the install step runs it)."""

import sys
import time

from slam_core.raster._ext import build_dir, load

if __name__ == "__main__":
    t = time.perf_counter()
    load(verbose="-v" in sys.argv)
    print(f"rasterizer extension ready in {build_dir()} ({time.perf_counter() - t:.1f} s)")
