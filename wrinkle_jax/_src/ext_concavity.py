"""Concavity: the signed mean curvature of the smoothed depth and its re-weighting factor."""
from __future__ import annotations

import numpy as np

from . import validation as v
from .dispatch import batched, run, stage_modules, warp_frame, warp_inputs, warp_kernels
from .frame import make_frame

# A fifth of the paper's window at 480 x 640, as `reweighted_wrinkledness` derives it by default (window / 5).
DEFAULT_CONCAVITY_SIGMA = 33 / 5
DEFAULT_CONCAVITY_SCALE = 20.0  # 1/m: the curvature of a 5 cm radius


def curvature_stage(xp, z, valid, m, intr, sigma):
    """(mean curvature, defined) of one frame in metres, holes and pixels outside m left out."""
    M = stage_modules(xp)
    zs, ok = M.concavity.smooth_depth(z, valid & m, sigma)
    pts = M.camera.depth_to_points(zs, ok, intr)
    return M.concavity.mean_curvature(pts, ok)


def curvature_single(xp, d, m, intr, sigma):
    """curvature_stage of one raw depth frame (kept for wrinkle_jax._src.nn.features)."""
    z, valid = stage_modules(xp).camera.depth_to_metres(d)
    return curvature_stage(xp, z, valid, m, intr, sigma)


def _concavity_core(xp, z, valid, mask, *, intr, sigma):
    def single(zz, vv, m):
        h, defined = curvature_stage(xp, zz, vv, m, intr, sigma)
        return xp.where(defined, h, xp.nan)

    return batched(single, xp, z.ndim == 3, (z, valid, mask))


def concavity(depth, *, intrinsics=None, depth_unit: float | None = None, mask=None,
              sigma: float = DEFAULT_CONCAVITY_SIGMA, backend: str = "numpy", _warp_placement: str | None = None):
    """Signed mean curvature of the smoothed depth surface, seen from the camera (1/m).

    The depth (holes and, with `mask`, everything outside the cloth left out) is smoothed by a
    normalised Gaussian of `sigma` pixels (the support scale), back-projected, and its mean curvature
    taken from the fundamental forms with the normal facing the camera: > 0 concave (a bowl), < 0
    convex (a fold, a mound), 0 flat; a sphere of radius R gives 1/R in size.

    Args:
      depth: [H, W] or [N, H, W], float metres or uint16 millimetres.
      intrinsics, depth_unit: as `estimate_normals`; mask: optional cloth mask [H, W].
      sigma: Gaussian sigma in pixels (default 33 / 5 = 6.6: a fifth of the paper's window, the
        support scale that `reweighted_wrinkledness` uses by default).
      backend: "numpy", "jax" or "warp" (where "warp" runs: see `estimate_normals`).

    Returns:
      [..., H, W] curvature in 1/m, NaN where undefined (the smoothed surface or a neighbour missing).

    >>> import numpy as np
    >>> c = concavity(np.full((30, 30), 0.7), sigma=2.0)
    >>> bool(abs(c[15, 15]) < 1e-6)
    True
    """
    v.check_backend(backend)
    frame = make_frame(depth, intrinsics=intrinsics, depth_unit=depth_unit, mask=mask, backend=backend)
    sigma = v.check_positive_float("sigma", sigma)
    frame, back = warp_frame(frame, _warp_placement)
    return back(concavity_of(frame, sigma))


def concavity_of(frame, sigma: float):
    """`concavity` of a validated Frame."""
    intr = tuple(frame.intrinsics)
    if frame.backend == "warp":
        return warp_kernels("concavity").concavity(frame.depth, intrinsics=intr, mask=frame.user_mask, sigma=sigma)
    return run(_concavity_core, frame.backend, (frame.z, frame.valid, frame.mask), intr=intr, sigma=sigma)


def _weight_core(xp, curv, *, scale):
    c = xp.where(xp.isfinite(curv), curv, 0)
    return stage_modules(xp).concavity.concavity_weight(c, scale)


def concavity_weight(curvature, *, scale: float = DEFAULT_CONCAVITY_SCALE, backend: str = "numpy",
                     _warp_placement: str | None = None):
    """The re-weighting factor 1 / (1 + exp(H / scale)) in (0, 1) of a curvature map.

    0.5 where flat or undefined (NaN), towards 1 on convex folds, towards 0 in concavities.

    Args:
      curvature: [...] 1/m, as `concavity` returns.
      scale: 1/m (default 20: a 5 cm radius of curvature changes the weight by e).
      backend: "numpy", "jax" or "warp" (where "warp" runs: see `estimate_normals`).
    """
    v.check_backend(backend)
    if not hasattr(curvature, "dtype") or np.dtype(curvature.dtype).kind != "f":
        raise TypeError(f"curvature must be a float array (1/m), got {type(curvature).__name__}.")
    scale = v.check_positive_float("scale", scale)
    if backend == "warp":
        (curvature,), back = warp_inputs(_warp_placement, curvature)
        return back(warp_kernels("concavity").concavity_weight(curvature, scale=scale))
    return run(_weight_core, backend, (curvature,), scale=scale)


def concavity_options(eopts, concavity_sigma, concavity_scale):
    """(sigma, scale) of the concavity cue: sigma None = the entropy window / 5."""
    sigma = (eopts.window / 5 if concavity_sigma is None
             else v.check_positive_float("concavity_sigma", concavity_sigma))
    return sigma, v.check_positive_float("concavity_scale", concavity_scale)
