"""Histograms/entropy stage, JAX: votes -> windowed histogram -> Shannon entropy map.

Mirrors reference/entropy.py: H = log S - (1 / S) sum_b c_b log c_b per window, and like the reference
it only works where a bin can be non-zero. The output map is cut into tiles; a tile's windows read the
votes of its support region (the tile grown by the window radius). Only (tile, bin) pairs whose region
holds a vote of that bin can give c_b > 0, and on cloth those are few: at 480 x 640, window 33, 64 x 64
bins, the sample scene has ~63 k occupied (soft) pairs of 32 x 32-pixel tiles (64 x 64-pixel regions),
about 1/5 of the dense (pixel, bin) work of one-hot box sums over all 4096 bins. The occupied pairs are
listed (a static-size `nonzero`) and visited in chunks by a `lax.while_loop` whose trip count is their
number, so empty bins and empty image areas cost nothing.

Per pair: the region's one-hot vote image, its window sums (no prefix-sum subtraction, so float32 soft
counts keep full precision), c log c, added into the tile. On the CPU the window sums go by doubling
(log2(window) slice-adds per axis, pairwise summation, the cost barely depends on the window); on a GPU
by one product per axis with a 0/1 band matrix (full float32), 2.2-2.4x faster there (WINDOW_SUMS).
`jax.grad` goes through a custom VJP (a while_loop has no reverse-mode rule, and a scan would store
every chunk's regions): d/dw(q, b) of sum_b c log c is the adjoint window sum of g * (log c_b + 1).
Under differentiation the forward keeps log c + 1 of its first chunks (STORE_COUNTS_MB a frame,
tile-sized per pair); the backward reads the gradient of those pairs at the votes, from a summed-area
table of g * (log c + 1) per pair, and re-walks only the chunks past the budget
(their regions re-gathered, re-summed, and the adjoint scattered back).
"""
from __future__ import annotations

import functools
import math
import os

import jax
import jax.numpy as jnp
import numpy as np


def strided_grid(n, stride):
    return np.arange(0, n, stride)


def box_sum(img, window, stride):
    """[..., H, W] -> [..., ceil(H / stride), ceil(W / stride)] sums over the window centred on every
    stride-th pixel (zero outside the image). (Used by the issue-4 stages; the entropy uses the tiles.)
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
    # and recomputes every level (and the vote image feeding it) 2^e times. (XLA's CPU pipeline of
    # jaxlib 0.10.2 drops these barriers before fusing; the hard path writes its vote image out
    # through _materialized instead.)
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


# How a region's window sums are taken: "doubling" (window_sums: slice-adds) or "matmul" (one product
# with a 0/1 band matrix per axis, in full float32: precision HIGHEST, no TF32); None: matmul on a GPU,
# doubling on the CPU. Measured (benchmarks/results/gpu-h100-20261222/window-sums/, one H100, batch 32 of
# 480 x 640, 64 x 64 soft): w15 / w33 / w65 forward 4.08 / 6.95 / 18.5 ms a frame (doubling) against
# 2.40 / 3.18 / 7.64 (matmul), w33 value_and_grad 8.68 against 4.83. On the 2-core CPU (one frame, w33)
# the products are slower: forward 1.98 s against 1.31 s (doubling).
WINDOW_SUMS = os.environ.get("WRINKLE_JAX_WINDOW_SUMS") or None


def _band(rlen, window, stride, t, dtype):
    """[rlen, t] 0/1: entry (r, j) is 1 where region row r lies in the window starting at j * stride."""
    r, s = np.arange(rlen)[:, None], np.arange(t)[None, :] * stride
    return jnp.asarray((r >= s) & (r < s + window), dtype)


def _tile_sums(v, window, stride, out_hw, matmul=False):
    """[..., Ry, Rx] region -> [..., Ty, Tx] window sums at every stride-th window start."""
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


TILE_SIDE = None  # override of the input-space tile side (benchmarks)


class _Plan:
    """Static tiling of one [H, W] frame for a window and stride."""

    def __init__(self, h, w, window, stride, n_votes, n_codes, chunk):
        self.h, self.w, self.window, self.stride, self.n_codes = h, w, window, stride, n_codes
        self.r = window // 2
        ho, wo = -(-h // stride), -(-w // stride)
        self.out_hw = (ho, wo)
        self.gpu = jax.default_backend() in ("gpu", "cuda", "rocm")
        # The backend's defaults of the two knobs (WINDOW_SUMS, GATHER_CODES, below), resolved once here.
        sums = WINDOW_SUMS or ("matmul" if self.gpu else "doubling")
        codes = GATHER_CODES or ("int16" if self.gpu else "int32")
        if sums not in ("doubling", "matmul") or codes not in ("int16", "int32"):
            raise ValueError(f"WRINKLE_JAX_WINDOW_SUMS must be doubling or matmul (got {WINDOW_SUMS!r}) and "
                             f"WRINKLE_JAX_GATHER_CODES int16 or int32 (got {GATHER_CODES!r}); unset them for "
                             "the defaults")
        self.matmul = sums == "matmul"
        self.narrow_codes = codes == "int16" and n_codes < 2**15
        # Input-space tile side: a power of two >= max(32, window / 2). Measured on an H200
        # (benchmarks/jax_tuning.py, batch 32 of 480 x 640, 64 x 64 soft, results/gpu-20261221c/jax-tuning/):
        # w33 tiles 32 / 64 / 128 took 5.56 / 8.35 / 15.2 ms a frame, w65 19.0 / 14.4 / 23.0 (32 / 64 / 128),
        # w15 4.42 / 3.45 (16 / 32); and on the 2-core CPU (2026-12-22, one 480 x 640 frame): w33 hard 2.4 s
        # (32) against 3.5 s (64), w65 soft 4.5-5.5 s (64) against 8.4-10.6 s (128), w15 soft 1.03 s (16)
        # against 1.13 s (32), so the CPU's rule of a side >= window (earlier code) went.
        side = TILE_SIDE or 1 << max(5, math.ceil(math.log2(window)) - 1)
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
        # Pairs per chunk, from the API's memory knob `chunk`. A GPU wants few, large while-loop steps
        # (each costs launches and a predicate read): chunk x H x W vote entries per step. On CPU the
        # step's region images must stay in cache: chunk x 4096 entries (measured on the 2-core CPU:
        # 1 MB steps run 5-10x faster than 5 MB ones).
        area = self.region[0] * self.region[1]
        per = chunk * h * w // (n_votes * area) if self.gpu else chunk * 4096 // area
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


# The region gathers read the codes as int16 where they fit ("int16"), or as they come ("int32"); None:
# int16 on a GPU, int32 on the CPU. On an H100 (batch 32 of 480 x 640, soft) int16 took w33 from 3.14 to
# 2.93 ms a frame, w65 from 7.62 to 7.05 (benchmarks/results/gpu-h100-20261222/codes-and-dots/).
GATHER_CODES = os.environ.get("WRINKLE_JAX_GATHER_CODES") or None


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
    """x, written to memory once (on the CPU). XLA's CPU compiler fuses a cheap producer such as a
    region's one-hot image of hard votes (gather, compare, convert) into each of its consumers, and the
    doubling sums read it at many offsets, so it was recomputed for each; it also drops the
    optimization barriers of window_sums before fusion (the compiled HLO of 2026-12-22, jaxlib 0.10.2).
    A conditional's result is a buffer: cond(always, x, zeros), `always` a traced True (a pair count
    >= 0) that XLA cannot fold (with two identical branches it inlines the cond). Measured on the 2-core
    CPU, one 480 x 640 frame, w33, 64 x 64: hard 650-690 -> 170 ms in one process. Under vmap the cond
    becomes a select (the same values, no gain); on a GPU (band products; a cond there waits for the
    host) x as it is."""
    if plan.gpu or not MATERIALIZE:
        return x
    return jax.lax.cond(always, lambda a: a, jnp.zeros_like, x)


# "0" turns _materialized off (for A/B runs). Measured with it on / off, one process each, two rounds
# (2-core CPU, 480 x 640, 64 x 64, ms): hard w33 435 / 653 and 205 / 839, marginal 76 / 214 and 33 / 145,
# hard w15 166 / 313 and 164 / 266, hard w65 473 / 1510 and 514 / 1557; soft joint (K = 4 votes, whose
# sum over K XLA writes out) and soft marginal (2 votes) within this VM's noise (374-1057 ms for the
# same soft code in four processes), so only the hard path uses it.
MATERIALIZE = os.environ.get("WRINKLE_JAX_MATERIALIZE", "1") != "0"


def _sum_clogc_hard(plan, codes_p, dtype):
    live_p = codes_p >= 0
    pairs, n_pairs = _occupied_pairs(plan, codes_p, live_p)
    codes_g = _gathered(plan, codes_p)

    def body(i, acc):
        tile, code, rc, _, _ = _chunk_regions(plan, pairs, i, codes_g, None)
        hit = _materialized(plan, (rc[:, 0] == code[:, None, None]).astype(dtype), n_pairs >= 0)
        # Whole counts (< 2^24, exact in float32); a log per count is cheaper than a table gather on CPU.
        c = _tile_sums(hit, plan.window, plan.stride, plan.tile, plan.matmul)
        return (_accumulate(acc, tile, c * jnp.log(jnp.maximum(c, 1))),)

    (acc,) = _loop(n_pairs, plan, body, (jnp.zeros((plan.n_tiles,) + plan.tile, dtype),))
    return _untile(plan, acc)


def _soft_counts(plan, code, rc, rw):
    hit = rc == code[:, None, None, None]
    v = jnp.sum(jnp.where(hit, rw, 0), axis=1)
    return hit, _tile_sums(v, plan.window, plan.stride, plan.tile, plan.matmul)


def _clogc(c):
    pos = c > 0
    # Double where: d(c log c)/dc = log c + 1 is -inf at c = 0.
    return jnp.where(pos, c * jnp.log(jnp.where(pos, c, 1)), 0)


def _dclogc(c):
    """d(c log c)/dc = log c + 1, taken as 0 where c = 0 (no vote of the bin in the window)."""
    pos = c > 0
    return jnp.where(pos, jnp.log(jnp.where(pos, c, 1)) + 1, 0)


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def _sum_clogc_soft(plan, codes_p, weights_p):
    return _soft_pass(plan, codes_p, weights_p, kept=0)[0]  # without jax.grad: no counts kept


# per frame: MB of d(c log c)/dc (log c + 1, tile-sized per pair) the soft forward keeps for jax.grad (0: recompute all)
STORE_COUNTS_MB = float(os.environ.get("WRINKLE_JAX_STORE_COUNTS_MB", 256))
STORE_COUNTS_PER_PIXEL = 512


def _stored_chunks(plan, dtype):
    """How many of the first chunks' d(c log c)/dc the forward keeps for the backward (static)."""
    per_pair = plan.tile[0] * plan.tile[1]
    per_chunk = plan.pairs_per_chunk * per_pair * np.dtype(dtype).itemsize
    # At most about STORE_COUNTS_PER_PIXEL counts a pixel (the sample scene's soft votes need 200-520 at
    # windows 15-65), so that small frames do not get the budget's full buffer.
    fit = -(-STORE_COUNTS_PER_PIXEL * plan.h * plan.w // (plan.pairs_per_chunk * per_pair))
    # The summed-area tables of the kept pairs are read by flat int32 indices.
    sat = (plan.tile[0] + 1) * (plan.tile[1] + 1) * plan.pairs_per_chunk
    return max(0, int(min(plan.max_chunks, int(STORE_COUNTS_MB * 2**20) // per_chunk, fit, (2**31 - 1) // sat)))


def _soft_fwd(plan, codes_p, weights_p):
    return _soft_pass(plan, codes_p, weights_p, kept=_stored_chunks(plan, weights_p.dtype))


def _soft_pass(plan, codes_p, weights_p, kept):
    # The map, and the window counts of the first `kept` chunks for the backward, which then skips
    # their regions' gather, compare and window sums (the other chunks it recomputes). The kept chunks
    # run in a scan of static length, not a while_loop: under vmap a while_loop whose trip count
    # differs between frames selects every carried value every step, and the carried buffer is large.
    pairs, n_pairs = _occupied_pairs(plan, codes_p, weights_p != 0)
    dtype = weights_p.dtype
    n_chunks = _n_chunks(plan, n_pairs)
    codes_g = _gathered(plan, codes_p)

    def counts(i):
        tile, code, rc, rw, _ = _chunk_regions(plan, pairs, i, codes_g, weights_p)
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
        return (_accumulate(acc, tile, _clogc(c)),)

    acc = jnp.zeros((plan.n_tiles,) + plan.tile, dtype)
    buf = jnp.zeros((kept * plan.pairs_per_chunk,) + plan.tile, dtype)
    if kept:
        (acc, buf), _ = jax.lax.scan(store, (acc, buf), jnp.arange(kept, dtype=jnp.int32))
    (acc,) = _loop(n_pairs, plan, body, (acc,), start=jnp.minimum(n_chunks, kept))
    return _untile(plan, acc), (codes_p, weights_p, pairs, n_pairs, buf)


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
    # F's summed-area table, sat[i, j] = sum of f[:i, :j], as two products with a 0/1 triangle (XLA's
    # cumsum is 2-3x slower on the CPU; HIGHEST: no TF32 rounding on a GPU)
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
    # The kept chunks' gradient is read at the votes (_stored_grad); the other chunks are re-walked: their
    # regions re-gathered and re-summed, the adjoint window sums of g (log c + 1) scattered onto the votes
    # of each region, the (overlapping) regions folded onto the padded frame at the end. On the 2-core CPU,
    # 480 x 640, w33, value_and_grad 1.74 s with all chunks read at the votes, 5.81 s with all re-walked
    # from the kept log (forward 1.02 s); on an H100, batch 32: 8.67 against 20.7 ms a frame
    # (benchmarks/results/gpu-h100-20261222/). A windowed scatter-add straight onto the padded frame
    # instead of the per-tile accumulator ran out of memory there at batch 32.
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


def sum_clogc(codes, weights, n_codes, window, stride, chunk):
    """sum over bins of c log c for the window histogram at every stride-th pixel.

    Args:
      codes: [K, H, W] int32 in [0, n_codes) (K = 1: hard votes, whole counts); weights: [K, H, W]
        (0 = no vote).
      chunk: memory knob: a chunk of (tile, bin) pairs holds about chunk x H x W one-vote entries.
    """
    k, h, w = codes.shape
    plan = _Plan(h, w, window, stride, k, n_codes, chunk)
    if k == 1:
        codes_p = _pad(plan, jnp.where(weights > 0, codes, -1), -1)
        return _sum_clogc_hard(plan, codes_p, weights.dtype)
    # Zero-weight votes keep their code: their gradient is that bin's.
    codes_p = _pad(plan, codes, 0)
    return _sum_clogc_soft(plan, codes_p, _pad(plan, weights, 0))


def entropy_from_sums(total, clogc, base):
    pos = total > 0.5  # totals are counts of voting pixels: 0 or >= 1
    safe = jnp.where(pos, total, 1)
    h = jnp.where(pos, jnp.log(safe) - clogc / safe, 0)
    return jnp.maximum(h, 0) / float(np.log(base))


def windowed_entropy(vote_sets, valid, window, stride, base, chunk=64):
    """Sum of the windowed entropies of one (joint) or two (marginal) histograms; see the reference."""
    dtype = vote_sets[0][0][1].dtype
    total = box_sum(valid.astype(jnp.int32), window, stride).astype(dtype)
    out = 0
    for (codes, weights), n_codes in vote_sets:
        out = out + entropy_from_sums(total, sum_clogc(codes, weights, n_codes, window, stride, chunk), base)
    return out
