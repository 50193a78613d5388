"""``blendslam addon ...`` and ``blendslam blender ...`` (the Blender add-on's commands)."""

from __future__ import annotations


def add_parsers(sub) -> None:
    """Register the ``addon`` and ``blender`` subcommands on the top-level subparsers."""


def main(a) -> int:
    raise NotImplementedError(a.command)
