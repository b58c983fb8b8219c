"""Continuity stage, JAX: windowed entropy over the centre's own layer of cloth only.

Mirrors reference/continuity.py. Blocks of centre rows are visited by `lax.map`; within a block every
window is gathered as [w, w, B, W'] views (one gather per field), the layer is grown to its fixed point
in a `lax.while_loop` (boolean state only, so gradients never enter it), and each centre's histogram
comes from sorting its members' bin codes and summing the weights of equal codes (`lax.sort` +
`segment_sum`), so the cost does not depend on the number of bins: per block, K w^2 B W' entries
sorted, and (connected mode) as many boolean steps as the longest path inside a window.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .entropy import entropy_from_sums, strided_grid
from .loops import until_unchanged


def window_view(fp, row0, n_rows, cols, window, stride):
    """[w, w, n_rows, len(cols)] views of the padded field fp (padded by r on every side) for the centre
    rows row0, row0 + stride, ... (row0 traced) and the static cols."""
    offs = jnp.arange(window)
    ri = row0 + jnp.arange(n_rows) * stride  # image rows; padded row of (row + dr) is row + dr + r
    ri = ri[None, :] + offs[:, None]
    ci = jnp.asarray(cols)[None, :] + offs[:, None]
    return fp[ri[:, None, :, None], ci[None, :, None, :]]


def links(z, vote, factor):
    def ok(a, b, va, vb):
        return va & vb & (jnp.abs(a - b) <= factor * (a + b) * 0.5)

    right = jnp.zeros(z.shape, bool).at[:, :-1].set(ok(z[:, :-1], z[:, 1:], vote[:, :-1], vote[:, 1:]))
    down = jnp.zeros(z.shape, bool).at[:-1, :].set(ok(z[:-1, :], z[1:, :], vote[:-1, :], vote[1:, :]))
    return right, down


def members_connected(vote_v, right_v, down_v, window):
    r = window // 2
    reach = jnp.zeros(vote_v.shape, bool).at[r, r].set(vote_v[r, r])
    f = jnp.zeros_like(reach[:, :1])
    g = jnp.zeros_like(reach[:1, :])

    def step(reach):
        rr, ll = reach[:, :-1] & right_v[:, :-1], reach[:, 1:] & right_v[:, :-1]
        dd, uu = reach[:-1, :] & down_v[:-1, :], reach[1:, :] & down_v[:-1, :]
        new = reach | jnp.concatenate([f, rr], axis=1) | jnp.concatenate([ll, f], axis=1)
        return new | jnp.concatenate([g, dd], axis=0) | jnp.concatenate([uu, g], axis=0)

    return until_unchanged(step, reach)


def members_depth(vote_v, z_v, window, tolerance):
    r = window // 2
    return vote_v & vote_v[r, r] & (jnp.abs(z_v - z_v[r, r]) <= tolerance)


def _clogc_sorted(codes, weights, n_codes):
    """sum over distinct codes of c log c along the last axis: sort, then sum each run of equal codes."""
    shape = codes.shape[:-1]
    m = codes.shape[-1]
    codes = jnp.where(weights > 0, codes, n_codes)  # non-votes share one code with weight 0
    codes, weights = jax.lax.sort((codes, weights), dimension=-1, num_keys=1)
    start = jnp.concatenate([jnp.ones(shape + (1,), bool), codes[..., 1:] != codes[..., :-1]], axis=-1)
    run = jnp.cumsum(start, axis=-1) - 1  # run index within each centre's row, in [0, m)
    seg = (jnp.arange(int(np.prod(shape)), dtype=run.dtype).reshape(shape)[..., None] * m + run).ravel()
    c = jax.ops.segment_sum(weights.ravel(), seg, num_segments=int(np.prod(shape)) * m,
                            indices_are_sorted=True)
    pos = c > 0
    # Double where: d(c log c)/dc is -inf at c = 0.
    clogc = jnp.where(pos, c * jnp.log(jnp.where(pos, c, 1)), 0)
    return jnp.sum(clogc.reshape(shape + (m,)), axis=-1)


def windowed_entropy_continuous(vote_sets, vote, z, window, stride, base, mode, factor, tolerance, block=8):
    h, w = vote.shape
    r = window // 2
    rows_all, cols = strided_grid(h, stride), strided_grid(w, stride)
    n_out = len(rows_all)
    block = int(min(block, n_out))
    n_blocks = -(-n_out // block)
    # Pad so that every block's windows read inside the padded arrays (rows past the end are dropped).
    extra = n_blocks * block * stride

    def pad(a, fill):
        return jnp.pad(a, [(r, r + extra), (r, r)] + [(0, 0)] * (a.ndim - 2), constant_values=fill)

    z = jax.lax.stop_gradient(z)  # the layers are a discrete choice: no gradient through them
    right, down = links(z, vote, factor)
    vp, zp, rp, dp = pad(vote, False), pad(z, 0), pad(right, False), pad(down, False)
    sets = [(tuple((pad(codes[k], 0), pad(weights[k], 0)) for k in range(codes.shape[0])), n_codes)
            for (codes, weights), n_codes in vote_sets]

    def one_block(b):
        row0 = b * block * stride

        def view(fp):
            return window_view(fp, row0, block, cols, window, stride)

        vote_v = view(vp)
        if mode == "connected":
            member = members_connected(vote_v, view(rp), view(dp), window)
        else:
            member = members_depth(vote_v, view(zp), window, tolerance)
        total = jnp.sum(member, axis=(0, 1)).astype(z.dtype)
        acc = 0
        for pairs, n_codes in sets:
            cs = jnp.concatenate([view(cp).reshape((-1,) + total.shape) for cp, _ in pairs])
            ws = jnp.concatenate([jnp.where(member, view(wp), 0).reshape((-1,) + total.shape) for _, wp in pairs])
            clogc = _clogc_sorted(jnp.moveaxis(cs, 0, -1), jnp.moveaxis(ws, 0, -1), n_codes)
            acc = acc + entropy_from_sums(total, clogc, base)
        return acc

    out = jax.lax.map(jax.checkpoint(one_block), jnp.arange(n_blocks))  # [n_blocks, block, W']
    return out.reshape((n_blocks * block, len(cols)))[:n_out]
