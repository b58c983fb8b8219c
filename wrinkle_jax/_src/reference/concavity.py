"""Concavity stage, NumPy reference: depth -> smoothed surface -> signed mean curvature -> weights.

The paper (section 1.1 and experiment 5) notes that concave areas score as high as wrinkles but offer
nothing to grasp. Concavity here is the mean curvature H of the depth surface after a Gaussian
smoothing (a weighted local linear fit, so holes do not bend it) at the support scale, with the normal
turned towards the camera:

    H = (E N - 2 F M + G L) / (2 (E G - F^2))      (first and second fundamental forms)

of the organized point grid P(r, c) of the smoothed depth. With n facing the camera, a bowl seen from
above curves towards n: H > 0 is concave, H < 0 convex (a ridge or a mound), 0 flat; units 1/m
(a sphere of radius R gives |H| = 1/R).

Where the curvature is measured matters: at the pixel itself, at the support scale (sigma = window / 5
by default). Pointwise curvature of the raw depth is noise; curvature averaged over the whole window
cancels out for any fold that fits inside the window (the divergence theorem: the window's mean
curvature is the normals' flux through its border).
"""
from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from .normals import shift


def gaussian_kernel(sigma, dtype):
    """Normalised 1-D Gaussian taps, radius ceil(3 sigma)."""
    r = max(1, int(math.ceil(3.0 * sigma)))
    x = np.arange(-r, r + 1, dtype=np.float64)
    k = np.exp(-0.5 * (x / sigma) ** 2)
    return (k / k.sum()).astype(dtype)


def correlate_separable(img, k_rows, k_cols):
    """sum_{t, s} k_rows[t] k_cols[s] img[r + t, c + s], zero outside the image (taps centred)."""
    out = ndimage.correlate1d(img, k_rows, axis=0, mode="constant", cval=0.0)
    return ndimage.correlate1d(out, k_cols, axis=1, mode="constant", cval=0.0)


def smooth_depth(z, valid, sigma, min_weight=0.5):
    """Gaussian-weighted local linear fit of the valid depth (first-order normalised convolution).

    At every pixel z ~ a + b u + c v is fitted by least squares to the valid neighbours (u, v the
    column and row offsets), weighted by a Gaussian of `sigma` pixels; the smoothed depth is a. Unlike a
    plain normalised convolution (a weighted mean), the fit is unbiased for a sloped surface next to a
    hole or the mask's edge, where a weighted mean would shift towards the side that has data and
    bend the surface (spurious curvature along every hole on a fold's flank).

    Returns:
      (zs, ok): smoothed depth [H, W], 0 where not ok; ok where the valid neighbours carry at least
      min_weight of the kernel's mass and spread in both directions (the fit is well posed).
    """
    k0 = gaussian_kernel(sigma, z.dtype)
    t = np.arange(len(k0), dtype=z.dtype) - len(k0) // 2
    k1, k2 = t * k0, t * t * k0
    vw = valid.astype(z.dtype)
    # Depths relative to their mean: the moments then carry centimetres, not 0.7 m, into the solve.
    zc = np.sum(np.where(valid, z, 0)) / max(np.sum(vw), 1)
    vz = np.where(valid, z - zc, 0).astype(z.dtype)
    s00, s10, s01 = (correlate_separable(vw, kr, kc) for kr, kc in ((k0, k0), (k0, k1), (k1, k0)))
    s20, s02, s11 = (correlate_separable(vw, kr, kc) for kr, kc in ((k0, k2), (k2, k0), (k1, k1)))
    z00, z10, z01 = (correlate_separable(vz, kr, kc) for kr, kc in ((k0, k0), (k0, k1), (k1, k0)))
    # Cramer's rule for the intercept of [[s00 s10 s01] [s10 s20 s11] [s01 s11 s02]] (a b c) = (z00 z10 z01).
    det = s00 * (s20 * s02 - s11 * s11) - s10 * (s10 * s02 - s11 * s01) + s01 * (s10 * s11 - s20 * s01)
    det_a = z00 * (s20 * s02 - s11 * s11) - s10 * (z10 * s02 - s11 * z01) + s01 * (z10 * s11 - s20 * z01)
    ok = (s00 >= min_weight) & (det > 1e-3 * sigma**4)
    zs = np.where(ok, det_a / np.where(ok, det, 1) + zc, 0).astype(z.dtype)
    return zs, ok


def mean_curvature(points, ok):
    """Signed mean curvature of an organized point grid (concave > 0 seen from the camera).

    Args:
      points: [H, W, 3] metres; ok: [H, W] bool.

    Returns:
      (curvature [H, W] in 1/m, 0 where undefined; defined [H, W] bool: the pixel and its 8
      neighbours are ok and the tangent plane is not degenerate).
    """
    def at(dr, dc):
        return shift(points, dr, dc, 0)

    pu = (at(0, 1) - at(0, -1)) * 0.5
    pv = (at(1, 0) - at(-1, 0)) * 0.5
    puu = at(0, 1) - 2 * points + at(0, -1)
    pvv = at(1, 0) - 2 * points + at(-1, 0)
    puv = (at(1, 1) - at(1, -1) - at(-1, 1) + at(-1, -1)) * 0.25
    n = np.cross(pu, pv)
    nn = np.sqrt(np.sum(n * n, axis=-1, keepdims=True))
    n = n / np.where(nn > 0, nn, 1)
    n = np.where(np.sum(n * points, axis=-1, keepdims=True) > 0, -n, n)  # towards the camera
    e, f, g = (np.sum(a * b, axis=-1) for a, b in ((pu, pu), (pu, pv), (pv, pv)))
    l_, m, n_ = (np.sum(a * n, axis=-1) for a in (puu, puv, pvv))
    det = e * g - f * f
    defined = ok.copy()
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            defined &= shift(ok, dr, dc, False)
    defined &= (nn[..., 0] > 0) & (det > 0)
    h = (e * n_ - 2 * f * m + g * l_) / (2 * np.where(defined, det, 1))
    return np.where(defined, h, 0).astype(points.dtype), defined


def concavity_weight(curvature, scale):
    """Re-weighting factor in (0, 1): 1 / (1 + exp(H / scale)), written as (1 - tanh(H / (2 scale))) / 2.

    0.5 on flat cloth, towards 1 on convex folds (H < 0), towards 0 in concavities (H > 0); smooth and
    monotone, so the re-weighted map keeps finite gradients. Multiplying the wrinkledness by it keeps
    concave windows from winning and, between convex candidates of similar entropy, prefers the
    sharper fold (on the sample scenes: `python -m wrinkle_jax.evaluate`, see docs/evaluation.md).
    """
    return (0.5 * (1 - np.tanh(curvature / (2 * scale)))).astype(curvature.dtype)
