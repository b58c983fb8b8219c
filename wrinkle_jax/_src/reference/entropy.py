"""Histograms/entropy stage, NumPy reference: votes -> windowed histogram -> Shannon entropy map.

For a window holding counts c_b (total S = sum_b c_b) the entropy is

    H = -sum_b (c_b / S) log(c_b / S) = log S - (1 / S) sum_b c_b log c_b,

so only sum_b c_b log c_b per window is needed. Each bin's counts come from a box sum (an integral
image) of that bin's vote image. Bins that hold no vote are skipped, and each bin's work is limited to
the bounding box of its votes grown by the window radius (outside it the bin's count is 0): a normal
orientation occurs in few places of a cloth, so this keeps the exact reference usable on full frames.

`angle_entropy` is the whole stage for one image, with its own masking and vote assembly, so the
backends are checked against a specification that shares none of their code. Bins, voting, the polar
cap and the window semantics are described in docs/conventions.md.
"""
from __future__ import annotations

import numpy as np

from . import angles


# A bin count at or below this is no vote (the spec, for every backend): the integral image leaves
# round-off of about 1e-13 in empty bins; a real soft-vote share that small adds at most 2.1e-8 to the
# window's sum of c log c. JAX (jax_impl.entropy) and Warp (kernels/entropy_engine.py) apply it too.
COUNT_FLOOR = 1e-9


def strided_grid(n, stride):
    return np.arange(0, n, stride)


def integral_image(img):
    """[h, w] -> [h + 1, w + 1] float64 summed-area table (row 0 and column 0 are zeros)."""
    out = np.zeros((img.shape[0] + 1, img.shape[1] + 1), np.float64)
    out[1:, 1:] = np.cumsum(np.cumsum(img, axis=0, dtype=np.float64), axis=1)
    return out


def box_from_integral(integral, window, rows, cols, origin=(0, 0)):
    """Sums over the window x window boxes centred on (rows, cols), zero outside the image.

    Args:
      integral: `integral_image` of the part of a larger image whose top-left pixel is `origin`.
      rows, cols: image coordinates of the window centres.

    Returns:
      [len(rows), len(cols)] float64.
    """
    h, w = integral.shape[0] - 1, integral.shape[1] - 1
    r = window // 2
    rows, cols = rows - origin[0], cols - origin[1]
    r0, r1 = np.clip(rows - r, 0, h), np.clip(rows + r + 1, 0, h)
    c0, c1 = np.clip(cols - r, 0, w), np.clip(cols + r + 1, 0, w)
    return integral[r1][:, c1] - integral[r0][:, c1] - integral[r1][:, c0] + integral[r0][:, c0]


def box_sum(img, window, stride):
    """Sum of img [H, W] over the window centred on every stride-th pixel: [ceil(H / s), ceil(W / s)]."""
    h, w = img.shape
    return box_from_integral(integral_image(img), window, strided_grid(h, stride), strided_grid(w, stride))


def sum_clogc_multi(codes, weights, n_codes, windows, stride):
    """sum over bins of c log c for the histogram of every window side in `windows`: [S, H', W'].

    Args:
      codes: [K, H, W] ints in [0, n_codes); weights: [K, H, W] (0 = no vote).
      windows: odd window sides; each bin's integral image serves all of them.
    """
    k, h, w = codes.shape
    flat_pix = np.broadcast_to(np.arange(h * w).reshape(h, w), codes.shape).ravel()
    flat_code = codes.ravel()
    flat_w = weights.astype(np.float64).ravel()
    keep = flat_w != 0
    flat_pix, flat_code, flat_w = flat_pix[keep], flat_code[keep], flat_w[keep]
    order = np.argsort(flat_code, kind="stable")
    flat_pix, flat_code, flat_w = flat_pix[order], flat_code[order], flat_w[order]
    starts = np.flatnonzero(np.r_[True, np.diff(flat_code) != 0]) if flat_code.size else np.array([], int)
    ends = np.r_[starts[1:], flat_code.size]
    acc = np.zeros((len(windows), len(strided_grid(h, stride)), len(strided_grid(w, stride))), np.float64)
    rad = max(windows) // 2
    for s, e in zip(starts, ends):
        pr, pc = np.divmod(flat_pix[s:e], w)
        ra, rb, ca, cb = pr.min(), pr.max() + 1, pc.min(), pc.max() + 1
        img = np.zeros((rb - ra, cb - ca), np.float64)
        np.add.at(img, (pr - ra, pc - ca), flat_w[s:e])
        integral = integral_image(img)
        # Output pixels whose window can reach a vote of this bin, on the stride grid.
        oi = np.arange(-(-max(ra - rad, 0) // stride), -(-min(rb + rad, h) // stride))
        oj = np.arange(-(-max(ca - rad, 0) // stride), -(-min(cb + rad, w) // stride))
        if oi.size == 0 or oj.size == 0:
            continue
        for si, win in enumerate(windows):
            c = box_from_integral(integral, win, oi * stride, oj * stride, origin=(ra, ca))
            # Round-off in the integral image can leave -1e-13 where a bin is empty.
            c = np.where(c > COUNT_FLOOR, c, 0.0)
            acc[si, oi[0] : oi[-1] + 1, oj[0] : oj[-1] + 1] += c * np.log(np.where(c > 0, c, 1.0))
    return acc


def sum_clogc(codes, weights, n_codes, window, stride):
    """sum over bins of c log c for the window histogram at every stride-th pixel: [H', W']."""
    return sum_clogc_multi(codes, weights, n_codes, (window,), stride)[0]


def entropy_from_sums(total, clogc, base):
    """H = log S - clogc / S, 0 for an empty window, in units of log(base)."""
    safe = np.where(total > 1e-9, total, 1.0)
    h = np.where(total > 1e-9, np.log(safe) - clogc / safe, 0.0)
    return np.maximum(h, 0.0) / np.log(base)


def windowed_entropy(vote_sets, valid, window, stride, base):
    """Sum of the windowed entropies of one or more histograms (one = joint, two = marginal).

    Args:
      vote_sets: list of ((codes, weights), n_codes).
      valid: [H, W] bool, the pixels that vote.

    Returns:
      [ceil(H / stride), ceil(W / stride)] float64 entropy map.
    """
    total = box_sum(valid.astype(np.float64), window, stride)
    out = 0.0
    for (codes, weights), n_codes in vote_sets:
        out = out + entropy_from_sums(total, sum_clogc(codes, weights, n_codes, window, stride), base)
    return out


def angle_entropy(inc, az, valid, *, window, bins, voting, joint, base, stride, inclination_range,
                  polar_cap):
    """Windowed entropy of the normal-angle histogram of one image (the stage's specification).

    A pixel votes only if it is in `valid` and both its angles are finite: a finite inclination with a
    NaN azimuth casts no vote (and does not count in the window's total) any more than a NaN
    inclination does.

    Args:
      inc, az: [H, W] inclination in radians (clamped into `inclination_range`'s edge bins) and azimuth
        in [-pi, pi) (circular); NaN where undefined.
      valid: [H, W] bool, or None for every pixel.
      window: odd side of the square window; stride: output every stride-th pixel.
      bins: (n_phi, n_theta); voting: "hard" or "soft"; joint: True for the 2-D histogram, False for
        H(inclination) + H(azimuth).
      base: logarithm base (e for nats); inclination_range: (lo, hi) radians; polar_cap: radians, 0 for
        none.

    Returns:
      [ceil(H / stride), ceil(W / stride)] float64 entropy map, 0 where a window holds no vote.
    """
    inc, az = np.asarray(inc), np.asarray(az)
    m = np.ones(inc.shape, bool) if valid is None else np.asarray(valid, bool)
    m = m & np.isfinite(inc) & np.isfinite(az)
    inc = np.where(m, inc, 0).astype(inc.dtype)
    az = np.where(m, az, 0).astype(az.dtype)
    if joint:
        codes, weights, n_codes = angles.joint_votes(inc, az, m, bins, inclination_range, voting, polar_cap)
        vote_sets = [((codes, weights), n_codes)]
    else:
        vote_sets = list(angles.marginal_votes(inc, az, m, bins, inclination_range, voting, polar_cap))
    return windowed_entropy(vote_sets, m, window, stride, base)
