"""``blendslam <command>``. Every BlendslamError becomes one line on stderr and exit code 2."""

from __future__ import annotations

import argparse
import sys

from slam_core.errors import BlendslamError


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse's own errors: one line, exit 2
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    from synth.cli import add_generate_arguments

    p = _Parser(prog="blendslam", description="Synthetic ground truth and Gaussian-map monocular SLAM for Blender.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    g = sub.add_parser("generate", help="render a labelled indoor or outdoor sequence")
    add_generate_arguments(g)
    d = sub.add_parser("demo", help="the demo: a short indoor sequence and its contact sheet")
    d.add_argument("--out", default="demo_out", help="output folder (default demo_out)")
    d.add_argument("--frames", type=int, default=12)
    d.add_argument("--resolution", default="320x240")
    d.add_argument("--seed", type=int, default=1)
    c = sub.add_parser("contact-sheet", help="a PNG of RGB / depth / labels of a sequence")
    c.add_argument("data", help="sequence folder")
    c.add_argument("--out", required=True, help="PNG path")
    c.add_argument("--frames", type=int, default=4, help="how many frames (spread over the sequence)")
    return p


def main(argv=None) -> int:
    p = build_parser()
    a = p.parse_args(argv)
    try:
        if a.command == "generate":
            from synth.cli import run_generate

            return run_generate(a)
        if a.command == "demo":
            from blendslam.demo import run_demo

            return run_demo(a.out, frames=a.frames, resolution=a.resolution, seed=a.seed)
        if a.command == "contact-sheet":
            from slam_core.data import open_sequence
            from slam_core.viz.contact_sheet import write_contact_sheet

            path = write_contact_sheet(open_sequence(a.data), a.out, n_frames=a.frames)
            print(f"contact sheet: {path}")
            return 0
    except BlendslamError as e:
        print(f"blendslam {a.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    return 2
