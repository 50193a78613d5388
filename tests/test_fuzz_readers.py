"""A seeded fuzz pass over the readers: every file kind of a tiny sequence and run, truncated and
byte-flipped, read through the public reader. Each read either fails with a BlendslamError whose
message is one line, or succeeds with valid values (finite where required, shapes consistent,
depth >= 0, unit quaternions / rotations); any other exception fails the test."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest

from slam_core.errors import BlendslamError

pytestmark = pytest.mark.reliability

MUTATIONS = int(os.environ.get("BLENDSLAM_FUZZ_MUTATIONS", 6))  # per file kind: 2 truncations, then byte flips
SEED = 20240611
FRAME = 2


# ----------------------------------------------------------------------------------- value checks
def _rotation_ok(R) -> bool:
    R = np.asarray(R, float)
    return bool(np.all(np.isfinite(R)) and np.abs(R.T @ R - np.eye(3)).max() < 1e-6 and np.linalg.det(R) > 0)


def check_sequence(seq) -> None:
    cam = seq.camera
    assert all(np.isfinite([cam.fx, cam.fy, cam.cx, cam.cy])) and cam.fx > 0 and cam.fy > 0
    shape = (cam.height, cam.width)
    poses = seq.groundtruth_poses()
    assert poses.shape == (len(seq), 4, 4)
    assert np.all(np.diff(seq.timestamps()) > 0)
    for T in poses:
        assert _rotation_ok(T[:3, :3]) and np.all(np.isfinite(T))
    for f in seq:
        assert f.rgb.shape == (*shape, 3) and f.rgb.dtype == np.uint8
        assert f.depth.shape == shape and np.all(np.isfinite(f.depth)) and f.depth.min() >= 0
        assert f.normal.shape == (*shape, 3) and np.all(np.isfinite(f.normal))
        assert f.instance.shape == shape and f.class_id.shape == shape
        assert set(np.unique(f.class_id).tolist()) <= set(seq.class_names)
        assert set(np.unique(f.instance).tolist()) <= set(seq.instances)


def check_points(seq) -> None:
    sp = seq.scene_points()
    for k in ("x", "y", "z", "nx", "ny", "nz"):
        assert np.all(np.isfinite(sp[k]))
    assert set(np.unique(sp["class"]).tolist()) <= set(seq.class_names)


def check_trajectory(t, T) -> None:
    assert len(t) == len(T) and np.all(np.isfinite(t)) and len(np.unique(t)) == len(t)
    for Ti in T:
        assert _rotation_ok(Ti[:3, :3]) and np.all(np.isfinite(Ti))


def check_map(gm) -> None:
    import torch

    n = len(gm)
    for name, t in (("means", gm.means), ("scales", gm.scales), ("rotations", gm.rotations), ("colors", gm.colors),
                    ("opacities", gm.opacities), ("normals", gm.normals)):
        assert t.shape[0] == n and bool(torch.isfinite(t).all()), name
    assert bool((gm.scales > 0).all())
    assert bool(((gm.opacities >= 0) & (gm.opacities <= 1)).all())
    if n:
        assert float((torch.linalg.norm(gm.rotations, dim=1) - 1).abs().max()) < 1e-4
    assert bool((gm.class_ids >= -1).all())
    if gm.features is not None:
        assert gm.features.shape[0] == n and bool(torch.isfinite(gm.features).all())


# ----------------------------------------------------------------------------------- readers per kind
def _open(root):
    from slam_core.data import open_sequence

    return open_sequence(root)


def read_seq(ctx):
    check_sequence(_open(ctx.seq))


def read_points(ctx):
    check_points(_open(ctx.seq))


def read_traj_file(ctx):
    from slam_core.metrics.evaluate import evaluate_run
    from slam_core.metrics.trajectory import read_trajectory

    t, T = read_trajectory(ctx.run / "trajectory.txt", unique_stamps=True)
    check_trajectory(t, T)
    res = evaluate_run(ctx.run, _open(ctx.seq), plots=False, max_render_frames=2)
    assert np.isfinite(res["ate_rmse_m"]) and res["scale"] > 0


def read_gt_file(ctx):
    check_sequence(_open(ctx.seq))  # the reader refuses repeated / decreasing timestamps in its own format


def read_keyframes(ctx):
    from slam_core.io.run_files import read_keyframes as rk
    from slam_core.metrics.evaluate import evaluate_run

    kf = rk(ctx.run / "keyframes.txt", 6)
    assert all(isinstance(i, int) and 0 <= i < 6 for i in kf) and len(set(kf)) == len(kf)
    evaluate_run(ctx.run, _open(ctx.seq), plots=False, max_render_frames=2)


def read_tracking(ctx):
    from slam_core.io.run_files import read_tracking as rt

    d = rt(ctx.run / "tracking.json")
    assert all(isinstance(f["frame"], int) for f in d["frames"])


def read_config(ctx):
    from slam_core.io.run_files import read_run_config

    assert isinstance(read_run_config(ctx.run), dict)


def read_map(ctx):
    from slam_core.gaussians import GaussianMap

    check_map(GaussianMap.load_ply(ctx.run / "map.ply"))


def read_state(ctx):
    from slam_core.gaussians import GaussianMap

    check_map(GaussianMap.load_state(ctx.run / "map.state.npz"))


def read_features(ctx):
    from slam_core.monoem.query import load_features

    gm, F = load_features(ctx.run)
    check_map(gm)
    assert F.ndim == 2 and F.shape[0] == len(gm) and np.all(np.isfinite(F))


KINDS = {  # kind: (which folder, file, reader)
    "rgb-png": ("seq", f"rgb/{FRAME:06d}.png", read_seq),
    "depth-exr": ("seq", f"depth/{FRAME:06d}.exr", read_seq),
    "normal-exr": ("seq", f"normal/{FRAME:06d}.exr", read_seq),
    "instance-png": ("seq", f"instance/{FRAME:06d}.png", read_seq),
    "class-png": ("seq", f"class/{FRAME:06d}.png", read_seq),
    "groundtruth-tum": ("seq", "groundtruth.txt", read_gt_file),
    "intrinsics-json": ("seq", "intrinsics.json", read_seq),
    "meta-json": ("seq", "meta.json", read_seq),
    "classes-json": ("seq", "classes.json", read_seq),
    "scene-points-ply": ("seq", "scene_points.ply", read_points),
    "trajectory-tum": ("run", "trajectory.txt", read_traj_file),
    "keyframes-txt": ("run", "keyframes.txt", read_keyframes),
    "tracking-json": ("run", "tracking.json", read_tracking),
    "config-json": ("run", "config.json", read_config),
    "map-ply": ("run", "map.ply", read_map),
    "map-state-npz": ("run", "map.state.npz", read_state),
    "map-features-npy": ("run", "map.features.npy", read_features),
}


#: Replacement bytes for the "char" flips: what makes a text file mean something else (digits, signs,
#: separators, JSON punctuation, the letters of nan / inf / true).
CHARS = b"0123456789.-+eE naifNAIFtru#,:{}[]\"\n"


def mutations(raw: bytes, rng: np.random.Generator):
    """MUTATIONS variants of ``raw``: two truncations, then 1, 2, 4, 8, 1, ... changed bytes, by turns
    XOR-ed with a random byte (binary damage) and replaced by one of CHARS (text that still decodes)."""
    n = len(raw)
    for _ in range(2):
        yield "truncate", raw[: int(rng.integers(0, max(n, 1)))]
    for k in range(MUTATIONS - 2):
        flips, style = (1, 2, 4, 8)[k % 4], ("xor", "char")[k % 2]
        b = bytearray(raw)
        for _ in range(flips):
            i = int(rng.integers(0, n))
            b[i] = b[i] ^ int(rng.integers(1, 256)) if style == "xor" else CHARS[int(rng.integers(0, len(CHARS)))]
        yield f"{style}{flips}", bytes(b)


class Ctx:
    def __init__(self, seq, run):
        self.seq, self.run = seq, run


@pytest.mark.parametrize("kind", list(KINDS))
def test_fuzz_reader(kind, tiny_room, tiny_run, tmp_path):
    where, rel, reader = KINDS[kind]
    seq, run = tmp_path / "seq", tmp_path / "run"
    shutil.copytree(tiny_room, seq)
    shutil.copytree(tiny_run, run)
    ctx = Ctx(seq, run)
    target = (seq if where == "seq" else run) / rel
    raw = target.read_bytes()
    reader(ctx)  # the untouched file reads and passes the checks
    rng = np.random.default_rng([SEED, list(KINDS).index(kind)])
    tried, errors, valid, failures = 0, 0, 0, []
    for name, data in mutations(raw, rng):
        tried += 1
        target.write_bytes(data)
        for extra in ("metrics.json",):  # what a previous evaluate_run wrote must not matter
            (run / extra).unlink(missing_ok=True)
        try:
            reader(ctx)
            valid += 1
        except BlendslamError as e:
            msg = str(e)
            if "\n" in msg or not msg.strip():
                failures.append(f"{name}: multi-line or empty message {msg!r}")
            else:
                errors += 1
                if os.environ.get("BLENDSLAM_FUZZ_VERBOSE"):
                    print(f"  {kind} {name}: {msg}")
        except AssertionError as e:
            failures.append(f"{name}: read succeeded with invalid values ({e})")
        except Exception as e:  # noqa: BLE001 - exactly what the test is looking for
            failures.append(f"{name}: {type(e).__name__}: {e}")
    target.write_bytes(raw)
    print(f"fuzz {kind}: tried {tried}, one-line errors {errors}, valid reads {valid}, failures {len(failures)}")
    assert not failures, failures
    assert tried == MUTATIONS and errors + valid == tried
