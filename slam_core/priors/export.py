"""``blendslam export-prior``: run a prior over a sequence and write the precomputed format.

Frame ``i`` is predicted in the batch ``[frame 0 (anchor), frame i-1, frame i]`` (just ``[frame 0]``
for the first), matches are requested between ``i-1`` and ``i``; frame i's output, its pose in the
prior's own world (the anchor's frame) and the matches are written.
"""

from __future__ import annotations

from pathlib import Path

from slam_core.priors.base import GeometryPrior, PriorFrame
from slam_core.priors.precomputed import PrecomputedWriter
from slam_core.utils.progress import Progress


def export_prior(seq, prior: GeometryPrior, out, progress: bool = True) -> list[PriorFrame]:
    out = Path(out)
    w = PrecomputedWriter(out, seq.camera.width, seq.camera.height,
                          source={**getattr(prior, "describe", lambda: {"prior": prior.name})(),
                                  "sequence": str(getattr(seq, "root", ""))})
    bar = Progress(len(seq), desc="export-prior", enabled=progress)
    written = []
    anchor = seq[0]
    prev = None
    for i in range(len(seq)):
        f = seq[i]
        if i == 0:
            batch = prior.predict([anchor])
            pf = batch.frames[0]
        else:
            batch = prior.predict([anchor, prev, f], pairs=[(1, 2)] if prior.provides_matches else [])
            pf = batch.frames[2]
            if (1, 2) in batch.matches and batch.matches[(1, 2)] is not None:
                w.add_matches(prev.index, f.index, batch.matches[(1, 2)])
        w.add_frame(pf, pf.T_anchor_cam)
        written.append(pf)
        prev = f
        bar.update()
    w.close()
    return written
