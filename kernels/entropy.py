"""Histograms/entropy stage, Warp: votes -> sliding-window histogram -> Shannon entropy map.

Mirrors reference/entropy.py. For a window holding counts c_b (total S = number of voting pixels)

    H = log S - (1 / S) sum_b c_b log c_b,

so a window needs only S and Q = sum_b c_b log c_b, and both change by O(1) when one vote enters
or leaves. The kernels slide the window instead of rebuilding it:

* `column_votes_kernel`: one thread per image column writes the column's voting pixels, compacted
  in row order (K vote slots each: K = 1 or 2 hard, 4 soft, +1 polar cap; angles.py), and a prefix
  count per row, so the votes of any run of rows of a column are one contiguous run: holes and
  masked pixels cost nothing later.
* `hard_kernel` / `soft_kernel`: a thread owns one private histogram (n_codes counts) and runs
  tasks; a task is a tile of output pixels visited in snake order, each step removing the image
  columns (or, at a row's end, rows) leaving the window and adding those entering (window clipped
  to the image: outside pixels cast no vote), each touched count and Q updated in O(1). Work per
  output pixel O(stride * K * voting pixels of a window column); memory O(n_codes) per thread,
  never O(window^2 * n_codes). CPU: one thread per launch (Warp's CPU launches are serial), the
  frame cut into row bands of about equal estimated cost (_band_costs: the votes near each row)
  launched from Python threads (_runtime.CPU_THREADS); CUDA: small tiles, one thread each
  (CUDA_TILES, CUDA_BACKWARD_TILES, SCRATCH_BYTES, SCRATCH_SHARE), where the block kernels below
  do not apply.
* `block_forward_kernel` / `block_backward_kernel` (CUDA's default since 2026-12-21): the same
  sliding pass with one histogram a thread block, in shared memory, one output row a task, the
  votes of each step shared by the block's threads (see "block-shared" below; BLOCK_FORWARD,
  BLOCK_BACKWARD). 5x faster than the thread kernels at batch 32 (soft, H200), 10x for one frame.
* `backward_kernel` + `soft_chain_kernel`: the gradient, with the same sliding pass (see
  `backward_kernel`).
* The innermost loops (one rectangle of votes entering or leaving) exist twice: in Warp's
  language (hard_rect, soft_rect, backward_rect) and as C++ snippets (wp.func_native) that do the
  same on raw pointers, 1.3-2.8x faster on the CPU; _runtime.NATIVE_LOOPS picks (default: native on CPU).
  Both take the logs of soft counts from fast_log on the CPU (a table-driven log, 12 % off the soft pass).

Exactness: hard counts are int32; soft counts are int64 multiples of 2^-40 (or finer units for
windows above 90: count_unit), each weight rounded once by <= 2^-41; Q is an int64 sum of c log c
in fixed point (unit q_unit(window), 2^-49 at window 33; a table for hard counts). So a window's
state after any sequence of updates is exact, nothing accumulates along a row, and hard and soft
maps do not depend on the order of the updates or the thread layout (bit-identical on the CPU for
every layout; on CUDA up to the last ulp of its log). c log c is taken as 0 below c = 1e-9, the
reference's threshold. A task leaves its histogram all zero, so it serves the thread's next task
without clearing.
"""
import math
import os
import sys
from typing import Any

import numpy as np

from . import _runtime as rt
from . import angles as ang
from ._runtime import FLOATS, check_jax_device, float_dtype, is_jax, jax_callable, resolve_device, to_warp, wp

wp.set_module_options({"enable_backward": False, "fuse_fp": False})



# ------------------------------------------------------------------------------------------ votes


@wp.func
def votes(inc: wp.array3d(dtype=Any), az: wp.array3d(dtype=Any), ok: wp.array3d(dtype=wp.uint8), n: int, r: int,
          c: int):
    """Whether pixel (n, r, c) casts a vote: inside the mask and both angles finite."""
    return ok[n, r, c] != wp.uint8(0) and wp.isfinite(inc[n, r, c]) and wp.isfinite(az[n, r, c])


@wp.kernel
def hard_votes_kernel(inc: wp.array3d(dtype=Any), az: wp.array3d(dtype=Any), ok: wp.array3d(dtype=wp.uint8),
                      bn: Any, n_phi: int, n_theta: int, joint: int, has_cap: int,
                      codes: wp.array4d(dtype=wp.int32)):
    """One thread per pixel: its hard vote codes (K = 1 joint, 2 marginal), -1 where it has none."""
    n, r, c = wp.tid()
    if not votes(inc, az, ok, n, r, c):
        for k in range(codes.shape[3]):
            codes[n, r, c, k] = -1
        return
    i, j, in_cap = ang.hard_vote(inc[n, r, c], az[n, r, c], bn, n_phi, n_theta, has_cap)
    if joint != 0:
        code = i * n_theta + j
        if in_cap:
            code = n_phi * n_theta
        codes[n, r, c, 0] = code
    else:
        codes[n, r, c, 0] = i
        code = n_phi + j
        if in_cap:
            code = n_phi + n_theta
        codes[n, r, c, 1] = code


@wp.kernel
def soft_votes_kernel(inc: wp.array3d(dtype=Any), az: wp.array3d(dtype=Any), ok: wp.array3d(dtype=wp.uint8),
                      bn: Any, n_phi: int, n_theta: int, joint: int, has_cap: int,
                      codes: wp.array4d(dtype=wp.int32), weights: wp.array4d(dtype=wp.float64)):
    """One thread per pixel: its K soft vote slots (code, weight), code -1 where it has none."""
    n, r, c = wp.tid()
    if not votes(inc, az, ok, n, r, c):
        for k in range(codes.shape[3]):
            codes[n, r, c, k] = -1
            weights[n, r, c, k] = wp.float64(0.0)
        return
    i0, i1, f, phi_free, j0, j1, g, cw, cap_free = ang.soft_coordinates(inc[n, r, c], az[n, r, c], bn, n_phi,
                                                                        n_theta, has_cap)
    for k in range(codes.shape[3]):
        code, wgt = ang.soft_slot(k, joint, n_phi, n_theta, i0, i1, f, j0, j1, g, cw)
        codes[n, r, c, k] = code
        weights[n, r, c, k] = wp.float64(wgt)


# --------------------------------------------------------------------------- column vote lists


@wp.kernel
def column_votes_kernel(inc: wp.array3d(dtype=Any), az: wp.array3d(dtype=Any), ok: wp.array3d(dtype=wp.uint8),
                        bn: Any, n_phi: int, n_theta: int, joint: int, has_cap: int, soft: int, k_slots: int,
                        count_unit: wp.float64, c_off: int, prefix: wp.array(dtype=wp.int32),
                        codes: wp.array(dtype=wp.int32), wq: wp.array(dtype=wp.int64)):
    """One thread per image column (column c_off + the thread's; _runtime.launch_cols): the column's
    voting pixels, compacted in row order.

    prefix[(n W + c) (H + 1) + r] = number of voting pixels of column c above row r, so the votes of
    rows y0..y1-1 are one contiguous run. Slot k of the i-th voting pixel is at (n W + c) H K + i K + k
    in codes and (soft) wq, its weight as an integer multiple of 1 / count_unit.
    """
    n, c = wp.tid()
    c += c_off
    height = inc.shape[1]
    col = n * inc.shape[2] + c
    pbase = col * (height + 1)
    vbase = col * height * k_slots
    i = int(0)
    for r in range(height):
        prefix[pbase + r] = i
        if votes(inc, az, ok, n, r, c):
            v = vbase + i * k_slots
            if soft == 0:
                hi, hj, in_cap = ang.hard_vote(inc[n, r, c], az[n, r, c], bn, n_phi, n_theta, has_cap)
                if joint != 0:
                    code = hi * n_theta + hj
                    if in_cap:
                        code = n_phi * n_theta
                    codes[v] = code
                else:
                    codes[v] = hi
                    code = n_phi + hj
                    if in_cap:
                        code = n_phi + n_theta
                    codes[v + 1] = code
            else:
                i0, i1, f, phi_free, j0, j1, g, cw, cap_free = ang.soft_coordinates(inc[n, r, c], az[n, r, c], bn,
                                                                                    n_phi, n_theta, has_cap)
                for k in range(k_slots):
                    code, wgt = ang.soft_slot(k, joint, n_phi, n_theta, i0, i1, f, j0, j1, g, cw)
                    codes[v + k] = code
                    wq[v + k] = wp.int64(wp.round(wp.float64(wgt) * count_unit))
            i += 1
    prefix[pbase + height] = i


def count_unit(window):
    """Fixed-point unit 2^k of the soft counts: a bin holds at most S = window^2 votes of weight <= 1,
    so counts stay below 2^53 (exact as float64) with k <= 40: a weight is rounded by <= 2^-41."""
    s = window * window
    return 2.0 ** min(40, 52 - math.ceil(math.log2(s + 1)))


# ------------------------------------------------------------------------------- sliding windows

HARD = wp.constant(0)  # Window.mode
SOFT = wp.constant(1)
BACKWARD = wp.constant(2)


@wp.struct
class Window:
    """One sliding pass: the column vote lists (column_votes_kernel) and the per-thread scratch.

    Scratch element of bin b of thread t: t * t_stride + b * b_stride. Hard: counts32. Soft:
    counts (int64 fixed point) and, if cached, fcache (fixed-point c log c of each count).
    Backward: bstate (4 float64 per bin, see backward_rect) and the cotangents adj_w (one per vote
    slot). native: the rectangles run the native loops (hard_rect_native, soft_rect_native,
    backward_rect_native); the forward's hand their sums back through acc (3 int64 per thread). Arrays a mode
    does not use are of size 1.
    """
    prefix: wp.array(dtype=wp.int32)
    codes: wp.array(dtype=wp.int32)
    wq: wp.array(dtype=wp.int64)
    qtable: wp.array(dtype=wp.int64)
    logs: wp.array(dtype=wp.float64)
    counts32: wp.array(dtype=wp.int32)
    counts: wp.array(dtype=wp.int64)
    fcache: wp.array(dtype=wp.int64)
    bstate: wp.array(dtype=wp.float64)
    adj_w: wp.array(dtype=wp.float64)
    acc: wp.array(dtype=wp.int64)
    mode: int
    native: int
    cached: int
    height: int
    width: int
    k_slots: int
    split: int
    t_stride: int
    b_stride: int
    unit: wp.float64
    inv_cunit: wp.float64


# A table-driven natural log for the CPU (the c log c of every soft update and the log c + 1 of every
# backward update): x = 2^e m, m in [1, 2), log x = e log 2 - log t_i + log1p(m t_i - 1) with t_i
# = 1 / (1 + i / 512), i = m's top 10 bits rounded to 9 (|r| = |m t_i - 1| < 2^-10; m = 1 gives r = 0
# and log 1 = 0 exactly, as the i + 1/2 buckets of a plain 9-bit index would not), log1p by its
# series to r^4 (truncation below r^5 / 5 < 2e-16), evaluated as r + r^2 (a + r^2 b) rather than
# Horner's chain (fewer dependent multiplies in a row). For normal positive x; error
# below 4e-15 absolute, 1e-13 relative (tests/test_warp_entropy.py), far inside the float64
# tolerance (1e-9). libm's log costs a call and its special cases: a 128-entry table with the series
# to r^7 (Horner) made the soft forward 12 % faster than libm on one CPU thread (245 -> 216 ms, 480 x
# 640 sample, w33, 64 x 64, measured beside a running simulation); this one, 512 entries (8 KB of
# tables) to r^4, another 20 % (125 -> 100 ms, process CPU time, one thread, same case, 2026-12-22,
# three alternating runs each). CUDA keeps wp::log (__CUDA_ARCH__). The same C++ serves the native
# loops (as the lambda flog) and the Warp-language ones (fast_log), so both stay bit-identical.
_LOG_BITS = 9
_LOG_INV = [1.0 / (1.0 + i / 2**_LOG_BITS) for i in range(2**_LOG_BITS + 1)]
_LOG_TAB = [-math.log(t) for t in _LOG_INV]
_LN2_HI = float.fromhex("0x1.62e42fefa3800p-1")  # log 2 to 43 bits: e * _LN2_HI is exact for |e| < 1024
_LN2_LO = math.log(2.0) - _LN2_HI
_FAST_LOG = f"""
#if defined(__CUDA_ARCH__)
    auto flog = [](double x) {{ return wp::log(x); }};
#else
    static const double flog_inv[{2**_LOG_BITS + 1}] = {{{", ".join(map(repr, _LOG_INV))}}};
    static const double flog_tab[{2**_LOG_BITS + 1}] = {{{", ".join(map(repr, _LOG_TAB))}}};
    auto flog = [](double x) {{
        unsigned long long b;
        __builtin_memcpy(&b, &x, 8);
        const int e = (int)(b >> 52) - 1023;
        const int i = (int)((((b >> {51 - _LOG_BITS}) & {2**(_LOG_BITS + 1) - 1}) + 1) >> 1);
        b = (b & 0x000fffffffffffffULL) | 0x3ff0000000000000ULL;
        double m;
        __builtin_memcpy(&m, &b, 8);
        const double r = m * flog_inv[i] - 1.0;
        const double r2 = r * r;
        const double p = r + r2 * ((-0.5 + r * {1 / 3!r}) + r2 * -0.25);
        return (double(e) * {_LN2_HI!r} + flog_tab[i]) + (p + double(e) * {_LN2_LO!r});
    }};
#endif
"""


@wp.func_native(_FAST_LOG + "return flog(x);")
def fast_log(x: wp.float64) -> wp.float64:
    """Natural log of a normal positive float64 (the C++ above; wp.log on CUDA)."""
    ...


@wp.func(inline=True)
def clogc_fixed(m: wp.int64, inv_cunit: wp.float64, unit: wp.float64):
    """Fixed-point c log c of the fixed-point count m (c = m / count_unit); 0 below c = 1e-9, the
    reference's threshold. Truncated, not rounded (fast_log on CPU): any fixed function of m
    keeps Q exact; the error is below one unit (2^-40 or finer)."""
    c = wp.float64(m) * inv_cunit
    if c > wp.float64(1.0e-9):
        return wp.int64(c * fast_log(c) * unit)
    return wp.int64(0)


# Native inner loops (wp.func_native, plain C++ that compiles for CPU and CUDA): the same updates as
# the Warp-language loops of hard_rect / soft_rect / backward_rect, on raw pointers. Warp's array
# indexing emits a negative-index wrap and a stride multiply on every access, which the compiler
# cannot hoist out of the vote loop (about 50 instructions an update on x86-64 against about 12
# here). Measured on the 2-core development VM (process CPU time, one thread, 480 x 640, window 33,
# 64 x 64 bins, under jax.jit, Warp-language -> native): hard 137 -> 49 ms full frame, 32 -> 18 ms
# on the cloth mask; soft 1307 -> 1036 / 223 -> 169 ms (a libm log per update stays); soft
# value_and_grad 2573 -> 1854 / 461 -> 346 ms. Results are bit-identical to the Warp-language
# loops (tests/test_warp_entropy.py), which stay as the readable definition and the path where
# _runtime.NATIVE_LOOPS is off. The arrays are the module's own contiguous 1-D scratch and vote lists. The
# forward's (dS, dQ1, dQ2) come back through acc[slot .. slot + 2]: a native function returns one
# value.

def _rect_snippet(declare, setup, update, finish):
    """C++ of one rectangle of votes entering or leaving (the loops of hard_rect and its kin):
    image columns xa..xb-1 (image column c0 + x), rows ya..yb-1, each column one contiguous run
    of its vote list; `update` runs once per vote slot v."""
    return f"""
{declare}
if (ya < yb) {{
    const int* pf = prefix.data;
    const int* cp = codes.data;
{setup}
    for (int x = xa; x < xb; ++x) {{
        const int col = c0 + x;
        const int a = pf[col * (height + 1) + ya];
        const int e = pf[col * (height + 1) + yb];
        ds += e - a;
        const int vb = col * height * k_slots;
        const int v1 = vb + e * k_slots;
        for (int v = vb + a * k_slots; v < v1; ++v) {{
{update}
        }}
    }}
}}
{finish}
"""


_FORWARD_FINISH = """acc.data[slot] = ds * sign;
acc.data[slot + 1] = d1;
acc.data[slot + 2] = d2;"""

_HARD_RECT_NATIVE = _rect_snippet(
    "long long ds = 0, d1 = 0, d2 = 0;",
    """    int* cnt = counts.data + hb;
    const long long* qt = qtable.data;""",
    """            const int b = cp[v];
            int* q = cnt + b * bs;
            const int old = *q;
            const int nw = old + sign;
            *q = nw;
            const long long dq = qt[nw] - qt[old];
            if (b < split) d1 += dq; else d2 += dq;""",
    _FORWARD_FINISH)

_SOFT_RECT_NATIVE = _rect_snippet(
    _FAST_LOG + "long long ds = 0, d1 = 0, d2 = 0;",
    """    const long long* wv = wq.data;
    long long* cnt = counts.data + hb;
    long long* fc = fcache.data + hb;
    const long long sg = sign;""",
    """            const long long m = wv[v];
            if (m != 0) {
                const int b = cp[v];
                const int ci = b * bs;
                const long long old = cnt[ci];
                const long long nw = old + sg * m;
                cnt[ci] = nw;
                const double c = double(nw) * inv_cunit;
                const long long fn = c > 1.0e-9 ? (long long)(c * flog(c) * unit) : 0;
                long long fo = 0;
                if (cached != 0) {
                    fo = fc[ci];
                    fc[ci] = fn;
                } else {
                    const double co = double(old) * inv_cunit;
                    fo = co > 1.0e-9 ? (long long)(co * flog(co) * unit) : 0;
                }
                if (b < split) d1 += fn - fo; else d2 += fn - fo;
            }""",
    _FORWARD_FINISH)

_BACKWARD_RECT_NATIVE = _rect_snippet(
    _FAST_LOG + "int ds = 0;",
    """    const long long* wv = wq.data;
    double* st = state.data;
    double* aw = adj_w.data;
    const double sg = double(sign);
    const long long sgi = sign;""",
    """            const int b = cp[v];
            double* s4 = st + 4 * (hb + b * bs);
            const double tv = s4[2] + s4[1] * (gp - s4[3]);
            wp::atomic_add(aw + v, sg * tv);
            s4[2] = tv;
            s4[3] = gp;
            const long long m = wv[v];
            if (m != 0) {
                const double cnt = s4[0] + double(sgi * m);
                s4[0] = cnt;
                const double c = cnt * inv_cunit;
                s4[1] = c > 1.0e-9 ? flog(c) + 1.0 : 0.0;
            }""",
    "return ds * sign;")


@wp.func_native(_HARD_RECT_NATIVE)
def hard_rect_native(prefix: wp.array(dtype=wp.int32), codes: wp.array(dtype=wp.int32),
                     counts: wp.array(dtype=wp.int32), qtable: wp.array(dtype=wp.int64), hb: int, bs: int,
                     split: int, height: int, k_slots: int, c0: int, xa: int, xb: int, ya: int, yb: int, sign: int,
                     acc: wp.array(dtype=wp.int64), slot: int): ...


@wp.func_native(_SOFT_RECT_NATIVE)
def soft_rect_native(prefix: wp.array(dtype=wp.int32), codes: wp.array(dtype=wp.int32),
                     wq: wp.array(dtype=wp.int64), counts: wp.array(dtype=wp.int64),
                     fcache: wp.array(dtype=wp.int64), cached: int, inv_cunit: wp.float64, unit: wp.float64,
                     hb: int, bs: int, split: int, height: int, k_slots: int, c0: int, xa: int, xb: int, ya: int,
                     yb: int, sign: int, acc: wp.array(dtype=wp.int64), slot: int): ...


@wp.func_native(_BACKWARD_RECT_NATIVE)
def backward_rect_native(prefix: wp.array(dtype=wp.int32), codes: wp.array(dtype=wp.int32),
                         wq: wp.array(dtype=wp.int64), state: wp.array(dtype=wp.float64),
                         adj_w: wp.array(dtype=wp.float64), inv_cunit: wp.float64, gp: wp.float64, hb: int, bs: int,
                         height: int, k_slots: int, c0: int, xa: int, xb: int, ya: int, yb: int, sign: int) -> int: ...


@wp.func(inline=True)
def hard_rect(prefix: wp.array(dtype=wp.int32), codes: wp.array(dtype=wp.int32), counts: wp.array(dtype=wp.int32),
              qtable: wp.array(dtype=wp.int64), hb: int, bs: int, split: int, height: int, k_slots: int, c0: int,
              xa: int, xb: int, ya: int, yb: int, sign: int, native: int, acc: wp.array(dtype=wp.int64),
              slot: int):
    """Hard votes of image columns xa..xb-1 x rows ya..yb-1 (image columns c0 + x) enter (sign 1) or
    leave (-1): (dS, dQ1, dQ2). Each column is one contiguous run of its vote list. native != 0:
    the same loop in C++ (hard_rect_native), its result through acc[slot .. slot + 2]."""
    ds = int(0)
    dq1 = wp.int64(0)
    dq2 = wp.int64(0)
    if native != 0:
        hard_rect_native(prefix, codes, counts, qtable, hb, bs, split, height, k_slots, c0, xa, xb, ya, yb, sign,
                         acc, slot)
        ds = int(acc[slot])
        dq1 = acc[slot + 1]
        dq2 = acc[slot + 2]
    if ya >= yb or native != 0:  # empty row range (most of a step's rectangles), or done natively
        xb = xa
    for x in range(xa, xb):
        col = c0 + x
        pb = col * (height + 1)
        a = int(prefix[pb + ya])
        e = int(prefix[pb + yb])
        vb = col * height * k_slots
        ds += sign * (e - a)
        for v in range(vb + a * k_slots, vb + e * k_slots):
            b = codes[v]
            ci = hb + b * bs
            old = counts[ci]
            new = old + sign
            counts[ci] = new
            dq = qtable[new] - qtable[old]
            if b < split:
                dq1 += dq
            else:
                dq2 += dq
    return ds, dq1, dq2


@wp.func(inline=True)
def soft_rect(prefix: wp.array(dtype=wp.int32), codes: wp.array(dtype=wp.int32), wq: wp.array(dtype=wp.int64),
              counts: wp.array(dtype=wp.int64), fcache: wp.array(dtype=wp.int64), cached: int, inv_cunit: wp.float64,
              unit: wp.float64, hb: int, bs: int, split: int, height: int, k_slots: int, c0: int, xa: int, xb: int,
              ya: int, yb: int, sign: int, native: int, acc: wp.array(dtype=wp.int64), slot: int):
    """Soft votes of a rectangle enter or leave (as hard_rect): counts +- the fixed-point weight, Q
    from the fixed-point c log c of the new and the old count (cached in fcache, or recomputed:
    half the scratch, for CUDA where memory is the limit). native != 0: soft_rect_native."""
    ds = int(0)
    dq1 = wp.int64(0)
    dq2 = wp.int64(0)
    sgn = wp.int64(sign)
    if native != 0:
        soft_rect_native(prefix, codes, wq, counts, fcache, cached, inv_cunit, unit, hb, bs, split, height, k_slots,
                         c0, xa, xb, ya, yb, sign, acc, slot)
        ds = int(acc[slot])
        dq1 = acc[slot + 1]
        dq2 = acc[slot + 2]
    if ya >= yb or native != 0:  # empty row range (most of a step's rectangles), or done natively
        xb = xa
    for x in range(xa, xb):
        col = c0 + x
        pb = col * (height + 1)
        a = int(prefix[pb + ya])
        e = int(prefix[pb + yb])
        vb = col * height * k_slots
        ds += sign * (e - a)
        for v in range(vb + a * k_slots, vb + e * k_slots):
            m = wq[v]
            if m != wp.int64(0):
                b = codes[v]
                ci = hb + b * bs
                old = counts[ci]
                new = old + sgn * m
                counts[ci] = new
                fn = clogc_fixed(new, inv_cunit, unit)
                fo = wp.int64(0)
                if cached != 0:
                    fo = fcache[ci]
                    fcache[ci] = fn
                else:
                    fo = clogc_fixed(old, inv_cunit, unit)
                if b < split:
                    dq1 += fn - fo
                else:
                    dq2 += fn - fo
    return ds, dq1, dq2


@wp.func(inline=True)
def backward_rect(prefix: wp.array(dtype=wp.int32), codes: wp.array(dtype=wp.int32), wq: wp.array(dtype=wp.int64),
                  state: wp.array(dtype=wp.float64), adj_w: wp.array(dtype=wp.float64), inv_cunit: wp.float64,
                  gp: wp.float64, hb: int, bs: int, height: int, k_slots: int, c0: int, xa: int, xb: int, ya: int,
                  yb: int, sign: int, native: int):
    """Votes of a rectangle enter (sign 1) or leave (-1) in the backward pass (backward_kernel): each
    touched bin's running integral is brought up to date (tsum += lcache * (gp - gplast)) and
    recorded into the vote's cotangent, + at entry and - at exit. Returns dS. native != 0: the
    same loop in C++ (backward_rect_native).

    A bin's state is 4 float64 side by side (one 32-byte memory sector): count (the fixed-point
    integer, exact in float64 below 2^53), lcache = log c + 1 (0 for an empty bin), tsum, gplast.
    """
    ds = int(0)
    if native != 0:
        ds = backward_rect_native(prefix, codes, wq, state, adj_w, inv_cunit, gp, hb, bs, height, k_slots, c0, xa,
                                  xb, ya, yb, sign)
    if ya >= yb or native != 0:  # empty row range (most of a step's rectangles), or done natively
        xb = xa
    for x in range(xa, xb):
        col = c0 + x
        pb = col * (height + 1)
        a = int(prefix[pb + ya])
        e = int(prefix[pb + yb])
        vb = col * height * k_slots
        ds += sign * (e - a)
        for v in range(vb + a * k_slots, vb + e * k_slots):
            b = codes[v]
            ci = 4 * (hb + b * bs)
            tv = state[ci + 2] + state[ci + 1] * (gp - state[ci + 3])
            wp.atomic_add(adj_w, v, wp.float64(sign) * tv)  # atomic: several tasks share a pixel
            state[ci + 2] = tv
            state[ci + 3] = gp
            m = wq[v]
            if m != wp.int64(0):
                cnt = state[ci] + wp.float64(wp.int64(sign) * m)
                state[ci] = cnt
                c = cnt * inv_cunit
                lc = wp.float64(0.0)
                if c > wp.float64(1.0e-9):
                    lc = fast_log(c) + wp.float64(1.0)
                state[ci + 1] = lc
    return ds


@wp.func(inline=True)
def rect_minus(al: int, ar: int, at: int, ab: int, bl: int, br: int, bt: int, bb: int):
    """A - B (set difference) for windows A = [al, ar) x [at, ab), B = [bl, br) x [bt, bb) (columns x rows) as four
    disjoint rectangles: rows [at, m0) and [m1, ab) over A's columns, and rows [m0, m1) over
    columns [al, l1) and [r0, ar). Returns (m0, m1, l1, r0); disjoint windows give all of A."""
    m0 = wp.clamp(bt, at, ab)
    m1 = wp.clamp(bb, m0, ab)
    l1 = wp.clamp(bl, al, ar)
    r0 = wp.clamp(br, l1, ar)
    return m0, m1, l1, r0


@wp.func(inline=True)
def tile_of(task: int, n_rows_out: int, n_cols_out: int, tile_rows: int, tile_cols: int):
    """(image, first and end output row, first and end output column) of a task's tile."""
    n_tr = (n_rows_out + tile_rows - 1) // tile_rows
    n_tc = (n_cols_out + tile_cols - 1) // tile_cols
    n = task // (n_tr * n_tc)
    rest = task - n * n_tr * n_tc
    ty = rest // n_tc
    tx = rest - ty * n_tc
    r0 = ty * tile_rows
    x0 = tx * tile_cols
    return n, r0, wp.min(r0 + tile_rows, n_rows_out), x0, wp.min(x0 + tile_cols, n_cols_out)


@wp.func(inline=True)
def window_at(oy: int, ox: int, stride: int, radius: int, height: int, width: int):
    """Image columns [nl, nr) x rows [nt, nb) of the window of output pixel (oy, ox), clipped."""
    y = oy * stride
    x = ox * stride
    return (wp.max(x - radius, 0), wp.min(x + radius + 1, width), wp.max(y - radius, 0),
            wp.min(y + radius + 1, height))


@wp.func(inline=True)
def snake_col(oy: int, r0: int, j: int, x0: int, x1: int):
    """Output column of step j of output row oy in a tile's snake order (odd rows right to left)."""
    if (oy - r0) % 2 == 1:
        return x1 - 1 - j
    return x0 + j


@wp.func
def column_empty(prefix: wp.array(dtype=wp.int32), height: int, col: int, ya: int, yb: int):
    """Whether image column col (c0 + x) has no vote in rows [ya, yb)."""
    pb = col * (height + 1)
    return prefix[pb + ya] == prefix[pb + yb]


@wp.func
def skip_empty(prefix: wp.array(dtype=wp.int32), height: int, width: int, c0: int, n: int, oy: int, r0: int, j: int,
               x0: int, x1: int, stride: int, radius: int, cl: int, cr: int, yt: int, yb: int, write: int,
               out: wp.array3d(dtype=Any)):
    """The window [cl, cr) x [yt, yb) holds no vote: the next steps of the row whose windows hold none
    either (all their columns empty, found from the prefix counts) get entropy 0 (if write) without
    any update, since the counts stay all zero. Returns the next step and the window's columns after
    the last step taken, so the state is what the steps one by one would have left."""
    right = (oy - r0) % 2 == 0
    step = 1
    q = cr  # the first column with a vote beyond the window, in the direction of travel
    if not right:
        step = -1
        q = cl - 1
    while q >= 0 and q < width:
        if not column_empty(prefix, height, c0 + q, yt, yb):
            break
        q += step
    while j < x1 - x0:
        ox = snake_col(oy, r0, j, x0, x1)
        nl, nr, nt, nb = window_at(oy, ox, stride, radius, height, width)
        if (right and nr > q) or ((not right) and nl <= q):
            break
        if write != 0:
            out[n, oy, ox] = out.dtype(0.0)
        cl = nl
        cr = nr
        j += 1
    return j, cl, cr


@wp.func(inline=True)
def entropy_value(total: int, logs: wp.array(dtype=wp.float64), q1: wp.float64, q2: wp.float64, marginal: int,
                  log_base: wp.float64):
    """Sum over the one (joint) or two (marginal) histograms of max(log S - Q / S, 0) / log(base);
    logs[S] = log S (logs_kernel)."""
    zero = wp.float64(0.0)
    if total <= 0:
        return zero
    s = wp.float64(total)
    ls = logs[total]
    h = wp.max(ls - q1 / s, zero) / log_base
    if marginal != 0:
        h = h + wp.max(ls - q2 / s, zero) / log_base
    return h


@wp.kernel
def logs_kernel(logs: wp.array(dtype=wp.float64)):
    """logs[s] = log s, the log S of entropy_value, once per launch instead of once per output pixel."""
    s = wp.tid()
    logs[s] = wp.float64(0.0)
    if s > 0:
        logs[s] = wp.log(wp.float64(s))


@wp.kernel
def qtable_kernel(unit: wp.float64, qtable: wp.array(dtype=wp.int64)):
    """qtable[c] = round(c log c * unit): the fixed-point c log c of a hard count c."""
    c = wp.tid()
    if c < 2:
        qtable[c] = wp.int64(0)
    else:
        x = wp.float64(c)
        qtable[c] = wp.int64(wp.round(x * wp.log(x) * unit))


def q_unit(window):
    """Fixed-point unit 2^k of Q: the largest with S log S * 2^k < 2^62 for S <= window^2,
    so the int64 sums never overflow and c log c keeps float64's 53 bits."""
    s = float(window * window)
    return 2.0 ** math.floor(62 - math.log2(max(s * math.log(s), 1.0)))


# Sliding kernels. Thread t of T = threads runs the tasks task0 + t, task0 + t + T, ... below task1;
# a task is a tile of tile_rows x tile_cols output pixels of one image, visited in snake order (rows
# alternately left to right and right to left), so each step moves the window by `stride` columns,
# or at a row's end by `stride` rows, and a window is built from scratch once per tile. A step
# removes old - new and adds new - old (rect_minus): work per output pixel O(stride * K * voting
# pixels of one window column), holes free. Thread t's scratch element of bin b: t * t_stride +
# b * b_stride (Window); the scratch is all zero again when a task ends.


@wp.kernel
def hard_kernel(h: Window, radius: int, stride: int, marginal: int, tile_rows: int, tile_cols: int, task0: int,
                task1: int, threads: int, log_base: wp.float64, out: wp.array3d(dtype=Any)):
    """Windowed entropy of hard votes: int32 counts, Q an int64 sum of fixed-point c log c (qtable)."""
    t = wp.tid()
    prefix, codes, counts, qtable, logs = h.prefix, h.codes, h.counts32, h.qtable, h.logs
    height, width, k_slots, split = h.height, h.width, h.k_slots, h.split
    hb = t * h.t_stride
    bs = h.b_stride
    unit = h.unit
    native = h.native
    slot = 3 * t  # this thread's (dS, dQ1, dQ2) of the native loops in h.acc
    task = task0 + t
    while task < task1:
        n, r0, r1, x0, x1 = tile_of(task, out.shape[1], out.shape[2], tile_rows, tile_cols)
        c0 = n * width
        cl = int(0)  # the window holds image columns [cl, cr) x rows [yt, yb)
        cr = int(0)
        yt = int(0)
        yb = int(0)
        total = int(0)
        q1 = wp.int64(0)
        q2 = wp.int64(0)
        for oy in range(r0, r1):
            j = int(0)
            while j < x1 - x0:
                ox = snake_col(oy, r0, j, x0, x1)
                nl, nr, nt, nb = window_at(oy, ox, stride, radius, height, width)
                if nt == yt and nb == yb and nl < cr and nr > cl:  # a step along the row: columns only
                    ra, rb, aa, ab = cl, nl, cr, nr
                    if nl < cl or nr < cr:  # leftwards (at the left border only nr moves)
                        ra, rb, aa, ab = nr, cr, nl, cl
                    ds, d1, d2 = hard_rect(prefix, codes, counts, qtable, hb, bs, split, height, k_slots, c0, ra, rb,
                                           yt, yb, -1, native, h.acc, slot)
                    total += ds
                    q1 += d1
                    q2 += d2
                    ds, d1, d2 = hard_rect(prefix, codes, counts, qtable, hb, bs, split, height, k_slots, c0, aa, ab,
                                           yt, yb, 1, native, h.acc, slot)
                    total += ds
                    q1 += d1
                    q2 += d2
                else:
                    m0, m1, l1, r0_ = rect_minus(cl, cr, yt, yb, nl, nr, nt, nb)
                    for i in range(4):
                        xa, xb, ya, yb_ = cl, cr, yt, m0
                        if i == 1:
                            ya, yb_ = m1, yb
                        elif i == 2:
                            xa, xb, ya, yb_ = cl, l1, m0, m1
                        elif i == 3:
                            xa, xb, ya, yb_ = r0_, cr, m0, m1
                        ds, d1, d2 = hard_rect(prefix, codes, counts, qtable, hb, bs, split, height, k_slots, c0, xa,
                                               xb,
                                               ya, yb_, -1, native, h.acc, slot)
                        total += ds
                        q1 += d1
                        q2 += d2
                    m0, m1, l1, r0_ = rect_minus(nl, nr, nt, nb, cl, cr, yt, yb)
                    for i in range(4):
                        xa, xb, ya, yb_ = nl, nr, nt, m0
                        if i == 1:
                            ya, yb_ = m1, nb
                        elif i == 2:
                            xa, xb, ya, yb_ = nl, l1, m0, m1
                        elif i == 3:
                            xa, xb, ya, yb_ = r0_, nr, m0, m1
                        ds, d1, d2 = hard_rect(prefix, codes, counts, qtable, hb, bs, split, height, k_slots, c0, xa,
                                               xb,
                                               ya, yb_, 1, native, h.acc, slot)
                        total += ds
                        q1 += d1
                        q2 += d2
                cl, cr, yt, yb = nl, nr, nt, nb
                hv = entropy_value(total, logs, wp.float64(q1) / unit, wp.float64(q2) / unit, marginal, log_base)
                out[n, oy, ox] = out.dtype(hv)
                j += 1
                if total == 0:  # holes and masked areas: jump over the steps whose windows stay empty
                    j, cl, cr = skip_empty(prefix, height, width, c0, n, oy, r0, j, x0, x1, stride, radius, cl, cr,
                                           yt, yb, 1, out)
        hard_rect(prefix, codes, counts, qtable, hb, bs, split, height, k_slots, c0, cl, cr, yt, yb, -1, native, h.acc,
                  slot)
        task += threads


@wp.kernel
def soft_kernel(h: Window, radius: int, stride: int, marginal: int, tile_rows: int, tile_cols: int, task0: int,
                task1: int, threads: int, log_base: wp.float64, out: wp.array3d(dtype=Any)):
    """Windowed entropy of soft votes: int64 fixed-point counts (multiples of 1 / count_unit) and Q
    an int64 sum of fixed-point c log c, so the window's state after any sequence of updates is
    exact: nothing accumulates along the path, and the map does not depend on the update order or
    the thread layout."""
    t = wp.tid()
    prefix, codes, wq, counts, fcache, logs = h.prefix, h.codes, h.wq, h.counts, h.fcache, h.logs
    height, width, k_slots, split, cached = h.height, h.width, h.k_slots, h.split, h.cached
    hb = t * h.t_stride
    bs = h.b_stride
    unit = h.unit
    inv_cunit = h.inv_cunit
    native = h.native
    slot = 3 * t  # this thread's (dS, dQ1, dQ2) of the native loops in h.acc
    task = task0 + t
    while task < task1:
        n, r0, r1, x0, x1 = tile_of(task, out.shape[1], out.shape[2], tile_rows, tile_cols)
        c0 = n * width
        cl = int(0)
        cr = int(0)
        yt = int(0)
        yb = int(0)
        total = int(0)
        q1 = wp.int64(0)
        q2 = wp.int64(0)
        for oy in range(r0, r1):
            j = int(0)
            while j < x1 - x0:
                ox = snake_col(oy, r0, j, x0, x1)
                nl, nr, nt, nb = window_at(oy, ox, stride, radius, height, width)
                if nt == yt and nb == yb and nl < cr and nr > cl:  # a step along the row: columns only
                    ra, rb, aa, ab = cl, nl, cr, nr
                    if nl < cl or nr < cr:  # leftwards (at the left border only nr moves)
                        ra, rb, aa, ab = nr, cr, nl, cl
                    ds, d1, d2 = soft_rect(prefix, codes, wq, counts, fcache, cached, inv_cunit, unit, hb, bs, split,
                                           height, k_slots, c0, ra, rb, yt, yb, -1, native, h.acc, slot)
                    total += ds
                    q1 += d1
                    q2 += d2
                    ds, d1, d2 = soft_rect(prefix, codes, wq, counts, fcache, cached, inv_cunit, unit, hb, bs, split,
                                           height, k_slots, c0, aa, ab, yt, yb, 1, native, h.acc, slot)
                    total += ds
                    q1 += d1
                    q2 += d2
                else:
                    m0, m1, l1, r0_ = rect_minus(cl, cr, yt, yb, nl, nr, nt, nb)
                    for i in range(4):
                        xa, xb, ya, yb_ = cl, cr, yt, m0
                        if i == 1:
                            ya, yb_ = m1, yb
                        elif i == 2:
                            xa, xb, ya, yb_ = cl, l1, m0, m1
                        elif i == 3:
                            xa, xb, ya, yb_ = r0_, cr, m0, m1
                        ds, d1, d2 = soft_rect(prefix, codes, wq, counts, fcache, cached, inv_cunit, unit, hb, bs,
                                               split,
                                               height, k_slots, c0, xa, xb, ya, yb_, -1, native, h.acc, slot)
                        total += ds
                        q1 += d1
                        q2 += d2
                    m0, m1, l1, r0_ = rect_minus(nl, nr, nt, nb, cl, cr, yt, yb)
                    for i in range(4):
                        xa, xb, ya, yb_ = nl, nr, nt, m0
                        if i == 1:
                            ya, yb_ = m1, nb
                        elif i == 2:
                            xa, xb, ya, yb_ = nl, l1, m0, m1
                        elif i == 3:
                            xa, xb, ya, yb_ = r0_, nr, m0, m1
                        ds, d1, d2 = soft_rect(prefix, codes, wq, counts, fcache, cached, inv_cunit, unit, hb, bs,
                                               split,
                                               height, k_slots, c0, xa, xb, ya, yb_, 1, native, h.acc, slot)
                        total += ds
                        q1 += d1
                        q2 += d2
                cl, cr, yt, yb = nl, nr, nt, nb
                hv = entropy_value(total, logs, wp.float64(q1) / unit, wp.float64(q2) / unit, marginal, log_base)
                out[n, oy, ox] = out.dtype(hv)
                j += 1
                if total == 0:  # holes and masked areas: jump over the steps whose windows stay empty
                    j, cl, cr = skip_empty(prefix, height, width, c0, n, oy, r0, j, x0, x1, stride, radius, cl, cr,
                                           yt, yb, 1, out)
        soft_rect(prefix, codes, wq, counts, fcache, cached, inv_cunit, unit, hb, bs, split, height, k_slots, c0, cl,
                  cr, yt, yb, -1, native, h.acc, slot)
        task += threads


@wp.kernel
def backward_kernel(h: Window, radius: int, stride: int, tile_rows: int, tile_cols: int, task0: int, task1: int,
                    threads: int, log_base: wp.float64, grad: wp.array3d(dtype=Any)):
    """Cotangent of every vote weight (h.adj_w), by the forward's sliding pass run again.

    With S(x) independent of the angles, dH(x)/dc_b(x) = -(log c_b(x) + 1) / (S(x) log base), so a
    vote (p, b) of weight w gets sum over the windows x holding p of -g(x)(log c_b(x) + 1)/(S log
    base) (g = the output's cotangent; c_b(x) = 0 bins contribute 0, as the JAX backend's double
    where; the max(H, 0) clamp is taken as the identity). Along the tile's path of windows, with
    g'(x) = g(x) / (S(x) log base) and its running sum Gp, that sum is a sum of differences of a
    per-bin running integral T_b = sum g'(x) (log c_b(x) + 1) at the vote's entries and exits
    (recorded + at entry, - at exit; a vote may leave and re-enter along the snake). Between two
    updates of bin b its count is constant, so T_b is kept lazily: tsum at the bin's last update and
    Gp then (gplast), and T_b now = tsum + (log c_b + 1)(Gp - gplast). Only differences of T_b
    within a task matter: a bin is empty (lcache 0) between tasks, so what tsum holds from earlier
    tasks is a constant offset (its size, ~ the thread's windows times |g| / S, costs ~1e-12 of
    relative precision at most). Work as the forward's. Tiles
    share pixels, so adj_w is accumulated atomically (serial on CPU, and so deterministic there; on
    CUDA the float64 sums may differ in the last bits run to run).
    """
    t = wp.tid()
    prefix, codes, wq, state, adj_w = h.prefix, h.codes, h.wq, h.bstate, h.adj_w
    height, width, k_slots = h.height, h.width, h.k_slots
    hb = t * h.t_stride
    bs = h.b_stride
    inv_cunit = h.inv_cunit
    native = h.native
    task = task0 + t
    while task < task1:
        n, r0, r1, x0, x1 = tile_of(task, grad.shape[1], grad.shape[2], tile_rows, tile_cols)
        c0 = n * width
        cl = int(0)
        cr = int(0)
        yt = int(0)
        yb = int(0)
        total = int(0)
        gp = wp.float64(0.0)
        for oy in range(r0, r1):
            j = int(0)
            while j < x1 - x0:
                ox = snake_col(oy, r0, j, x0, x1)
                nl, nr, nt, nb = window_at(oy, ox, stride, radius, height, width)
                if nt == yt and nb == yb and nl < cr and nr > cl:  # a step along the row: columns only
                    ra, rb, aa, ab = cl, nl, cr, nr
                    if nl < cl or nr < cr:  # leftwards (at the left border only nr moves)
                        ra, rb, aa, ab = nr, cr, nl, cl
                    total += backward_rect(prefix, codes, wq, state, adj_w, inv_cunit, gp, hb, bs, height, k_slots,
                                           c0, ra, rb, yt, yb, -1, native)
                    total += backward_rect(prefix, codes, wq, state, adj_w, inv_cunit, gp, hb, bs, height, k_slots,
                                           c0, aa, ab, yt, yb, 1, native)
                else:
                    m0, m1, l1, r0_ = rect_minus(cl, cr, yt, yb, nl, nr, nt, nb)
                    for i in range(4):
                        xa, xb, ya, yb_ = cl, cr, yt, m0
                        if i == 1:
                            ya, yb_ = m1, yb
                        elif i == 2:
                            xa, xb, ya, yb_ = cl, l1, m0, m1
                        elif i == 3:
                            xa, xb, ya, yb_ = r0_, cr, m0, m1
                        total += backward_rect(prefix, codes, wq, state, adj_w, inv_cunit,
                                               gp, hb, bs, height, k_slots, c0, xa, xb, ya, yb_, -1, native)
                    m0, m1, l1, r0_ = rect_minus(nl, nr, nt, nb, cl, cr, yt, yb)
                    for i in range(4):
                        xa, xb, ya, yb_ = nl, nr, nt, m0
                        if i == 1:
                            ya, yb_ = m1, nb
                        elif i == 2:
                            xa, xb, ya, yb_ = nl, l1, m0, m1
                        elif i == 3:
                            xa, xb, ya, yb_ = r0_, nr, m0, m1
                        total += backward_rect(prefix, codes, wq, state, adj_w, inv_cunit,
                                               gp, hb, bs, height, k_slots, c0, xa, xb, ya, yb_, 1, native)
                cl, cr, yt, yb = nl, nr, nt, nb
                if total > 0:
                    gp = gp + wp.float64(grad[n, oy, ox]) / (wp.float64(total) * log_base)
                j += 1
                if total == 0:  # as the forward: empty windows add nothing to gp
                    j, cl, cr = skip_empty(prefix, height, width, c0, n, oy, r0, j, x0, x1, stride, radius, cl, cr,
                                           yt, yb, 0, grad)
        backward_rect(prefix, codes, wq, state, adj_w, inv_cunit, gp, hb, bs,
                      height, k_slots, c0, cl, cr, yt, yb, -1, native)
        task += threads


@wp.kernel
def soft_chain_kernel(inc: wp.array3d(dtype=Any), az: wp.array3d(dtype=Any), ok: wp.array3d(dtype=wp.uint8),
                      bn: Any, n_phi: int, n_theta: int, joint: int, has_cap: int, du_dinc: wp.float64,
                      dv_daz: wp.float64, dcw_dinc: wp.float64, k_slots: int, prefix: wp.array(dtype=wp.int32),
                      adj_w: wp.array(dtype=wp.float64), adj_inc: wp.array3d(dtype=Any),
                      adj_az: wp.array3d(dtype=Any)):
    """One thread per pixel: adj_angle = sum over its K slots of adj_w * d weight / d angle."""
    n, r, c = wp.tid()
    i = inc[n, r, c]
    a = az[n, r, c]
    if not votes(inc, az, ok, n, r, c):
        adj_inc[n, r, c] = type(i)(0.0)
        adj_az[n, r, c] = type(i)(0.0)
        return
    height = inc.shape[1]
    col = n * inc.shape[2] + c
    v = col * height * k_slots + int(prefix[col * (height + 1) + r]) * k_slots
    i0, i1, f, phi_free, j0, j1, g, cw, cap_free = ang.soft_coordinates(i, a, bn, n_phi, n_theta, has_cap)
    gi = wp.float64(0.0)
    ga = wp.float64(0.0)
    for k in range(k_slots):
        di, da = ang.soft_slot_derivatives(k, joint, wp.float64(f), phi_free, wp.float64(g), wp.float64(cw),
                                           cap_free, du_dinc, dv_daz, dcw_dinc)
        gi += adj_w[v + k] * di
        ga += adj_w[v + k] * da
    adj_inc[n, r, c] = type(i)(gi)
    adj_az[n, r, c] = type(i)(ga)


# --------------------------------------------------------------------------- block-shared (CUDA)
#
# The sliding kernels above give every thread a histogram of its own in global memory: on CUDA each
# update is a scattered read-modify-write of device memory, a warp's 32 threads walk 32 different
# tiles, and the scratch (1.6 GB at batch 32) is far beyond the L2 cache. The block kernels below
# give a histogram to a whole thread block instead, in shared memory. A task is one output row of
# one image: the block loads the vote ranges of every image column for the row's window rows
# (prefix counts, into shared memory), then slides its window along the row; at each step its
# threads share the votes leaving and entering (one contiguous run of the column vote lists per
# image column, dealt round-robin so every thread gets its turn).
#
# Forward (block_forward_kernel): each update is an atomic add on the shared count that returns
# the old count, so f(new) - f(old) (f the fixed-point c log c, as the thread kernels) is known at
# once. A step's differences telescope per bin whatever order the atomics take, so its dQ is exact;
# a warp reduction and one shared accumulator give it to thread 0, which stores the window's (S,
# Q) after one __syncthreads (the accumulators rotate through three slots, so one barrier a step
# suffices; steps with no vote leaving or entering take none); sums_map_kernel turns the sums into
# the map with the thread kernels' entropy_value. Hard and soft, joint and marginal, any stride; the
# map is bit-identical to the thread kernels' (both exact).
#
# Backward (block_backward_kernel): the lazy per-bin integral of backward_kernel (T_b = tsum +
# (log c_b + 1)(Gp - gplast)), shared by the block: a step runs in micro-steps of up to
# BLOCK_DIM * BLOCK_HOLD vote slots, each in two phases split by a barrier: (A) every slot reads its
# bin's state (nothing is written), brings T_b up to date and records it (+ at entry, - at exit)
# into the vote's cotangent; (B) every slot writes the bin's new tsum and gplast (all slots of a bin
# computed the same values from the same state) and adds its weight to the count. The counts (8
# bytes), tsum and gplast (8 each) of 64 x 64 bins need 98 kB, over a block's 48 kB of static
# shared memory, so a task is one output row and one chunk of BLOCK_BACKWARD_BINS bins (slots of
# other bins are skipped): 3 tasks a row at 64 x 64. Gradients equal the thread kernels' to
# rounding (float64 sums in another order).
#
# On the CPU the same C++ runs one block at a time with its threads one after another (a test of
# the logic, not a fast path: BLOCK_FORWARD and BLOCK_BACKWARD pick where they run).
#
# Measured on an H200 (benchmarks/results/gpu-20261221c/, batch 32 of 480 x 640, w33, 64 x 64 soft,
# masked sample scene): thread kernels 2.79 ms a frame; first block forward 0.96; with the column
# ranges in shared memory and the sums stored for sums_map_kernel 0.69; with the jump over empty
# steps 0.50 (value_and_grad 7.7 -> 1.3 ms). Tried and not kept: warp-aggregated updates
# (__match_any_sync, one atomic and one log a bin and warp) made it 1.00 ms and value_and_grad 2.37
# (e2b56a1-aggregated/: 45 -> 61 registers, 4 blocks a multiprocessor instead of 5, and the match
# itself is slow).
BLOCK_DIM = 256  # threads of a block: the module's block_dim, so no second compilation
BLOCK_BINS = 4104  # int64 counts of the forward's shared histogram (32.8 kB; 64 x 64 + 1 bins)
BLOCK_BACKWARD_BINS = 1400  # bins of a backward task's shared state (33.6 kB)
BLOCK_BACKWARD_CHUNK = BLOCK_BACKWARD_BINS  # bins a backward task takes (<= BLOCK_BACKWARD_BINS; tests cut finer)
BLOCK_MAX_COLS = 1280  # image columns whose vote ranges a block keeps (two uint16 each, 5 kB)
BLOCK_HOLD = 2  # vote slots a thread holds through a backward micro-step (registers)
# Where the passes run the block kernels: "cuda" (default), "all" (CPU too: tests) or "none".
BLOCK_FORWARD = os.environ.get("WRINKLE_JAX_BLOCK_FORWARD", "cuda")
BLOCK_BACKWARD = os.environ.get("WRINKLE_JAX_BLOCK_BACKWARD", "cuda")

# Shared prologue: the task's block lanes, its window rows, and the vote range of every image column
# over them (colr[2 x], colr[2 x + 1]), loaded by the block's threads. `cuda_extra` declares the kernel's
# own shared arrays, `cpu_extra` points them into the CPU scratch.
_BLOCK_PROLOGUE = """
#if defined(__CUDA_ARCH__)
    __shared__ unsigned short colr[{cols2}];
    const int lane0 = tid % bd;
    const int lane1 = lane0 + 1;
    const int task = tid / bd;
{cuda_extra}
#else
    unsigned short* colr = (unsigned short*)colscr.data;
    const int lane0 = 0;
    const int lane1 = bd;
    const int task = tid;
{cpu_extra}
#endif
    const int* pf = prefix.data;
    const int* cp = codes.data;
    const long long* wv = wq.data;
    const int row = task / n_chunks;
    const int chunk = task - row * n_chunks;
    const int n = row / n_rows_out;
    const int oy = row - n * n_rows_out;
    const int y = oy * stride;
    const int nt = y - radius > 0 ? y - radius : 0;
    const int nb = y + radius + 1 < height ? y + radius + 1 : height;
    const int c0 = n * width;
    for (int lane = lane0; lane < lane1; ++lane)
        for (int x = lane; x < width; x += bd) {{
            colr[2 * x] = (unsigned short)pf[(c0 + x) * (height + 1) + nt];
            colr[2 * x + 1] = (unsigned short)pf[(c0 + x) * (height + 1) + nb];
        }}
"""

_SYNC = """
#if defined(__CUDA_ARCH__)
    __syncthreads();
#endif
"""

# One run of vote slots (image column xc's votes in the window rows) dealt round-robin over the
# block's lanes: BODY runs for slot v of this lane; `off` is the lane the run's first slot goes to.
_DEAL = """
                const int a = colr[2 * xc];
                const int e = colr[2 * xc + 1];
                if (e == a) continue;
                const int s0 = (c0 + xc) * height * k_slots + a * k_slots;
                const int len = (e - a) * k_slots;
                for (int lane = lane0; lane < lane1; ++lane) {{
                    int i = lane - off;
                    if (i < 0) i += bd;
                    for (; i < len; i += bd) {{
                        const int v = s0 + i;
{body}
                    }}
                }}
                off = (off + len) % bd;
"""

# At a step whose window holds no vote (total == 0): jump to the first step whose window reaches an
# image column with votes (found from the column ranges); the window before it is empty, so the new
# one enters whole. `on_skip` runs first (the forward stores S = Q = 0 for the steps jumped over).
_SKIP_EMPTY = """        if (total == 0) {
            // the window holds no vote: jump to the first step whose window reaches a column with
            // votes (found from the column ranges); the steps jumped over keep S = Q = 0
            int q = cr > nl ? cr : nl;
            while (q < width && colr[2 * q + 1] == colr[2 * q]) ++q;
            int ox1 = n_cols_out;
            if (q < width) ox1 = q - radius <= 0 ? 0 : (q - radius + stride - 1) / stride;
            if (ox1 > n_cols_out) ox1 = n_cols_out;
            if (ox1 > ox) {
@ON_SKIP@                ox = ox1;
                if (ox >= n_cols_out) break;
                x = ox * stride;
                nl = x - radius > 0 ? x - radius : 0;
                nr = x + radius + 1 < width ? x + radius + 1 : width;
                cl = 0;  // the window before is empty: the new one enters whole
                cr = 0;
            }
        }
"""


def _skip_empty(on_skip):
    return _SKIP_EMPTY.replace("@ON_SKIP@", on_skip)


_FORWARD_SKIPPED = """                for (int lane = lane0; lane < lane1; ++lane)
                    for (int i = ox + lane; i < ox1; i += bd) {
                        sums.data[obase + i] = 0;
                        qs1.data[obase + i] = 0;
                        if (marginal) qs2.data[obase + i] = 0;
                    }
"""

_BLOCK_FORWARD_NATIVE = _FAST_LOG + _BLOCK_PROLOGUE.format(
    cols2=2 * BLOCK_MAX_COLS,
    cuda_extra=f"""    __shared__ long long hist[{BLOCK_BINS}];
    __shared__ long long accs[6];""",
    cpu_extra="""    long long* hist = scratch.data;  // one block at a time: Warp's CPU launches are serial
    long long accs[6];""") + """
    int* h32 = (int*)hist;
    const long long* qt = qtable.data;
    const int n_words = soft ? n_codes : (n_codes + 1) / 2;
    for (int lane = lane0; lane < lane1; ++lane)
        for (int i = lane; i < n_words; i += bd) hist[i] = 0;
    if (lane0 == 0)
        for (int i = 0; i < 6; ++i) accs[i] = 0;
""" + _SYNC + """
    int phase = 0;
    int total = 0;
    long long q1 = 0, q2 = 0;
    int cl = 0, cr = 0;
    const size_t obase = (size_t)row * n_cols_out;
    for (int ox = 0; ox < n_cols_out; ++ox) {
        int x = ox * stride;
        int nl = x - radius > 0 ? x - radius : 0;
        int nr = x + radius + 1 < width ? x + radius + 1 : width;
""" + _skip_empty(_FORWARD_SKIPPED) + """        long long d1 = 0, d2 = 0;
        int ds = 0;
        int touched = 0;  // vote slots leaving or entering: the same in every thread of the block
        int off = 0;
        for (int pass = 0; pass < 2; ++pass) {
            const int xa = pass ? (cr > nl ? cr : nl) : cl;
            const int xb = pass ? nr : (nl < cr ? nl : cr);
            const int sg = pass ? 1 : -1;
            for (int xc = xa; xc < xb; ++xc) {
                ds += sg * (colr[2 * xc + 1] - colr[2 * xc]);
                touched += (colr[2 * xc + 1] - colr[2 * xc]) * k_slots;
""" + _DEAL.format(body="""
                        const int b = cp[v];
                        long long df = 0;
                        if (soft) {
                            const long long m = sg * wv[v];
                            if (m == 0) continue;
#if defined(__CUDA_ARCH__)
                            const long long old = (long long)atomicAdd((unsigned long long*)(hist + b),
                                                                       (unsigned long long)m);
#else
                            const long long old = hist[b];
                            hist[b] = old + m;
#endif
                            const long long nw = old + m;
                            const double cn = double(nw) * inv_cunit;
                            const double co = double(old) * inv_cunit;
                            const long long fn = cn > 1.0e-9 ? (long long)(cn * flog(cn) * unit) : 0;
                            const long long fo = co > 1.0e-9 ? (long long)(co * flog(co) * unit) : 0;
                            df = fn - fo;
                        } else {
#if defined(__CUDA_ARCH__)
                            const int old = atomicAdd(h32 + b, sg);
#else
                            const int old = h32[b];
                            h32[b] = old + sg;
#endif
                            df = qt[old + sg] - qt[old];
                        }
                        if (b < split) d1 += df; else d2 += df;""") + """
            }
        }
        cl = nl;
        cr = nr;
        total += ds;
        if (touched > 0) {
#if defined(__CUDA_ARCH__)
            for (int o = 16; o > 0; o >>= 1) {
                d1 += __shfl_down_sync(0xffffffffu, d1, o);
                d2 += __shfl_down_sync(0xffffffffu, d2, o);
            }
            if ((lane0 & 31) == 0) {
                if (d1 != 0) atomicAdd((unsigned long long*)(accs + 2 * phase), (unsigned long long)d1);
                if (d2 != 0) atomicAdd((unsigned long long*)(accs + 2 * phase + 1), (unsigned long long)d2);
            }
            __syncthreads();
            if (lane0 == 0) {
                q1 += accs[2 * phase];
                q2 += accs[2 * phase + 1];
                const int z = (phase + 2) % 3;  // read a step ago; written again only after the next barrier
                accs[2 * z] = 0;
                accs[2 * z + 1] = 0;
            }
            phase = (phase + 1) % 3;
#else
            q1 += d1;
            q2 += d2;
#endif
        }
        if (lane0 == 0) {
            sums.data[obase + ox] = total;
            qs1.data[obase + ox] = q1;
            if (marginal) qs2.data[obase + ox] = q2;
        }
    }
""" + _SYNC

_BLOCK_BACKWARD_NATIVE = _FAST_LOG + _BLOCK_PROLOGUE.format(
    cols2=2 * BLOCK_MAX_COLS,
    cuda_extra=f"""    __shared__ long long cnt[{BLOCK_BACKWARD_BINS}];
    __shared__ double isum[{BLOCK_BACKWARD_BINS}];
    __shared__ double glast[{BLOCK_BACKWARD_BINS}];
    int h_lb[{BLOCK_HOLD}];
    double h_ib[{BLOCK_HOLD}];
    long long h_m[{BLOCK_HOLD}];
#define HIX(k) (k)""",
    cpu_extra=f"""    long long* cnt = scratch.data;
    double* isum = dscratch.data;
    double* glast = dscratch.data + {BLOCK_BACKWARD_BINS};
    int* h_lb = hold_i.data;  // the lanes' held slots, lane-major
    double* h_ib = hold_d.data;
    long long* h_m = hold_l.data;
#define HIX(k) (lane * {BLOCK_HOLD} + (k))""") + f"""
    const int R = {BLOCK_HOLD};
""" + """
    const int b0 = chunk * chunk_bins;
    const int nbc = n_codes - b0 < chunk_bins ? n_codes - b0 : chunk_bins;
    double* aw = adj_w.data;
    for (int lane = lane0; lane < lane1; ++lane)
        for (int i = lane; i < nbc; i += bd) {
            cnt[i] = 0;
            isum[i] = 0.0;
            glast[i] = 0.0;
        }
""" + _SYNC + """
    int total = 0;
    double gp = 0.0;
    int cl = 0, cr = 0;
    const size_t obase = (size_t)row * n_cols_out;
    bool fresh = true;  // nothing has entered yet: every T_b is 0 and gp = 0
    for (int ox = 0; ox < n_cols_out; ++ox) {
        int x = ox * stride;
        int nl = x - radius > 0 ? x - radius : 0;
        int nr = x + radius + 1 < width ? x + radius + 1 : width;
""" + _skip_empty("") + """        const double gval = gradd.data[obase + ox];
        const int lx1 = nl < cr ? nl : cr;  // leaving: [cl, lx1); entering: [ex0, nr)
        const int ex0 = cr > nl ? cr : nl;
        int ds = 0;
        int touched = 0;  // vote slots leaving or entering: the same in every thread of the block
        for (int xc = cl; xc < lx1; ++xc) {
            const int d = colr[2 * xc + 1] - colr[2 * xc];
            ds -= d;
            touched += d * k_slots;
        }
        for (int xc = ex0; xc < nr; ++xc) {
            const int d = colr[2 * xc + 1] - colr[2 * xc];
            ds += d;
            touched += d * k_slots;
        }
        if (touched > 0 && fresh) {
            // the first votes of the row, into an empty state at gp = 0: every T_b is 0, so they
            // record nothing on entry; only the counts change
            int off = 0;
            for (int xc = ex0; xc < nr; ++xc) {
""" + _DEAL.format(body="""
                        const int lb = cp[v] - b0;
                        const long long m = wv[v];
                        if (lb < 0 || lb >= nbc || m == 0) continue;
#if defined(__CUDA_ARCH__)
                        atomicAdd((unsigned long long*)(cnt + lb), (unsigned long long)m);
#else
                        cnt[lb] += m;
#endif""") + """
            }
""" + _SYNC + """
            fresh = false;
        } else if (touched > 0) {
            for (int f0 = 0; f0 < touched; f0 += bd * R) {
                // phase A: read the state, record T_b into the cotangents, hold (bin, T_b, weight)
                for (int lane = lane0; lane < lane1; ++lane) {
                    for (int k = 0; k < R; ++k) {
                        h_lb[HIX(k)] = -1;
                        int f = f0 + lane + k * bd;  // this slot's place in the step's runs
                        if (f >= touched) continue;
                        int v = -1;
                        double sg = -1.0;
                        for (int xc = cl; xc < lx1 && v < 0; ++xc) {
                            const int len = (colr[2 * xc + 1] - colr[2 * xc]) * k_slots;
                            if (f < len) v = (c0 + xc) * height * k_slots + colr[2 * xc] * k_slots + f;
                            else f -= len;
                        }
                        for (int xc = ex0; xc < nr && v < 0; ++xc) {
                            const int len = (colr[2 * xc + 1] - colr[2 * xc]) * k_slots;
                            sg = 1.0;
                            if (f < len) v = (c0 + xc) * height * k_slots + colr[2 * xc] * k_slots + f;
                            else f -= len;
                        }
                        const int lb = cp[v] - b0;
                        if (lb < 0 || lb >= nbc) continue;
                        const double c = double(cnt[lb]) * inv_cunit;
                        const double lc = c > 1.0e-9 ? flog(c) + 1.0 : 0.0;
                        const double tv = isum[lb] + lc * (gp - glast[lb]);
#if defined(__CUDA_ARCH__)
                        atomicAdd(aw + v, sg * tv);
#else
                        aw[v] += sg * tv;
#endif
                        h_lb[HIX(k)] = lb;
                        h_ib[HIX(k)] = tv;
                        h_m[HIX(k)] = (sg > 0.0 ? 1 : -1) * wv[v];
                    }
                }
""" + _SYNC + """
                // phase B: the bins' new state (equal values from every slot of a bin) and counts
                for (int lane = lane0; lane < lane1; ++lane) {
                    for (int k = 0; k < R; ++k) {
                        const int lb = h_lb[HIX(k)];
                        if (lb < 0) continue;
                        isum[lb] = h_ib[HIX(k)];
                        glast[lb] = gp;
                        const long long m = h_m[HIX(k)];
                        if (m != 0) {
#if defined(__CUDA_ARCH__)
                            atomicAdd((unsigned long long*)(cnt + lb), (unsigned long long)m);
#else
                            cnt[lb] += m;
#endif
                        }
                    }
                }
""" + _SYNC + """
            }
        }
        cl = nl;
        cr = nr;
        total += ds;
        if (total > 0) gp = gp + gval / (double(total) * log_base);
    }
    // the last window's votes leave: - T_b at exit (reads only)
    {
        int off = 0;
        for (int xc = cl; xc < cr; ++xc) {
""" + _DEAL.format(body="""
                        const int lb = cp[v] - b0;
                        if (lb < 0 || lb >= nbc) continue;
                        const double c = double(cnt[lb]) * inv_cunit;
                        const double lc = c > 1.0e-9 ? flog(c) + 1.0 : 0.0;
                        const double tv = isum[lb] + lc * (gp - glast[lb]);
#if defined(__CUDA_ARCH__)
                        atomicAdd(aw + v, -tv);
#else
                        aw[v] -= tv;
#endif""") + """
        }
    }
#undef HIX
""" + _SYNC


@wp.func_native(_BLOCK_FORWARD_NATIVE)
def block_forward_native(prefix: wp.array(dtype=wp.int32), codes: wp.array(dtype=wp.int32),
                         wq: wp.array(dtype=wp.int64), qtable: wp.array(dtype=wp.int64),
                         scratch: wp.array(dtype=wp.int64), colscr: wp.array(dtype=wp.int32),
                         sums: wp.array(dtype=wp.int32), qs1: wp.array(dtype=wp.int64), qs2: wp.array(dtype=wp.int64),
                         tid: int, bd: int, n_chunks: int, soft: int, marginal: int, split: int, n_codes: int,
                         height: int, width: int, k_slots: int, radius: int, stride: int, n_rows_out: int,
                         n_cols_out: int, inv_cunit: wp.float64, unit: wp.float64): ...


@wp.func_native(_BLOCK_BACKWARD_NATIVE)
def block_backward_native(prefix: wp.array(dtype=wp.int32), codes: wp.array(dtype=wp.int32),
                          wq: wp.array(dtype=wp.int64), gradd: wp.array(dtype=wp.float64),
                          adj_w: wp.array(dtype=wp.float64), scratch: wp.array(dtype=wp.int64),
                          dscratch: wp.array(dtype=wp.float64), colscr: wp.array(dtype=wp.int32),
                          hold_i: wp.array(dtype=wp.int32), hold_d: wp.array(dtype=wp.float64),
                          hold_l: wp.array(dtype=wp.int64), tid: int, bd: int, n_chunks: int, chunk_bins: int,
                          n_codes: int, height: int, width: int, k_slots: int, radius: int, stride: int,
                          n_rows_out: int, n_cols_out: int, inv_cunit: wp.float64, log_base: wp.float64): ...


@wp.struct
class BlockScratch:
    """The block kernels' arrays besides the Window: CUDA keeps its state in shared memory, so the
    scratch arrays are of size 1 there; on the CPU they hold one block's state (and its lanes' held
    slots), reused by the serial tasks."""
    scratch: wp.array(dtype=wp.int64)
    dscratch: wp.array(dtype=wp.float64)
    colscr: wp.array(dtype=wp.int32)
    hold_i: wp.array(dtype=wp.int32)
    hold_d: wp.array(dtype=wp.float64)
    hold_l: wp.array(dtype=wp.int64)
    sums: wp.array(dtype=wp.int32)
    qs1: wp.array(dtype=wp.int64)
    qs2: wp.array(dtype=wp.int64)
    gradd: wp.array(dtype=wp.float64)


@wp.kernel
def block_forward_kernel(h: Window, s: BlockScratch, radius: int, stride: int, marginal: int, n_codes: int,
                         n_rows_out: int, n_cols_out: int, bd: int):
    """Window sums (S, Q) of hard or soft votes, one output row a thread block (see above): CUDA,
    bd threads a task; on the CPU one task a thread, its block's threads emulated one by one."""
    tid = wp.tid()
    block_forward_native(h.prefix, h.codes, h.wq, h.qtable, s.scratch, s.colscr, s.sums, s.qs1, s.qs2, tid, bd, 1,
                         int(h.mode == SOFT), marginal, h.split, n_codes, h.height, h.width, h.k_slots, radius, stride,
                         n_rows_out, n_cols_out, h.inv_cunit, h.unit)


@wp.kernel
def block_backward_kernel(h: Window, s: BlockScratch, radius: int, stride: int, n_codes: int, n_chunks: int,
                          chunk_bins: int, n_rows_out: int, n_cols_out: int, bd: int, log_base: wp.float64):
    """Cotangents of the vote weights (h.adj_w), one output row and one chunk of bins a thread block."""
    tid = wp.tid()
    block_backward_native(h.prefix, h.codes, h.wq, s.gradd, h.adj_w, s.scratch, s.dscratch, s.colscr, s.hold_i,
                          s.hold_d, s.hold_l, tid, bd, n_chunks, chunk_bins, n_codes, h.height, h.width,
                          h.k_slots, radius, stride, n_rows_out, n_cols_out, h.inv_cunit, log_base)


@wp.kernel
def sums_map_kernel(sums: wp.array(dtype=wp.int32), qs1: wp.array(dtype=wp.int64), qs2: wp.array(dtype=wp.int64),
                    logs: wp.array(dtype=wp.float64), unit: wp.float64, marginal: int, log_base: wp.float64,
                    out: wp.array3d(dtype=Any)):
    """The map from the block kernel's window sums, by the thread kernels' entropy_value."""
    n, r, c = wp.tid()
    i = (n * out.shape[1] + r) * out.shape[2] + c
    q2 = wp.float64(0.0)
    if marginal != 0:
        q2 = wp.float64(qs2[i]) / unit
    out[n, r, c] = out.dtype(entropy_value(sums[i], logs, wp.float64(qs1[i]) / unit, q2, marginal, log_base))


@wp.kernel
def grad_f64_kernel(grad: wp.array3d(dtype=Any), gradd: wp.array(dtype=wp.float64)):
    """The map's cotangent as a flat float64 array (the block backward's input)."""
    n, r, c = wp.tid()
    gradd[(n * grad.shape[1] + r) * grad.shape[2] + c] = wp.float64(grad[n, r, c])


for _t, _b in ((wp.float32, ang.Binning32), (wp.float64, ang.Binning64)):
    _f3 = wp.array3d(dtype=_t)
    _u8 = wp.array3d(dtype=wp.uint8)
    _i4 = wp.array4d(dtype=wp.int32)
    _d4 = wp.array4d(dtype=wp.float64)
    _i1 = wp.array(dtype=wp.int32)
    _l1 = wp.array(dtype=wp.int64)
    _d1 = wp.array(dtype=wp.float64)
    _f64 = wp.float64
    wp.overload(hard_votes_kernel, [_f3, _f3, _u8, _b, int, int, int, int, _i4])
    wp.overload(soft_votes_kernel, [_f3, _f3, _u8, _b, int, int, int, int, _i4, _d4])
    wp.overload(column_votes_kernel, [_f3, _f3, _u8, _b, int, int, int, int, int, int, _f64, int, _i1, _i1, _l1])
    wp.overload(hard_kernel, [Window] + [int] * 8 + [_f64, _f3])
    wp.overload(soft_kernel, [Window] + [int] * 8 + [_f64, _f3])
    wp.overload(backward_kernel, [Window] + [int] * 7 + [_f64, _f3])
    wp.overload(sums_map_kernel, [_i1, _l1, _l1, _d1, _f64, int, _f64, _f3])
    wp.overload(grad_f64_kernel, [_f3, _d1])
    wp.overload(soft_chain_kernel, [_f3, _f3, _u8, _b, int, int, int, int, _f64, _f64, _f64, int, _i1, _d1, _f3, _f3])


# ----------------------------------------------------------------------------------- host side

# Histogram scratch of one launch on CUDA (threads x n_codes x bytes a bin): at most SCRATCH_BYTES and
# SCRATCH_SHARE of the device's memory. More threads hide more of the latency of their scattered
# histogram updates; the backward pass keeps 32 bytes a bin against the soft forward's 8, so a cap of
# 768 MB (until 2026-12-21) gave it 6144 threads for 64 x 64 bins, 46 a multiprocessor on an H100.
# Measured on an H200 (benchmarks/cuda_scratch.py, batch 32 of 480 x 640, w33, soft): value_and_grad
# 23.1 / 15.9 / 10.4 / 10.3 ms a frame under 768 MB / 1.5 / 3 / 6 GB, the forward 2.83 -> 2.70 ms; maps
# identical, gradients to 2e-17. One frame is bounded by its tasks instead (4800 at 960 x 1280).
SCRATCH_BYTES = 6 * 2**30
SCRATCH_SHARE = 0.125
# (tile_rows, tile_cols, threads) forced on every device, or None for the rule in _plan. For tests
# (CPU runs of the CUDA layout: many tiles, threads sharing tasks) and tuning.
FORCE_PLAN = None
# CUDA tuning: tiles of output pixels a task slides over, largest first: the first giving at least
# CUDA_MIN_TASKS tasks is used (small batches need smaller tiles for parallelism, at the cost of more
# window rebuilds); whether the soft forward caches c log c per bin (one log per update, twice the
# scratch) or recomputes it (two logs); and the scratch layout: "thread" (each thread's histogram
# contiguous, so the 2 x 2 bins of a soft vote share memory sectors) or "bin" ([n_codes, threads]).
# Measured on an H200, 32 frames 480x640, window 33, 64 x 64 bins (benchmarks/warp_kernels.py): tile
# (8, 32), no cache and "thread" were the fastest of the variants tried; one frame with (8, 32) tiles
# (1200 tasks) was slower than the previous strip kernels (4800 threads), hence smaller tiles for
# small batches: one 480x640 frame gets (4, 16) (not measured yet).
CUDA_TILES = ((8, 32), (4, 16), (2, 8))
# The backward pass slides the same way with more state a bin and more work an update; shorter tiles
# (more tasks, more threads once the scratch cap allows them) suit it better. Measured on an H200
# (benchmarks/cuda_scratch.py --backward-tiles, batch 32 of 480 x 640, w33, soft, 6 GiB cap):
# value_and_grad 10.24 / 8.22 / 7.72 / 9.61 / 17.05 ms a frame with backward tiles 8x32 / 8x16 / 4x32 /
# 4x16 / 2x8, the forward 2.67-2.68 ms; gradients equal to 2e-17.
CUDA_BACKWARD_TILES = ((4, 32), (4, 16), (2, 8))
CUDA_MIN_TASKS = 4096
CUDA_SOFT_CACHE = False
SCRATCH_LAYOUT = "thread"
# CPU: a pass is cut into up to _runtime.CPU_THREADS contiguous task ranges (row bands) run at once,
# each of about equal estimated cost (_band_costs), from tiles of about 1 / CPU_TILES_PER_BAND of a
# band: a tile's first window costs a window of updates, so tiles stay large; finer tiles balance
# better where the cloth (the votes) lies unevenly over the rows. Measured on the 2-core VM (sample
# scene, 480 x 640, w33, CPU time per band): equal row bands 5.5 + 8.7 ms (hard), 89 + 147 ms (soft).
CPU_TILES_PER_BAND = 64
# ... but no tile so short that rebuilding its first window (window^2 updates) costs more than this
# share of sliding it (2 window W updates a row): tiles of at least window / (2 share W) rows. Without
# the bound a 160-wide frame at window 65 got one-row tiles, 20 % extra work.
CPU_TILE_REBUILD_SHARE = 0.02


def _plan(device, n_images, n_rows_out, n_cols_out, n_codes, bytes_per_code, window=1, width=None, tiles=None):
    """(tile_rows, tile_cols, tasks, threads) of one sliding launch.

    CPU: Warp runs the threads of a launch one after another, so one thread, and tiles of whole
    rows: the whole image, or about CPU_TILES_PER_BAND tiles per CPU thread (_bands groups them),
    none shorter than CPU_TILE_REBUILD_SHARE allows for this window and image width unless that
    would leave fewer than 4 tiles a thread.
    CUDA: tiles from `tiles` (CUDA_TILES, or CUDA_BACKWARD_TILES for the backward pass) for
    parallelism, and as many threads as tasks while the scratch fits in SCRATCH_BYTES and SCRATCH_SHARE
    of the device's memory.
    """
    def count(tr, tc):
        return n_images * -(-n_rows_out // tr) * -(-n_cols_out // tc)

    if FORCE_PLAN is not None:
        tr, tc, threads = FORCE_PLAN
    elif device.is_cpu:
        p = min(rt.cpu_threads(), n_rows_out)
        tiles = 1 if p == 1 else p * CPU_TILES_PER_BAND
        min_rows = math.ceil(window / (2 * CPU_TILE_REBUILD_SHARE * (width or n_cols_out)))
        min_rows = min(min_rows, -(-n_rows_out // (4 * p)))  # small frames: still 4 tiles a band
        tr, tc, threads = min(n_rows_out, max(1, -(-n_rows_out // tiles), min_rows)), n_cols_out, 1
    else:
        tiles = CUDA_TILES if tiles is None else tiles
        tr, tc = next((t for t in tiles if count(*t) >= CUDA_MIN_TASKS), tiles[-1])
        threads = None
    tasks = count(tr, tc)
    if threads is None:
        cap = SCRATCH_BYTES
        total = getattr(device, "total_memory", 0) or 0
        if total:
            cap = min(cap, int(SCRATCH_SHARE * total))
        threads = cap // (n_codes * bytes_per_code)
    return tr, tc, tasks, max(1, min(threads, tasks))


def _band_costs(ok, k_slots, window, stride, tile_rows, tile_cols, n_rows_out, n_cols_out):
    """Estimated cost of each task (a tile of whole output rows; task order of tile_of): every vote
    of the window's rows enters and leaves once along an output row (k_slots updates each), plus a
    few updates' worth per output pixel whose window holds a vote (skip_empty jumps over the rest).
    None for tiles narrower than a row (the CUDA plans, which _bands does not split)."""
    if tile_cols < n_cols_out:
        return None
    v = ok.numpy().reshape(ok.shape[0], ok.shape[1], -1).sum(axis=2, dtype=np.int64)  # votes per image row
    n, h = v.shape
    c = np.concatenate([np.zeros((n, 1), np.int64), np.cumsum(v, axis=1)], axis=1)
    y = np.arange(n_rows_out) * stride
    r = window // 2
    rows = c[:, np.minimum(y + r + 1, h)] - c[:, np.maximum(y - r, 0)]  # votes in each output row's window rows
    cost = 2 * k_slots * rows + 4 * n_cols_out * (rows > 0) + n_cols_out // 8
    n_tr = -(-n_rows_out // tile_rows)
    pad = np.zeros((n, n_tr * tile_rows), np.int64)
    pad[:, :n_rows_out] = cost
    return pad.reshape(n, n_tr, tile_rows).sum(axis=2).ravel()


def _bands(device, tasks, threads, costs=None):
    """Task ranges [(task0, task1)] of the launches of one pass: on CPU (single-threaded launches)
    up to _runtime.CPU_THREADS contiguous ranges of about equal cost, run at once; otherwise one
    launch. costs: per-task costs, or a callable giving them (or None), called only when the pass is
    split; without costs, equal counts of tasks."""
    p = rt.cpu_threads()
    if not device.is_cpu or threads != 1 or p == 1 or tasks == 1:
        return [(0, tasks)]
    p = min(p, tasks)
    if callable(costs):
        costs = costs()
    if costs is None or len(costs) != tasks or costs.sum() <= 0:
        edges = [tasks * i // p for i in range(p + 1)]
    else:
        cum = np.concatenate([[0.0], np.cumsum(costs, dtype=np.float64)])  # cost of tasks [0, e)
        goal = cum[-1] * np.arange(1, p) / p
        cuts = np.clip(np.searchsorted(cum, goal), 1, tasks)  # cum[cut - 1] < goal <= cum[cut]
        cuts = np.where(cum[cuts] - goal > goal - cum[cuts - 1], cuts - 1, cuts)  # the nearer edge
        edges = [0] + [int(e) for e in np.clip(cuts, 1, tasks - 1)] + [tasks]
    return [(a, b) for a, b in zip(edges[:-1], edges[1:]) if b > a]


def _run_bands(device, bands, launch):
    """launch(band index, task0, task1) for every band; concurrently (CPU row bands) when several."""
    if len(bands) > 1:
        wp.load_module(sys.modules[__name__], device=device)  # compile once, before the threads race to it
    rt.run_concurrently(device, [(lambda i=i, b=b: launch(i, *b)) for i, b in enumerate(bands)])


def _layout(shape, window, bins, voting, joint, polar_cap, stride):
    n, h, w = shape
    k, n_codes, split = ang.vote_layout(bins, voting, joint, polar_cap)
    return k, n_codes, split, -(-h // stride), -(-w // stride)


def _vote_args(inc, az, ok, bins, joint, inclination_range, polar_cap):
    dtype = np.float64 if inc.dtype == wp.float64 else np.float32
    bn = ang.binning(dtype, bins, inclination_range, polar_cap)
    return [inc, az, ok, bn, int(bins[0]), int(bins[1]), int(bool(joint)), int(polar_cap > 0)]


def column_votes(inc, az, ok, *, window, bins, voting, joint, inclination_range, polar_cap):
    """(prefix, codes, weights) of column_votes_kernel for [N, H, W] wp.arrays; weights is None for
    hard votes, else int64 multiples of 1 / count_unit(window)."""
    dev = inc.device
    n, h, w = inc.shape
    k, _, _ = ang.vote_layout(bins, voting, joint, polar_cap)
    soft = voting != "hard"
    prefix = wp.empty(n * w * (h + 1), dtype=wp.int32, device=dev)
    codes = wp.empty(max(n * w * h * k, 1), dtype=wp.int32, device=dev)
    wq = wp.empty(max(n * w * h * k, 1) if soft else 1, dtype=wp.int64, device=dev)
    rt.launch_cols(column_votes_kernel, (n, h, w),
                   _vote_args(inc, az, ok, bins, joint, inclination_range, polar_cap)
                   + [int(soft), k, wp.float64(count_unit(window))],
                   [prefix, codes, wq], dev)
    return prefix, codes, (wq if soft else None)


def _window(dev, mode, prefix, codes, wq, k, n_codes, split, h, w, window, threads, cached=0):
    """A Window struct for one band of a pass, with its zeroed scratch."""
    win = Window()
    size = n_codes * threads
    one = lambda dt: wp.zeros(1, dtype=dt, device=dev)  # noqa: E731
    zeros = lambda dt, used: wp.zeros(size, dtype=dt, device=dev) if used and size else one(dt)  # noqa: E731
    win.prefix, win.codes = prefix, codes
    win.wq = wq if wq is not None else one(wp.int64)
    win.qtable = one(wp.int64)
    win.logs = one(wp.float64)
    win.counts32 = zeros(wp.int32, mode == HARD)
    win.counts = zeros(wp.int64, mode == SOFT)
    win.fcache = zeros(wp.int64, mode == SOFT and cached)
    win.bstate = wp.zeros(4 * size, dtype=wp.float64, device=dev) if mode == BACKWARD and size else one(wp.float64)
    win.adj_w = wp.zeros(codes.shape, dtype=wp.float64, device=dev) if mode == BACKWARD else one(wp.float64)
    win.native = rt.native_loops(dev)
    win.acc = (wp.zeros(3 * threads, dtype=wp.int64, device=dev) if win.native and mode != BACKWARD and threads
               else one(wp.int64))
    win.mode, win.cached, win.height, win.width, win.k_slots, win.split = mode, int(cached), h, w, k, split
    if SCRATCH_LAYOUT == "thread":
        win.t_stride, win.b_stride = n_codes, 1
    else:
        win.t_stride, win.b_stride = 1, threads
    win.unit = wp.float64(q_unit(window))
    win.inv_cunit = wp.float64(1.0 / count_unit(window))
    return win


def use_block(device, mode, n_codes, width=0, height=0):
    """Whether a pass of `mode` over n_codes bins of [.., height, width] images runs the block kernels
    on `device` (BLOCK_FORWARD, BLOCK_BACKWARD): within BLOCK_BINS (hard counts take half the room;
    the backward cuts any number of bins into chunks), BLOCK_MAX_COLS columns and 65535 rows."""
    setting = BLOCK_BACKWARD if mode == BACKWARD else BLOCK_FORWARD
    name = "BLOCK_BACKWARD" if mode == BACKWARD else "BLOCK_FORWARD"
    if setting not in ("cuda", "all", "none"):
        raise ValueError(f"{name} (or WRINKLE_JAX_{name}) must be 'cuda', 'all' or 'none', got {setting!r}; unset "
                         f"it for the default 'cuda'")
    if setting == "none" or (device.is_cpu and setting != "all"):
        return False
    if width > BLOCK_MAX_COLS or height > 65535:
        return False
    return mode == BACKWARD or n_codes <= (BLOCK_BINS if mode == SOFT else 2 * BLOCK_BINS)


def _block_scratch(dev, mode, n_images, n_rows_out, n_cols_out, marginal):
    """BlockScratch of one block pass: the window sums (forward) or the float64 cotangent (backward),
    and on the CPU one block's state."""
    s = BlockScratch()
    cpu = dev.is_cpu
    one = lambda dt: wp.zeros(1, dtype=dt, device=dev)  # noqa: E731
    size = max(n_images * n_rows_out * n_cols_out, 1)
    bins = BLOCK_BINS if mode != BACKWARD else BLOCK_BACKWARD_BINS
    s.scratch = wp.zeros(bins, dtype=wp.int64, device=dev) if cpu else one(wp.int64)
    s.dscratch = wp.zeros(2 * BLOCK_BACKWARD_BINS, dtype=wp.float64, device=dev) if cpu and mode == BACKWARD \
        else one(wp.float64)
    s.colscr = wp.zeros(BLOCK_MAX_COLS, dtype=wp.int32, device=dev) if cpu else one(wp.int32)
    hold = BLOCK_DIM * BLOCK_HOLD if cpu and mode == BACKWARD else 1
    s.hold_i = wp.zeros(hold, dtype=wp.int32, device=dev)
    s.hold_d = wp.zeros(hold, dtype=wp.float64, device=dev)
    s.hold_l = wp.zeros(hold, dtype=wp.int64, device=dev)
    fwd = mode != BACKWARD
    s.sums = wp.empty(size, dtype=wp.int32, device=dev) if fwd else one(wp.int32)
    s.qs1 = wp.empty(size, dtype=wp.int64, device=dev) if fwd else one(wp.int64)
    s.qs2 = wp.empty(size, dtype=wp.int64, device=dev) if fwd and marginal else one(wp.int64)
    s.gradd = wp.empty(size, dtype=wp.float64, device=dev) if not fwd else one(wp.float64)
    return s


def _block_pass(dev, mode, grad, out, prefix, codes, wq, k, n_codes, split, n, h, w, ho, wo, *, window, base, stride,
                joint):
    """A pass by the block kernels: the forward into out (block_forward_kernel, sums_map_kernel) or
    the backward from grad (block_backward_kernel; the Window's adj_w). One output row of one image
    (and, backward, one chunk of bins) a task: a thread block of BLOCK_DIM threads on CUDA, one
    thread emulating them on the CPU."""
    win = _window(dev, mode, prefix, codes, wq, k, n_codes, split, h, w, window, 0)
    marginal = 0 if joint else 1
    s = _block_scratch(dev, mode, n, ho, wo, marginal)
    log_base = wp.float64(math.log(base))
    per_task = 1 if dev.is_cpu else BLOCK_DIM
    if mode == BACKWARD:
        chunk = min(BLOCK_BACKWARD_CHUNK, BLOCK_BACKWARD_BINS)
        n_chunks = -(-n_codes // chunk)
        wp.launch(grad_f64_kernel, dim=grad.shape, inputs=[grad], outputs=[s.gradd], device=dev)
        wp.launch(block_backward_kernel, dim=n * ho * n_chunks * per_task,
                  inputs=[win, s, window // 2, stride, n_codes, n_chunks, chunk, ho, wo, BLOCK_DIM, log_base], device=dev,
                  block_dim=BLOCK_DIM)
        return [win]
    if mode == HARD:
        win.qtable = wp.empty(window * window + 1, dtype=wp.int64, device=dev)
        wp.launch(qtable_kernel, dim=win.qtable.shape, inputs=[win.unit], outputs=[win.qtable], device=dev)
    wp.launch(block_forward_kernel, dim=n * ho * per_task,
              inputs=[win, s, window // 2, stride, marginal, n_codes, ho, wo, BLOCK_DIM], device=dev,
              block_dim=BLOCK_DIM)
    logs = wp.empty(window * window + 1, dtype=wp.float64, device=dev)
    wp.launch(logs_kernel, dim=logs.shape, outputs=[logs], device=dev)
    wp.launch(sums_map_kernel, dim=out.shape, inputs=[s.sums, s.qs1, s.qs2, logs, win.unit, marginal, log_base],
              outputs=[out], device=dev)
    return [win]


def _sliding(dev, mode, inc, ok, grad, out, prefix, codes, wq, *, window, bins, voting, joint, base, stride, polar_cap):
    """One sliding pass (forward into out, or backward from grad); returns the Window structs."""
    k, n_codes, split, ho, wo = _layout(inc.shape, window, bins, voting, joint, polar_cap, stride)
    n, h, w = inc.shape
    if use_block(dev, mode, n_codes, w, h):
        return _block_pass(dev, mode, grad, out, prefix, codes, wq, k, n_codes, split, n, h, w, ho, wo, window=window,
                           base=base, stride=stride, joint=joint)
    bytes_per_code = {HARD: 4, SOFT: 16 if (CUDA_SOFT_CACHE or dev.is_cpu) else 8, BACKWARD: 32}[mode]
    tr, tc, tasks, threads = _plan(dev, n, ho, wo, n_codes, bytes_per_code, window, w,
                                   tiles=CUDA_BACKWARD_TILES if mode == BACKWARD else CUDA_TILES)
    bands = _bands(dev, tasks, threads, lambda: _band_costs(ok, k, window, stride, tr, tc, ho, wo))
    cached = 1 if (dev.is_cpu or CUDA_SOFT_CACHE) else 0
    wins = [_window(dev, mode, prefix, codes, wq, k, n_codes, split, h, w, window, threads, cached) for _ in bands]
    logs = wp.empty(window * window + 1, dtype=wp.float64, device=dev)
    wp.launch(logs_kernel, dim=logs.shape, outputs=[logs], device=dev)
    for win in wins:
        win.logs = logs
    if mode == HARD:
        qtable = wp.empty(window * window + 1, dtype=wp.int64, device=dev)
        wp.launch(qtable_kernel, dim=qtable.shape, inputs=[wins[0].unit], outputs=[qtable], device=dev)
        for win in wins:
            win.qtable = qtable
    marginal = 0 if joint else 1
    log_base = wp.float64(math.log(base))

    def launch(i, task0, task1):
        if mode == BACKWARD:
            wp.launch(backward_kernel, dim=threads,
                      inputs=[wins[i], window // 2, stride, tr, tc, task0, task1, threads, log_base, grad], device=dev)
        else:
            wp.launch(hard_kernel if mode == HARD else soft_kernel, dim=threads,
                      inputs=[wins[i], window // 2, stride, marginal, tr, tc, task0, task1, threads, log_base],
                      outputs=[out], device=dev)

    _run_bands(dev, bands, launch)
    return wins


def entropy_map(inc, az, ok, *, window, bins, voting, joint, base, stride, inclination_range, polar_cap,
                out=None):
    """Entropy map of [N, H, W] wp.arrays (angles, uint8 validity) -> [N, ceil(H/s), ceil(W/s)]."""
    dev = inc.device
    k, n_codes, split, ho, wo = _layout(inc.shape, window, bins, voting, joint, polar_cap, stride)
    n = inc.shape[0]
    if out is None:
        out = wp.empty((n, ho, wo), dtype=inc.dtype, device=dev)
    prefix, codes, wq = column_votes(inc, az, ok, window=window, bins=bins, voting=voting, joint=joint,
                                     inclination_range=inclination_range, polar_cap=polar_cap)
    _sliding(dev, HARD if voting == "hard" else SOFT, inc, ok, out, out, prefix, codes, wq, window=window, bins=bins,
             voting=voting, joint=joint, base=base, stride=stride, polar_cap=polar_cap)
    return out


def entropy_map_backward(inc, az, ok, grad, *, window, bins, voting, joint, base, stride, inclination_range,
                         polar_cap, adj_inc=None, adj_az=None):
    """Cotangents of the angles of a soft-voted entropy map, given the map's cotangent `grad`."""
    dev = inc.device
    k = ang.vote_layout(bins, voting, joint, polar_cap)[0]
    if adj_inc is None:
        adj_inc = wp.empty(inc.shape, dtype=inc.dtype, device=dev)
        adj_az = wp.empty(inc.shape, dtype=inc.dtype, device=dev)
    prefix, codes, wq = column_votes(inc, az, ok, window=window, bins=bins, voting=voting, joint=joint,
                                     inclination_range=inclination_range, polar_cap=polar_cap)
    # Bands run at once share the pixels of their boundary rows: one cotangent buffer each, summed.
    wins = _sliding(dev, BACKWARD, inc, ok, grad, grad, prefix, codes, wq, window=window, bins=bins, voting=voting,
                    joint=joint, base=base, stride=stride, polar_cap=polar_cap)
    adj_w = wins[0].adj_w
    if len(wins) > 1:
        acc = adj_w.numpy()  # CPU arrays: a view of the same memory
        for win in wins[1:]:
            acc += win.adj_w.numpy()
    n_phi = bins[0]
    lo, hi = inclination_range
    du_dinc = n_phi / (hi - lo)
    wp.launch(soft_chain_kernel, dim=inc.shape,
              inputs=_vote_args(inc, az, ok, bins, joint, inclination_range, polar_cap)
              + [wp.float64(du_dinc), wp.float64(bins[1] / (2 * math.pi)), wp.float64(-du_dinc), k, prefix, adj_w],
              outputs=[adj_inc, adj_az], device=dev)
    return adj_inc, adj_az


def _opts_key(opts):
    return tuple(sorted((k, tuple(v) if isinstance(v, (list, tuple)) else v) for k, v in opts.items()))


_JAX_FUNCTIONS = {}


def _entropy_jax_fn(dtype, opts):
    """A jax.custom_vjp function (inc, az, ok) -> entropy map for [N, H, W] inputs of `dtype`."""
    key = (np.dtype(dtype), _opts_key(opts))
    if key in _JAX_FUNCTIONS:
        return _JAX_FUNCTIONS[key]
    import jax
    import jax.numpy as jnp

    scalar = FLOATS[np.dtype(dtype)][0]
    f3 = wp.array3d(dtype=scalar)
    u8 = wp.array3d(dtype=wp.uint8)
    stride = opts["stride"]

    def angle_entropy_ffi(inc: f3, az: f3, ok: u8, out: f3):
        entropy_map(inc, az, ok, out=out, **opts)

    def angle_entropy_backward_ffi(inc: f3, az: f3, ok: u8, grad: f3, adj_inc: f3, adj_az: f3):
        entropy_map_backward(inc, az, ok, grad, adj_inc=adj_inc, adj_az=adj_az, **opts)

    forward = jax_callable(angle_entropy_ffi)
    backward = jax_callable(angle_entropy_backward_ffi, num_outputs=2)

    @jax.custom_vjp
    def entropy_fn(inc, az, ok):
        n, h, w = inc.shape
        return forward(inc, az, ok, output_dims=(n, -(-h // stride), -(-w // stride)))[0]

    def fwd(inc, az, ok):
        return entropy_fn(inc, az, ok), (inc, az, ok)

    def bwd(res, g):
        inc, az, ok = res
        if opts["voting"] == "hard":  # piecewise constant in the angles
            return jnp.zeros_like(inc), jnp.zeros_like(az), None
        adj_inc, adj_az = backward(inc, az, ok, g.astype(inc.dtype), output_dims=inc.shape)
        return adj_inc, adj_az, None

    entropy_fn.defvjp(fwd, bwd)
    _JAX_FUNCTIONS[key] = entropy_fn
    return entropy_fn


def angle_entropy(inclination, azimuth, *, valid=None, window, bins, voting, joint, base, stride,
                  inclination_range, polar_cap, device=None):
    """Local entropy of the normal-angle distribution (see wrinkle_jax.angle_entropy).

    Options arrive validated and normalised by wrinkle_jax._src.api (bins a pair, base a float,
    inclination_range a pair, polar_cap radians). Pixels with a NaN angle or valid False cast no
    vote; a window without votes has entropy 0.

    Args:
      inclination, azimuth: [H, W] or [N, H, W] angles (radians), NumPy or JAX.
      valid: optional [H, W] or [N, H, W] bool.
      device: Warp device for NumPy inputs ("cpu" if None); JAX inputs run where they live.

    Returns:
      [..., ceil(H / stride), ceil(W / stride)] entropy in units of log(base), in the angles' float
      type (float64 stays float64, others float32); NumPy or JAX like the input. For JAX input the
      map is differentiable in the angles (zero gradient for hard votes).
    """
    opts = dict(window=int(window), bins=(int(bins[0]), int(bins[1])), voting=voting, joint=bool(joint),
                base=float(base), stride=int(stride),
                inclination_range=(float(inclination_range[0]), float(inclination_range[1])),
                polar_cap=float(polar_cap))
    if is_jax(inclination, azimuth, valid):
        check_jax_device(device)
        import jax.numpy as jnp

        dt = float_dtype(jnp.result_type(inclination.dtype, azimuth.dtype))
        inc = jnp.asarray(inclination).astype(dt)
        az = jnp.asarray(azimuth).astype(dt)
        ok = jnp.isfinite(inc) & jnp.isfinite(az)
        if valid is not None:
            ok = ok & jnp.broadcast_to(jnp.asarray(valid).astype(bool), inc.shape)
        single = inc.ndim == 2
        if single:
            inc, az, ok = inc[None], az[None], ok[None]
        out = _entropy_jax_fn(dt, opts)(inc, az, ok.astype(jnp.uint8))
        return out[0] if single else out
    dev = resolve_device(device)
    inc = np.asarray(inclination)
    az = np.asarray(azimuth)
    dt = float_dtype(np.result_type(inc.dtype, az.dtype))
    ok = np.isfinite(inc) & np.isfinite(az)
    if valid is not None:
        ok &= np.broadcast_to(np.asarray(valid).astype(bool), inc.shape)
    single = inc.ndim == 2
    if single:
        inc, az, ok = inc[None], az[None], ok[None]
    out = entropy_map(to_warp(inc, dt, dev), to_warp(az, dt, dev), to_warp(ok, np.uint8, dev), **opts)
    out = out.numpy()
    return out[0] if single else out
