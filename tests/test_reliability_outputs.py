"""The output-folder discipline (slam_core.io.outdir) kept true: locks, state markers, --force /
--resume, readers refusing unfinished folders, kills at random moments, a full disk, unwritable
places. Every case is marked ``reliability`` and counted in the test summary."""

from __future__ import annotations

import errno
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from slam_core.io.outdir import LOCK_NAME, STATE_NAME, FolderError, OutputFolder, read_state, require_complete
from tests.conftest import ROOT, run_cli

pytestmark = pytest.mark.reliability

GEN_TINY = ("--resolution", "64x48", "--samples", 2, "--no-denoise", "--quiet")


def _kill_resume():
    spec = importlib.util.spec_from_file_location("kill_resume", ROOT / "benchmarks" / "kill_resume.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def one_line_error(r, cmd: str, *needles: str) -> str:
    """Exit 2, exactly one line on stderr, ``blendslam CMD: error: ...`` holding every needle."""
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2, (r.returncode, r.stderr[-1500:])
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr[-1500:]
    assert lines[0].startswith(f"blendslam {cmd}: error: "), lines[0]
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    """20 indoor frames at 96x72: long enough to kill a run in the middle."""
    out = tmp_path_factory.mktemp("rel") / "room"
    r = run_cli("generate", "indoor", "--out", out, "--frames", 20, "--seed", 2, "--resolution", "96x72",
                "--samples", 2, "--no-denoise", "--quiet")
    assert r.returncode == 0, r.stderr
    return out


@pytest.fixture(scope="module")
def finished_run(room, tmp_path_factory):
    out = tmp_path_factory.mktemp("rel") / "run"
    r = run_cli("run", "monoem", "--data", room, "--out", out, "--quiet", "--features", "none")
    assert r.returncode == 0, r.stderr
    return out


# ------------------------------------------------------------------------ the folder itself
def test_a_second_writer_is_refused_naming_the_holder(tmp_path):
    with OutputFolder(tmp_path / "o", "run"):
        with pytest.raises(FolderError, match=rf"being written by pid {os.getpid()} "):
            OutputFolder(tmp_path / "o", "run").__enter__()
    with OutputFolder(tmp_path / "o", "run", resume=True) as od:  # released: an interrupted folder now
        assert od.resuming


def test_a_killed_writer_leaves_its_lock_free(tmp_path):
    code = ("import sys, time; from slam_core.io.outdir import OutputFolder\n"
            "od = OutputFolder(sys.argv[1], 'run').__enter__(); print('held', flush=True); time.sleep(60)")
    p = subprocess.Popen([sys.executable, "-c", code, str(tmp_path / "o")], stdout=subprocess.PIPE, text=True,
                         cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert p.stdout.readline().strip() == "held"
    with pytest.raises(FolderError, match=rf"being written by pid {p.pid}"):
        OutputFolder(tmp_path / "o", "run", resume=True).__enter__()
    p.kill()
    p.wait()
    with OutputFolder(tmp_path / "o", "run", resume=True) as od:
        assert od.resuming and od.previous["state"] == "writing"


def test_finished_needs_force_and_force_replaces_whole(tmp_path):
    with OutputFolder(tmp_path / "o", "run") as od:
        (tmp_path / "o" / "old.txt").write_text("old")
        od.complete()
    with pytest.raises(FolderError, match="already holds a finished run; add --force"):
        OutputFolder(tmp_path / "o", "run").__enter__()
    with OutputFolder(tmp_path / "o", "run", force=True):
        assert not (tmp_path / "o" / "old.txt").exists() and read_state(tmp_path / "o")["state"] == "writing"


def test_interrupted_needs_resume_or_force(tmp_path):
    with pytest.raises(KeyboardInterrupt), OutputFolder(tmp_path / "o", "run"):
        (tmp_path / "o" / "part.txt").write_text("x")
        raise KeyboardInterrupt
    with pytest.raises(FolderError, match="holds an interrupted run; add --resume"):
        OutputFolder(tmp_path / "o", "run").__enter__()
    with OutputFolder(tmp_path / "o", "run", resume=True) as od:
        assert od.resuming and (tmp_path / "o" / "part.txt").exists()


@pytest.mark.parametrize("case", ["foreign", "other-kind", "file"])
def test_foreign_places_are_refused(tmp_path, case):
    p = tmp_path / "o"
    if case == "file":
        p.write_text("x")
        msg = "exists and is not a folder"
    else:
        p.mkdir()
        (p / "notes.txt").write_text("mine")
        msg = "not written by blendslam"
        if case == "other-kind":
            (p / STATE_NAME).write_text(json.dumps({"kind": "sequence", "state": "complete"}))
            msg = "holds a sequence folder, not a run folder"
    with pytest.raises(FolderError, match=msg):
        OutputFolder(p, "run", resume=True).__enter__()
    if case != "file":
        assert (p / "notes.txt").read_text() == "mine"


def test_a_failure_in_a_fresh_folder_leaves_nothing(tmp_path):
    with pytest.raises(ValueError), OutputFolder(tmp_path / "o", "run"):
        (tmp_path / "o" / "half.txt").write_text("x")
        raise ValueError("boom")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("state, msg", [(None, "no .blendslam-state.json"), ("writing", "was not finished"),
                                        ("garbage", "unreadable"), ("other", "not a run folder")])
def test_readers_refuse_unfinished_folders(tmp_path, state, msg):
    p = tmp_path / "r"
    p.mkdir()
    if state == "garbage":
        (p / STATE_NAME).write_text("{not json")
    elif state == "other":
        (p / STATE_NAME).write_text(json.dumps({"kind": "prior", "state": "complete"}))
    elif state:
        (p / STATE_NAME).write_text(json.dumps({"kind": "run", "state": state}))
    with pytest.raises(FolderError, match=msg):
        require_complete(p, "run")


# ------------------------------------------------------------------------ generate
def test_two_generates_into_one_empty_folder(tmp_path):
    """The second writer is refused at once, naming the first; the first finishes a valid sequence."""
    out = tmp_path / "seq"
    out.mkdir()
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    first = subprocess.Popen([sys.executable, "-m", "blendslam", "generate", "indoor", "--out", str(out), "--frames",
                              "30", "--seed", "1", *map(str, GEN_TINY)], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    t0 = time.time()
    while read_state(out) is None and time.time() - t0 < 60:
        time.sleep(0.05)
    second = run_cli("generate", "indoor", "--out", out, "--frames", 6, "--seed", 2, *GEN_TINY)
    one_line_error(second, "generate", f"being written by pid {first.pid}")
    _, err = first.communicate(timeout=300)
    assert first.returncode == 0, err
    meta = json.loads((out / "meta.json").read_text())
    assert meta["seed"] == 1 and meta["complete"] and len(list((out / "rgb").glob("*.png"))) == 30


def test_generate_into_a_finished_folder_and_force(tmp_path):
    out = tmp_path / "seq"
    assert run_cli("generate", "indoor", "--out", out, "--frames", 3, *GEN_TINY).returncode == 0
    one_line_error(run_cli("generate", "indoor", "--out", out, "--frames", 3, *GEN_TINY), "generate", "--force")
    assert run_cli("generate", "indoor", "--out", out, "--frames", 3, "--resume", *GEN_TINY).returncode == 0
    r = run_cli("generate", "indoor", "--out", out, "--frames", 4, "--seed", 3, "--force", *GEN_TINY)
    assert r.returncode == 0, r.stderr
    assert json.loads((out / "meta.json").read_text())["seed"] == 3 and len(list((out / "rgb").iterdir())) == 4
    one_line_error(run_cli("generate", "indoor", "--out", out, "--frames", 4, "--force", "--resume", *GEN_TINY),
                   "generate", "exclude each other")


def test_resume_of_a_generate_killed_before_its_first_frame(tmp_path):
    """Killed right after taking the folder (before meta.json or while rgb/ and scene_points.ply are
    written): --resume finishes it and the result equals an uninterrupted one."""
    kr = _kill_resume()
    ref, out = tmp_path / "ref", tmp_path / "seq"
    assert run_cli("generate", "indoor", "--out", ref, "--frames", 3, "--seed", 5, *GEN_TINY).returncode == 0
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    for delay in (0.0, 0.02, 0.1):
        p = subprocess.Popen([sys.executable, "-m", "blendslam", "generate", "indoor", "--out", str(out), "--frames",
                              "3", "--seed", "5", *map(str, GEN_TINY)] + (["--resume"] if out.exists() else []),
                             cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        t0 = time.time()
        while read_state(out) is None and time.time() - t0 < 60 and p.poll() is None:
            time.sleep(0.005)
        time.sleep(delay)
        p.kill()
        p.wait()
    if out.exists() and read_state(out) is not None and read_state(out).get("state") != "complete":
        one_line_error(run_cli("generate", "indoor", "--out", out, "--frames", 3, "--seed", 5, *GEN_TINY),
                       "generate", "--resume")
    r = run_cli("generate", "indoor", "--out", out, "--frames", 3, "--seed", 5, "--resume", *GEN_TINY)
    assert r.returncode == 0, r.stderr
    assert kr.compare_folders(ref, out) == ([], 0)


def test_generate_killed_at_random_moments_resumes_byte_identical(tmp_path):
    kr = _kill_resume()
    cmd = kr.blendslam("generate", "indoor", "--frames", 12, "--seed", 4, *GEN_TINY)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    t0 = time.perf_counter()
    assert subprocess.run(cmd + ["--out", str(tmp_path / "ref")], env=env, cwd=ROOT, capture_output=True).returncode == 0
    res = kr.kill_trials(cmd, tmp_path / "ref", tmp_path / "k", 4, 1, env, time.perf_counter() - t0)
    assert res["kills"] == 4 and not res["errors"] and res["files_differing"] == [] and res["frames_lost"] == 0, res


# ------------------------------------------------------------------------ run / eval / readers
def test_run_into_a_finished_folder_needs_force(room, finished_run, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(finished_run, run)
    before = (run / "trajectory.txt").read_bytes()
    one_line_error(run_cli("run", "monoem", "--data", room, "--out", run, "--quiet"), "run", "--force")
    assert (run / "trajectory.txt").read_bytes() == before
    (run / "stray.txt").write_text("old")
    r = run_cli("run", "monoem", "--data", room, "--out", run, "--quiet", "--features", "none", "--force",
                "--frames", 12)
    assert r.returncode == 0, r.stderr
    assert not (run / "stray.txt").exists() and (run / "trajectory.txt").read_bytes() != before
    assert read_state(run)["state"] == "complete"


def test_a_failed_run_leaves_no_empty_out(room, tmp_path):
    r = run_cli("run", "monoem", "--data", room, "--out", tmp_path / "run", "--frames", 3, "--quiet")
    one_line_error(r, "run", "needs at least")
    assert not (tmp_path / "run").exists()


def test_an_interrupted_run_is_refused_by_every_reader_then_resumed(room, finished_run, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(finished_run, run)
    st = json.loads((run / STATE_NAME).read_text())
    (run / STATE_NAME).write_text(json.dumps({**st, "state": "writing"}))  # as a kill leaves it
    (run / "map.state.npz").write_bytes(b"PK\x03\x04" + b"\0" * 276)      # 280 bytes, not a zip
    one_line_error(run_cli("eval", "--run", run, "--data", room), "eval", "was not finished")
    one_line_error(run_cli("query", "--run", run, "chair"), "query", "was not finished")
    one_line_error(run_cli("blender", "export", "--run", run, "--out", tmp_path / "b.npz"), "blender",
                   "was not finished")
    assert not (tmp_path / "b.npz").exists()
    r = run_cli("run", "monoem", "--data", room, "--out", run, "--quiet", "--features", "none", "--resume")
    assert r.returncode == 0, r.stderr
    assert run_cli("eval", "--run", run, "--data", room).returncode == 0


def test_eval_against_another_sequence_is_refused(finished_run, tmp_path):
    other = tmp_path / "other"
    assert run_cli("generate", "indoor", "--out", other, "--frames", 20, "--seed", 3, *GEN_TINY).returncode == 0
    before = (finished_run / "metrics.json").read_bytes()
    one_line_error(run_cli("eval", "--run", finished_run, "--data", other), "eval", "another sequence")
    assert (finished_run / "metrics.json").read_bytes() == before


def test_run_killed_at_random_moments_resumes_byte_identical(room, tmp_path):
    """Kills land in start-up, in the frame loop (a checkpoint every 2 frames), in writing the run
    folder and in its evaluation; the resumed run equals an uninterrupted one byte for byte."""
    kr = _kill_resume()
    cmd = kr.blendslam("run", "monoem", "--data", room, "--features", "none", "--checkpoint-every", 2, "--quiet",
                       "--frames", 16)
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "2"}
    t0 = time.perf_counter()
    r = subprocess.run(cmd + ["--out", str(tmp_path / "ref")], env=env, cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    res = kr.kill_trials(cmd, tmp_path / "ref", tmp_path / "k", 3, 2, env, time.perf_counter() - t0)
    assert res["kills"] == 3 and not res["errors"] and res["files_differing"] == [] and res["frames_lost"] == 0, res


@pytest.mark.parametrize("cmd", ["run", "generate", "export-prior", "contact-sheet", "blender-export",
                                 "blender-import", "addon-build", "query"])
def test_an_out_that_is_a_file_or_unwritable(room, finished_run, tmp_path, cmd):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    for out in (blocker / "sub", Path("/proc/blendslam-cannot-be-here/x")):
        args = {"run": ("run", "monoem", "--data", room, "--out", out, "--quiet"),
                "generate": ("generate", "indoor", "--out", out, "--frames", 3, *GEN_TINY),
                "export-prior": ("export-prior", "--data", room, "--out", out, "--quiet"),
                "contact-sheet": ("contact-sheet", room, "--out", Path(out) / "sheet.png"),
                "blender-export": ("blender", "export", "--run", finished_run, "--out", Path(out) / "b.npz"),
                "blender-import": ("blender", "import", "--run", finished_run, "--out", Path(out) / "s.blend"),
                "addon-build": ("addon", "build", "--out", out),
                "query": ("query", "--run", out, "chair")}[cmd]
        one_line_error(run_cli(*args), args[0])
    assert blocker.read_text() == "x"


# ------------------------------------------------------------------------ a full disk
@pytest.fixture
def tiny_disk(tmp_path):
    """A 160 KiB tmpfs (root only); skipped where mounting is not allowed (the injected ENOSPC test
    below covers those machines)."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=160k", "tmpfs", str(mnt)],
                                           capture_output=True).returncode:
        pytest.skip("cannot mount a small tmpfs here")
    yield mnt
    subprocess.run(["umount", "-l", str(mnt)], check=False)


@pytest.mark.parametrize("cmd", ["generate", "run", "export-prior", "contact-sheet"])
def test_a_full_disk_is_one_line(room, tiny_disk, cmd):
    args = {"generate": ("generate", "indoor", "--out", tiny_disk / "seq", "--frames", 6, *GEN_TINY),
            "run": ("run", "monoem", "--data", room, "--out", tiny_disk / "run", "--quiet"),
            "export-prior": ("export-prior", "--data", room, "--out", tiny_disk / "prior", "--quiet"),
            "contact-sheet": ("contact-sheet", room, "--out", tiny_disk / "c.png")}[cmd]
    if cmd == "contact-sheet":  # a sheet of 96x72 frames fits in 160 KiB: fill the disk first
        (tiny_disk / "filler").write_bytes(b"\0" * (150 << 10))
    one_line_error(run_cli(*args), cmd, "no space left on the device")
    if cmd == "run":
        assert not (tiny_disk / "run").exists()  # nothing resumable was written: no empty --out
    if cmd == "contact-sheet":
        assert not (tiny_disk / "c.png").exists()  # never half a PNG


def test_an_injected_enospc_while_writing_a_run(room, tmp_path, monkeypatch, capsys):
    import slam_core.slam.run_folder as rf
    from blendslam.cli import main

    def full(*a, **k):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp_path / "run" / "map.ply"))

    monkeypatch.setattr(rf, "save_map", full)
    code = main(["run", "monoem", "--data", str(room), "--out", str(tmp_path / "run"), "--quiet", "--frames", "12",
                 "--features", "none", "--checkpoint-every", "0"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].endswith("map.ply: no space left on the device"), err
    assert not (tmp_path / "run").exists()


def test_the_lock_file_is_never_removed(tmp_path):
    with OutputFolder(tmp_path / "o", "run") as od:
        od.complete()
    with OutputFolder(tmp_path / "o", "run", force=True):
        assert (tmp_path / "o" / LOCK_NAME).exists()
