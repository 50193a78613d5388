"""``blendslam demo`` / ``make demo``: generate a short indoor sequence and a contact sheet of it.

Needs no model weights: everything runs on the embedded defaults.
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
    meta = seq_dir / "meta.json"
    if meta.is_file():
        import json

        done = json.loads(meta.read_text())
        if done.get("complete") and done.get("params") == cfg.resolved().to_dict():
            print(f"sequence already generated: {seq_dir}")
        else:
            generate(cfg, seq_dir, resume=True)
    else:
        generate(cfg, seq_dir)
    sheet = write_contact_sheet(open_sequence(seq_dir), out / "contact_sheet.png", n_frames=4)
    print(f"contact sheet: {sheet.resolve()}")
    return 0
