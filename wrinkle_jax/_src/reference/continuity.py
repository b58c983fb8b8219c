"""Continuity stage, NumPy reference: windowed entropy over the centre's own layer of cloth only.

The paper's fourth experiment merged two layers of cloth in one window (section 2). Here a pixel q of
the window of centre p votes in p's histogram only if q is on p's layer:
  connected - q is reached from p by steps between 4-neighbours inside the window, every step
              between two voting pixels whose depths differ by at most factor x their mean depth
              (PCL's depth-change rule, the one `estimate_normals` uses for its edges): a path that
              does not cross a depth discontinuity;
  depth     - |z_q - z_p| <= tolerance (metres): a bilateral window; simple, but it also cuts a tall
              wrinkle's own flanks out of its crest's window.
A centre that casts no vote itself (a hole, outside the mask) has no layer: its entropy is 0.
Without discontinuities and holes the connected window is the whole window and the entropy is
`angle_entropy`'s. Each centre has its own set of voters, so no box sum serves here: the histogram of
every window is built from its members (cost H W w^2, against H W n_bins for the box sums).
"""
from __future__ import annotations

import numpy as np

from .entropy import entropy_from_sums, strided_grid


def window_view(field, rows, cols, window, fill):
    """[w, w, len(rows), len(cols)]: field at (rows + dr, cols + dc) for every window offset."""
    r = window // 2
    pad = [(r, r), (r, r)] + [(0, 0)] * (field.ndim - 2)
    fp = np.pad(field, pad, constant_values=fill)
    windows = np.lib.stride_tricks.sliding_window_view(fp, (window, window), axis=(0, 1))  # [H, W, ..., w, w]
    picked = windows[rows[:, None], cols[None, :]]  # [len(rows), len(cols), ..., w, w]
    return np.ascontiguousarray(np.moveaxis(picked, (-2, -1), (0, 1)))


def links(z, vote, factor):
    """Steps allowed between 4-neighbours: (right [H, W]: (r, c)-(r, c + 1), down: (r, c)-(r + 1, c))."""
    def ok(a, b, va, vb):
        return va & vb & (np.abs(a - b) <= factor * (a + b) * 0.5)

    right = np.zeros(z.shape, bool)
    down = np.zeros(z.shape, bool)
    right[:, :-1] = ok(z[:, :-1], z[:, 1:], vote[:, :-1], vote[:, 1:])
    down[:-1, :] = ok(z[:-1, :], z[1:, :], vote[:-1, :], vote[1:, :])
    return right, down


def members_connected(vote_v, right_v, down_v, window):
    """Reachability from the window centre: the least fixed point of one 4-neighbour step at a time.

    Args:
      vote_v, right_v, down_v: [w, w, B, W'] window views of the vote and link images.

    Returns:
      [w, w, B, W'] bool, True where the offset is on the centre's layer.
    """
    r = window // 2
    reach = np.zeros(vote_v.shape, bool)
    reach[r, r] = vote_v[r, r]
    while True:
        new = reach.copy()
        new[:, 1:] |= reach[:, :-1] & right_v[:, :-1]  # step right
        new[:, :-1] |= reach[:, 1:] & right_v[:, :-1]  # step left
        new[1:, :] |= reach[:-1, :] & down_v[:-1, :]  # step down
        new[:-1, :] |= reach[1:, :] & down_v[:-1, :]  # step up
        if np.array_equal(new, reach):
            return reach
        reach = new


def members_depth(vote_v, z_v, window, tolerance):
    r = window // 2
    return vote_v & vote_v[r, r] & (np.abs(z_v - z_v[r, r]) <= tolerance)


def windowed_entropy_continuous(vote_sets, vote, z, window, stride, base, mode, factor, tolerance, block=8):
    """Windowed entropy of the centre's layer (see the module docstring).

    Args:
      vote_sets: list of ((codes [K, H, W], weights [K, H, W]), n_codes), as reference/angles makes.
      vote: [H, W] bool, the pixels that vote; z: [H, W] depth in metres (any value where not vote).
      mode: "connected" (with `factor`) or "depth" (with `tolerance`).
      block: centre rows per step (memory: K w^2 x block x W' entries).

    Returns:
      [ceil(H / stride), ceil(W / stride)] float64.
    """
    h, w = vote.shape
    rows_all, cols = strided_grid(h, stride), strided_grid(w, stride)
    right, down = links(z, vote, factor)
    out = np.zeros((len(rows_all), len(cols)), np.float64)
    for b0 in range(0, len(rows_all), block):
        rows = rows_all[b0 : b0 + block]
        vote_v = window_view(vote, rows, cols, window, False)
        if mode == "connected":
            member = members_connected(vote_v, window_view(right, rows, cols, window, False),
                                       window_view(down, rows, cols, window, False), window)
        else:
            member = members_depth(vote_v, window_view(z, rows, cols, window, 0), window, tolerance)
        total = member.sum(axis=(0, 1)).astype(np.float64)
        centre = np.broadcast_to(np.arange(len(rows) * len(cols)).reshape(len(rows), len(cols)), member.shape)
        acc = 0.0
        for (codes, weights), n_codes in vote_sets:
            # hist[centre * n_codes + bin]: the members' votes of every centre of the block.
            hist = np.zeros(total.size * n_codes, np.float64)
            for k in range(codes.shape[0]):
                c_v = window_view(codes[k], rows, cols, window, 0)
                w_v = window_view(weights[k], rows, cols, window, 0)
                key = centre[member] * n_codes + c_v[member]
                hist += np.bincount(key, w_v[member].astype(np.float64), minlength=hist.size)
            # c log c over the bins that hold votes only: most (centre, bin) pairs are empty.
            held = np.flatnonzero(hist > 0)
            clogc = np.bincount(held // n_codes, hist[held] * np.log(hist[held]), minlength=total.size)
            acc = acc + entropy_from_sums(total, clogc.reshape(total.shape), base)
        out[b0 : b0 + len(rows)] = acc
    return out
