"""Graspability: entropy, convexity, height above the table and cloth volume within reach, combined."""
from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import numpy as np

from . import api
from . import validation as v
from .dispatch import batched, run, stage_modules, warp_frame
from .ext_concavity import DEFAULT_CONCAVITY_SCALE, concavity_of, concavity_options, curvature_stage
from .ext_wrinkledness import DEFAULT_CONTINUITY_TOLERANCE, continuity_options, continuous_stage, continuous_warp
from .frame import make_frame
from .options import DEFAULT_INCLINATION_RANGE, DEFAULT_POLAR_CAP_DEG
from .reference.graspability import SUPPORT_FLAT_RADIUS, SUPPORT_SWEEP

# Graspability cue weights (normalised to sum 1), chosen with the cues of select_grasp on the sample
# scenes at 240 x 320 (6 variants x seeds 0-13 = 84 frames, window 17) by the frames whose grasp lands
# on a true wrinkle, for (entropy, convexity, height, volume) weights: (0.5, 0.5, 0, 0) 84,
# (0.48, 0.48, 0.02, 0.02) 84, (0.45, 0.45, 0.05, 0.05) 79, (0.4, 0.4, 0.1, 0.1) 71, all equal 56;
# entropy alone 55, convexity alone 82. Two scenes are built so that the highest and bulkiest cloth is
# the wrong place (the paper's third and fifth experiments), so height and volume only break ties
# between folds of similar entropy and convexity.
GRASP_WEIGHTS = {"entropy": 0.48, "convexity": 0.48, "height": 0.02, "volume": 0.02}

# The pinch factor's full height: a fold 3 cm above its surroundings (for the three-finger hand within
# `reach`) keeps its whole score, a lower one a share of it. Chosen on the families' training scenes
# (label-judged, 240 x 320, each scene under its sampled camera; benchmarks/evaluate_families.py) among
# none, 1, 1.5, 2, 3 and 4 cm: plateau 16 / 22 / 29 / 32 / 35 / 35 of 68, pile 29 / 29 / 31 / 31 / 31 /
# 31 of 31, large_material 31 / 31 / 31 / 30 / 31 / 31 of 31 (rays of 3.5 cm at every pixel; as built,
# 3 cm rays of 10 samples, plateau 37 of 68). Without it the default took the cloth's
# edge over a box (convex, wrinkled, and the fingertips cannot get under it): 2 of 32 held-out plateau
# scenes lifted by the simulated hand (docs/evaluation.md).
DEFAULT_PINCH_HEIGHT = 0.03
# The score takes max(pinch, PINCH_FLOOR): where no finger gets under any point (flat cloth) the cue
# mean still orders the points (else every score is 0 and the peaks fall in scan order); 1e-6 is a drop
# of 3e-8 m, so no point any finger gets under ranks below one it does not. No chosen pixel of the
# evaluation had a score below 0.26.
PINCH_FLOOR = 1e-6


class Graspability(NamedTuple):
    """The combined graspability score and its cues, each [H', W'] on the stride grid.

    Attributes:
      score: max(pinch, PINCH_FLOOR) x sum_k weights[k] * cue_k, in [0, 1] on the cloth.
      entropy: wrinkledness rescaled to [0, 1] on the cloth (raw nats in `raw_entropy`).
      convexity: the concavity weight rescaled to [0, 1] on the cloth (1 = sharpest convex fold).
      height: height above the table rescaled to [0, 1] on the cloth.
      volume: cloth volume above the table within reach, rescaled to [0, 1] on the cloth.
      raw_entropy: nats; curvature: mean curvature, 1/m (concave > 0; 0 where undefined);
      raw_height: metres; raw_volume: cubic metres.
      pinch: the pinch factor clip(raw_drop / pinch_height, 0, 1) (1 everywhere when pinch_height is None).
      raw_drop: metres the surface stands above its surroundings for a three-finger hand within reach,
        down to the support floor (`three_finger_drop`, `support_floor`; 0 everywhere when pinch_height
        is None: not computed).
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
    pinch: Any
    raw_drop: Any


def _cues(xp, z, valid, m, pn, pd, given_curv, intr, sigma, scale, radius, support=None):
    """The raw cues of one frame: (curvature (0 where undefined), height, on the cloth, volume, convexity,
    three-finger drop down to the support floor).

    support: None (no drop: 0), or (flat radius, sweep) in pixels (`hand_pixels`).

    given_curv: the curvature map computed by another backend (NaN where undefined), or None.
    """
    M = stage_modules(xp)
    if given_curv is None:
        curv, defined = curvature_stage(xp, z, valid, m, intr, sigma)
    else:
        defined = xp.isfinite(given_curv)
        curv = xp.where(defined, given_curv, 0)
    pts = M.camera.depth_to_points(z, valid, intr)
    height = xp.where(valid, xp.sum(pts * pn.astype(z.dtype), axis=-1) + pd.astype(z.dtype), 0)
    on = valid & m
    vol = M.graspability.local_volume(height, z, on, intr[0], intr[1], radius)
    conv = M.concavity.concavity_weight(xp.where(defined, curv, 0), scale)
    if support is None:
        drop = xp.zeros_like(height)
    else:
        g = M.graspability
        drop = g.supported_drop(g.three_finger_drop(height, valid, radius), height,
                                g.support_floor(height, valid, *support))
    return xp.where(defined, curv, 0), height, on, vol, conv, drop


def _graspability_single(xp, z, valid, m, pn, pd, given, given_curv, *, intr, nopts, eopts, sigma, scale, radius,
                         weights, copts, pinch_height, support):
    g = stage_modules(xp).graspability
    if given is not None:
        ent = given
    elif copts is None:
        ent = api.wrinkledness_stage(xp, z, valid, m, intr, nopts, eopts)
    else:
        ent = continuous_stage(xp, z, valid, m, intr, nopts, eopts, copts)
    curv, height, on, vol, conv, drop = _cues(xp, z, valid, m, pn, pd, given_curv, intr, sigma, scale, radius,
                                              support=None if pinch_height is None else support)

    def grid(a):
        return a[::eopts.stride, ::eopts.stride]

    g_m, g_on = grid(m), grid(on)
    dt = ent.dtype
    cues = dict(entropy=g.rescale_on(ent, g_m), convexity=g.rescale_on(grid(conv), g_m),
                height=g.rescale_on(grid(height), g_on), volume=g.rescale_on(grid(vol), g_m))
    cues = {k: c.astype(dt) for k, c in cues.items()}
    drop = grid(drop).astype(dt)
    pinch = (xp.ones_like(drop) if pinch_height is None else g.pinch_factor(drop, pinch_height)).astype(dt)
    score = xp.maximum(pinch, PINCH_FLOOR) * g.combine_cues(cues, dict(weights))
    return (score, cues["entropy"], cues["convexity"], cues["height"], cues["volume"], ent,
            grid(curv).astype(dt), grid(height).astype(dt), grid(vol).astype(dt), pinch, drop)


def _graspability_core(xp, z, valid, mask, normal, offset, entropy, curvature=None, **opts):
    """Batched `_graspability_single`; entropy and curvature (NaN undefined) given by another backend, or None."""
    given = {k: a for k, a in (("ent", entropy), ("curv", curvature)) if a is not None}

    def single(zz, vv, mm, pn, pd, *rest):
        g = dict(zip(given, rest))
        return _graspability_single(xp, zz, vv, mm, pn, pd, g.get("ent"), g.get("curv"), **opts)

    return batched(single, xp, z.ndim == 3, (z, valid, mask, normal, offset, *given.values()))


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


def _host_depth_m(frame):
    """The frame's depth in metres as NumPy, NaN at holes; None under a JAX trace."""
    if frame.backend == "numpy":
        return np.where(frame.valid, frame.z, np.nan)
    return concrete_depth_m(frame.depth)


def concrete_depth_m(depth):
    from .reference.camera import depth_to_metres

    if v.is_tracer(depth):
        return None
    z, valid = depth_to_metres(np.asarray(depth))
    return np.where(valid, z, np.nan)


def _plane_and_radius(frame, mask, plane, reference_depth, reach):
    """(table normal, offset, `hand_pixels`), fitting the plane and the median cloth depth if not given."""
    shape = frame.shape
    zc = None
    if plane is None or reference_depth is None:
        zc = _host_depth_m(frame)
        if zc is None:
            raise ValueError("graspability under a JAX trace needs plane= and reference_depth= (the table plane "
                             "fit and the median cloth depth need concrete depth values).")
    # the mask on the host only where a fit reads it (a device mask would be a transfer for nothing)
    m_np = (None if mask is None or v.is_tracer(mask) or zc is None
            else np.broadcast_to(np.asarray(mask).astype(bool), shape))
    if reference_depth is None:
        cloth = np.isfinite(zc) & (True if m_np is None else m_np)
        reference_depth = float(np.median(zc[cloth])) if cloth.any() else float(np.nanmedian(zc))
    reference_depth = v.check_positive_float("reference_depth", reference_depth)
    pixels = hand_pixels(reach, frame.intrinsics[0], reference_depth)
    if plane is None:
        normal, offset = fit_planes(zc, m_np, tuple(frame.intrinsics))
    else:
        try:
            normal, offset = plane
        except (TypeError, ValueError):
            raise TypeError(f"plane must be (normal [3], offset), as fit_table_plane returns, got {plane!r}.") from None
    return normal, offset, pixels


def reach_pixels(reach: float, fx: float, reference_depth: float) -> int:
    """The hand's reach in pixels at the reference depth: the radius of the volume cue's disk."""
    return max(1, int(round(reach * fx / reference_depth)))


def hand_pixels(reach: float, fx: float, reference_depth: float) -> tuple[int, tuple[int, int]]:
    """The hand's sizes in pixels at the reference depth, the static sizes of a graspability call: (reach,
    (the support floor's flat radius, the fingers' sweep))."""
    support = tuple(max(1, int(round(m * fx / reference_depth))) for m in (SUPPORT_FLAT_RADIUS, SUPPORT_SWEEP))
    return reach_pixels(reach, fx, reference_depth), support


def _checked_plane(xp, normal, offset, shape):
    normal = xp.asarray(normal, dtype=float)
    offset = xp.asarray(offset, dtype=float)
    want_n, want_d = ((shape[0], 3), (shape[0],)) if len(shape) == 3 else ((3,), ())
    if tuple(normal.shape) != want_n or tuple(offset.shape) != want_d:
        raise ValueError(f"plane must be normal {want_n} and offset {want_d} for depth of shape {shape}, "
                         f"got {tuple(normal.shape)} and {tuple(offset.shape)}.")
    return normal, offset


def graspability(
    depth,
    *,
    intrinsics=None,
    depth_unit: float | None = None,
    mask=None,
    plane=None,
    weights=None,
    reach: float = 0.03,
    pinch_height: float | None = DEFAULT_PINCH_HEIGHT,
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
    continuity_tolerance: float = DEFAULT_CONTINUITY_TOLERANCE,
    chunk: int = 64,
    backend: str = "numpy",
) -> Graspability:
    """Combined graspability: entropy, convexity, height above the table and cloth volume within reach.

    Each cue is rescaled to [0, 1] by its minimum and maximum over the cloth (`mask`); the score is
    their weighted mean, default weights GRASP_WEIGHTS = entropy 0.48, convexity 0.48, height 0.02,
    volume 0.02 (chosen on the sample scenes: see GRASP_WEIGHTS), times the pinch factor: how far the
    point stands above its surroundings for a three-finger hand within `reach`, the fingers stopping on
    any support the flat cloth around shows (`support_floor`), over `pinch_height`, clipped to [0, 1]
    (`three_finger_drop`; a point no finger gets under keeps PINCH_FLOOR = 1e-6 of its
    mean, so only flat cloth is ordered by the mean alone).

    Args:
      depth: [H, W] or [N, H, W], float metres or uint16 millimetres.
      intrinsics, depth_unit, window, bins, voting, joint, stride, polar_cap, normal_method, normal_window,
        depth_change_factor, chunk: as `wrinkledness`.
      mask: cloth mask [H, W] (None = every pixel is cloth).
      plane: the table plane (normal [3] towards the camera, offset) with height = n . p + d, as
        `fit_table_plane` returns ([N, 3] and [N] for a batch). None: fitted (RANSAC) to the valid
        pixels outside the mask, which needs concrete (not traced) depth.
      weights: dict with keys among entropy, convexity, height, volume (missing = 0), normalised.
      reach: radius in metres of the disk within which cloth volume counts, and of the fingers' rays of
        the pinch factor (the hand's reach).
      pinch_height: metres of three-finger drop at which the pinch factor reaches 1 (DEFAULT_PINCH_HEIGHT,
        3 cm); None: no pinch factor (the score is the cues' weighted mean alone, the drop not computed).
      reference_depth: metres; the reach in pixels is reach * fx / reference_depth (None = the
        median depth of the cloth, which needs concrete depth).
      concavity_sigma, concavity_scale: as `reweighted_wrinkledness`.
      continuity, continuity_factor, continuity_tolerance: None, or the entropy cue from
        `continuous_wrinkledness` with these options.
      backend: "numpy" or "jax"; "warp" computes the entropy cue with the Warp `wrinkledness` (or
        `continuous_wrinkledness`) and the curvature with the Warp `concavity`, the height, volume and
        rescaling with JAX (NumPy results for NumPy depth).

    Returns:
      Graspability(score, entropy, convexity, height, volume, raw_entropy, curvature, raw_height,
      raw_volume, pinch, raw_drop), each [..., H', W'].
    """
    v.check_backend(backend)
    frame = make_frame(depth, intrinsics=intrinsics, depth_unit=depth_unit, mask=mask,
                       backend="numpy" if backend == "warp" else backend)
    nopts = v.normal_options(frame.shape, normal_method, normal_window, depth_change_factor)
    eopts = v.entropy_options(frame.shape, window, bins, voting, joint, polar_cap, DEFAULT_INCLINATION_RANGE, None,
                              stride, chunk, default_cap=math.radians(DEFAULT_POLAR_CAP_DEG))
    sigma, scale = concavity_options(eopts, concavity_sigma, concavity_scale)
    wts = _check_grasp_weights(weights)
    reach = v.check_positive_float("reach", reach)
    pinch_height = check_pinch_height(pinch_height)
    copts = None
    if continuity is not None:
        copts = continuity_options(continuity, continuity_factor, continuity_tolerance, nopts.depth_change_factor, 8)
    return graspability_of(frame, nopts, eopts, sigma=sigma, scale=scale, weights=wts, reach=reach, copts=copts,
                           plane=plane, reference_depth=reference_depth, backend=backend, pinch_height=pinch_height)


def check_pinch_height(pinch_height):
    """None, or a positive number of metres."""
    return None if pinch_height is None else v.check_positive_float("pinch_height", pinch_height)


def warp_view(frame, placement, device_mask=None):
    """A validated host Frame as the Warp kernels of `placement` read it (the raw depth and the mask, no z
    and valid; `dispatch.warp_frame`), with `device_mask`, the scene program's mask on JAX's default device,
    in place of the host mask where the kernels run there."""
    wframe, _ = warp_frame(dataclasses.replace(frame, z=None, valid=None, backend="warp"), placement, follow=False)
    if device_mask is not None and not isinstance(wframe.depth, np.ndarray):
        wframe = dataclasses.replace(wframe, mask=device_mask)
    return wframe


def graspability_of(frame, nopts, eopts, *, sigma, scale, weights, reach, copts, plane, reference_depth, backend,
                    placement=None, device=None, pinch_height=DEFAULT_PINCH_HEIGHT, fetch: bool = True):
    """`graspability` of a validated Frame (a NumPy frame for backend "warp") with its checked options;
    placement: where the Warp kernels run (`dispatch.warp_placement`; None decides it now); device: None, or
    the frame's (z, valid, mask) already on JAX's default device (`strategies.GraspContext.device`); fetch:
    on "warp", the eleven maps as NumPy in one transfer (the public function's NumPy results), else the JAX
    arrays its last part made, left on JAX's default device (what "jax" returns: the strategies fetch the
    maps they keep, or leave them lazy)."""
    normal, offset, (radius, support) = _plane_and_radius(frame, frame.user_mask, plane, reference_depth, reach)
    given = curv = None
    host = False
    arrays = (frame.z, frame.valid, frame.mask) if device is None else device
    if backend == "warp":
        # Entropy and curvature in Warp kernels; height, volume and the rescaling in JAX on JAX's default
        # device (no Warp kernel of their own); the kernels on that device too where it is a GPU, and the
        # results as NumPy, fetched in one transfer, unless the caller keeps them there (fetch=False).
        wframe = warp_view(frame, placement, None if device is None else device[2])
        given = (api.wrinkledness_of(wframe, nopts, eopts) if copts is None
                 else continuous_warp(wframe, nopts, eopts, copts))
        curv = concavity_of(wframe, sigma)
        backend, host = "jax", fetch
    normal, offset = _checked_plane(api.xp_of(backend), normal, offset, frame.shape)
    out = run(_graspability_core, backend, (*arrays, normal, offset, given, curv),
              intr=tuple(frame.intrinsics), nopts=nopts, eopts=eopts, sigma=sigma, scale=scale, radius=radius,
              weights=weights, copts=copts, pinch_height=pinch_height, support=support)
    if host:
        import jax

        return Graspability(*jax.device_get(tuple(out)))
    return Graspability(*out)


def fit_planes(zc, mask, intr):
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
