"""The last step of `select_grasp` on the device ("jax" and "warp"): the allowed score and its greedy peaks in
one jitted JAX program over a frame or a batch, fetching only the candidates.

`grasp.allowed_score`, `grasp.peaks` and `grasp.points_at` on the host are the specification (the "numpy"
backend runs them); this program gives the same pixels in the same order with the same scores
(`tests/test_grasp_device.py`): the mask's erosion by shifted ANDs with False outside the image (the whole
mask where erosion empties it), the stride grid (unless it misses the allowed pixels), NaN outside; then,
top_k times, the first maximum in row-major order of the finite scores (np.argmax's tie-break: the first
row holding the largest row maximum, its first column holding it) and -inf over its Chebyshev box of
nms_radius. It only selects and compares values, so a float32 score gives exactly the host's float64
comparisons of the same values; a score it cannot hold exactly (float64 without jax_enable_x64) takes the
host path (`runs_on_device`). The score map itself stays on the device for the lazy maps
(`grasp_maps.Maps`).
"""
from __future__ import annotations

import functools

import numpy as np

from .grasp import NO_CANDIDATE_MESSAGE, Candidate, point_at


def runs_on_device(score) -> bool:
    """True where the device program gives the host's result exactly: a JAX array, or a NumPy array of a dtype
    JAX keeps (float32; float64 only with jax_enable_x64). Other scores take the host path."""
    import jax

    if isinstance(score, jax.Array):
        return True
    return np.dtype(jax.dtypes.canonicalize_dtype(score.dtype)) == score.dtype


def _erode_cross(mask, iterations):
    """grasp.erode_cross in JAX: the cross-shaped erosion, False outside the image (padded once, each
    iteration one pixel smaller: what XLA fuses best)."""
    import jax.numpy as jnp

    e = jnp.pad(mask, iterations, constant_values=False)
    for _ in range(iterations):
        e = e[1:-1, 1:-1] & e[:-2, 1:-1] & e[2:, 1:-1] & e[1:-1, :-2] & e[1:-1, 2:]
    return e


def _allowed(score, mask, *, stride, margin):
    """grasp.allowed_score in JAX: [H, W], NaN outside the allowed pixels."""
    import jax.numpy as jnp

    h, w = mask.shape
    allowed = mask
    if margin > 0:
        eroded = _erode_cross(mask, margin)
        allowed = jnp.where(jnp.any(eroded), eroded, mask)
    full = score
    if stride > 1:
        full = jnp.repeat(jnp.repeat(score, stride, axis=0), stride, axis=1)[:h, :w]
        on_grid = allowed & (jnp.arange(h)[:, None] % stride == 0) & (jnp.arange(w)[None, :] % stride == 0)
        allowed = jnp.where(jnp.any(on_grid), on_grid, allowed)
    return jnp.where(allowed, full, jnp.asarray(jnp.nan, full.dtype))


def _peaks(full, *, top_k, nms_radius):
    """grasp.peaks in JAX: (flat indices [top_k], found [top_k], a prefix). The map is padded with nms_radius
    rows of -inf above and below and keeps each row's maximum: the first maximum in row-major order is the
    first row holding the largest row maximum, then the first column of it holding that value; a peak's
    suppression rewrites its 2 nms_radius + 1 rows and their maxima only."""
    import jax
    import jax.numpy as jnp

    h, w = full.shape
    pad, side = nms_radius, 2 * nms_radius + 1
    neg = jnp.asarray(-jnp.inf, full.dtype)
    s = jnp.pad(jnp.where(jnp.isfinite(full), full, neg), ((pad, pad), (0, 0)), constant_values=neg)
    cols = jnp.arange(w)[None, :]

    def body(k, carry):
        s, rmax, idx, found = carry
        pr = jnp.argmax(rmax).astype(jnp.int32)  # a padded row: row pr - pad
        c = jnp.argmax(jax.lax.dynamic_index_in_dim(s, pr, 0, keepdims=False)).astype(jnp.int32)
        r = pr - pad
        idx, found = idx.at[k].set(r * w + c), found.at[k].set(jnp.isfinite(rmax[pr]))
        slab = jax.lax.dynamic_slice_in_dim(s, r, side, 0)  # padded rows r .. r + 2 pad: rows r - pad .. r + pad
        slab = jnp.where(jnp.abs(cols - c) <= nms_radius, neg, slab)
        return (jax.lax.dynamic_update_slice_in_dim(s, slab, r, 0),
                jax.lax.dynamic_update_slice_in_dim(rmax, slab.max(axis=1), r, 0), idx, found)

    # top_k steps (a fori_loop: under vmap a while_loop would select every frame's whole map at each step).
    # Once the map runs out of finite values every later step finds none (peaks stops there): a prefix.
    init = (s, s.max(axis=1), jnp.zeros(top_k, jnp.int32), jnp.zeros(top_k, bool))
    _, _, idx, found = jax.lax.fori_loop(0, top_k, body, init)
    return idx, found


def _frame_pick(score, mask, valid, points, *, stride, margin, top_k, nms_radius):
    """One frame: (allowed score [H, W], flat pixel indices [top_k], found [top_k], scores, points [top_k, 3],
    validity at the pixels)."""
    full = _allowed(score, mask, stride=stride, margin=margin)
    idx, found = _peaks(full, top_k=top_k, nms_radius=nms_radius)
    return (full, idx, found, full.reshape(-1)[idx], points.reshape(-1, 3)[idx], valid.reshape(-1)[idx])


@functools.cache
def _pick_fn(batched, stride, margin, top_k, nms_radius):
    import jax

    fn = functools.partial(_frame_pick, stride=stride, margin=margin, top_k=top_k, nms_radius=nms_radius)
    return jax.jit(jax.vmap(fn) if batched else fn)


def device_pick(score, mask, valid, points, *, stride, margin, top_k, nms_radius):
    """The allowed score (left on the device) and each frame's candidates before their points' holes are
    filled: a frame [H', W'] / [H, W] or a batch [N, ...] of score, mask, valid and points [..., H, W, 3]
    (JAX or NumPy; NumPy goes to JAX's default device). Returns (allowed score, pixels, scores, points, valid)
    with the last four fetched in one transfer: per frame a list of (row, col), and the found candidates'
    scores, points [k, 3] and validity."""
    import jax
    import jax.numpy as jnp

    batched = np.ndim(mask) == 3
    fn = _pick_fn(batched, int(stride), int(margin), int(top_k), int(nms_radius))
    full, *small = fn(jnp.asarray(score), jnp.asarray(mask), jnp.asarray(valid), jnp.asarray(points))
    idx, found, scores, pts, ok = jax.device_get(small)
    w = np.shape(mask)[-1]
    if not batched:
        idx, found, scores, pts, ok = (a[None] for a in (idx, found, scores, pts, ok))
    frames = []
    for f in range(idx.shape[0]):
        k = int(found[f].sum())  # found is a prefix: once the maximum is -inf it stays so
        frames.append(([divmod(int(i), w) for i in idx[f, :k]], scores[f, :k], pts[f, :k], ok[f, :k]))
    return full, frames


def candidates_of(picked, points, valid, *, zero_score) -> tuple[Candidate, ...]:
    """A frame's Candidates from `device_pick`'s per-frame tuple: the gathered point at a valid pixel, and at a
    hole `grasp.point_at`'s box median over that frame's points (device or host) and host validity."""
    pixels, scores, pts, ok = picked
    if not pixels:
        raise ValueError(NO_CANDIDATE_MESSAGE)
    return tuple(
        Candidate(pixel=(int(r), int(c)),
                  point=tuple(float(x) for x in p) if k else point_at(points, valid, (r, c)),
                  score=0.0 if zero_score else float(s))
        for (r, c), s, p, k in zip(pixels, scores, pts, ok))
