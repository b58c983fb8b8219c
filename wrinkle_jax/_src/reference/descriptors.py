"""Descriptors stage, NumPy reference: spatially subdivided normal-orientation histograms (FINDDD-like).

The window (odd side w, centred on the pixel) is split into g x g cells; cell k along an axis spans the
window offsets [floor(k w / g), floor((k + 1) w / g)) from the window's first row (column), so the cells
tile the window exactly (for w = 33, g = 4: 8, 8, 8 and 9 pixels). Each cell holds the joint
(inclination, azimuth) histogram of its votes (hard or soft, the polar cap bin last, exactly as
`angle_entropy` votes); the descriptor of a pixel is the cells' histograms concatenated, cell-major
(row of cells, then column of cells, then bin): [g * g * n_codes]. As in FINDDD, every cell sum is a
box sum of one integral image per bin, so the field costs the same for any window.
"""
from __future__ import annotations

import numpy as np

from .entropy import integral_image, strided_grid


def cell_edges(window, cells):
    """[(start, stop)] offsets of each cell along one axis, from the window's first pixel."""
    cuts = [(k * window) // cells for k in range(cells + 1)]
    return [(cuts[k], cuts[k + 1]) for k in range(cells)]


def rect_sums(integral, rows, cols, r0, r1, c0, c1):
    """Sums over the rectangles [rows + r0, rows + r1) x [cols + c0, cols + c1), clipped to the image."""
    h, w = integral.shape[0] - 1, integral.shape[1] - 1
    a0, a1 = np.clip(rows + r0, 0, h), np.clip(rows + r1, 0, h)
    b0, b1 = np.clip(cols + c0, 0, w), np.clip(cols + c1, 0, w)
    return integral[a1][:, b1] - integral[a0][:, b1] - integral[a1][:, b0] + integral[a0][:, b0]


def descriptor_field(codes, weights, n_codes, window, cells, stride):
    """Cell histograms of every stride-th pixel.

    Args:
      codes: [K, H, W] ints in [0, n_codes); weights: [K, H, W] (0 = no vote).

    Returns:
      [H', W', cells * cells * n_codes] float64 counts.
    """
    k, h, w = codes.shape
    rows, cols = strided_grid(h, stride), strided_grid(w, stride)
    rad = window // 2
    edges = cell_edges(window, cells)
    out = np.zeros((len(rows), len(cols), cells * cells, n_codes), np.float64)
    for b in np.unique(codes[weights != 0]):
        img = np.sum(np.where(codes == b, weights, 0), axis=0, dtype=np.float64)
        integral = integral_image(img)
        for i, (r0, r1) in enumerate(edges):
            for j, (c0, c1) in enumerate(edges):
                c = rect_sums(integral, rows, cols, r0 - rad, r1 - rad, c0 - rad, c1 - rad)
                out[:, :, i * cells + j, b] = np.where(c > 1e-9, c, 0.0)
    return out.reshape(len(rows), len(cols), cells * cells * n_codes)


def normalize(desc, mode):
    """Normalise each descriptor (last axis).

      none      - raw counts (votes);
      l1        - divided by its sum (a distribution over cell x bin);
      l2        - divided by its Euclidean norm (SIFT, FINDDD);
      hellinger - sqrt of the l1-normalised descriptor ("RootSIFT"): unit L2 norm, and the Euclidean
                  distance between two such descriptors is the Hellinger distance of the histograms.
    An all-zero descriptor (no vote in the window) stays zero.
    """
    if mode == "none":
        return desc
    if mode == "l2":
        n = np.sqrt(np.sum(desc * desc, axis=-1, keepdims=True))
    else:
        n = np.sum(desc, axis=-1, keepdims=True)
    out = np.where(n > 0, desc / np.where(n > 0, n, 1), 0)
    return np.sqrt(out) if mode == "hellinger" else out


def _entropy(counts, axis):
    s = np.sum(counts, axis=axis)
    clogc = np.sum(counts * np.log(np.where(counts > 0, counts, 1)), axis=axis)
    pos = s > 0
    safe = np.where(pos, s, 1)
    return np.where(pos, np.maximum(np.log(safe) - clogc / safe, 0), 0), s


def descriptor_entropy(desc, cells, mode, base):
    """Entropies of a descriptor field [..., g * g * n_codes] (counts, or counts times any positive
    per-descriptor factor: none, l1 and l2 normalisation all qualify).

      cells  - [..., g * g], the entropy of each cell's histogram (0 for an empty cell);
      mean   - [...], the cells' entropies averaged with their share of the votes as weights, i.e.
               the conditional entropy H(bin | cell);
      concat - [...], the entropy of the concatenated descriptor as one histogram over
               (cell, bin) = H(cell) + H(bin | cell). For g = 1 all three are the window entropy of
               `angle_entropy`.
    """
    g2 = cells * cells
    per = desc.reshape(desc.shape[:-1] + (g2, desc.shape[-1] // g2))
    h_cells, s_cells = _entropy(per, -1)
    if mode == "cells":
        return h_cells / np.log(base)
    if mode == "mean":
        s = np.sum(s_cells, axis=-1)
        mean = np.sum(s_cells * h_cells, axis=-1) / np.where(s > 0, s, 1)
        return np.where(s > 0, mean, 0) / np.log(base)
    h, _ = _entropy(desc, -1)
    return h / np.log(base)
