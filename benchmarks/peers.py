"""The peers that benchmarks/scales.py measures the backends against.

- skimage: `skimage.filters.rank.entropy` on the code image of the hard-voted joint histogram (an exact
  oracle for joint/hard), or two calls on the inclination and azimuth bin images (marginal mode).
- plain JAX port: the obvious vectorised port: one-hot bins, integral images by `cumsum`, chunked over
  bins (a dense [bins, H, W] one-hot needs ~5 GB per 480x640 frame at 64 x 64 bins).
"""
from __future__ import annotations

import math

import numpy as np


def codes_hard(inc, az, valid, bins, joint):
    from wrinkle_jax._src.reference import angles

    inc = np.where(valid, inc, 0)
    az = np.where(valid, az, 0)
    if joint:
        codes, _, _ = angles.joint_votes(inc, az, valid, bins, (0.0, math.pi / 2), "hard", 0.0)
        return [codes[0]]
    (pc, _), _n1 = angles.marginal_votes(inc, az, valid, bins, (0.0, math.pi / 2), "hard", 0.0)[0]
    (tc, _), _n2 = angles.marginal_votes(inc, az, valid, bins, (0.0, math.pi / 2), "hard", 0.0)[1]
    return [pc[0], tc[0]]


def skimage_entropy(code_images, valid, window):
    """Sum of skimage rank entropies (natural log) of the code images, masked by valid."""
    from skimage.filters.rank import entropy

    fp = np.ones((window, window), bool)
    out = 0.0
    for c in code_images:
        out = out + entropy(c.astype(np.uint16), fp, mask=valid) * math.log(2)
    return out


def plain_jax_port(window, bins, voting, joint=True, chunk=64):
    """A jitted f(inc, az, valid) -> entropy: one-hot, cumsum integral images, chunks over bins."""
    import jax
    import jax.numpy as jnp

    from wrinkle_jax._src.jax_impl import angles

    n_phi, n_theta = bins
    r = window // 2

    def integral_box(x):  # [C, H, W] -> box sums via a 2-D integral image
        c, h, w = x.shape
        ii = jnp.pad(jnp.cumsum(jnp.cumsum(x, axis=1), axis=2), ((0, 0), (1, 0), (1, 0)))
        rows = np.arange(h)
        cols = np.arange(w)
        r0, r1 = np.clip(rows - r, 0, h), np.clip(rows + r + 1, 0, h)
        c0, c1 = np.clip(cols - r, 0, w), np.clip(cols + r + 1, 0, w)
        a = ii[:, r1][:, :, c1] - ii[:, r0][:, :, c1] - ii[:, r1][:, :, c0] + ii[:, r0][:, :, c0]
        return a

    def hist_entropy(codes, weights, n_codes, total):
        n_chunks = -(-n_codes // chunk)

        def body(acc, start):
            b = start + jnp.arange(chunk)
            onehot = jnp.sum(jnp.where(codes[:, None] == b[None, :, None, None], weights[:, None], 0), axis=0)
            c = integral_box(onehot)
            clogc = jnp.where(c > 0, c * jnp.log(jnp.where(c > 0, c, 1)), 0)
            return acc + clogc.sum(0), None

        acc, _ = jax.lax.scan(jax.checkpoint(body), jnp.zeros(total.shape, weights.dtype),
                              jnp.arange(n_chunks) * chunk)
        safe = jnp.where(total > 0, total, 1)
        return jnp.where(total > 0, jnp.log(safe) - acc / safe, 0)

    @jax.jit
    def f(inc, az, valid):
        total = integral_box(valid[None].astype(inc.dtype))[0]
        if joint:
            codes, weights, n = angles.joint_votes(inc, az, valid, bins, (0.0, math.pi / 2), voting, 0.0)
            return hist_entropy(codes, weights, n, total)
        sets = angles.marginal_votes(inc, az, valid, bins, (0.0, math.pi / 2), voting, 0.0)
        return sum(hist_entropy(c, w, n, total) for (c, w), n in sets)

    return f


def dense_jax_backend(window, bins, voting, joint=True, chunk=64):
    """The JAX backend in its former dense form: every bin, in chunks of `chunk`, one-hot vote images
    and `lax.reduce_window` box sums (kept here for before/after numbers in one run)."""
    import jax
    import jax.numpy as jnp

    from wrinkle_jax._src.jax_impl import angles
    from wrinkle_jax._src.jax_impl.entropy import box_sum, entropy_from_sums

    def sum_clogc(codes, weights, n_codes):
        k, h, w = codes.shape
        ch = int(min(chunk, n_codes))
        hard = k == 1
        table = jnp.arange(window * window + 1, dtype=weights.dtype)
        table = table * jnp.log(jnp.maximum(table, 1))

        @jax.checkpoint
        def body(acc, start):
            b = start + jnp.arange(ch, dtype=codes.dtype)
            hit = codes[:, None] == b[None, :, None, None]
            if hard:
                clogc = table[box_sum(hit[0].astype(jnp.int32), window, 1)]
            else:
                c = box_sum(jnp.sum(jnp.where(hit, weights[:, None], 0), axis=0), window, 1)
                pos = c > 0
                clogc = jnp.where(pos, c * jnp.log(jnp.where(pos, c, 1)), 0)
            return acc + jnp.sum(clogc, axis=0), None

        starts = jnp.arange(-(-n_codes // ch), dtype=codes.dtype) * ch
        return jax.lax.scan(body, jnp.zeros((h, w), weights.dtype), starts)[0]

    @jax.jit
    def f(inc, az, valid):
        total = box_sum(valid.astype(jnp.int32), window, 1).astype(inc.dtype)
        if joint:
            sets = [angles.joint_votes(inc, az, valid, bins, (0.0, math.pi / 2), voting, 0.0)]
            sets = [((c, w), n) for c, w, n in sets]
        else:
            sets = angles.marginal_votes(inc, az, valid, bins, (0.0, math.pi / 2), voting, 0.0)
        out = 0
        for (c, w), n in sets:
            if c.shape[0] == 1:
                c = jnp.where(w > 0, c, -1)
            out = out + entropy_from_sums(total, sum_clogc(c, w, n), math.e)
        return out

    return f
