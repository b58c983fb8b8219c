"""Camera intrinsics in the forms cameras and their SDKs give them, read into one `Intrinsics`.

A form that is not one of these is a TypeError; a form with impossible values (not finite, skew, a
field of view no camera has) a ValueError.

Accepted: an Intrinsics, a 4-sequence (fx, fy, cx, cy), a 3x3 camera matrix K (OpenCV; ROS
camera_info's K reshaped), 9 numbers of K row-major, or a dict with fx/fy/cx/cy, "K"/"k", "camera_matrix"
({"data": [...]} as in ROS camera_info YAML files) or "intrinsics" (any of these).
"""
from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np

FORMS = ("an Intrinsics(fx, fy, cx, cy), a tuple of 4 numbers (fx, fy, cx, cy), a 3x3 camera matrix K "
         "[[fx, 0, cx], [0, fy, cy], [0, 0, 1]], or a dict with fx, fy, cx, cy or 'K' (9 numbers, ROS "
         "camera_info order)")

# The widest and narrowest field of view a depth camera plausibly has: outside them, intrinsics in the
# wrong unit (metres instead of pixels, a K of another resolution) would give garbage points.
MAX_FOV_DEG = 170.0
MIN_FOV_DEG = 0.1


def intrinsics_from_any(obj: Any, cls):
    """`cls` (Intrinsics) from any accepted form; TypeError/ValueError naming the forms otherwise."""
    if isinstance(obj, cls):
        return cls(*(_number(x, obj) for x in obj))
    if isinstance(obj, Mapping):
        return _from_mapping(obj, cls)
    if isinstance(obj, (str, bytes)):
        raise TypeError(f"intrinsics must be {FORMS}, got the string {obj!r}; to read a JSON or YAML file "
                        f"use wrinkle_jax.load_intrinsics(path).")
    try:
        arr = np.asarray(obj, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"intrinsics must be {FORMS}, got {type(obj).__name__} {obj!r}.") from None
    if arr.shape == (4,):
        return cls(*(float(x) for x in arr))
    if arr.shape in ((3, 3), (9,)):
        return _from_k(arr.reshape(3, 3), cls, obj)
    raise TypeError(f"intrinsics must be {FORMS}, got an array of shape {arr.shape}: {obj!r}.")


def _number(x, obj) -> float:
    try:
        return float(x)
    except (TypeError, ValueError):
        raise TypeError(f"intrinsics must hold numbers (fx, fy, cx, cy), got {obj!r}.") from None


def _from_k(k: np.ndarray, cls, obj):
    if not np.all(np.isfinite(k)):
        raise ValueError(f"the camera matrix K must be finite, got {obj!r}.")
    if k[2, 2] == 0 or not np.allclose(k[2], [0, 0, k[2, 2]]) or k[1, 0] != 0:
        raise ValueError(f"a camera matrix K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got {k.tolist()}.")
    k = k / k[2, 2]
    if abs(k[0, 1]) > 1e-9 * abs(k[0, 0]):
        raise ValueError(f"the camera matrix has skew K[0, 1] = {k[0, 1]}; only skew-free pinhole cameras are "
                         f"supported (fx, fy, cx, cy).")
    return cls(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]))


def _from_mapping(d: Mapping, cls):
    if all(key in d for key in ("fx", "fy", "cx", "cy")):
        return cls(*(_number(d[key], d) for key in ("fx", "fy", "cx", "cy")))
    for key in ("K", "k", "camera_matrix", "intrinsics"):
        if key in d:
            val = d[key]
            if isinstance(val, Mapping) and "data" in val:  # ROS camera_info YAML: camera_matrix: {data: [...]}
                val = val["data"]
            return intrinsics_from_any(val, cls)
    raise TypeError(f"an intrinsics dict needs keys fx, fy, cx, cy or 'K' (9 numbers, ROS camera_info order), "
                     f"got keys {sorted(map(str, d))}.")


def check_plausible(intr, shape: tuple[int, int]):
    """The intrinsics if they describe a pinhole camera for an image of `shape`; ValueError otherwise."""
    vals = tuple(intr)
    if not all(math.isfinite(x) for x in vals) or intr.fx <= 0 or intr.fy <= 0:
        raise ValueError(f"intrinsics need finite values and fx, fy > 0 (pixels), got {intr}.")
    h, w = int(shape[0]), int(shape[1])
    for name, f, side in (("fx", intr.fx, w), ("fy", intr.fy, h)):
        fov = math.degrees(2 * math.atan(side / (2 * f)))
        if not MIN_FOV_DEG <= fov <= MAX_FOV_DEG:
            raise ValueError(
                f"intrinsics {name}={f:g} pixels gives a {fov:.3g} degree field of view across the image's "
                f"{side} pixels; a camera has {MIN_FOV_DEG:g}-{MAX_FOV_DEG:g}. Focal lengths must be in pixels "
                f"of this image (a K for another resolution must be scaled to it).")
    for name, c, side in (("cx", intr.cx, w), ("cy", intr.cy, h)):
        if not -10 * side <= c <= 11 * side:
            raise ValueError(f"intrinsics {name}={c:g} is far outside the image (0..{side - 1} pixels); the "
                             f"principal point must be in pixels of this image.")
    return intr


def warn_assumed(intr, shape: tuple[int, int], stacklevel: int = 4) -> None:
    """The one warning a call gives when it assumes intrinsics."""
    h, w = int(shape[0]), int(shape[1])
    square = "" if math.isclose(intr.fx, intr.fy, rel_tol=1e-9) else (
        f" (scaled per axis: non-square pixels, as this {h}x{w} frame is not 4:3)")
    warnings.warn(
        f"no intrinsics given: assuming Kinect v1 (fx = fy = 525 at 640x480) scaled to {h}x{w}: fx={intr.fx:g}, "
        f"fy={intr.fy:g}, cx={intr.cx:g}, cy={intr.cy:g}{square}. Pass intrinsics= (a 3x3 K, (fx, fy, cx, cy), "
        f"a dict, or wrinkle_jax.load_intrinsics('camera_info.yaml')).", UserWarning, stacklevel=stacklevel)
