"""Install size and time: the base install (SLAM, readers, eval, export) next to the full one
(synth + query + ray extras), each into a fresh venv from the package index this machine uses.

    python benchmarks/install_size.py [--keep DIR]

Prints a table, then one JSON object (issue 17's figures) as the last line.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _size(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file() and not p.is_symlink())


def install(venv: Path, spec: str) -> dict:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    pip = [str(venv / "bin" / "python"), "-m", "pip", "install", "-q"]
    subprocess.run(pip + ["--upgrade", "pip"], check=True, capture_output=True)
    subprocess.run(pip + ["torch==2.13.0"], check=True, capture_output=True)  # the CPU build, as the Makefile
    subprocess.run(pip + ["-e", spec], check=True, capture_output=True)
    wall = time.perf_counter() - t0
    probe = ("import importlib.util, numpy; print(numpy.__version__, "
             "[m for m in ('bpy', 'transformers', 'sentence_transformers', 'ray') if importlib.util.find_spec(m)])")
    out = subprocess.run([str(venv / "bin" / "python"), "-c", probe], check=True, capture_output=True, text=True)
    numpy_version, extras = out.stdout.split(" ", 1)
    return {"seconds": round(wall, 1), "mb": round(_size(venv) / 2**20), "numpy": numpy_version, "has": extras.strip()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--keep", default=None, help="leave the two venvs in this folder")
    a = ap.parse_args()
    base_dir = Path(a.keep) if a.keep else Path(tempfile.mkdtemp(prefix="blendslam-install-"))
    try:
        res = {"base": install(base_dir / "base", str(ROOT)),
               "full": install(base_dir / "full", f"{ROOT}[synth,query,ray]")}
    finally:
        if not a.keep:
            shutil.rmtree(base_dir, ignore_errors=True)
    print(f"{'install':<8} {'seconds':>8} {'MB':>7}  numpy   extras importable")
    for k, r in res.items():
        print(f"{k:<8} {r['seconds']:>8.1f} {r['mb']:>7}  {r['numpy']:<7} {r['has']}")
    print(json.dumps({"base_s": res["base"]["seconds"], "base_mb": res["base"]["mb"], "full_s": res["full"]["seconds"],
                      "full_mb": res["full"]["mb"], "base_numpy": res["base"]["numpy"],
                      "full_numpy": res["full"]["numpy"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
