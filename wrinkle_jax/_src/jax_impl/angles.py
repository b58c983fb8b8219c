"""Angles stage, JAX: unit normals -> (inclination, azimuth), and the votes they cast.

Mirrors reference/angles.py. Written with gradient-safe maths: arccos and atan2 have infinite or
undefined derivatives at the pole (n = (0, 0, -1)), which is exactly where flat cloth sits.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np


def normal_angles(normals):
    """[..., 3] unit normals -> (inclination, azimuth), finite everywhere and in their gradients."""
    nx, ny, nz = normals[..., 0], normals[..., 1], normals[..., 2]
    r2 = nx * nx + ny * ny
    pole = r2 <= 0
    # inclination = atan2(|n_xy|, -n_z) = arccos(-n_z) for unit n, with a finite gradient at the pole.
    rxy = jnp.where(pole, 0.0, jnp.sqrt(jnp.where(pole, 1.0, r2)))
    inc = jnp.arctan2(rxy, -nz)
    az = jnp.where(pole, 0.0, jnp.arctan2(jnp.where(pole, 0.0, ny), jnp.where(pole, 1.0, nx)))
    az = jnp.where(az >= np.pi, az - 2 * np.pi, az)
    return inc.astype(normals.dtype), az.astype(normals.dtype)


def phi_coordinate(inc, n_phi, inc_range):
    # One subtraction and one multiplication by a scale computed in Python: every backend rounds the
    # same way, so votes exactly at a bin edge land in the same bin everywhere.
    lo, hi = inc_range
    return (inc - lo) * (n_phi / (hi - lo))


def theta_coordinate(az, n_theta):
    return (az + np.pi) * (n_theta / (2 * np.pi))


def phi_votes(inc, n_phi, inc_range, voting):
    u = phi_coordinate(inc, n_phi, inc_range)
    if voting == "hard":
        i = jnp.clip(jnp.floor(u), 0, n_phi - 1).astype(jnp.int32)
        return i[None], jnp.ones((1,) + inc.shape, inc.dtype)
    u = jnp.clip(u - 0.5, 0, n_phi - 1)
    i0 = jnp.floor(u)
    f = u - i0
    i0 = i0.astype(jnp.int32)
    i1 = jnp.minimum(i0 + 1, n_phi - 1)
    return jnp.stack([i0, i1]), jnp.stack([1 - f, f]).astype(inc.dtype)


def theta_votes(az, n_theta, voting):
    v = theta_coordinate(az, n_theta)
    if voting == "hard":
        j = jnp.mod(jnp.floor(v), n_theta).astype(jnp.int32)
        return j[None], jnp.ones((1,) + az.shape, az.dtype)
    v = jnp.mod(v - 0.5, n_theta)
    j0 = jnp.floor(v)
    f = v - j0
    j0 = jnp.mod(j0, n_theta).astype(jnp.int32)
    j1 = jnp.mod(j0 + 1, n_theta)
    return jnp.stack([j0, j1]), jnp.stack([1 - f, f]).astype(az.dtype)


def cap_weight(inc, polar_cap, n_phi, inc_range, voting):
    if polar_cap <= 0:
        return jnp.zeros_like(inc)
    if voting == "hard":
        return (inc < polar_cap).astype(inc.dtype)
    width = (inc_range[1] - inc_range[0]) / n_phi
    return jnp.clip((polar_cap + width - inc) / width, 0, 1).astype(inc.dtype)


def _axis_votes(inc, az, valid, bins, inc_range, voting):
    """Each axis' votes of the valid pixels (masked angles read as 0): (inc, phi, theta votes)."""
    n_phi, n_theta = bins
    inc = jnp.where(valid, inc, 0)
    az = jnp.where(valid, az, 0)
    return inc, phi_votes(inc, n_phi, inc_range, voting), theta_votes(az, n_theta, voting)


def joint_votes(inc, az, valid, bins, inc_range, voting, polar_cap):
    n_phi, n_theta = bins
    inc, (pi_, pw), (tj, tw) = _axis_votes(inc, az, valid, bins, inc_range, voting)
    codes = (pi_[:, None] * n_theta + tj[None, :]).reshape((-1,) + inc.shape)
    weights = (pw[:, None] * tw[None, :]).reshape((-1,) + inc.shape)
    n_codes = n_phi * n_theta
    if polar_cap > 0:
        cw = cap_weight(inc, polar_cap, n_phi, inc_range, voting)
        codes = jnp.concatenate([codes, jnp.full((1,) + inc.shape, n_codes, codes.dtype)])
        weights = jnp.concatenate([weights * (1 - cw), cw[None]])
        n_codes += 1
    return codes, jnp.where(valid, weights, 0).astype(inc.dtype), n_codes


def marginal_votes(inc, az, valid, bins, inc_range, voting, polar_cap):
    n_phi, n_theta = bins
    inc, (pi_, pw), (tj, tw) = _axis_votes(inc, az, valid, bins, inc_range, voting)
    n_t = n_theta
    if polar_cap > 0:
        cw = cap_weight(inc, polar_cap, n_phi, inc_range, voting)
        tj = jnp.concatenate([tj, jnp.full((1,) + inc.shape, n_theta, tj.dtype)])
        tw = jnp.concatenate([tw * (1 - cw), cw[None]])
        n_t += 1
    pw = jnp.where(valid, pw, 0).astype(inc.dtype)
    tw = jnp.where(valid, tw, 0).astype(inc.dtype)
    return ((pi_, pw), n_phi), ((tj, tw), n_t)
