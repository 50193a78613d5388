"""The Gaussian map shared by MonoEM-GS and S3PO-GS, and its files.

Fields are activated values (scales in metres, unit quaternions w first, opacities in [0, 1],
colours in [0, 1]); optimisers work on ``log_scales`` / ``logit_opacities`` views they make
themselves. Every per-Gaussian field has the same first dimension; selection, removal and
concatenation keep them aligned.

Files:
  * ``save_ply`` / ``load_ply``: the INRIA 3DGS layout (``x y z nx ny nz f_dc_0..2 [f_rest_*]
    opacity scale_0..2 rot_0..3``, float32, opacity as a logit, scales as logs, rot_0 = w), so
    standard splat viewers open it; SH degree 0 by default (``sh_degree=3`` pads f_rest_0..44 for
    the INRIA code); extra ``class_id`` (int) property and, for maps that flag them, ``sky`` (uchar, 1 =
    a sky / background Gaussian: drawn, but no surface); our normals in nx ny nz; features in a
    sidecar ``<name>.features.npy``. ``load_ply`` also reads SuperSplat's compressed PLY.
  * ``save_state`` / ``load_state``: lossless ``.npz`` of every field including the statistics.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
import torch

from slam_core.errors import FormatError
from slam_core.io.ply import decompress_supersplat, is_supersplat, read_ply_elements, write_ply

SH_C0 = 0.28209479177387814
STATE_FORMAT = "blendslam-gaussian-map"
STATE_VERSION = 1


@dataclass
class GaussianMap:
    means: torch.Tensor          # [N, 3] world, metres
    scales: torch.Tensor         # [N, 3] standard deviations along the local axes, metres
    rotations: torch.Tensor      # [N, 4] unit quaternions (w, x, y, z)
    colors: torch.Tensor         # [N, 3] in [0, 1]
    opacities: torch.Tensor      # [N] in [0, 1]
    normals: torch.Tensor        # [N, 3] unit (0 where unknown)
    class_ids: torch.Tensor      # [N] int64, -1 = unknown
    n_obs: torch.Tensor          # [N] int64 observation count
    weight: torch.Tensor         # [N] accumulated fusion weight
    kf_birth: torch.Tensor       # [N] int64 keyframe that created the Gaussian (-1 = none)
    features: torch.Tensor | None = None  # [N, D] fixed per-Gaussian features (open-set queries)
    sky: torch.Tensor | None = None       # [N] bool: sky / background Gaussians (no surface; S3PO-GS); None = none

    # ------------------------------------------------------------------ construction
    @staticmethod
    def empty(feature_dim: int = 0, dtype=torch.float32, device="cpu") -> "GaussianMap":
        return GaussianMap.create(torch.zeros(0, 3, dtype=dtype, device=device),
                                  features=torch.zeros(0, feature_dim, dtype=dtype, device=device) if feature_dim else None)

    @staticmethod
    def create(means, scales=None, rotations=None, colors=None, opacities=None, normals=None, class_ids=None,
               features=None, kf_birth: int | torch.Tensor = -1, sky=None) -> "GaussianMap":
        means = torch.as_tensor(means)
        n, dt, dev = means.shape[0], means.dtype if means.is_floating_point() else torch.float32, means.device
        means = means.to(dt)
        f = lambda x, default: torch.as_tensor(x, dtype=dt, device=dev) if x is not None else default  # noqa: E731
        rot = f(rotations, torch.tensor([1.0, 0, 0, 0], dtype=dt, device=dev).repeat(n, 1))
        rot = rot / torch.linalg.norm(rot, dim=-1, keepdim=True).clamp(min=1e-12)
        kb = torch.as_tensor(kf_birth, dtype=torch.int64, device=dev)
        m = GaussianMap(
            means=means,
            scales=f(scales, torch.full((n, 3), 0.01, dtype=dt, device=dev)),
            rotations=rot,
            colors=f(colors, torch.full((n, 3), 0.5, dtype=dt, device=dev)),
            opacities=f(opacities, torch.full((n,), 0.5, dtype=dt, device=dev)),
            normals=f(normals, torch.zeros(n, 3, dtype=dt, device=dev)),
            class_ids=torch.as_tensor(class_ids, dtype=torch.int64, device=dev) if class_ids is not None
            else torch.full((n,), -1, dtype=torch.int64, device=dev),
            n_obs=torch.zeros(n, dtype=torch.int64, device=dev),
            weight=torch.zeros(n, dtype=dt, device=dev),
            kf_birth=kb.expand(n).clone() if kb.dim() == 0 else kb,
            features=f(features, None),
            sky=None if sky is None else torch.as_tensor(sky, dtype=torch.bool, device=dev),
        )
        m.validate()
        return m

    def sky_mask(self) -> torch.Tensor:
        """[N] bool: the sky Gaussians (all False for a map without the flag)."""
        if self.sky is None:
            return torch.zeros(len(self), dtype=torch.bool, device=self.means.device)
        return self.sky

    # ------------------------------------------------------------------ invariants
    def _per_gaussian(self):
        return [(fl.name, getattr(self, fl.name)) for fl in fields(self) if getattr(self, fl.name) is not None]

    def __len__(self) -> int:
        return int(self.means.shape[0])

    def validate(self) -> None:
        n = len(self)
        expect = {"means": 3, "scales": 3, "rotations": 4, "colors": 3, "normals": 3}
        for name, t in self._per_gaussian():
            if t.shape[0] != n:
                raise ValueError(f"GaussianMap.{name} has {t.shape[0]} rows, means has {n}")
            if name in expect and tuple(t.shape[1:]) != (expect[name],):
                raise ValueError(f"GaussianMap.{name} must be [N, {expect[name]}], got {tuple(t.shape)}")
            if name in ("opacities", "class_ids", "n_obs", "weight", "kf_birth", "sky") and t.dim() != 1:
                raise ValueError(f"GaussianMap.{name} must be [N], got {tuple(t.shape)}")

    # ------------------------------------------------------------------ editing (new maps, fields aligned)
    def select(self, idx) -> "GaussianMap":
        """Gaussians at ``idx`` (a bool mask [N] or integer indices)."""
        return GaussianMap(**{"features": None, "sky": None, **{name: t[idx] for name, t in self._per_gaussian()}})

    def remove(self, mask) -> "GaussianMap":
        return self.select(~torch.as_tensor(mask, dtype=torch.bool, device=self.means.device))

    def concat(self, other: "GaussianMap") -> "GaussianMap":
        if (self.features is None) != (other.features is None):
            raise ValueError("cannot concatenate maps with and without features")
        out = {}
        for fl in fields(self):
            a, b = getattr(self, fl.name), getattr(other, fl.name)
            if fl.name == "sky":  # a map without the flag has no sky Gaussians
                a, b = (None, None) if a is None and b is None else (self.sky_mask(), other.sky_mask())
            out[fl.name] = None if a is None else torch.cat([a, b.to(a.device, a.dtype)])
        return GaussianMap(**out)

    # ------------------------------------------------------------------ row access (in place, for fusion)
    def rows(self, idx: np.ndarray, *names: str) -> tuple[np.ndarray, ...]:
        """float64 numpy copies of the fields ``names`` at the rows ``idx`` (integer indices): what a
        fusion step reads, without converting the whole map."""
        t = torch.from_numpy(np.asarray(idx, dtype=np.int64))
        return tuple(getattr(self, n)[t].detach().double().cpu().numpy() for n in names)

    def update_rows(self, idx: np.ndarray, add: dict | None = None, **values) -> None:
        """Write ``values`` (field -> array [len(idx), ...]) into the rows ``idx`` in place, and add
        ``add`` (field -> array or scalar) to those rows' fields (weights, observation counts)."""
        t = torch.from_numpy(np.asarray(idx, dtype=np.int64))
        for name, v in values.items():
            dst = getattr(self, name)
            dst[t] = torch.as_tensor(np.asarray(v), dtype=dst.dtype)
        for name, v in (add or {}).items():
            dst = getattr(self, name)
            dst[t] += torch.as_tensor(np.asarray(v), dtype=dst.dtype) if np.ndim(v) else v

    def bbox_indices(self, lo, hi) -> torch.Tensor:
        lo = torch.as_tensor(lo, dtype=self.means.dtype, device=self.means.device)
        hi = torch.as_tensor(hi, dtype=self.means.dtype, device=self.means.device)
        return torch.nonzero(((self.means >= lo) & (self.means <= hi)).all(-1)).squeeze(-1)

    def submap_bbox(self, lo, hi) -> tuple["GaussianMap", torch.Tensor]:
        """The Gaussians whose means lie in the axis-aligned box [lo, hi], and their indices."""
        idx = self.bbox_indices(lo, hi)
        return self.select(idx), idx

    def covariances(self) -> torch.Tensor:
        from slam_core.raster.project import covariance_3d

        return covariance_3d(self.rotations, self.scales)

    def surface_samples(self, idx=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Points standing for the surface each Gaussian (those at ``idx``, indices, when given) spans: its
        mean and 8 points at one sigma along its two largest axes. Returns (points [9N, 3], normals [9N, 3],
        colours [9N, 3]). Only the fields read are gathered (a submap never copies the features)."""
        from slam_core.geometry.rotations import matrix_from_quat_wxyz as quat_to_rotmat

        take = lambda t: t.detach() if idx is None else t.detach()[idx]  # noqa: E731
        if (len(self) if idx is None else len(idx)) == 0:
            z = np.zeros((0, 3))
            return z, z, z
        R = quat_to_rotmat(take(self.rotations)).double().cpu().numpy()
        s = take(self.scales).double().cpu().numpy()
        order = np.argsort(-s, axis=1)
        a1 = np.take_along_axis(R, order[:, None, :1], 2)[..., 0] * np.take_along_axis(s, order[:, :1], 1)
        a2 = np.take_along_axis(R, order[:, None, 1:2], 2)[..., 0] * np.take_along_axis(s, order[:, 1:2], 1)
        mu = take(self.means).double().cpu().numpy()
        offs = [(0, 0), (1, 0), (-1, 0), (0, 1), (0, -1), (0.7, 0.7), (-0.7, 0.7), (0.7, -0.7), (-0.7, -0.7)]
        P = np.concatenate([mu + a * a1 + b * a2 for a, b in offs])
        k = len(offs)
        return (P, np.tile(take(self.normals).double().cpu().numpy(), (k, 1)),
                np.tile(take(self.colors).double().cpu().numpy(), (k, 1)))

    def to(self, device=None, dtype=None) -> "GaussianMap":
        out = {}
        for name, t in self._per_gaussian():
            out[name] = t.to(device=device, dtype=dtype if (dtype is not None and t.is_floating_point()) else None)
        out.setdefault("features", None)
        out.setdefault("sky", None)
        return GaussianMap(**out)

    def render(self, camera, T_world_cam, **kw):
        from slam_core.raster import render

        return render(self.means, self.rotations, self.scales, self.opacities, self.colors, camera, T_world_cam, **kw)

    # ------------------------------------------------------------------ files
    def save_ply(self, path, sh_degree: int = 0) -> None:
        """The INRIA 3DGS layout. The map's colour is SH degree 0; ``sh_degree`` 1-3 pads the
        ``f_rest_*`` coefficients with zeros (3 ((d + 1)^2 - 1) of them: 45 for degree 3, the INRIA
        code's default, which refuses a file with fewer)."""
        path = Path(path)
        if sh_degree not in (0, 1, 2, 3):
            raise ValueError(f"sh_degree must be 0, 1, 2 or 3, got {sh_degree!r}")
        n = len(self)
        n_rest = 3 * ((sh_degree + 1) ** 2 - 1)
        names = (["x", "y", "z", "nx", "ny", "nz"] + [f"f_dc_{i}" for i in range(3)] + [f"f_rest_{i}" for i in range(n_rest)]
                 + ["opacity"] + [f"scale_{i}" for i in range(3)] + [f"rot_{i}" for i in range(4)])
        dtype = [(k, "<f4") for k in names] + [("class_id", "<i4")] + ([("sky", "u1")] if self.sky is not None else [])
        v = np.zeros(n, dtype)
        c = lambda t: t.detach().cpu().double().numpy()  # noqa: E731
        P, N, C = c(self.means), c(self.normals), c(self.colors)
        for i, k in enumerate("xyz"):
            v[k] = P[:, i]
            v["n" + k] = N[:, i]
        for i in range(3):
            v[f"f_dc_{i}"] = (C[:, i] - 0.5) / SH_C0
            v[f"scale_{i}"] = np.log(np.maximum(c(self.scales)[:, i], 1e-12))
        o = np.clip(c(self.opacities), 1e-7, 1 - 1e-7)
        v["opacity"] = np.log(o / (1 - o))
        R = c(self.rotations)
        for i in range(4):
            v[f"rot_{i}"] = R[:, i]
        v["class_id"] = c(self.class_ids).astype(np.int32)
        if self.sky is not None:  # S3PO-GS' sky Gaussians: 1 (viewers ignore the property)
            v["sky"] = self.sky.cpu().numpy().astype(np.uint8)
        write_ply(path, v, comments=[f"blendslam Gaussian map (INRIA 3DGS layout, SH degree {sh_degree}"
                                     + (")" if sh_degree == 0 else "; the colour is degree 0, f_rest zero)")])
        side = path.with_suffix(".features.npy")
        if self.features is not None:
            np.save(side, self.features.detach().cpu().numpy())
        elif side.exists():
            side.unlink()

    @staticmethod
    def load_ply(path, dtype=torch.float32) -> "GaussianMap":
        path = Path(path)
        elements = read_ply_elements(path)
        v = decompress_supersplat(elements, path) if is_supersplat(elements) else elements["vertex"]
        need = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2",
                "rot_0", "rot_1", "rot_2", "rot_3"]
        missing = [k for k in need if k not in (v.dtype.names or ())]
        if missing:
            raise FormatError(f"{path}: not a 3DGS Gaussian PLY (missing {', '.join(missing[:4])}...)")
        col = lambda *ks: np.stack([v[k].astype(np.float64) for k in ks], 1)  # noqa: E731
        has_n = all(k in v.dtype.names for k in ("nx", "ny", "nz"))
        for k in need + (["nx", "ny", "nz"] if has_n else []):
            bad = ~np.isfinite(v[k].astype(np.float64))
            if bad.any():
                raise FormatError(f"{path}: {int(bad.sum())} of {len(v)} Gaussians have a non-finite {k}")
        rot = col("rot_0", "rot_1", "rot_2", "rot_3")
        if len(v) and float(np.linalg.norm(rot, axis=1).min()) < 1e-8:
            raise FormatError(f"{path}: {int((np.linalg.norm(rot, axis=1) < 1e-8).sum())} Gaussians have a zero rotation quaternion")
        with np.errstate(over="ignore"):
            scales = np.exp(col("scale_0", "scale_1", "scale_2"))
            opac = 1 / (1 + np.exp(-v["opacity"].astype(np.float64)))
        if not np.all(np.isfinite(scales)) or (len(v) and float(scales.max()) > 1e6):
            raise FormatError(f"{path}: Gaussian scales beyond 1e6 m (log-scales out of range)")
        cid = None
        if "class_id" in v.dtype.names:
            cid = v["class_id"].astype(np.int64)
            if len(cid) and int(cid.min()) < -1:
                raise FormatError(f"{path}: class_id {int(cid.min())} (ids are >= 0, -1 = unknown)")
        feats = None
        side = path.with_suffix(".features.npy")
        if side.exists():
            feats = load_features_file(side, len(v))
        sky = (v["sky"] != 0) if "sky" in v.dtype.names else None
        m = GaussianMap.create(
            torch.tensor(col("x", "y", "z"), dtype=dtype),
            scales=torch.tensor(scales, dtype=dtype),
            rotations=torch.tensor(rot, dtype=dtype),
            colors=torch.tensor(0.5 + SH_C0 * col("f_dc_0", "f_dc_1", "f_dc_2"), dtype=dtype),
            opacities=torch.tensor(opac, dtype=dtype),
            normals=torch.tensor(col("nx", "ny", "nz"), dtype=dtype) if has_n else None,
            class_ids=torch.tensor(cid) if cid is not None else None,
            features=torch.tensor(feats, dtype=dtype) if feats is not None else None,
            sky=torch.from_numpy(np.ascontiguousarray(sky)) if sky is not None else None,
        )
        return m

    def save_state(self, path) -> None:
        arrays = {name: t.detach().cpu().numpy() for name, t in self._per_gaussian()}
        with open(Path(path), "wb") as fh:  # a file handle keeps the name exactly as given
            np.savez(fh, __format__=np.array(STATE_FORMAT), __version__=np.array(STATE_VERSION), **arrays)

    @staticmethod
    def load_state(path, device="cpu") -> "GaussianMap":
        path = Path(path)
        if not path.is_file():
            raise FormatError(f"{path}: map state file not found")
        try:
            z = np.load(path, allow_pickle=False)
            if not hasattr(z, "files"):
                raise FormatError(f"{path}: not a blendslam map state file (a bare .npy array, not an .npz)")
            with z:
                fmt = str(z["__format__"]) if "__format__" in z.files else None
                if fmt != STATE_FORMAT:
                    raise FormatError(f"{path}: not a blendslam map state file")
                arrays = {fl.name: z[fl.name] for fl in fields(GaussianMap) if fl.name in z.files}
        except FormatError:
            raise
        except Exception as e:  # zipfile / zlib / pickle / truncation errors of a corrupt file
            raise FormatError(f"{path}: unreadable map state ({type(e).__name__}: {' '.join(str(e).split())[:120]})") from None
        missing = [fl.name for fl in fields(GaussianMap) if fl.name not in arrays and fl.name not in ("features", "sky")]
        if missing:
            raise FormatError(f"{path}: map state lacks {', '.join(missing)}")
        for name, a in arrays.items():
            if a.dtype.kind not in "fiub":
                raise FormatError(f"{path}: {name} has {a.dtype} values, not numbers")
            if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
                raise FormatError(f"{path}: {name} has non-finite values")
        rot = arrays["rotations"]
        if rot.ndim == 2 and rot.shape[1] == 4 and len(rot) and float(np.linalg.norm(rot, axis=1).min()) < 1e-8:
            raise FormatError(f"{path}: zero rotation quaternions")
        try:
            m = GaussianMap(**{"features": None, "sky": None,
                               **{k: torch.from_numpy(np.ascontiguousarray(a)).to(device) for k, a in arrays.items()}})
            m.validate()
        except (ValueError, TypeError) as e:
            raise FormatError(f"{path}: inconsistent map state ({e})") from None
        return m


def load_features_file(path, n: int) -> np.ndarray:
    """The per-Gaussian feature sidecar ``map.features.npy``: a plain float array [n, D] of finite
    values. Pickled objects are never loaded; a truncated, corrupt or mismatched file is a FormatError."""
    path = Path(path)
    try:
        f = np.load(path, allow_pickle=False)
    except ValueError as e:
        why = "pickled objects are not loaded" if "pickle" in str(e) else " ".join(str(e).split())[:120]
        raise FormatError(f"{path}: unreadable features ({why})") from None
    except (EOFError, OSError) as e:
        raise FormatError(f"{path}: unreadable features (truncated or not a .npy file: {e})") from None
    except Exception as e:  # zipfile.BadZipFile and friends
        raise FormatError(f"{path}: unreadable features ({type(e).__name__})") from None
    if not isinstance(f, np.ndarray):
        f.close()
        raise FormatError(f"{path}: expected one .npy array, found an .npz archive")
    if f.ndim != 2 or f.dtype.kind not in "fiu":
        raise FormatError(f"{path}: expected a number array [Gaussians, D], found {f.dtype} {f.shape}")
    if f.shape[0] != n:
        raise FormatError(f"{path}: {f.shape[0]} feature rows for {n} Gaussians")
    if not np.all(np.isfinite(f)):
        raise FormatError(f"{path}: non-finite feature values")
    return f
