"""Regression: generate -> each SLAM system -> import into Blender -> compare with a committed baseline.

Runs unchanged both ways:

    .venv/bin/python tests/blender_regression.py [options]                 (the bpy module)
    blender -b --python-exit-code 1 --python tests/blender_regression.py -- [options]   (Blender >= 4.2)

Generating and SLAM run in blendslam's interpreter as subprocesses (``--python``, else
$BLENDSLAM_PYTHON, else this interpreter if it has blendslam, else the checkout's .venv); the import
runs here, in-process, through the add-on's own modules, which need only numpy and bpy (so a
Blender binary's bundled Python is enough). Exit status 0: every metric within tolerance of the
baseline; 1: a regression (each one named); 2: a step failed.

Options: --baseline FILE (default tests/data/blender_regression_baseline.json), --systems
monoem,s3po (default: both; one not in this checkout is reported and skipped, one in the
baseline that fails is a regression), --work DIR (default: a temporary folder), --write-baseline
(store what was measured, keeping the config and tolerances), --json (one JSON object last).
With --suite SUITE --against BENCH_DIR [--bench-out DIR] [--workers N] it runs a benchmark suite
instead and exits as ``blendslam bench compare BENCH_DIR DIR`` does (docs/benchmarks.md).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
DEFAULT_BASELINE = HERE / "data" / "blender_regression_baseline.json"
SYSTEM_NAMES = {"monoem": "MonoEM-GS", "s3po": "S3PO-GS"}


def script_args(argv: list[str]) -> list[str]:
    """Arguments after ``--`` (Blender passes its own before it), else everything after the script."""
    return argv[argv.index("--") + 1:] if "--" in argv else argv[1:]


def find_python(explicit: str | None) -> str:
    for cand in (explicit, os.environ.get("BLENDSLAM_PYTHON")):
        if cand:
            return cand
    import bpy

    if not bpy.app.binary_path:  # the bpy module: this interpreter, if blendslam is installed in it
        try:
            import blendslam.cli  # noqa: F401

            return sys.executable
        except ImportError:
            pass
    venv = ROOT / ".venv" / "bin" / "python"
    if venv.is_file():
        return str(venv)
    exe = shutil.which("blendslam")
    if exe:
        first = Path(exe).read_text(errors="replace").splitlines()[0]
        if first.startswith("#!"):
            return first[2:].strip().split()[0]
    raise SystemExit("no Python with blendslam found: pass --python")


class StepFailed(Exception):
    pass


def blendslam(py: str, *args, timeout: int = 1800) -> str:
    p = subprocess.run([py, "-m", "blendslam", *map(str, args)], capture_output=True, text=True, timeout=timeout,
                       cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    if p.returncode != 0:
        lines = [ln for ln in p.stderr.strip().splitlines() if ln.strip()] or [f"exit status {p.returncode}"]
        raise StepFailed(lines[-1])
    return p.stdout


def system_available(py: str, system: str) -> bool:
    p = subprocess.run([py, "-m", "blendslam", "run", system, "--help"], capture_output=True, text=True, cwd=ROOT,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})
    return p.returncode == 0


# ------------------------------------------------------------------------------------ in Blender
def import_and_check(py: str, run: Path, work: Path) -> dict:
    """Import the run through the add-on's modules; count what arrived and reproject the Gaussians
    through the imported camera against the pinhole model of the SLAM camera."""
    import bpy
    import numpy as np
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector

    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    from blender_addon.bundle import load_bundle
    from blender_addon.importers import import_run, run_objects

    bundle_p = work / f"{run.name}.npz"
    blendslam(py, "blender", "export", "--run", run, "--out", bundle_p)
    b = load_bundle(bundle_p)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    res = import_run(b, scene, parts=("map", "trajectory", "gt"))
    key = b.info["run"]
    (m,) = run_objects(key, "map")
    cam = next(o for o in run_objects(key, "trajectory") if o.type == "CAMERA")
    K = b.info["camera"]
    row = int(b.keyframe_rows[len(b.keyframe_rows) // 2]) if len(b.keyframe_rows) else 0
    T = b.T_world_cam[row]
    p_cam = (b.means.astype(np.float64) - T[:3, 3]) @ T[:3, :3]
    vis = p_cam[:, 2] > 0.1
    uv = np.stack([K["fx"] * p_cam[:, 0] / p_cam[:, 2] + K["cx"], K["fy"] * p_cam[:, 1] / p_cam[:, 2] + K["cy"]], 1)
    vis &= (uv[:, 0] > 0) & (uv[:, 0] < K["width"]) & (uv[:, 1] > 0) & (uv[:, 1] < K["height"])
    idx = np.nonzero(vis)[0][:200]
    scene.frame_set(int(b.frame_ids[row]))
    bpy.context.view_layer.update()
    Mw = np.array(m.matrix_world)
    err = 0.0
    for i in idx:
        w = Mw[:3, :3] @ b.means[i].astype(np.float64) + Mw[:3, 3]
        ndc = world_to_camera_view(scene, cam, Vector(w.tolist()))
        err = max(err, abs(ndc.x * K["width"] - 0.5 - uv[i, 0]), abs((1 - ndc.y) * K["height"] - 0.5 - uv[i, 1]))
    return {"imported_gaussians": len(m.data.vertices), "imported_objects": sum(len(v) for v in res["objects"].values()),
            "reprojection_px": float(err), "reprojected": int(len(idx))}


# ------------------------------------------------------------------------------------ comparison
def compare(measured: dict, baseline: dict, systems=None) -> list[str]:
    """Regressions of ``measured`` {system: {metric: value} | {"error": text}} against the baseline
    (of the baseline's systems among ``systems``, default all)."""
    tol = baseline["tolerances"]
    out = []
    for system, base in baseline["systems"].items():
        if systems is not None and system not in systems:
            continue
        got = measured.get(system)
        if got is None:
            out.append(f"{system}: not measured (in the baseline)")
            continue
        if "error" in got:
            out.append(f"{system}: failed: {got['error']}")
            continue
        for metric, ref in base.items():
            t = tol.get(metric)
            if t is None:
                continue
            if metric not in got:
                out.append(f"{system}: {metric} missing (baseline {ref})")
                continue
            v, slack = float(got[metric]), t.get("abs", 0.0) + t.get("rel", 0.0) * abs(float(ref))
            bad = {"lower": v > ref + slack, "higher": v < ref - slack, "equal": abs(v - ref) > slack}[t["direction"]]
            if bad:
                out.append(f"{system}: {metric} {v:.6g} vs baseline {ref:.6g} ({t['direction']} is better, "
                           f"tolerance {slack:.3g})")
    return out


def sequence_for(py: str, cfg: dict, system: str, work: Path) -> Path:
    """The generated sequence a system runs on: ``cfg["kinds"][system]`` (indoor for MonoEM-GS,
    outdoor for S3PO-GS), else ``cfg["kind"]``; made once per kind in ``work``, its length and surface
    density per kind where ``frames_by_kind`` / ``surface_density_by_kind`` name it (the indoor path
    must outrun its own error: a 10-frame, 15 cm walk leaves the Sim(3) scale to noise)."""
    kind = cfg.get("kinds", {}).get(system, cfg["kind"])
    seq = work / ("seq" if kind == cfg["kind"] else f"seq-{kind}")
    if not (seq / "meta.json").is_file():
        blendslam(py, "generate", kind, "--frames", cfg.get("frames_by_kind", {}).get(kind, cfg["frames"]), "--resolution", cfg["resolution"],
                  "--samples", cfg["samples"], "--no-denoise", "--seed", cfg["seed"],
                  "--surface-density", cfg.get("surface_density_by_kind", {}).get(kind, cfg["surface_density"]),
                  "--quiet", "--out", seq)
    return seq


def measure(py: str, cfg: dict, systems: list[str], work: Path) -> tuple[dict, dict]:
    measured, notes = {}, {}
    for system in systems:
        if not system_available(py, system):
            notes[system] = "not in this checkout (blendslam run has no such system): skipped"
            continue
        seq = sequence_for(py, cfg, system, work)
        run = work / f"run-{system}"
        sets = [a for k, v in cfg.get("set", {}).get(system, {}).items() for a in ("--set", f"{k}={json.dumps(v)}")]
        shutil.rmtree(run, ignore_errors=True)  # the last measurement's run: this one replaces it whole
        try:
            out = blendslam(py, "run", system, "--data", seq, "--out", run, *sets, "--quiet", "--json")
            table = json.loads(out.strip().splitlines()[-1])
            r = table.get(SYSTEM_NAMES[system]) or next(iter(table.values()))
            keep = ("ate_rmse_m", "ate_pct_path", "scale_error", "accuracy_m", "completion_m", "f1_20cm", "psnr", "miou", "gaussians",
                    "lost")
            got = {k: float(r[k]) for k in keep if isinstance(r.get(k), (int, float))}
            got.update(import_and_check(py, run, work))
            got["imported_all"] = float(got["imported_gaussians"] == got.get("gaussians"))
            measured[system] = got
        except (StepFailed, subprocess.TimeoutExpired, ValueError, KeyError) as e:
            measured[system] = {"error": f"{type(e).__name__}: {e}"}
    return measured, notes


def suite_regression(py: str, suite: str, against: str, out: Path, workers: int) -> int:
    """A benchmark suite instead of the single-sequence baseline: ``blendslam bench SUITE`` into
    ``out`` (the same folder again resumes), then ``blendslam bench compare AGAINST OUT``; its exit
    code (1: a regression) is this script's."""
    p = subprocess.run([py, "-m", "blendslam", "bench", suite, "--out", str(out), "--workers", str(workers), "--quiet"],
                       capture_output=True, text=True, cwd=ROOT)
    print(p.stdout, end="")
    if p.returncode not in (0, 1):  # 1: the suite ran, with failed jobs (compare reports them)
        print(f"blender_regression: error: bench {suite}: {p.stderr.strip().splitlines()[-1:] or p.returncode}",
              file=sys.stderr)
        return 2
    c = subprocess.run([py, "-m", "blendslam", "bench", "compare", str(against), str(out)], capture_output=True,
                       text=True, cwd=ROOT)
    print(c.stdout, end="")
    if c.returncode not in (0, 1):
        print(f"blender_regression: error: bench compare: {c.stderr.strip()}", file=sys.stderr)
        return 2
    print("PASS" if c.returncode == 0 else "FAIL (see the compare table)")
    return c.returncode


def main(argv: list[str]) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="blender_regression.py", description=__doc__.splitlines()[0])
    p.add_argument("--python", default=None)
    p.add_argument("--baseline", default=str(DEFAULT_BASELINE))
    p.add_argument("--systems", default="monoem,s3po")
    p.add_argument("--work", default=None)
    p.add_argument("--write-baseline", action="store_true")
    p.add_argument("--json", action="store_true")
    p.add_argument("--suite", default=None, help="a benchmark suite, compared with --against (a bench folder)")
    p.add_argument("--against", default=None, help="the reference bench folder for --suite")
    p.add_argument("--bench-out", default=None, help="where --suite runs (default: WORK/bench-SUITE)")
    p.add_argument("--workers", type=int, default=1)
    a = p.parse_args(argv)
    py = find_python(a.python)
    if a.suite or a.against:
        if not (a.suite and a.against):
            print("blender_regression: error: --suite and --against go together", file=sys.stderr)
            return 2
        out = Path(a.bench_out or Path(a.work or tempfile.mkdtemp(prefix="blendslam_regression_")) / f"bench-{a.suite}")
        return suite_regression(py, a.suite, a.against, out, a.workers)
    baseline = json.loads(Path(a.baseline).read_text())
    systems = [s.strip() for s in a.systems.split(",") if s.strip()]
    tmp = None
    if a.work is None:
        tmp = tempfile.mkdtemp(prefix="blendslam_regression_")
    work = Path(a.work or tmp)
    work.mkdir(parents=True, exist_ok=True)
    try:
        measured, notes = measure(py, baseline["config"], systems, work)
    except (StepFailed, subprocess.TimeoutExpired) as e:
        print(f"blender_regression: error: {e}", file=sys.stderr)
        return 2
    finally:
        if tmp:
            shutil.rmtree(tmp, ignore_errors=True)
    import bpy

    print(f"blender {bpy.app.version_string} ({'binary' if bpy.app.binary_path else 'bpy module'}), "
          f"blendslam python {py}")
    for system, got in measured.items():
        base = baseline["systems"].get(system, {})
        print(f"{system}:")
        if "error" in got:
            print(f"  error: {got['error']}")
            continue
        for k, v in got.items():
            ref = base.get(k)
            print(f"  {k:<20} {v:>12.6g}" + (f"   baseline {ref:>12.6g}" if ref is not None else ""))
    for system, note in notes.items():
        print(f"{system}: {note}")
    if a.write_baseline:
        baseline["systems"].update({s: {k: v for k, v in got.items()} for s, got in measured.items() if "error" not in got})
        baseline["measured_with"] = f"blender {bpy.app.version_string}"
        Path(a.baseline).write_text(json.dumps(baseline, indent=2) + "\n")
        print(f"baseline written: {a.baseline}")
        problems = []
    else:
        problems = compare(measured, baseline, systems)
    for line in problems:
        print(f"REGRESSION {line}")
    print("PASS" if not problems else f"FAIL ({len(problems)} regressions)")
    if a.json:
        print(json.dumps({"measured": measured, "notes": notes, "regressions": problems}))
    return 1 if problems else 0


if __name__ == "__main__":
    code = main(script_args(sys.argv))
    sys.stdout.flush()
    sys.exit(code)
