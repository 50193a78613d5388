"""Read and check a bundle: the arrays ``blendslam blender export`` hands to the add-on (numpy only).

The format is documented in ``blendslam/blender_bundle.py``; every pose in it is already in Blender
axes (converted by the core's one conversion function), so nothing here touches camera conventions.
Everything is checked before the first datablock is made: a bad bundle is one clear message and
nothing in the scene.
"""

from __future__ import annotations

import json

import numpy as np

BUNDLE_FORMAT = "blendslam-blender-bundle"
BUNDLE_VERSION = 1

# key -> (dtype kind, trailing shape); the first dimension is checked per group below
_SHAPES = {
    "means": ("f", (3,)), "scales": ("f", (3,)), "rotations": ("f", (4,)), "colors": ("f", (3,)),
    "opacities": ("f", ()), "class_ids": ("i", ()),
    "frame_ids": ("i", ()), "camera_matrix_world": ("f", (4, 4)), "T_world_cam": ("f", (4, 4)),
    "keyframe_rows": ("i", ()), "frustums": ("f", (5, 3)), "alignment": ("f", (4, 4)),
    "gt_frame_ids": ("i", ()), "gt_positions": ("f", (3,)), "gt_camera_matrix_world": ("f", (4, 4)),
}
_GROUPS = [("means", "scales", "rotations", "colors", "opacities", "class_ids"),
           ("frame_ids", "camera_matrix_world", "T_world_cam"),
           ("gt_frame_ids", "gt_positions", "gt_camera_matrix_world")]


class BundleError(Exception):
    """A bundle that is missing, unreadable or inconsistent (one line, shown in the operator's report)."""


class Bundle:
    """The checked arrays of one run; attribute access (``b.means``), ``b.info`` is a dict."""

    def __init__(self, arrays: dict, info: dict, source: str):
        self._a, self.info, self.source = arrays, info, source

    def __getattr__(self, key):
        try:
            return self.__dict__["_a"][key]
        except KeyError:
            raise AttributeError(key) from None

    def has(self, key) -> bool:
        return key in self._a

    @property
    def n(self) -> int:
        return len(self._a["means"])

    @property
    def name(self) -> str:
        return self.info.get("name") or "run"


def load_bundle(src) -> Bundle:
    """A bundle from an ``.npz`` path or from the dict ``export_bundle`` returns. Raises BundleError."""
    name = "bundle" if isinstance(src, dict) else str(src)
    if isinstance(src, dict):
        arrays = dict(src)
    else:
        try:
            with np.load(src, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except FileNotFoundError:
            raise BundleError(f"{name}: bundle not found") from None
        except Exception as e:  # zip / header errors of a corrupt file
            raise BundleError(f"{name}: unreadable bundle ({type(e).__name__})") from None
    if str(arrays.get("__format__", "")) != BUNDLE_FORMAT:
        raise BundleError(f"{name}: not a blendslam bundle")
    if int(arrays.get("__version__", -1)) > BUNDLE_VERSION:
        raise BundleError(f"{name}: bundle version {int(arrays['__version__'])} is newer than this add-on")
    try:
        info = json.loads(str(arrays["info"]))
    except (KeyError, ValueError):
        raise BundleError(f"{name}: bundle has no readable info") from None
    for key, (kind, tail) in _SHAPES.items():
        if key not in arrays:
            raise BundleError(f"{name}: bundle lacks '{key}'")
        a = np.asarray(arrays[key])
        if a.dtype.kind not in (kind, "u" if kind == "i" else kind) or a.shape[a.ndim - len(tail):] != tail \
                or a.ndim != len(tail) + (key != "alignment"):
            raise BundleError(f"{name}: '{key}' has shape {a.shape} ({a.dtype}), expected [..., {tail}] {kind}")
        arrays[key] = a
    for group in _GROUPS:
        lens = {k: len(arrays[k]) for k in group}
        if len(set(lens.values())) > 1:
            raise BundleError(f"{name}: inconsistent lengths {lens}")
    if len(arrays["frustums"]) not in (0, len(arrays["keyframe_rows"])):  # none without a camera
        raise BundleError(f"{name}: {len(arrays['frustums'])} frustums for {len(arrays['keyframe_rows'])} keyframes")
    m = arrays["means"]
    if not (np.isfinite(m).all() and np.isfinite(arrays["scales"]).all() and np.isfinite(arrays["rotations"]).all()):
        raise BundleError(f"{name}: the map has non-finite values")
    if len(arrays["keyframe_rows"]) and (arrays["keyframe_rows"].max() >= len(arrays["frame_ids"])
                                         or arrays["keyframe_rows"].min() < 0):
        raise BundleError(f"{name}: keyframe rows out of range")
    if "sky" in arrays and (np.asarray(arrays["sky"]).shape != (len(m),) or np.asarray(arrays["sky"]).dtype.kind not in "uib"):
        raise BundleError(f"{name}: 'sky' must be [{len(m)}] integers, got {np.asarray(arrays['sky']).shape}")
    if ("scene_points" in arrays) != ("scene_colors" in arrays) or \
            ("scene_points" in arrays and arrays["scene_points"].shape != arrays["scene_colors"].shape):
        raise BundleError(f"{name}: scene points and colours disagree")
    return Bundle(arrays, info, name)
