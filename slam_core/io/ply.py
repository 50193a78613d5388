"""PLY point clouds (binary little-endian or ASCII ``vertex`` element) as numpy structured arrays.

Used for ``scene_points.ply`` now and for INRIA 3DGS maps later; extra properties (normals, colour,
instance, class, ...) are just more fields of the structured array.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from slam_core.errors import FormatError

_PLY_TO_NP = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_NP_TO_PLY = {"i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort", "i4": "int",
              "u4": "uint", "f4": "float", "f8": "double"}


def write_ply(path, vertices: np.ndarray, comments: list[str] | None = None) -> None:
    """Write a structured array (one field per PLY property) as binary little-endian PLY."""
    if vertices.dtype.names is None:
        raise ValueError("write_ply needs a structured array with named fields")
    props = []
    for name in vertices.dtype.names:
        dt = vertices.dtype[name]
        if dt.shape:
            raise ValueError(f"field {name!r} must be scalar per vertex")
        key = dt.newbyteorder("<").str.lstrip("<|>=")
        if key not in _NP_TO_PLY:
            raise ValueError(f"field {name!r}: unsupported dtype {dt}")
        props.append(f"property {_NP_TO_PLY[key]} {name}")
    header = ["ply", "format binary_little_endian 1.0"]
    header += [f"comment {c}" for c in (comments or [])]
    header += [f"element vertex {len(vertices)}", *props, "end_header"]
    le = vertices.astype(vertices.dtype.newbyteorder("<"), copy=False)
    with open(path, "wb") as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        f.write(np.ascontiguousarray(le).tobytes())


def read_ply_elements(path) -> dict:
    """Every element of a PLY file (scalar properties only), by name, as structured arrays in native
    byte order; one of them must be ``vertex``."""
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: PLY file not found")
    with open(path, "rb") as f:
        first = f.readline()
        if first.strip() != b"ply":
            raise FormatError(f"{path}: not a PLY file (no 'ply' magic)")
        fmt, elements, current = None, [], None
        while True:
            line = f.readline()
            if not line:
                raise FormatError(f"{path}: PLY header has no end_header")
            words = line.decode("ascii", errors="replace").split()
            if not words or words[0] in ("comment", "obj_info"):
                continue
            try:
                if words[0] == "format":
                    fmt = words[1]
                elif words[0] == "element":
                    current = {"name": words[1], "count": int(words[2]), "props": []}
                    if current["count"] < 0:
                        raise ValueError
                    elements.append(current)
                elif words[0] == "property":
                    if current is None:
                        raise FormatError(f"{path}: property before any element")
                    if words[1] == "list":
                        current["props"].append(("list", words[2], words[3], words[4]))
                    else:
                        if words[1] not in _PLY_TO_NP:
                            raise FormatError(f"{path}: unknown PLY type {words[1]!r}")
                        if any(p[0] == words[2] for p in current["props"]):
                            raise FormatError(f"{path}: property {words[2]!r} twice")
                        current["props"].append((words[2], _PLY_TO_NP[words[1]]))
                elif words[0] == "end_header":
                    break
                else:
                    raise ValueError
            except (IndexError, ValueError):
                raise FormatError(f"{path}: bad PLY header line {' '.join(words)[:80]!r}") from None
        if not any(e["name"] == "vertex" for e in elements):
            raise FormatError(f"{path}: the PLY file has no 'vertex' element")
        out = {}
        for el in elements:
            out[el["name"]] = _read_element(f, path, fmt, el)
    return out


def _read_element(f, path: Path, fmt, el: dict) -> np.ndarray:
    name, n = el["name"], el["count"]
    if not el["props"]:
        raise FormatError(f"{path}: the {name} element has no properties")
    if any(p[0] == "list" for p in el["props"]):
        raise FormatError(f"{path}: list properties in the {name} element are not supported")
    native = np.dtype([(k, t) for k, t in el["props"]])
    if fmt in ("binary_little_endian", "binary_big_endian"):
        order = "<" if fmt == "binary_little_endian" else ">"
        dtype = np.dtype([(k, order + t) for k, t in el["props"]])
        left = path.stat().st_size - f.tell()
        if left < n * dtype.itemsize:  # checked before reading: a corrupt count must not allocate terabytes
            raise FormatError(f"{path}: truncated PLY ({left} of {n * dtype.itemsize} {name} bytes)")
        data = np.frombuffer(f.read(n * dtype.itemsize), dtype=dtype, count=n)
    elif fmt == "ascii":
        rows = []
        for k in range(n):
            line = f.readline()
            if not line:
                raise FormatError(f"{path}: truncated ASCII PLY ({k} of {n} {name} rows)")
            vals = line.split()[: len(el["props"])]
            if len(vals) < len(el["props"]):
                raise FormatError(f"{path}: ASCII PLY {name} {k} has {len(vals)} of {len(el['props'])} values")
            rows.append(tuple(vals))
        try:
            data = np.array(rows, dtype=native) if rows else np.zeros(0, native)
        except (ValueError, OverflowError):
            raise FormatError(f"{path}: ASCII PLY {name} values that are not numbers of their type") from None
    else:
        raise FormatError(f"{path}: unsupported PLY format {fmt!r}")
    return data.astype(native)


def read_ply(path) -> np.ndarray:
    """Read the ``vertex`` element of a PLY file into a structured array (native byte order)."""
    return read_ply_elements(path)["vertex"]


#: SuperSplat / PlayCanvas compressed PLY: splats quantised in chunks of this many
SUPERSPLAT_CHUNK = 256
_CHUNK_KEYS = [f"{m}_{a}" for m in ("min", "max") for a in "xyz"] + [f"{m}_scale_{a}" for m in ("min", "max") for a in "xyz"]


def is_supersplat(elements: dict) -> bool:
    v, c = elements.get("vertex"), elements.get("chunk")
    return (c is not None and v is not None and v.dtype.names is not None
            and all(k in v.dtype.names for k in ("packed_position", "packed_rotation", "packed_scale", "packed_color")))


def decompress_supersplat(elements: dict, path) -> np.ndarray:
    """The INRIA fields (x y z f_dc_0..2 opacity scale_0..2 rot_0..3, float32) of a compressed PLY as
    SuperSplat writes it: per chunk of 256 splats the position / log-scale box (and optionally the colour
    range); per splat position and log-scale 11-10-11 bits within the box, colour + opacity 8-8-8-8, the
    rotation as the index of its largest component (2 bits) and the other three in 10 bits each."""
    v, c = elements["vertex"], elements["chunk"]
    n = len(v)
    if len(c) != -(-n // SUPERSPLAT_CHUNK):
        raise FormatError(f"{path}: compressed PLY with {len(c)} chunks for {n} splats "
                          f"(expected {-(-n // SUPERSPLAT_CHUNK)})")
    missing = [k for k in _CHUNK_KEYS if k not in c.dtype.names]
    if missing:
        raise FormatError(f"{path}: compressed PLY chunk element lacks {', '.join(missing)}")
    ci = np.arange(n) // SUPERSPLAT_CHUNK
    ch = lambda k: c[k].astype(np.float64)[ci]  # noqa: E731
    unorm = lambda x, bits: (x & ((1 << bits) - 1)).astype(np.float64) / ((1 << bits) - 1)  # noqa: E731

    def u111011(x):
        x = x.astype(np.uint32)
        return unorm(x >> 21, 11), unorm(x >> 11, 10), unorm(x, 11)

    lerp = lambda a, b, t: a * (1 - t) + b * t  # noqa: E731
    out = np.zeros(n, [(k, "<f4") for k in ("x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0",
                                             "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3")])
    for (k, a), t in zip((("x", "x"), ("y", "y"), ("z", "z")), u111011(v["packed_position"])):
        out[k] = lerp(ch(f"min_{a}"), ch(f"max_{a}"), t)
    for j, (a, t) in enumerate(zip("xyz", u111011(v["packed_scale"]))):
        out[f"scale_{j}"] = lerp(ch(f"min_scale_{a}"), ch(f"max_scale_{a}"), t)
    col = v["packed_color"].astype(np.uint32)
    rgba = [unorm(col >> s, 8) for s in (24, 16, 8, 0)]
    has_col = all(f"{m}_{a}" in c.dtype.names for m in ("min", "max") for a in "rgb")
    for j, a in enumerate("rgb"):
        val = lerp(ch(f"min_{a}"), ch(f"max_{a}"), rgba[j]) if has_col else rgba[j]
        out[f"f_dc_{j}"] = (val - 0.5) / 0.28209479177387814
    alpha = np.clip(rgba[3], 1e-6, 1 - 1e-6)  # 0 and 255 are exactly transparent / opaque
    out["opacity"] = -np.log(1 / alpha - 1)
    rot = v["packed_rotation"].astype(np.uint32)
    abc = [(unorm(rot >> s, 10) - 0.5) * np.sqrt(2.0) for s in (20, 10, 0)]
    largest = np.sqrt(np.maximum(0.0, 1 - (abc[0] ** 2 + abc[1] ** 2 + abc[2] ** 2)))
    which = (rot >> 30).astype(int)
    q = np.zeros((n, 4))
    for w in range(4):
        m = which == w
        others = [k for k in range(4) if k != w]
        q[m, w] = largest[m]
        for k, comp in zip(others, abc):
            q[m, k] = comp[m]
    for j in range(4):
        out[f"rot_{j}"] = q[:, j]
    return out

