"""Reading organised PCD files (the Point Cloud Library's format, version 0.7): DATA ascii or binary.

Only x, y and z are read; other fields (rgb, intensity, normals) are skipped. binary_compressed (LZF)
is refused with a way out, as is an unorganised cloud (HEIGHT 1).
"""
from __future__ import annotations

import numpy as np

_TYPES = {("F", 4): "<f4", ("F", 8): "<f8", ("I", 1): "<i1", ("I", 2): "<i2", ("I", 4): "<i4", ("I", 8): "<i8",
          ("U", 1): "<u1", ("U", 2): "<u2", ("U", 4): "<u4", ("U", 8): "<u8"}


def _header(f, path):
    head = {}
    while True:
        line = f.readline()
        if not line:
            raise ValueError(f"{path!r}: the PCD header ends before its DATA line.")
        text = line.decode("ascii", "replace").strip()
        if not text or text.startswith("#"):
            continue
        key, _, rest = text.partition(" ")
        head[key.upper()] = rest.split()
        if key.upper() == "DATA":
            return head


def _dtype(head, path):
    fields = head.get("FIELDS", [])
    n = len(fields)
    sizes = [int(x) for x in head.get("SIZE", ["4"] * n)]
    types = [x.upper() for x in head.get("TYPE", ["F"] * n)]
    counts = [int(x) for x in head.get("COUNT", ["1"] * n)]
    if not (len(sizes) == len(types) == len(counts) == n):
        raise ValueError(f"{path!r}: FIELDS, SIZE, TYPE and COUNT must list the same number of fields.")
    names = []
    for i, (name, size, typ, count) in enumerate(zip(fields, sizes, types, counts)):
        if (typ, size) not in _TYPES:
            raise ValueError(f"{path!r}: unsupported PCD field {name} TYPE {typ} SIZE {size}.")
        names.append((name if name != "_" else f"_pad{i}", _TYPES[(typ, size)], (count,) if count > 1 else ()))
    return fields, np.dtype(names)


def read_pcd(path):
    """(points [H, W, 3] float, {"fields": [...]}) of an organised PCD file; NaN points stay NaN."""
    with open(path, "rb") as f:
        head = _header(f, path)
        fields, dtype = _dtype(head, path)
        missing = [k for k in "xyz" if k not in fields]
        if missing:
            raise ValueError(f"{path!r}: a point cloud needs FIELDS x y z, got FIELDS {fields}.")
        width, height = int(head.get("WIDTH", ["0"])[0]), int(head.get("HEIGHT", ["1"])[0])
        if height <= 1:
            raise ValueError(f"{path!r} is an unorganised cloud (HEIGHT {height}, WIDTH {width}); pass an organised "
                             f"cloud (one point per depth pixel, HEIGHT = image rows), or the depth image.")
        kind = head["DATA"][0].lower()
        n = width * height
        if kind == "ascii":
            rows = np.loadtxt(f, dtype=np.float64, ndmin=2)
            if rows.shape[0] != n:
                raise ValueError(f"{path!r}: {rows.shape[0]} points for WIDTH x HEIGHT = {n}.")
            cols = {}
            at = 0
            for name in dtype.names:
                width_k = int(np.prod(dtype[name].shape)) or 1
                cols[name] = rows[:, at]
                at += width_k
            xyz = np.stack([cols["x"], cols["y"], cols["z"]], axis=-1)
        elif kind == "binary":
            data = np.frombuffer(f.read(n * dtype.itemsize), dtype=dtype, count=-1)
            if data.size != n:
                raise ValueError(f"{path!r}: {data.size} points for WIDTH x HEIGHT = {n} (the file is truncated).")
            xyz = np.stack([data["x"], data["y"], data["z"]], axis=-1)
        else:
            raise ValueError(f"{path!r}: DATA {kind} is not supported (ascii or binary); re-save the cloud "
                             f"uncompressed, e.g. pcl_convert_pcd_ascii_binary in.pcd out.pcd 1.")
    ftype = np.float64 if xyz.dtype == np.float64 and kind == "binary" else np.float32
    return xyz.reshape(height, width, 3).astype(ftype), {"fields": list(fields)}
