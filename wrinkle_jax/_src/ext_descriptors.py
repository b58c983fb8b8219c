"""Dense spatially subdivided orientation descriptors and the entropies derived from them."""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from . import api
from . import validation as v
from .dispatch import batched, run, stage_modules, warp_kernels
from .frame import make_frame, mask_array
from .options import DEFAULT_INCLINATION_RANGE, DEFAULT_POLAR_CAP_DEG

NORMALIZATIONS = ("none", "l1", "l2", "hellinger")
ENTROPY_MODES = ("cells", "mean", "concat")


def _descriptor_single(xp, i, a, m, window, cells, bins, voting, stride, inclination_range, polar_cap, normalize,
                       chunk):
    M = stage_modules(xp)
    m = m & xp.isfinite(i) & xp.isfinite(a)
    i, a = xp.where(m, i, 0), xp.where(m, a, 0)
    codes, weights, n_codes = M.angles.joint_votes(i, a, m, bins, inclination_range, voting, polar_cap)
    extra = {} if xp is np else dict(chunk=chunk)
    d = M.descriptors.descriptor_field(codes, weights, n_codes, window, cells, stride, **extra)
    return M.descriptors.normalize(d, normalize)


def _descriptor_core(xp, inc, az, valid, *, opts):
    return batched(lambda i, a, m: _descriptor_single(xp, i, a, m, **dict(opts)), xp, inc.ndim == 3,
                   (inc, az, valid))


def _depth_descriptor_core(xp, z, valid, mask, *, intr, nopts, opts):
    M = stage_modules(xp)

    def single(zz, vv, m):
        n, ok = api.normals_stage(xp, zz, vv, intr, nopts)
        inc, az = M.angles.normal_angles(n)
        return _descriptor_single(xp, inc, az, ok & m, **dict(opts))

    return batched(single, xp, z.ndim == 3, (z, valid, mask))


def _check_cells(cells, window=None):
    if isinstance(cells, bool) or not isinstance(cells, (int, np.integer)) or not 1 <= int(cells) <= 4:
        raise ValueError(f"cells must be 1, 2, 3 or 4 (the window is split into cells x cells), got {cells!r}.")
    if window is not None and int(cells) > window:
        raise ValueError(f"cells={cells} needs a window of at least {cells} pixels, got {window}.")
    return int(cells)


def _descriptor_opts(shape, window, cells, bins, voting, normalize, stride, inclination_range, polar_cap,
                     default_cap, chunk):
    """The descriptor options as a hashable tuple of (name, value) pairs."""
    e = v.entropy_options(shape, window, bins, voting, True, polar_cap, inclination_range, None, stride, chunk,
                          default_cap=default_cap)
    cells = _check_cells(cells, e.window)
    v.check_choice("normalize", normalize, NORMALIZATIONS)
    return (("window", e.window), ("cells", cells), ("bins", e.bins), ("voting", voting), ("stride", e.stride),
            ("inclination_range", e.inclination_range), ("polar_cap", e.polar_cap), ("normalize", normalize),
            ("chunk", e.chunk))


def _warp_opts(opts):
    return {k: x for k, x in opts if k != "chunk"}


def angle_descriptors(
    inclination,
    azimuth,
    *,
    window: int = 33,
    cells: int = 2,
    bins: Any = 8,
    voting: str = "soft",
    valid=None,
    normalize: str = "l2",
    stride: int = 1,
    inclination_range=DEFAULT_INCLINATION_RANGE,
    polar_cap: float = 0.0,
    chunk: int = 16,
    backend: str = "numpy",
):
    """Dense spatially subdivided orientation descriptors (FINDDD-like, Ramisa et al. IROS 2013).

    The window is split into cells x cells cells (cell k spans the window offsets
    [floor(k w / g), floor((k + 1) w / g))); each cell holds the joint (inclination, azimuth)
    histogram of its pixels' votes, with the same bins and votes as `angle_entropy` (the polar cap
    bin last). The descriptor is the cells' histograms concatenated cell-major.

    Args:
      inclination, azimuth: [H, W] or [N, H, W] angle maps (radians), NaN where missing.
      window: odd window side; cells: 1 to 4.
      bins: n or (n_phi, n_theta); the descriptor has cells^2 x (n_phi n_theta [+ 1]) entries, so
        keep bins small (default 8 x 8) and use `stride` on full frames (memory: H' W' x length).
      voting: "hard" or "soft"; valid: optional [H, W] bool of the pixels that vote.
      normalize: "none" (vote counts), "l1", "l2" or "hellinger" (sqrt of l1: unit L2 norm whose
        Euclidean distances are Hellinger distances); an empty window stays 0.
      stride, inclination_range, polar_cap: as `angle_entropy`; chunk: bins per JAX scan step.
      backend: "numpy", "jax" or "warp".

    Returns:
      [..., H', W', cells^2 n_codes] descriptor field (float64 for numpy, the angles' dtype for jax and
      warp).

    >>> import numpy as np
    >>> d = angle_descriptors(np.zeros((9, 9)), np.zeros((9, 9)), window=5, cells=2, bins=2)
    >>> d.shape
    (9, 9, 16)
    """
    v.check_backend(backend)
    shape = v.check_angle_maps(inclination, azimuth)
    opts = _descriptor_opts(shape, window, cells, bins, voting, normalize, stride, inclination_range,
                            polar_cap, 0.0, chunk)
    v.check_mask("valid", valid, shape)
    if backend == "warp":
        return warp_kernels("descriptors").angle_descriptors(inclination, azimuth, valid=valid, **_warp_opts(opts))
    xp = api.xp_of(backend)
    return run(_descriptor_core, backend, (inclination, azimuth, mask_array(xp, valid, shape)), opts=opts)


def depth_descriptors(
    depth,
    *,
    intrinsics=None,
    mask=None,
    window: int = 33,
    cells: int = 2,
    bins: Any = 8,
    voting: str = "soft",
    normalize: str = "l2",
    stride: int = 1,
    normal_method: str = "gradient",
    normal_window: int = 9,
    depth_change_factor: float = 0.02,
    polar_cap: float | None = None,
    inclination_range=DEFAULT_INCLINATION_RANGE,
    chunk: int = 16,
    backend: str = "numpy",
):
    """`angle_descriptors` of a depth image's normals (normals as `estimate_normals`, mask as
    `wrinkledness`; polar_cap None = 5 degrees, as `wrinkledness`).

    Returns:
      [..., H', W', cells^2 n_codes] descriptor field.
    """
    v.check_backend(backend)
    frame = make_frame(depth, intrinsics=intrinsics, mask=mask, backend=backend)
    nopts = v.normal_options(frame.shape, normal_method, normal_window, depth_change_factor)
    opts = _descriptor_opts(frame.shape, window, cells, bins, voting, normalize, stride, inclination_range,
                            polar_cap, math.radians(DEFAULT_POLAR_CAP_DEG), chunk)
    if backend == "warp":
        return warp_kernels("descriptors").depth_descriptors(depth, mask=mask, **api.warp_normal_kw(frame, nopts),
                                                             **_warp_opts(opts))
    return run(_depth_descriptor_core, backend, (frame.z, frame.valid, frame.mask), intr=tuple(frame.intrinsics),
               nopts=nopts, opts=opts)


def _descriptor_entropy_core(xp, desc, *, cells, mode, base):
    return stage_modules(xp).descriptors.descriptor_entropy(desc, cells, mode, base)


def descriptor_entropy(descriptors, *, cells: int, mode: str = "mean", base: float | None = None,
                       backend: str = "numpy"):
    """Entropies derived from a descriptor field (counts, or l1 / l2 normalised: any per-descriptor
    scale; square hellinger descriptors first).

    Args:
      descriptors: [..., cells^2 n_codes] non-negative.
      cells: the descriptors' cells per side.
      mode: "cells" ([..., cells^2], each cell's histogram entropy), "mean" ([...], the cells'
        entropies weighted by their share of the votes: H(bin | cell)) or "concat" ([...], the
        entropy of the whole descriptor as one histogram: H(cell) + H(bin | cell)). With cells=1 all
        three equal `angle_entropy` (joint mode) on the same votes.
      base: logarithm base (None = e, nats).
      backend: "numpy", "jax" or "warp".
    """
    v.check_backend(backend)
    v.check_choice("mode", mode, ENTROPY_MODES)
    if isinstance(cells, bool) or not isinstance(cells, (int, np.integer)) or not 1 <= int(cells) <= 4:
        raise ValueError(f"cells must be 1, 2, 3 or 4, got {cells!r}.")
    if not hasattr(descriptors, "shape") or descriptors.ndim < 1 or descriptors.shape[-1] % (cells * cells):
        raise ValueError(
            f"descriptors must be [..., cells^2 * n_codes]; a last axis divisible by {cells * cells} "
            f"for cells={cells}, got shape {getattr(descriptors, 'shape', None)}."
        )
    if backend == "warp":
        return warp_kernels("descriptors").descriptor_entropy(descriptors, cells=int(cells), mode=mode,
                                                              base=v.check_base(base))
    return run(_descriptor_entropy_core, backend, (descriptors,), cells=int(cells), mode=mode, base=v.check_base(base))
