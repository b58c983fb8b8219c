"""The windowed angle-histogram measures beyond the paper: multiscale wrinkledness (paper section 1.1,
figure 3), continuous wrinkledness (section 2, test 4), wrinkledness reweighted by the concavity weight
(section 2, test 5) and the subdivided orientation descriptors (FINDDD-like) with their entropies.
They share `wrinkledness`' option block."""
from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from . import api
from . import validation as v
from .dispatch import batched, run, stage_modules, warp_frame, warp_inputs, warp_kernels
from .ext_concavity import DEFAULT_CONCAVITY_SCALE, concavity_options, curvature_stage
from .frame import make_frame, mask_array
from .options import DEFAULT_INCLINATION_RANGE, DEFAULT_POLAR_CAP_DEG

COMBINE_METHODS = ("geometric", "mean", "max")
CONTINUITY_MODES = ("connected", "depth")
NORMALIZATIONS = ("none", "l1", "l2", "hellinger")
ENTROPY_MODES = ("cells", "mean", "concat")


# ------------------------------------------------------------------------------------- multiscale


class Multiscale(NamedTuple):
    """A stack of wrinkledness maps and the scales they were computed at.

    Attributes:
      maps: [S, H', W'] (or [N, S, H', W'] for a batch) entropy maps, one per scale, all on the
        output grid (stride applied; coarser pyramid levels read at the grid by nearest neighbour).
      windows: S effective window sides in image pixels (window on its level x 2^level).
      levels: S pyramid levels (0 = full resolution).
      bounds: S largest entropies a window of that scale can hold (log min(bins, bins reachable by
        its votes)), in units of log(base); `combine_scales` divides by them.
    """

    maps: Any
    windows: tuple
    levels: tuple
    bounds: tuple


def _n_codes(bins, joint, polar_cap, voting):
    """(codes per histogram, codes one pixel's vote can touch per histogram)."""
    cap = 1 if polar_cap > 0 else 0
    k = 1 if voting == "hard" else 2
    if joint:
        return [bins[0] * bins[1] + cap], [k * k + cap]
    return [bins[0], bins[1] + cap], [k, k + cap]


def _multiscale_single(xp, z, valid, m, intr, nopts, eopts, plan):
    M = stage_modules(xp)
    extra = {} if xp is np else dict(chunk=eopts.chunk)
    n, ok = api.normals_stage(xp, z, valid, intr, nopts)
    ok = ok & m
    shape = ok.shape
    out = [None] * len(plan)
    for level in range(max(lv for lv, _ in plan) + 1):
        if level > 0:
            n, ok = M.multiscale.downsample_normals(n, ok)
        idx = [i for i, (lv, _) in enumerate(plan) if lv == level]
        if not idx:
            continue
        inc, az = M.angles.normal_angles(n)
        sets = api.vote_sets(xp, inc, az, ok, eopts)
        wins = [plan[i][1] for i in idx]
        maps = M.multiscale.windowed_entropy_multi(sets, ok, wins, eopts.stride if level == 0 else 1, eopts.base,
                                                   **extra)
        for i, mp in zip(idx, maps):
            out[i] = mp if level == 0 else M.multiscale.upsample_to_grid(mp, level, shape, eopts.stride)
    return xp.stack(out)


def _multiscale_core(xp, z, valid, mask, *, intr, nopts, eopts, plan):
    return batched(lambda zz, vv, mm: _multiscale_single(xp, zz, vv, mm, intr, nopts, eopts, plan), xp,
                   z.ndim == 3, (z, valid, mask))


def multiscale_wrinkledness(
    depth,
    *,
    intrinsics=None,
    depth_unit: float | None = None,
    mask=None,
    windows=(15, 33, 65),
    pyramid: bool = False,
    min_window: int = 15,
    bins: Any = 64,
    voting: str = "hard",
    joint: bool = True,
    normal_method: str = "gradient",
    normal_window: int = 9,
    depth_change_factor: float = 0.02,
    polar_cap: float | None = None,
    inclination_range=DEFAULT_INCLINATION_RANGE,
    base: float | None = None,
    stride: int = 1,
    chunk: int = 64,
    backend: str = "numpy",
    _warp_placement: str | None = None,
) -> Multiscale:
    """Wrinkledness at several support sizes (paper section 1.1, figure 3: 15, 33 and 65 pixels).

    Args:
      depth: [H, W] or [N, H, W], float metres or uint16 millimetres (holes allowed).
      intrinsics, depth_unit, mask, bins, voting, joint, normal_method, normal_window, depth_change_factor,
        polar_cap, inclination_range, base, stride, chunk: as `wrinkledness`.
      windows: odd window sides in image pixels, each at most the image's smaller side.
      pyramid: False: every window on the full-resolution normals, all windows served by one pass
        over the bins. True: window W runs on the coarsest level of the 2 x 2-averaged normal
        pyramid where it is still at least `min_window` pixels (with the odd side nearest to
        W / 2^level); the map is read back at the output grid. Much cheaper for large windows
        (`python benchmarks/extensions.py` times it); the effective windows are reported.
      min_window: smallest window side on a pyramid level (odd, >= 3).
      backend: "numpy", "jax" or "warp" (one sliding-window entropy pass per window; for JAX input
        differentiable in the depth; where it runs: see `estimate_normals`).

    Returns:
      Multiscale(maps [S, H', W'] (or [N, S, H', W']), windows, levels, bounds).

    >>> import numpy as np
    >>> ms = multiscale_wrinkledness(np.full((40, 40), 0.7), windows=(5, 9), bins=8)
    >>> ms.maps.shape, ms.windows
    ((2, 40, 40), (5, 9))
    """
    v.check_backend(backend)
    frame = make_frame(depth, intrinsics=intrinsics, depth_unit=depth_unit, mask=mask, backend=backend)
    shape = frame.shape
    nopts = v.normal_options(shape, normal_method, normal_window, depth_change_factor)
    if not isinstance(windows, (tuple, list)) or not windows:
        raise TypeError(f"windows must be a non-empty tuple of odd window sides, e.g. (15, 33, 65), got {windows!r}.")
    wins = tuple(v.check_window(w, shape[-2:], name="windows[i]") for w in windows)
    pyramid = v.check_bool("pyramid", pyramid)
    min_window = v.check_window(min_window, shape[-2:], name="min_window")
    eopts = v.entropy_options(shape, wins[0], bins, voting, joint, polar_cap, inclination_range, base, stride, chunk,
                              default_cap=math.radians(DEFAULT_POLAR_CAP_DEG))
    from .reference.multiscale import entropy_bound, pyramid_plan

    plan = tuple(pyramid_plan(wins, pyramid, min_window))
    ncodes, nvotes = _n_codes(eopts.bins, eopts.joint, eopts.polar_cap, eopts.voting)
    bounds = tuple(entropy_bound(ncodes, nvotes, w, eopts.base) for _, w in plan)
    if backend == "warp":
        kw = eopts.kwargs()
        kw.pop("window")
        wframe, back = warp_frame(frame, _warp_placement)
        maps = back(warp_kernels("multiscale").multiscale_wrinkledness(wframe.depth, mask=wframe.user_mask, plan=plan,
                                                                       **api.warp_normal_kw(frame, nopts), **kw))
    else:
        maps = run(_multiscale_core, backend, (frame.z, frame.valid, frame.mask), intr=tuple(frame.intrinsics),
                   nopts=nopts, eopts=eopts, plan=plan)
    return Multiscale(maps=maps, windows=tuple(w * 2**lv for lv, w in plan),
                      levels=tuple(lv for lv, _ in plan), bounds=bounds)


def _combine_core(xp, maps, *, method, weights, bounds):
    return stage_modules(xp).multiscale.combine_scales(maps, method, weights, bounds)


def combine_scales(stack, *, method: str = "geometric", weights=None, bounds=None, backend: str = "numpy",
                   _warp_placement: str | None = None):
    """Combine a multiscale stack into one map.

    Every scale is divided by its bound first (so each lies in [0, 1]); then
      "geometric": weighted geometric mean prod_s m_s ** w_s - high only where every scale is high,
                   e.g. a wrinkle large enough to fill the coarse windows; 0 where any scale is 0;
      "mean":      weighted arithmetic mean;
      "max":       maximum over scales (weights ignored) - high where any scale is high.

    Args:
      stack: a `Multiscale` (its bounds are used unless `bounds` is given), or an array
        [..., S, H, W] (then bounds default to 1: no rescaling).
      method: "geometric", "mean" or "max".
      weights: S non-negative weights (normalised to sum 1); None = equal.
      bounds: S positive numbers to divide the scales by.
      backend: "numpy", "jax" or "warp" (where "warp" runs: see `estimate_normals`).

    Returns:
      [..., H, W] combined map, in [0, 1] when the bounds are the scales' largest entropies.
    """
    v.check_backend(backend)
    v.check_choice("method", method, COMBINE_METHODS)
    if isinstance(stack, Multiscale):
        maps = stack.maps
        bounds = stack.bounds if bounds is None else bounds
    else:
        maps = stack
    if not hasattr(maps, "shape") or maps.ndim < 3:
        raise ValueError(f"stack must be a Multiscale or an array [..., S, H, W], got {type(maps).__name__}.")
    s = maps.shape[-3]
    weights = _check_weights_vector("weights", weights, s)
    bounds = (1.0,) * s if bounds is None else tuple(float(b) for b in bounds)
    if len(bounds) != s or not all(b > 0 and math.isfinite(b) for b in bounds):
        raise ValueError(f"bounds must be {s} positive numbers (one per scale), got {bounds!r}.")
    if backend == "warp":
        (maps,), back = warp_inputs(_warp_placement, maps)
        return back(warp_kernels("multiscale").combine_scales(maps, method=method, weights=weights, bounds=bounds))
    return run(_combine_core, backend, (maps,), method=method, weights=weights, bounds=bounds)


def _check_weights_vector(name, weights, s):
    if weights is None:
        return (1.0 / s,) * s
    try:
        w = tuple(float(x) for x in weights)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be {s} non-negative numbers, got {weights!r}.") from None
    if len(w) != s or any(x < 0 or not math.isfinite(x) for x in w) or sum(w) <= 0:
        raise ValueError(f"{name} must be {s} non-negative numbers with a positive sum (one per scale), "
                         f"got {weights!r}.")
    return tuple(x / sum(w) for x in w)


# ------------------------------------------------------------------------------------- continuity


def continuous_stage(xp, z, valid, m, intr, nopts, eopts, copts):
    """The continuous wrinkledness of one frame in metres; copts as `continuity_options` returns."""
    M = stage_modules(xp)
    n, ok = api.normals_stage(xp, z, valid, intr, nopts)
    ok = ok & m
    inc, az = M.angles.normal_angles(n)
    sets = api.vote_sets(xp, inc, az, ok, eopts)
    c = dict(copts)
    return M.continuity.windowed_entropy_continuous(sets, ok, z, eopts.window, eopts.stride, eopts.base,
                                                    c["continuity"], c["continuity_factor"],
                                                    c["continuity_tolerance"], c["block"])


def _continuous_core(xp, z, valid, mask, *, intr, nopts, eopts, copts):
    return batched(lambda zz, vv, mm: continuous_stage(xp, zz, vv, mm, intr, nopts, eopts, copts), xp,
                   z.ndim == 3, (z, valid, mask))


# continuous_wrinkledness' defaults, also what select_grasp's continuity strategies use.
DEFAULT_CONTINUITY_TOLERANCE = 0.01  # metres
DEFAULT_CONTINUITY_BLOCK = 8


def continuity_options(continuity, continuity_factor, continuity_tolerance, depth_change_factor, block):
    """The continuity options, checked, as a hashable tuple of (name, value) pairs."""
    v.check_choice("continuity", continuity, CONTINUITY_MODES)
    cf = depth_change_factor if continuity_factor is None else v.check_positive_float(
        "continuity_factor", continuity_factor)
    tol = v.check_positive_float("continuity_tolerance", continuity_tolerance)
    return (("continuity", continuity), ("continuity_factor", cf), ("continuity_tolerance", tol),
            ("block", v.check_positive_int("block", block)))


def continuous_warp(frame, nopts, eopts, copts):
    """The Warp continuous_wrinkledness of a frame (its kernel has no block option)."""
    c = {k: x for k, x in copts if k != "block"}
    return warp_kernels("continuity").continuous_wrinkledness(frame.depth, mask=frame.user_mask,
                                                              **api.warp_normal_kw(frame, nopts), **eopts.kwargs(),
                                                              **c)


def continuous_wrinkledness(
    depth,
    *,
    intrinsics=None,
    depth_unit: float | None = None,
    mask=None,
    window: int = 33,
    bins: Any = 64,
    voting: str = "hard",
    joint: bool = True,
    normal_method: str = "gradient",
    normal_window: int = 9,
    depth_change_factor: float = 0.02,
    polar_cap: float | None = None,
    inclination_range=DEFAULT_INCLINATION_RANGE,
    base: float | None = None,
    stride: int = 1,
    continuity: str = "connected",
    continuity_factor: float | None = None,
    continuity_tolerance: float = DEFAULT_CONTINUITY_TOLERANCE,
    block: int = DEFAULT_CONTINUITY_BLOCK,
    backend: str = "numpy",
    _warp_placement: str | None = None,
):
    """Wrinkledness whose windows keep to the centre's layer of cloth (paper section 2, test 4).

    A pixel votes in a centre's window only if it lies on the centre's layer:
      "connected": reachable from the centre inside the window by 4-neighbour steps between voting
                   pixels, no step crossing a depth jump larger than continuity_factor x depth
                   (default: depth_change_factor, the edges `estimate_normals` already respects);
      "depth":     within continuity_tolerance metres of the centre's depth.
    A centre that casts no vote (hole, outside the mask) scores 0. Exact in both backends; the cost is
    H' W' w^2 (every window its own histogram) instead of `wrinkledness`'s box sums
    (`python benchmarks/extensions.py` times both).

    Args:
      depth, intrinsics, depth_unit, mask, window, bins, voting, joint, normal_method, normal_window,
        depth_change_factor, polar_cap, inclination_range, base, stride: as `wrinkledness`.
      continuity: "connected" or "depth".
      continuity_factor: relative depth jump that separates layers ("connected").
      continuity_tolerance: metres ("depth").
      block: centre rows per step (memory K w^2 x block x W').
      backend: "numpy", "jax" or "warp" (a breadth-first search per centre; for JAX input
        differentiable through soft votes, the layers carrying no gradient; where it runs: see
        `estimate_normals`).

    Returns:
      [..., H', W'] entropy map.
    """
    v.check_backend(backend)
    frame = make_frame(depth, intrinsics=intrinsics, depth_unit=depth_unit, mask=mask, backend=backend)
    nopts = v.normal_options(frame.shape, normal_method, normal_window, depth_change_factor)
    eopts = v.entropy_options(frame.shape, window, bins, voting, joint, polar_cap, inclination_range, base, stride,
                              default_cap=math.radians(DEFAULT_POLAR_CAP_DEG))
    copts = continuity_options(continuity, continuity_factor, continuity_tolerance, nopts.depth_change_factor, block)
    frame, back = warp_frame(frame, _warp_placement)
    return back(continuous_of(frame, nopts, eopts, copts))


def continuous_of(frame, nopts, eopts, copts):
    """`continuous_wrinkledness` of a validated Frame with its option records."""
    if frame.backend == "warp":
        return continuous_warp(frame, nopts, eopts, copts)
    return run(_continuous_core, frame.backend, (frame.z, frame.valid, frame.mask), intr=tuple(frame.intrinsics),
               nopts=nopts, eopts=eopts, copts=copts)


# ------------------------------------------------------------------------------------- reweighted


def _reweighted_core(xp, z, valid, mask, *, intr, nopts, eopts, sigma, scale):
    M = stage_modules(xp)

    def single(zz, vv, m):
        w = api.wrinkledness_stage(xp, zz, vv, m, intr, nopts, eopts)
        h, defined = curvature_stage(xp, zz, vv, m, intr, sigma)
        wt = M.concavity.concavity_weight(xp.where(defined, h, 0), scale)
        return w * wt[::eopts.stride, ::eopts.stride].astype(w.dtype)

    return batched(single, xp, z.ndim == 3, (z, valid, mask))


def _reweighted_warp(frame, nopts, eopts, sigma, scale):
    """Warp wrinkledness x the Warp concavity weight (NaN curvature: weight 0.5, as the reference)."""
    kc = warp_kernels("concavity")
    w = api.wrinkledness_of(frame, nopts, eopts)
    wt = kc.concavity_weight(kc.concavity(frame.depth, intrinsics=tuple(frame.intrinsics), mask=frame.user_mask,
                                          sigma=sigma), scale=scale)
    s = eopts.stride
    return w * wt[..., ::s, ::s].astype(w.dtype)


def reweighted_wrinkledness(
    depth,
    *,
    intrinsics=None,
    depth_unit: float | None = None,
    mask=None,
    window: int = 33,
    bins: Any = 64,
    voting: str = "hard",
    joint: bool = True,
    normal_method: str = "gradient",
    normal_window: int = 9,
    depth_change_factor: float = 0.02,
    polar_cap: float | None = None,
    inclination_range=DEFAULT_INCLINATION_RANGE,
    base: float | None = None,
    stride: int = 1,
    concavity_sigma: float | None = None,
    concavity_scale: float = DEFAULT_CONCAVITY_SCALE,
    chunk: int = 64,
    backend: str = "numpy",
    _warp_placement: str | None = None,
):
    """Wrinkledness times the concavity weight: concave folds stop winning (paper section 2, test 5).

    Args:
      depth, intrinsics, depth_unit, mask, window, bins, voting, joint, normal_method, normal_window,
        depth_change_factor, polar_cap, inclination_range, base, stride, chunk: as `wrinkledness`.
      concavity_sigma: pixels; the curvature's support scale (None = window / 5).
      concavity_scale: 1/m, as `concavity_weight`.
      backend: "numpy", "jax" or "warp" (where "warp" runs: see `estimate_normals`).

    Returns:
      [..., H', W'] map in [0, the wrinkledness) (nats times a weight in (0, 1)).
    """
    v.check_backend(backend)
    frame = make_frame(depth, intrinsics=intrinsics, depth_unit=depth_unit, mask=mask, backend=backend)
    nopts = v.normal_options(frame.shape, normal_method, normal_window, depth_change_factor)
    eopts = v.entropy_options(frame.shape, window, bins, voting, joint, polar_cap, inclination_range, base, stride,
                              chunk, default_cap=math.radians(DEFAULT_POLAR_CAP_DEG))
    sigma, scale = concavity_options(eopts, concavity_sigma, concavity_scale)
    if backend == "warp":
        frame, back = warp_frame(frame, _warp_placement)
        return back(_reweighted_warp(frame, nopts, eopts, sigma, scale))
    return run(_reweighted_core, backend, (frame.z, frame.valid, frame.mask), intr=tuple(frame.intrinsics),
               nopts=nopts, eopts=eopts, sigma=sigma, scale=scale)


# ------------------------------------------------------------------------------------ descriptors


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
    _warp_placement: str | None = None,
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
      backend: "numpy", "jax" or "warp" (where "warp" runs: see `estimate_normals`).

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
        (inclination, azimuth, valid), back = warp_inputs(_warp_placement, inclination, azimuth, valid)
        return back(warp_kernels("descriptors").angle_descriptors(inclination, azimuth, valid=valid,
                                                                  **_warp_opts(opts)))
    xp = api.xp_of(backend)
    return run(_descriptor_core, backend, (inclination, azimuth, mask_array(xp, valid, shape)), opts=opts)


def depth_descriptors(
    depth,
    *,
    intrinsics=None,
    depth_unit: float | None = None,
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
    _warp_placement: str | None = None,
):
    """`angle_descriptors` of a depth image's normals (normals as `estimate_normals`, mask as
    `wrinkledness`; polar_cap None = 5 degrees, as `wrinkledness`; where backend "warp" runs: see
    `estimate_normals`).

    Returns:
      [..., H', W', cells^2 n_codes] descriptor field.
    """
    v.check_backend(backend)
    frame = make_frame(depth, intrinsics=intrinsics, depth_unit=depth_unit, mask=mask, backend=backend)
    nopts = v.normal_options(frame.shape, normal_method, normal_window, depth_change_factor)
    opts = _descriptor_opts(frame.shape, window, cells, bins, voting, normalize, stride, inclination_range,
                            polar_cap, math.radians(DEFAULT_POLAR_CAP_DEG), chunk)
    if backend == "warp":
        wframe, back = warp_frame(frame, _warp_placement)
        return back(warp_kernels("descriptors").depth_descriptors(wframe.depth, mask=wframe.user_mask,
                                                                  **api.warp_normal_kw(frame, nopts),
                                                                  **_warp_opts(opts)))
    return run(_depth_descriptor_core, backend, (frame.z, frame.valid, frame.mask), intr=tuple(frame.intrinsics),
               nopts=nopts, opts=opts)


def _descriptor_entropy_core(xp, desc, *, cells, mode, base):
    return stage_modules(xp).descriptors.descriptor_entropy(desc, cells, mode, base)


def descriptor_entropy(descriptors, *, cells: int, mode: str = "mean", base: float | None = None,
                       backend: str = "numpy", _warp_placement: str | None = None):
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
      backend: "numpy", "jax" or "warp" (where "warp" runs: see `estimate_normals`).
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
        (descriptors,), back = warp_inputs(_warp_placement, descriptors)
        return back(warp_kernels("descriptors").descriptor_entropy(descriptors, cells=int(cells), mode=mode,
                                                                   base=v.check_base(base)))
    return run(_descriptor_entropy_core, backend, (descriptors,), cells=int(cells), mode=mode, base=v.check_base(base))
