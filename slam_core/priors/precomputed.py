"""``precomputed``: prior outputs on disk, one file per frame (docs/priors.md), so a foundation
model run elsewhere (on a GPU machine) feeds blendslam here.

Folder layout::

    PRIOR/prior.json                 {"format": "blendslam-prior", "version": 1, "width", "height",
                                      "source": {...what made it...}, "frames": [indices]}
    PRIOR/frames/NNNNNN.npz          depth [H, W] f32, conf [H, W] f32, pts_cam [H, W, 3] f32,
                                     optional T_world_cam [4, 4] f64 (the prior's own poses, any frame)
    PRIOR/matches/AAAAAA_BBBBBB.npz  uv_a [M, 2] f32, uv_b [M, 2] f32, conf [M] f32
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from slam_core.geometry.poses import inverse_general
from slam_core.io.atomic import atomic_path, write_json_atomic
from slam_core.priors.base import GeometryPrior, Matches, PriorBatch, PriorError, PriorFrame

FORMAT = "blendslam-prior"


class PrecomputedWriter:
    def __init__(self, root, width: int, height: int, source: dict):
        self.root = Path(root)
        (self.root / "frames").mkdir(parents=True, exist_ok=True)
        (self.root / "matches").mkdir(exist_ok=True)
        self.meta = {"format": FORMAT, "version": 1, "width": width, "height": height, "source": source, "frames": []}

    def add_frame(self, f: PriorFrame, T_world_cam: np.ndarray | None) -> None:
        arrays = {"depth": f.depth.astype(np.float32), "conf": f.conf.astype(np.float32),
                  "pts_cam": f.pts_cam.astype(np.float32)}
        if T_world_cam is not None:
            arrays["T_world_cam"] = np.asarray(T_world_cam, np.float64)
        with atomic_path(self.root / "frames" / f"{f.index:06d}.npz") as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, **arrays)
        if f.index not in self.meta["frames"]:
            self.meta["frames"].append(f.index)

    def add_matches(self, ia: int, ib: int, m: Matches) -> None:
        with atomic_path(self.root / "matches" / f"{ia:06d}_{ib:06d}.npz") as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, uv_a=m.uv_a, uv_b=m.uv_b, conf=m.conf)

    def close(self) -> None:
        self.meta["frames"].sort()
        write_json_atomic(self.root / "prior.json", self.meta)


class PrecomputedPrior(GeometryPrior):
    name = "precomputed"

    def __init__(self, root):
        from slam_core.io.outdir import read_state

        self.root = Path(root)
        meta_p = self.root / "prior.json"
        marker = read_state(self.root)  # written by export-prior (hand-made folders have none)
        if marker is not None and (marker.get("kind") != "prior" or marker.get("state") != "complete"):
            raise PriorError(f"{self.root}: not a finished prior folder (export-prior was interrupted); rerun it "
                             f"with --force")
        if not meta_p.is_file():
            raise PriorError(f"{meta_p}: missing (not a precomputed prior folder)")
        try:
            self.meta = json.loads(meta_p.read_bytes().decode("utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise PriorError(f"{meta_p}: not valid JSON ({getattr(e, 'msg', e.__class__.__name__)})") from None
        if not isinstance(self.meta, dict):
            raise PriorError(f"{meta_p}: expected a JSON object")
        if self.meta.get("format") != FORMAT:
            raise PriorError(f"{meta_p}: not a blendslam prior (format={self.meta.get('format')!r})")
        for k in ("width", "height"):
            v = self.meta.get(k)
            if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
                raise PriorError(f"{meta_p}: {k!r} must be a whole number > 0, got {v!r}")
        self.provides_poses = True
        self.provides_matches = any((self.root / "matches").glob("*.npz"))

    def describe(self) -> dict:
        return {"prior": "precomputed", "path": str(self.root), "source": self.meta.get("source")}

    def load_frame(self, index: int) -> tuple[PriorFrame, np.ndarray | None]:
        p = self.root / "frames" / f"{index:06d}.npz"
        if not p.is_file():
            raise PriorError(f"{p}: no precomputed prior for frame {index}")
        z = _load_npz(p, ("depth", "conf", "pts_cam"), ("T_world_cam",))
        depth, conf, pts, T = z["depth"], z["conf"], z["pts_cam"], z.get("T_world_cam")
        hw = (self.meta["height"], self.meta["width"])
        if depth.shape != hw or conf.shape != hw or pts.shape != (*hw, 3):
            raise PriorError(f"{p}: arrays do not match the prior's {hw[1]}x{hw[0]} size")
        if not (np.isfinite(depth).all() and np.isfinite(pts).all() and np.isfinite(conf).all()):
            raise PriorError(f"{p}: non-finite depth, points or confidence")
        if depth.size and float(depth.min()) < 0:
            raise PriorError(f"{p}: negative depth (min {float(depth.min()):.4g}; no prediction is 0)")
        if conf.size and not (float(conf.min()) >= 0 and float(conf.max()) <= 1):
            raise PriorError(f"{p}: confidence outside [0, 1]")
        if T is not None:
            T = np.asarray(T, np.float64)
            if T.shape != (4, 4) or not np.isfinite(T).all():
                raise PriorError(f"{p}: T_world_cam must be a finite 4x4 matrix, got shape {T.shape}")
        return PriorFrame(index, pts.astype(np.float32, copy=False), depth.astype(np.float32, copy=False),
                          conf.astype(np.float32, copy=False)), T

    def predict(self, frames, pairs=()) -> PriorBatch:
        loaded = [self.load_frame(f.index) for f in frames]
        T0 = loaded[0][1]
        out = []
        for pf, T in loaded:
            pf.T_anchor_cam = (inverse_general(T0) @ T) if (T is not None and T0 is not None) else None
            out.append(pf)
        matches = {}
        for a, b in pairs:
            ia, ib = frames[a].index, frames[b].index
            p = self.root / "matches" / f"{ia:06d}_{ib:06d}.npz"
            if p.is_file():
                z = _load_npz(p, ("uv_a", "uv_b", "conf"))
                ua, ub, c = z["uv_a"], z["uv_b"], z["conf"]
                if ua.ndim != 2 or ua.shape[1:] != (2,) or ub.shape != ua.shape or c.shape != ua.shape[:1]:
                    raise PriorError(f"{p}: matches need uv_a [M, 2], uv_b [M, 2], conf [M]")
                if not (np.isfinite(ua).all() and np.isfinite(ub).all() and np.isfinite(c).all()):
                    raise PriorError(f"{p}: non-finite matches")
                matches[(a, b)] = Matches(ua, ub, c)
        return PriorBatch(out, matches).check()


def _load_npz(p: Path, need: tuple, optional: tuple = ()) -> dict:
    """The named float arrays of an .npz (never unpickling); a corrupt file or a missing or
    non-numeric array is a PriorError naming the file."""
    try:
        z = np.load(p, allow_pickle=False)
        if not hasattr(z, "files"):
            raise PriorError(f"{p}: not an .npz archive")
        with z:
            missing = [k for k in need if k not in z.files]
            if missing:
                raise PriorError(f"{p}: lacks {', '.join(missing)}")
            out = {k: np.asarray(z[k]) for k in (*need, *optional) if k in z.files}
    except PriorError:
        raise
    except Exception as e:  # zipfile / zlib / truncation / pickled-object errors
        raise PriorError(f"{p}: unreadable prior file ({type(e).__name__}: {' '.join(str(e).split())[:100]})") from None
    for k, a in out.items():
        if a.dtype.kind not in "fiu":
            raise PriorError(f"{p}: {k} has {a.dtype} values, not numbers")
    return out
