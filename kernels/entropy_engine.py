"""Entropy stage, Warp: the sliding-window walk of the thread kernels, one engine for every vote policy.

For a window holding counts c_b (total S = number of voting pixels)

    H = log S - (1 / S) sum_b c_b log c_b,

so a window needs only S and Q = sum_b c_b log c_b, and both change by O(1) when one vote enters or
leaves. `walk_kernel(mode)` makes the kernel of one policy (HARD, SOFT or BACKWARD): a thread owns a
private histogram (n_codes bins) and runs tasks; a task is a tile of output pixels visited in snake
order, each step removing the votes leaving the window and adding those entering (window clipped to the
image: outside pixels cast no vote). The policy is the rectangle update plugged into the walk
(hard_rect, soft_rect, backward_rect) and what a step leaves behind (the map's value, or the running
sum of the backward); joint and marginal histograms differ only in `split` and `marginal`.

Exactness: hard counts are int32; soft counts are int64 multiples of 1 / count_unit(window), each weight
rounded once by <= 2^-41; Q is an int64 sum of c log c in fixed point (unit q_unit(window); a table for
hard counts). So a window's state after any sequence of updates is exact, nothing accumulates along a
row, and hard and soft maps do not depend on the order of the updates or the thread layout
(bit-identical on the CPU for every layout; on CUDA up to the last ulp of its log). c log c is taken as
0 below c = 1e-9, the reference's threshold. A task leaves its histogram all zero, so it serves the
thread's next task without clearing.

The innermost loops (one rectangle of votes) exist in Warp's language and as C++ on raw pointers
(kernels/native/*_rect.h, wp.func_native): Warp's array indexing emits a negative-index wrap and a
stride multiply on every access, which the compiler cannot hoist out of the vote loop. The
config's native_loops picks (WarpEntropyConfig); both give bit-identical results.
"""
import functools
import math
import re
from typing import Any

from ._runtime import native_source, wp

wp.set_module_options({"enable_backward": False, "fuse_fp": False})



def native_constants(name):
    """{name: value} of the `constexpr int kName = value;` lines of kernels/native/<name>."""
    return {k: int(v) for k, v in re.findall(r"constexpr int (k\w+) = (\d+);", native_source(name))}


HARD = wp.constant(0)  # Window.mode
SOFT = wp.constant(1)
BACKWARD = wp.constant(2)


@wp.struct
class Window:
    """One sliding pass: the column vote lists (entropy_votes.column_votes_kernel) and the scratch.

    Thread t's scratch of bin b is element t * t_stride + b (each thread's histogram contiguous, so the
    2 x 2 bins of a soft vote share memory sectors). Hard: counts32. Soft: counts (int64 fixed point)
    and, if cached, fcache (fixed-point c log c of each count). Backward: bstate (4 float64 per bin,
    see backward_rect) and the cotangents adj_w (one per vote slot). native: the rectangles run the
    native loops; the forward's hand their sums back through acc (3 int64 per thread). Arrays a mode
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
    unit: wp.float64
    inv_cunit: wp.float64


@wp.func_native(native_source("fast_log.h") + "return flog(x);")
def fast_log(x: wp.float64) -> wp.float64:
    """Natural log of a normal positive float64 (kernels/native/fast_log.h; wp.log on CUDA)."""
    ...


@wp.func(inline=True)
def clogc_fixed(m: wp.int64, inv_cunit: wp.float64, unit: wp.float64):
    """Fixed-point c log c of the fixed-point count m (c = m / count_unit); 0 below c = 1e-9, the
    reference's threshold. Truncated, not rounded (fast_log on CPU): any fixed function of m
    keeps Q exact; the error is below one unit."""
    c = wp.float64(m) * inv_cunit
    if c > wp.float64(1.0e-9):
        return wp.int64(c * fast_log(c) * unit)
    return wp.int64(0)


@wp.func_native(native_source("rect_loop.h", "hard_rect.h"))
def hard_rect_native(prefix: wp.array(dtype=wp.int32), codes: wp.array(dtype=wp.int32),
                     counts: wp.array(dtype=wp.int32), qtable: wp.array(dtype=wp.int64), hb: int, split: int,
                     height: int, k_slots: int, c0: int, xa: int, xb: int, ya: int, yb: int, sign: int,
                     acc: wp.array(dtype=wp.int64), slot: int): ...


@wp.func_native(native_source("fast_log.h", "rect_loop.h", "soft_rect.h"))
def soft_rect_native(prefix: wp.array(dtype=wp.int32), codes: wp.array(dtype=wp.int32),
                     wq: wp.array(dtype=wp.int64), counts: wp.array(dtype=wp.int64),
                     fcache: wp.array(dtype=wp.int64), cached: int, inv_cunit: wp.float64, unit: wp.float64,
                     hb: int, split: int, height: int, k_slots: int, c0: int, xa: int, xb: int, ya: int,
                     yb: int, sign: int, acc: wp.array(dtype=wp.int64), slot: int): ...


@wp.func_native(native_source("fast_log.h", "rect_loop.h", "backward_rect.h"))
def backward_rect_native(prefix: wp.array(dtype=wp.int32), codes: wp.array(dtype=wp.int32),
                         wq: wp.array(dtype=wp.int64), state: wp.array(dtype=wp.float64),
                         adj_w: wp.array(dtype=wp.float64), inv_cunit: wp.float64, gp: wp.float64, hb: int,
                         height: int, k_slots: int, c0: int, xa: int, xb: int, ya: int, yb: int, sign: int) -> int: ...


# The rectangle updates, one per policy, with one signature so that the walk takes any of them: the
# votes of image columns xa..xb-1 (image columns c0 + x) x rows ya..yb-1 enter (sign 1) or leave (-1)
# thread histogram hb; each returns (dS, dQ1, dQ2) (the backward: dS, 0, 0). Each column is one
# contiguous run of its vote list. native != 0: the same loop in C++, the forward's sums through
# acc[slot .. slot + 2].


@wp.func(inline=True)
def column_votes(prefix: wp.array(dtype=wp.int32), height: int, k_slots: int, col: int, ya: int, yb: int):
    """Image column col's votes of rows ya..yb-1: the run [v0, v1) of its vote list and the pixel count."""
    pb = col * (height + 1)
    a = int(prefix[pb + ya])
    e = int(prefix[pb + yb])
    vb = col * height * k_slots
    return vb + a * k_slots, vb + e * k_slots, e - a


@wp.func(inline=True)
def rect_start(acc: wp.array(dtype=wp.int64), slot: int, native: int, xa: int, xb: int, ya: int, yb: int):
    """A forward rectangle update's start: (dS, dQ1, dQ2) so far (what the native loop left in
    acc[slot .. slot + 2], else 0) and the end column of the Warp loop (xa, no columns, when done
    natively or when the row range is empty, as most of a step's rectangles are)."""
    ds = int(0)
    dq1 = wp.int64(0)
    dq2 = wp.int64(0)
    xe = xb
    if native != 0:
        ds = int(acc[slot])
        dq1 = acc[slot + 1]
        dq2 = acc[slot + 2]
    if ya >= yb or native != 0:
        xe = xa
    return ds, dq1, dq2, xe


@wp.func(inline=True)
def hard_rect(h: Window, prefix: wp.array(dtype=wp.int32), codes: wp.array(dtype=wp.int32), hb: int, slot: int,
              gp: wp.float64, c0: int, xa: int, xb: int, ya: int, yb: int, sign: int):
    """Hard votes: int32 counts, Q from the table of fixed-point c log c (qtable)."""
    counts, qtable, acc = h.counts32, h.qtable, h.acc
    height, k_slots, split, native = h.height, h.k_slots, h.split, h.native
    if native != 0:
        hard_rect_native(prefix, codes, counts, qtable, hb, split, height, k_slots, c0, xa, xb, ya, yb, sign,
                         acc, slot)
    ds, dq1, dq2, xe = rect_start(acc, slot, native, xa, xb, ya, yb)
    for x in range(xa, xe):
        v0, v1, nv = column_votes(prefix, height, k_slots, c0 + x, ya, yb)
        ds += sign * nv
        for v in range(v0, v1):
            b = codes[v]
            ci = hb + b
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
def soft_rect(h: Window, prefix: wp.array(dtype=wp.int32), codes: wp.array(dtype=wp.int32), hb: int, slot: int,
              gp: wp.float64, c0: int, xa: int, xb: int, ya: int, yb: int, sign: int):
    """Soft votes: counts +- the fixed-point weight, Q from the fixed-point c log c of the new and the
    old count (cached in fcache, or recomputed: half the scratch, for CUDA where memory is the limit)."""
    wq, counts, fcache, acc = h.wq, h.counts, h.fcache, h.acc
    height, k_slots, split, native, cached = h.height, h.k_slots, h.split, h.native, h.cached
    inv_cunit, unit = h.inv_cunit, h.unit
    if native != 0:
        soft_rect_native(prefix, codes, wq, counts, fcache, cached, inv_cunit, unit, hb, split, height, k_slots,
                         c0, xa, xb, ya, yb, sign, acc, slot)
    ds, dq1, dq2, xe = rect_start(acc, slot, native, xa, xb, ya, yb)
    sgn = wp.int64(sign)
    for x in range(xa, xe):
        v0, v1, nv = column_votes(prefix, height, k_slots, c0 + x, ya, yb)
        ds += sign * nv
        for v in range(v0, v1):
            m = wq[v]
            if m != wp.int64(0):
                b = codes[v]
                ci = hb + b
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
def backward_rect(h: Window, prefix: wp.array(dtype=wp.int32), codes: wp.array(dtype=wp.int32), hb: int, slot: int,
                  gp: wp.float64, c0: int, xa: int, xb: int, ya: int, yb: int, sign: int):
    """The backward pass (walk_kernel(BACKWARD)): each touched bin's running integral is brought up to
    date (tsum += lcache * (gp - gplast)) and recorded into the vote's cotangent, + at entry and - at
    exit.

    The backward (g the map's cotangent) finds the cotangent of every vote weight
    (h.adj_w). With S(x) independent of the angles, dH(x)/dc_b(x) = -(log c_b(x) + 1) / (S(x) log base),
    so a vote (p, b) of weight w gets sum over the windows x holding p of -g(x)(log c_b(x) + 1)/(S log
    base) (c_b(x) = 0 bins contribute 0, as the JAX backend's double where; the max(H, 0) clamp is taken
    as the identity). Along the tile's path, with g'(x) = g(x) / (S(x) log base) and its running sum
    Gp, that sum is a sum of differences of a per-bin running integral T_b = sum g'(x) (log c_b(x) + 1)
    at the vote's entries and exits (recorded + at entry, - at exit; a vote may leave and re-enter along
    the snake). Between two updates of bin b its count is constant, so T_b is kept lazily: tsum at the
    bin's last update and Gp then (gplast), T_b now = tsum + (log c_b + 1)(Gp - gplast). Only
    differences of T_b within a task matter: a bin is empty (lcache 0) between tasks, so what tsum holds
    from earlier tasks is a constant offset (~1e-12 of relative precision at most). Tiles share pixels,
    so adj_w is accumulated atomically (serial on CPU, and so deterministic there; on CUDA the float64
    sums may differ in the last bits run to run).

    A bin's state is 4 float64 side by side (one 32-byte memory sector): count (the fixed-point
    integer, exact in float64 below 2^53), lcache = log c + 1 (0 for an empty bin), tsum, gplast.
    """
    wq, state, adj_w = h.wq, h.bstate, h.adj_w
    height, k_slots, native, inv_cunit = h.height, h.k_slots, h.native, h.inv_cunit
    ds = int(0)
    if native != 0:
        ds = backward_rect_native(prefix, codes, wq, state, adj_w, inv_cunit, gp, hb, height, k_slots, c0, xa,
                                  xb, ya, yb, sign)
    if ya >= yb or native != 0:  # empty row range (most of a step's rectangles), or done natively
        xb = xa
    for x in range(xa, xb):
        v0, v1, nv = column_votes(prefix, height, k_slots, c0 + x, ya, yb)
        ds += sign * nv
        for v in range(v0, v1):
            b = codes[v]
            ci = 4 * (hb + b)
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
    return ds, wp.int64(0), wp.int64(0)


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


_RECTS = {0: hard_rect, 1: soft_rect, 2: backward_rect}


@functools.cache
def step_func(mode):
    """The window move of one policy: (dS, dQ1, dQ2) of taking the window [cl, cr) x [yt, yb) to
    [nl, nr) x [nt, nb) by rectangle updates of `mode` (removes old - new, adds new - old: rect_minus)."""
    rect = _RECTS[mode]

    @wp.func(inline=True)
    def step(h: Window, prefix: wp.array(dtype=wp.int32), codes: wp.array(dtype=wp.int32), hb: int, slot: int,
             gp: wp.float64, c0: int, cl: int, cr: int, yt: int, yb: int, nl: int, nr: int, nt: int, nb: int):
        ds = int(0)
        dq1 = wp.int64(0)
        dq2 = wp.int64(0)
        if nt == yt and nb == yb and nl < cr and nr > cl:  # a step along the row: columns only
            ra, rb, ea, eb = cl, nl, cr, nr  # columns [ra, rb) leave, [ea, eb) enter
            if nl < cl or nr < cr:  # leftwards (at the left border only nr moves)
                ra, rb, ea, eb = nr, cr, nl, cl
            s, d1, d2 = wp.static(rect)(h, prefix, codes, hb, slot, gp, c0, ra, rb, yt, yb, -1)
            ds += s
            dq1 += d1
            dq2 += d2
            s, d1, d2 = wp.static(rect)(h, prefix, codes, hb, slot, gp, c0, ea, eb, yt, yb, 1)
            ds += s
            dq1 += d1
            dq2 += d2
        else:
            for k in range(2):  # the old window's votes outside the new one leave, then the new one's enter
                al, ar, at, ab, bl, br, bt, bb, sign = cl, cr, yt, yb, nl, nr, nt, nb, -1
                if k == 1:
                    al, ar, at, ab, bl, br, bt, bb, sign = nl, nr, nt, nb, cl, cr, yt, yb, 1
                m0, m1, l1, r0 = rect_minus(al, ar, at, ab, bl, br, bt, bb)
                for i in range(4):
                    xa, xb, ya, yb_ = al, ar, at, m0
                    if i == 1:
                        ya, yb_ = m1, ab
                    elif i == 2:
                        xa, xb, ya, yb_ = al, l1, m0, m1
                    elif i == 3:
                        xa, xb, ya, yb_ = r0, ar, m0, m1
                    s, d1, d2 = wp.static(rect)(h, prefix, codes, hb, slot, gp, c0, xa, xb, ya, yb_, sign)
                    ds += s
                    dq1 += d1
                    dq2 += d2
        return ds, dq1, dq2

    return step


@functools.cache
def walk_kernel(mode):
    """The sliding kernel of one vote policy (mode HARD, SOFT or BACKWARD; made once, at import).

    Thread t of T = threads runs the tasks task0 + t, task0 + t + T, ... below task1; a task is a tile of
    tile_rows x tile_cols output pixels of one image, visited in snake order (rows alternately left to
    right and right to left), so each step moves the window by `stride` columns, or at a row's end by
    `stride` rows, and a window is built from scratch once per tile (step_func): work per output pixel
    O(stride * K * voting pixels of one window column), holes free (skip_empty). The forward writes
    the entropy of each window into `out`; the backward reads the map's cotangent from `out` and
    accumulates the cotangents of the vote weights into h.adj_w (backward_rect says how).
    """
    rect = _RECTS[mode]
    step = step_func(mode)
    backward = mode == 2

    @wp.kernel
    def kernel(h: Window, radius: int, stride: int, marginal: int, tile_rows: int, tile_cols: int, task0: int,
               task1: int, threads: int, log_base: wp.float64, out: wp.array3d(dtype=Any)):
        t = wp.tid()
        prefix, codes, logs = h.prefix, h.codes, h.logs
        height, width = h.height, h.width
        hb = t * h.t_stride
        unit = h.unit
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
            gp = wp.float64(0.0)
            for oy in range(r0, r1):
                j = int(0)
                while j < x1 - x0:
                    ox = snake_col(oy, r0, j, x0, x1)
                    nl, nr, nt, nb = window_at(oy, ox, stride, radius, height, width)
                    ds, d1, d2 = wp.static(step)(h, prefix, codes, hb, slot, gp, c0, cl, cr, yt, yb, nl, nr, nt, nb)
                    total += ds
                    q1 += d1
                    q2 += d2
                    cl, cr, yt, yb = nl, nr, nt, nb
                    if wp.static(backward):
                        if total > 0:
                            gp = gp + wp.float64(out[n, oy, ox]) / (wp.float64(total) * log_base)
                    else:
                        hv = entropy_value(total, logs, wp.float64(q1) / unit, wp.float64(q2) / unit, marginal,
                                           log_base)
                        out[n, oy, ox] = out.dtype(hv)
                    j += 1
                    if total == 0:  # holes and masked areas: jump over the steps whose windows stay empty
                        j, cl, cr = skip_empty(prefix, height, width, c0, n, oy, r0, j, x0, x1, stride, radius, cl,
                                               cr, yt, yb, wp.static(0 if backward else 1), out)
            wp.static(rect)(h, prefix, codes, hb, slot, gp, c0, cl, cr, yt, yb, -1)  # the histogram empty again
            task += threads

    return kernel


for _t in (wp.float32, wp.float64):
    _f3 = wp.array3d(dtype=_t)
    for _mode in (HARD, SOFT, BACKWARD):
        wp.overload(walk_kernel(int(_mode)), [Window] + [int] * 8 + [wp.float64, _f3])
