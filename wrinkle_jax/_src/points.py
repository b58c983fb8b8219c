"""Organised point clouds as input: depth = z, the pinhole intrinsics recovered from the cloud.

An organised cloud [H, W, 3] (or [N, H, W, 3]) in the camera frame (x right, y down, z forward)
holds at pixel (r, c) the point (x, y, z) = ((c - cx) z / fx, (r - cy) z / fy, z), as ROS, Open3D and
the RealSense SDK give it (NaN or z <= 0 at holes). x / z is then linear in the column and y / z in the
row: a least-squares line through each gives 1 / fx and -cx / fx (1 / fy, -cy / fy).
"""
from __future__ import annotations

from typing import Any

import numpy as np

from .validation import Intrinsics

# How far (pixels) a point may reproject from its pixel before the cloud is not a pinhole image.
MAX_REPROJECTION_PX = 0.5


def check_points(points: Any, name: str = "points") -> np.ndarray:
    """points as a float array [H, W, 3] or [N, H, W, 3]; errors that say what an organised cloud is."""
    if not hasattr(points, "shape") or not hasattr(points, "dtype"):
        points = np.asarray(points)
    shape = tuple(points.shape)
    if len(shape) == 2 and shape[-1] == 3:
        raise ValueError(f"{name} must be an organised cloud [H, W, 3] (one point per depth pixel), got an "
                         f"unorganised list of {shape[0]} points [N, 3]; reshape it to the image's rows and "
                         f"columns, or pass the depth image instead.")
    if len(shape) not in (3, 4) or shape[-1] != 3:
        raise ValueError(f"{name} must be an organised cloud [H, W, 3] or a batch [N, H, W, 3] of (x, y, z) "
                         f"metres, got shape {shape}.")
    if np.dtype(points.dtype).kind != "f":
        raise TypeError(f"{name} must be float (x, y, z) coordinates, got dtype {points.dtype}.")
    if shape[-3] < 3 or shape[-2] < 3:
        raise ValueError(f"{name} must be at least 3x3 points, got {shape[-3]}x{shape[-2]}.")
    return np.asarray(points)


def _fit_axis(coord_over_z, index, ok, axis_name):
    """(f, c) of one axis from coord / z = (index - c) / f over the valid points."""
    t, i = coord_over_z[ok], index[ok]
    if np.unique(i).size < 2:
        raise ValueError(f"points: the valid points span a single {axis_name}; the camera's intrinsics cannot "
                         f"be recovered from the cloud. Pass depth= and intrinsics= instead.")
    a, b = np.polyfit(i.astype(np.float64), t.astype(np.float64), 1)
    if not np.isfinite(a) or a <= 0:
        raise ValueError(f"points: x / z does not grow with the {axis_name} (slope {a:g}); the cloud is not in "
                         f"the camera frame (x right, y down, z forward) or not organised row by row.")
    f, c = 1.0 / a, -b / a
    err = np.abs(f * t + c - i)
    return f, c, float(err.max())


def points_to_depth(points: Any):
    """(depth [.., H, W] metres with NaN holes, Intrinsics) of an organised cloud.

    Raises:
      ValueError: not organised, no valid point, or not consistent with a pinhole camera (a point
        reprojects more than MAX_REPROJECTION_PX from its pixel).
    """
    p = check_points(points)
    x, y, z = (p[..., k].astype(np.float64) for k in range(3))
    ok = np.isfinite(x) & np.isfinite(y) & np.isfinite(z) & (z > 0)
    if not ok.any():
        raise ValueError("points has no valid point: every z is 0, negative or NaN.")
    h, w = p.shape[-3:-1]
    rows = np.broadcast_to(np.arange(h)[:, None], (h, w))
    cols = np.broadcast_to(np.arange(w)[None, :], (h, w))
    rows, cols = np.broadcast_to(rows, ok.shape), np.broadcast_to(cols, ok.shape)
    with np.errstate(all="ignore"):
        fx, cx, ex = _fit_axis(x / z, cols, ok, "column")
        fy, cy, ey = _fit_axis(y / z, rows, ok, "row")
    if max(ex, ey) > MAX_REPROJECTION_PX:
        raise ValueError(
            f"points is not a pinhole image: with the best-fitting intrinsics (fx={fx:.4g}, fy={fy:.4g}, "
            f"cx={cx:.4g}, cy={cy:.4g}) a point lands up to {max(ex, ey):.3g} pixels from its pixel (at most "
            f"{MAX_REPROJECTION_PX} allowed). Pass an organised cloud in the camera frame (not transformed, "
            f"not undistorted), or depth= with intrinsics=.")
    depth = np.where(ok, p[..., 2], np.nan).astype(p.dtype if p.dtype != np.float16 else np.float32)
    return depth, Intrinsics(fx, fy, cx, cy)


def resolve(depth, points, intrinsics):
    """(depth, intrinsics) of a call given depth= or points= (exactly one)."""
    if points is None:
        if depth is None:
            raise TypeError("pass a depth image (depth=) or an organised point cloud (points=).")
        return depth, intrinsics
    if depth is not None:
        raise TypeError("pass depth= or points=, not both (points= gives the depth as its z).")
    if intrinsics is not None:
        raise TypeError("points= carries its own intrinsics (recovered from the cloud); do not pass intrinsics=.")
    return points_to_depth(points)
