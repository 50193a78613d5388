"""``blendslam demo`` / ``make demo``: generate a short indoor sequence and a contact sheet of it, run
MonoEM-GS over it, and build the result as a Blender scene (``demo.blend``) with a preview PNG.

Needs no model weights: everything runs on the embedded defaults (the simulated prior, label features).
"""

from __future__ import annotations

from pathlib import Path


def run_demo(out="demo_out", frames: int = 12, resolution: str = "320x240", seed: int = 1) -> int:
    from slam_core.data import open_sequence
    from slam_core.viz.contact_sheet import write_contact_sheet
    from synth.api import generate
    from synth.config import GenerateConfig, parse_resolution

    out = Path(out)
    seq_dir = out / "indoor"
    w, h = parse_resolution(resolution)
    cfg = GenerateConfig("indoor", frames=frames, seed=seed, width=w, height=h)
    from slam_core.io.outdir import read_state

    meta, state = seq_dir / "meta.json", (read_state(seq_dir) or {}).get("state")
    done = {}
    if meta.is_file():
        import json

        try:
            done = json.loads(meta.read_text())
        except ValueError:
            done = {}
    same = done.get("params") == cfg.resolved().to_dict()
    if same and done.get("complete") and state == "complete":
        print(f"sequence already generated: {seq_dir}")
    elif same and state == "writing":
        generate(cfg, seq_dir, resume=True)   # an interrupted demo: finish it
    else:
        generate(cfg, seq_dir, force=True)    # the demo's own folder: another size, or an older layout
    sheet = write_contact_sheet(open_sequence(seq_dir), out / "contact_sheet.png", n_frames=4)
    print(f"contact sheet: {sheet.resolve()}")
    run_dir = out / "run"
    res = _run_slam(seq_dir, run_dir, frames)
    print(f"MonoEM-GS: {res['frames']} frames, {res['gaussians']} Gaussians"
          + (f", ATE {100 * res['ate_rmse_m']:.1f} cm" if "ate_rmse_m" in res else "") + f" -> {run_dir.resolve()}")
    from blendslam.blender_headless import build_blend

    scene = build_blend(run_dir, out / "demo.blend", preview=out / "preview.png", resolution=(960, 480), samples=16)
    print(f"Blender scene: {Path(scene['blend']).resolve()}")
    print(f"preview: {Path(scene['preview']).resolve()}")
    return 0


def _run_slam(seq_dir: Path, run_dir: Path, frames: int) -> dict:
    """MonoEM-GS on the demo sequence (its smallest buffer when the sequence is short)."""
    from slam_core.errors import BlendslamError
    from slam_core.monoem.config import MonoEMConfig
    from slam_core.monoem.run import run_monoem

    cfg = MonoEMConfig.from_overrides({} if frames >= 2 * 4 + 1 else {"buffer_size": 3, "input_stride": 1})
    if frames < cfg.buffer_size + 1:
        raise BlendslamError(f"the demo needs at least {cfg.buffer_size + 1} frames for MonoEM-GS, got {frames}")
    return run_monoem(seq_dir, run_dir, cfg, progress=True, force=True)  # the demo's own run folder
