"""Order statistics without a sort: `nanmedian` by a radix select on the floats' bit patterns.

`jnp.nanmedian` sorts the whole array, and XLA's CPU sort is a comparison sort over every element. The
median needs two order statistics only: each is found from two 65536-bin histograms of the order-keeping
unsigned keys of the floats (the high 16 bits, then the low 16 bits within the chosen high bin), which
is exact and costs a few passes over the data. The result equals `jnp.nanmedian`: the midpoint
(low + high) * 0.5 of the same two order statistics in the input's dtype, NaN when every element is
NaN (a zero median is +0 here, where the sort may give -0).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

_BINS = 1 << 16


def _keys(x):
    """uint32 keys in the floats' total order (negatives below positives, -0 below +0)."""
    bits = jax.lax.bitcast_convert_type(x, jnp.uint32)
    return jnp.where(bits >> 31 != 0, ~bits, bits | jnp.uint32(0x80000000))


def _from_key(key):
    bits = jnp.where(key >> 31 != 0, key & jnp.uint32(0x7FFFFFFF), ~key)
    return jax.lax.bitcast_convert_type(bits, jnp.float32)


def _select(key, ok, k):
    """The k-th smallest (0-based) key among the ok entries."""
    hi = (key >> 16).astype(jnp.int32)
    hist = jnp.zeros(_BINS, jnp.int32).at[hi].add(ok.astype(jnp.int32))
    cum = jnp.cumsum(hist)
    top = jnp.searchsorted(cum, k, side="right").astype(jnp.int32)  # the high bin holding rank k
    below = jnp.where(top > 0, cum[jnp.maximum(top - 1, 0)], 0)
    inside = ok & (hi == top)
    lo = (key & jnp.uint32(0xFFFF)).astype(jnp.int32)
    hist2 = jnp.zeros(_BINS, jnp.int32).at[lo].add(inside.astype(jnp.int32))
    low = jnp.searchsorted(jnp.cumsum(hist2), k - below, side="right").astype(jnp.uint32)
    return (top.astype(jnp.uint32) << 16) | low


def nanmedian(x):
    """`jnp.nanmedian(x)` of a float32 array (all axes); other dtypes go to `jnp.nanmedian`."""
    x = jnp.ravel(x)
    if x.dtype != jnp.float32:
        return jnp.nanmedian(x)
    x = jnp.where(x == 0, jnp.float32(0), x)  # one zero: the sort does not order -0 below +0
    ok = ~jnp.isnan(x)
    count = jnp.sum(ok, dtype=jnp.int32)
    q = jnp.float32(0.5) * (count.astype(jnp.float32) - 1)
    clamp = lambda i: jnp.clip(i, 0, jnp.maximum(count - 1, 0))  # noqa: E731
    k_low, k_high = clamp(jnp.floor(q).astype(jnp.int32)), clamp(jnp.ceil(q).astype(jnp.int32))
    key = _keys(x)
    low, high = _from_key(_select(key, ok, k_low)), _from_key(_select(key, ok, k_high))
    out = (low + high) * jnp.float32(0.5)
    return jnp.where(count > 0, out, jnp.nan)
