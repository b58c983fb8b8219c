"""Multiscale stage, JAX: wrinkledness at several support sizes, and the normal pyramid.

Mirrors reference/multiscale.py. The bins are visited in chunks as in jax_impl/entropy.py, and every
chunk's one-hot vote images serve all windows: with hard votes through one integral image per bin
(int32, so exact; each window then reads four corners), with soft votes through one windowed sum per
window (`lax.reduce_window`; float32 prefix sums over a whole frame would lose the counts' precision).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..reference.multiscale import GEOMETRIC_ZERO
from .entropy import COUNT_FLOOR, box_sum, entropy_from_sums, strided_grid


def integral_image(img):
    """[..., H, W] -> [..., H + 1, W + 1] inclusive prefix sums with a zero first row and column."""
    c = jnp.cumsum(jnp.cumsum(img, axis=-2), axis=-1)
    pad = [(0, 0)] * (img.ndim - 2) + [(1, 0), (1, 0)]
    return jnp.pad(c, pad)


def box_from_integral(integral, window, rows, cols):
    """Window sums centred on the static (rows, cols) from [..., H + 1, W + 1] integral images."""
    h, w = integral.shape[-2] - 1, integral.shape[-1] - 1
    r = window // 2
    r0, r1 = np.clip(rows - r, 0, h), np.clip(rows + r + 1, 0, h)
    c0, c1 = np.clip(cols - r, 0, w), np.clip(cols + r + 1, 0, w)

    def at(ri, ci):
        return integral[..., ri, :][..., ci]

    return at(r1, c1) - at(r0, c1) - at(r1, c0) + at(r0, c0)


def sum_clogc_multi(codes, weights, n_codes, windows, stride, chunk):
    """[S, H', W'] sum over bins of c log c for every window; see the module docstring."""
    k, h, w = codes.shape
    chunk = int(min(chunk, n_codes))
    n_chunks = -(-n_codes // chunk)
    hard = k == 1
    rows, cols = strided_grid(h, stride), strided_grid(w, stride)
    dtype = weights.dtype
    wmax = max(windows)
    table = jnp.arange(wmax * wmax + 1, dtype=dtype)
    table = table * jnp.log(jnp.maximum(table, 1))

    @jax.checkpoint
    def body(acc, start):
        b = start + jnp.arange(chunk, dtype=codes.dtype)
        hit = codes[:, None] == b[None, :, None, None]  # [K, chunk, H, W]
        out = []
        if hard:
            integral = integral_image(hit[0].astype(jnp.int32))
            for win in windows:
                c = box_from_integral(integral, win, rows, cols)
                out.append(jnp.sum(table[c], axis=0))
        else:
            votes = jnp.sum(jnp.where(hit, weights[:, None], 0), axis=0)
            for win in windows:
                c = box_sum(votes, win, stride)
                pos = c > COUNT_FLOOR
                # Double where: d(c log c)/dc = log c + 1 is -inf at c = 0.
                out.append(jnp.sum(jnp.where(pos, c * jnp.log(jnp.where(pos, c, 1)), 0), axis=0))
        return acc + jnp.stack(out), None

    starts = jnp.arange(n_chunks, dtype=codes.dtype) * chunk
    acc0 = jnp.zeros((len(windows), len(rows), len(cols)), dtype)
    acc, _ = jax.lax.scan(body, acc0, starts)
    return acc


def windowed_entropy_multi(vote_sets, valid, windows, stride, base, chunk=64):
    """[S, H', W'] windowed entropy at every window from one set of votes."""
    dtype = vote_sets[0][0][1].dtype
    h, w = valid.shape
    rows, cols = strided_grid(h, stride), strided_grid(w, stride)
    integral = integral_image(valid.astype(jnp.int32))
    totals = [box_from_integral(integral, win, rows, cols).astype(dtype) for win in windows]
    out = 0
    for (codes, weights), n_codes in vote_sets:
        if codes.shape[0] == 1:  # hard votes at invalid pixels must not be counted
            codes = jnp.where(weights > 0, codes, -1)
        clogc = sum_clogc_multi(codes, weights, n_codes, windows, stride, chunk)
        out = out + jnp.stack([entropy_from_sums(t, c, base) for t, c in zip(totals, clogc)])
    return out


def downsample_normals(normals, ok):
    h, w = ok.shape
    ph, pw = h % 2, w % 2
    n = jnp.pad(jnp.where(ok[..., None], normals, 0), ((0, ph), (0, pw), (0, 0)))
    o = jnp.pad(ok, ((0, ph), (0, pw)))
    s = n[0::2, 0::2] + n[1::2, 0::2] + n[0::2, 1::2] + n[1::2, 1::2]
    cnt = o[0::2, 0::2] | o[1::2, 0::2] | o[0::2, 1::2] | o[1::2, 1::2]
    sq = jnp.sum(s * s, axis=-1, keepdims=True)
    ok2 = cnt & (sq[..., 0] > 0)
    # Double where: the norm's gradient is infinite at the zero vector.
    out = s / jnp.sqrt(jnp.where(sq > 0, sq, 1))
    return jnp.where(ok2[..., None], out, jnp.array([0, 0, -1], normals.dtype)).astype(normals.dtype), ok2


def upsample_to_grid(level_map, level, shape, stride):
    rows = strided_grid(shape[0], stride) >> level
    cols = strided_grid(shape[1], stride) >> level
    return level_map[rows][:, cols]


def combine_scales(maps, method, weights, bounds):
    m = maps / jnp.asarray(bounds, maps.dtype)[:, None, None]
    wts = jnp.asarray(weights, maps.dtype)[:, None, None]
    if method == "max":
        return jnp.max(m, axis=-3)
    if method == "mean":
        return jnp.sum(wts * m, axis=-3)
    nz = m > GEOMETRIC_ZERO
    pos = jnp.all(nz, axis=-3)
    # Double where: log(0) and its gradient are -inf where a scale is 0.
    logs = jnp.log(jnp.where(nz, m, 1))
    return jnp.where(pos, jnp.exp(jnp.sum(wts * logs, axis=-3)), 0)
