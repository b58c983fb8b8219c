"""The public pipeline functions: validation once, then dispatch to one backend.

depth -> (camera) points -> (normals) unit normals -> (angles) inclination, azimuth -> (entropy)
windowed angle-histogram entropy = wrinkledness (paper section 1.1). Conventions (camera frame,
units, angles, bins, windows): see docs/conventions.md.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from . import validation as v
from .dispatch import batched, run, warp_frame, warp_inputs, warp_kernels
from .frame import make_frame, mask_array, to_bool, xp_of
from .options import DEFAULT_INCLINATION_RANGE, DEFAULT_POLAR_CAP_DEG, EntropyOptions, NormalOptions
from .validation import Intrinsics

__all__ = ["DEFAULT_INCLINATION_RANGE", "DEFAULT_POLAR_CAP_DEG", "EntropyOptions", "Intrinsics", "NormalOptions",
           "angle_entropy", "estimate_normals", "normal_angles", "wrinkledness"]


# ---------------------------------------------------------------------------------------- stages
# One image each; the cores below batch them. NumPy arrays run the reference, JAX arrays jax_impl.


def normals_stage(xp, z, valid, intr, nopts: NormalOptions):
    """(normals [H, W, 3] with finite placeholders where not ok, ok [H, W]) of one frame in metres."""
    if xp is np:
        from .reference import camera, normals
    else:
        from .jax_impl import camera, normals
    fn = normals.normals_gradient if nopts.method == "gradient" else normals.normals_covariance
    out = fn(camera.depth_to_points(z, valid, intr), valid, nopts.window, nopts.depth_change_factor)
    if xp is not np:
        return out
    ok = np.isfinite(out[..., 0])
    return np.where(ok[..., None], out, np.array([0, 0, -1], out.dtype)), ok


def entropy_stage(xp, inc, az, valid, eopts: EntropyOptions, config=None):
    """Windowed angle entropy of one image [H, W] (angles NaN or valid False: no vote). Each backend
    masks and assembles its votes itself, so comparing them also checks that step."""
    if xp is np:
        from .reference import entropy

        return entropy.angle_entropy(inc, az, valid, **eopts.kwargs())
    from .jax_impl import entropy

    return entropy.angle_entropy(inc, az, valid, **eopts.kwargs(chunk=True), config=config)


def vote_sets(xp, inc, az, ok, eopts: EntropyOptions):
    """The (votes, n_codes) sets of one image: one joint histogram, or the two marginal ones."""
    angles = _angles_module(xp)
    args = (eopts.bins, eopts.inclination_range, eopts.voting, eopts.polar_cap)
    if eopts.joint:
        codes, weights, n_codes = angles.joint_votes(inc, az, ok, *args)
        return [((codes, weights), n_codes)]
    return list(angles.marginal_votes(inc, az, ok, *args))


def wrinkledness_stage(xp, z, valid, mask, intr, nopts, eopts):
    """normals -> angles -> entropy of one frame in metres."""
    angles = _angles_module(xp)
    n, ok = normals_stage(xp, z, valid, intr, nopts)
    inc, az = angles.normal_angles(n)
    return entropy_stage(xp, inc, az, ok & mask, eopts)


def _angles_module(xp):
    if xp is np:
        from .reference import angles
    else:
        from .jax_impl import angles
    return angles


def _normals_core(xp, z, valid, *, intr, nopts):
    return batched(lambda zz, vv: normals_stage(xp, zz, vv, intr, nopts), xp, z.ndim == 3, (z, valid))


def _entropy_core(xp, inc, az, valid, *, eopts, config=None):
    return batched(lambda i, a, m: entropy_stage(xp, i, a, m, eopts, config), xp, inc.ndim == 3, (inc, az, valid))


def _wrinkledness_core(xp, z, valid, mask, *, intr, nopts, eopts):
    return batched(lambda zz, vv, mm: wrinkledness_stage(xp, zz, vv, mm, intr, nopts, eopts), xp, z.ndim == 3,
                   (z, valid, mask))


# Kept for wrinkle_jax._src.nn.features, which calls them on one raw frame.
def normals_and_validity(depth, intr, method, window, factor, backend, jitted=False):
    """(normals, ok) of one raw depth frame (the camera stage included)."""
    xp = xp_of(backend)
    camera = _camera_module(xp)
    z, valid = camera.depth_to_metres(xp.asarray(depth))
    nopts = NormalOptions(method, window, factor)
    if backend == "jax" and not jitted:
        return run(_normals_core, "jax", (z, valid), intr=tuple(intr), nopts=nopts)
    return _normals_core(xp, z, valid, intr=tuple(intr), nopts=nopts)


def _camera_module(xp):
    if xp is np:
        from .reference import camera
    else:
        from .jax_impl import camera
    return camera


# --------------------------------------------------------------------------------------- normals


def estimate_normals(
    depth,
    *,
    intrinsics=None,
    depth_unit: float | None = None,
    method: str = "gradient",
    window: int = 9,
    depth_change_factor: float = 0.02,
    backend: str = "numpy",
    _warp_placement: str | None = None,
):
    """Surface normals of a depth image, unit length, facing the camera.

    Args:
      depth: [H, W] or [N, H, W] depth, float metres or uint16 millimetres; 0, negative, NaN or inf
        mark holes.
      intrinsics: Intrinsics, (fx, fy, cx, cy), a 3x3 camera matrix K or a dict (`Intrinsics.from_any`);
        None assumes Kinect v1 scaled to the image, with a UserWarning.
      depth_unit: metres per stored unit of depth (0.001: millimetres, 0.00025: RealSense L515, 1.0:
        metres); None = 0.001 for integer depth, 1.0 for float. A median valid depth outside 0.1-10 m in
        this unit is a ValueError naming the likely unit.
      method: "gradient" (cross product of the point grid's central differences, averaged over
        `window`) or "covariance" (smallest eigenvector of the window's point covariance, local PCA).
      window: odd side of the neighbourhood (1 = plain central differences, gradient method only).
      depth_change_factor: a neighbour is on the centre's surface when their depths differ by at
        most this fraction of the centre's depth per pixel of distance; larger jumps are edges.
      backend: "numpy", "jax" or "warp". "warp" runs on JAX's default device where that is a GPU Warp
        sees (NumPy input comes back as NumPy; float64 needs jax_enable_x64 there, else it stays on the
        CPU with a warning), else on Warp's CPU (`dispatch.warp_placement`, `dispatch.warp_inputs`); JAX
        input runs where it lives. The same for every public function.
      _warp_placement: internal (tests): "jax" or "numpy" in place of `warp_placement()`'s decision; the
        same for every public function.

    Returns:
      [..., H, W, 3] normals in the camera frame with n . p < 0; NaN where no normal can be
      estimated (holes, isolated pixels, pixels whose neighbours are all across a depth edge).

    >>> import numpy as np
    >>> n = estimate_normals(np.full((12, 12), 0.7, np.float32), intrinsics=(525, 525, 5.5, 5.5))
    >>> np.allclose(n[6, 6], [0, 0, -1], atol=1e-5)
    True
    """
    v.check_backend(backend)
    frame = make_frame(depth, intrinsics=intrinsics, depth_unit=depth_unit, backend=backend)
    nopts = v.normal_options(frame.shape, method, window, depth_change_factor, names=("method", "window"))
    intr = tuple(frame.intrinsics)
    if backend == "warp":
        (depth,), back = warp_inputs(_warp_placement, frame.depth)
        return back(warp_kernels().estimate_normals(depth, intrinsics=intr, method=nopts.method, window=nopts.window,
                                                    depth_change_factor=nopts.depth_change_factor))
    n, ok = run(_normals_core, backend, (frame.z, frame.valid), intr=intr, nopts=nopts)
    xp = xp_of(backend)
    return xp.where(ok[..., None], n, xp.nan)


# ---------------------------------------------------------------------------------------- angles


def normal_angles(normals, *, backend: str = "numpy", _warp_placement: str | None = None):
    """Spherical angles of unit normals (see docs/conventions.md).

    Args:
      normals: [..., 3] unit normals facing the camera, NaN where missing.
      backend: "numpy", "jax" or "warp" (see `estimate_normals`).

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
        (normals,), back = warp_inputs(_warp_placement, normals)
        return back(warp_kernels().normal_angles(normals))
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
    config=None,
    _warp_placement: str | None = None,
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
        bigger steps). Ignored by the numpy and warp backends.
      backend: "numpy", "jax" or "warp" (see `estimate_normals`).
      config: how the backend's entropy engine runs, never what it computes: a
        `jax_impl.entropy.JaxEntropyConfig` (backend="jax") or `kernels.WarpEntropyConfig`
        (backend="warp"); None = the default of the device (`default_config`). numpy takes none.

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
    if not isinstance(joint, (bool, np.bool_)):
        raise TypeError(f"joint must be True (2-D histogram) or False (two 1-D histograms), got {joint!r}.")
    v.check_mask("valid", valid, shape)
    eopts = v.entropy_options(shape, window, bins, voting, joint, polar_cap, inclination_range, base, stride, chunk)
    config = v.check_entropy_config(config, backend)
    if backend == "warp":
        if valid is not None:
            vxp = np if isinstance(valid, np.ndarray) else xp_of("jax")
            valid = to_bool(vxp, vxp.asarray(valid))
        (inclination, azimuth, valid), back = warp_inputs(_warp_placement, inclination, azimuth, valid)
        return back(warp_kernels().angle_entropy(inclination, azimuth, valid=valid, **eopts.kwargs(), config=config))
    xp = xp_of(backend)
    extra = {} if config is None else {"config": config}
    return run(_entropy_core, backend, (inclination, azimuth, mask_array(xp, valid, shape)), eopts=eopts, **extra)


# ---------------------------------------------------------------------------------- wrinkledness


def wrinkledness(
    depth=None,
    *,
    points=None,
    intrinsics=None,
    depth_unit: float | None = None,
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
    _warp_placement: str | None = None,
):
    """The paper's wrinkledness map: depth -> normals -> angles -> local angle entropy.

    Args:
      depth: [H, W] or [N, H, W], float metres or uint16 millimetres (holes allowed).
      intrinsics, depth_unit: see `estimate_normals`.
      points: instead of depth and intrinsics, an organised point cloud [H, W, 3] or [N, H, W, 3] in the
        camera frame (metres, or depth_unit; NaN holes): depth = its z, intrinsics recovered from it.
      mask: optional [H, W] (or [N, H, W]) bool cloth mask; pixels outside cast no vote.
      window, bins, voting, joint, base, stride, inclination_range, chunk: see `angle_entropy`.
      normal_method, normal_window, depth_change_factor: see `estimate_normals` (method, window).
      polar_cap: radians; None = the default of 5 degrees (the literal grid rates noisy flat cloth
        as wrinkled, see docs/conventions.md); 0 = the paper's literal grid.
      backend: "numpy", "jax" or "warp" (see `estimate_normals`).

    Returns:
      [..., H', W'] wrinkledness (entropy) map, defined at every pixel, holes included.
    """
    v.check_backend(backend)
    from .points import resolve

    depth, intrinsics = resolve(depth, points, intrinsics)
    frame = make_frame(depth, intrinsics=intrinsics, depth_unit=depth_unit, mask=mask, backend=backend)
    nopts = v.normal_options(frame.shape, normal_method, normal_window, depth_change_factor)
    eopts = v.entropy_options(frame.shape, window, bins, voting, joint, polar_cap, inclination_range, base, stride,
                              chunk, default_cap=math.radians(DEFAULT_POLAR_CAP_DEG))
    frame, back = warp_frame(frame, _warp_placement)
    return back(wrinkledness_of(frame, nopts, eopts))


def wrinkledness_of(frame, nopts: NormalOptions, eopts: EntropyOptions):
    """`wrinkledness` of a validated Frame with its option records."""
    if frame.backend == "warp":
        return warp_kernels().wrinkledness(frame.depth, mask=frame.user_mask, **warp_normal_kw(frame, nopts),
                                           **eopts.kwargs())
    return run(_wrinkledness_core, frame.backend, (frame.z, frame.valid, frame.mask), intr=tuple(frame.intrinsics),
               nopts=nopts, eopts=eopts)


def warp_normal_kw(frame, nopts: NormalOptions) -> dict:
    """The normals keywords of the Warp depth-taking kernels."""
    return dict(intrinsics=tuple(frame.intrinsics), normal_method=nopts.method, normal_window=nopts.window,
                depth_change_factor=nopts.depth_change_factor)
