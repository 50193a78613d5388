"""Kill-and-resume: ``kill -9`` a command at random moments, rerun it with ``--resume`` until it
finishes, and compare the result byte for byte with an uninterrupted run of the same command.

    python benchmarks/kill_resume.py [--kills 20] [--seed 0] [--what generate,run]

``generate``: a 60-frame 96x72 indoor sequence (fast preset). ``run``: MonoEM-GS and its naive baseline
on a 24-frame 96x72 room, checkpointing every 2 frames. Kill moments are drawn uniformly over 90% of
the remaining expected time of an uninterrupted run (measured first), so kills land in start-up, in the
first frames, between frames, while files are written and during the final evaluation alike.
Compared: every file but the bookkeeping (``.blendslam.lock``, ``.blendslam-state.json``) and
``timings.json`` (wall-clock times); frames lost = frames of the reference missing in the result.
Prints a table; the last line is JSON: kills, frames_lost and files_differing per command.
"""

from __future__ import annotations

import argparse
import filecmp
import json
import os
import random
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
IGNORED = {".blendslam.lock", ".blendslam-state.json", "timings.json"}


def blendslam(*args) -> list[str]:
    return [sys.executable, "-m", "blendslam", *map(str, args)]


def compare_folders(ref: Path, got: Path) -> tuple[list[str], int]:
    """(files that differ or are missing or extra, frames of ``ref`` missing in ``got``)."""
    bad = []
    for f in sorted(ref.rglob("*")):
        if f.is_dir() or f.name in IGNORED:
            continue
        g = got / f.relative_to(ref)
        if not g.is_file():
            bad.append(f"missing {g.relative_to(got)}")
        elif not filecmp.cmp(f, g, shallow=False):
            bad.append(f"differs {g.relative_to(got)}")
    for g in sorted(got.rglob("*")):
        if g.is_file() and g.name not in IGNORED and not (ref / g.relative_to(got)).exists():
            bad.append(f"extra {g.relative_to(got)}")
    lost = 0
    if (ref / "rgb").is_dir():  # a sequence: frames
        lost = sum(not (got / "rgb" / p.name).is_file() for p in (ref / "rgb").glob("*.png"))
    elif (ref / "trajectory.txt").is_file():  # a run: poses
        n_ref = len([ln for ln in (ref / "trajectory.txt").read_text().splitlines() if ln and ln[0] != "#"])
        n_got = 0
        if (got / "trajectory.txt").is_file():
            n_got = len([ln for ln in (got / "trajectory.txt").read_text().splitlines() if ln and ln[0] != "#"])
        lost = max(0, n_ref - n_got)
    return bad, lost


def kill_and_resume(cmd: list[str], out: Path, n_kills: int, seed: int, env: dict, expected_s: float,
                    max_attempts: int = 200) -> dict:
    """Start ``cmd + [--out out]``; kill it ``n_kills`` times at random moments, each rerun with
    --resume; returns {kills, attempts, returncode, errors}: errors are the one-line refusals met."""
    rng = random.Random(seed)
    kills, attempts, errors, t_done = 0, 0, [], 0.0
    while attempts < max_attempts:
        full = cmd + ["--out", str(out)] + (["--resume"] if attempts else [])
        t0 = time.perf_counter()
        p = subprocess.Popen(full, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT)
        attempts += 1
        if kills < n_kills:
            # over what is left of the work (never less than a start-up), so late kills happen too
            budget = max(2.0, expected_s - t_done)
            try:
                p.wait(timeout=rng.uniform(0.2, 0.9 * budget))
            except subprocess.TimeoutExpired:
                p.kill()
                p.communicate()
                kills += 1
                t_done += max(0.0, time.perf_counter() - t0 - 3.0)  # start-up is redone every time
                continue
        _, err = p.communicate()
        if p.returncode == 0:
            return {"kills": kills, "attempts": attempts, "returncode": 0, "errors": errors}
        errors.append(err.strip().splitlines()[-1] if err.strip() else f"exit {p.returncode}")
        if len(errors) > 3:
            break
    return {"kills": kills, "attempts": attempts, "returncode": 1, "errors": errors}


def measure(what: str, tmp: Path, n_kills: int, seed: int) -> dict:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "2")}
    if what == "generate":
        cmd = blendslam("generate", "indoor", "--frames", 60, "--resolution", "96x72", "--samples", 2,
                        "--no-denoise", "--seed", 2, "--quiet")
    else:
        data = tmp / "room"
        if not data.is_dir():
            subprocess.run(blendslam("generate", "indoor", "--out", data, "--frames", 24, "--resolution", "96x72",
                                     "--samples", 2, "--no-denoise", "--seed", 2, "--quiet"),
                           check=True, env=env, cwd=ROOT, capture_output=True)
        cmd = blendslam("run", "monoem", "--data", data, "--baseline", "naive", "--checkpoint-every", 2, "--quiet")
    ref = tmp / f"{what}_ref"
    t0 = time.perf_counter()
    r = subprocess.run(cmd + ["--out", str(ref)], env=env, cwd=ROOT, capture_output=True, text=True)
    if r.returncode:
        sys.exit(f"kill_resume: the reference {what} failed: {r.stderr.strip().splitlines()[-1:]}")
    expected = time.perf_counter() - t0
    return {"what": what, "reference_s": round(expected, 1),
            **kill_trials(cmd, ref, tmp / f"{what}_killed", n_kills, seed, env, expected)}


def kill_trials(cmd: list[str], ref: Path, got: Path, n_kills: int, seed: int, env: dict, expected_s: float) -> dict:
    """Trials of :func:`kill_and_resume` (each a fresh ``got``, killed and resumed to the end, compared
    with ``ref``) until ``n_kills`` kills have happened: a kill drawn after a job has finished cannot."""
    kills, attempts, trials, errors, bad, lost = 0, 0, 0, [], [], 0
    while kills < n_kills and trials < 4 * n_kills:
        res = kill_and_resume(cmd, got, n_kills - kills, seed + trials, env, expected_s)
        trials += 1
        kills, attempts, errors = kills + res["kills"], attempts + res["attempts"], errors + res["errors"]
        b, lo = compare_folders(ref, got) if res["returncode"] == 0 else (["did not finish"], -1)
        bad += [f"trial {trials}: {x}" for x in b]
        lost = -1 if lo < 0 or lost < 0 else lost + lo
        shutil.rmtree(got, ignore_errors=True)
    return {"kills": kills, "attempts": attempts, "trials": trials, "errors": errors, "frames_lost": lost,
            "files_differing": bad}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--kills", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--what", default="generate,run")
    a = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for what in a.what.split(","):
            rows.append(measure(what, Path(d), a.kills, a.seed))
    print(f"{'command':<10}{'reference s':>13}{'kills':>7}{'trials':>8}{'attempts':>10}{'frames lost':>13}"
          f"{'files differing':>17}")
    for r in rows:
        print(f"{r['what']:<10}{r['reference_s']:>13}{r['kills']:>7}{r['trials']:>8}{r['attempts']:>10}"
              f"{r['frames_lost']:>13}{len(r['files_differing']):>17}")
        for b in r["files_differing"][:10]:
            print(f"    {b}")
        for e in r["errors"]:
            print(f"    refused: {e}")
    print(json.dumps({r["what"]: {k: r[k] for k in ("kills", "trials", "attempts", "frames_lost", "files_differing",
                                                     "errors")}
                      for r in rows}))


if __name__ == "__main__":
    main()
