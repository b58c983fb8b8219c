"""Multiscale stage, NumPy reference: wrinkledness at several support sizes, and the normal pyramid.

Two ways to get a coarse scale (paper section 1.1, figure 3: windows of 15, 33 and 65 pixels):
  windows - the same votes, larger windows. One pass over the bins serves every window: each bin's
            vote image and its integral image are built once, and each window only reads four
            corners of it per pixel;
  pyramid - the normal field averaged over 2 x 2 blocks per level (renormalised), and a window of
            about the same side on every level: a window of w pixels on level l covers w * 2^l
            pixels of the image. Level l holds 4^-l of the pixels, so the whole pyramid costs
            about 4/3 of its finest level, whatever the coarsest window.
Scales are combined by `combine_scales` (weighted geometric mean, arithmetic mean or maximum).
"""
from __future__ import annotations

import math

import numpy as np

from .entropy import box_from_integral, entropy_from_sums, integral_image, strided_grid, sum_clogc_multi


def pyramid_plan(windows, pyramid, min_window):
    """(level, window on that level) for every requested window, in the requested order.

    Without the pyramid every window runs on level 0. With it, window W goes to the coarsest level l
    where W / 2^l is still >= min_window, with the odd side nearest to W / 2^l (ties to the larger).
    """
    plan = []
    for w in windows:
        if not pyramid:
            plan.append((0, int(w)))
            continue
        level = 0
        while w / 2 ** (level + 1) >= min_window:
            level += 1
        x = w / 2**level
        lo = 2 * math.floor((x - 1) / 2) + 1  # the odd number at or below x
        side = lo if x - lo < lo + 2 - x else lo + 2
        plan.append((level, max(3, side)))
    return plan


def windowed_entropy_multi(vote_sets, valid, windows, stride, base):
    """Windowed entropy at every window of `windows` from one set of votes: [S, H', W'] float64."""
    h, w = valid.shape
    rows, cols = strided_grid(h, stride), strided_grid(w, stride)
    integral = integral_image(valid.astype(np.float64))
    totals = [box_from_integral(integral, win, rows, cols) for win in windows]
    out = 0.0
    for (codes, weights), n_codes in vote_sets:
        clogc = sum_clogc_multi(codes, weights, n_codes, windows, stride)
        out = out + np.stack([entropy_from_sums(t, c, base) for t, c in zip(totals, clogc)])
    return out


def downsample_normals(normals, ok):
    """One pyramid level: the mean of each 2 x 2 block's valid normals, renormalised.

    Args:
      normals: [H, W, 3] unit normals (any finite value where not ok); ok: [H, W] bool.

    Returns:
      (normals [ceil(H/2), ceil(W/2), 3], ok): ok where the block holds a valid normal and the mean
      is not the zero vector; (0, 0, -1) where not ok.
    """
    h, w = ok.shape
    ph, pw = h % 2, w % 2
    n = np.pad(np.where(ok[..., None], normals, 0), ((0, ph), (0, pw), (0, 0)))
    o = np.pad(ok, ((0, ph), (0, pw)))
    s = n[0::2, 0::2] + n[1::2, 0::2] + n[0::2, 1::2] + n[1::2, 1::2]
    cnt = o[0::2, 0::2] | o[1::2, 0::2] | o[0::2, 1::2] | o[1::2, 1::2]
    norm = np.sqrt(np.sum(s * s, axis=-1, keepdims=True))
    ok2 = cnt & (norm[..., 0] > 0)
    out = s / np.where(norm > 0, norm, 1)
    return np.where(ok2[..., None], out, np.array([0, 0, -1], normals.dtype)).astype(normals.dtype), ok2


def upsample_to_grid(level_map, level, shape, stride):
    """A level's map read at the output grid: out[i, j] = map[(i stride) >> level, (j stride) >> level]."""
    rows = strided_grid(shape[0], stride) >> level
    cols = strided_grid(shape[1], stride) >> level
    return level_map[rows][:, cols]


def entropy_bound(n_codes_list, votes_list, window, base):
    """The largest entropy a window of `window` pixels can hold: sum over its histograms of
    log min(bins, votes x window^2), votes being the bins one pixel's vote can touch (1 hard; soft: 2
    per axis, plus the polar cap bin)."""
    return sum(math.log(min(n, k * window * window)) for n, k in zip(n_codes_list, votes_list)) / math.log(base)


# Scales below this fraction of their bound count as 0 in the geometric mean: the round-off of a
# window whose votes all share one bin (~1e-16 in float64, ~1e-7 in float32) would otherwise be
# raised to a small power and come out as a visible value.
GEOMETRIC_ZERO = 1e-6


def combine_scales(maps, method, weights, bounds):
    """Combine a stack [..., S, H, W] into one map [..., H, W].

    Each scale is first divided by its bound (its largest possible entropy), so every scale lies in
    [0, 1]; `weights` sum to 1.
      geometric - prod_s m_s ** w_s: high only where every scale is high (a wrinkle large enough to
                  fill the coarse windows that also has fine structure); 0 where any scale is 0
                  (below GEOMETRIC_ZERO);
                  the argmax does not depend on the bounds (they scale the map by a constant);
      mean      - sum_s w_s m_s;
      max       - max_s m_s (weights ignored): high where any scale is high.
    """
    m = maps / np.asarray(bounds, maps.dtype)[:, None, None]
    wts = np.asarray(weights, maps.dtype)[:, None, None]
    if method == "max":
        return np.max(m, axis=-3)
    if method == "mean":
        return np.sum(wts * m, axis=-3)
    nz = m > GEOMETRIC_ZERO
    pos = np.all(nz, axis=-3)
    logs = np.log(np.where(nz, m, 1))
    return np.where(pos, np.exp(np.sum(wts * logs, axis=-3)), 0)
