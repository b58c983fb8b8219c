"""Entropy stage, Warp: the column vote lists of the sliding windows and the chain rule back to the angles.

`column_votes_kernel` writes, for every image column, its voting pixels compacted in row order (K vote
slots each: K = 1 or 2 hard, 4 soft, +1 polar cap; angles.py) and a prefix count per row, so the votes
of any run of rows of a column are one contiguous run: holes and masked pixels cost nothing later.
`soft_chain_kernel` turns the cotangents of the vote weights into those of the angles.
"""
import math
from typing import Any

from . import angles as ang
from ._runtime import wp

wp.set_module_options({"enable_backward": False, "fuse_fp": False})


@wp.func
def votes(inc: wp.array3d(dtype=Any), az: wp.array3d(dtype=Any), ok: wp.array3d(dtype=wp.uint8), n: int, r: int,
          c: int):
    """Whether pixel (n, r, c) casts a vote: inside the mask and both angles finite."""
    return ok[n, r, c] != wp.uint8(0) and wp.isfinite(inc[n, r, c]) and wp.isfinite(az[n, r, c])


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


for _t, _b in ((wp.float32, ang.Binning32), (wp.float64, ang.Binning64)):
    _f3 = wp.array3d(dtype=_t)
    _u8 = wp.array3d(dtype=wp.uint8)
    _i1 = wp.array(dtype=wp.int32)
    _l1 = wp.array(dtype=wp.int64)
    _d1 = wp.array(dtype=wp.float64)
    _f64 = wp.float64
    wp.overload(column_votes_kernel, [_f3, _f3, _u8, _b, int, int, int, int, int, int, _f64, int, _i1, _i1, _l1])
    wp.overload(soft_chain_kernel, [_f3, _f3, _u8, _b, int, int, int, int, _f64, _f64, _f64, int, _i1, _d1, _f3, _f3])
