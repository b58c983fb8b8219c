"""Wrinkledness whose windows keep to the centre's layer of cloth (paper section 2, test 4)."""
from __future__ import annotations

import math
from typing import Any

from . import api
from . import validation as v
from .dispatch import batched, run, stage_modules, warp_kernels
from .frame import make_frame
from .options import DEFAULT_INCLINATION_RANGE, DEFAULT_POLAR_CAP_DEG

CONTINUITY_MODES = ("connected", "depth")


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
    H' W' w^2 (every window its own histogram) instead of `wrinkledness`'s box sums
    (`python benchmarks/extensions.py` times both).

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
    frame = make_frame(depth, intrinsics=intrinsics, mask=mask, backend=backend)
    nopts = v.normal_options(frame.shape, normal_method, normal_window, depth_change_factor)
    eopts = v.entropy_options(frame.shape, window, bins, voting, joint, polar_cap, inclination_range, base, stride,
                              default_cap=math.radians(DEFAULT_POLAR_CAP_DEG))
    copts = continuity_options(continuity, continuity_factor, continuity_tolerance, nopts.depth_change_factor, block)
    return continuous_of(frame, nopts, eopts, copts)


def continuous_of(frame, nopts, eopts, copts):
    """`continuous_wrinkledness` of a validated Frame with its option records."""
    if frame.backend == "warp":
        return continuous_warp(frame, nopts, eopts, copts)
    return run(_continuous_core, frame.backend, (frame.z, frame.valid, frame.mask), intr=tuple(frame.intrinsics),
               nopts=nopts, eopts=eopts, copts=copts)
