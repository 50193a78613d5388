"""Time and memory to bring a large Gaussian map into Blender through the add-on's import path.

    python benchmarks/addon_import.py [--gaussians 1000000] [--naive 20000]

Builds a synthetic map.ply of N Gaussians (random means in a 10 m box, anisotropic scales, random
rotations, colours, opacities), then times each stage of what ``Import map`` does: the core's
export (``GaussianMap.load_ply`` -> bundle .npz, done in a subprocess by the add-on), reading the
bundle (numpy), building the mesh + attributes + geometry-nodes modifier (``foreach_set``), and
Blender evaluating the node group (ellipsoid instances, and points). The baseline beside it: the
same mesh filled by a Python loop per point on a ``--naive`` subset, extrapolated linearly to N.
Prints a table; the last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _rss_mb() -> float:
    """Peak resident memory of this process so far."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _current_rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def synthetic_run(folder: Path, n: int, seed: int = 0) -> Path:
    from slam_core.gaussians import GaussianMap

    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    folder.mkdir(parents=True, exist_ok=True)
    GaussianMap.create(rng.uniform(0, 10, (n, 3)).astype(np.float32),
                       scales=np.exp(rng.normal(np.log(0.01), 0.5, (n, 3))).astype(np.float32),
                       rotations=(q / np.linalg.norm(q, axis=1, keepdims=True)).astype(np.float32),
                       colors=rng.uniform(0, 1, (n, 3)).astype(np.float32),
                       opacities=rng.uniform(0.1, 1, n).astype(np.float32)).save_ply(folder / "map.ply")
    return folder


def naive_import(b, k: int) -> float:
    """The per-point loop (what foreach_set replaces) on the first k Gaussians; seconds."""
    import bpy

    t = time.perf_counter()
    mesh = bpy.data.meshes.new("naive")
    mesh.vertices.add(k)
    for name, kind in (("scale", "FLOAT_VECTOR"), ("rotation", "QUATERNION"), ("display_color", "FLOAT_COLOR"),
                       ("opacity", "FLOAT")):
        mesh.attributes.new(name, kind, "POINT")
    attrs = {a.name: a for a in mesh.attributes}  # fetched after the last new(): new() moves the others
    for i in range(k):
        mesh.vertices[i].co = b.means[i]
        attrs["scale"].data[i].vector = b.scales[i]
        attrs["rotation"].data[i].value = b.rotations[i]
        attrs["display_color"].data[i].color = (*b.colors[i], 1.0)
        attrs["opacity"].data[i].value = b.opacities[i]
    dt = time.perf_counter() - t
    bpy.data.meshes.remove(mesh)
    return dt


def evaluate(obj) -> float:
    import bpy

    t = time.perf_counter()
    dg = bpy.context.evaluated_depsgraph_get()
    dg.update()
    obj.evaluated_get(dg)
    return time.perf_counter() - t


def blender_side(bundle: Path, naive: int) -> dict:
    """In a fresh process, as in Blender: read the bundle, build, evaluate; the per-point baseline."""
    import bpy

    from blender_addon.build import modifier_input
    from blender_addon.bundle import load_bundle
    from blender_addon.importers import import_run, run_objects

    bpy.ops.wm.read_factory_settings(use_empty=True)
    out = {"rss_bpy_mb": _current_rss_mb()}
    t = time.perf_counter()
    b = load_bundle(bundle)
    out["read_s"] = time.perf_counter() - t
    t = time.perf_counter()
    import_run(b, bpy.context.scene, parts=("map",), ellipsoids=True)
    out["build_s"] = time.perf_counter() - t
    out["rss_after_import_mb"] = _current_rss_mb()
    (obj,) = run_objects(b.info["run"], "map")
    out["evaluate_ellipsoids_s"] = evaluate(obj)
    modifier_input(obj.modifiers[0], "Ellipsoids", False)
    obj.update_tag()
    out["evaluate_points_s"] = evaluate(obj)
    out["peak_rss_mb"] = _rss_mb()
    k = min(naive, b.n)
    out["naive_k"], out["naive_k_s"] = k, naive_import(b, k)
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--gaussians", type=int, default=1_000_000)
    ap.add_argument("--naive", type=int, default=20_000, help="subset for the per-point loop baseline")
    ap.add_argument("--blender-side", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.blender_side:
        print(json.dumps(blender_side(Path(a.blender_side), a.naive)))
        return
    import subprocess

    from blendslam.blender_bundle import export_bundle, write_bundle

    n = a.gaussians
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        run = synthetic_run(Path(tmp) / "run", n)
        make_s = time.perf_counter() - t
        p = Path(tmp) / "bundle.npz"
        t = time.perf_counter()
        subprocess.run([sys.executable, "-m", "blendslam", "blender", "export", "--run", run, "--out", p], check=True,
                       capture_output=True, cwd=ROOT)
        export_s = time.perf_counter() - t
        t = time.perf_counter()
        write_bundle(export_bundle(run), Path(tmp) / "again.npz")
        export_inproc_s = time.perf_counter() - t
        size_mb = p.stat().st_size / 2**20
        r = subprocess.run([sys.executable, __file__, "--blender-side", str(p), "--naive", str(a.naive)], check=True,
                           capture_output=True, text=True, cwd=ROOT)
        bs = json.loads(r.stdout.strip().splitlines()[-1])
    import_s = bs["read_s"] + bs["build_s"]
    naive_s = bs["naive_k_s"] * n / bs["naive_k"]
    rows = [("core: blendslam blender export (the add-on's subprocess)", export_s),
            ("  of which load_ply + write .npz (the rest: interpreter, torch)", export_inproc_s),
            ("add-on: read bundle (numpy)", bs["read_s"]),
            ("add-on: mesh + attributes + modifier (foreach_set)", bs["build_s"]),
            ("import in Blender (read + build)", import_s),
            ("click to map (export subprocess + import)", export_s + import_s),
            ("Blender: evaluate ellipsoid instances (geometry nodes)", bs["evaluate_ellipsoids_s"]),
            ("Blender: evaluate points", bs["evaluate_points_s"]),
            (f"baseline: per-point Python loop ({bs['naive_k']} measured, x{n / bs['naive_k']:.0f})", naive_s)]
    print(f"{n} Gaussians (synthetic map made in {make_s:.1f} s; bundle {size_mb:.0f} MB)")
    print(f"{'stage':<66}{'seconds':>10}")
    for name, s in rows:
        print(f"{name:<66}{s:>10.3f}")
    print(f"build: {naive_s / bs['build_s']:.0f}x faster than the per-point loop")
    print(f"memory (Blender side): bpy {bs['rss_bpy_mb']:.0f} MB, after import {bs['rss_after_import_mb']:.0f} MB, "
          f"peak {bs['peak_rss_mb']:.0f} MB")
    print(json.dumps({"gaussians": n, "import_s": round(import_s, 3), "export_subprocess_s": round(export_s, 3),
                      "total_s": round(export_s + import_s, 3), "evaluate_ellipsoids_s": round(bs["evaluate_ellipsoids_s"], 3),
                      "evaluate_points_s": round(bs["evaluate_points_s"], 3), "naive_loop_s": round(naive_s, 1),
                      "import_rss_mb": round(bs["rss_after_import_mb"] - bs["rss_bpy_mb"]),
                      "peak_rss_mb": round(bs["peak_rss_mb"])}))


if __name__ == "__main__":
    main()
