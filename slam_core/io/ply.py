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


def read_ply(path) -> np.ndarray:
    """Read the ``vertex`` element of a PLY file into a structured array (native byte order)."""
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
        if not elements or elements[0]["name"] != "vertex":
            raise FormatError(f"{path}: first PLY element is not 'vertex'")
        vert = elements[0]
        if not vert["props"]:
            raise FormatError(f"{path}: the vertex element has no properties")
        if any(p[0] == "list" for p in vert["props"]):
            raise FormatError(f"{path}: list properties in the vertex element are not supported")
        n = vert["count"]
        if fmt in ("binary_little_endian", "binary_big_endian"):
            order = "<" if fmt == "binary_little_endian" else ">"
            dtype = np.dtype([(name, order + t) for name, t in vert["props"]])
            left = path.stat().st_size - f.tell()
            if left < n * dtype.itemsize:  # checked before reading: a corrupt count must not allocate terabytes
                raise FormatError(f"{path}: truncated PLY ({left} of {n * dtype.itemsize} vertex bytes)")
            raw = f.read(n * dtype.itemsize)
            data = np.frombuffer(raw, dtype=dtype, count=n)
        elif fmt == "ascii":
            dtype = np.dtype([(name, t) for name, t in vert["props"]])
            rows = []
            for k in range(n):
                line = f.readline()
                if not line:
                    raise FormatError(f"{path}: truncated ASCII PLY ({k} of {n} vertices)")
                vals = line.split()[: len(vert["props"])]
                if len(vals) < len(vert["props"]):
                    raise FormatError(f"{path}: ASCII PLY vertex {k} has {len(vals)} of {len(vert['props'])} values")
                rows.append(tuple(vals))
            try:
                data = np.array(rows, dtype=dtype) if rows else np.zeros(0, dtype)
            except (ValueError, OverflowError):
                raise FormatError(f"{path}: ASCII PLY vertex values that are not numbers of their type") from None
        else:
            raise FormatError(f"{path}: unsupported PLY format {fmt!r}")
    native = np.dtype([(name, t) for name, t in vert["props"]])
    return data.astype(native)
