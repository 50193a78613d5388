"""Determinism of the commands around the SLAM systems (the systems themselves: test_determinism.py):
the same input twice gives the same bytes. ``generate`` is covered by test_generate's repeat test."""

from __future__ import annotations

import filecmp
import os
import shutil

import pytest

from tests.conftest import run_cli

pytestmark = pytest.mark.reliability

BOOKKEEPING = {".blendslam.lock", ".blendslam-state.json", "timings.json"}


def _same_tree(a, b) -> list[str]:
    bad = []
    for f in sorted(a.rglob("*")):
        if f.is_file() and f.name not in BOOKKEEPING:
            g = b / f.relative_to(a)
            if not g.is_file() or not filecmp.cmp(f, g, shallow=False):
                bad.append(str(f.relative_to(a)))
    return bad


@pytest.fixture(scope="module")
def run_twice(tiny_room, tmp_path_factory):
    """One MonoEM-GS run, copied: the commands below then read identical inputs twice."""
    root = tmp_path_factory.mktemp("det_cmd")
    r = run_cli("run", "monoem", "--data", tiny_room, "--out", root / "a", "--quiet")
    assert r.returncode == 0, r.stderr
    shutil.copytree(root / "a", root / "b")
    return root / "a", root / "b"


@pytest.mark.parametrize("cmd", ["eval", "query-text", "query-classes", "blender-export", "export-prior",
                                 "contact-sheet"])
def test_each_command_twice_gives_the_same_bytes(cmd, tiny_room, run_twice, tmp_path):
    outs = []
    writes_into_run = cmd in ("eval", "query-text", "query-classes")
    for k in range(2):
        run = run_twice[k] if writes_into_run else run_twice[0]  # the same input (paths are in bundles)
        o = tmp_path / f"o{k}"
        args = {"eval": ("eval", "--run", run, "--data", tiny_room, "--json"),
                "query-text": ("query", "--run", run, "--text=chair", "--json"),
                "query-classes": ("query", "--run", run, "--classes", "wall,floor,chair", "--json"),
                "blender-export": ("blender", "export", "--run", run, "--data", tiny_room, "--out", o / "b.npz"),
                "export-prior": ("export-prior", "--data", tiny_room, "--out", o, "--quiet"),
                "contact-sheet": ("contact-sheet", tiny_room, "--out", o / "sheet.png")}[cmd]
        r = run_cli(*args)
        assert r.returncode == 0, r.stderr
        outs.append((r.stdout.replace(str(run), "RUN").replace(str(o), "OUT"),
                     run if writes_into_run else o))
    assert outs[0][0] == outs[1][0]
    assert _same_tree(outs[0][1], outs[1][1]) == []
    assert os.listdir(outs[0][1])
