"""Normals stage, NumPy reference: organized point cloud -> unit normals facing the camera.

Two methods, as PCL's integral-image normal estimation offers:
  gradient   - cross product of the point grid's central differences, optionally averaged over a
               window of neighbours that lie on the same surface (PCL's AVERAGE_3D_GRADIENT);
  covariance - the eigenvector of the smallest eigenvalue of the covariance of the window's points
               (PCL's COVARIANCE_MATRIX, i.e. local PCA).
A neighbour belongs to the centre's surface when both have depth and their depth differs by at most
`depth_change_factor * z_centre` per pixel of distance (PCL's max_depth_change_factor).
"""
from __future__ import annotations

import numpy as np


def shift(a, dr, dc, fill):
    """out[r, c] = a[r + dr, c + dc], `fill` outside the image (the one border policy of this stage)."""
    h, w = a.shape[:2]
    out = np.full_like(a, fill)
    r0, r1 = max(0, -dr), min(h, h - dr)
    c0, c1 = max(0, -dc), min(w, w - dc)
    if r0 < r1 and c0 < c1:
        out[r0:r1, c0:c1] = a[r0 + dr : r1 + dr, c0 + dc : c1 + dc]
    return out


def continuous(z, valid, dr, dc, factor):
    """Whether the neighbour at offset (dr, dc) is valid and on the same surface as the centre."""
    zn = shift(z, dr, dc, 0)
    vn = shift(valid, dr, dc, False)
    dist = max(abs(dr), abs(dc))
    return valid & vn & (np.abs(zn - z) <= factor * z * dist)


def orient_and_normalize(n, p, ok):
    """Unit length, facing the camera (n . p < 0); NaN where not ok or degenerate."""
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    ok = ok & (norm[..., 0] > 0)
    n = n / np.where(norm > 0, norm, 1)
    flip = np.sum(n * p, axis=-1, keepdims=True) > 0
    n = np.where(flip, -n, n)
    return np.where(ok[..., None], n, np.nan).astype(p.dtype)


def normals_gradient(points, valid, window, depth_change_factor):
    """Gradient normals.

    Args:
      points: [H, W, 3]; valid: [H, W] bool.
      window: odd side of the averaging window (1 = plain central differences).

    Returns:
      [H, W, 3] unit normals, NaN where they cannot be estimated.
    """
    z = points[..., 2]
    # Central differences exist where both neighbours are on the centre's surface.
    ok_u = continuous(z, valid, 0, 1, depth_change_factor) & continuous(z, valid, 0, -1, depth_change_factor)
    ok_v = continuous(z, valid, 1, 0, depth_change_factor) & continuous(z, valid, -1, 0, depth_change_factor)
    ok_d = ok_u & ok_v
    du = (shift(points, 0, 1, 0) - shift(points, 0, -1, 0)) * 0.5
    dv = (shift(points, 1, 0, 0) - shift(points, -1, 0, 0)) * 0.5
    if window > 1:
        h = window // 2
        su = np.zeros_like(du)
        sv = np.zeros_like(dv)
        cnt = np.zeros(z.shape, points.dtype)
        for dr in range(-h, h + 1):
            for dc in range(-h, h + 1):
                take = shift(ok_d, dr, dc, False)
                if dr or dc:
                    take = take & continuous(z, valid, dr, dc, depth_change_factor)
                su += np.where(take[..., None], shift(du, dr, dc, 0), 0)
                sv += np.where(take[..., None], shift(dv, dr, dc, 0), 0)
                cnt += take
        ok = valid & (cnt > 0)
        du, dv = su, sv  # the cross product's direction does not need the division by cnt
    else:
        ok = ok_d
    n = np.cross(du, dv)
    return orient_and_normalize(n, points, ok)


def off_line(first_r, first_c, take, dr, dc):
    """One step of the covariance normal's support test over a window's offsets (dr, dc).

    (first_r, first_c) is the first taken offset other than the centre so far ((0, 0): none yet).
    Returns (first_r, first_c, off): `off` where `take` and (dr, dc) is not on the image line through
    the centre and the first taken offset. Integer cross products of window offsets: exact in every
    backend and dtype, so every backend gives NaN at the same pixels.
    """
    off = take & (first_r * dc - first_c * dr != 0)
    new = take & (first_r == 0) & (first_c == 0)
    return np.where(new, dr, first_r), np.where(new, dc, first_c), off


def normals_covariance(points, valid, window, depth_change_factor):
    """Covariance (local PCA) normals over a window x window neighbourhood.

    Needs same-surface pixels that do not all lie on one image line (so >= 3 points): points back-projected
    from one image line lie in a plane through the camera, so their PCA normal is either that plane's,
    seen edge-on (n . p = 0, the orientation undefined), or, where they are also collinear in 3-D, any
    vector of a two-dimensional eigenspace that the points' last rounding picks. NaN there, as where
    the gradient method has no differences in both image directions.
    """
    z = points[..., 2]
    h = window // 2
    cnt = np.zeros(z.shape, points.dtype)
    s1 = np.zeros(points.shape, points.dtype)
    s2 = np.zeros(points.shape[:2] + (3, 3), points.dtype)
    first_r = first_c = np.zeros(z.shape, np.int64)
    plane = np.zeros(z.shape, bool)
    for dr in range(-h, h + 1):
        for dc in range(-h, h + 1):
            take = valid if not (dr or dc) else continuous(z, valid, dr, dc, depth_change_factor)
            # Offsets from the centre point keep the sums small, so float32 loses nothing to cancellation.
            d = np.where(take[..., None], shift(points, dr, dc, 0) - points, 0)
            cnt += take
            s1 += d
            s2 += d[..., :, None] * d[..., None, :]
            first_r, first_c, off = off_line(first_r, first_c, take, dr, dc)
            plane |= off
    mean = s1 / np.maximum(cnt, 1)[..., None]
    cov = s2 / np.maximum(cnt, 1)[..., None, None] - mean[..., :, None] * mean[..., None, :]
    ok = valid & plane
    cov = np.where(ok[..., None, None], cov, np.eye(3, dtype=points.dtype))
    _, vecs = np.linalg.eigh(cov.astype(np.float64))
    n = vecs[..., :, 0].astype(points.dtype)
    return orient_and_normalize(n, points, ok)
