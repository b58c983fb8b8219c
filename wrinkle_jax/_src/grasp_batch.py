"""`select_grasp` on a batch [N, H, W]: one validated frame record, the scene and the score maps of every
frame in batched device calls, then each frame's candidates, exactly as its single-frame call gives them.

On "jax" and "warp" the scene (segmentation, table plane, height) runs as one jitted `jax.vmap` over the
batch, and the strategies of `BATCHED` compute their maps on the whole batch (the JAX cores `jax.vmap`
their one-frame code; the Warp kernels take [N, H, W]). The others ("centroid", the "learned" ones) take
the batched scene and compute their maps frame by frame. On "numpy" every frame runs the single-frame
path in turn. The last step (the allowed pixels and their peaks) runs on the device, in one program for
a batched group of frames (`grasp_device`), and the maps stay there until a user reads them
(`grasp_maps.Maps`); on "numpy" (and for a score the device program cannot take exactly) it is the host's.
"""
from __future__ import annotations

import contextlib
import copy
import dataclasses
import functools

import numpy as np

from . import validation as v
from .ext_graspability import hand_pixels
from .grasp import (EMPTY_MASK_MESSAGE, GraspResult, check_stride_on_cloth, device_scene, grasp_context, grasp_result,
                    make_result)
from .grasp_device import candidates_of, device_pick, runs_on_device
from .grasp_maps import BatchHost, Deferred, Maps, OnDevice, host_dtype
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
                results.append(grasp_result(ctx, REGISTRY[strategy](ctx), **pick) if backend == "numpy"
                               else lazy_result(dataclasses.replace(ctx, lazy=True), **pick))
        return results
    scene, device = device_scene(frame, rgb, mask, keep=True)
    ctxs = _device_contexts(frame, scene, backend, options, placement)
    for i, ctx in enumerate(ctxs):
        with frame_errors(i, n):
            check_stride_on_cloth(options["stride"], ctx.frame.mask, strategy)
    results: list[GraspResult | None] = [None] * n
    if strategy not in BATCHED:
        for i, ctx in enumerate(ctxs):
            with frame_errors(i, n):
                results[i] = lazy_result(ctx, **pick)
        return results
    for idx, out, dev in _batched_scores(frame, scene, ctxs, strategy, device):
        if dev is None:  # a frame alone: its single-frame call
            with frame_errors(idx[0], n):
                results[idx[0]] = lazy_result(ctxs[idx[0]], out, **pick)
            continue
        for i, res in zip(idx, _group_results([ctxs[i] for i in idx], out, dev, scene[4], idx, n, **pick)):
            results[i] = res
    return results


def lazy_result(ctx: GraspContext, out: Scores | None = None, *, strategy, top_k, nms_radius, margin) -> GraspResult:
    """The GraspResult of one frame on "jax" or "warp" (ctx.lazy): its strategy's Scores (out, or computed),
    the allowed score and its peaks on the device (`grasp_device`; the mask and validity the context holds
    there, else its host copies), the maps left there (`grasp_maps.Maps`); a score the device program cannot
    take exactly takes the host's `grasp_result`."""
    out = REGISTRY[strategy](ctx) if out is None else out
    pick = dict(strategy=strategy, top_k=top_k, nms_radius=nms_radius)
    if not runs_on_device(out.score):
        res = grasp_result(ctx, out, margin=margin, **pick)
        return dataclasses.replace(res, maps=Maps(res.maps))
    device = (ctx.device[2], ctx.device[1]) if ctx.device is not None else (ctx.frame.mask, ctx.frame.valid)
    full, (picked,) = device_pick(out.score, *device, ctx.points, stride=out.stride, margin=margin, top_k=top_k,
                                  nms_radius=nms_radius)
    cands = candidates_of(picked, ctx.points, ctx.frame.valid, zero_score=out.zero_score)
    return make_result(ctx, out, cands, Maps(_entries(ctx, out, full, None)), **pick)


def _group_results(ctxs, out: Scores, device, points, idx, n, *, strategy, top_k, nms_radius, margin):
    """The GraspResults of a group of frames (frames idx of the batch of n) from their batched Scores: one
    device program for the allowed scores and peaks of all, each frame's maps its slice of the group's."""
    pick = dict(strategy=strategy, top_k=top_k, nms_radius=nms_radius)
    if not runs_on_device(out.score):  # the host's last step, frame by frame
        results = []
        for j, (i, ctx) in enumerate(zip(idx, ctxs)):
            with frame_errors(i, n):
                res = grasp_result(ctx, _frame_scores(out, j), margin=margin, **pick)
                results.append(dataclasses.replace(res, maps=Maps(res.maps)))
        return results
    sel = slice(None) if len(idx) == n else np.asarray(idx)
    full, picked = device_pick(out.score, device[2][sel], device[1][sel], points[sel], stride=out.stride,
                               margin=margin, top_k=top_k, nms_radius=nms_radius)
    shared = BatchHost({**{k: m for k, m in out.maps.items() if not isinstance(m, np.ndarray)}, "score": full})
    results = []
    for j, (i, ctx) in enumerate(zip(idx, ctxs)):
        with frame_errors(i, n):
            cands = candidates_of(picked[j], ctx.points, ctx.frame.valid, zero_score=out.zero_score)
        own = dataclasses.replace(out, params=copy.deepcopy(out.params))  # each result its own params
        results.append(make_result(ctx, own, cands, Maps(_entries(ctx, out, full, (shared, j))), **pick))
    return results


def _entries(ctx: GraspContext, out: Scores, full, group=None):
    """A frame's map entries for `Maps`, in the order of `grasp_result`'s dict: the scene's (host), the
    strategy's and the allowed score (device); group: None (the frame's own maps), or (the group's
    `BatchHost`, which fetches every frame's device maps at once, this frame's index)."""
    shared, index = group or (None, None)
    f = ctx.frame
    entries = {"mask": f.mask, "height": ctx.height, "depth": Deferred(functools.partial(np.where, f.valid, f.z, np.nan))}

    def on_device(name, a, dtype):
        return OnDevice(a, dtype=dtype) if shared is None else OnDevice(None, index, dtype, batch=shared, name=name)

    for k, m in out.maps.items():
        if isinstance(m, np.ndarray):
            entries[k] = m if index is None else m[index]
        else:
            entries[k] = on_device(k, m, host_dtype(m))
    entries["score"] = on_device("score", full, host_dtype(out.score))
    return entries


def _frame_scores(out: Scores, j: int) -> Scores:
    """Frame j of a group's Scores."""
    return Scores(out.score[j], out.stride, maps={k: m[j] for k, m in out.maps.items()},
                  params=copy.deepcopy(out.params), zero_score=out.zero_score)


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
                         options=dict(options, reference_depth=float(ref[i])), placement=placement, lazy=True)
            for i in range(frame.shape[0])]


def _group_key(ctx: GraspContext, strategy: str):
    """Frames with one key share a batched call: the reach and the support floor's sizes in pixels, where
    the strategy reads them."""
    if strategy not in _REACH:
        return None
    o = ctx.options
    try:
        return hand_pixels(v.check_positive_float("reach", o["reach"]), ctx.frame.intrinsics[0], o["reference_depth"])
    except (TypeError, ValueError):
        return None  # a bad reach: the strategy's own check says so


def _batched_scores(frame, scene, ctxs: list[GraspContext], strategy: str, device=None):
    """The strategy's Scores of every frame, from one call per group of frames (`_group_key`; one group
    unless the frames' reach in pixels differs): (frame indices, the group's Scores, the scene program's
    (z, valid, mask) of the whole batch on the device, or None for a frame alone, whose Scores are its own).
    device: those arrays, which a group of every frame reads."""
    masks, normal, offset, height, points, _ = scene
    keys = [_group_key(c, strategy) for c in ctxs]
    for key in dict.fromkeys(keys):
        idx = [i for i, k in enumerate(keys) if k == key]
        if len(idx) == 1:  # a frame alone takes its single-frame call (XLA may fuse a batch of one otherwise)
            yield idx, REGISTRY[strategy](ctxs[idx[0]]), None
            continue
        sel = slice(None) if len(idx) == len(ctxs) else np.asarray(idx)
        first = ctxs[idx[0]]
        bctx = GraspContext(
            frame=dataclasses.replace(frame.take(idx), mask=masks[sel], has_mask=True), backend=first.backend,
            points=points[sel], height=height[sel], plane=(normal[sel].astype(np.float64), offset[sel].astype(np.float64)),
            options=first.options, placement=first.placement,  # the group's reach in pixels is its first frame's
            device=device if len(idx) == len(ctxs) else None, lazy=True)
        yield idx, REGISTRY[strategy](bctx), device
