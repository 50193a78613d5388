"""``blendslam bench``: suite files, the smoke suite locally and on a local Ray cluster (a worker
killed mid-job), resume after kills, failures recorded, the report, compare, the bench folder's
refusals. The smoke runs share one sequence cache, as suites do."""

from __future__ import annotations

import json
import math
import os
import random
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tests.conftest import ROOT, run_cli

from blendslam.bench.runner import TIMING_KEYS
from blendslam.bench.suite import SuiteError, load_suite, parse_suite

SMOKE_ARGS = ["--threads", "1"]  # one thread per job everywhere: local and Ray runs compare bit for bit

TINY_SUITE = """
name = "tiny"
description = "one 6-frame room, a job that works and one whose prior does not exist"
[[matrix]]
axes = { kind = "indoor", seed = 3, frames = 6, resolution = "64x48", samples = 2, denoise = false, surface_density = 40.0 }
systems = [ { system = "monoem", name = "ok" }, { system = "monoem", name = "broken", prior = "precomputed:/nonexistent/prior" } ]
"""


def _env(cache: Path) -> dict:
    return {**os.environ, "PYTHONPATH": str(ROOT), "BLENDSLAM_CACHE": str(cache)}


def _bench_cmd(*args) -> list[str]:
    return [sys.executable, "-m", "blendslam", "bench", *map(str, args)]


def _results(out: Path) -> dict:
    return {p.stem: json.loads(p.read_text()) for p in sorted((out / "results").glob("*.json"))}


def _quality(res: dict) -> dict:
    """A result's figures that do not measure the machine (time, memory)."""
    return {name: {k: v for k, v in m.items() if k not in TIMING_KEYS} for name, m in res["variants"].items()}


def _same(a: float, b: float) -> bool:
    return a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))


def _assert_same_metrics(ref: dict, got: dict) -> None:
    assert set(ref) == set(got), (sorted(ref), sorted(got))
    for jid in ref:
        qa, qb = _quality(ref[jid]), _quality(got[jid])
        assert set(qa) == set(qb), jid
        for v in qa:
            diff = {k: (qa[v][k], qb[v].get(k)) for k in qa[v] if not _same(qa[v][k], qb[v].get(k))}
            assert not diff, (jid, v, diff)


@pytest.fixture(scope="module")
def bench_cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("bench_cache")


@pytest.fixture(scope="module")
def smoke_local(tmp_path_factory, bench_cache):
    out = tmp_path_factory.mktemp("bench") / "smoke-local"
    p = subprocess.run(_bench_cmd("smoke", "--out", out, "--workers", 2, *SMOKE_ARGS, "--cache", bench_cache,
                                  "--json", "--quiet"),
                       capture_output=True, text=True, timeout=900, env=_env(bench_cache), cwd=ROOT)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    return out, p


# -- suite files ------------------------------------------------------------------------------------
def test_builtin_suites_expand_to_the_documented_jobs():
    smoke, indoor, outdoor = load_suite("smoke"), load_suite("indoor"), load_suite("outdoor")
    assert sorted((j.system, j.sequence["kind"], j.sequence["seed"]) for j in smoke.jobs) == [
        ("monoem", "indoor", 1), ("monoem", "indoor", 2), ("s3po", "outdoor", 1), ("s3po", "outdoor", 2)]
    assert len(indoor.jobs) == 12 and {(j.sequence["seed"], j.sequence["texture"]) for j in indoor.jobs} == {
        (s, t) for s in range(1, 7) for t in ("rich", "poor")}
    assert all(j.sequence["frames"] == 100 and (j.sequence["width"], j.sequence["height"]) == (320, 240)
               and j.run["baselines"] == ["naive"] for j in indoor.jobs)
    assert len(outdoor.jobs) == 4 and all(j.sequence["frames"] == 200 and j.run["ablations"] == ["scale-alignment"]
                                          and j.run["baselines"] == ["naive"] for j in outdoor.jobs)
    # a job's id is its content: the same job in another suite file is the same id (its result is reused)
    again = parse_suite(Path(indoor.path).read_text().replace('name = "indoor"', 'name = "mine"'), "mine.toml")
    assert [j.id for j in again.jobs] == [j.id for j in indoor.jobs]
    # indoor-draws: the same rooms, each with run seeds 0-2; its run-seed-0 jobs are indoor's (the same content hash)
    draws = load_suite("indoor-draws")
    assert len(draws.jobs) == 36 and sorted((j.sequence["seed"], j.sequence["texture"], j.run["seed"]) for j in draws.jobs) == sorted(
        (s, t, r) for s in range(1, 7) for t in ("rich", "poor") for r in range(3))
    assert {j.id.rsplit("-", 1)[1] for j in draws.jobs if j.run["seed"] == 0} == {j.id.rsplit("-", 1)[1] for j in indoor.jobs}


def test_set_overrides_and_run_axes_change_the_job():
    base = 'name = "x"\n[[matrix]]\naxes = { kind = "indoor", seed = [1, 2], frames = 10, prior = ["simulated:mapanything", "simulated:mast3r"] }\n'
    s = parse_suite(base + 'systems = [ { system = "monoem" } ]\n')
    assert len(s.jobs) == 4 and {j.run["prior"] for j in s.jobs} == {"simulated:mapanything", "simulated:mast3r"}
    assert len({j.id for j in s.jobs}) == 4 and all("prior" in j.axes for j in s.jobs)
    s2 = parse_suite(base + 'systems = [ { system = "monoem", set = { point_stride = 8 } } ]\n')
    assert {j.id for j in s2.jobs}.isdisjoint({j.id for j in s.jobs})
    assert all(j.run["set"] == {"point_stride": 8} for j in s2.jobs)


def test_sensor_effect_axes_reach_the_sequence_and_off_is_the_plain_sequence():
    """blur / rolling_shutter / exposure / noise / distortion axes set the generator's effects; "off" (or 0,
    false) is the effect-free sequence, the same job as a suite without the axis."""
    base = 'name = "x"\n[[matrix]]\naxes = { kind = "outdoor", seed = 1, frames = 10, %s }\nsystems = [ { system = "s3po" } ]\n'
    plain = parse_suite(base % 'resolution = "128x96"').jobs
    s = parse_suite(base % 'resolution = "128x96", blur = ["off", 0.5], exposure = [false, "1"], noise = [0, "4000:3"]')
    assert len(s.jobs) == 8 and len({j.id for j in s.jobs}) == 8
    off = [j for j in s.jobs if j.axes == {"blur": "off", "exposure": False, "noise": 0}]
    assert len(off) == 1 and off[0].id.split("-")[-1] == plain[0].id.split("-")[-1]  # the same sequence and run
    on = [j for j in s.jobs if j.axes == {"blur": 0.5, "exposure": "1", "noise": "4000:3"}][0]
    assert on.sequence["motion_blur"] == 0.5 and on.sequence["exposure"] and on.sequence["noise"] == [4000.0, 3.0]
    rs = parse_suite(base % 'resolution = "128x96", rolling_shutter = [0.5]').jobs[0]
    assert rs.sequence["rolling_shutter"] == 0.5
    ds = parse_suite(base % 'resolution = "128x96", distortion = ["-0.1,0.01"]').jobs[0]
    assert ds.sequence["distortion"][:2] == [-0.1, 0.01]
    with pytest.raises(SuiteError, match="motion-blur"):
        parse_suite(base % 'blur = [2.0]')


def test_dynamic_and_mask_axes():
    """dynamic = N moving objects (0 / "off": the static world, the plain job); mask = "oracle" sets the run's
    mask ("none": the run without the axis); a bad value fails when the suite is read."""
    base = 'name = "x"\n[[matrix]]\naxes = { kind = "outdoor", seed = 1, frames = 10, %s }\nsystems = [ { system = "s3po" } ]\n'
    plain = parse_suite(base % 'resolution = "128x96"').jobs[0]
    s = parse_suite(base % 'resolution = "128x96", dynamic = [0, 4], mask = ["none", "oracle"]').jobs
    assert len(s) == 4 and len({j.id for j in s}) == 4
    off = [j for j in s if j.axes == {"dynamic": 0, "mask": "none"}][0]
    assert off.id.split("-")[-1] == plain.id.split("-")[-1] and "dynamic" not in off.sequence
    on = [j for j in s if j.axes == {"dynamic": 4, "mask": "oracle"}][0]
    assert on.sequence["dynamic"] == 4 and on.run["set"] == {"mask": "oracle"}
    with pytest.raises(SuiteError, match="dynamic"):
        parse_suite(base % 'dynamic = [99]')
    with pytest.raises(SuiteError, match="mask"):
        parse_suite(base % 'mask = ["magic"]')


@pytest.mark.parametrize("text, msg", [
    ("name = 'x'", "needs at least one [[matrix]]"),
    ("[[matrix]]\naxes = { kind = 'indoor' }\nsystems = [ { system = 'orbslam' } ]", "unknown system 'orbslam'"),
    ("[[matrix]]\naxes = { kind = 'indoor', seeds = [1] }\nsystems = [ { system = 'monoem' } ]", "unknown key 'seeds'"),
    ("[[matrix]]\naxes = { kind = 'indoor', seed = [] }\nsystems = [ { system = 'monoem' } ]", "axis seed is an empty list"),
    ("[[matrix]]\naxes = { kind = 'indoor' }\nsystems = [ { system = 'monoem', set = { point_strid = 2 } } ]",
     "did you mean point_stride"),
    ("[[matrix]]\naxes = { kind = 'indoor' }\nsystems = [ { system = 'monoem', ablations = ['scale-alignment'] } ]",
     "system 1"),
    ("[[matrix]]\naxes = { kind = 'cave' }\nsystems = [ { system = 'monoem' } ]", "unknown scene kind 'cave'"),
    ("[[matrix]]\naxes = { kind = 'indoor', resolution = '320by240' }\nsystems = [ { system = 'monoem' } ]",
     "bad resolution"),
    ("[[matrix]\n", "not valid TOML"),
    ("[[matrix]]\naxes = { kind = 'indoor' }\nsystems = [ { system = 'monoem' } ]\n"
     "[[matrix]]\naxes = { kind = 'indoor' }\nsystems = [ { system = 'monoem' } ]", "appears twice"),
    ("[[matrix]]\naxes = { kind = 'indoor' }\nsystems = [ { system = 'monoem' } ]\n[compare.thresholds]\nf1_5cm = 'a'",
     "takes a number"),
])
def test_bad_suite_files_are_one_line_errors(text, msg):
    with pytest.raises(SuiteError) as e:
        parse_suite(text, "bad.toml")
    assert msg in str(e.value) and "\n" not in str(e.value), str(e.value)


def test_unknown_suite_and_unreadable_folders_are_one_line(tmp_path):
    for args, msg in ((["bench", "nosuch", "--out", tmp_path / "o"], "unknown suite 'nosuch'"),
                      (["bench", "report", tmp_path], "not a bench folder"),
                      (["bench", "compare", tmp_path, tmp_path / "x"], "not a bench folder"),
                      (["bench", "smoke", "--out", tmp_path / "o", "--ray", "--workers", "2"], "--workers is for local")):
        p = run_cli(*args, timeout=120)
        assert p.returncode == 2 and msg in p.stderr and "Traceback" not in p.stderr, (args, p.stderr)
        assert len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert not (tmp_path / "o").exists()


def test_a_folder_of_another_suite_or_other_code_is_refused(tmp_path):
    from slam_core.io.outdir import mark

    out = tmp_path / "b"
    out.mkdir()
    mark(out, "bench", "complete", suite="indoor", code={"slam_core": "x", "generator": "y"})
    p = run_cli("bench", "smoke", "--out", out, timeout=120)
    assert p.returncode == 2 and "holds the results of suite 'indoor'" in p.stderr, p.stderr
    mark(out, "bench", "writing", suite="smoke", code={"slam_core": "0123", "generator": "y"})
    p = run_cli("bench", "smoke", "--out", out, timeout=120)
    assert p.returncode == 2 and "made by other code (slam_core 0123" in p.stderr, p.stderr
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "notes.txt").write_text("mine")
    p = run_cli("bench", "smoke", "--out", tmp_path / "foreign", timeout=120)
    assert p.returncode == 2 and "not written by blendslam" in p.stderr, p.stderr


def test_a_non_finite_trajectory_error_is_a_failed_job(monkeypatch, tmp_path):
    import slam_core.slam.driver as driver

    from blendslam.bench import jobs

    monkeypatch.setattr(jobs, "ensure_sequence", lambda seq, cache, threads, log=None: (tmp_path, 0.0))
    monkeypatch.setattr(driver, "run_variants", lambda *a, **k: {"MonoEM-GS": {"ate_rmse_m": float("nan")}})
    job = load_suite("smoke").jobs[0].to_dict()
    res = jobs.run_job(job, str(tmp_path), str(tmp_path), 1)
    assert res["status"] == "failed" and "non-finite or missing ATE" in res["error"], res


# -- the smoke suite --------------------------------------------------------------------------------
def test_smoke_locally_results_report_and_json(smoke_local):
    out, p = smoke_local
    res = _results(out)
    assert len(res) == 4 and all(r["status"] == "ok" for r in res.values()), {k: r["error"] for k, r in res.items()}
    for r in res.values():
        names = set(r["variants"])
        assert names == ({"MonoEM-GS", "naive"} if r["job"]["system"] == "monoem"
                         else {"S3PO-GS", "naive", "w/o scale-alignment"}), names
        for m in r["variants"].values():
            assert math.isfinite(m["ate_rmse_m"]) and m["s_per_frame"] > 0 and m["peak_rss_mb"] > 50
        assert set(r["thumbs"]) == {"sequence", "trajectory"} and r["threads"] == 1
    lines = p.stdout.strip().splitlines()
    assert sum(ln.startswith("[") and "/4]" in ln for ln in lines) == 4  # one line per finished job
    agg = json.loads(lines[-1])
    assert agg["done"] == 4 and agg["failed"] == 0 and agg["complete"]
    mono = agg["aggregate"]["monoem"]["variants"]
    assert set(mono) == {"MonoEM-GS", "naive"} and mono["MonoEM-GS"]["ate_rmse_m"]["n"] == 2
    s = mono["MonoEM-GS"]["ate_rmse_m"]
    vals = sorted(r["variants"]["MonoEM-GS"]["ate_rmse_m"] for r in res.values() if r["job"]["system"] == "monoem")
    assert s["median"] == pytest.approx(sum(vals) / 2) and s["worst"] == vals[-1]
    assert agg["aggregate"]["s3po"]["variants"]["S3PO-GS"]["psnr"]["worst"] == min(
        r["variants"]["S3PO-GS"]["psnr"] for r in res.values() if r["job"]["system"] == "s3po")
    assert set(agg["by_axis"]) == {"seed"}
    html = (out / "report.html").read_text()
    md = (out / "report.md").read_text()
    assert html.count("data:image/png;base64,") >= 8 + 4  # 8 thumbnails + box plots
    assert "src='report_plots" not in html and "w/o scale-alignment" in html
    assert "| ATE (cm) |" in md and "## By seed" in md and "4 of 4 jobs done, 0 failed" in md
    for line in md.splitlines():
        if line.startswith("![") and "](" in line:
            assert (out / line.split("](")[1].rstrip(")")).is_file(), line
    # bench report: the same aggregate again, as its last line
    p2 = run_cli("bench", "report", out, "--json", timeout=300)
    assert p2.returncode == 0, p2.stderr
    assert json.loads(p2.stdout.strip().splitlines()[-1])["aggregate"] == agg["aggregate"]


def test_the_same_command_again_redoes_nothing_and_the_cache_is_shared(smoke_local, bench_cache, tmp_path):
    out, _ = smoke_local
    before = {k: r["finished"] for k, r in _results(out).items()}
    p = subprocess.run(_bench_cmd("smoke", "--out", out, "--workers", 2, *SMOKE_ARGS, "--cache", bench_cache,
                                  "--quiet"), capture_output=True, text=True, timeout=300, env=_env(bench_cache), cwd=ROOT)
    assert p.returncode == 0 and "4 already done, 0 to run" in p.stdout, p.stdout + p.stderr
    assert {k: r["finished"] for k, r in _results(out).items()} == before
    assert len([d for d in bench_cache.iterdir() if d.is_dir()]) == 4  # one entry per sequence, every run shares it


def test_compare_finds_a_regressed_sequence_and_a_missing_job(smoke_local, tmp_path):
    out, _ = smoke_local
    p = run_cli("bench", "compare", out, out, "--json", timeout=300)
    assert p.returncode == 0 and "no regression" in p.stdout, p.stdout + p.stderr
    worse = tmp_path / "worse"
    shutil.copytree(out, worse)
    rp = sorted((worse / "results").glob("monoem-*.json"))[0]
    r = json.loads(rp.read_text())
    r["variants"]["MonoEM-GS"]["ate_rmse_m"] *= 3.0
    rp.write_text(json.dumps(r))
    p = run_cli("bench", "compare", out, worse, "--json", timeout=300)
    assert p.returncode == 1 and "regressed" in p.stdout, p.stdout + p.stderr
    res = json.loads(p.stdout.strip().splitlines()[-1])
    row = next(x for x in res["rows"] if x["variant"] == "MonoEM-GS" and x["metric"] == "ate_rmse_m")
    assert [w["sequence"] for w in row["worse"]] == [r["job"]["label"]]
    assert not any(x["worse"] for x in res["rows"] if x is not row)  # nothing else moved
    rp.unlink()
    p = run_cli("bench", "compare", out, worse, timeout=300)
    assert p.returncode == 1 and f"missing in new: {rp.stem}" in p.stdout, p.stdout


def test_a_failed_job_is_recorded_and_the_suite_goes_on(tmp_path, bench_cache):
    suite = tmp_path / "tiny.toml"
    suite.write_text(TINY_SUITE)
    out = tmp_path / "b"
    p = subprocess.run(_bench_cmd(suite, "--out", out, "--quiet", "--workers", 2), capture_output=True, text=True,
                       timeout=600, env=_env(bench_cache), cwd=ROOT)
    assert p.returncode == 1 and "1 failed" in p.stdout, p.stdout + p.stderr
    res = {r["job"]["name"]: r for r in _results(out).values()}
    # both jobs need the one sequence at the same moment: one generates it, the other waits and reuses it
    gen = sorted(r["generate_s"] for r in res.values())
    assert gen[0] == 0.0 and gen[1] > 0.0 and res["ok"]["sequence_dir"] == res["broken"]["sequence_dir"], gen
    assert res["ok"]["status"] == "ok" and res["broken"]["status"] == "failed"
    assert "/nonexistent/prior" in res["broken"]["error"] and "\n" not in res["broken"]["error"]
    assert "FAILED: " in p.stdout and "Traceback" not in p.stdout + p.stderr
    assert "1 failed" in (out / "report.md").read_text()
    done = res["ok"]["finished"]
    p = subprocess.run(_bench_cmd(suite, "--out", out, "--quiet", "--retry-failed"), capture_output=True, text=True,
                       timeout=600, env=_env(bench_cache), cwd=ROOT)
    assert p.returncode == 1 and "1 already done, 1 to run" in p.stdout, p.stdout
    assert _results(out)[res["ok"]["job"]["id"]]["finished"] == done


def test_killed_three_times_the_suite_completes_with_the_same_results(smoke_local, bench_cache, tmp_path):
    """kill -9, Ctrl-C and kill -9 of the bench (its job processes die or stop with it) at random
    moments, the same command again each time; the results equal the uninterrupted run's."""
    ref, _ = smoke_local
    out = tmp_path / "killed"
    cmd = _bench_cmd("smoke", "--out", out, "--workers", 2, *SMOKE_ARGS, "--cache", bench_cache, "--quiet")
    rng = random.Random(7)
    for sig in (signal.SIGKILL, signal.SIGINT, signal.SIGKILL):  # kill -9, Ctrl-C, kill -9
        # Ctrl-C's disposition as in a terminal: a test run started as a background job (`cmd &`) ignores SIGINT,
        # its children inherit that through exec, and the bench would never see the Ctrl-C (as test_generate's)
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=_env(bench_cache),
                                cwd=ROOT, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        with pytest.raises(subprocess.TimeoutExpired):  # the suite takes far longer than a kill's moment
            proc.wait(timeout=rng.uniform(3.0, 12.0))
        proc.send_signal(sig)
        text = proc.communicate(timeout=240)[0]  # prompt when idle (seconds); generous for a loaded machine
        if sig == signal.SIGINT:  # Ctrl-C: the job processes stop, the bench exits 130 without a traceback
            assert proc.returncode == 130 and "Traceback" not in text, text[-2000:]
        _results(out)  # every result file there is whole
    p = subprocess.run(cmd, capture_output=True, text=True, env=_env(bench_cache), cwd=ROOT, timeout=900)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    got = _results(out)
    assert all(r["status"] == "ok" for r in got.values())
    _assert_same_metrics(_results(ref), got)
    assert not list(out.rglob(".*.tmp*"))  # no half-written file left behind


def test_smoke_on_a_local_ray_cluster_with_a_killed_worker_matches_local(smoke_local, bench_cache, tmp_path):
    """A head and one more worker node on this machine (ray.cluster_utils); one job's Ray worker is
    killed mid-run: Ray retries the task, which resumes the job's run folder; every per-job figure
    equals the local run's."""
    ray = pytest.importorskip("ray")
    from ray.cluster_utils import Cluster

    from slam_core.io.outdir import LOCK_NAME, read_state

    ref, _ = smoke_local
    out = tmp_path / "ray"
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
    try:
        cluster.add_node(num_cpus=1)
        cluster.wait_for_nodes()
        proc = subprocess.Popen(_bench_cmd("smoke", "--out", out, "--ray", cluster.address, *SMOKE_ARGS, "--cache",
                                           bench_cache, "--quiet"),
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=_env(bench_cache), cwd=ROOT)
        killed = {}

        def kill_one():  # the first job seen writing its run folder: its Ray worker gets SIGKILL
            deadline = time.time() + 600
            while time.time() < deadline and proc.poll() is None and not killed:
                for run in sorted((out / "runs").glob("*")) if (out / "runs").is_dir() else []:
                    st = read_state(run) or {}
                    try:
                        pid = json.loads((run / LOCK_NAME).read_text()).get("pid")
                    except (OSError, ValueError):
                        continue
                    if st.get("state") == "writing" and pid and pid != proc.pid:
                        time.sleep(2.0)
                        if (read_state(run) or {}).get("state") == "writing":
                            try:
                                os.kill(pid, signal.SIGKILL)
                            except ProcessLookupError:
                                continue
                            killed[run.name] = pid
                            return
                time.sleep(0.1)

        t = threading.Thread(target=kill_one)
        t.start()
        text = proc.communicate(timeout=900)[0]
        t.join()
    finally:
        cluster.shutdown()
    assert proc.returncode == 0, text[-3000:]
    assert len(killed) == 1, "no worker was killed mid-job"
    got = _results(out)
    assert len(got) == 4 and all(r["status"] == "ok" and r["executor"] == "ray" for r in got.values()), got
    (jid, pid), = killed.items()
    assert got[jid]["pid"] != pid  # the retried task finished the job
    _assert_same_metrics(_results(ref), got)
    print(f"\nray: 2 nodes; killed the worker (pid {pid}) of {jid} mid-run; Ray retried it (pid {got[jid]['pid']}); "
          f"{len(got)} jobs, every per-job figure but time and memory equal to the local run's "
          f"({sum(len(_quality(r)[v]) for r in got.values() for v in r['variants'])} figures)")
    del ray


def test_the_blender_regression_script_runs_a_suite_against_a_bench_folder(smoke_local, bench_cache, tmp_path):
    """tests/blender_regression.py --suite SMOKE --against OLD: the bench (here already finished, so it
    runs nothing), then bench compare; exit 0 against itself, 1 against a folder where a sequence was better."""
    out, _ = smoke_local
    script = [sys.executable, str(ROOT / "tests" / "blender_regression.py"), "--python", sys.executable]
    p = subprocess.run([*script, "--suite", "smoke", "--against", str(out), "--bench-out", str(out)],
                       capture_output=True, text=True, timeout=600, env=_env(bench_cache), cwd=ROOT)
    assert p.returncode == 0 and "4 already done" in p.stdout and "PASS" in p.stdout, p.stdout + p.stderr
    better = tmp_path / "better"
    shutil.copytree(out, better)
    rp = sorted((better / "results").glob("s3po-*.json"))[0]
    r = json.loads(rp.read_text())
    r["variants"]["S3PO-GS"]["psnr"] += 3.0  # the reference was 3 dB better on one drive
    rp.write_text(json.dumps(r))
    p = subprocess.run([*script, "--suite", "smoke", "--against", str(better), "--bench-out", str(out)],
                       capture_output=True, text=True, timeout=600, env=_env(bench_cache), cwd=ROOT)
    assert p.returncode == 1 and "FAIL" in p.stdout and r["job"]["label"] in p.stdout, p.stdout + p.stderr


def test_the_progress_line_gives_every_variant_in_one_unit():
    from blendslam.bench.runner import _short

    line = _short({"status": "ok", "variants": {"S3PO-GS": {"ate_rmse_m": 0.12, "ate_pct_path": 0.15, "psnr": 23.0},
                                                "naive": {"ate_rmse_m": 2.1, "ate_pct_path": 7.3}}})
    assert line == "S3PO-GS: ATE 0.15% PSNR 23 | naive: ATE 7.30%"  # not 12.00 cm beside 7.30 %
    assert _short({"status": "ok", "variants": {"M": {"ate_rmse_m": 0.012}}}) == "M: ATE 1.20 cm"
    assert _short({"status": "failed", "error": "x"}) == "FAILED: x"


def test_breakdown_by_condition_pools_seeds_across_matrices():
    """A suite comparing conditions across matrices (moving objects / masked) gets a "condition" breakdown:
    one row per matrix and non-seed axes, over its seeds; a suite crossing only seeds gets none."""
    from blendslam.bench.report import breakdown, condition_of

    def job(i, matrix, **axes):
        return {"id": f"j{i}", "name": "s3po", "system": "s3po", "matrix": matrix, "axes": axes}

    jobs = [job(0, "street", seed=1, dynamic=0), job(1, "street", seed=2, dynamic=0),
            job(2, "street", seed=1, dynamic=8), job(3, "street", seed=2, dynamic=8),
            job(4, "street-masked", seed=1, mask="oracle"), job(5, "street-masked", seed=2, mask="oracle")]
    ate = [0.10, 0.20, 0.30, 0.50, 0.15, 0.25]
    results = {f"j{i}": {"status": "ok", "variants": {"S3PO-GS": {"ate_rmse_m": a}}} for i, a in enumerate(ate)}
    assert condition_of(jobs[4]) == "street-masked: mask=oracle"
    b = breakdown(jobs, results, ["ate_rmse_m"])
    cond = b["condition"]
    assert list(cond) == ["street: dynamic=0", "street: dynamic=8", "street-masked: mask=oracle"]
    got = {c: cond[c]["s3po"]["variants"]["S3PO-GS"]["ate_rmse_m"] for c in cond}
    assert got["street: dynamic=8"]["median"] == pytest.approx(0.40) and got["street: dynamic=8"]["worst"] == 0.50
    assert got["street-masked: mask=oracle"]["n"] == 2
    seeds_only = [job(i, "m", seed=i) for i in range(3)]
    assert "condition" not in breakdown(seeds_only, {}, ["ate_rmse_m"])
