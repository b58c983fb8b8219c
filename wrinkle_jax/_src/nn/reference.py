"""Tempered soft votes, NumPy reference: the specification of `tempered.py` (JAX).

The package's soft vote (docs/conventions.md) splits a pixel's vote bilinearly between the two bin centres
around its angle. Here a vote is spread with a tent kernel of half-width `tau` bins over the bins
around it:

    w_b  proportional to  max(0, 1 - |u - b| / tau),      b = floor(u) - support + 1 ... floor(u) + support,

normalised to sum 1, where u is the angle's coordinate in bins with bin centres at integers (the
soft vote's u - 0.5), clamped to [0, n - 1] on the inclination axis and circular on the azimuth
axis; bins past the inclination range's ends fold onto the edge bins (values outside the range
clamp to the edge bins, as everywhere). At tau = 1 the tents are a partition of unity and the
vote is exactly the bilinear one; tau < 1 sharpens it towards the hard vote (tau -> 1/2), tau > 1
smooths it over up to 2 tau bins. The weights are continuous in u and tau, and differentiable in
both except on the measure-zero sets |u - b| = tau and u integer. tau must lie in (1/2, support]:
at tau <= 1/2 a pixel halfway between two centres reaches no bin, and bins farther than `support`
are never visited. The polar cap (`reference.angles.cap_weight`) keeps the soft vote's ramp; the
cap's share is taken from the tempered grid votes as in `angles.joint_votes`.

Votes are returned as (codes [K, H, W], weights [K, H, W]) as the stage code's other votes, K =
(2 support)^2 (+ 1 for the cap), so the stage's entropy and descriptor code consume them unchanged.
"""
from __future__ import annotations

import numpy as np

from ..reference.angles import cap_weight, phi_coordinate, theta_coordinate


def axis_votes(u, n, tau, support, circular):
    """Tent votes on one axis: ([2 support, ...] bins in [0, n), [2 support, ...] weights summing to 1).

    Args:
      u: [...] coordinates in bins (bin centres at integers), in [0, n - 1] (or [0, n) when circular).
    """
    i0 = np.floor(u)
    offsets = np.arange(-support + 1, support + 1).reshape((-1,) + (1,) * u.ndim)
    b = i0[None] + offsets
    k = np.maximum(0.0, 1.0 - np.abs(u[None] - b) / tau)
    w = k / k.sum(axis=0, keepdims=True)
    b = np.mod(b, n) if circular else np.clip(b, 0, n - 1)
    return b.astype(np.int64), w.astype(u.dtype)


def joint_votes(inc, az, valid, bins, inc_range, tau, polar_cap, support=2):
    """Tempered votes into the joint grid (code i * n_theta + j) and the cap bin n_phi * n_theta.

    Returns:
      (codes [K, H, W] int64, weights [K, H, W]), n_codes; weights 0 at invalid pixels.
    """
    n_phi, n_theta = bins
    inc = np.where(valid, inc, 0)
    az = np.where(valid, az, 0)
    u = np.clip(phi_coordinate(inc, n_phi, inc_range) - 0.5, 0, n_phi - 1)
    v = np.mod(theta_coordinate(az, n_theta) - 0.5, n_theta)
    pi_, pw = axis_votes(u, n_phi, tau, support, circular=False)
    tj, tw = axis_votes(v, n_theta, tau, support, circular=True)
    # one vote per (inclination bin, azimuth bin) pair, the pairs in row-major order
    pairs = [(i, j) for i in range(len(pi_)) for j in range(len(tj))]
    codes = [pi_[i] * n_theta + tj[j] for i, j in pairs]
    weights = [pw[i] * tw[j] for i, j in pairs]
    n_codes = n_phi * n_theta
    if polar_cap > 0:
        cw = cap_weight(inc, polar_cap, n_phi, inc_range, "soft")
        weights = [w * (1 - cw) for w in weights] + [cw]
        codes.append(np.full(inc.shape, n_codes))
        n_codes += 1
    return (np.stack(codes), np.where(valid, np.stack(weights), 0).astype(inc.dtype)), n_codes
