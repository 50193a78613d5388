"""Contact sheet: one row per frame with RGB, depth, normals, instance and class labels."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from slam_core.data.sequence import Sequence
from slam_core.errors import BlendslamError, DatasetError
from slam_core.io.images import write_png


def label_colors(ids: np.ndarray) -> np.ndarray:
    """Stable pseudo-random colour per integer id (0 stays black). ids [H, W] -> [H, W, 3] uint8."""
    ids = ids.astype(np.uint32)
    h = (ids * np.uint32(2654435761)) & np.uint32(0xFFFFFFFF)
    rgb = np.stack([(h >> 8) & 255, (h >> 16) & 255, (h >> 24) & 255], -1).astype(np.uint8)
    rgb = (rgb // 2 + 96).astype(np.uint8)
    rgb[ids == 0] = 0
    return rgb


def depth_colors(depth: np.ndarray, dmax: float | None = None) -> np.ndarray:
    import cv2

    valid = depth > 0
    if dmax is None:
        dmax = float(np.percentile(depth[valid], 98)) if valid.any() else 1.0
    x = np.clip(depth / max(dmax, 1e-6), 0, 1)
    img = cv2.applyColorMap((x * 255).astype(np.uint8), cv2.COLORMAP_TURBO)[..., ::-1].copy()
    img[~valid] = 0
    return img


def normal_colors(n: np.ndarray) -> np.ndarray:
    valid = np.linalg.norm(n, axis=-1) > 0.5
    img = np.round((np.clip(n, -1, 1) * 0.5 + 0.5) * 255).astype(np.uint8)
    img[~valid] = 0
    return img


def write_contact_sheet(seq: Sequence, out, n_frames: int = 4) -> Path:
    import cv2

    n = len(seq)
    if n == 0:
        raise DatasetError(f"{getattr(seq, 'root', seq)}: the sequence has no frames")
    if isinstance(n_frames, bool) or not isinstance(n_frames, int) or n_frames < 1:
        raise BlendslamError(f"a contact sheet needs at least one frame, got {n_frames!r}")
    idx = np.unique(np.linspace(0, n - 1, min(n_frames, n)).round().astype(int))
    rows = []
    titles = ["rgb", "depth", "normal", "instance", "class"]
    for i in idx:
        f = seq[i]
        blank = np.zeros_like(f.rgb)  # a dataset without that modality (TUM has no normals or labels)
        tiles = [f.rgb, blank if f.depth is None else depth_colors(f.depth),
                 blank if f.normal is None else normal_colors(f.normal),
                 blank if f.instance is None else label_colors(f.instance),
                 blank if f.class_id is None
                 else label_colors(f.class_id.astype(np.uint32) * 7919 + 1) * (f.class_id > 0)[..., None]]
        row = np.concatenate([np.pad(t, ((2, 2), (2, 2), (0, 0)), constant_values=255) for t in tiles], 1)
        rows.append(row)
    sheet = np.concatenate(rows, 0)
    w = seq.camera.width + 4  # one tile with its padding
    scale = max(1, int(np.ceil(480 / sheet.shape[1])))
    if scale > 1:
        sheet = np.repeat(np.repeat(sheet, scale, 0), scale, 1)
    header = np.full((22, sheet.shape[1], 3), 255, np.uint8)
    for k, t in enumerate(titles):
        cv2.putText(header, t, (k * w * scale + 6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    sheet = np.concatenate([header, sheet], 0)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    from slam_core.io.atomic import write_atomic

    write_atomic(out, lambda p: write_png(p, sheet))  # never half a PNG at ``out``
    return out
