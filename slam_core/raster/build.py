"""``python -m slam_core.raster.build [-v]``: compile the CPU rasterizer (the install step runs it).

Needs a C++ compiler with OpenMP and the Python headers, nothing else (no ninja); the result is
loaded later without any build tool (see ``_ext.py``). Exit code 2 and one line when it fails.
"""

import sys
import time

from slam_core.raster._ext import ExtensionError, build, load


def main(argv: list[str]) -> int:
    t = time.perf_counter()
    try:
        path = build(verbose="-v" in argv)
        load()  # the freshly built module imports and its checks pass
    except ExtensionError as e:
        print(f"slam_core.raster.build: error: {e}", file=sys.stderr)
        return 2
    print(f"rasterizer extension built: {path} ({time.perf_counter() - t:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
