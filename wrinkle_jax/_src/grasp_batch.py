"""`select_grasp` on a batch [N, H, W]: one validated frame record, the scene and the score maps of every
frame in batched device calls, then each frame's candidates, exactly as its single-frame call gives them.

On "jax" and "warp" the scene (segmentation, table plane, height) runs as one jitted `jax.vmap` over the
batch, and the strategies of `BATCHED` compute their maps on the whole batch (the JAX cores `jax.vmap`
their one-frame code; the Warp kernels take [N, H, W]). The others ("centroid", the "learned" ones) take
the batched scene and compute their maps frame by frame. On "numpy" every frame runs the single-frame
path in turn. The last step (the allowed pixels and their peaks) is the host's, frame by frame.
"""
from __future__ import annotations

import contextlib
import copy
import dataclasses

import numpy as np

from . import validation as v
from .ext_graspability import reach_pixels
from .grasp import EMPTY_MASK_MESSAGE, GraspResult, check_stride_on_cloth, device_scene, grasp_context, grasp_result
from .strategies import REGISTRY, GraspContext, Scores

# Strategies whose score maps take the whole batch at once.
BATCHED = frozenset({"graspability", "wrinkledness", "reweighted", "convexity", "volume", "highest"})
# Strategies whose maps read the hand's reach in pixels, one static disk per batched call.
_REACH = frozenset({"graspability", "convexity", "volume"})


@contextlib.contextmanager
def frame_errors(i: int, n: int):
    """A frame's error, naming the frame: the single-frame message after "frame i of the batch of n: "."""
    try:
        yield
    except ValueError as e:
        raise ValueError(f"frame {i} of the batch of {n}: {e}") from e


def _at(a, i):
    """Frame i of a per-frame input; None and a mask shared by every frame ([H, W]) as they are."""
    if a is None or np.ndim(a) == 2:
        return a
    return a[i]


def select_batch(frame, rgb, mask, backend, options, *, strategy, top_k, nms_radius, margin,
                 placement="numpy") -> list[GraspResult]:
    """`select_grasp` of a validated batch Frame [N, H, W] (NumPy): one GraspResult a frame; placement:
    where "warp" runs its kernels (`dispatch.warp_placement`)."""
    n = frame.shape[0]
    pick = dict(strategy=strategy, top_k=top_k, nms_radius=nms_radius, margin=margin)
    if backend == "numpy" or n == 1:  # a batch of one takes the single-frame call (see _batched_scores)
        results = []
        for i in range(n):
            with frame_errors(i, n):
                ctx = grasp_context(frame.take(i), _at(rgb, i), _at(mask, i), backend, options, placement)
                check_stride_on_cloth(options["stride"], ctx.frame.mask, strategy)
                results.append(grasp_result(ctx, REGISTRY[strategy](ctx), **pick))
        return results
    scene, device = device_scene(frame, rgb, mask, keep=True)
    ctxs = _device_contexts(frame, scene, backend, options, placement)
    for i, ctx in enumerate(ctxs):
        with frame_errors(i, n):
            check_stride_on_cloth(options["stride"], ctx.frame.mask, strategy)
    if strategy in BATCHED:
        scores = _batched_scores(frame, scene, ctxs, strategy, device)
    else:
        scores = []
        for i, ctx in enumerate(ctxs):
            with frame_errors(i, n):
                scores.append(REGISTRY[strategy](ctx))
    results = []
    for i, (ctx, out) in enumerate(zip(ctxs, scores)):
        with frame_errors(i, n):
            results.append(grasp_result(ctx, out, **pick))
    return results


def _device_contexts(frame, scene, backend, options, placement) -> list[GraspContext]:
    """Each frame's GraspContext, from the batched scene call's outputs (`grasp.device_scene`)."""
    masks, normal, offset, height, points, ref = scene
    empty = np.flatnonzero(~masks.any(axis=(1, 2)))
    if empty.size:
        which = f"frame {empty[0]}" if empty.size == 1 else f"frames {empty[:10].tolist()}"
        raise ValueError(f"{which} of the batch of {frame.shape[0]}: {EMPTY_MASK_MESSAGE}")
    return [GraspContext(frame=dataclasses.replace(frame.take(i), mask=masks[i], has_mask=True), backend=backend,
                         points=points[i], height=height[i],
                         plane=(normal[i].astype(np.float64), float(offset[i])),
                         options=dict(options, reference_depth=float(ref[i])), placement=placement)
            for i in range(frame.shape[0])]


def _group_key(ctx: GraspContext, strategy: str):
    """Frames with one key share a batched call: the reach in pixels, where the strategy reads it."""
    if strategy not in _REACH:
        return None
    o = ctx.options
    try:
        return reach_pixels(v.check_positive_float("reach", o["reach"]), ctx.frame.intrinsics[0], o["reference_depth"])
    except (TypeError, ValueError):
        return None  # a bad reach: the strategy's own check says so


def _batched_scores(frame, scene, ctxs: list[GraspContext], strategy: str, device=None) -> list[Scores]:
    """The strategy's Scores of every frame, from one call per group of frames (`_group_key`; one group
    unless the frames' reach in pixels differs); device: the scene program's (z, valid, mask) on the device,
    which a group of every frame reads."""
    masks, normal, offset, height, points, _ = scene
    keys = [_group_key(c, strategy) for c in ctxs]
    per: list[Scores | None] = [None] * len(ctxs)
    for key in dict.fromkeys(keys):
        idx = [i for i, k in enumerate(keys) if k == key]
        if len(idx) == 1:  # a frame alone takes its single-frame call (XLA may fuse a batch of one otherwise)
            per[idx[0]] = REGISTRY[strategy](ctxs[idx[0]])
            continue
        sel = slice(None) if len(idx) == len(ctxs) else np.asarray(idx)
        first = ctxs[idx[0]]
        bctx = GraspContext(
            frame=dataclasses.replace(frame.take(idx), mask=masks[sel], has_mask=True), backend=first.backend,
            points=points[sel], height=height[sel], plane=(normal[sel].astype(np.float64), offset[sel].astype(np.float64)),
            options=first.options, placement=first.placement,  # the group's reach in pixels is its first frame's
            device=device if len(idx) == len(ctxs) else None)
        out = REGISTRY[strategy](bctx)
        for j, i in enumerate(idx):
            per[i] = Scores(out.score[j], out.stride, maps={k: m[j] for k, m in out.maps.items()},
                            params=copy.deepcopy(out.params), zero_score=out.zero_score)
    return per
