"""Reading organised PLY point clouds: ascii, binary_little_endian or binary_big_endian.

PLY has no rows and columns of its own; an organised cloud says them in the header, as PCL's
savePLYFile writes them ("obj_info num_cols W" and "obj_info num_rows H"; "comment width W" /
"comment height H" are read too). Only the vertex element's x, y and z are kept; a file without the
image size is refused, since an unorganised cloud has no pixel grid.
"""
from __future__ import annotations

import numpy as np

_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
          "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
          "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}
_SIZE_KEYS = {("obj_info", "num_cols"): "w", ("obj_info", "num_rows"): "h", ("comment", "width"): "w",
              ("comment", "height"): "h"}


def _header(f, path):
    if f.readline().strip() != b"ply":
        raise ValueError(f"{path!r} is not a PLY file (no 'ply' first line).")
    fmt, size, elements = None, {}, []
    while True:
        line = f.readline()
        if not line:
            raise ValueError(f"{path!r}: the PLY header has no end_header line.")
        words = line.decode("ascii", "replace").split()
        if not words:
            continue
        if words[0] == "end_header":
            return fmt, size, elements
        if words[0] == "format":
            fmt = words[1]
        elif words[0] == "element":
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property":
            if words[1] == "list":
                raise ValueError(f"{path!r}: list properties (faces) are not supported in a point cloud.")
            if words[1] not in _TYPES:
                raise ValueError(f"{path!r}: unknown PLY property type {words[1]!r}.")
            elements[-1][2].append((words[2], _TYPES[words[1]]))
        elif len(words) >= 3 and (words[0], words[1]) in _SIZE_KEYS:
            size[_SIZE_KEYS[(words[0], words[1])]] = int(words[2])


def read_ply(path):
    """(points [H, W, 3] float, {"fields": [...]}) of an organised PLY file."""
    with open(path, "rb") as f:
        fmt, size, elements = _header(f, path)
        if not elements or elements[0][0] != "vertex":
            raise ValueError(f"{path!r}: the first PLY element must be 'vertex'.")
        _, n, props = elements[0]
        names = [p for p, _ in props]
        if not all(k in names for k in "xyz"):
            raise ValueError(f"{path!r}: the vertices need properties x, y, z, got {names}.")
        if "w" not in size or "h" not in size or size["w"] * size["h"] != n:
            raise ValueError(f"{path!r} does not say its image size (obj_info num_cols / num_rows, as PCL writes "
                             f"for an organised cloud) or it does not match its {n} vertices: an unorganised "
                             f"cloud has no pixel grid. Pass the depth image, or an organised .pcd or .npy.")
        if fmt == "ascii":
            rows = np.loadtxt(f, dtype=np.float64, ndmin=2, max_rows=n)
            xyz = rows[:, [names.index(k) for k in "xyz"]]
        elif fmt in ("binary_little_endian", "binary_big_endian"):
            order = "<" if fmt == "binary_little_endian" else ">"
            dtype = np.dtype([(p, order + t) for p, t in props])
            data = np.frombuffer(f.read(n * dtype.itemsize), dtype=dtype)
            if data.size != n:
                raise ValueError(f"{path!r}: {data.size} vertices for {n} in the header (the file is truncated).")
            xyz = np.stack([data[k] for k in "xyz"], axis=-1)
        else:
            raise ValueError(f"{path!r}: unknown PLY format {fmt!r}.")
    ftype = np.float64 if xyz.dtype == np.float64 and fmt != "ascii" else np.float32
    return xyz.reshape(size["h"], size["w"], 3).astype(ftype), {"fields": names}
