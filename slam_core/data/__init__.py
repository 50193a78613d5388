"""Datasets behind one ``Sequence`` interface."""

from slam_core.data.sequence import Frame, Sequence
from slam_core.data.blendslam_format import BlendslamSequence, open_sequence

__all__ = ["Frame", "Sequence", "BlendslamSequence", "open_sequence"]
