"""Normals stage, JAX: organized point cloud -> unit normals facing the camera.

Mirrors reference/normals.py (same names, same semantics); see there for the methods. Returns the
normals with a validity flag and finite placeholder values where invalid, so gradients stay finite.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp


def shift(a, dr, dc, fill):
    """out[r, c] = a[r + dr, c + dc], `fill` outside the image (the one border policy of this stage)."""
    h, w = a.shape[:2]
    pad = [(max(0, -dr), max(0, dr)), (max(0, -dc), max(0, dc))] + [(0, 0)] * (a.ndim - 2)
    p = jnp.pad(a, pad, constant_values=fill)
    r0, c0 = max(0, dr), max(0, dc)
    return p[r0 : r0 + h, c0 : c0 + w]


def continuous(z, valid, dr, dc, factor):
    """Whether the neighbour at offset (dr, dc) is valid and on the same surface as the centre."""
    zn = shift(z, dr, dc, 0)
    vn = shift(valid, dr, dc, False)
    dist = max(abs(dr), abs(dc))
    return valid & vn & (jnp.abs(zn - z) <= factor * z * dist)


def orient_and_normalize(n, p, ok):
    """Unit length, facing the camera (n . p < 0). Returns (normals, ok); (0, 0, -1) where not ok."""
    sq = jnp.sum(n * n, axis=-1, keepdims=True)
    ok = ok & (sq[..., 0] > 0)
    # Double where: d|n|/dn is infinite at n = 0 and would poison the gradient elsewhere.
    norm = jnp.sqrt(jnp.where(sq > 0, sq, 1))
    n = n / norm
    flip = jnp.sum(n * p, axis=-1, keepdims=True) > 0
    n = jnp.where(flip, -n, n)
    placeholder = jnp.array([0, 0, -1], n.dtype)
    return jnp.where(ok[..., None], n, placeholder), ok


def window_sum(window, z, valid, factor, fields, take_centre):
    """Sum `fields` over the window's neighbours that lie on the centre's surface.

    The reference loops over the window's offsets in Python; here one `lax.fori_loop` over the
    offsets reads padded arrays with dynamic slices, so compile time does not grow with window^2.

    Args:
      fields: dict name -> (array [H, W, ...], neighbour_ok [H, W] or None); the neighbour's value
        counts where neighbour_ok (read at the neighbour) and continuity both hold.
      take_centre: [H, W] bool, whether the centre pixel itself counts.

    Returns:
      (dict of sums, count [H, W]).
    """
    h, w = z.shape
    r = window // 2

    def pad(a, fill):
        return jnp.pad(a, [(r, r), (r, r)] + [(0, 0)] * (a.ndim - 2), constant_values=fill)

    zp, vp = pad(z, 0), pad(valid, False)
    padded = {k: (pad(a, 0), None if ok is None else pad(ok, False)) for k, (a, ok) in fields.items()}

    def read(a, dr, dc):
        start = (r + dr, r + dc) + (0,) * (a.ndim - 2)
        return jax.lax.dynamic_slice(a, start, (h, w) + a.shape[2:])

    def body(k, carry):
        sums, cnt = carry
        dr, dc = k // window - r, k % window - r
        dist = jnp.maximum(jnp.abs(dr), jnp.abs(dc)).astype(z.dtype)
        zn, vn = read(zp, dr, dc), read(vp, dr, dc)
        centre = (dr == 0) & (dc == 0)
        cont = valid & vn & (jnp.abs(zn - z) <= factor * z * dist)
        base = jnp.where(centre, take_centre, cont)
        new = {}
        for name, (a, ok) in padded.items():
            take = base if ok is None else base & read(ok, dr, dc)
            new[name] = sums[name] + jnp.where(take[..., None] if a.ndim > 2 else take, read(a, dr, dc), 0)
        any_ok = next(iter(padded.values()))[1]
        take_cnt = base if any_ok is None else base & read(any_ok, dr, dc)
        return new, cnt + take_cnt.astype(z.dtype)

    init = ({k: jnp.zeros_like(a) for k, (a, _) in fields.items()}, jnp.zeros(z.shape, z.dtype))
    return jax.lax.fori_loop(0, window * window, body, init)


def normals_gradient(points, valid, window, depth_change_factor):
    z = points[..., 2]
    ok_u = continuous(z, valid, 0, 1, depth_change_factor) & continuous(z, valid, 0, -1, depth_change_factor)
    ok_v = continuous(z, valid, 1, 0, depth_change_factor) & continuous(z, valid, -1, 0, depth_change_factor)
    ok_d = ok_u & ok_v
    du = (shift(points, 0, 1, 0) - shift(points, 0, -1, 0)) * 0.5
    dv = (shift(points, 1, 0, 0) - shift(points, -1, 0, 0)) * 0.5
    if window > 1:
        sums, cnt = window_sum(window, z, valid, depth_change_factor,
                               {"du": (du, ok_d), "dv": (dv, ok_d)}, take_centre=valid)
        ok = valid & (cnt > 0)
        du, dv = sums["du"], sums["dv"]  # the cross product's direction does not need the division by cnt
    else:
        ok = ok_d
    n = jnp.cross(du, dv)
    return orient_and_normalize(n, points, ok)


def normals_covariance(points, valid, window, depth_change_factor):
    z = points[..., 2]
    r = window // 2
    # As in the reference, sums of offsets from the centre point: no float32 cancellation.
    h, w = z.shape

    def pad(a, fill):
        return jnp.pad(a, [(r, r), (r, r)] + [(0, 0)] * (a.ndim - 2), constant_values=fill)

    zp, vp, pp = pad(z, 0), pad(valid, False), pad(points, 0)

    def read(a, dr, dc):
        start = (r + dr, r + dc) + (0,) * (a.ndim - 2)
        return jax.lax.dynamic_slice(a, start, (h, w) + a.shape[2:])

    def body(k, carry):
        cnt, s1, s2, first_r, first_c, plane = carry
        dr, dc = k // window - r, k % window - r
        dist = jnp.maximum(jnp.abs(dr), jnp.abs(dc)).astype(z.dtype)
        zn, vn = read(zp, dr, dc), read(vp, dr, dc)
        centre = (dr == 0) & (dc == 0)
        take = jnp.where(centre, valid, valid & vn & (jnp.abs(zn - z) <= depth_change_factor * z * dist))
        d = jnp.where(take[..., None], read(pp, dr, dc) - points, 0)
        # The reference's off_line: is a taken pixel off the image line through the centre and the first?
        off = take & (first_r * dc - first_c * dr != 0)
        new = take & (first_r == 0) & (first_c == 0)
        first_r = jnp.where(new, dr, first_r).astype(jnp.int32)
        first_c = jnp.where(new, dc, first_c).astype(jnp.int32)
        return cnt + take, s1 + d, s2 + d[..., :, None] * d[..., None, :], first_r, first_c, plane | off

    zeros = jnp.zeros(z.shape, jnp.int32)
    init = (jnp.zeros(z.shape, points.dtype), jnp.zeros(points.shape, points.dtype),
            jnp.zeros(points.shape[:2] + (3, 3), points.dtype), zeros, zeros, jnp.zeros(z.shape, bool))
    cnt, s1, s2, _, _, plane = jax.lax.fori_loop(0, window * window, body, init)
    mean = s1 / jnp.maximum(cnt, 1)[..., None]
    cov = s2 / jnp.maximum(cnt, 1)[..., None, None] - mean[..., :, None] * mean[..., None, :]
    # As the reference: NaN unless the same-surface pixels span two image directions (not one line).
    ok = valid & plane
    # Distinct eigenvalues where invalid: eigh's gradient divides by eigenvalue gaps.
    cov = jnp.where(ok[..., None, None], cov, jnp.diag(jnp.array([1.0, 2.0, 3.0], points.dtype)))
    _, vecs = jnp.linalg.eigh(cov)
    n = vecs[..., :, 0]
    return orient_and_normalize(n, points, ok)
