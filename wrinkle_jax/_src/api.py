"""The public pipeline functions: validation once, then dispatch to one backend.

depth -> (camera) points -> (normals) unit normals -> (angles) inclination, azimuth -> (entropy)
windowed angle-histogram entropy = wrinkledness (paper section 1.1).
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from . import validation as v
from .validation import Intrinsics

DEFAULT_INCLINATION_RANGE = (0.0, math.pi / 2)
# wrinkledness' pole handling: normals within this angle of the viewing axis share one bin. On the
# sample scenes (and DESIGN.md's synthetic towel) noisy flat cloth otherwise spreads its votes over
# every azimuth bin and scores like a fold; see README "Near the pole".
DEFAULT_POLAR_CAP_DEG = 5.0


def _np_or_jax(backend):
    if backend == "jax":
        import jax.numpy as jnp

        return jnp
    return np


def _warp():
    try:
        from wrinkle_jax import kernels
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError(
            "backend='warp' needs NVIDIA Warp: pip install 'wrinkle-jax[warp]' (or pip install warp-lang). "
            f"({e})"
        ) from None
    return kernels


def _batched(fn_single, backend, batched, args):
    """Run fn_single on one image, or on every image of a batch: jax.vmap for JAX, a loop for NumPy."""
    if not batched:
        return fn_single(*args)
    if backend == "jax":
        import jax

        return jax.vmap(fn_single)(*args)
    outs = [fn_single(*[a[i] for a in args]) for i in range(args[0].shape[0])]
    if isinstance(outs[0], tuple):
        return tuple(np.stack(o) for o in zip(*outs))
    return np.stack(outs)


def _check_inclination_range(inclination_range):
    try:
        lo, hi = (float(x) for x in inclination_range)
    except (TypeError, ValueError):
        raise TypeError(f"inclination_range must be a pair (lo, hi) of radians, got {inclination_range!r}.") from None
    if not (0 <= lo < hi <= math.pi):
        raise ValueError(f"inclination_range must satisfy 0 <= lo < hi <= pi, got {inclination_range!r}.")
    return lo, hi


def _check_polar_cap(polar_cap, inclination_range):
    cap = v.check_positive_float("polar_cap", polar_cap, allow_zero=True)
    if cap >= inclination_range[1]:
        raise ValueError(f"polar_cap must be smaller than the inclination range's top {inclination_range[1]:.3f}, got {cap}.")
    return cap


# --------------------------------------------------------------------------------------- normals


def estimate_normals(
    depth,
    *,
    intrinsics=None,
    method: str = "gradient",
    window: int = 9,
    depth_change_factor: float = 0.02,
    backend: str = "numpy",
):
    """Surface normals of a depth image, unit length, facing the camera.

    Args:
      depth: [H, W] or [N, H, W] depth, float metres or uint16 millimetres; 0, negative, NaN or inf
        mark holes.
      intrinsics: Intrinsics, (fx, fy, cx, cy) or None (Kinect v1 scaled to the image).
      method: "gradient" (cross product of the point grid's central differences, averaged over
        `window`) or "covariance" (smallest eigenvector of the window's point covariance, local PCA).
      window: odd side of the neighbourhood (1 = plain central differences, gradient method only).
      depth_change_factor: a neighbour is on the centre's surface when their depths differ by at
        most this fraction of the centre's depth per pixel of distance; larger jumps are edges.
      backend: "numpy", "jax" or "warp".

    Returns:
      [..., H, W, 3] normals in the camera frame with n . p < 0; NaN where no normal can be
      estimated (holes, isolated pixels, pixels whose neighbours are all across a depth edge).

    >>> import numpy as np
    >>> n = estimate_normals(np.full((8, 8), 0.7, np.float32))
    >>> np.allclose(n[4, 4], [0, 0, -1], atol=1e-5)
    True
    """
    v.check_backend(backend)
    shape, _ = v.check_depth(depth)
    v.check_choice("method", method, v.NORMAL_METHODS)
    window = v.check_window(window, shape[-2:], name="window", minimum=1 if method == "gradient" else 3)
    factor = v.check_positive_float("depth_change_factor", depth_change_factor)
    intr = tuple(v.check_intrinsics(intrinsics, shape[-2:]))
    if backend == "warp":
        return _warp().estimate_normals(depth, intrinsics=intr, method=method, window=window,
                                        depth_change_factor=factor)
    n, ok = _normals_and_validity(depth, intr, method, window, factor, backend)
    xp = _np_or_jax(backend)
    return xp.where(ok[..., None], n, xp.nan)


def _normals_and_validity(depth, intr, method, window, factor, backend, jitted=False):
    """(normals, ok) with finite placeholders where not ok, batched or not."""
    if backend == "jax" and not jitted:
        import jax.numpy as jnp

        return _jax_fns()["normals"](jnp.asarray(depth), intr, method, window, factor)
    if backend == "jax":
        import jax.numpy as jnp

        from .jax_impl import camera, normals
        depth = jnp.asarray(depth)
    else:
        from .reference import camera, normals
        depth = np.asarray(depth)
    fn = normals.normals_gradient if method == "gradient" else normals.normals_covariance

    def single(d):
        z, valid = camera.depth_to_metres(d)
        pts = camera.depth_to_points(z, valid, intr)
        out = fn(pts, valid, window, factor)
        if backend == "jax":
            return out
        ok = np.isfinite(out[..., 0])
        return np.where(ok[..., None], out, np.array([0, 0, -1], out.dtype)), ok

    return _batched(single, backend, depth.ndim == 3, (depth,))


# ---------------------------------------------------------------------------------------- angles


def normal_angles(normals, *, backend: str = "numpy"):
    """Spherical angles of unit normals (DESIGN.md conventions).

    Args:
      normals: [..., 3] unit normals facing the camera, NaN where missing.
      backend: "numpy", "jax" or "warp".

    Returns:
      (inclination, azimuth), each [...]: inclination = arccos(-n_z) in [0, pi] (0 = facing the
      camera), azimuth = atan2(n_y, n_x) in [-pi, pi); NaN where the normal is NaN.

    >>> import numpy as np
    >>> inc, az = normal_angles(np.array([[0.0, 0.0, -1.0]]))
    >>> float(inc[0]), float(az[0])
    (0.0, 0.0)
    """
    v.check_backend(backend)
    if not hasattr(normals, "shape") or np.dtype(normals.dtype).kind != "f":
        raise TypeError(f"normals must be a float array [..., 3], got {type(normals).__name__}.")
    if normals.ndim < 1 or normals.shape[-1] != 3:
        raise ValueError(f"normals must have 3 channels last ([..., H, W, 3]), got shape {tuple(normals.shape)}.")
    if backend == "warp":
        return _warp().normal_angles(normals)
    if backend == "jax":
        import jax.numpy as jnp

        from .jax_impl import angles
        normals = jnp.asarray(normals)
        ok = jnp.all(jnp.isfinite(normals), axis=-1)
        safe = jnp.where(ok[..., None], normals, jnp.array([0, 0, -1], normals.dtype))
        inc, az = angles.normal_angles(safe)
        return jnp.where(ok, inc, jnp.nan), jnp.where(ok, az, jnp.nan)
    from .reference import angles

    return angles.normal_angles(np.asarray(normals))


# --------------------------------------------------------------------------------------- entropy


def angle_entropy(
    inclination,
    azimuth,
    *,
    window: int = 33,
    bins: Any = 64,
    voting: str = "hard",
    joint: bool = True,
    valid=None,
    base: float | None = None,
    stride: int = 1,
    inclination_range=DEFAULT_INCLINATION_RANGE,
    polar_cap: float = 0.0,
    chunk: int = 64,
    backend: str = "numpy",
):
    """Local entropy of the distribution of normal angles (paper section 1.1, eq. 3).

    Around every pixel, a window x window square histogram of (inclination, azimuth) votes; its
    Shannon entropy is the pixel's value. Pixels with a NaN angle, outside `valid` or outside the
    image cast no vote; a window with no vote has entropy 0.

    Args:
      inclination, azimuth: [H, W] or [N, H, W] angles in radians (see `normal_angles`).
      window: odd side of the square window (the paper uses 33; also 15, 65).
      bins: n or (n_phi, n_theta) bins (default 64 x 64). Inclination spans `inclination_range`
        (values outside clamp to the edge bins); azimuth spans [-pi, pi) circularly.
      voting: "hard" (each pixel votes for one bin) or "soft" (bilinear between bin centres; the
        azimuth wraps). Every valid pixel casts total weight 1.
      joint: True for the 2-D joint histogram's entropy, False for H(inclination) + H(azimuth) of
        two 1-D histograms.
      valid: optional [H, W] bool; False pixels cast no vote.
      base: logarithm base (None = e, nats; 2 = bits).
      stride: compute every stride-th pixel; the map is then [ceil(H/stride), ceil(W/stride)] and
        its pixel (i, j) is the image's (i * stride, j * stride).
      inclination_range: (lo, hi) radians, default (0, pi/2).
      polar_cap: radians; > 0 sends normals within this angle of the viewing axis to one extra "cap"
        bin, whose azimuth is noise (soft voting ramps out over one inclination bin past it). 0 =
        the paper's literal grid.
      chunk: the JAX backend's memory knob: each step of its loop over occupied (tile, bin) pairs
        holds about chunk x H x W vote entries on a GPU, chunk x 4096 on the CPU (larger: fewer,
        bigger steps). Under jax.grad its soft forward also keeps, for the backward, d(c log c)/dc of
        its first pairs, up to 256 MB a frame (env `WRINKLE_JAX_STORE_COUNTS_MB`, read at import; 0
        recomputes them all). Ignored by the numpy and warp backends.
      backend: "numpy", "jax" or "warp".

    Returns:
      [..., H', W'] entropy map, float64 for numpy, the angles' float dtype for jax/warp; values in
      [0, log(bins)] (joint) or [0, log n_phi + log n_theta] (marginal), in units of log(base).

    >>> import numpy as np
    >>> inc = np.full((9, 9), 0.3); az = np.zeros((9, 9))
    >>> float(angle_entropy(inc, az, window=3).max())
    0.0
    """
    v.check_backend(backend)
    shape = v.check_angle_maps(inclination, azimuth)
    window = v.check_window(window, shape[-2:])
    nb = v.check_bins(bins, "joint" if joint else "marginal")
    v.check_choice("voting", voting, v.VOTINGS)
    if not isinstance(joint, (bool, np.bool_)):
        raise TypeError(f"joint must be True (2-D histogram) or False (two 1-D histograms), got {joint!r}.")
    v.check_mask("valid", valid, shape)
    b = v.check_base(base)
    stride = v.check_positive_int("stride", stride)
    chunk = v.check_positive_int("chunk", chunk)
    inc_range = _check_inclination_range(inclination_range)
    cap = _check_polar_cap(polar_cap, inc_range)
    opts = dict(window=window, bins=nb, voting=voting, joint=bool(joint), base=b, stride=stride,
                inclination_range=inc_range, polar_cap=cap)
    if backend == "warp":
        return _warp().angle_entropy(inclination, azimuth, valid=valid, **opts)
    return _angle_entropy(inclination, azimuth, valid, backend=backend, chunk=chunk, **opts)


def _angle_entropy(inc, az, valid, *, backend, **opts):
    if backend == "jax":
        import jax.numpy as jnp

        inc, az = jnp.asarray(inc), jnp.asarray(az)
        if valid is None:
            valid = jnp.ones(inc.shape, bool)
        valid = jnp.broadcast_to(jnp.asarray(valid).astype(bool), inc.shape)
        return _jax_fns()["angle_entropy"](inc, az, valid, **opts)
    inc, az = np.asarray(inc), np.asarray(az)
    valid = np.ones(inc.shape, bool) if valid is None else np.broadcast_to(np.asarray(valid).astype(bool), inc.shape)
    return _entropy_stage(np, inc, az, valid, **opts)


def _entropy_stage(xp, inc, az, valid, *, window, bins, voting, joint, base, stride, inclination_range,
                   polar_cap, chunk=64):
    """Angles (with validity) -> votes -> windowed entropy, for the NumPy or JAX stage modules."""
    if xp is np:
        from .reference import angles, entropy
        extra = {}
    else:
        from .jax_impl import angles, entropy
        extra = dict(chunk=chunk)

    def single(i, a, m):
        m = m & xp.isfinite(i) & xp.isfinite(a)
        i = xp.where(m, i, 0)
        a = xp.where(m, a, 0)
        if joint:
            codes, weights, n_codes = angles.joint_votes(i, a, m, bins, inclination_range, voting, polar_cap)
            sets = [((codes, weights), n_codes)]
        else:
            sets = list(angles.marginal_votes(i, a, m, bins, inclination_range, voting, polar_cap))
        return entropy.windowed_entropy(sets, m, window, stride, base, **extra)

    return _batched(single, "jax" if xp is not np else "numpy", inc.ndim == 3, (inc, az, valid))


_JAX_FNS = {}


def _jax_fns():
    """The JAX backend's stage compositions, jitted once with their options static.

    Jitting here (not only in the caller) matters in eager use: op-by-op dispatch of the chunked scan
    costs seconds per call; inside a caller's jit these inline.
    """
    if _JAX_FNS:
        return _JAX_FNS
    import functools

    import jax
    import jax.numpy as jnp

    entropy_static = ("window", "bins", "voting", "joint", "base", "stride", "inclination_range",
                      "polar_cap", "chunk")
    normal_static = ("intr", "method", "nwindow", "factor")

    @functools.partial(jax.jit, static_argnames=entropy_static)
    def angle_entropy_j(inc, az, valid, **opts):
        return _entropy_stage(jnp, inc, az, valid, **opts)

    @functools.partial(jax.jit, static_argnames=normal_static)
    def normals_j(depth, intr, method, nwindow, factor):
        return _normals_and_validity(depth, intr, method, nwindow, factor, "jax", jitted=True)

    @functools.partial(jax.jit, static_argnames=normal_static + entropy_static)
    def wrinkledness_j(depth, mask, intr, method, nwindow, factor, **opts):
        from .jax_impl import angles

        n, ok = _normals_and_validity(depth, intr, method, nwindow, factor, "jax", jitted=True)
        ok = ok & mask
        inc, az = angles.normal_angles(n)
        return _entropy_stage(jnp, inc, az, ok, **opts)

    _JAX_FNS.update(angle_entropy=angle_entropy_j, normals=normals_j, wrinkledness=wrinkledness_j)
    return _JAX_FNS


# ---------------------------------------------------------------------------------- wrinkledness


def wrinkledness(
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
    chunk: int = 64,
    backend: str = "numpy",
):
    """The paper's wrinkledness map: depth -> normals -> angles -> local angle entropy.

    Args:
      depth: [H, W] or [N, H, W], float metres or uint16 millimetres (holes allowed).
      intrinsics: see `estimate_normals`.
      mask: optional [H, W] (or [N, H, W]) bool cloth mask; pixels outside cast no vote.
      window, bins, voting, joint, base, stride, inclination_range, chunk: see `angle_entropy`.
      normal_method, normal_window, depth_change_factor: see `estimate_normals` (method, window).
      polar_cap: radians; None = the default of 5 degrees (the literal grid rates noisy flat cloth
        as wrinkled, see README); 0 = the paper's literal grid.
      backend: "numpy", "jax" or "warp".

    Returns:
      [..., H', W'] wrinkledness (entropy) map, defined at every pixel, holes included.
    """
    v.check_backend(backend)
    shape, _ = v.check_depth(depth)
    v.check_choice("normal_method", normal_method, v.NORMAL_METHODS)
    normal_window = v.check_window(normal_window, shape[-2:], name="normal_window",
                                   minimum=1 if normal_method == "gradient" else 3)
    window = v.check_window(window, shape[-2:])
    nb = v.check_bins(bins, "joint" if joint else "marginal")
    v.check_choice("voting", voting, v.VOTINGS)
    v.check_mask("mask", mask, shape)
    factor = v.check_positive_float("depth_change_factor", depth_change_factor)
    intr = tuple(v.check_intrinsics(intrinsics, shape[-2:]))
    inc_range = _check_inclination_range(inclination_range)
    cap = math.radians(DEFAULT_POLAR_CAP_DEG) if polar_cap is None else polar_cap
    cap = _check_polar_cap(cap, inc_range)
    b = v.check_base(base)
    stride = v.check_positive_int("stride", stride)
    chunk = v.check_positive_int("chunk", chunk)
    if not isinstance(joint, (bool, np.bool_)):
        raise TypeError(f"joint must be True or False, got {joint!r}.")
    opts = dict(window=window, bins=nb, voting=voting, joint=bool(joint), base=b, stride=stride,
                inclination_range=inc_range, polar_cap=cap)
    if backend == "warp":
        return _warp().wrinkledness(depth, intrinsics=intr, mask=mask, normal_method=normal_method,
                                    normal_window=normal_window, depth_change_factor=factor, **opts)
    if backend == "jax":
        import jax.numpy as jnp

        depth = jnp.asarray(depth)
        m = jnp.ones(depth.shape, bool) if mask is None else jnp.broadcast_to(jnp.asarray(mask).astype(bool), depth.shape)
        return _jax_fns()["wrinkledness"](depth, m, intr, normal_method, normal_window, factor, chunk=chunk, **opts)
    from .reference import angles

    n, ok = _normals_and_validity(depth, intr, normal_method, normal_window, factor, backend)
    if mask is not None:
        ok = ok & np.broadcast_to(np.asarray(mask).astype(bool), ok.shape)
    inc, az = angles.normal_angles(n)
    return _entropy_stage(np, inc, az, ok, **opts)
