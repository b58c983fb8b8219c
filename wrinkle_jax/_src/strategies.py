"""The grasp strategies of `select_grasp`, by name: each a small function from the frame to a score map.

A strategy takes the `GraspContext` (the validated frame, the cloth mask, the table plane and the
options) and returns a `Scores`: the map to pick peaks from, on the stride grid it was computed on,
plus the maps and parameters it reports. `grasp.candidates` then does the shared last step.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Callable

import numpy as np

from . import api
from . import validation as v
from .ext_concavity import _weight_core, concavity_of
from .ext_wrinkledness import DEFAULT_CONTINUITY_BLOCK, DEFAULT_CONTINUITY_TOLERANCE, continuity_options, continuous_of
from .ext_graspability import _check_grasp_weights, check_pinch_height, graspability_of, warp_view
from .dispatch import run
from .frame import Frame
from .options import DEFAULT_INCLINATION_RANGE, DEFAULT_POLAR_CAP_DEG, EntropyOptions, NormalOptions


# select_grasp has no depth_change_factor keyword: its normals separate surfaces at the same relative
# depth jump per pixel as every public function's default (PCL's max_depth_change_factor; see
# docs/conventions.md, Normals), taken from the one record that defines it.
DEFAULT_DEPTH_CHANGE_FACTOR = NormalOptions().depth_change_factor


@dataclasses.dataclass(frozen=True, eq=False)
class GraspContext:
    """What a strategy may read.

    Attributes:
      frame: the depth as a NumPy Frame (mask: the cloth mask).
      backend: the backend of the entropy maps.
      points: [H, W, 3] camera-frame points in metres (0 where not valid); NumPy, or on the "jax" and
        "warp" backends the scene program's JAX array, left on its device (read only by the candidates).
      height: [H, W] metres above the table (NaN at holes); plane: (normal [3], offset).
      options: select_grasp's remaining keywords (window, bins, ..., weights, reach, continuity).
      placement: for "warp", the arrays its kernels take (`dispatch.warp_placement`): "jax" (JAX's
        default device) or "numpy" (Warp's CPU).
      device: None, or (z, valid, mask) as JAX arrays on JAX's default device (the scene program's inputs
        and its mask, `grasp.device_scene`): what the device stages read instead of uploading the host
        copies again.
      lazy: the strategy may leave its maps JAX arrays on their device, each standing for its float64 host
        copy (`grasp_maps.Maps` fetches them when a user reads them).
    """

    frame: Frame
    backend: str
    points: Any
    height: np.ndarray
    plane: tuple
    options: dict
    placement: str = "numpy"
    device: tuple | None = None
    lazy: bool = False

    @functools.cached_property
    def nopts(self) -> NormalOptions:
        o = self.options
        return v.normal_options(self.frame.shape, o["normal_method"], o["normal_window"], DEFAULT_DEPTH_CHANGE_FACTOR)

    @functools.cached_property
    def eopts(self) -> EntropyOptions:
        o = self.options
        return v.entropy_options(self.frame.shape, o["window"], o["bins"], o["voting"], o["joint"], o["polar_cap"],
                                 DEFAULT_INCLINATION_RANGE, None, o["stride"],
                                 default_cap=math.radians(DEFAULT_POLAR_CAP_DEG))

    @functools.cached_property
    def copts(self):
        c = self.options["continuity"]
        return None if c is None else continuity_options(c, None, DEFAULT_CONTINUITY_TOLERANCE,
                                                         self.nopts.depth_change_factor, DEFAULT_CONTINUITY_BLOCK)

    @functools.cached_property
    def backend_frame(self) -> Frame:
        """The frame on the strategy backend (its arrays moved, not checked again; the scene program's own
        device arrays where the context has them)."""
        f = self.frame
        if self.backend == "numpy":
            return f
        z, valid, mask = self.device or (None, None, None)
        if self.backend == "warp":
            return warp_view(f, self.placement, mask)
        import jax.numpy as jnp

        return dataclasses.replace(f, z=jnp.asarray(f.z) if z is None else z,
                                   valid=jnp.asarray(f.valid) if valid is None else valid,
                                   mask=jnp.asarray(f.mask) if mask is None else mask, backend="jax")


@dataclasses.dataclass(frozen=True)
class Scores:
    """A strategy's output: score [H', W'] on the stride grid, the maps and parameters it reports."""

    score: np.ndarray
    stride: int = 1
    maps: dict = dataclasses.field(default_factory=dict)
    params: dict = dataclasses.field(default_factory=dict)
    zero_score: bool = False


def fetched(out):
    """A tuple (or NamedTuple) of maps as NumPy: JAX arrays fetched in one transfer (`jax.device_get`), NumPy
    ones as they are (the NumPy backend imports no JAX)."""
    if all(isinstance(a, np.ndarray) for a in out):
        return out
    import jax

    return jax.device_get(out)


def _entropy_params(ctx: GraspContext) -> dict:
    o = ctx.options
    p = dict(window=o["window"], bins=o["bins"] if isinstance(o["bins"], int) else list(o["bins"]),
             voting=o["voting"], joint=o["joint"], stride=o["stride"], normal_method=o["normal_method"],
             normal_window=o["normal_window"], polar_cap=ctx.eopts.polar_cap)
    if o["continuity"] is not None:
        p.update(continuity=o["continuity"])
    return p


def _entropy_raw(ctx: GraspContext):
    """The wrinkledness map on the stride grid where the backend made it (continuous when
    options["continuity"] is set)."""
    f = ctx.backend_frame
    return (api.wrinkledness_of(f, ctx.nopts, ctx.eopts) if ctx.copts is None
            else continuous_of(f, ctx.nopts, ctx.eopts, ctx.copts))


def _entropy_map(ctx: GraspContext) -> np.ndarray:
    """The wrinkledness map on the stride grid, float64 NumPy (a JAX array left on its device if ctx.lazy)."""
    return _host64(_entropy_raw(ctx), ctx.lazy)


def _host64(a, lazy):
    """A map as float64 NumPy, or, lazy, a JAX array as it is (`GraspContext.lazy`)."""
    return a if lazy and not isinstance(a, np.ndarray) else np.asarray(a, dtype=np.float64)


def wrinkledness_scores(ctx: GraspContext) -> Scores:
    """The paper's method: the highest wrinkledness inside the cloth."""
    w = _entropy_map(ctx)
    return Scores(w, ctx.eopts.stride, maps=dict(wrinkledness=w), params=_entropy_params(ctx))


def reweighted_scores(ctx: GraspContext) -> Scores:
    """Wrinkledness times the concavity weight (concave folds stop winning)."""
    o = ctx.options
    w = _entropy_raw(ctx)
    sigma = o["window"] / 5 if o["concavity_sigma"] is None else o["concavity_sigma"]
    curv = concavity_of(ctx.backend_frame, v.check_positive_float("sigma", sigma))
    scale = v.check_positive_float("scale", o["concavity_scale"])
    # The weight is one tanh: where the curvature is (JAX for the JAX backend and a Warp curvature placed
    # on JAX's device, NumPy for Warp's CPU); both maps come back in one transfer.
    be = "numpy" if isinstance(curv, np.ndarray) else "jax"
    w, weight = fetched((w, run(_weight_core, be, (curv,), scale=scale)))
    w = np.asarray(w, dtype=np.float64)
    r = w * weight[..., ::ctx.eopts.stride, ::ctx.eopts.stride]
    return Scores(r, ctx.eopts.stride, maps=dict(wrinkledness=w, reweighted=r),
                  params=dict(_entropy_params(ctx), concavity_sigma=sigma, concavity_scale=o["concavity_scale"]))


def _cue_scores(cue: str) -> Callable[[GraspContext], Scores]:
    def scores(ctx: GraspContext) -> Scores:
        o = ctx.options
        f = ctx.frame if ctx.backend == "warp" else ctx.backend_frame
        sigma = (ctx.eopts.window / 5 if o["concavity_sigma"] is None
                 else v.check_positive_float("concavity_sigma", o["concavity_sigma"]))
        wts = _check_grasp_weights(o["weights"])
        g = graspability_of(f, ctx.nopts, ctx.eopts, sigma=sigma,
                            scale=v.check_positive_float("concavity_scale", o["concavity_scale"]), weights=wts,
                            reach=v.check_positive_float("reach", o["reach"]), copts=ctx.copts, plane=ctx.plane,
                            reference_depth=o.get("reference_depth"), backend=ctx.backend, placement=ctx.placement,
                            device=ctx.device if ctx.backend == "warp" else None, fetch=False,
                            # the pinch factor is graspability's alone: the single cues skip its drop
                            pinch_height=check_pinch_height(o["pinch_height"]) if cue == "graspability" else None)
        # The maps reported, fetched at once (on "warp" too: fetch=False leaves graspability's JAX outputs
        # on the device, so lazy maps stay there and the last step runs there, as on "jax").
        names = ("wrinkledness", "graspability", "convexity", "volume", "curvature") + (
            ("pinch",) if cue == "graspability" else ())
        kept = (g.raw_entropy, g.score, g.convexity, g.volume, g.curvature, g.pinch)[:len(names)]
        maps = {k: _host64(a, ctx.lazy) for k, a in zip(names, kept if ctx.lazy else fetched(kept))}
        params = dict(_entropy_params(ctx), reach=o["reach"], pinch_height=o["pinch_height"],
                      concavity_scale=o["concavity_scale"],
                      concavity_sigma=o["concavity_sigma"], weights=dict(wts))
        return Scores(maps[cue], ctx.eopts.stride, maps=maps, params=params)

    scores.__name__ = f"{cue}_scores"
    scores.__doc__ = f"The {cue} cue of `graspability`, rescaled to [0, 1] on the cloth."
    return scores


def highest_scores(ctx: GraspContext) -> Scores:
    """The highest point of the cloth above the table."""
    return Scores(np.where(ctx.frame.valid, ctx.height, np.nan))


def centroid_scores(ctx: GraspContext) -> Scores:
    """The cloth pixel nearest the cloth's centroid (candidates score 0)."""
    shape = ctx.frame.hw
    rows, cols = np.nonzero(ctx.frame.mask)
    cr, cc = rows.mean(), cols.mean()
    dist2 = (np.arange(shape[0])[:, None] - cr) ** 2 + (np.arange(shape[1])[None, :] - cc) ** 2
    return Scores(-np.sqrt(dist2), zero_score=True)


def _learned_scores(variant: str) -> Callable[[GraspContext], Scores]:
    def scores(ctx: GraspContext) -> Scores:
        from .nn.scorer import load_variant, score_map

        f = ctx.frame
        model = load_variant(variant)
        logits = score_map(model, np.where(f.valid, f.z, 0).astype(np.float32), mask=f.mask,
                           plane=(np.asarray(ctx.plane[0], float), float(ctx.plane[1])), intrinsics=f.intrinsics)
        score = 1.0 / (1.0 + np.exp(-logits))
        return Scores(score, maps=dict(learned=score),
                      params=dict(weights_file=f"scorer_{variant}.npz", trained_shape=list(model.shape)))

    scores.__name__ = f"learned_{variant}_scores"
    scores.__doc__ = f"The peak of the small convolutional scorer's graspability (variant {variant!r})."
    return scores


# name -> strategy, in the order of STRATEGIES.
REGISTRY: dict[str, Callable[[GraspContext], Scores]] = {
    "graspability": _cue_scores("graspability"),
    "wrinkledness": wrinkledness_scores,
    "reweighted": reweighted_scores,
    "convexity": _cue_scores("convexity"),
    "highest": highest_scores,
    "volume": _cue_scores("volume"),
    "centroid": centroid_scores,
    "learned": _learned_scores("learned"),
    "learned_frozen": _learned_scores("frozen"),
    "learned_nofeatures": _learned_scores("nofeatures"),
}
# Strategies that read only the depth and the mask: no entropy map, so no backend choice matters to them
# (evaluate.py runs them once, on NumPy). A new strategy of that kind is named here as well.
MAPLESS: frozenset[str] = frozenset({"highest", "centroid"})
