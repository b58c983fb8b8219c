"""Beyond the paper: multiscale entropy, subdivided descriptors, concavity, continuity, graspability.

The paper ends with what would make its measure robust (paper.md sections 1.1, 2, 3); each is built
here in the NumPy reference and in JAX, with the same stage names side by side
(reference/{multiscale,descriptors,concavity,continuity,graspability}.py and jax_impl/ the same).
Public functions validate once, statically (jit-safe; the option blocks shared with
`wrinkledness` are validation.normal_options / entropy_options), then dispatch on `backend=`; the
JAX stage compositions are jitted with their options static. `backend="warp"` runs the Warp kernels
of the same stage names (kernels/{multiscale,descriptors,concavity,continuity}.py), on Warp's CPU
device for NumPy inputs and where the arrays live for JAX inputs (differentiable there as well).
"""
from __future__ import annotations

import functools
import math
from typing import Any, NamedTuple

import numpy as np

from . import api
from . import validation as v
from .api import DEFAULT_INCLINATION_RANGE, DEFAULT_POLAR_CAP_DEG

# Graspability cue weights (normalised to sum 1). Measured with the cues of select_grasp on the sample
# scenes at 240 x 320 (6 variants x seeds 0-13 = 84 frames, window 17; README "Beyond the paper"),
# frames whose grasp lands on a true wrinkle, for (entropy, convexity, height, volume) weights:
# (0.5, 0.5, 0, 0) 84, (0.48, 0.48, 0.02, 0.02) 84, (0.45, 0.45, 0.05, 0.05) 79, (0.4, 0.4, 0.1, 0.1)
# 71, all equal 56; entropy alone 55, convexity alone 82. Two scenes are built so that the highest and
# bulkiest cloth is the wrong place (the paper's third and fifth experiments), so height and volume
# only break ties between folds of similar entropy and convexity.
GRASP_WEIGHTS = {"entropy": 0.48, "convexity": 0.48, "height": 0.02, "volume": 0.02}
COMBINE_METHODS = ("geometric", "mean", "max")
NORMALIZATIONS = ("none", "l1", "l2", "hellinger")
ENTROPY_MODES = ("cells", "mean", "concat")
CONTINUITY_MODES = ("connected", "depth")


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


class Graspability(NamedTuple):
    """The combined graspability score and its cues, each [H', W'] on the stride grid.

    Attributes:
      score: sum_k weights[k] * cue_k, in [0, 1] on the cloth.
      entropy: wrinkledness rescaled to [0, 1] on the cloth (raw nats in `raw_entropy`).
      convexity: the concavity weight rescaled to [0, 1] on the cloth (1 = sharpest convex fold).
      height: height above the table rescaled to [0, 1] on the cloth.
      volume: cloth volume above the table within reach, rescaled to [0, 1] on the cloth.
      raw_entropy: nats; curvature: mean curvature, 1/m (concave > 0; 0 where undefined);
      raw_height: metres; raw_volume: cubic metres.
    """

    score: Any
    entropy: Any
    convexity: Any
    height: Any
    volume: Any
    raw_entropy: Any
    curvature: Any
    raw_height: Any
    raw_volume: Any


# ------------------------------------------------------------------------------------------ helpers


def _mods(xp):
    """The stage modules of one backend, by stage name."""
    import types

    if xp is np:
        from .reference import angles, camera, concavity, continuity, descriptors, graspability, multiscale
    else:
        from .jax_impl import angles, camera, concavity, continuity, descriptors, graspability, multiscale
    return types.SimpleNamespace(angles=angles, camera=camera, concavity=concavity, continuity=continuity,
                                 descriptors=descriptors, graspability=graspability, multiscale=multiscale)


def _xp(backend):
    return api._np_or_jax(backend)


_check_bool = v.check_bool
_normal_opts = v.normal_options


def _entropy_opts(shape, window, bins, voting, joint, polar_cap, inclination_range, base, stride, default_cap):
    """validation.entropy_options; polar_cap None means 5 degrees when default_cap (as `wrinkledness`), else 0."""
    return v.entropy_options(shape, window, bins, voting, joint, polar_cap, inclination_range, base, stride,
                             math.radians(DEFAULT_POLAR_CAP_DEG) if default_cap else 0.0)


def _kernels(module):
    """A Warp stage module, imported only now (importing wrinkle_jax never imports Warp)."""
    import importlib

    api._warp()  # the clear ImportError when Warp is missing
    return importlib.import_module(f"wrinkle_jax.kernels.{module}")


def _warp_normal_kw(nopts):
    return dict(intrinsics=nopts["intr"], normal_method=nopts["method"], normal_window=nopts["nwindow"],
                depth_change_factor=nopts["factor"])


def _mask_array(xp, mask, shape):
    if mask is None:
        return xp.ones(shape, bool)
    return xp.broadcast_to(xp.asarray(mask).astype(bool), shape)


def _vote_sets(M, inc, az, ok, bins, voting, joint, inclination_range, polar_cap):
    if joint:
        codes, weights, n_codes = M.angles.joint_votes(inc, az, ok, bins, inclination_range, voting, polar_cap)
        return [((codes, weights), n_codes)]
    return list(M.angles.marginal_votes(inc, az, ok, bins, inclination_range, voting, polar_cap))


def _n_codes(bins, joint, polar_cap, voting):
    """(codes per histogram, codes one pixel's vote can touch per histogram)."""
    cap = 1 if polar_cap > 0 else 0
    k = 1 if voting == "hard" else 2
    if joint:
        return [bins[0] * bins[1] + cap], [k * k + cap]
    return [bins[0], bins[1] + cap], [k, k + cap]


def _normals(xp, depth, intr, method, nwindow, factor):
    """(normals with finite placeholders, ok) of one frame, inside a trace for JAX."""
    return api._normals_and_validity(depth, intr, method, nwindow, factor,
                                     "numpy" if xp is np else "jax", jitted=xp is not np)


_JAX_CACHE: dict = {}


def _jitted(core, static):
    """core(xp, *arrays, **static) jitted for JAX once per core, its options static."""
    key = core.__name__
    if key not in _JAX_CACHE:
        import jax
        import jax.numpy as jnp

        _JAX_CACHE[key] = jax.jit(functools.partial(core, jnp), static_argnames=static)
    return _JAX_CACHE[key]


def _run(core, backend, arrays, static):
    if backend == "jax":
        import jax.numpy as jnp

        arrays = [None if a is None else jnp.asarray(a) for a in arrays]
        return _jitted(core, tuple(static))(*arrays, **static)
    return core(np, *[None if a is None else np.asarray(a) for a in arrays], **static)


# --------------------------------------------------------------------------------------- multiscale


def _multiscale_core(xp, depth, mask, *, intr, method, nwindow, factor, plan, bins, voting, joint,
                     base, stride, inclination_range, polar_cap, chunk):
    M = _mods(xp)
    extra = {} if xp is np else dict(chunk=chunk)

    def single(d, m):
        n, ok = _normals(xp, d, intr, method, nwindow, factor)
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
            sets = _vote_sets(M, inc, az, ok, bins, voting, joint, inclination_range, polar_cap)
            wins = [plan[i][1] for i in idx]
            maps = M.multiscale.windowed_entropy_multi(sets, ok, wins, stride if level == 0 else 1, base, **extra)
            for i, mp in zip(idx, maps):
                out[i] = mp if level == 0 else M.multiscale.upsample_to_grid(mp, level, shape, stride)
        return xp.stack(out)

    return api._batched(single, "numpy" if xp is np else "jax", depth.ndim == 3, (depth, mask))


def multiscale_wrinkledness(
    depth,
    *,
    intrinsics=None,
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
) -> Multiscale:
    """Wrinkledness at several support sizes (paper section 1.1, figure 3: 15, 33 and 65 pixels).

    Args:
      depth: [H, W] or [N, H, W], float metres or uint16 millimetres (holes allowed).
      intrinsics, mask, bins, voting, joint, normal_method, normal_window, depth_change_factor,
        polar_cap, inclination_range, base, stride, chunk: as `wrinkledness`.
      windows: odd window sides in image pixels, each at most the image's smaller side.
      pyramid: False: every window on the full-resolution normals, all windows served by one pass
        over the bins. True: window W runs on the coarsest level of the 2 x 2-averaged normal
        pyramid where it is still at least `min_window` pixels (with the odd side nearest to
        W / 2^level); the map is read back at the output grid. Much cheaper for large windows
        (README "Beyond the paper" has the timings); the effective windows are reported.
      min_window: smallest window side on a pyramid level (odd, >= 3).
      backend: "numpy", "jax" or "warp" (one sliding-window entropy pass per window; for JAX input
        differentiable in the depth).

    Returns:
      Multiscale(maps [S, H', W'] (or [N, S, H', W']), windows, levels, bounds).

    >>> import numpy as np
    >>> ms = multiscale_wrinkledness(np.full((40, 40), 0.7), windows=(5, 9), bins=8)
    >>> ms.maps.shape, ms.windows
    ((2, 40, 40), (5, 9))
    """
    v.check_backend(backend)
    shape, _ = v.check_depth(depth)
    nopts = _normal_opts(shape, normal_method, normal_window, depth_change_factor, intrinsics)
    if not isinstance(windows, (tuple, list)) or not windows:
        raise TypeError(f"windows must be a non-empty tuple of odd window sides, e.g. (15, 33, 65), got {windows!r}.")
    wins = tuple(v.check_window(w, shape[-2:], name="windows[i]") for w in windows)
    pyramid = _check_bool("pyramid", pyramid)
    min_window = v.check_window(min_window, shape[-2:], name="min_window")
    eopts = _entropy_opts(shape, wins[0], bins, voting, joint, polar_cap, inclination_range, base, stride, True)
    eopts.pop("window")
    v.check_mask("mask", mask, shape)
    chunk = v.check_positive_int("chunk", chunk)
    from .reference.multiscale import entropy_bound, pyramid_plan

    plan = tuple(pyramid_plan(wins, pyramid, min_window))
    ncodes, nvotes = _n_codes(eopts["bins"], eopts["joint"], eopts["polar_cap"], eopts["voting"])
    bounds = tuple(entropy_bound(ncodes, nvotes, w, eopts["base"]) for _, w in plan)
    if backend == "warp":
        maps = _kernels("multiscale").multiscale_wrinkledness(depth, mask=mask, plan=plan, **_warp_normal_kw(nopts),
                                                              **eopts)
    else:
        xp = _xp(backend)
        m = _mask_array(xp, mask, shape)
        maps = _run(_multiscale_core, backend, (depth, m),
                    dict(plan=plan, chunk=chunk, **{k: nopts[k] for k in nopts}, **eopts))
    return Multiscale(maps=maps, windows=tuple(w * 2**lv for lv, w in plan),
                      levels=tuple(lv for lv, _ in plan), bounds=bounds)


def _combine_core(xp, maps, *, method, weights, bounds):
    return _mods(xp).multiscale.combine_scales(maps, method, weights, bounds)


def combine_scales(stack, *, method: str = "geometric", weights=None, bounds=None, backend: str = "numpy"):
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
      backend: "numpy", "jax" or "warp".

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
        return _kernels("multiscale").combine_scales(maps, method=method, weights=weights, bounds=bounds)
    return _run(_combine_core, backend, (maps,), dict(method=method, weights=weights, bounds=bounds))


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


# -------------------------------------------------------------------------------------- descriptors


def _descriptor_core(xp, inc, az, valid, *, window, cells, bins, voting, stride, inclination_range,
                     polar_cap, normalize, chunk):
    M = _mods(xp)
    extra = {} if xp is np else dict(chunk=chunk)

    def single(i, a, m):
        m = m & xp.isfinite(i) & xp.isfinite(a)
        i, a = xp.where(m, i, 0), xp.where(m, a, 0)
        codes, weights, n_codes = M.angles.joint_votes(i, a, m, bins, inclination_range, voting, polar_cap)
        d = M.descriptors.descriptor_field(codes, weights, n_codes, window, cells, stride, **extra)
        return M.descriptors.normalize(d, normalize)

    return api._batched(single, "numpy" if xp is np else "jax", inc.ndim == 3, (inc, az, valid))


def _depth_descriptor_core(xp, depth, mask, *, intr, method, nwindow, factor, **opts):
    M = _mods(xp)

    def single(d, m):
        n, ok = _normals(xp, d, intr, method, nwindow, factor)
        inc, az = M.angles.normal_angles(n)
        return _descriptor_core(xp, inc, az, ok & m, **opts)

    return api._batched(single, "numpy" if xp is np else "jax", depth.ndim == 3, (depth, mask))


def _descriptor_opts(shape, window, cells, bins, voting, normalize, stride, inclination_range, polar_cap,
                     default_cap, chunk):
    e = _entropy_opts(shape, window, bins, voting, True, polar_cap, inclination_range, None, stride, default_cap)
    if isinstance(cells, bool) or not isinstance(cells, (int, np.integer)) or not 1 <= int(cells) <= 4:
        raise ValueError(f"cells must be 1, 2, 3 or 4 (the window is split into cells x cells), got {cells!r}.")
    cells = int(cells)
    if cells > e["window"]:
        raise ValueError(f"cells={cells} needs a window of at least {cells} pixels, got {e['window']}.")
    v.check_choice("normalize", normalize, NORMALIZATIONS)
    return dict(window=e["window"], cells=cells, bins=e["bins"], voting=voting, stride=e["stride"],
                inclination_range=e["inclination_range"], polar_cap=e["polar_cap"], normalize=normalize,
                chunk=v.check_positive_int("chunk", chunk))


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
                            polar_cap, False, chunk)
    v.check_mask("valid", valid, shape)
    if backend == "warp":
        opts.pop("chunk")
        return _kernels("descriptors").angle_descriptors(inclination, azimuth, valid=valid, **opts)
    xp = _xp(backend)
    m = _mask_array(xp, valid, shape)
    return _run(_descriptor_core, backend, (inclination, azimuth, m), opts)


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
    shape, _ = v.check_depth(depth)
    nopts = _normal_opts(shape, normal_method, normal_window, depth_change_factor, intrinsics)
    opts = _descriptor_opts(shape, window, cells, bins, voting, normalize, stride, inclination_range,
                            polar_cap, True, chunk)
    v.check_mask("mask", mask, shape)
    if backend == "warp":
        opts.pop("chunk")
        return _kernels("descriptors").depth_descriptors(depth, mask=mask, **_warp_normal_kw(nopts), **opts)
    xp = _xp(backend)
    return _run(_depth_descriptor_core, backend, (depth, _mask_array(xp, mask, shape)), dict(**nopts, **opts))


def _descriptor_entropy_core(xp, desc, *, cells, mode, base):
    return _mods(xp).descriptors.descriptor_entropy(desc, cells, mode, base)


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
        return _kernels("descriptors").descriptor_entropy(descriptors, cells=int(cells), mode=mode,
                                                          base=v.check_base(base))
    return _run(_descriptor_entropy_core, backend, (descriptors,),
                dict(cells=int(cells), mode=mode, base=v.check_base(base)))


# ---------------------------------------------------------------------------------------- concavity

DEFAULT_CONCAVITY_SIGMA = 33 / 5  # pixels: a fifth of the paper's window at 480 x 640 (measured, README)
DEFAULT_CONCAVITY_SCALE = 20.0  # 1/m: the curvature of a 5 cm radius


def _curvature_single(xp, d, m, intr, sigma):
    M = _mods(xp)
    z, valid = M.camera.depth_to_metres(d)
    zs, ok = M.concavity.smooth_depth(z, valid & m, sigma)
    pts = M.camera.depth_to_points(zs, ok, intr)
    return M.concavity.mean_curvature(pts, ok)


def _concavity_core(xp, depth, mask, *, intr, sigma):
    def single(d, m):
        h, defined = _curvature_single(xp, d, m, intr, sigma)
        return xp.where(defined, h, xp.nan)

    return api._batched(single, "numpy" if xp is np else "jax", depth.ndim == 3, (depth, mask))


def concavity(depth, *, intrinsics=None, mask=None, sigma: float = DEFAULT_CONCAVITY_SIGMA, backend: str = "numpy"):
    """Signed mean curvature of the smoothed depth surface, seen from the camera (1/m).

    The depth (holes and, with `mask`, everything outside the cloth left out) is smoothed by a
    normalised Gaussian of `sigma` pixels (the support scale), back-projected, and its mean curvature
    taken from the fundamental forms with the normal facing the camera: > 0 concave (a bowl), < 0
    convex (a fold, a mound), 0 flat; a sphere of radius R gives 1/R in size.

    Args:
      depth: [H, W] or [N, H, W], float metres or uint16 millimetres.
      intrinsics: as `estimate_normals`; mask: optional cloth mask [H, W].
      sigma: Gaussian sigma in pixels (default 33 / 5 = 6.6: a fifth of the paper's window, the
        support scale that `reweighted_wrinkledness` uses by default).
      backend: "numpy", "jax" or "warp".

    Returns:
      [..., H, W] curvature in 1/m, NaN where undefined (the smoothed surface or a neighbour missing).

    >>> import numpy as np
    >>> c = concavity(np.full((30, 30), 0.7), sigma=2.0)
    >>> bool(abs(c[15, 15]) < 1e-6)
    True
    """
    v.check_backend(backend)
    shape, _ = v.check_depth(depth)
    intr = tuple(v.check_intrinsics(intrinsics, shape[-2:]))
    sigma = v.check_positive_float("sigma", sigma)
    v.check_mask("mask", mask, shape)
    if backend == "warp":
        return _kernels("concavity").concavity(depth, intrinsics=intr, mask=mask, sigma=sigma)
    xp = _xp(backend)
    return _run(_concavity_core, backend, (depth, _mask_array(xp, mask, shape)), dict(intr=intr, sigma=sigma))


def _weight_core(xp, curv, *, scale):
    c = xp.where(xp.isfinite(curv), curv, 0)
    return _mods(xp).concavity.concavity_weight(c, scale)


def concavity_weight(curvature, *, scale: float = DEFAULT_CONCAVITY_SCALE, backend: str = "numpy"):
    """The re-weighting factor 1 / (1 + exp(H / scale)) in (0, 1) of a curvature map.

    0.5 where flat or undefined (NaN), towards 1 on convex folds, towards 0 in concavities.

    Args:
      curvature: [...] 1/m, as `concavity` returns.
      scale: 1/m (default 20: a 5 cm radius of curvature changes the weight by e).
      backend: "numpy", "jax" or "warp".
    """
    v.check_backend(backend)
    if not hasattr(curvature, "dtype") or np.dtype(curvature.dtype).kind != "f":
        raise TypeError(f"curvature must be a float array (1/m), got {type(curvature).__name__}.")
    scale = v.check_positive_float("scale", scale)
    if backend == "warp":
        return _kernels("concavity").concavity_weight(curvature, scale=scale)
    return _run(_weight_core, backend, (curvature,), dict(scale=scale))


def _reweighted_core(xp, depth, mask, *, intr, method, nwindow, factor, sigma, scale, chunk, **eopts):
    M = _mods(xp)
    stride = eopts["stride"]

    def single(d, m):
        n, ok = _normals(xp, d, intr, method, nwindow, factor)
        inc, az = M.angles.normal_angles(n)
        w = api._entropy_stage(xp, inc, az, ok & m, chunk=chunk, **eopts)
        h, defined = _curvature_single(xp, d, m, intr, sigma)
        wt = M.concavity.concavity_weight(xp.where(defined, h, 0), scale)
        return w * wt[::stride, ::stride].astype(w.dtype)

    return api._batched(single, "numpy" if xp is np else "jax", depth.ndim == 3, (depth, mask))


def _reweighted_warp(depth, mask, nopts, eopts, sigma, scale):
    """Warp wrinkledness x the Warp concavity weight (NaN curvature: weight 0.5, as the reference)."""
    kc = _kernels("concavity")
    w = _kernels("pipeline").wrinkledness(depth, mask=mask, **_warp_normal_kw(nopts), **eopts)
    wt = kc.concavity_weight(kc.concavity(depth, intrinsics=nopts["intr"], mask=mask, sigma=sigma), scale=scale)
    s = eopts["stride"]
    return w * wt[..., ::s, ::s].astype(w.dtype)


def reweighted_wrinkledness(
    depth,
    *,
    intrinsics=None,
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
):
    """Wrinkledness times the concavity weight: concave folds stop winning (paper section 2, test 5).

    Args:
      depth, intrinsics, mask, window, bins, voting, joint, normal_method, normal_window,
        depth_change_factor, polar_cap, inclination_range, base, stride, chunk: as `wrinkledness`.
      concavity_sigma: pixels; the curvature's support scale (None = window / 5).
      concavity_scale: 1/m, as `concavity_weight`.
      backend: "numpy", "jax" or "warp".

    Returns:
      [..., H', W'] map in [0, the wrinkledness) (nats times a weight in (0, 1)).
    """
    v.check_backend(backend)
    shape, _ = v.check_depth(depth)
    nopts = _normal_opts(shape, normal_method, normal_window, depth_change_factor, intrinsics)
    eopts = _entropy_opts(shape, window, bins, voting, joint, polar_cap, inclination_range, base, stride, True)
    sigma = (eopts["window"] / 5 if concavity_sigma is None
             else v.check_positive_float("concavity_sigma", concavity_sigma))
    scale = v.check_positive_float("concavity_scale", concavity_scale)
    v.check_mask("mask", mask, shape)
    if backend == "warp":
        return _reweighted_warp(depth, mask, nopts, eopts, sigma, scale)
    xp = _xp(backend)
    return _run(_reweighted_core, backend, (depth, _mask_array(xp, mask, shape)),
                dict(**nopts, **eopts, sigma=sigma, scale=scale, chunk=v.check_positive_int("chunk", chunk)))


# --------------------------------------------------------------------------------------- continuity


def _continuous_single(xp, d, m, *, intr, method, nwindow, factor, window, bins, voting, joint, base,
                       stride, inclination_range, polar_cap, continuity, continuity_factor,
                       continuity_tolerance, block):
    M = _mods(xp)
    n, ok = _normals(xp, d, intr, method, nwindow, factor)
    ok = ok & m
    inc, az = M.angles.normal_angles(n)
    sets = _vote_sets(M, inc, az, ok, bins, voting, joint, inclination_range, polar_cap)
    z, _ = M.camera.depth_to_metres(d)
    return M.continuity.windowed_entropy_continuous(sets, ok, z, window, stride, base, continuity,
                                                    continuity_factor, continuity_tolerance, block)


def _continuous_core(xp, depth, mask, **opts):
    return api._batched(lambda d, m: _continuous_single(xp, d, m, **opts), "numpy" if xp is np else "jax",
                        depth.ndim == 3, (depth, mask))


def _continuity_opts(continuity, continuity_factor, continuity_tolerance, depth_change_factor, block):
    v.check_choice("continuity", continuity, CONTINUITY_MODES)
    cf = depth_change_factor if continuity_factor is None else v.check_positive_float(
        "continuity_factor", continuity_factor)
    tol = v.check_positive_float("continuity_tolerance", continuity_tolerance)
    return dict(continuity=continuity, continuity_factor=cf, continuity_tolerance=tol,
                block=v.check_positive_int("block", block))


def continuous_wrinkledness(
    depth,
    *,
    intrinsics=None,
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
    continuity_tolerance: float = 0.01,
    block: int = 8,
    backend: str = "numpy",
):
    """Wrinkledness whose windows keep to the centre's layer of cloth (paper section 2, test 4).

    A pixel votes in a centre's window only if it lies on the centre's layer:
      "connected": reachable from the centre inside the window by 4-neighbour steps between voting
                   pixels, no step crossing a depth jump larger than continuity_factor x depth
                   (default: depth_change_factor, the edges `estimate_normals` already respects);
      "depth":     within continuity_tolerance metres of the centre's depth.
    A centre that casts no vote (hole, outside the mask) scores 0. Exact in both backends; the cost is
    H' W' w^2 (every window its own histogram) instead of `wrinkledness`'s box sums: see README
    "Beyond the paper" for timings.

    Args:
      depth, intrinsics, mask, window, bins, voting, joint, normal_method, normal_window,
        depth_change_factor, polar_cap, inclination_range, base, stride: as `wrinkledness`.
      continuity: "connected" or "depth".
      continuity_factor: relative depth jump that separates layers ("connected").
      continuity_tolerance: metres ("depth").
      block: centre rows per step (memory K w^2 x block x W').
      backend: "numpy", "jax" or "warp" (a breadth-first search per centre; for JAX input
        differentiable through soft votes, the layers carrying no gradient).

    Returns:
      [..., H', W'] entropy map.
    """
    v.check_backend(backend)
    shape, _ = v.check_depth(depth)
    nopts = _normal_opts(shape, normal_method, normal_window, depth_change_factor, intrinsics)
    eopts = _entropy_opts(shape, window, bins, voting, joint, polar_cap, inclination_range, base, stride, True)
    copts = _continuity_opts(continuity, continuity_factor, continuity_tolerance, nopts["factor"], block)
    v.check_mask("mask", mask, shape)
    if backend == "warp":
        copts.pop("block")
        return _kernels("continuity").continuous_wrinkledness(depth, mask=mask, **_warp_normal_kw(nopts), **eopts,
                                                              **copts)
    xp = _xp(backend)
    return _run(_continuous_core, backend, (depth, _mask_array(xp, mask, shape)), dict(**nopts, **eopts, **copts))


# ------------------------------------------------------------------------------------- graspability


def _graspability_core(xp, depth, mask, normal, offset, entropy, *, intr, method, nwindow, factor, sigma, scale,
                       radius, weights, chunk, continuity_opts, **eopts):
    M = _mods(xp)
    stride = eopts["stride"]

    def single(d, m, pn, pd, given):
        if given is not None:
            ent = given
        elif continuity_opts is None:
            n, ok = _normals(xp, d, intr, method, nwindow, factor)
            inc, az = M.angles.normal_angles(n)
            ent = api._entropy_stage(xp, inc, az, ok & m, chunk=chunk, **eopts)
        else:
            ent = _continuous_single(xp, d, m, intr=intr, method=method, nwindow=nwindow, factor=factor,
                                     **eopts, **dict(continuity_opts))
        curv, defined = _curvature_single(xp, d, m, intr, sigma)
        z, valid = M.camera.depth_to_metres(d)
        pts = M.camera.depth_to_points(z, valid, intr)
        height = xp.where(valid, xp.sum(pts * pn.astype(z.dtype), axis=-1) + pd.astype(z.dtype), 0)
        on = valid & m
        vol = M.graspability.local_volume(height, z, on, intr[0], intr[1], radius)
        conv = M.concavity.concavity_weight(xp.where(defined, curv, 0), scale)

        def grid(a):
            return a[::stride, ::stride]

        g_m, g_on = grid(m), grid(on)
        g = M.graspability
        cues = dict(entropy=g.rescale_on(ent, g_m), convexity=g.rescale_on(grid(conv), g_m),
                    height=g.rescale_on(grid(height), g_on), volume=g.rescale_on(grid(vol), g_m))
        dt = ent.dtype
        cues = {k: c.astype(dt) for k, c in cues.items()}
        score = g.combine_cues(cues, dict(weights))
        return (score, cues["entropy"], cues["convexity"], cues["height"], cues["volume"], ent,
                grid(xp.where(defined, curv, 0)).astype(dt), grid(height).astype(dt), grid(vol).astype(dt))

    if entropy is None:
        return api._batched(lambda d, m, pn, pd: single(d, m, pn, pd, None), "numpy" if xp is np else "jax",
                            depth.ndim == 3, (depth, mask, normal, offset))
    return api._batched(single, "numpy" if xp is np else "jax", depth.ndim == 3, (depth, mask, normal, offset, entropy))


def _check_grasp_weights(weights):
    if weights is None:
        return tuple(GRASP_WEIGHTS.items())
    if not isinstance(weights, dict) or set(weights) - set(GRASP_WEIGHTS):
        raise ValueError(f"weights must be a dict with keys among {tuple(GRASP_WEIGHTS)}, got {weights!r}.")
    w = {k: float(weights.get(k, 0.0)) for k in GRASP_WEIGHTS}
    if any(x < 0 or not math.isfinite(x) for x in w.values()) or sum(w.values()) <= 0:
        raise ValueError(f"weights must be non-negative with a positive sum, got {weights!r}.")
    tot = sum(w.values())
    return tuple((k, x / tot) for k, x in w.items())


def _concrete_depth_m(depth):
    from .reference.camera import depth_to_metres

    if v._is_tracer(depth):
        return None
    z, valid = depth_to_metres(np.asarray(depth))
    return np.where(valid, z, np.nan)


def graspability(
    depth,
    *,
    intrinsics=None,
    mask=None,
    plane=None,
    weights=None,
    reach: float = 0.03,
    reference_depth: float | None = None,
    window: int = 33,
    bins: Any = 64,
    voting: str = "hard",
    joint: bool = True,
    stride: int = 1,
    polar_cap: float | None = None,
    normal_method: str = "gradient",
    normal_window: int = 9,
    depth_change_factor: float = 0.02,
    concavity_sigma: float | None = None,
    concavity_scale: float = DEFAULT_CONCAVITY_SCALE,
    continuity: str | None = None,
    continuity_factor: float | None = None,
    continuity_tolerance: float = 0.01,
    chunk: int = 64,
    backend: str = "numpy",
) -> Graspability:
    """Combined graspability: entropy, convexity, height above the table and cloth volume within reach.

    Each cue is rescaled to [0, 1] by its minimum and maximum over the cloth (`mask`); the score is
    their weighted mean, default weights GRASP_WEIGHTS = entropy 0.48, convexity 0.48, height 0.02,
    volume 0.02 (measured: see there and README "Beyond the paper").

    Args:
      depth: [H, W] or [N, H, W], float metres or uint16 millimetres.
      intrinsics, window, bins, voting, joint, stride, polar_cap, normal_method, normal_window,
        depth_change_factor, chunk: as `wrinkledness`.
      mask: cloth mask [H, W] (None = every pixel is cloth).
      plane: the table plane (normal [3] towards the camera, offset) with height = n . p + d, as
        `fit_table_plane` returns ([N, 3] and [N] for a batch). None: fitted (RANSAC) to the valid
        pixels outside the mask, which needs concrete (not traced) depth.
      weights: dict with keys among entropy, convexity, height, volume (missing = 0), normalised.
      reach: radius in metres of the disk within which cloth volume counts (the hand's reach).
      reference_depth: metres; the reach in pixels is reach * fx / reference_depth (None = the
        median depth of the cloth, which needs concrete depth).
      concavity_sigma, concavity_scale: as `reweighted_wrinkledness`.
      continuity, continuity_factor, continuity_tolerance: None, or the entropy cue from
        `continuous_wrinkledness` with these options.
      backend: "numpy" or "jax"; "warp" computes the entropy cue with the Warp `wrinkledness` (or
        `continuous_wrinkledness`) and the other cues with NumPy.

    Returns:
      Graspability(score, entropy, convexity, height, volume, raw_entropy, curvature, raw_height,
      raw_volume), each [..., H', W'].
    """
    v.check_backend(backend)
    shape, _ = v.check_depth(depth)
    nopts = _normal_opts(shape, normal_method, normal_window, depth_change_factor, intrinsics)
    eopts = _entropy_opts(shape, window, bins, voting, joint, polar_cap, DEFAULT_INCLINATION_RANGE, None,
                          stride, True)
    sigma = (eopts["window"] / 5 if concavity_sigma is None
             else v.check_positive_float("concavity_sigma", concavity_sigma))
    scale = v.check_positive_float("concavity_scale", concavity_scale)
    wts = _check_grasp_weights(weights)
    reach = v.check_positive_float("reach", reach)
    v.check_mask("mask", mask, shape)
    copts = None
    if continuity is not None:
        copts = tuple(_continuity_opts(continuity, continuity_factor, continuity_tolerance, nopts["factor"], 8).items())
    batched = len(shape) == 3
    zc = None
    if plane is None or reference_depth is None:
        zc = _concrete_depth_m(depth)
        if zc is None:
            raise ValueError("graspability under a JAX trace needs plane= and reference_depth= (the table plane "
                             "fit and the median cloth depth need concrete depth values).")
    m_np = None if mask is None or v._is_tracer(mask) else np.broadcast_to(np.asarray(mask).astype(bool), shape)
    if reference_depth is None:
        cloth = np.isfinite(zc) & (True if m_np is None else m_np)
        reference_depth = float(np.median(zc[cloth])) if cloth.any() else float(np.nanmedian(zc))
    reference_depth = v.check_positive_float("reference_depth", reference_depth)
    radius = max(1, int(round(reach * nopts["intr"][0] / reference_depth)))
    if plane is None:
        normal, offset = _fit_planes(zc, m_np, nopts["intr"])
    else:
        try:
            normal, offset = plane
        except (TypeError, ValueError):
            raise TypeError(f"plane must be (normal [3], offset), as fit_table_plane returns, got {plane!r}.") from None
    given = None
    if backend == "warp":
        if copts is None:
            given = _kernels("pipeline").wrinkledness(np.asarray(depth), mask=mask, **_warp_normal_kw(nopts), **eopts)
        else:
            c = dict(copts)
            c.pop("block")
            given = _kernels("continuity").continuous_wrinkledness(np.asarray(depth), mask=mask,
                                                                   **_warp_normal_kw(nopts), **eopts, **c)
        backend = "numpy"
    xp = _xp(backend)
    normal = xp.asarray(normal, dtype=float)
    offset = xp.asarray(offset, dtype=float)
    want_n, want_d = ((shape[0], 3), (shape[0],)) if batched else ((3,), ())
    if tuple(normal.shape) != want_n or tuple(offset.shape) != want_d:
        raise ValueError(f"plane must be normal {want_n} and offset {want_d} for depth of shape {shape}, "
                         f"got {tuple(normal.shape)} and {tuple(offset.shape)}.")
    out = _run(_graspability_core, backend, (depth, _mask_array(xp, mask, shape), normal, offset, given),
               dict(**nopts, **eopts, sigma=sigma, scale=scale, radius=radius, weights=wts,
                    chunk=v.check_positive_int("chunk", chunk), continuity_opts=copts))
    return Graspability(*out)


def _fit_planes(zc, mask, intr):
    from . import segmentation
    from .reference.camera import depth_to_points

    frames = zc[None] if zc.ndim == 2 else zc
    masks = [None] * len(frames) if mask is None else (mask[None] if mask.ndim == 2 else mask)
    ns, ds = [], []
    for z, m in zip(frames, masks):
        valid = np.isfinite(z)
        pts = np.where(valid[..., None], depth_to_points(np.where(valid, z, 0), valid, intr), np.nan)
        off = valid if m is None else valid & ~m
        try:
            n, d = segmentation.fit_table_plane(pts, valid=off)
        except ValueError:
            # Too little table in view: a plane facing the camera through the farthest cloth point.
            n, d = np.array([0.0, 0.0, -1.0]), float(np.nanmax(z[valid if m is None else valid & m]))
        ns.append(n)
        ds.append(d)
    if zc.ndim == 2:
        return ns[0], ds[0]
    return np.stack(ns), np.asarray(ds)
