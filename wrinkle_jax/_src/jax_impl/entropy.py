"""Histograms/entropy stage, JAX: votes -> windowed histogram -> Shannon entropy map.

Mirrors reference/entropy.py: H = log S - (1 / S) sum_b c_b log c_b per window, and like the reference
it only works where a bin can be non-zero. The output map is cut into tiles; a tile's windows read the
votes of its support region (the tile grown by the window radius). Only (tile, bin) pairs whose region
holds a vote of that bin can give c_b > 0, and on cloth those are a small share of all (tile, bin)
pairs. The occupied pairs are listed (a static-size `nonzero`) and visited in chunks by one walk, a
`lax.while_loop` whose trip count is their number, so empty bins and empty image areas cost nothing.

Per pair: the region's vote image of the pair's bin (the vote policy: a one-hot image of hard votes,
or the summed weights of soft votes), its window sums (no prefix-sum subtraction, so float32 soft
counts keep full precision), c log c, added into the tile. Joint and marginal histograms are vote sets
of the same walk. The choices that change speed only (how window sums are taken, the chunk size, the
tile side, ...) are the fields of `JaxEntropyConfig`, with per-device defaults from `default_config`.
`jax.grad` of soft votes goes through a custom VJP (a while_loop has no reverse-mode rule, and a scan
would store every chunk's regions): d/dw(q, b) of sum_b c log c is the adjoint window sum of
g * (log c_b + 1). Under differentiation the forward keeps log c + 1 of its first chunks (up to
`stored_counts_bytes` a frame, tile-sized per pair); the backward reads the gradient of those pairs at
the votes, from a summed-area table of g * (log c + 1) per pair, and re-walks only the chunks past the
budget (their regions re-gathered, re-summed, and the adjoint scattered back).
Conventions (angles, bins, window semantics): docs/conventions.md.
"""
from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from ..reference.entropy import COUNT_FLOOR
from . import angles
from .entropy_config import JaxEntropyConfig, default_config

__all__ = ["JaxEntropyConfig", "angle_entropy", "box_sum", "default_config", "entropy_from_sums", "strided_grid",
           "sum_clogc", "windowed_entropy"]


def strided_grid(n, stride):
    return np.arange(0, n, stride)


def box_sum(img, window, stride):
    """[..., H, W] -> [..., ceil(H / stride), ceil(W / stride)] sums over the window centred on every
    stride-th pixel (zero outside the image). (Used by the extension stages; the entropy uses the tiles.)
    """
    r = window // 2
    nd = img.ndim
    for axis in (nd - 2, nd - 1):
        dims = [1] * nd
        dims[axis] = window
        strides = [1] * nd
        strides[axis] = stride
        pad = [(0, 0)] * nd
        pad[axis] = (r, r)
        # A concrete zero init and lax.add select the differentiable reduce_window_sum primitive.
        img = jax.lax.reduce_window(img, np.array(0, img.dtype), jax.lax.add, dims, strides, pad)
    return img


def window_sums(x, window, axis):
    """Valid sums of `window` consecutive entries along `axis` (length L -> L - window + 1).

    By doubling: p_e holds sums of 2^e entries, p_{e+1} = p_e + p_e shifted by 2^e, and the window is
    the sum of the p_e of its set bits. About 2 log2(window) adds per entry, pairwise (exact for
    integers, tight for floats).
    """
    n = x.shape[axis]
    n_out = n - window + 1

    def sl(a, start, length):
        return jax.lax.slice_in_dim(a, start, start + length, axis=axis)

    # Each level is read twice by the next: without the barrier XLA fuses the levels into one loop
    # and recomputes every level (and the vote image feeding it) 2^e times. (XLA's CPU pipeline drops
    # these barriers before fusing; the hard votes' image is written out by _materialized instead.)
    out, off, p, size = None, 0, jax.lax.optimization_barrier(x), 1
    while True:
        if window & size:
            piece = sl(p, off, n_out)
            out = piece if out is None else out + piece
            off += size
        if 2 * size > window:
            return out
        p = jax.lax.optimization_barrier(sl(p, 0, p.shape[axis] - size) + sl(p, size, p.shape[axis] - size))
        size *= 2


def _band(rlen, window, stride, t, dtype):
    """[rlen, t] 0/1: entry (r, j) is 1 where region row r lies in the window starting at j * stride."""
    r, s = np.arange(rlen)[:, None], np.arange(t)[None, :] * stride
    return jnp.asarray((r >= s) & (r < s + window), dtype)


def _tile_sums(v, window, stride, out_hw, matmul=False):
    """[..., Ry, Rx] region -> [..., Ty, Tx] window sums at every stride-th window start: by doubling,
    or (matmul) one product with a 0/1 band matrix per axis in full float32 (precision HIGHEST, no TF32)."""
    if matmul:
        hi = jax.lax.Precision.HIGHEST
        v = jnp.einsum("...yx,xj->...yj", v, _band(v.shape[-1], window, stride, out_hw[1], v.dtype), precision=hi)
        return jnp.einsum("...yj,yi->...ij", v, _band(v.shape[-2], window, stride, out_hw[0], v.dtype), precision=hi)
    for axis, t in ((-2, out_hw[0]), (-1, out_hw[1])):
        axis = v.ndim + axis
        v = window_sums(v, window, axis)
        v = jax.lax.slice_in_dim(v, 0, (t - 1) * stride + 1, stride=stride, axis=axis)
    return v


def _tile_sums_adjoint(g, window, stride, region_hw, matmul=False):
    """Adjoint of _tile_sums: [..., Ty, Tx] -> [..., Ry, Rx]."""
    if matmul:
        hi = jax.lax.Precision.HIGHEST
        g = jnp.einsum("...ij,yi->...yj", g, _band(region_hw[0], window, stride, g.shape[-2], g.dtype), precision=hi)
        return jnp.einsum("...yj,xj->...yx", g, _band(region_hw[1], window, stride, g.shape[-1], g.dtype), precision=hi)
    for axis, rlen in ((-2, region_hw[0]), (-1, region_hw[1])):
        axis = g.ndim + axis
        if stride > 1:  # zeros between the strided entries
            t = g.shape[axis]
            g = jnp.stack([g] + [jnp.zeros_like(g)] * (stride - 1), axis=axis + 1)
            shape = list(g.shape[:axis]) + [t * stride] + list(g.shape[axis + 2:])
            g = jax.lax.slice_in_dim(g.reshape(shape), 0, (t - 1) * stride + 1, axis=axis)
        pad = [(0, 0)] * g.ndim
        pad[axis] = (window - 1, window - 1)
        g = window_sums(jnp.pad(g, pad), window, axis)
        assert g.shape[axis] == rlen
    return g


class _Plan:
    """Static tiling of one [H, W] frame for a window and stride, under a JaxEntropyConfig."""

    def __init__(self, h, w, window, stride, n_votes, n_codes, chunk, config):
        self.h, self.w, self.window, self.stride, self.n_codes = h, w, window, stride, n_codes
        self.config = config
        self.r = window // 2
        ho, wo = -(-h // stride), -(-w // stride)
        self.out_hw = (ho, wo)
        self.matmul = config.window_sums == "matmul"
        self.narrow_codes = config.gather_codes == "int16" and n_codes < 2**15
        # The tile rule: see `python benchmarks/scales.py --sections window` (CPU) and with --device gpu.
        side = config.tile_side or 1 << max(5, math.ceil(math.log2(window)) - 1)
        to = max(1, side // stride)
        self.tile = (min(to, ho), min(to, wo))  # output pixels per tile
        self.n_tiles_hw = (-(-ho // self.tile[0]), -(-wo // self.tile[1]))
        self.n_tiles = self.n_tiles_hw[0] * self.n_tiles_hw[1]
        self.step = (self.tile[0] * stride, self.tile[1] * stride)  # input pixels between tile origins
        self.region = ((self.tile[0] - 1) * stride + window, (self.tile[1] - 1) * stride + window)
        # The padded frame: r zeros before, and enough after for the last tile's region.
        self.padded = ((self.n_tiles_hw[0] - 1) * self.step[0] + self.region[0],
                       (self.n_tiles_hw[1] - 1) * self.step[1] + self.region[1])
        # Regions a pixel belongs to: its block (padded coordinates // step) and the `reach` before it.
        self.reach = ((self.region[0] - 1) // self.step[0], (self.region[1] - 1) // self.step[1])
        self.n_blocks_hw = (-(-self.padded[0] // self.step[0]), -(-self.padded[1] // self.step[1]))
        # Pairs per chunk, from the API's memory knob `chunk` in the config's unit: chunk x H x W vote
        # entries a step ("frame": few, large while-loop steps, each costs launches and a predicate
        # read) or chunk x 4096 region entries ("cache": a step's region images stay in cache).
        area = self.region[0] * self.region[1]
        per = chunk * h * w // (n_votes * area) if config.chunk_unit == "frame" else chunk * 4096 // area
        self.pairs_per_chunk = int(max(1, min(per, self.n_tiles * n_codes)))
        self.max_chunks = -(-self.n_tiles * n_codes // self.pairs_per_chunk)


def _pad(plan, a, fill):
    # With a stride beyond the window, the last rows and columns may lie in no window: crop them.
    r = plan.r
    a = jnp.pad(a, ((0, 0), (r, max(0, plan.padded[0] - r - plan.h)), (r, max(0, plan.padded[1] - r - plan.w))),
                constant_values=fill)
    return a[:, : plan.padded[0], : plan.padded[1]]


def _occupied_pairs(plan, codes_p, live_p):
    """Static-size list of (tile, code) pairs whose region holds a vote, tile-major, and their number."""
    by, bx = plan.n_blocks_hw
    rows = np.arange(plan.padded[0]) // plan.step[0]
    cols = np.arange(plan.padded[1]) // plan.step[1]
    block = (rows[:, None] * bx + cols[None, :]).astype(np.int32)
    idx = jnp.where(live_p, block[None] * plan.n_codes + codes_p, by * bx * plan.n_codes)
    occ = jnp.zeros(by * bx * plan.n_codes, jnp.int32).at[idx.reshape(-1)].max(1, mode="drop")
    occ = occ.reshape(by, bx, plan.n_codes)
    # A tile's region spans its own block and `reach` blocks after it (per axis).
    ry, rx = plan.reach
    occ = jax.lax.reduce_window(occ, np.array(0, jnp.int32), jax.lax.max, (ry + 1, rx + 1, 1), (1, 1, 1),
                                ((0, ry), (0, rx), (0, 0)))
    ty, tx = plan.n_tiles_hw
    flat = occ[:ty, :tx].reshape(-1)
    n_pairs = jnp.sum(flat)
    size = plan.max_chunks * plan.pairs_per_chunk
    (pairs,) = jnp.nonzero(flat, size=size, fill_value=flat.size)
    return pairs.astype(jnp.int32), n_pairs.astype(jnp.int32)


def _gathered(plan, codes_p):
    """The codes as the loop bodies gather them (a copy narrowed to int16, or codes_p)."""
    return codes_p.astype(jnp.int16) if plan.narrow_codes else codes_p


def _chunk_regions(plan, pairs, i, codes_p, weights_p):
    """The i-th chunk's pairs -> (tile index, code, region codes [C, K, Ry, Rx], weights, live)."""
    c = plan.pairs_per_chunk
    p = jax.lax.dynamic_slice_in_dim(pairs, i * c, c)
    live = p < plan.n_tiles * plan.n_codes
    tile = jnp.where(live, p // plan.n_codes, plan.n_tiles)
    code = p % plan.n_codes
    k = codes_p.shape[0]

    def region(a, y, x):
        return jax.lax.dynamic_slice(a, (jnp.zeros_like(y), y, x), (k,) + plan.region)

    ys, xs = _origins(plan, tile)
    rc = jax.vmap(region, (None, 0, 0))(codes_p, ys, xs)
    rw = None if weights_p is None else jax.vmap(region, (None, 0, 0))(weights_p, ys, xs)
    return tile, code, rc, rw, live


def _origins(plan, tile):
    """Padded-frame (row, column) of each tile's region (dead pairs' tile n_tiles: the last tile's)."""
    t = jnp.minimum(tile, plan.n_tiles - 1)
    return t // plan.n_tiles_hw[1] * plan.step[0], t % plan.n_tiles_hw[1] * plan.step[1]


def _accumulate(acc, tile, val):
    """acc[tile[c]] += val[c] (tile indices repeat; dead pairs point past the end and drop)."""
    return acc.at[tile].add(val, mode="drop")


def _untile(plan, acc):
    ty, tx = plan.n_tiles_hw
    sy, sx = plan.tile
    out = acc.reshape(ty, tx, sy, sx).transpose(0, 2, 1, 3).reshape(ty * sy, tx * sx)
    return out[: plan.out_hw[0], : plan.out_hw[1]]


def _tile(plan, m):
    ty, tx = plan.n_tiles_hw
    sy, sx = plan.tile
    m = jnp.pad(m, ((0, ty * sy - m.shape[0]), (0, tx * sx - m.shape[1])))
    return m.reshape(ty, sy, tx, sx).transpose(0, 2, 1, 3).reshape(plan.n_tiles, sy, sx)


def _n_chunks(plan, n_pairs):
    return (n_pairs + plan.pairs_per_chunk - 1) // plan.pairs_per_chunk


def _loop(n_pairs, plan, body, init, start=0):
    """Run body(i, *state) over the chunks of the n_pairs pairs from chunk `start` on."""
    n_chunks = _n_chunks(plan, n_pairs)

    def cond(state):
        return state[0] < n_chunks

    def step(state):
        return (state[0] + 1,) + body(state[0], *state[1:])

    return jax.lax.while_loop(cond, step, (jnp.asarray(start, jnp.int32),) + init)[1:]


def _materialized(plan, x, always):
    """x, written to memory once where the config says so (`materialize`). XLA's CPU compiler fuses a
    cheap producer such as a region's one-hot image of hard votes (gather, compare, convert) into each
    of its consumers, and the doubling sums read it at many offsets, so it was recomputed for each; it
    also drops the optimization barriers of window_sums before fusion. A conditional's result is a
    buffer: cond(always, x, zeros), `always` a traced True (a pair count >= 0) that XLA cannot fold
    (with two identical branches it inlines the cond). Under vmap the cond becomes a select (the same
    values, no gain). Soft votes' image is a sum over their K planes, which XLA writes out anyway."""
    if not plan.config.materialize:
        return x
    return jax.lax.cond(always, lambda a: a, jnp.zeros_like, x)


def _hard_counts(plan, code, rc, dtype, n_pairs):
    """Hard votes (one plane, code -1 where none): the window counts of each pair's bin (whole counts,
    exact in float32 below 2^24)."""
    hit = _materialized(plan, (rc[:, 0] == code[:, None, None]).astype(dtype), n_pairs >= 0)
    return _tile_sums(hit, plan.window, plan.stride, plan.tile, plan.matmul)


def _soft_counts(plan, code, rc, rw):
    """Soft votes (K planes of codes and weights): where a plane votes for each pair's bin, and the
    window sums of those weights."""
    hit = rc == code[:, None, None, None]
    v = jnp.sum(jnp.where(hit, rw, 0), axis=1)
    return hit, _tile_sums(v, plan.window, plan.stride, plan.tile, plan.matmul)


def _clogc_whole(c):
    """c log c of whole counts (hard votes; no gradient): log max(c, 1) is 0 at c = 0."""
    return c * jnp.log(jnp.maximum(c, 1))


def _clogc(c):
    pos = c > COUNT_FLOOR
    # Double where: d(c log c)/dc = log c + 1 is -inf at c = 0.
    return jnp.where(pos, c * jnp.log(jnp.where(pos, c, 1)), 0)


def _dclogc(c):
    """d(c log c)/dc = log c + 1, taken as 0 where c <= COUNT_FLOOR (no vote of the bin in the window)."""
    pos = c > COUNT_FLOOR
    return jnp.where(pos, jnp.log(jnp.where(pos, c, 1)) + 1, 0)


def _walk(plan, codes_p, weights_p, dtype, kept=0):
    """The walk over the occupied pairs: the map of sum_b c log c, and (soft votes) d(c log c)/dc of
    the first `kept` chunks for the backward, which then skips their regions' gather, compare and
    window sums (the other chunks it recomputes). weights_p None: hard votes (codes_p -1 where none).

    The kept chunks run in a scan of static length, not a while_loop: under vmap a while_loop whose
    trip count differs between frames selects every carried value every step, and the carried buffer
    is large.
    """
    hard = weights_p is None
    pairs, n_pairs = _occupied_pairs(plan, codes_p, codes_p >= 0 if hard else weights_p != 0)
    n_chunks = _n_chunks(plan, n_pairs)
    codes_g = _gathered(plan, codes_p)

    def counts(i):
        tile, code, rc, rw, _ = _chunk_regions(plan, pairs, i, codes_g, weights_p)
        if hard:
            return tile, _hard_counts(plan, code, rc, dtype, n_pairs)
        return tile, _soft_counts(plan, code, rc, rw)[1]

    def none(i):  # a chunk past the frame's last: dead pairs, zero counts
        c = plan.pairs_per_chunk
        return jnp.full(c, plan.n_tiles, jnp.int32), jnp.zeros((c,) + plan.tile, dtype)

    def store(carry, i):
        acc, buf = carry
        # Skipped past the frame's last chunk (under vmap both branches run and the result is selected).
        tile, c = jax.lax.cond(i < n_chunks, counts, none, i)
        acc = _accumulate(acc, tile, _clogc(c))
        # kept as d(c log c)/dc: the log is the one just taken (XLA computes it once for both)
        return (acc, jax.lax.dynamic_update_slice_in_dim(buf, _dclogc(c), i * plan.pairs_per_chunk, axis=0)), None

    def body(i, acc):
        tile, c = counts(i)
        return (_accumulate(acc, tile, _clogc_whole(c) if hard else _clogc(c)),)

    acc = jnp.zeros((plan.n_tiles,) + plan.tile, dtype)
    buf = jnp.zeros((kept * plan.pairs_per_chunk,) + plan.tile, dtype)
    if kept:
        (acc, buf), _ = jax.lax.scan(store, (acc, buf), jnp.arange(kept, dtype=jnp.int32))
    (acc,) = _loop(n_pairs, plan, body, (acc,), start=0 if hard else jnp.minimum(n_chunks, kept))
    return _untile(plan, acc), (codes_p, weights_p, pairs, n_pairs, buf)


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def _sum_clogc_soft(plan, codes_p, weights_p):
    return _walk(plan, codes_p, weights_p, weights_p.dtype)[0]  # without jax.grad: no counts kept


def _stored_chunks(plan, dtype):
    """How many of the first chunks' d(c log c)/dc the forward keeps for the backward (static)."""
    per_pair = plan.tile[0] * plan.tile[1]
    per_chunk = plan.pairs_per_chunk * per_pair * np.dtype(dtype).itemsize
    # At most stored_counts_per_pixel values a pixel, so that small frames do not get the budget's
    # full buffer.
    fit = -(-plan.config.stored_counts_per_pixel * plan.h * plan.w // (plan.pairs_per_chunk * per_pair))
    # The summed-area tables of the kept pairs are read by flat int32 indices.
    sat = (plan.tile[0] + 1) * (plan.tile[1] + 1) * plan.pairs_per_chunk
    return max(0, int(min(plan.max_chunks, plan.config.stored_counts_bytes // per_chunk, fit, (2**31 - 1) // sat)))


def _soft_fwd(plan, codes_p, weights_p):
    dtype = weights_p.dtype
    return _walk(plan, codes_p, weights_p, dtype, kept=_stored_chunks(plan, dtype))


def _axis_reads(plan, axis, d):
    """Per padded row (axis 0) or column (axis 1): the tile `d` tiles before the pixel's block, the
    range [lo, hi) of that tile's output rows whose windows hold the pixel, and whether there is one."""
    n, step, region = plan.padded[axis], plan.step[axis], plan.region[axis]
    y = np.arange(n)
    t = y // step - d
    a = y - t * step  # the pixel's row in the tile's region
    lo = np.maximum(0, -(-(a - plan.window + 1) // plan.stride))
    hi = np.minimum(a // plan.stride, plan.tile[axis] - 1) + 1
    ok = (t >= 0) & (t < plan.n_tiles_hw[axis]) & (a < region) & (lo < hi)
    return np.where(ok, t, 0), np.where(ok, lo, 0), np.where(ok, hi, 0), ok


def _stored_grad(plan, codes_p, pairs, buf, gt):
    """The gradient from the kept chunks' pairs, read at the votes instead of scattered from the pairs.

    A vote of bin b at padded pixel q gets sum over the windows p holding q of g_p (log c_b(p) + 1):
    per tile whose region holds q, a box of F = g (log c + 1) over the tile's output pixels, read from
    F's summed-area table (4 reads) for the pair (tile, b), found in a (tile, bin) -> pair table. Work
    per vote and tile, not per (pair, region pixel, vote plane) as in the loop's adjoint and scatter.
    """
    n_kept = min(buf.shape[0], pairs.shape[0])  # (a budget past the frame's pairs keeps zeros after them)
    buf = buf[:n_kept]
    sy, sx = plan.tile
    tile = jnp.minimum(pairs[:n_kept] // plan.n_codes, plan.n_tiles - 1)
    f = buf * gt[tile]  # buf: the forward's d(c log c)/dc
    # F's summed-area table, sat[i, j] = sum of f[:i, :j], as two products with a 0/1 triangle (faster
    # than XLA's cumsum on the CPU; HIGHEST: no TF32 rounding on a GPU)
    tri_y = np.tril(np.ones((sy + 1, sy), buf.dtype), -1)
    tri_x = np.tril(np.ones((sx + 1, sx), buf.dtype), -1)
    hi = jax.lax.Precision.HIGHEST
    sat = jnp.einsum("pib,jb->pij", jnp.einsum("ia,pab->pib", tri_y, f, precision=hi), tri_x, precision=hi)
    sat = sat.reshape(-1)
    # Pairs past the frame's last hold the fill value n_tiles * n_codes: dropped, never read.
    where = jnp.full(plan.n_tiles * plan.n_codes, n_kept, jnp.int32).at[pairs[:n_kept]].set(
        jnp.arange(n_kept, dtype=jnp.int32), mode="drop")
    grad = jnp.zeros(codes_p.shape, buf.dtype)
    for dy in range(plan.reach[0] + 1):
        ty, y0, y1, oky = _axis_reads(plan, 0, dy)
        for dx in range(plan.reach[1] + 1):
            tx, x0, x1, okx = _axis_reads(plan, 1, dx)
            if not (oky.any() and okx.any()):
                continue
            t = ty[:, None] * plan.n_tiles_hw[1] + tx[None, :]
            pair = where[t * plan.n_codes + codes_p]
            hit = (pair < n_kept) & (oky[:, None] & okx[None, :])
            base = jnp.minimum(pair, n_kept - 1) * ((sy + 1) * (sx + 1))
            r0, r1 = (y0 * (sx + 1))[:, None], (y1 * (sx + 1))[:, None]
            box = sat[base + r1 + x1] - sat[base + r0 + x1] - sat[base + r1 + x0] + sat[base + r0 + x0]
            grad = grad + jnp.where(hit, box, 0)
    return grad


def _soft_bwd(plan, res, g):
    """The kept chunks' gradient is read at the votes (_stored_grad); the other chunks are re-walked:
    their regions re-gathered and re-summed, the adjoint window sums of g (log c + 1) scattered onto the
    votes of each region, the (overlapping) regions folded onto the padded frame at the end. Reading at
    the votes beats re-walking from the kept log (see `python benchmarks/scales.py --sections targets
    --voting soft`, its value_and_grad rows)."""
    codes_p, weights_p, pairs, n_pairs, buf = res
    gt = _tile(plan, g)
    k = codes_p.shape[0]
    ry, rx = plan.region
    n_kept = jnp.minimum(_n_chunks(plan, n_pairs), buf.shape[0] // plan.pairs_per_chunk)
    codes_g = _gathered(plan, codes_p)

    def body(i, acc):
        tile, code, rc, rw, live = _chunk_regions(plan, pairs, i, codes_g, weights_p)
        hit, c = _soft_counts(plan, code, rc, rw)
        dc = _dclogc(c) * gt[jnp.minimum(tile, plan.n_tiles - 1)]
        dv = _tile_sums_adjoint(dc * live[:, None, None], plan.window, plan.stride, plan.region, plan.matmul)
        return (_accumulate(acc, tile, jnp.where(hit, dv[:, None], 0)),)

    acc = jnp.zeros((plan.n_tiles, k, ry, rx), weights_p.dtype)
    (acc,) = _loop(n_pairs, plan, body, (acc,), start=n_kept)
    ty, tx = plan.n_tiles_hw
    oy = (np.arange(ty) * plan.step[0])[:, None, None, None] + np.arange(ry)[None, None, :, None]
    ox = (np.arange(tx) * plan.step[1])[None, :, None, None] + np.arange(rx)[None, None, None, :]
    oy, ox = np.broadcast_arrays(oy, ox)
    acc = acc.reshape(ty, tx, k, ry, rx).transpose(2, 0, 1, 3, 4)
    gw = jnp.zeros((k,) + plan.padded, weights_p.dtype).at[:, oy, ox].add(acc)
    if buf.shape[0]:
        gw = gw + _stored_grad(plan, codes_p, pairs, buf, gt)
    return (None, gw)


_sum_clogc_soft.defvjp(_soft_fwd, _soft_bwd)


def sum_clogc(codes, weights, n_codes, window, stride, chunk, config):
    """sum over bins of c log c for the window histogram at every stride-th pixel.

    Args:
      codes: [K, H, W] int32 in [0, n_codes) (K = 1: hard votes, whole counts); weights: [K, H, W]
        (0 = no vote).
      chunk: memory knob: a chunk of (tile, bin) pairs holds about chunk x H x W one-vote entries
        (config.chunk_unit "frame") or chunk x 4096 region entries ("cache").
      config: a JaxEntropyConfig.
    """
    k, h, w = codes.shape
    plan = _Plan(h, w, window, stride, k, n_codes, chunk, config)
    if k == 1:  # hard votes: whole counts, no gradient to the weights
        codes_p = _pad(plan, jnp.where(weights > 0, codes, -1), -1)
        return _walk(plan, codes_p, None, weights.dtype)[0]
    # Zero-weight votes keep their code: their gradient is that bin's.
    codes_p = _pad(plan, codes, 0)
    return _sum_clogc_soft(plan, codes_p, _pad(plan, weights, 0))


def entropy_from_sums(total, clogc, base):
    pos = total > 0.5  # totals are counts of voting pixels: 0 or >= 1
    safe = jnp.where(pos, total, 1)
    h = jnp.where(pos, jnp.log(safe) - clogc / safe, 0)
    return jnp.maximum(h, 0) / float(np.log(base))


def _platform():
    return "gpu" if jax.default_backend() in ("gpu", "cuda", "rocm") else "cpu"


def windowed_entropy(vote_sets, valid, window, stride, base, chunk=64, config=None):
    """Sum of the windowed entropies of one (joint) or two (marginal) histograms; see the reference.

    vote_sets: [((codes, weights), n_codes), ...] as jax_impl.angles gives them; config: a
    JaxEntropyConfig (None: `default_config` of JAX's default backend).
    """
    config = default_config(_platform()) if config is None else config
    dtype = vote_sets[0][0][1].dtype
    total = box_sum(valid.astype(jnp.int32), window, stride).astype(dtype)
    out = 0
    for (codes, weights), n_codes in vote_sets:
        out = out + entropy_from_sums(total, sum_clogc(codes, weights, n_codes, window, stride, chunk, config), base)
    return out


def angle_entropy(inc, az, valid, *, window, bins, voting, joint, base, stride, inclination_range, polar_cap,
                  chunk=64, config=None):
    """Angles of ONE image -> votes -> windowed entropy map (the JAX entropy stage).

    A pixel votes where `valid` holds and both of its angles are finite; the others' angles are zeroed
    before the votes are assembled (so their gradient is zero, not NaN).

    Args:
      inc, az: [H, W] inclination and azimuth, radians (docs/conventions.md).
      valid: [H, W] bool.
      window, bins ((n_phi, n_theta)), voting ("hard" | "soft"), joint, base, stride,
        inclination_range ((lo, hi)), polar_cap: as the public `wrinkle_jax.angle_entropy`, validated.
      chunk: memory knob of the walk (see `sum_clogc`).
      config: a JaxEntropyConfig (None: `default_config` of JAX's default backend); static under jit.

    Returns:
      [ceil(H / stride), ceil(W / stride)] entropy map in the angles' dtype.
    """
    m = valid & jnp.isfinite(inc) & jnp.isfinite(az)
    inc = jnp.where(m, inc, 0)
    az = jnp.where(m, az, 0)
    if joint:
        codes, weights, n_codes = angles.joint_votes(inc, az, m, bins, inclination_range, voting, polar_cap)
        sets = [((codes, weights), n_codes)]
    else:
        sets = list(angles.marginal_votes(inc, az, m, bins, inclination_range, voting, polar_cap))
    return windowed_entropy(sets, m, window, stride, base, chunk=chunk, config=config)
