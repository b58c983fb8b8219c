"""Grasp selection: the peak of a score map inside the cloth, top-k with non-maximum suppression.

Strategies (paper section 2, its baselines, and the cues its conclusions propose):
  "graspability" - the default: the weighted mean of the four cues below rescaled to [0, 1] on the
                   cloth (default weights entropy 0.48, convexity 0.48, height 0.02, volume 0.02:
                   see extensions.GRASP_WEIGHTS), times the pinch factor (how far a three-finger
                   hand's fingers get under the point, `three_finger_drop`, no lower than a support
                   under the cloth, `support_floor`);
  "wrinkledness" - the highest wrinkledness inside the cloth (the paper's method);
  "reweighted"   - wrinkledness times the concavity weight (concave folds stop winning);
  "convexity"    - the sharpest convex fold (the concavity weight alone);
  "volume"       - the most cloth volume above the table within the hand's reach;
  "highest"      - the highest point of the cloth above the table (the usual heuristic [3, 6]);
  "centroid"     - the cloth's centroid (the initial grasp of [3] and [6]), moved onto the cloth if the
                   centroid falls outside it;
  "learned"      - the peak of a small convolutional network's graspability (wrinkle_jax.nn)
                   on depth and the learnable wrinkledness features, module parameters trained with it;
  "learned_frozen", "learned_nofeatures" - its ablations: the features at their default parameters,
                   and no features (depth, validity and mask only). Weights in wrinkle_jax/data/
                   scorer_<variant>.npz (docs/learned_scorer.md); the frame must be a whole multiple
                   of the training resolution.

Each strategy is a function of `strategies.REGISTRY` returning its score map; `candidates` is the
shared last step (the peaks inside the cloth), also used by `sweep.pick_grasp`.
"""
from __future__ import annotations

import dataclasses
import functools
import json
from collections.abc import Mapping
from typing import Any

import numpy as np

from . import validation as v
from .ext_concavity import DEFAULT_CONCAVITY_SCALE
from .ext_graspability import DEFAULT_PINCH_HEIGHT
from .dispatch import warp_placement
from .frame import make_frame, to_bool
from .reference.camera import depth_to_points
from .strategies import MAPLESS, REGISTRY, GraspContext
from .validation import Intrinsics

STRATEGIES = tuple(REGISTRY)


@dataclasses.dataclass(frozen=True)
class Candidate:
    """One grasp candidate: pixel (row, col), point (x, y, z) metres in the camera frame, score."""

    pixel: tuple[int, int]
    point: tuple[float, float, float]
    score: float


@dataclasses.dataclass(frozen=True)
class GraspResult:
    """The chosen grasp and what it was chosen from.

    Attributes:
      pixel: (row, col) of the grasp in the depth image.
      point: (x, y, z) in metres in the camera frame (OpenCV: x right, y down, z forward).
      score: the strategy's score at the pixel (nats for "wrinkledness", nats times a weight in (0, 1)
        for "reweighted", [0, 1] for "graspability", "convexity" and "volume", metres above the
        table for "highest", 0 for "centroid", the network's probability in (0, 1) for the "learned" ones).
      strategy: the strategy's name.
      candidates: up to top_k candidates, best first, separated by at least nms_radius pixels.
      maps: the full-resolution maps it used: "score" [H, W] (NaN outside the cloth), "mask" [H, W],
        "height" [H, W] metres above the table (NaN at holes), "depth" [H, W] metres (NaN at holes),
        for the entropy-based strategies the raw map "wrinkledness" [H', W'] on its stride grid,
        for "reweighted" also "reweighted", and for "graspability", "convexity" and "volume" the
        cues "graspability", "convexity", "volume" and "curvature" (1/m) on the stride grid (and for
        "graspability" its pinch factor "pinch"), for the
        "learned" strategies "learned", the network's probability [H, W]. A dict on "numpy"; on "jax" and
        "warp" a read-only Mapping of the same NumPy arrays, fetched from the device when first read
        (`grasp_maps.Maps`).
      params: the options that produced it, as applied (polar_cap in radians, the default filled in).
      intrinsics: the Intrinsics used (given, recovered from points=, or the assumed Kinect v1 default).
      depth_unit: the metres per stored unit applied to the depth.
      intrinsics_assumed: True when no intrinsics were given and the Kinect v1 default was assumed.
    """

    pixel: tuple[int, int]
    point: tuple[float, float, float]
    score: float
    strategy: str
    candidates: tuple[Candidate, ...]
    maps: Mapping[str, np.ndarray]
    params: dict[str, Any]
    intrinsics: Intrinsics | None = None
    depth_unit: float | None = None
    intrinsics_assumed: bool = False

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (no maps). "pixel" is [row, col]; "pixel_rc" and "pixel_uv" name them
        (u = col, v = row, the image coordinates of OpenCV and ROS)."""
        r, c = (int(x) for x in self.pixel)
        return {
            "pixel": [r, c],
            "pixel_rc": {"row": r, "col": c},
            "pixel_uv": {"u": c, "v": r},
            "point": list(self.point),
            "point_xyz": dict(zip("xyz", map(float, self.point))),
            "score": self.score,
            "strategy": self.strategy,
            "candidates": [dataclasses.asdict(c) for c in self.candidates],
            "params": self.params,
            "intrinsics": None if self.intrinsics is None else dict(self.intrinsics._asdict()),
            "intrinsics_assumed": self.intrinsics_assumed,
            "depth_unit": self.depth_unit,
        }

    def to_json(self, **kw) -> str:
        return json.dumps(self.to_dict(), **kw)


def peaks(score, *, top_k=1, nms_radius=16):
    """Top-k maxima of a score map, greedily, each at least nms_radius pixels (Chebyshev) from the others.

    Args:
      score: [H, W] float, NaN where not allowed.
    Returns:
      list of (row, col), best first (fewer than top_k if the map runs out of finite values).
    """
    # Kept greedy, not skimage.feature.peak_local_max: that keeps only maxima of their own window, so a
    # peak whose taller neighbour was itself suppressed is dropped (fewer than top_k candidates).
    s = np.where(np.isfinite(score), score, -np.inf).astype(np.float64)
    out = []
    for _ in range(top_k):
        idx = int(np.argmax(s))
        r, c = divmod(idx, s.shape[1])
        if not np.isfinite(s[r, c]):
            break
        out.append((r, c))
        s[max(0, r - nms_radius) : r + nms_radius + 1, max(0, c - nms_radius) : c + nms_radius + 1] = -np.inf
    return out


def point_at(points, valid, pixel, search=7):
    """3-D point at pixel; at a hole, the median of the valid points in a (2 search + 1)^2 box around it.
    points: NumPy, or a JAX array left on its device (only the pixel or the box is fetched)."""
    r, c = pixel
    if valid[r, c]:
        return tuple(float(x) for x in np.asarray(points[r, c]))
    for rad in (search, 3 * search, max(points.shape[:2])):
        sl = (slice(max(0, r - rad), r + rad + 1), slice(max(0, c - rad), c + rad + 1))
        ok = valid[sl]
        if ok.any():
            return tuple(float(x) for x in np.median(np.asarray(points[sl])[ok], axis=0))
    return (float("nan"),) * 3  # pragma: no cover - check_depth rejects all-invalid depth


def points_at(points, valid, pixels, search=7):
    """`point_at` of each pixel; the valid pixels' points in one gather (one transfer for device points)."""
    rows = np.array([p[0] for p in pixels], int)
    cols = np.array([p[1] for p in pixels], int)
    ok = np.asarray(valid)[rows, cols] if len(pixels) else np.zeros(0, bool)
    got = np.asarray(points[rows[ok], cols[ok]]) if ok.any() else np.zeros((0, 3))
    it = iter(got)
    return [tuple(float(x) for x in next(it)) if k else point_at(points, valid, px, search)
            for px, k in zip(pixels, ok)]


def upsample_nearest(m, stride, shape):
    """A map on the stride grid back to full resolution (each value covers its stride x stride cell)."""
    if stride == 1:
        return m
    full = np.repeat(np.repeat(m, stride, axis=0), stride, axis=1)
    return full[: shape[0], : shape[1]]


EMPTY_MASK_MESSAGE = (
    "the cloth mask is empty: no cloth was found. Pass mask= explicitly, or check that the cloth is in "
    "view (rgb segmentation needs a cloth colour distinct from the table)."
)
NO_CANDIDATE_MESSAGE = "no valid grasp candidate inside the cloth mask (is the mask all holes?)."


def erode_cross(mask, iterations):
    """scipy.ndimage.binary_erosion(mask, iterations=...) with its default cross and False outside the image,
    by shifted ANDs: the same pixels in a fraction of the time (it runs in every select_grasp call)."""
    e = np.asarray(mask, bool)
    for _ in range(iterations):
        n = e.copy()
        n[1:] &= e[:-1]
        n[:-1] &= e[1:]
        n[:, 1:] &= e[:, :-1]
        n[:, :-1] &= e[:, 1:]
        n[0] = n[-1] = False
        n[:, 0] = n[:, -1] = False
        e = n
    return e


def allowed_score(score, *, mask, stride=1, margin=3):
    """A score map on the stride grid -> [H, W], NaN wherever a grasp is not allowed.

    Allowed: the cloth mask eroded by `margin` pixels (the whole mask if erosion empties it) and, for
    stride > 1, the stride grid, the only pixels holding computed values (unless none is on the cloth).

    Args:
      score: [H', W'] on the stride grid (stride 1: [H, W]), NaN where undefined.
      mask: [H, W] bool cloth mask.
      stride: the grid spacing of `score`; margin: pixels kept from the cloth's outline (0: none).

    Returns:
      [H, W] score, NaN outside the allowed pixels.
    """
    mask = np.asarray(mask).astype(bool)
    if not mask.any():
        raise ValueError(EMPTY_MASK_MESSAGE)
    allowed = mask
    if margin > 0:
        eroded = erode_cross(mask, margin)
        allowed = eroded if eroded.any() else mask
    score = upsample_nearest(np.asarray(score), stride, mask.shape)
    if stride > 1:
        grid = np.zeros(mask.shape, bool)
        grid[::stride, ::stride] = True
        allowed = allowed & grid if (allowed & grid).any() else allowed
    return np.where(allowed, score, np.nan)


def _pick(score, points, valid, *, top_k, nms_radius, zero_score):
    """Candidates at the peaks of a full-resolution score map (NaN where not allowed)."""
    found = peaks(score, top_k=top_k, nms_radius=nms_radius)
    if not found:
        raise ValueError(NO_CANDIDATE_MESSAGE)
    return tuple(
        Candidate(pixel=(int(r), int(c)), point=pt, score=0.0 if zero_score else float(score[r, c]))
        for (r, c), pt in zip(found, points_at(points, valid, found))
    )


def candidates(score, *, mask, points, valid, stride=1, margin=3, top_k=5, nms_radius=33,
               zero_score=False) -> tuple[Candidate, ...]:
    """The grasp candidates of a score map: the shared last step of every strategy.

    Args:
      score: [H', W'] score on the stride grid (stride 1: [H, W]); higher is better, NaN undefined.
      mask: [H, W] bool cloth mask; valid: [H, W] bool, pixels with a depth.
      points: [H, W, 3] camera-frame points in metres (any value where not valid).
      stride, margin: as `allowed_score`.
      top_k, nms_radius: as `peaks`.
      zero_score: report every candidate's score as 0 (the "centroid" strategy has no score).

    Returns:
      up to top_k Candidates, best first.

    Raises:
      ValueError: the mask is empty, or no allowed pixel has a finite score.
    """
    full = allowed_score(score, mask=mask, stride=stride, margin=margin)
    return _pick(full, points, valid, top_k=top_k, nms_radius=nms_radius, zero_score=zero_score)


def select_grasp(
    depth=None,
    *,
    points=None,
    rgb=None,
    intrinsics=None,
    depth_unit: float | None = None,
    mask=None,
    strategy: str = "graspability",
    top_k: int = 5,
    nms_radius: int | None = None,
    window: int = 33,
    bins: Any = 64,
    voting: str = "hard",
    joint: bool = True,
    stride: int = 1,
    polar_cap: float | None = None,
    normal_method: str = "gradient",
    normal_window: int = 9,
    margin: int = 3,
    weights: dict | None = None,
    reach: float = 0.03,
    pinch_height: float | None = DEFAULT_PINCH_HEIGHT,
    concavity_sigma: float | None = None,
    concavity_scale: float = DEFAULT_CONCAVITY_SCALE,
    continuity: str | None = None,
    backend: str = "numpy",
    _warp_placement: str | None = None,
) -> GraspResult | list[GraspResult]:
    """Choose where to grasp the cloth in one depth frame, or in each frame of a batch.

    A batch [N, H, W] (one camera, one intrinsics) gives a list of N GraspResults, each the single-frame
    call's on its frame. With "jax" or "warp" the scene of every frame is one `jax.vmap` call and the maps
    of all strategies but "centroid" and the "learned" ones (computed frame by frame) one batched call per
    hand reach in pixels; "numpy" loops (grasp_batch.py). A failing frame raises its single-frame error.

    Args:
      depth: [H, W] or a batch [N, H, W], float metres or uint16 millimetres, or in `depth_unit` (holes
        allowed); [H, W, 3] reads as a point cloud and is refused (pass points=).
      points: instead of depth and intrinsics, an organised point cloud [H, W, 3] or [N, H, W, 3] in the camera
        frame (metres, or depth_unit; NaN holes): depth = its z, intrinsics fitted to the cloud.
      rgb: optional [H, W, 3] colour image registered to the depth ([N, H, W, 3] for a batch); used to
        segment the cloth when no mask is given (colour thresholding against the table, as in the paper).
      intrinsics: Intrinsics, (fx, fy, cx, cy), a 3x3 K or a dict (`Intrinsics.from_any`); None assumes
        Kinect v1 scaled to the image, with a UserWarning.
      depth_unit: metres per stored unit (see `estimate_normals`).
      mask: optional [H, W] bool cloth mask (a float mask: finite and non-zero is cloth), [N, H, W] or [H, W]
        for a batch. None: from rgb if given, else from depth by removing the fitted table plane.
      strategy: one of STRATEGIES (default "graspability"; "wrinkledness" is the paper's measure).
      top_k: number of candidates to return (non-maximum suppressed).
      nms_radius: pixels between candidates (None = window, so candidates are distinct wrinkles).
      window, bins, voting, joint, stride, polar_cap, normal_method, normal_window: as in `wrinkledness`.
      margin: candidates keep this many pixels from the cloth's outline (its edge to the table is a
        3-D step, not a graspable wrinkle); 0 to allow the outline.
      weights: graspability cue weights (keys entropy, convexity, height, volume; None: GRASP_WEIGHTS).
      reach: metres, the hand's reach for the "volume" cue and graspability's pinch factor.
      pinch_height: "graspability": metres of three-finger drop at which its pinch factor reaches 1
        (`graspability`; None: no pinch factor).
      concavity_sigma, concavity_scale: the curvature's support scale in pixels (None = window / 5)
        and the weight's scale in 1/m (see `concavity_weight`).
      continuity: None, "connected" or "depth": the entropy cue of "wrinkledness", "reweighted" and
        "graspability" keeps each window to its centre's layer (`continuous_wrinkledness`).
      backend: backend of the maps ("numpy", "jax" or "warp"). "jax" runs on JAX's default device, and
        so does "warp" where that is a GPU Warp sees, else on Warp's CPU (`dispatch.warp_placement`).
      _warp_placement: internal (tests): "jax" or "numpy" in place of `warp_placement()`'s decision.

    Returns:
      GraspResult with .pixel, .point, .score, .candidates and .maps; for a batch, a list of N of them.
    """
    from .points import resolve

    depth, intrinsics = resolve(depth, points, intrinsics)
    shape, top_k, window, nms = _check_inputs(depth, rgb, mask, strategy, top_k, window, nms_radius, margin, backend)
    frame = make_frame(depth, intrinsics=intrinsics, backend="numpy", checked_shape=shape, depth_unit=depth_unit)
    options = dict(window=window, bins=bins, voting=voting, joint=joint, stride=stride, polar_cap=polar_cap,
                   normal_method=normal_method, normal_window=normal_window, weights=weights, reach=reach,
                   pinch_height=pinch_height, concavity_sigma=concavity_sigma, concavity_scale=concavity_scale, continuity=continuity)
    pick = dict(strategy=strategy, top_k=top_k, nms_radius=nms, margin=margin)
    placement = "numpy" if backend != "warp" else warp_placement() if _warp_placement is None else _warp_placement
    return _select(frame, rgb, mask, backend, options, placement, pick)


def _select(frame, rgb, mask, backend, options, placement, pick):
    """`select_grasp` of a validated Frame: one GraspResult, or a list for a batch."""
    if frame.batched:
        from .grasp_batch import select_batch

        return select_batch(frame, rgb, mask, backend, options, placement=placement, **pick)
    ctx = grasp_context(frame, rgb, mask, backend, options, placement)
    check_stride_on_cloth(options["stride"], ctx.frame.mask, pick["strategy"])
    if backend != "numpy":  # the maps stay on the device, the peaks run there (grasp_batch.lazy_result)
        from .grasp_batch import lazy_result

        return lazy_result(dataclasses.replace(ctx, lazy=True), **pick)
    return grasp_result(ctx, REGISTRY[pick["strategy"]](ctx), **pick)


def grasp_result(ctx: GraspContext, out, *, strategy, top_k, nms_radius, margin) -> GraspResult:
    """The GraspResult of one frame's context and its strategy's Scores: the allowed score and its peaks."""
    frame = ctx.frame
    maps: dict[str, np.ndarray] = {"mask": frame.mask, "height": ctx.height,
                                   "depth": np.where(frame.valid, frame.z, np.nan), **out.maps}
    score = allowed_score(out.score, mask=frame.mask, stride=out.stride, margin=margin)
    maps["score"] = score
    cands = _pick(score, ctx.points, frame.valid, top_k=top_k, nms_radius=nms_radius, zero_score=out.zero_score)
    return make_result(ctx, out, cands, maps, strategy=strategy, top_k=top_k, nms_radius=nms_radius)


def make_result(ctx: GraspContext, out, cands, maps, *, strategy, top_k, nms_radius) -> GraspResult:
    """The GraspResult of a frame's context, its strategy's Scores, its candidates (best first) and maps."""
    frame = ctx.frame
    params: dict[str, Any] = {"strategy": strategy, "backend": ctx.backend, "top_k": top_k,
                              "nms_radius": nms_radius, **out.params}
    best = cands[0]
    return GraspResult(pixel=best.pixel, point=best.point, score=best.score, strategy=strategy,
                       candidates=cands, maps=maps, params=params, intrinsics=frame.intrinsics,
                       depth_unit=frame.depth_unit, intrinsics_assumed=frame.intrinsics_assumed)


def check_stride_on_cloth(stride, mask, strategy):
    """A stride grid with no pixel on the cloth would leave the grasp to an arbitrary pixel."""
    if strategy in MAPLESS or strategy.startswith("learned"):
        return  # full-resolution maps: the stride is not used
    stride = v.check_stride(stride, mask.shape)
    if stride > 1 and not mask[::stride, ::stride].any():
        raise ValueError(f"stride={stride}: no pixel of the stride grid lies on the cloth mask "
                         f"({int(mask.sum())} pixels), so no score would be computed on the cloth. Use a "
                         f"smaller stride.")


def _check_inputs(depth, rgb, mask, strategy, top_k, window, nms_radius, margin, backend):
    """select_grasp's own checks, once for a frame or a batch: (shape, top_k, window, nms_radius)."""
    v.check_backend(backend)
    given = tuple(depth.shape) if hasattr(depth, "shape") else np.shape(depth) if depth is not None else ()
    if len(given) == 3 and given[-1] == 3:
        raise ValueError(f"select_grasp takes depth [H, W] or a batch [N, H, W]; got shape {tuple(given)}, which "
                         f"reads as an organised point cloud [H, W, 3]: pass points= "
                         f"(select_grasp(points=cloud)). A batch of depth frames 3 pixels wide is not taken "
                         f"(call select_grasp per frame).")
    shape, _ = v.check_depth(depth)
    v.check_choice("strategy", strategy, STRATEGIES)
    v.check_rgb(rgb, shape)
    v.check_mask("mask", mask, shape)
    top_k = v.check_positive_int("top_k", top_k)
    window = v.check_window(window, shape[-2:])
    nms = window if nms_radius is None else v.check_positive_int("nms_radius", nms_radius)
    if isinstance(margin, bool) or not isinstance(margin, (int, np.integer)) or margin < 0:
        raise ValueError(f"margin must be an integer >= 0 (pixels), got {margin!r}.")
    return shape, top_k, window, nms


def grasp_context(frame, rgb, mask, backend, options, placement="numpy") -> GraspContext:
    """The strategies' context: the cloth mask (given, or segmented), the table plane and the height;
    placement: where "warp" runs its kernels (`dispatch.warp_placement`)."""
    if backend != "numpy":
        return _device_context(frame, rgb, mask, backend, options, placement)
    from . import segmentation

    valid, intr = frame.valid, frame.intrinsics
    points = depth_to_points(frame.z, valid, intr)
    pts_nan = np.where(valid[..., None], points, np.nan)
    depth_m = np.where(valid, frame.z, np.nan)
    if mask is None:
        mask = (segmentation.segment_rgb_points(np.asarray(rgb), pts_nan) if rgb is not None
                else segmentation.segment_cloth_points(pts_nan))
    mask = to_bool(np, np.asarray(mask))
    if not mask.any():
        raise ValueError(EMPTY_MASK_MESSAGE)
    try:
        plane = segmentation.fit_table_plane(pts_nan, valid=valid & ~mask)
        height = segmentation.height_above_plane(pts_nan, plane)
    except ValueError:
        # Too little table in view to fit a plane: height relative to the farthest cloth point.
        far = float(np.nanmax(depth_m[mask]))
        height = far - depth_m
        plane = (np.array([0.0, 0.0, -1.0]), far)
    frame = dataclasses.replace(frame, mask=mask, has_mask=True)
    return GraspContext(frame=frame, backend=backend, points=points, height=height, plane=plane, options=options)


def _device_context(frame, rgb, mask, backend, options, placement="numpy") -> GraspContext:
    """`grasp_context` for the "jax" and "warp" backends: segmentation, plane and height in one jitted JAX call
    (jax_impl/segmentation.py, tested equal to the NumPy path); the results come back in one transfer, and
    the program's depth, validity and mask stay on the device for the stages that run there."""
    (mask, normal, offset, height, points, ref_depth), device = device_scene(frame, rgb, mask, keep=True)
    if not mask.any():
        raise ValueError(EMPTY_MASK_MESSAGE)
    frame = dataclasses.replace(frame, mask=mask, has_mask=True)
    options = dict(options, reference_depth=float(ref_depth))
    return GraspContext(frame=frame, backend=backend, points=points, height=height,
                        plane=(normal.astype(np.float64), float(offset)), options=options, placement=placement,
                        device=device)


def device_scene(frame, rgb, mask, *, keep=False):
    """(cloth mask, plane normal, offset, height, points, median cloth depth) of a NumPy frame [H, W] or a
    batch [N, H, W] (each output with the batch axis first), from one jitted JAX call, as NumPy arrays
    fetched in one transfer, but the points, which stay a JAX array on the device (the candidates fetch
    their few, `points_at`); keep: (those, (z, valid, mask)), the last as the JAX arrays on JAX's default
    device that the program read and made."""
    import jax
    import jax.numpy as jnp

    rgb01 = None if rgb is None or mask is not None else jnp.asarray(_rgb01(rgb))  # uint8 as it is
    m = None if mask is None else jnp.asarray(np.broadcast_to(to_bool(np, np.asarray(mask)), frame.shape))
    z, valid = jnp.asarray(frame.z), jnp.asarray(frame.valid)
    out = _scene_fn(tuple(frame.intrinsics), rgb01 is not None, m is not None, frame.batched)(z, valid, rgb01, m)
    fetched = jax.device_get(tuple(out[:4]) + (out[5],))
    host = tuple(fetched[:4]) + (out[4], fetched[4])
    return (host, (z, valid, out[0])) if keep else host


def _rgb01(rgb):
    """The colour image (or a batch of them) for the device: checked as segment_cloth_rgb checks it, then
    uint8 as it is (companded by a table on the device) or float32 in [0, 1]."""
    from .segmentation import check_rgb_image

    shape = np.shape(rgb)
    arr = check_rgb_image(np.reshape(rgb, (-1,) + shape[-2:]) if len(shape) == 4 else rgb).reshape(shape)
    return arr if arr.dtype == np.uint8 else arr.astype(np.float32)


@functools.cache
def _scene_fn(intr, has_rgb, has_mask, batched=False):
    """jit (z, valid, rgb, mask) -> (mask, plane normal, offset, height (NaN at holes), points, median cloth
    depth): `grasp_context`'s NumPy steps in JAX; `batched`: the same mapped over a batch (jax.vmap)."""
    import jax
    import jax.numpy as jnp

    from .jax_impl import camera as jcam
    from .jax_impl import order as jorder
    from .jax_impl import segmentation as jseg

    def scene(z, valid, rgb, mask):
        pts = jcam.depth_to_points(z, valid, intr)
        pts_nan = jnp.where(valid[..., None], pts, jnp.nan)
        if not has_mask:
            if has_rgb:
                mask = jseg.colour_mask(rgb, pts_nan)
            else:
                mask = jseg.depth_mask(pts_nan)
        n, d, ok = jseg.fit_plane(pts_nan, valid & ~mask)
        depth_m = jnp.where(valid, z, jnp.nan)
        cloth = valid & mask
        # Too little table in view to fit a plane: height relative to the farthest cloth point.
        far = jnp.max(jnp.where(cloth, z, -jnp.inf))
        height = jnp.where(ok, jnp.where(valid, jseg.height_above(pts, n, d), jnp.nan), far - depth_m)
        n = jnp.where(ok, n, jnp.asarray([0.0, 0.0, -1.0], n.dtype))
        d = jnp.where(ok, d, far.astype(d.dtype))
        ref = jorder.nanmedian(jnp.where(jnp.any(cloth), jnp.where(cloth, z, jnp.nan), depth_m))
        return mask, n, d, height, pts, ref

    return jax.jit(jax.vmap(scene) if batched else scene)
