"""The Blender add-on: packaging, enable/disable, import geometry, bad input, jobs, headless import."""

from __future__ import annotations

import ast
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from slam_core.io.outdir import mark
from tests.conftest import ROOT, run_cli

bpy = pytest.importorskip("bpy")

ADDON = ROOT / "blender_addon"


# ---------------------------------------------------------------------------------------- helpers
def _sim3():
    from slam_core.geometry.rotations import matrix_from_quat_wxyz

    q = np.array([0.9, 0.2, -0.3, 0.25])
    return matrix_from_quat_wxyz(q / np.linalg.norm(q)), np.array([0.7, -1.2, 0.4]), 0.6


def make_synthetic_run(seq_dir: Path, out: Path, with_metrics: bool = True) -> dict:
    """A run folder whose estimate is the ground truth moved by a known Sim(3) (x_gt = s R x_est + t):
    Gaussians at known world points in front of frame 3's camera, poses = ground truth."""
    from slam_core.data import BlendslamSequence
    from slam_core.gaussians import GaussianMap
    from slam_core.io.tum import write_tum

    seq = BlendslamSequence(seq_dir)
    cam, T_gt = seq.camera, seq.groundtruth_poses()
    R, t, s = _sim3()
    rng = np.random.default_rng(5)
    uv = np.array([[cam.cx, cam.cy], [10.0, 12.0], [cam.width - 8.0, cam.height - 20.0]])
    uv = np.concatenate([uv, rng.uniform([0, 0], [cam.width, cam.height], (37, 2))])
    z = rng.uniform(1.0, 3.0, len(uv))
    p_cam = np.stack([(uv[:, 0] - cam.cx) / cam.fx * z, (uv[:, 1] - cam.cy) / cam.fy * z, z], 1)
    X_gt = p_cam @ T_gt[3, :3, :3].T + T_gt[3, :3, 3]
    X_est = (X_gt - t) @ R / s
    T_est = T_gt.copy()
    T_est[:, :3, :3] = R.T @ T_gt[:, :3, :3]
    T_est[:, :3, 3] = (T_gt[:, :3, 3] - t) @ R / s
    out.mkdir(parents=True)
    GaussianMap.create(X_est, scales=np.full((len(X_est), 3), 0.02), colors=rng.uniform(0, 1, (len(X_est), 3)),
                       opacities=np.full(len(X_est), 0.9), class_ids=np.arange(len(X_est)) % 3).save_ply(out / "map.ply")
    write_tum(out / "trajectory.txt", seq.timestamps(), T_est)
    (out / "keyframes.txt").write_text("0\n2\n4\n6\n")
    (out / "config.json").write_text(json.dumps({"system": "MonoEMConfig", "data": str(seq_dir)}))
    if with_metrics:
        (out / "metrics.json").write_text(json.dumps({"ate_rmse_m": 0.0, "alignment": {
            "kind": "sim3", "R": R.tolist(), "t": t.tolist(), "s": s}}))
    mark(out, "run", "complete")  # hand-made: its writer declares it finished (slam_core.io.outdir)
    return {"X_gt": X_gt, "uv": uv, "z": z, "frame": 3, "n": len(X_gt), "T_gt": T_gt, "camera": cam}


@pytest.fixture(scope="module")
def synthetic_run(indoor_seq, tmp_path_factory):
    """The run, on a copy of the sequence's metadata with the principal point moved off centre (so the
    camera's shift is tested too; the importer reads no images)."""
    import shutil

    base = tmp_path_factory.mktemp("addon")
    seq = base / "seq"
    seq.mkdir()
    for name in ("meta.json", "intrinsics.json", "classes.json", "groundtruth.txt", "scene_points.ply"):
        shutil.copy(indoor_seq / name, seq)
    intr = json.loads((seq / "intrinsics.json").read_text())
    intr["cx"], intr["cy"] = intr["cx"] + 7.3, intr["cy"] - 4.1
    (seq / "intrinsics.json").write_text(json.dumps(intr))
    out = base / "run"
    return out, make_synthetic_run(seq, out)


@pytest.fixture(scope="module")
def addon_zip(tmp_path_factory):
    out = tmp_path_factory.mktemp("zip")
    r = run_cli("addon", "build", "--out", out)
    assert r.returncode == 0, r.stderr
    return next(out.glob("blendslam-*.zip"))


def _fresh_scene():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy.context.scene


def _datablocks():
    names = ("objects", "meshes", "curves", "cameras", "materials", "node_groups", "actions", "collections")
    return {n: sorted(b.name for b in getattr(bpy.data, n)) for n in names}


def _bundle(run, data=None, **kw):
    from blender_addon.bundle import load_bundle
    from blendslam.blender_bundle import export_bundle

    return load_bundle(export_bundle(run, data, **kw))


# ---------------------------------------------------------------------------------------- packaging
def test_addon_imports_only_numpy_bpy_and_the_standard_library():
    allowed = {"bpy", "numpy"} | set(sys.stdlib_module_names)
    for py in ADDON.glob("*.py"):
        tree = ast.parse(py.read_text())
        for node in tree.body:  # module level only: functions may import lazily
            mods = []
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                mods = [node.module]
            for m in mods:
                assert m.split(".")[0] in allowed, f"{py.name} imports {m} at module level"


def test_zip_validates_with_blenders_own_tool(addon_zip):
    from blendslam.blender_cli import blender_ext_script

    p = subprocess.run([sys.executable, str(blender_ext_script()), "validate", str(addon_zip)], capture_output=True,
                       text=True)
    assert p.returncode == 0 and "Success" in p.stdout, p.stdout + p.stderr
    import zipfile

    names = zipfile.ZipFile(addon_zip).namelist()
    assert "blender_manifest.toml" in names and "__init__.py" in names and "blendslam_build.json" in names
    assert not any("__pycache__" in n for n in names)
    info = json.loads(zipfile.ZipFile(addon_zip).read("blendslam_build.json"))
    assert info["python"] == sys.executable  # the add-on's default interpreter: the one that built it


def test_a_broken_manifest_does_not_validate(tmp_path):
    import shutil

    src = tmp_path / "blendslam"
    shutil.copytree(ADDON, src, ignore=shutil.ignore_patterns("__pycache__"))
    m = src / "blender_manifest.toml"
    m.write_text(m.read_text().replace('blender_version_min = "4.2.0"', 'blender_version_min = "four"'))
    r = run_cli("addon", "validate", src)
    assert r.returncode == 2 and "does not validate" in r.stderr


OPS_SCRIPT = r"""
import json, sys, time
import bpy, addon_utils
zip_path, run, seq, missing, corrupt, nogt, other_python = sys.argv[1:8]
out = {}
bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
mod = "bl_ext.user_default.blendslam"
cycles = []
for i in range(3):
    addon_utils.disable(mod, default_set=True)
    off = (addon_utils.check(mod)[1], hasattr(bpy.types.Scene, "blendslam"), hasattr(bpy.types, "BLENDSLAM_PT_main"),
           "blendslam.import_map" in dir(bpy.ops.blendslam) and hasattr(bpy.types, "BLENDSLAM_OT_import_map"))
    addon_utils.enable(mod, default_set=True)
    on = (addon_utils.check(mod)[1], hasattr(bpy.types.Scene, "blendslam"), hasattr(bpy.types, "BLENDSLAM_PT_main"),
          hasattr(bpy.types, "BLENDSLAM_OT_import_map"))
    cycles.append([off, on])
out["cycles"] = cycles
prefs = bpy.context.preferences.addons[mod].preferences
s = bpy.context.scene.blendslam

def attempt(op):
    before = sorted(o.name for o in bpy.data.objects), len(bpy.data.meshes), len(bpy.data.materials)
    try:
        r, msg = sorted(op()), ""
    except RuntimeError as e:
        r, msg = ["ERROR"], str(e).strip()
    after = sorted(o.name for o in bpy.data.objects), len(bpy.data.meshes), len(bpy.data.materials)
    return {"result": r, "message": msg, "unchanged": before == after}

s.run = run
prefs.python_path = "/nonexistent/bin/python"
out["bad_python"] = attempt(bpy.ops.blendslam.import_map)
prefs.python_path = other_python
out["bad_python2"] = attempt(bpy.ops.blendslam.import_map)
prefs.python_path = ""
s.run = missing
out["missing_map"] = attempt(bpy.ops.blendslam.import_map)
s.run = corrupt
out["corrupt_map"] = attempt(bpy.ops.blendslam.import_map)
s.run, s.sequence = run, nogt
out["no_gt"] = attempt(bpy.ops.blendslam.import_trajectory)
out["no_gt_objects"] = sorted(o.name for o in bpy.data.objects)
s.sequence = ""
t = time.time()
out["map"] = attempt(bpy.ops.blendslam.import_map)
out["trajectory"] = attempt(bpy.ops.blendslam.import_trajectory)
out["import_s"] = time.time() - t
out["objects"] = sorted(o.name for o in bpy.data.objects)
m = [o for o in bpy.data.objects if o.get("blendslam_part") == "map"][0]
out["map_vertices"] = len(m.data.vertices)
out["map_attributes"] = sorted(a.name for a in m.data.attributes if not a.name.startswith("."))
s.classes = ""
out["classes"] = attempt(bpy.ops.blendslam.classes)
out["legend"] = [(i.name, i.count) for i in s.legend]
class Layout:  # records what the panels draw; fails on a property or operator that does not exist
    def __init__(self): self.calls = []
    def column(self, **k): return self
    def row(self, **k): return self
    def box(self): return self
    def label(self, **k): self.calls.append("label")
    def progress(self, **k): self.calls.append("progress")
    def prop(self, data, name, **k):
        assert name in data.bl_rna.properties, name
        self.calls.append(name)
    def operator(self, idname, **k):
        mod_name, op = idname.split(".")
        assert hasattr(getattr(bpy.types, f"{mod_name.upper()}_OT_{op}", None), "bl_idname"), idname
        self.calls.append(idname)
drawn = {}
for cls in bpy.types.Panel.__subclasses__():
    if cls.__name__.startswith("BLENDSLAM_PT_"):
        lay = Layout()
        cls.draw(type("P", (), {"layout": lay})(), bpy.context)
        drawn[cls.__name__] = lay.calls
out["drawn"] = drawn
addon_utils.disable(mod, default_set=True)
out["disabled_at_end"] = not hasattr(bpy.types.Scene, "blendslam")
print("RESULT " + json.dumps(out))
"""


def _python_without_blendslam(tmp_path) -> str:
    """A real interpreter that cannot import blendslam: the venv's base Python, else a bare venv."""
    base = getattr(sys, "_base_executable", sys.executable)
    if subprocess.run([base, "-c", "import blendslam"], capture_output=True).returncode != 0:
        return base
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(tmp_path / "bare")], check=True)
    return str(tmp_path / "bare" / "bin" / "python")


def test_install_enable_disable_and_operators_with_bad_input(addon_zip, synthetic_run, indoor_seq, tmp_path):
    """The built zip installed into a scratch Blender user folder; enabled / disabled three times through
    addon_utils; the operators (synchronous in background mode) on good and bad input."""
    import shutil

    run, truth = synthetic_run
    missing = tmp_path / "no_map"
    missing.mkdir()
    shutil.copy(run / "trajectory.txt", missing)
    shutil.copy(run / ".blendslam-state.json", missing)  # marked finished, yet without its map
    corrupt = tmp_path / "corrupt"
    shutil.copytree(run, corrupt)
    data = (run / "map.ply").read_bytes()
    (corrupt / "map.ply").write_bytes(data[: len(data) // 2])
    nogt = tmp_path / "images"
    nogt.mkdir()
    for p in sorted((indoor_seq / "rgb").glob("*.png")):
        shutil.copy(p, nogt)
    shutil.copy(indoor_seq / "intrinsics.json", nogt)
    other = _python_without_blendslam(tmp_path)
    script = tmp_path / "ops.py"
    script.write_text(OPS_SCRIPT)
    env = {**os.environ, "BLENDER_USER_RESOURCES": str(tmp_path / "blender_user"), "HOME": str(tmp_path)}
    env.pop("BLENDSLAM_PYTHON", None)
    p = subprocess.run([sys.executable, str(script), str(addon_zip), str(run), str(indoor_seq), str(missing),
                        str(corrupt), str(nogt), other], capture_output=True, text=True, env=env, timeout=300)
    line = next((ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")), None)
    assert line, p.stdout[-2000:] + p.stderr[-2000:]
    out = json.loads(line[7:])
    assert out["cycles"] == [[[False, False, False, False], [True, True, True, True]]] * 3
    assert out["disabled_at_end"]
    drawn = out["drawn"]
    assert set(drawn) == {"BLENDSLAM_PT_main", "BLENDSLAM_PT_generate", "BLENDSLAM_PT_run", "BLENDSLAM_PT_import",
                          "BLENDSLAM_PT_bench", "BLENDSLAM_PT_query"}
    assert {"bench_suite", "bench_out", "bench_workers", "blendslam.bench"} <= set(drawn["BLENDSLAM_PT_bench"])
    assert drawn["BLENDSLAM_PT_generate"][-2:] == ["blendslam.generate", "blendslam.generate_scene"]
    assert "kind" in drawn["BLENDSLAM_PT_generate"]
    assert {"system", "sequence", "prior", "features", "blendslam.run_slam"} <= set(drawn["BLENDSLAM_PT_run"])
    assert {"blendslam.import_map", "blendslam.import_trajectory"} <= set(drawn["BLENDSLAM_PT_import"])
    assert drawn["BLENDSLAM_PT_query"].count("color") == len(out["legend"])  # the legend's swatches
    for key, text in (("bad_python", "'/nonexistent/bin/python' not found"), ("bad_python2", "cannot run blendslam (ModuleNotFoundError"),
                      ("missing_map", "no map.ply"), ("corrupt_map", "truncated PLY")):
        r = out[key]
        assert r["result"] == ["ERROR"] and text in r["message"] and r["unchanged"], (key, r)
        assert "\n" not in r["message"] and "Traceback" not in r["message"]
    # a sequence without ground truth: a clear note, the estimate imported, no ground-truth path
    assert out["no_gt"]["result"] == ["FINISHED"], out["no_gt"]
    assert not any("ground-truth" in n for n in out["no_gt_objects"]) and "run camera" in out["no_gt_objects"]
    assert out["map"]["result"] == ["FINISHED"] and out["trajectory"]["result"] == ["FINISHED"], (out["map"], out["trajectory"])
    assert {"run", "run map", "run path", "run keyframes", "run camera", "run ground-truth path"} <= set(out["objects"])
    assert out["map_vertices"] == truth["n"]
    assert {"scale", "rotation", "color", "display_color", "opacity", "class_id"} <= set(out["map_attributes"])
    assert out["classes"]["result"] == ["FINISHED"] and sum(c for _, c in out["legend"]) == truth["n"]


# ---------------------------------------------------------------------------------------- import geometry
def test_import_counts_and_a_known_world_point_projects_where_the_camera_saw_it(synthetic_run):
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector

    from blender_addon.importers import import_run, run_objects

    run, truth = synthetic_run
    b = _bundle(run)
    for align in (True, False):
        scene = _fresh_scene()
        res = import_run(b, scene, parts=("map", "trajectory", "gt"), align=align)
        assert res["aligned"] is align
        key = b.info["run"]
        (m,) = run_objects(key, "map")
        assert len(m.data.vertices) == truth["n"]
        for name, dim in (("scale", 3), ("rotation", 4), ("color", 4), ("display_color", 4), ("opacity", 1)):
            a = m.data.attributes[name]
            assert len(a.data) == truth["n"] and a.domain == "POINT", name
        traj = {o.name: o for o in run_objects(key, "trajectory")}
        assert set(traj) == {"run path", "run keyframes", "run camera"}
        assert len(traj["run keyframes"].data.vertices) == 5 * 4  # 4 keyframes
        assert len(traj["run path"].data.splines[0].points) == 8
        assert [o.name for o in run_objects(key, "gt")] == ["run ground-truth path"]
        cam = traj["run camera"]
        fcs = cam.animation_data.action.layers[0].strips[0].channelbag(cam.animation_data.action_slot).fcurves
        assert len(fcs) == 7 and all(len(fc.keyframe_points) == 8 for fc in fcs)
        # the imported camera at frame 3 projects each Gaussian where the SLAM camera saw it
        scene.frame_set(truth["frame"])
        bpy.context.view_layer.update()
        Mw = np.array(m.matrix_world)
        co = np.empty(3 * truth["n"], np.float32)
        m.data.vertices.foreach_get("co", co)
        world = co.reshape(-1, 3) @ Mw[:3, :3].T + Mw[:3, 3]
        if align:  # in the ground-truth world the Gaussians are at the known points
            np.testing.assert_allclose(world, truth["X_gt"], atol=2e-5)
        W, H = truth["camera"].width, truth["camera"].height
        for i in range(truth["n"]):
            ndc = world_to_camera_view(scene, cam, Vector(world[i].tolist()))
            u, v = ndc.x * W - 0.5, (1 - ndc.y) * H - 0.5
            assert abs(u - truth["uv"][i, 0]) < 0.02 and abs(v - truth["uv"][i, 1]) < 0.02, (i, u, v, truth["uv"][i])
            if align:
                assert abs(ndc.z - truth["z"][i]) < 1e-4
        # the camera's pose at frame 3 is the ground-truth pose (aligned) in Blender axes
        if align:
            from slam_core.geometry.conventions import T_world_cam_from_blender_matrix_world

            np.testing.assert_allclose(T_world_cam_from_blender_matrix_world(np.array(cam.matrix_world.normalized())),
                                       truth["T_gt"][truth["frame"]], atol=1e-4)


def test_reimport_replaces_and_a_failure_half_way_leaves_nothing(synthetic_run, monkeypatch):
    from blender_addon import importers

    run, _ = synthetic_run
    b = _bundle(run)
    scene = _fresh_scene()
    importers.import_run(b, scene)
    first = _datablocks()
    importers.import_run(b, scene)  # again: the same objects, not a second copy
    assert [n for n in _datablocks()["objects"]] == first["objects"]

    scene = _fresh_scene()
    before = _datablocks()

    def boom(*a, **k):
        raise importers.ImportFailure("simulated failure after the map was built")

    monkeypatch.setattr(importers, "import_trajectory", boom)
    with pytest.raises(importers.ImportFailure):
        importers.import_run(b, scene)
    assert _datablocks() == before


def test_no_ground_truth_and_missing_sequence_are_reported(synthetic_run, indoor_seq, tmp_path):
    import shutil

    from blender_addon.importers import ImportFailure, import_run
    from slam_core.errors import BlendslamError

    run, truth = synthetic_run
    nogt = tmp_path / "images"
    nogt.mkdir()
    for p in sorted((indoor_seq / "rgb").glob("*.png")):
        shutil.copy(p, nogt)
    shutil.copy(indoor_seq / "intrinsics.json", nogt)
    b = _bundle(run, nogt)
    assert not b.info["has_gt"] and any("no ground truth" in m for m in b.info["messages"])
    np.testing.assert_array_equal(b.alignment, np.eye(4))
    res = import_run(b, _fresh_scene())
    assert "gt" not in res["objects"] and not res["aligned"] and any("no ground truth" in m for m in res["messages"])
    # a run whose sequence has gone: the map imports, the trajectory says what is missing
    moved = tmp_path / "moved_run"
    shutil.copytree(run, moved)
    (moved / "config.json").write_text(json.dumps({"data": str(tmp_path / "gone")}))
    b = _bundle(moved)
    assert b.info["camera"] is None and "not found" in b.info["messages"][0]
    scene = _fresh_scene()
    before = _datablocks()
    with pytest.raises(ImportFailure, match="no camera intrinsics"):
        import_run(b, scene, parts=("map", "trajectory"))
    assert _datablocks() == before
    assert import_run(b, scene, parts=("map",))["objects"]["map"] == ["moved_run map"]
    with pytest.raises(BlendslamError, match="sequence folder not found"):
        _bundle(moved, tmp_path / "gone")


def test_bundle_checks(tmp_path, synthetic_run):
    from blender_addon.bundle import BundleError, load_bundle
    from blendslam.blender_bundle import export_bundle, write_bundle

    run, _ = synthetic_run
    arrays = export_bundle(run)
    p = write_bundle(arrays, tmp_path / "b.npz")
    assert load_bundle(p).n == len(arrays["means"])
    (tmp_path / "junk.npz").write_bytes(b"PK\x03\x04 not really a zip")
    for src, text in ((tmp_path / "none.npz", "not found"), (tmp_path / "junk.npz", "unreadable"),
                      ({**arrays, "scales": arrays["scales"][:-1]}, "inconsistent lengths"),
                      ({**arrays, "rotations": arrays["rotations"][:, :3]}, "'rotations' has shape"),
                      ({**arrays, "__format__": np.array("other")}, "not a blendslam bundle")):
        with pytest.raises(BundleError, match=text):
            load_bundle(src)


def test_query_and_class_colours(synthetic_run):
    from blender_addon import query
    from blender_addon.importers import import_run, run_objects

    run, truth = synthetic_run
    b = _bundle(run)
    import_run(b, _fresh_scene(), parts=("map",))
    (m,) = run_objects(b.info["run"], "map")
    scores = np.linspace(0, 1, truth["n"])
    assert query.colour_by_scores(m, scores, 0.75) == int((scores >= 0.75).sum())
    c = np.empty(4 * truth["n"], np.float32)
    m.data.attributes["display_color"].data.foreach_get("color", c)
    c = c.reshape(-1, 4)
    assert c[-1, 0] > 0.9 and c[-1, 1] > 0.5  # the best match is bright
    assert np.all(c[scores < 0.75, :3].max(1) < 0.4)  # the rest dimmed
    legend = query.colour_by_classes(m, np.arange(truth["n"]) % 3, {0: "wall", 1: "floor"})
    assert [(n, k) for n, _, k in legend] == [("wall", 14), ("floor", 13), ("class 2", 13)]
    with pytest.raises(query.QueryError, match="re-import"):
        query.colour_by_scores(m, scores[:-1], 0.5)
    query.reset(m)
    m.data.attributes["display_color"].data.foreach_get("color", c.ravel())
    col = np.empty_like(c)
    m.data.attributes["color"].data.foreach_get("color", col.ravel())
    np.testing.assert_array_equal(c, col)


# ---------------------------------------------------------------------------------------- jobs
def _py(code: str) -> list:
    return [sys.executable, "-c", code]


def test_job_progress_errors_and_cancel():
    from blender_addon.jobs import Job, Step

    prog = "import sys,time\nfor i in range(1,5):\n  print(f'@progress {i} 4 work', file=sys.stderr, flush=True)\nprint('out')"
    j = Job("ok", [Step(_py(prog), "first", 1.0), Step(_py("print('second')"), "second", 1.0)]).run_sync(timeout=60)
    assert j.done and j.error is None and j.fraction == 1.0 and j.stdout == ["out", "second"]
    fail = "import sys\nprint('noise', file=sys.stderr)\nprint('blendslam run: error: the sequence is empty', file=sys.stderr)\nsys.exit(2)"
    j = Job("bad", [Step(_py(fail), "run"), Step(_py("print('never')"), "next")]).run_sync(timeout=60)
    assert j.error == "blendslam run: error: the sequence is empty" and j.stdout == []
    j = Job("crash", [Step(_py("raise SystemExit('plain message')"), "export")]).run_sync(timeout=60)
    assert j.error == "export: plain message"
    j = Job("missing", [Step(["/no/such/python", "-V"], "start")]).run_sync(timeout=10)
    assert j.done and "cannot start /no/such/python" in j.error
    # cancel: a long step is terminated, the next never starts
    j = Job("long", [Step(_py("import time,sys\nprint('@progress 1 10 x', file=sys.stderr, flush=True)\ntime.sleep(60)"),
                          "sleep"), Step(_py("print('never')"), "next")]).start()
    t0 = time.monotonic()
    while j.status != "sleep: 1/10" and time.monotonic() - t0 < 30:
        j.poll()
        time.sleep(0.02)
    assert 0.0 < j.fraction < 0.5
    j.cancel()
    while not j.poll():
        time.sleep(0.02)
    assert j.cancelled and time.monotonic() - t0 < 20 and j.stdout == []


def test_modal_operator_loop_updates_progress_and_finishes():
    """The modal path (a window's timer) driven by hand: the bpy module has no event loop."""
    from types import SimpleNamespace

    from blender_addon import jobs
    from blender_addon.ops import JobOperator

    class Op(JobOperator):
        def __init__(self):
            self.reports, self.finished = [], False

        def report(self, kind, msg):
            self.reports.append((sorted(kind)[0], msg))

        def finish(self, context, job):
            self.finished = True
            return "all done"

    wm = SimpleNamespace(blendslam_running=True, blendslam_progress=0.0, blendslam_status="", windows=[],
                         event_timer_remove=lambda t: None)
    ctx = SimpleNamespace(window_manager=wm)
    op = Op()
    op._job = jobs.current = jobs.Job("t", [jobs.Step(_py(
        "import sys,time\nfor i in range(1,4):\n  print(f'@progress {i} 3 w', file=sys.stderr, flush=True); time.sleep(0.1)"),
        "w")]).start()
    seen, t0 = set(), time.monotonic()
    while True:
        r = op.modal(ctx, SimpleNamespace(type="TIMER"))
        seen.add(round(wm.blendslam_progress, 2))
        if r != {"PASS_THROUGH"} or time.monotonic() - t0 > 30:
            break
        time.sleep(0.03)
    assert r == {"FINISHED"} and op.finished and op.reports == [("INFO", "all done")]
    assert wm.blendslam_status == "all done" and not wm.blendslam_running and jobs.current is None
    assert len(seen) >= 2  # the bar moved
    assert op.modal(ctx, SimpleNamespace(type="MOUSEMOVE")) == {"PASS_THROUGH"}


# ---------------------------------------------------------------------------------------- headless
def test_blender_import_writes_a_blend_and_a_preview(synthetic_run, tmp_path):
    run, truth = synthetic_run
    blend, png = tmp_path / "scene.blend", tmp_path / "preview.png"
    r = run_cli("blender", "import", "--run", run, "--out", blend, "--render", png, "--resolution", "128x48",
                "--samples", "2", "--json")
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert blend.is_file() and blend.stat().st_size > 10_000 and res["gaussians"] == truth["n"]
    assert set(res["objects"]) == {"map", "trajectory", "gt"} and "run scene points" in res["objects"]["gt"]
    from slam_core.io.images import read_png

    img = read_png(png)
    assert img.shape == (48, 128, 3)
    left, right = img[:, :64].astype(int), img[:, 64:].astype(int)
    bg = np.median(left.reshape(-1, 3), 0)
    assert (np.abs(left - bg).sum(-1) > 60).mean() > 0.01  # the reconstruction (and paths) are visible
    assert (np.abs(right - bg).sum(-1) > 60).mean() > 0.05  # the ground-truth scene beside it
    # the .blend opens and holds the run, its camera active at the sequence's resolution
    code = ("import bpy,sys,json; bpy.ops.wm.open_mainfile(filepath=sys.argv[1]); s=bpy.context.scene; "
            "print(json.dumps([sorted(o.name for o in bpy.data.objects), s.camera.name, s.render.resolution_x]))")
    p = subprocess.run([sys.executable, "-c", code, str(blend)], capture_output=True, text=True, timeout=120)
    names, cam, width = json.loads(p.stdout.strip().splitlines()[-1])
    assert {"run map", "run camera", "run path", "run scene points"} <= set(names)
    assert cam == "run camera" and width == truth["camera"].width
    bad = run_cli("blender", "import", "--run", tmp_path / "nothing", "--out", tmp_path / "x.blend")
    assert bad.returncode == 2 and bad.stderr.strip() == f"blendslam blender: error: {tmp_path / 'nothing'}: run folder not found"
    assert not (tmp_path / "x.blend").exists()


def test_run_slam_from_the_panel_needs_no_build_tool_on_the_path(addon_zip, drive_tiny, tmp_path):
    """Run SLAM (S3PO-GS, the rasterizer's heaviest user) from the installed add-on with PATH = an empty
    folder: no ninja, no compiler; the job's subprocess imports the prebuilt rasterizer."""
    empty = tmp_path / "bin"
    empty.mkdir()
    env = {**os.environ, "BLENDER_USER_RESOURCES": str(tmp_path / "blender_user"), "HOME": str(tmp_path),
           "PATH": str(empty)}
    env.pop("BLENDSLAM_PYTHON", None)
    env.pop("CXX", None)
    run = tmp_path / "run"
    p = subprocess.run([sys.executable, str(ROOT / "tests" / "addon_run_slam.py"), str(addon_zip), str(drive_tiny),
                        str(run), "s3po"], capture_output=True, text=True, env=env, timeout=600, cwd=tmp_path)
    line = next((ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")), None)
    assert line, p.stdout[-2000:] + p.stderr[-2000:]
    out = json.loads(line[7:])
    assert out["ninja_on_path"] is None and out["cxx_on_path"] is None and out["path"] == str(empty)
    assert out["result"] == ["FINISHED"], out
    assert {"map", "trajectory"} <= set(out["parts"]), out
    assert {"map.ply", "trajectory.txt"} <= set(out["run_files"])
    assert p.returncode == 0


def test_benchmark_box_runs_a_suite_and_records_its_report(addon_zip, tmp_path):
    """The panel's Benchmark box: a one-job suite file run by ``blendslam bench`` in the add-on's
    subprocess; the report's path is kept for the Open Report button (not opened without a window)."""
    suite = tmp_path / "one.toml"
    suite.write_text('name = "one"\n[[matrix]]\naxes = { kind = "indoor", seed = 3, frames = 6, resolution = "64x48", '
                     'samples = 2, denoise = false, surface_density = 40.0 }\nsystems = [ { system = "monoem" } ]\n')
    env = {**os.environ, "BLENDER_USER_RESOURCES": str(tmp_path / "blender_user"), "HOME": str(tmp_path),
           "BLENDSLAM_CACHE": str(tmp_path / "cache")}
    env.pop("BLENDSLAM_PYTHON", None)
    out = tmp_path / "bench"
    p = subprocess.run([sys.executable, str(ROOT / "tests" / "addon_bench.py"), str(addon_zip), str(suite), str(out)],
                       capture_output=True, text=True, env=env, timeout=600, cwd=tmp_path)
    line = next((ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")), None)
    assert line, p.stdout[-2000:] + p.stderr[-2000:]
    res = json.loads(line[7:])
    assert res["result"] == ["FINISHED"], res
    assert res["report"] == str(out / "report.html") and (out / "report.html").is_file()
    assert "1 of 1 jobs done" in res["status"] and res["open"] == ["FINISHED"], res
    assert len(list((out / "results").glob("*.json"))) == 1


PLY_SCRIPT = r"""
import json, sys
import bpy, addon_utils, bmesh
zip_path, ply, out_ply = sys.argv[1:4]
bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
addon_utils.enable("bl_ext.user_default.blendslam", default_set=True)
T = bpy.types
out = {"menus": [[f.__name__ for f in getattr(m.draw, "_draw_funcs", [])] for m in (T.TOPBAR_MT_file_import, T.TOPBAR_MT_file_export)],
       "file_handler": [T.BLENDSLAM_FH_ply.bl_import_operator, T.BLENDSLAM_FH_ply.bl_file_extensions],
       "options": {c.bl_idname: sorted(c.bl_options) for c in T.Operator.__subclasses__() if c.__name__.startswith("BLENDSLAM_OT_")},
       "poll_idle": {"cancel": bpy.ops.blendslam.cancel.poll(), "export_ply": bpy.ops.blendslam.export_ply.poll(),
                     "import_map": bpy.ops.blendslam.import_map.poll(), "run_slam": bpy.ops.blendslam.run_slam.poll(),
                     "generate": bpy.ops.blendslam.generate.poll(), "import_ply": bpy.ops.blendslam.import_ply.poll()}}
out["import"] = sorted(bpy.ops.blendslam.import_ply(filepath=ply))
m = next(o for o in bpy.data.objects if o.get("blendslam_part") == "map")
out["imported"] = len(m.data.vertices)
bm = bmesh.new(); bm.from_mesh(m.data)
bm.verts.ensure_lookup_table()
bmesh.ops.delete(bm, geom=[v for v in bm.verts if v.index % 3 == 0], context="VERTS")  # the user crops the map
bm.to_mesh(m.data); bm.free()
m.parent.location = (1.0, 2.0, 3.0)  # and moves it
bpy.context.view_layer.update()
bpy.context.view_layer.objects.active = m
out["poll_map_active"] = bpy.ops.blendslam.export_ply.poll()
out["export"] = sorted(bpy.ops.blendslam.export_ply(filepath=out_ply))
out["kept"] = len(m.data.vertices)
print("RESULT " + json.dumps(out))
"""


def test_ply_import_menu_drop_crop_and_export_back(addon_zip, synthetic_run, tmp_path):
    """File > Import > 3D Gaussian Splat (.ply) on a bare PLY (no run folder), Gaussians deleted and the map
    moved in Blender, File > Export back to a PLY that the core loads: the kept Gaussians, where they are
    shown; poll() and undo flags on every operator; the drop handler."""
    import torch

    from slam_core.gaussians import GaussianMap

    run, truth = synthetic_run
    bare = tmp_path / "splat.ply"
    shutil.copy(run / "map.ply", bare)  # a PLY on its own, away from its run
    script = tmp_path / "ply.py"
    script.write_text(PLY_SCRIPT)
    env = {**os.environ, "BLENDER_USER_RESOURCES": str(tmp_path / "blender_user"), "HOME": str(tmp_path)}
    p = subprocess.run([sys.executable, str(script), str(addon_zip), str(bare), str(tmp_path / "out.ply")],
                       capture_output=True, text=True, env=env, timeout=300)
    line = next((ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")), None)
    assert line, p.stdout[-2000:] + p.stderr[-2000:]
    out = json.loads(line[7:])
    assert "menu_import" in out["menus"][0] and "menu_export" in out["menus"][1]
    assert out["file_handler"] == ["blendslam.import_ply", ".ply"]
    changes_scene = {"blendslam.import_map", "blendslam.import_trajectory", "blendslam.run_slam", "blendslam.query",
                     "blendslam.classes", "blendslam.reset_colors", "blendslam.import_ply"}
    assert all("REGISTER" in o for o in out["options"].values()) and len(out["options"]) == 13
    assert all("UNDO" in out["options"][k] for k in changes_scene)
    # idle, nothing chosen: nothing to cancel, no map to export, no run / sequence; generate and import_ply can go
    assert out["poll_idle"] == {"cancel": False, "export_ply": False, "import_map": False, "run_slam": False,
                                "generate": True, "import_ply": True}
    assert out["import"] == ["FINISHED"] and out["imported"] == truth["n"]
    assert out["poll_map_active"] and out["export"] == ["FINISHED"]
    src, back = GaussianMap.load_ply(bare), GaussianMap.load_ply(tmp_path / "out.ply")
    keep = torch.tensor([i % 3 != 0 for i in range(len(src))])
    assert len(back) == out["kept"] == int(keep.sum())
    torch.testing.assert_close(back.means, src.means[keep] + torch.tensor([1.0, 2.0, 3.0]), atol=1e-5, rtol=0)
    torch.testing.assert_close(back.scales, src.scales[keep], atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(back.opacities, src.opacities[keep], atol=1e-5, rtol=0)
    torch.testing.assert_close(back.colors, src.colors[keep], atol=2e-3, rtol=0)  # through linear float colours
    dots = (back.rotations * src.rotations[keep]).sum(1).abs() / src.rotations[keep].norm(dim=1)
    assert float(dots.min()) > 1 - 1e-5
    assert torch.equal(back.class_ids, src.class_ids[keep])


def test_live_view_imports_each_snapshot_and_gives_way_to_the_final_run(tiny_run, tiny_room, tmp_path):
    """Run SLAM's live view, driven by hand as the modal timer drives it: a snapshot in RUN/live (what
    ``blendslam run --live-every N`` writes) is exported in a subprocess and imported without blocking;
    a new snapshot replaces it; closing removes it."""
    from types import SimpleNamespace

    from blender_addon.importers import RUN_KEY
    from blender_addon.ops import LiveView
    from slam_core.io.outdir import mark

    _fresh_scene()
    run = tmp_path / "run"
    live = run / "live"
    live.mkdir(parents=True)
    for name in ("map.ply", "trajectory.txt", "keyframes.txt", "config.json"):
        shutil.copy(tiny_run / name, live)
    mark(live, "run", "complete", system="monoem", live=True, frames=4)
    ctx = SimpleNamespace(scene=bpy.context.scene, window_manager=SimpleNamespace(blendslam_status="running"))
    view = LiveView([sys.executable, "-m", "blendslam"], run, tiny_room, tmp_path)

    def until_imported():
        t0 = time.monotonic()
        while time.monotonic() - t0 < 120:
            if view.tick(ctx):
                return True
            time.sleep(0.05)
        return False

    assert until_imported() and view.shown == 1
    key = str(live.resolve())
    parts = sorted(o.get("blendslam_part") for o in bpy.data.objects if o.get(RUN_KEY) == key)
    assert "map" in parts and "trajectory" in parts and "live:" in ctx.window_manager.blendslam_status
    n = len(bpy.data.objects)
    for _ in range(10):  # no new snapshot: nothing more happens
        assert not view.tick(ctx)
    time.sleep(0.01)
    mark(live, "run", "complete", system="monoem", live=True, frames=6)  # the run wrote the next one
    assert until_imported() and view.shown == 2 and len(bpy.data.objects) == n  # replaced, not added
    view.close()
    assert not any(o.get(RUN_KEY) == key for o in bpy.data.objects)


def test_run_writes_live_snapshots_and_removes_them_at_the_end(tiny_room, tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "blendslam", "run", "monoem", "--data", str(tiny_room), "--out", str(out),
                             "--live-every", "1", "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen = None
    while proc.poll() is None:
        st = out / "live" / ".blendslam-state.json"
        if seen is None and st.is_file():
            try:
                seen = json.loads(st.read_text())
                # the run's files are renamed into place: a temporary one may vanish mid-copy (the faster the run,
                # the more often one is there), so they are left out, and a copy cut short is redone over itself
                shutil.copytree(out / "live", tmp_path / "snap", ignore=shutil.ignore_patterns(".*.tmp*"),
                                dirs_exist_ok=True)
            except (OSError, ValueError, shutil.Error):
                seen = None
        time.sleep(0.02)
    assert proc.returncode == 0, proc.stderr.read()
    assert seen is not None and seen["live"] and seen["state"] == "complete"
    assert {"map.ply", "trajectory.txt", "keyframes.txt", "config.json"} <= {p.name for p in (tmp_path / "snap").iterdir()}
    assert not (out / "live").exists()  # the finished run replaced it
    r = run_cli("blender", "export", "--run", tmp_path / "snap", "--data", tiny_room, "--out", tmp_path / "b.npz")
    assert r.returncode == 0, r.stderr  # a snapshot is what the add-on can import


def test_solid_shading_shows_each_gaussians_colour(synthetic_run):
    """Solid Colours: the evaluated map is one mesh whose active colour attribute (what Solid shading's
    Attribute colour draws) is display_color, each Gaussian's vertices in its own colour; a query's
    recolouring keeps it active; off, the map stays instances (no realized copy)."""
    from blender_addon.build import modifier_input
    from blender_addon.importers import import_run, run_objects, show_solid_colours
    from blender_addon.query import colour_by_scores

    run, truth = synthetic_run
    b = _bundle(run)
    scene = _fresh_scene()
    import_run(b, scene, parts=("map",), align=False)
    (m,) = run_objects(b.info["run"], "map")
    assert modifier_input(m.modifiers["Gaussians"], "Solid Colours") is True  # 40 Gaussians: on
    ev = m.evaluated_get(bpy.context.evaluated_depsgraph_get()).data
    assert ev.color_attributes.active_color_name == "display_color"
    n, per = truth["n"], 42  # the ico sphere at Detail 2
    assert len(ev.vertices) == n + n * per  # the kept points first, then the realized ellipsoids
    col = np.empty(4 * len(ev.vertices), np.float32)
    ev.attributes["display_color"].data.foreach_get("color", col)
    col = col.reshape(-1, 4)[n:].reshape(n, per, 4)
    src = np.empty(4 * n, np.float32)
    m.data.attributes["display_color"].data.foreach_get("color", src)
    np.testing.assert_allclose(col, np.broadcast_to(src.reshape(n, 1, 4), col.shape), atol=1e-6)
    colour_by_scores(m, np.linspace(0, 1, n), 0.5)
    assert m.data.color_attributes.active_color_name == "display_color"
    modifier_input(m.modifiers["Gaussians"], "Solid Colours", False)
    m.update_tag()
    assert len(m.evaluated_get(bpy.context.evaluated_depsgraph_get()).data.vertices) == 0  # instances only
    assert show_solid_colours(None) == 0  # no screen, nothing to set
    screen = bpy.context.screen  # the bpy module's factory screen has one 3D view
    if screen is not None and any(a.type == "VIEW_3D" for a in screen.areas):
        assert show_solid_colours(screen) == 1
        v3d = next(a for a in screen.areas if a.type == "VIEW_3D").spaces.active
        assert v3d.shading.color_type in ("VERTEX", "ATTRIBUTE")


def test_splats_render_like_the_core(tiny_run, tiny_room):
    """A Cycles render of the imported map through the imported camera, with splats, against the core's
    own render at the same pose: close (PSNR), and much closer than the default ellipsoids."""
    from blendslam.blender_headless import render_parity

    r = render_parity(tiny_run, tiny_room, frames=2, samples=16)
    for f in r["frames"]:
        assert f["splats"] > 24 and f["splats"] > f["ellipsoids"] + 4, {k: v for k, v in f.items() if "image" not in k}
        assert f["splats"] > f["splats-linear"]  # 3DGS blends display-referred colours


def test_workbench_solid_render_shows_the_colours(tmp_path):
    """What Solid shading draws, rendered by Workbench (the Solid viewport's engine) with the Attribute colour:
    a red and a blue Gaussian come out red and blue with Solid Colours, grey without (the former state)."""
    import imageio.v3 as iio

    from blender_addon.build import Created, gaussian_node_group, modifier_input, points_mesh, set_attribute

    scene = _fresh_scene()
    c = Created()
    mesh = points_mesh("two", np.array([[-0.5, 0, 0], [0.5, 0, 0]], np.float32), c)
    set_attribute(mesh, "scale", "FLOAT_VECTOR", np.full((2, 3), 0.2))
    set_attribute(mesh, "rotation", "QUATERNION", np.tile([1, 0, 0, 0.0], (2, 1)))
    set_attribute(mesh, "display_color", "FLOAT_COLOR", np.array([[1, 0, 0, 1], [0, 0, 1, 1.0]]))
    set_attribute(mesh, "opacity", "FLOAT", np.full(2, 0.9))
    obj = bpy.data.objects.new("two", mesh)
    scene.collection.objects.link(obj)
    mod = obj.modifiers.new("Gaussians", "NODES")
    mod.node_group = gaussian_node_group(c)
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    scene.collection.objects.link(cam)
    cam.location, cam.rotation_euler = (0, -4, 0), (np.pi / 2, 0, 0)
    scene.camera = cam
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.display.shading.light = "FLAT"
    scene.display.shading.color_type = "VERTEX"  # the UI's "Attribute"
    scene.render.resolution_x, scene.render.resolution_y = 64, 48
    scene.view_settings.view_transform = "Standard"
    px = {}
    for solid in (True, False):
        modifier_input(mod, "Solid Colours", solid)
        obj.update_tag()
        scene.render.filepath = str(tmp_path / f"wb-{solid}.png")
        bpy.ops.render.render(write_still=True)
        im = iio.imread(scene.render.filepath)[..., :3].astype(int)
        px[solid] = im[24, 16], im[24, 48]
    (left, right), (gl, gr) = px[True], px[False]
    assert left[0] > 200 and left[1] < 30 and left[2] < 30, left     # red
    assert right[2] > 200 and right[0] < 30 and right[1] < 30, right  # blue
    assert abs(gl[0] - gl[2]) < 10 and abs(gr[0] - gr[2]) < 10, (gl, gr)  # grey: the colour type has nothing to show


def test_sky_gaussians_reach_the_scene_and_hide(tmp_path):
    """map.ply's sky flag: a `sky` attribute on the imported mesh, Hide Sky drops those Gaussians, and the
    export back to a PLY keeps the flag."""
    from blender_addon.build import modifier_input
    from blender_addon.importers import import_run, run_objects
    from blendslam.blender_bundle import ply_from_map_bundle
    from slam_core.gaussians import GaussianMap

    rng = np.random.default_rng(1)
    n = 12
    sky = np.zeros(n, bool)
    sky[:5] = True
    GaussianMap.create(rng.normal(size=(n, 3)), scales=np.full((n, 3), 0.05), sky=sky).save_ply(tmp_path / "s.ply")
    b = _bundle(tmp_path / "s.ply")
    assert b.sky.tolist() == sky.astype(int).tolist()
    scene = _fresh_scene()
    import_run(b, scene, parts=("map",), align=False)
    (m,) = run_objects(b.info["run"], "map")
    got = np.empty(n, np.int32)
    m.data.attributes["sky"].data.foreach_get("value", got)
    assert got.tolist() == sky.astype(int).tolist()
    mod = m.modifiers["Gaussians"]
    modifier_input(mod, "Solid Colours", True)
    counts = {}
    for hide in (False, True):
        modifier_input(mod, "Hide Sky", hide)
        m.update_tag()
        counts[hide] = len(m.evaluated_get(bpy.context.evaluated_depsgraph_get()).data.vertices)
    per = 42 + 1  # a realized ico sphere (Detail 2) + the kept point
    assert counts == {False: n * per, True: (n - 5) * per}
    from blender_addon.ops import map_arrays

    arrays = map_arrays(m)
    assert arrays["sky"].tolist() == sky.astype(int).tolist()
    np.savez(tmp_path / "back.npz", **arrays)
    ply_from_map_bundle(tmp_path / "back.npz", tmp_path / "back.ply")
    assert GaussianMap.load_ply(tmp_path / "back.ply").sky.tolist() == sky.tolist()


SCENE_SCRIPT = r"""
import json, sys
import bpy, addon_utils
zip_path, out = sys.argv[1:3]
bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
addon_utils.enable("bl_ext.user_default.blendslam", default_set=True)
bpy.ops.wm.read_factory_settings(use_empty=True)
addon_utils.enable("bl_ext.user_default.blendslam", default_set=True)
scene = bpy.context.scene
no_cam = bpy.types.BLENDSLAM_OT_generate_scene.poll(bpy.context)
bpy.ops.mesh.primitive_cube_add(size=1.0, location=(0, 0, 0))
bpy.ops.mesh.primitive_plane_add(size=8.0, location=(0, 0, -0.5))
cam = bpy.data.objects.new("shot", bpy.data.cameras.new("shot"))
scene.collection.objects.link(cam)
scene.camera = cam
cam.rotation_euler = (1.2, 0, 0.3)
for f, x in ((1, 0.0), (4, 0.4)):
    cam.location = (x - 1.0, -4.0, 1.2)
    cam.keyframe_insert("location", frame=f)
scene.frame_start, scene.frame_end = 1, 4
scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 48, 32, 100
scene.render.engine = "CYCLES"
scene.cycles.samples, scene.cycles.use_denoising = 2, False
s = scene.blendslam
s.generate_out, s.scene_samples = out, 2
try:
    result, message = sorted(bpy.ops.blendslam.generate_scene()), ""
except RuntimeError as e:
    result, message = ["ERROR"], str(e).strip()
print("RESULT " + json.dumps({"no_camera_poll": no_cam, "result": result, "message": message, "sequence": s.sequence,
                              "status": bpy.context.window_manager.blendslam_status, "file": bpy.data.filepath}))
"""


def test_generate_from_this_scene(addon_zip, tmp_path):
    """The panel's "Generate from this scene": the open (unsaved) scene is copied to a .blend and rendered by
    `blendslam generate scene` in the add-on's subprocess; greyed out without a camera; the sequence reads."""
    script = tmp_path / "scene.py"
    script.write_text(SCENE_SCRIPT)
    env = {**os.environ, "BLENDER_USER_RESOURCES": str(tmp_path / "blender_user"), "HOME": str(tmp_path)}
    env.pop("BLENDSLAM_PYTHON", None)
    out = tmp_path / "seq"
    p = subprocess.run([sys.executable, str(script), str(addon_zip), str(out)], capture_output=True, text=True, env=env,
                       timeout=600, cwd=tmp_path)
    line = next((ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")), None)
    assert line, p.stdout[-2000:] + p.stderr[-2000:]
    res = json.loads(line[7:])
    assert res["no_camera_poll"] is False and res["result"] == ["FINISHED"], res
    assert res["sequence"] == str(out) and "generated 4 frames of this scene" in res["status"] and res["file"] == ""
    from slam_core.data import BlendslamSequence

    seq = BlendslamSequence(out)
    assert len(seq) == 4 and seq.camera.width == 48 and seq[3].depth.max() > 0
    assert np.linalg.norm(seq.groundtruth_poses()[3][:3, 3] - seq.groundtruth_poses()[0][:3, 3]) == pytest.approx(0.4, abs=1e-4)


def test_panel_settings_for_moving_objects_reach_the_commands(tmp_path, monkeypatch):
    """Generate's "Moving objects" becomes --dynamic N, Run SLAM's "Mask moving objects" --set mask=oracle; both
    off leave the commands as they were."""
    from types import SimpleNamespace

    from blender_addon import ops

    monkeypatch.setattr(ops, "python_path", lambda context: sys.executable)  # the interpreter is not under test

    def job_argv(op_cls, **settings):
        base = dict(kind="outdoor", frames=12, seed=3, width=64, height=48, dynamic=0, generate_out=str(tmp_path / "g"),
                    system="s3po", sequence=str(tmp_path), prior="auto", features="auto", run_out=str(tmp_path / "r"),
                    live_every=0, mask_moving=False, scene_points=False)
        ctx = SimpleNamespace(scene=SimpleNamespace(blendslam=SimpleNamespace(**{**base, **settings})),
                              preferences=SimpleNamespace(addons={}))
        op = SimpleNamespace(export_steps=lambda *a: [])  # the run's export / import steps are not looked at here
        return [str(a) for a in op_cls.make_job(op, ctx).steps[0].argv]

    gen = job_argv(ops.BLENDSLAM_OT_generate)
    assert "--dynamic" not in gen
    gen = job_argv(ops.BLENDSLAM_OT_generate, dynamic=8)
    assert gen[gen.index("--dynamic") + 1] == "8"
    run = job_argv(ops.BLENDSLAM_OT_run_slam)
    assert "mask=oracle" not in run
    run = job_argv(ops.BLENDSLAM_OT_run_slam, mask_moving=True)
    assert run[run.index("--set") + 1] == "mask=oracle"
