"""Colour a map object by a text query's scores or by classes (the ``display_color`` attribute).

The scores and classes come from ``blendslam query`` (run in a subprocess: RUN/query/scores.npy,
classes.npy + classes.json), one value per Gaussian in map.ply order, which is the mesh's vertex
order. Writing is one ``foreach_set``; ``reset`` restores the map's own colours.
"""

from __future__ import annotations

import numpy as np

from .build import rgba, set_attribute, srgb_to_linear

#: Class colours (sRGB), after matplotlib's tab20; cycled when there are more classes.
PALETTE = np.array([
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75), (227, 119, 194),
    (127, 127, 127), (188, 189, 34), (23, 190, 207), (174, 199, 232), (255, 187, 120), (152, 223, 138),
    (255, 152, 150), (197, 176, 213), (196, 156, 148), (247, 182, 210), (199, 199, 199), (219, 219, 141),
    (158, 218, 229)], np.float32) / 255.0


class QueryError(Exception):
    """Scores or classes that do not fit the imported map (one line)."""


def _colors(obj) -> np.ndarray:
    mesh = obj.data
    if "color" not in mesh.attributes:
        raise QueryError(f"{obj.name}: not an imported blendslam map")
    c = np.empty(len(mesh.vertices) * 4, np.float32)
    mesh.attributes["color"].data.foreach_get("color", c)
    return c.reshape(-1, 4)[:, :3]


def _check(obj, values: np.ndarray, what: str) -> None:
    if values.ndim != 1 or len(values) != len(obj.data.vertices):
        raise QueryError(f"{what} for {values.shape[0] if values.ndim else 0} Gaussians, the imported map has "
                         f"{len(obj.data.vertices)}: re-import the map")


def heat(t: np.ndarray) -> np.ndarray:
    """[N] in [0, 1] -> sRGB [N, 3]: dark red through orange to yellow-white."""
    t = np.clip(t, 0, 1)[:, None]
    lo, mid, hi = np.float32([0.55, 0.05, 0.05]), np.float32([1.0, 0.45, 0.0]), np.float32([1.0, 1.0, 0.7])
    return np.where(t < 0.5, lo + (mid - lo) * (2 * t), mid + (hi - mid) * (2 * t - 1))


def colour_by_scores(obj, scores: np.ndarray, threshold: float) -> int:
    """Gaussians scoring >= threshold in a heat ramp (by score), the rest as dimmed grey. Returns the match count."""
    scores = np.asarray(scores, np.float32)
    _check(obj, scores, "scores")
    grey = _colors(obj).mean(1, keepdims=True).repeat(3, 1) * 0.35
    hit = scores >= threshold
    hi = scores[hit].max() if hit.any() else threshold
    t = (scores - threshold) / max(hi - threshold, 1e-6)
    col = np.where(hit[:, None], srgb_to_linear(heat(t)), grey)
    mesh = obj.data
    set_attribute(mesh, "display_color", "FLOAT_COLOR", rgba(col))
    set_attribute(mesh, "query_score", "FLOAT", scores)
    mesh.update()
    return int(hit.sum())


def colour_by_classes(obj, labels: np.ndarray, names: dict) -> list[tuple[str, tuple, int]]:
    """Each Gaussian in its class's palette colour; returns the legend [(name, sRGB colour, count)],
    largest classes first. ``labels`` [N] ints; ``names`` label -> name (unnamed labels -> 'class k',
    negative -> 'unknown', grey)."""
    labels = np.asarray(labels).astype(np.int64)
    _check(obj, labels, "classes")
    uniq, counts = np.unique(labels, return_counts=True)
    order = np.argsort(-counts)
    lut_keys, legend = uniq[order], []
    srgb = np.zeros((len(labels), 3), np.float32)
    for rank, (lab, cnt) in enumerate(zip(lut_keys, counts[order])):
        colour = np.float32([0.35, 0.35, 0.35]) if lab < 0 else PALETTE[rank % len(PALETTE)]
        srgb[labels == lab] = colour
        legend.append((names.get(int(lab), "unknown" if lab < 0 else f"class {lab}"), tuple(float(x) for x in colour),
                       int(cnt)))
    mesh = obj.data
    set_attribute(mesh, "display_color", "FLOAT_COLOR", rgba(srgb_to_linear(srgb)))
    set_attribute(mesh, "query_class", "INT", labels.astype(np.int32))
    mesh.update()
    return legend


def reset(obj) -> None:
    mesh = obj.data
    set_attribute(mesh, "display_color", "FLOAT_COLOR", rgba(_colors(obj)))
    mesh.update()
