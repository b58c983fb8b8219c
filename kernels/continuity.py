"""Continuity stage, Warp: windowed entropy over the centre's own layer of cloth only.

Mirrors reference/continuity.py. A pixel q of the window of centre p votes in p's histogram only if
  connected - q is reached from p by 4-neighbour steps inside the window, each step between two
              voting pixels whose depths differ by at most factor x their mean depth;
  depth     - |z_q - z_p| <= tolerance.
A centre that casts no vote scores 0.

`continuity_kernel`: a centre whose window (clipped to the image) has no pixel without a vote and no
cut step inside it (connected mode), or whose window depths all lie within the tolerance (depth
mode), has the whole window as its layer: it takes the plain windowed entropy (entropy.py's sliding
pass, O(w) per pixel), found by integral images of the holes and cut steps (`defects_kernel`) and a
separable window range of the depth (`window_range_kernel`); on a cloth frame that is most of the
centres. Every other centre gets a thread that owns one centre at a time and private scratch: a
queue of w^2 window offsets, a w^2 "seen" map and a histogram (`layer_sums` reads and clears it).
Connected mode is a breadth-first search from the centre (the least fixed point that the reference reaches by repeated 4-neighbour steps: the same set); its
queue is then the member list, which builds the histogram, sums c log c over the bins it touched and
clears the scratch again (so each centre costs O(w^2 K), whatever the bin count). Hard counts are
int32 and Q = sum c log c an int64 fixed-point sum (as entropy.py: exact, independent of the order);
soft counts are float64.

`continuity_backward_kernel` (soft votes): with the members fixed (a discrete choice: no gradient
through the depth), dH/dc_b = -(log c_b + 1) / (S log base) for c_b > 0 and 0 for an empty bin (the
JAX backend's double where; the max(H, 0) clamp taken as the identity, as entropy.py does); a thread
redoes one centre's search and adds g * dH/dc_b to each member vote's cotangent (atomically: windows
overlap). descriptors.chain_kernel carries those to the angles.
"""
import functools
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from . import camera, entropy, pipeline
from ._runtime import (DEFAULT, FLOATS, angles_vjp, check_jax_device, float_dtype, is_jax, jax_callable,
                       resolve_device, to_warp, wp)
from .descriptors import chain_to_angles, out_shape, vote_slots
from .entropy_engine import q_unit, qtable_kernel

wp.set_module_options({"enable_backward": False, "fuse_fp": False})

MODES = {"connected": 0, "depth": 1}
# A fixed bound on the scratch of one CUDA launch (threads x (w^2 x 5 + n_codes x 8) bytes): a
# thread per task up to it, so a large batch cannot ask for more device memory than this.
SCRATCH_BYTES = 512 * 2**20


@wp.func
def step_allowed(z: wp.array3d(dtype=Any), codes: wp.array4d(dtype=wp.int32), n: int, ay: int, ax: int,
                 by: int, bx: int, factor: Any):
    """Both pixels vote and |z_a - z_b| <= factor (z_a + z_b) / 2 (the reference's `links`, in the
    depth's float type)."""
    if codes[n, by, bx, 0] < 0:
        return False
    a = z[n, ay, ax]
    b = z[n, by, bx]
    return wp.abs(a - b) <= factor * (a + b) * type(a)(0.5)


@wp.func
def gather_members(codes: wp.array4d(dtype=wp.int32), z: wp.array3d(dtype=Any), n: int, y: int, x: int,
                   radius: int, mode: int, factor: Any, tolerance: Any,
                   queue: wp.array2d(dtype=wp.int32), seen: wp.array2d(dtype=wp.uint8), t: int):
    """The members of centre (y, x)'s window (0 if the centre casts no vote), listed as window offsets
    oy * w + ox in queue[:count, t]; returns count. seen[:, t] is left set at the members."""
    w = 2 * radius + 1
    h = codes.shape[1]
    wd = codes.shape[2]
    if codes[n, y, x, 0] < 0:
        return int(0)
    top = y - radius
    left = x - radius
    count = int(0)
    if mode == 1:
        zc = z[n, y, x]
        for oy in range(w):
            yy = top + oy
            if yy >= 0 and yy < h:
                for ox in range(w):
                    xx = left + ox
                    if xx >= 0 and xx < wd:
                        if codes[n, yy, xx, 0] >= 0 and wp.abs(z[n, yy, xx] - zc) <= tolerance:
                            queue[count, t] = oy * w + ox
                            seen[oy * w + ox, t] = wp.uint8(1)
                            count += 1
        return count
    queue[0, t] = radius * w + radius
    seen[radius * w + radius, t] = wp.uint8(1)
    count = int(1)
    head = int(0)
    while head < count:
        q = queue[head, t]
        head += 1
        qy = q // w
        qx = q - qy * w
        ay = top + qy
        ax = left + qx
        for d in range(4):
            ny = qy
            nx = qx
            if d == 0:
                nx = qx + 1
            elif d == 1:
                nx = qx - 1
            elif d == 2:
                ny = qy + 1
            else:
                ny = qy - 1
            by = top + ny
            bx = left + nx
            if ny >= 0 and ny < w and nx >= 0 and nx < w and by >= 0 and by < h and bx >= 0 and bx < wd:
                o = ny * w + nx
                if seen[o, t] == wp.uint8(0):
                    if step_allowed(z, codes, n, ay, ax, by, bx, factor):
                        seen[o, t] = wp.uint8(1)
                        queue[count, t] = o
                        count += 1
    return count


@wp.func
def entropy_of(total: int, q1: wp.float64, q2: wp.float64, marginal: int, log_base: wp.float64):
    """Sum over the one (joint) or two (marginal) histograms of max(log S - Q / S, 0) / log(base)."""
    zero = wp.float64(0.0)
    if total <= 0:
        return zero
    s = wp.float64(total)
    ls = wp.log(s)
    h = wp.max(ls - q1 / s, zero) / log_base
    if marginal != 0:
        h = h + wp.max(ls - q2 / s, zero) / log_base
    return h


@wp.kernel
def defects_kernel(codes: wp.array4d(dtype=wp.int32), z: wp.array3d(dtype=Any), factor: Any,
                   integral: wp.array3d(dtype=wp.vec3i)):
    """integral[n, r + 1, c + 1] = (pixel casts no vote, its step right is cut, its step down is cut),
    a step being cut when both pixels vote and the depth jump is too large; prefix-summed next."""
    n, r, c = wp.tid()
    h = codes.shape[1]
    w = codes.shape[2]
    hole = int(0)
    cut_r = int(0)
    cut_d = int(0)
    if codes[n, r, c, 0] < 0:
        hole = 1
    else:
        if c + 1 < w and codes[n, r, c + 1, 0] >= 0 and not step_allowed(z, codes, n, r, c, r, c + 1, factor):
            cut_r = 1
        if r + 1 < h and codes[n, r + 1, c, 0] >= 0 and not step_allowed(z, codes, n, r, c, r + 1, c, factor):
            cut_d = 1
    integral[n, r + 1, c + 1] = wp.vec3i(hole, cut_r, cut_d)


@wp.kernel
def prefix_rows_kernel(integral: wp.array3d(dtype=wp.vec3i)):
    n, r = wp.tid()
    for c in range(1, integral.shape[2]):
        integral[n, r, c] = integral[n, r, c] + integral[n, r, c - 1]


@wp.kernel
def prefix_cols_kernel(integral: wp.array3d(dtype=wp.vec3i)):
    n, c = wp.tid()
    for r in range(1, integral.shape[1]):
        integral[n, r, c] = integral[n, r, c] + integral[n, r - 1, c]


@wp.kernel
def window_range_kernel(z: wp.array3d(dtype=Any), radius: int, along_rows: int, lo_in: wp.array3d(dtype=wp.float64),
                        hi_in: wp.array3d(dtype=wp.float64), lo: wp.array3d(dtype=wp.float64),
                        hi: wp.array3d(dtype=wp.float64)):
    """One separable pass of the window's depth range: along the row (along_rows 0, from z) or the
    column (along_rows 1, from the first pass), clipped to the image. float64 holds float32 depths
    exactly, so the depth-mode test below is the reference's own comparison."""
    n, r, c = wp.tid()
    h = z.shape[1]
    w = z.shape[2]
    a = wp.float64(z[n, r, c])
    b = a
    if along_rows == 0:
        for cc in range(wp.max(c - radius, 0), wp.min(c + radius + 1, w)):
            v = wp.float64(z[n, r, cc])
            a = wp.min(a, v)
            b = wp.max(b, v)
    else:
        a = lo_in[n, r, c]
        b = hi_in[n, r, c]
        for rr in range(wp.max(r - radius, 0), wp.min(r + radius + 1, h)):
            a = wp.min(a, lo_in[n, rr, c])
            b = wp.max(b, hi_in[n, rr, c])
    lo[n, r, c] = a
    hi[n, r, c] = b


@wp.func
def box(integral: wp.array3d(dtype=wp.vec3i), n: int, r0: int, r1: int, c0: int, c1: int):
    """Sum over rows [r0, r1) x columns [c0, c1) (empty when r1 <= r0 or c1 <= c0)."""
    if r1 <= r0 or c1 <= c0:
        return wp.vec3i(0, 0, 0)
    return integral[n, r1, c1] - integral[n, r0, c1] - integral[n, r1, c0] + integral[n, r0, c0]


@wp.func
def whole_window(integral: wp.array3d(dtype=wp.vec3i), n: int, y: int, x: int, radius: int):
    """Whether every pixel of the window (clipped to the image) votes and no step inside it is cut:
    then the centre's layer is the whole window."""
    h = integral.shape[1] - 1
    w = integral.shape[2] - 1
    y0 = wp.max(y - radius, 0)
    y1 = wp.min(y + radius + 1, h)
    x0 = wp.max(x - radius, 0)
    x1 = wp.min(x + radius + 1, w)
    return (box(integral, n, y0, y1, x0, x1)[0] == 0 and box(integral, n, y0, y1, x0, x1 - 1)[1] == 0
            and box(integral, n, y0, y1 - 1, x0, x1)[2] == 0)


@wp.func
def member_pixel(o: int, y: int, x: int, radius: int):
    """Image (row, column) of window offset o = oy * w + ox of the window of side w = 2 radius + 1
    centred on (y, x)."""
    w = 2 * radius + 1
    oy = o // w
    return y - radius + oy, x - radius + o - oy * w


@wp.func
def task_pixel(task: int, grid: wp.array3d(dtype=wp.float64), stride: int):
    """(image, output row, output column, centre row, centre column) of task index `task` of the output
    grid (image-major, then rows)."""
    n_rows = grid.shape[1]
    n_cols = grid.shape[2]
    n = task // (n_rows * n_cols)
    rest = task - n * n_rows * n_cols
    oy = rest // n_cols
    ox = rest - oy * n_cols
    return n, oy, ox, oy * stride, ox * stride


@wp.func
def layer_sums(codes: wp.array4d(dtype=wp.int32), n: int, y: int, x: int, radius: int, m: int, hard: int,
               split: int, table: wp.array(dtype=wp.int64), unit: wp.float64, queue: wp.array2d(dtype=wp.int32),
               seen: wp.array2d(dtype=wp.uint8), counts: wp.array2d(dtype=wp.int32),
               hist: wp.array2d(dtype=wp.float64), t: int):
    """(Q1, Q2): sum c log c over the bins that the m members in queue[:m, t] voted in, for the codes
    below `split` and the others; each touched bin is read once and cleared, and so is the seen map.
    Hard counts take c log c from `table` (fixed point, unit `unit`), soft ones from wp.log."""
    iq1 = wp.int64(0)
    iq2 = wp.int64(0)
    q1 = wp.float64(0.0)
    q2 = wp.float64(0.0)
    for i in range(m):
        o = queue[i, t]
        seen[o, t] = wp.uint8(0)
        yy, xx = member_pixel(o, y, x, radius)
        for k in range(codes.shape[3]):
            b = codes[n, yy, xx, k]
            if hard != 0:
                ci = counts[b, t]
                if ci != 0:
                    if b < split:
                        iq1 += table[ci]
                    else:
                        iq2 += table[ci]
                    counts[b, t] = 0
            else:
                c = hist[b, t]
                if c != wp.float64(0.0):
                    v = wp.float64(0.0)
                    if c > wp.float64(0.0):
                        v = c * wp.log(c)
                    if b < split:
                        q1 += v
                    else:
                        q2 += v
                    hist[b, t] = wp.float64(0.0)
    if hard != 0:
        q1 = wp.float64(iq1) / unit
        q2 = wp.float64(iq2) / unit
    return q1, q2


@wp.kernel
def continuity_kernel(codes: wp.array4d(dtype=wp.int32), weights: wp.array4d(dtype=wp.float64),
                      z: wp.array3d(dtype=Any), radius: int, stride: int, mode: int, factor: Any,
                      tolerance: Any, hard: int, split: int, marginal: int, log_base: wp.float64,
                      table: wp.array(dtype=wp.int64), unit: wp.float64, queue: wp.array2d(dtype=wp.int32),
                      seen: wp.array2d(dtype=wp.uint8), counts: wp.array2d(dtype=wp.int32),
                      hist: wp.array2d(dtype=wp.float64), integral: wp.array3d(dtype=wp.vec3i),
                      plain: wp.array3d(dtype=Any), zlo: wp.array3d(dtype=wp.float64),
                      zhi: wp.array3d(dtype=wp.float64), fast: int, out: wp.array3d(dtype=wp.float64)):
    """Thread t runs the centres t, t + T, ... (T = queue.shape[1]); see the module docstring. Its
    scratch is column t of queue, seen, counts and hist: neighbouring threads (neighbouring centres)
    touch the same bins and offsets, so on CUDA those accesses coalesce."""
    t = wp.tid()
    for task in range(t, out.shape[0] * out.shape[1] * out.shape[2], queue.shape[1]):
        n, oy, ox, y, x = task_pixel(task, out, stride)
        if fast != 0:
            whole = whole_window(integral, n, y, x, radius)
            if whole and mode == 1:  # every depth of the window within the tolerance of the centre's
                zc = z[n, y, x]
                whole = (wp.abs(type(zc)(zhi[n, y, x]) - zc) <= tolerance
                         and wp.abs(type(zc)(zlo[n, y, x]) - zc) <= tolerance)
            if whole:  # the layer is the whole window: the plain windowed entropy (entropy.py)
                out[n, oy, ox] = wp.float64(plain[n, oy, ox])
                continue
        m = gather_members(codes, z, n, y, x, radius, mode, factor, tolerance, queue, seen, t)
        for i in range(m):  # build the histogram
            yy, xx = member_pixel(queue[i, t], y, x, radius)
            for k in range(codes.shape[3]):
                b = codes[n, yy, xx, k]
                if hard != 0:
                    counts[b, t] = counts[b, t] + 1
                else:
                    hist[b, t] = hist[b, t] + weights[n, yy, xx, k]
        q1, q2 = layer_sums(codes, n, y, x, radius, m, hard, split, table, unit, queue, seen, counts, hist, t)
        out[n, oy, ox] = entropy_of(m, q1, q2, marginal, log_base)


@wp.kernel
def continuity_backward_kernel(codes: wp.array4d(dtype=wp.int32), weights: wp.array4d(dtype=wp.float64),
                               z: wp.array3d(dtype=Any), grad: wp.array3d(dtype=wp.float64), radius: int,
                               stride: int, mode: int, factor: Any, tolerance: Any,
                               log_base: wp.float64, queue: wp.array2d(dtype=wp.int32),
                               seen: wp.array2d(dtype=wp.uint8), hist: wp.array2d(dtype=wp.float64),
                               adj_w: wp.array4d(dtype=wp.float64)):
    """Soft votes: adj_w[q, k] += g(p) dH(p)/dc_b over the centres p whose layer holds q (b = q's code k)."""
    t = wp.tid()
    for task in range(t, grad.shape[0] * grad.shape[1] * grad.shape[2], queue.shape[1]):
        n, oy, ox, y, x = task_pixel(task, grad, stride)
        m = gather_members(codes, z, n, y, x, radius, mode, factor, tolerance, queue, seen, t)
        for i in range(m):
            yy, xx = member_pixel(queue[i, t], y, x, radius)
            for k in range(codes.shape[3]):
                b = codes[n, yy, xx, k]
                hist[b, t] = hist[b, t] + weights[n, yy, xx, k]
        g = grad[n, oy, ox]
        scale = wp.float64(0.0)
        if m > 0:
            scale = g / (wp.float64(m) * log_base)
        for i in range(m):
            yy, xx = member_pixel(queue[i, t], y, x, radius)
            for k in range(codes.shape[3]):
                c = hist[codes[n, yy, xx, k], t]
                if c > wp.float64(0.0):
                    wp.atomic_add(adj_w, n, yy, xx, k, -scale * (wp.log(c) + wp.float64(1.0)))
        for i in range(m):  # clear the scratch for the next centre
            o = queue[i, t]
            seen[o, t] = wp.uint8(0)
            yy, xx = member_pixel(o, y, x, radius)
            for k in range(codes.shape[3]):
                hist[codes[n, yy, xx, k], t] = wp.float64(0.0)


@wp.kernel
def cast_kernel(a: wp.array3d(dtype=wp.float64), out: wp.array3d(dtype=wp.float32)):
    n, i, j = wp.tid()
    out[n, i, j] = wp.float32(a[n, i, j])


@wp.kernel
def to_f64_kernel(a: wp.array3d(dtype=wp.float32), out: wp.array3d(dtype=wp.float64)):
    n, i, j = wp.tid()
    out[n, i, j] = wp.float64(a[n, i, j])


for _t in (wp.float32, wp.float64):
    _i4, _d4, _f3 = wp.array4d(dtype=wp.int32), wp.array4d(dtype=wp.float64), wp.array3d(dtype=_t)
    _i2, _u2, _d2 = wp.array2d(dtype=wp.int32), wp.array2d(dtype=wp.uint8), wp.array2d(dtype=wp.float64)
    _d3, _f64 = wp.array3d(dtype=wp.float64), wp.float64
    _v3 = wp.array3d(dtype=wp.vec3i)
    wp.overload(continuity_kernel, [_i4, _d4, _f3, int, int, int, _t, _t, int, int, int, _f64,
                                    wp.array(dtype=wp.int64), _f64, _i2, _u2, _i2, _d2, _v3, _f3, _d3, _d3, int,
                                    _d3])
    wp.overload(defects_kernel, [_i4, _f3, _t, _v3])
    wp.overload(window_range_kernel, [_f3, int, int, _d3, _d3, _d3, _d3])
    wp.overload(continuity_backward_kernel, [_i4, _d4, _f3, _d3, int, int, int, _t, _t, _f64, _i2, _u2, _d2, _d4])


# ----------------------------------------------------------------------------------- host side


def _threads(device, n_tasks, per_thread_bytes):
    """Threads of one launch: 1 on the CPU (Warp runs a launch's threads one after another), else as
    many as tasks while the scratch fits in SCRATCH_BYTES."""
    if device.is_cpu:
        return 1
    return max(1, min(n_tasks, SCRATCH_BYTES // per_thread_bytes))


def _as_f64(a):
    if a.dtype == wp.float64:
        return a
    out = wp.empty(a.shape, dtype=wp.float64, device=a.device)
    wp.launch(to_f64_kernel, dim=a.shape, inputs=[a], outputs=[out], device=a.device)
    return out


def continuity_map(inc, az, ok, z, *, window, bins, voting, joint, base, stride, inclination_range, polar_cap,
                   continuity, continuity_factor, continuity_tolerance, out=None):
    """[N, H, W] wp.arrays (angles, uint8 validity, depth in metres) -> [N, H', W'] entropy map (float64,
    or written into `out` in its float type)."""
    dev = inc.device
    codes, weights, n_codes, split = vote_slots(inc, az, ok, bins, voting, joint, inclination_range, polar_cap)
    shape = out_shape(inc.shape, stride)
    n_tasks = int(np.prod(shape))
    hard = voting == "hard"
    w2 = window * window
    threads = _threads(dev, n_tasks, w2 * 5 + n_codes * (4 if hard else 8))
    queue = wp.empty((w2, threads), dtype=wp.int32, device=dev)
    seen = wp.zeros((w2, threads), dtype=wp.uint8, device=dev)
    counts = wp.zeros((n_codes if hard else 1, threads), dtype=wp.int32, device=dev)
    hist = wp.zeros((1 if hard else n_codes, threads), dtype=wp.float64, device=dev)
    unit = q_unit(window)
    table = wp.empty(w2 + 1, dtype=wp.int64, device=dev)
    wp.launch(qtable_kernel, dim=table.shape, inputs=[wp.float64(unit)], outputs=[table], device=dev)
    n, h, w = inc.shape
    integral = wp.zeros((n, h + 1, w + 1), dtype=wp.vec3i, device=dev)
    wp.launch(defects_kernel, dim=inc.shape, inputs=[codes, z, z.dtype(continuity_factor)], outputs=[integral],
              device=dev)
    wp.launch(prefix_rows_kernel, dim=(n, h + 1), inputs=[integral], device=dev)
    wp.launch(prefix_cols_kernel, dim=(n, w + 1), inputs=[integral], device=dev)
    plain = entropy.entropy_map(inc, az, ok, window=window, bins=bins, voting=voting, joint=joint, base=base,
                                stride=stride, inclination_range=inclination_range, polar_cap=polar_cap)
    zlo, zhi = (wp.zeros((1, 1, 1), dtype=wp.float64, device=dev) for _ in range(2))
    if continuity == "depth":
        lo1, hi1, zlo, zhi = (wp.empty(inc.shape, dtype=wp.float64, device=dev) for _ in range(4))
        r = window // 2
        wp.launch(window_range_kernel, dim=inc.shape, inputs=[z, r, 0, lo1, hi1], outputs=[lo1, hi1], device=dev)
        wp.launch(window_range_kernel, dim=inc.shape, inputs=[z, r, 1, lo1, hi1], outputs=[zlo, zhi], device=dev)
    res = wp.empty(shape, dtype=wp.float64, device=dev)
    wp.launch(continuity_kernel, dim=threads,
              inputs=[codes, weights, z, window // 2, stride, MODES[continuity],
                      z.dtype(continuity_factor), z.dtype(continuity_tolerance), int(hard), split,
                      0 if joint else 1, wp.float64(math.log(base)), table, wp.float64(unit)],
              outputs=[queue, seen, counts, hist, integral, plain, zlo, zhi, 1, res], device=dev)
    if out is None or out.dtype == wp.float64:
        if out is not None:
            wp.copy(out, res)
            return out
        return res
    wp.launch(cast_kernel, dim=shape, inputs=[res], outputs=[out], device=dev)
    return out


def continuity_map_backward(inc, az, ok, z, grad, *, window, bins, voting, joint, base, stride, inclination_range,
                            polar_cap, continuity, continuity_factor, continuity_tolerance, adj_inc=None,
                            adj_az=None):
    """Cotangents of the angles of a soft-voted continuity map, given the map's cotangent `grad`."""
    dev = inc.device
    codes, weights, n_codes, split = vote_slots(inc, az, ok, bins, voting, joint, inclination_range, polar_cap)
    n_tasks = int(np.prod(grad.shape))
    w2 = window * window
    threads = _threads(dev, n_tasks, w2 * 5 + n_codes * 8)
    queue = wp.empty((w2, threads), dtype=wp.int32, device=dev)
    seen = wp.zeros((w2, threads), dtype=wp.uint8, device=dev)
    hist = wp.zeros((n_codes, threads), dtype=wp.float64, device=dev)
    adj_w = wp.zeros(codes.shape, dtype=wp.float64, device=dev)
    wp.launch(continuity_backward_kernel, dim=threads,
              inputs=[codes, weights, z, _as_f64(grad), window // 2, stride, MODES[continuity],
                      z.dtype(continuity_factor), z.dtype(continuity_tolerance), wp.float64(math.log(base))],
              outputs=[queue, seen, hist, adj_w], device=dev)
    return chain_to_angles(inc, az, ok, adj_w, bins, joint, inclination_range, polar_cap, adj_inc, adj_az)


def _opts(window, bins, voting, joint, base, stride, inclination_range, polar_cap, continuity, continuity_factor,
          continuity_tolerance):
    return dict(window=int(window), bins=(int(bins[0]), int(bins[1])), voting=voting, joint=bool(joint),
                base=float(base), stride=int(stride),
                inclination_range=(float(inclination_range[0]), float(inclination_range[1])),
                polar_cap=float(polar_cap), continuity=continuity, continuity_factor=float(continuity_factor),
                continuity_tolerance=float(continuity_tolerance))


@functools.cache
def _continuity_jax_fn(dtype, opts):
    """custom_vjp (inc, az, ok, z) -> [N, H', W'] map; no gradient through z (the layers). opts: the
    sorted (name, value) pairs of _opts."""
    opts = dict(opts)
    f3 = wp.array3d(dtype=FLOATS[dtype][0])
    u8 = wp.array3d(dtype=wp.uint8)

    def continuous_entropy_ffi(inc: f3, az: f3, ok: u8, z: f3, out: f3):
        continuity_map(inc, az, ok, z, out=out, **opts)

    def continuous_entropy_backward_ffi(inc: f3, az: f3, ok: u8, z: f3, grad: f3, adj_inc: f3, adj_az: f3):
        continuity_map_backward(inc, az, ok, z, grad, adj_inc=adj_inc, adj_az=adj_az, **opts)

    return angles_vjp(jax_callable(continuous_entropy_ffi),
                      jax_callable(continuous_entropy_backward_ffi, num_outputs=2),
                      lambda shape: out_shape(shape, opts["stride"]), opts["voting"] == "hard")


def continuous_wrinkledness(depth, *, intrinsics, mask=None, normal_method, normal_window, depth_change_factor,
                            window, bins, voting, joint, base, stride, inclination_range, polar_cap, continuity,
                            continuity_factor, continuity_tolerance, device=None, config=DEFAULT):
    """Wrinkledness over the centre's layer (see wrinkle_jax.continuous_wrinkledness; options validated;
    `config`: how the kernels run, _runtime.Config, no effect on the result).

    Returns:
      [..., H', W'] in the depth's float type (float32 for uint16); NumPy or JAX like the input; for JAX
      input differentiable in the depth through soft votes (none through the layers).
    """
    normal_opts = (tuple(float(v) for v in intrinsics), normal_method, int(normal_window), float(depth_change_factor))
    opts = _opts(window, bins, voting, joint, base, stride, inclination_range, polar_cap, continuity,
                 continuity_factor, continuity_tolerance)
    if is_jax(depth, mask):
        check_jax_device(device)
        z, single = camera.batch_jax(depth)
        inc, az = pipeline.angles_from_depth_jax(z, normal_opts, config)
        ok = jnp.isfinite(inc) & jnp.isfinite(az)
        if mask is not None:
            ok = ok & camera.mask_jax(mask, ok.shape, single)
        fn = _continuity_jax_fn(np.dtype(z.dtype), tuple(sorted(opts.items())))
        out = fn(inc, az, ok.astype(jnp.uint8), jax.lax.stop_gradient(z))
        return out[0] if single else out
    dev = resolve_device(device)
    z, ok, single = camera.batch_np(depth, mask)
    dt = float_dtype(z.dtype)
    zw = to_warp(z, dt, dev)
    inc, az = pipeline.angles_from_depth(zw, *normal_opts, config=config)
    ok_w = to_warp(ok, np.uint8, dev)
    out = wp.empty(out_shape(z.shape, stride), dtype=FLOATS[dt][0], device=dev)
    out = continuity_map(inc, az, ok_w, zw, out=out, **opts).numpy()
    return out[0] if single else out
