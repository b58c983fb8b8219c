"""Tempered soft votes, JAX: the vote of reference.py (the specification; see there) and its
windowed entropy at several windows.

A tent vote is separable: the weight of joint bin (i, j) is a_i b_j (1 - cap share), so instead
of K = (2 support)^2 code images per pixel, the entropy visits one inclination row of the joint
grid per step and builds that row's n_theta vote images as outer products of two dense per-axis
weight images. That is (2 support)^2 times less work than the stage code's generic vote loop and
gives the same counts up to the order of rounding. The descriptor stage takes the [K, H, W] votes
of `joint_votes` directly.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from ..jax_impl.angles import cap_weight, phi_coordinate, theta_coordinate
from ..jax_impl.entropy import box_sum, entropy_from_sums


def axis_votes(u, n, tau, support, circular):
    """Tent votes on one axis, as reference.axis_votes; tau may be traced (a learnable width)."""
    i0 = jnp.floor(u)
    offsets = jnp.arange(-support + 1, support + 1, dtype=u.dtype).reshape((-1,) + (1,) * u.ndim)
    b = i0[None] + offsets
    k = jnp.maximum(0.0, 1.0 - jnp.abs(u[None] - b) / tau)
    z = jnp.sum(k, axis=0, keepdims=True)
    # z >= 1 - 1 / (2 tau) > 0 for tau > 1/2; the where only guards a caller's out-of-range tau.
    w = k / jnp.where(z > 0, z, 1)
    b = jnp.mod(b, n) if circular else jnp.clip(b, 0, n - 1)
    return b.astype(jnp.int32), w.astype(u.dtype)


def _coordinates(inc, az, valid, bins, inc_range):
    n_phi, n_theta = bins
    inc = jnp.where(valid, inc, 0)
    az = jnp.where(valid, az, 0)
    u = jnp.clip(phi_coordinate(inc, n_phi, inc_range) - 0.5, 0, n_phi - 1)
    v = jnp.mod(theta_coordinate(az, n_theta) - 0.5, n_theta)
    return inc, u, v


def joint_votes(inc, az, valid, bins, inc_range, tau, polar_cap, support=2):
    """(codes [K, H, W] int32, weights [K, H, W]), n_codes, as reference.joint_votes."""
    n_phi, n_theta = bins
    inc, u, v = _coordinates(inc, az, valid, bins, inc_range)
    pi_, pw = axis_votes(u, n_phi, tau, support, circular=False)
    tj, tw = axis_votes(v, n_theta, tau, support, circular=True)
    codes = (pi_[:, None] * n_theta + tj[None, :]).reshape((-1,) + inc.shape)
    weights = (pw[:, None] * tw[None, :]).reshape((-1,) + inc.shape)
    n_codes = n_phi * n_theta
    if polar_cap > 0:
        cw = cap_weight(inc, polar_cap, n_phi, inc_range, "soft")
        codes = jnp.concatenate([codes, jnp.full((1,) + inc.shape, n_codes, codes.dtype)])
        weights = jnp.concatenate([weights * (1 - cw), cw[None]])
        n_codes += 1
    return (codes, jnp.where(valid, weights, 0).astype(inc.dtype)), n_codes


def _dense(b, w, n):
    """[n, H, W] weight each bin receives (folded edge bins summed)."""
    hit = b[:, None] == jnp.arange(n, dtype=b.dtype)[None, :, None, None]
    return jnp.sum(jnp.where(hit, w[:, None], 0), axis=0)


def joint_density(inc, az, valid, bins, inc_range, tau, polar_cap, support=2):
    """Separable form of joint_votes: (a [n_phi, H, W], b [n_theta, H, W], cap [H, W]) with the vote
    for joint bin (i, j) = a[i] b[j] and the cap bin's = cap (validity and cap share folded into a)."""
    n_phi, n_theta = bins
    inc, u, v = _coordinates(inc, az, valid, bins, inc_range)
    a = _dense(*axis_votes(u, n_phi, tau, support, circular=False), n_phi)
    b = _dense(*axis_votes(v, n_theta, tau, support, circular=True), n_theta)
    keep = valid.astype(inc.dtype)
    if polar_cap > 0:
        cw = cap_weight(inc, polar_cap, n_phi, inc_range, "soft")
        return a * (keep * (1 - cw))[None], b, keep * cw
    return a * keep[None], b, None


def _clogc(c):
    pos = c > 0
    # Double where: d(c log c)/dc = log c + 1 is -inf at c = 0.
    return jnp.where(pos, c * jnp.log(jnp.where(pos, c, 1)), 0)


def sum_clogc_multi(a, b, cap, windows, rows_per_step=4):
    """[S, H, W] sum over joint bins of c log c, for every window, from the separable votes."""
    n_phi = a.shape[0]
    r = int(min(rows_per_step, n_phi))
    steps = -(-n_phi // r)
    a = jnp.pad(a, [(0, steps * r - n_phi), (0, 0), (0, 0)])  # zero rows: empty bins, c log c = 0
    h, w = a.shape[-2:]

    @jax.checkpoint
    def body(acc, i):
        rows = jax.lax.dynamic_slice_in_dim(a, i * r, r, axis=0)
        votes = (rows[:, None] * b[None]).reshape((-1, h, w))  # [r n_theta, H, W]
        return acc + jnp.stack([jnp.sum(_clogc(box_sum(votes, win, 1)), axis=0) for win in windows]), None

    acc, _ = jax.lax.scan(body, jnp.zeros((len(windows), h, w), a.dtype), jnp.arange(steps))
    if cap is not None:
        acc = acc + jnp.stack([_clogc(box_sum(cap, win, 1)) for win in windows])
    return acc


def windowed_entropy_multi(a, b, cap, valid, windows, base, rows_per_step=4):
    """[S, H, W] entropy of the tempered joint histogram in every window (stride 1)."""
    clogc = sum_clogc_multi(a, b, cap, windows, rows_per_step)
    out = []
    for k, win in enumerate(windows):
        total = box_sum(valid.astype(a.dtype), win, 1)
        out.append(entropy_from_sums(total, clogc[k], base))
    return jnp.stack(out)

