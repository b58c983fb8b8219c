"""Graspability stage, JAX: cues -> [0, 1] on the cloth -> weighted mean. Mirrors the reference.

The disk sum is the reference's: one row of the disk at a time, a 1-D box sum along the row from a
cumulative sum, written as slices of padded arrays (static shapes). A 2-D convolution with the disk's
0/1 kernel gives the same sums, but XLA's CPU convolution does (2r + 1)^2 work a pixel for it.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..reference.graspability import PINCH_DIRECTIONS, PINCH_SAMPLES, disk_offsets, ray_offsets


def disk_sum(img, radius):
    h, w = img.shape
    c = jnp.concatenate([jnp.zeros((h, 1), img.dtype), jnp.cumsum(img, axis=1)], axis=1)  # [h, w + 1]
    p = radius + 1
    cp = jnp.pad(c, ((0, 0), (p, p)), mode="edge")  # the clipped column indices of the reference
    rows = {}
    for _, half in disk_offsets(radius):
        if half not in rows:
            rows[half] = cp[:, p + half + 1 : p + half + 1 + w] - cp[:, p - half : p - half + w]
    out = jnp.zeros((h + 2 * radius, w), img.dtype)
    for dr, half in disk_offsets(radius):
        # out[r] += rows[half][r + dr]: the disk row dr of every pixel, zero outside the image
        out = out.at[radius - dr : radius - dr + h].add(rows[half])
    return out[radius : radius + h]


def local_volume(height, z, ok, fx, fy, radius):
    cell = jnp.where(ok, jnp.maximum(height, 0) * z * z / (fx * fy), 0)
    return disk_sum(cell, radius)


def three_finger_drop(height, ok, radius, n_directions=PINCH_DIRECTIONS, samples=PINCH_SAMPLES):
    h, w = height.shape
    hh = jnp.where(ok, height, jnp.inf)
    rays = ray_offsets(radius, n_directions, samples)
    # one padding by the longest offset, then a static slice per ray sample (inf outside the image)
    p = max([max(abs(dy), abs(dx)) for offs in rays for dy, dx in offs] + [0])
    hp = jnp.pad(hh, p, constant_values=jnp.inf)
    drops = []
    for offs in rays:
        m = jnp.full(hh.shape, jnp.inf, hh.dtype)
        for dy, dx in offs:
            m = jnp.minimum(m, hp[p + dy: p + dy + h, p + dx: p + dx + w])
        fin = jnp.isfinite(m)
        # the double where keeps inf - inf out of the gradient
        drops.append(jnp.where(fin, jnp.where(ok, height, 0) - jnp.where(fin, m, 0), 0.0))
    third = n_directions // 3
    best = None
    for a in range(third):
        d = jnp.minimum(jnp.minimum(drops[a], drops[a + third]), drops[a + 2 * third])
        best = d if best is None else jnp.maximum(best, d)
    return jnp.where(ok, best, 0.0)


def pinch_factor(drop, pinch_height):
    return jnp.clip(drop / pinch_height, 0, 1)


def rescale_on(x, on):
    lo = jnp.min(jnp.where(on, x, jnp.inf))
    hi = jnp.max(jnp.where(on, x, -jnp.inf))
    span = hi - lo
    pos = span > 0
    out = (x - lo) / jnp.where(pos, span, 1)
    return jnp.where(pos, jnp.clip(out, 0, 1), 0)


def combine_cues(cues, weights):
    return sum(weights[k] * cues[k] for k in weights)
