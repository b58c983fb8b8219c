"""Concavity stage, JAX: depth -> smoothed surface -> signed mean curvature -> weights.

Mirrors reference/concavity.py (same names, same semantics). The moments of the Gaussian-weighted
local fit are separable correlations, one axis at a time, each a sum of the taps' shifted slices of
the zero-padded image (the taps are constants, so XLA fuses the sum into one pass; its CPU convolution,
`lax.conv_general_dilated`, is far slower for these long 1-D kernels). The row passes are shared by
the moments that use the same row taps. Undefined pixels carry 0 and a flag.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..reference.concavity import gaussian_kernel as _taps
from .normals import shift


def gaussian_kernel(sigma, dtype):
    return jnp.asarray(_taps(sigma, dtype))


def _conv1d(x, k, axis):
    """Correlate [H, W] with the 1-D taps k (concrete) along axis, zero outside (taps centred)."""
    k = np.asarray(k)
    r = k.shape[0] // 2
    n = x.shape[axis]
    pad = [(r, r), (0, 0)] if axis == 0 else [(0, 0), (r, r)]
    xp = jnp.pad(x, pad)
    out = None
    for t in range(k.shape[0]):
        term = jax.lax.slice_in_dim(xp, t, t + n, axis=axis) * x.dtype.type(k[t])
        out = term if out is None else out + term
    return out


def correlate_separable(img, k_rows, k_cols):
    return _conv1d(_conv1d(img, k_rows, 0), k_cols, 1)


def _moment_taps(sigma, dtype):
    """The taps k0, k1 = t k0, k2 = t^2 k0 as concrete NumPy arrays (as the reference forms them)."""
    k0 = _taps(sigma, dtype)
    t = np.arange(len(k0), dtype=dtype) - len(k0) // 2
    return k0, t * k0, t * t * k0


def smooth_depth(z, valid, sigma, min_weight=0.5):
    k0, k1, k2 = _moment_taps(sigma, np.dtype(z.dtype))
    vw = valid.astype(z.dtype)
    zc = jnp.sum(jnp.where(valid, z, 0)) / jnp.maximum(jnp.sum(vw), 1)
    vz = jnp.where(valid, z - zc, 0).astype(z.dtype)
    rw = [_conv1d(vw, k, 0) for k in (k0, k1, k2)]  # rows with k0, k1, k2
    rz = [_conv1d(vz, k, 0) for k in (k0, k1)]
    s00, s10, s01 = (_conv1d(rw[i], kc, 1) for i, kc in ((0, k0), (0, k1), (1, k0)))
    s20, s02, s11 = (_conv1d(rw[i], kc, 1) for i, kc in ((0, k2), (2, k0), (1, k1)))
    z00, z10, z01 = (_conv1d(rz[i], kc, 1) for i, kc in ((0, k0), (0, k1), (1, k0)))
    det = s00 * (s20 * s02 - s11 * s11) - s10 * (s10 * s02 - s11 * s01) + s01 * (s10 * s11 - s20 * s01)
    det_a = z00 * (s20 * s02 - s11 * s11) - s10 * (z10 * s02 - s11 * z01) + s01 * (z10 * s11 - s20 * z01)
    ok = (s00 >= min_weight) & (det > 1e-3 * sigma**4)
    # Double where: the division must not see 0 in the discarded branch's gradient.
    zs = jnp.where(ok, det_a / jnp.where(ok, det, 1) + zc, 0).astype(z.dtype)
    return zs, ok


def _dot(a, b):
    return (a[0] * b[0] + a[1] * b[1]) + a[2] * b[2]


def mean_curvature(points, ok):
    # Component planes [H, W] rather than [H, W, 3]: XLA's CPU loops over a minor axis of 3 ran the
    # same arithmetic several times slower.
    comps = [points[..., i] for i in range(3)]

    def at(dr, dc):
        return [shift(p, dr, dc, 0) for p in comps]

    e_, w_, s_, n_ = at(0, 1), at(0, -1), at(1, 0), at(-1, 0)
    se, sw, ne, nw = at(1, 1), at(1, -1), at(-1, 1), at(-1, -1)
    pu = [(a - b) * 0.5 for a, b in zip(e_, w_)]
    pv = [(a - b) * 0.5 for a, b in zip(s_, n_)]
    puu = [a - 2 * p + b for a, p, b in zip(e_, comps, w_)]
    pvv = [a - 2 * p + b for a, p, b in zip(s_, comps, n_)]
    puv = [(a - b - c + d) * 0.25 for a, b, c, d in zip(se, sw, ne, nw)]
    n = [pu[1] * pv[2] - pu[2] * pv[1], pu[2] * pv[0] - pu[0] * pv[2], pu[0] * pv[1] - pu[1] * pv[0]]
    sq = _dot(n, n)
    # Double where: d|n|/dn is infinite at n = 0.
    nn = jnp.sqrt(jnp.where(sq > 0, sq, 1))
    n = [c / nn for c in n]
    flip = _dot(n, comps) > 0
    n = [jnp.where(flip, -c, c) for c in n]
    e, f, g = _dot(pu, pu), _dot(pu, pv), _dot(pv, pv)
    l_, m, n2 = _dot(puu, n), _dot(puv, n), _dot(pvv, n)
    det = e * g - f * f
    defined = ok
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            defined = defined & shift(ok, dr, dc, False)
    defined = defined & (sq > 0) & (det > 0)
    h = (e * n2 - 2 * f * m + g * l_) / (2 * jnp.where(defined, det, 1))
    return jnp.where(defined, h, 0).astype(points.dtype), defined


def concavity_weight(curvature, scale):
    return (0.5 * (1 - jnp.tanh(curvature / (2 * scale)))).astype(curvature.dtype)
