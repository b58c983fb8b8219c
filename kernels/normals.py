"""Normals stage, Warp: organized point cloud -> unit normals facing the camera.

Mirrors reference/normals.py (same methods, names and border policy; see there for the maths):
  gradient   - `gradient_derivatives_kernel` (central differences and their validity), then
               `gradient_normals_kernel` (window average over same-surface neighbours, cross product);
  covariance - `covariance_normals_kernel` (window covariance, smallest eigenvector via wp.eig3).
One thread per pixel; work per pixel O(window^2); on CPU the rows run in bands on several cores
(_runtime.launch_rows, _runtime.Config.cpu_threads) and, where Config.native_loops says, the gradient
method as native C++ loops over blocks of columns (`gradient_planes_kernel`, `gradient_normals_block_kernel`). Sums run in the reference's order (rows
outer, columns inner) in the input's float type, so float32 normals match the reference to rounding.
"""
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from wrinkle_jax._src.jax_impl import camera as jcam
from wrinkle_jax._src.jax_impl import normals as jnormals

from . import camera
from ._runtime import (DEFAULT, FLOATS, check_jax_device, differentiable, float_dtype, is_jax, jax_callable,
                       launch_rows, native_loops, native_source, resolve_device, stage_vjp, to_warp, wp)

wp.set_module_options({"enable_backward": False, "fuse_fp": False})


@wp.func
def continuous(points: wp.array3d(dtype=Any), valid: wp.array3d(dtype=wp.uint8), n: int, r: int, c: int,
               dr: int, dc: int, factor: Any):
    """Whether the neighbour (r + dr, c + dc) is valid and on the centre's surface.

    The border policy of this stage, in one place: a neighbour outside the image never is.
    """
    rr = r + dr
    cc = c + dc
    if rr < 0 or rr >= valid.shape[1] or cc < 0 or cc >= valid.shape[2]:
        return False
    if valid[n, r, c] == wp.uint8(0) or valid[n, rr, cc] == wp.uint8(0):
        return False
    z = points[n, r, c][2]
    zn = points[n, rr, cc][2]
    dist = wp.max(wp.abs(dr), wp.abs(dc))
    return wp.abs(zn - z) <= factor * z * type(z)(dist)


@wp.func
def point_or_zero(points: wp.array3d(dtype=Any), n: int, r: int, c: int):
    """points[n, r, c], or the zero point outside the image (the reference's shift fill)."""
    p = points[n, 0, 0]
    zero = type(p[0])(0.0)
    if r < 0 or r >= points.shape[1] or c < 0 or c >= points.shape[2]:
        return type(p)(zero, zero, zero)
    return points[n, r, c]


@wp.func
def orient_and_normalize(v: Any, p: Any, ok: bool):
    """Unit length, facing the camera (n . p < 0); NaN where not ok or degenerate."""
    s = (v[0] * v[0] + v[1] * v[1]) + v[2] * v[2]
    norm = wp.sqrt(s)
    nan = type(s)(wp.nan)
    if not ok or not (norm > type(s)(0.0)):
        return type(v)(nan, nan, nan)
    u = type(v)(v[0] / norm, v[1] / norm, v[2] / norm)
    if (u[0] * p[0] + u[1] * p[1]) + u[2] * p[2] > type(s)(0.0):
        u = -u
    return u


# The gradient method on the CPU as two C++ snippets (wp.func_native) over a row's block of
# NATIVE_BLOCK columns, on planes [N, 7, H, W] (du's and dv's components, the depth) and ok_d, so that
# the window loop reads contiguous rows and the compiler vectorizes it across the block's columns:
# gradient_planes_native is gradient_derivatives_kernel, gradient_block_native gradient_normals_kernel
# (each window offset, rows outer and columns inner as in the reference, adds its du, dv to the
# block's per-column sums where taken; then the cross product and orient_and_normalize's steps). The
# same float operations in the same order, so the normals are bit-identical (tests/test_normals.py);
# a neighbour not taken adds a select of 0 where the Warp-language loop skips it (a sum that starts at
# +0 never becomes -0, and x + 0 is x).
NATIVE_BLOCK = 64

_GRADIENT_PLANES_NATIVE = native_source("normals_block_prelude.h", "normals_gradient_planes.h")

_GRADIENT_BLOCK_NATIVE = native_source("normals_block_prelude.h", "normals_gradient_block.h")

for _t, _v in ((wp.float32, wp.vec3f), (wp.float64, wp.vec3d)):
    _p3, _u8, _pl = wp.array3d(dtype=_v), wp.array3d(dtype=wp.uint8), wp.array4d(dtype=_t)

    @wp.func_native(_GRADIENT_PLANES_NATIVE)
    def gradient_planes_native(points: _p3, valid: _u8, factor: _t, n: int, r: int, blk: int, planes: _pl,
                               ok_d: _u8): ...

    @wp.func_native(_GRADIENT_BLOCK_NATIVE)
    def gradient_block_native(points: _p3, valid: _u8, planes: _pl, ok_d: _u8, n: int, r: int, blk: int,
                              half_window: int, factor: _t, normals: _p3): ...


@wp.kernel
def gradient_planes_kernel(points: wp.array3d(dtype=Any), valid: wp.array3d(dtype=wp.uint8), factor: Any, row0: int,
                           planes: wp.array4d(dtype=Any), ok_d: wp.array3d(dtype=wp.uint8)):
    """`gradient_derivatives_kernel` into planes by gradient_planes_native: one thread per row and block."""
    n, r, blk = wp.tid()
    gradient_planes_native(points, valid, factor, n, r + row0, blk, planes, ok_d)


@wp.kernel
def gradient_normals_block_kernel(points: wp.array3d(dtype=Any), valid: wp.array3d(dtype=wp.uint8),
                                  planes: wp.array4d(dtype=Any), ok_d: wp.array3d(dtype=wp.uint8), half_window: int,
                                  factor: Any, row0: int, normals: wp.array3d(dtype=Any)):
    """`gradient_normals_kernel` (half_window > 0) on the planes by gradient_block_native: one thread
    per row and block of NATIVE_BLOCK columns."""
    n, r, blk = wp.tid()
    gradient_block_native(points, valid, planes, ok_d, n, r + row0, blk, half_window, factor, normals)


@wp.kernel
def gradient_derivatives_kernel(
    points: wp.array3d(dtype=Any),
    valid: wp.array3d(dtype=wp.uint8),
    factor: Any,
    row0: int,
    du: wp.array3d(dtype=Any),
    dv: wp.array3d(dtype=Any),
    ok_d: wp.array3d(dtype=wp.uint8),
):
    """Central differences of the point grid along columns (du) and rows (dv), and whether both
    neighbours of each are on the centre's surface (ok_d). One thread per pixel, O(1) work."""
    n, r, c = wp.tid()
    r += row0
    half = type(factor)(0.5)
    du[n, r, c] = (point_or_zero(points, n, r, c + 1) - point_or_zero(points, n, r, c - 1)) * half
    dv[n, r, c] = (point_or_zero(points, n, r + 1, c) - point_or_zero(points, n, r - 1, c)) * half
    ok_u = continuous(points, valid, n, r, c, 0, 1, factor) and continuous(points, valid, n, r, c, 0, -1, factor)
    ok_v = continuous(points, valid, n, r, c, 1, 0, factor) and continuous(points, valid, n, r, c, -1, 0, factor)
    ok_d[n, r, c] = wp.uint8(1) if (ok_u and ok_v) else wp.uint8(0)


@wp.kernel
def gradient_normals_kernel(
    points: wp.array3d(dtype=Any),
    valid: wp.array3d(dtype=wp.uint8),
    du: wp.array3d(dtype=Any),
    dv: wp.array3d(dtype=Any),
    ok_d: wp.array3d(dtype=wp.uint8),
    half_window: int,
    factor: Any,
    row0: int,
    normals: wp.array3d(dtype=Any),
):
    """Sum du, dv over the (2 half_window + 1)^2 neighbours that have differences and lie on the
    centre's surface, cross them, orient and normalise. half_window 0 = plain central differences.
    One thread per pixel, O(window^2) work (gradient_normals_block_kernel where native loops run).

    The window is clipped to the image once, and `continuous` is unrolled for the window: a
    neighbour with differences (ok_d) is valid, the centre's validity and its depth tolerance
    factor * z are taken once (the same float operations, so the same result as `continuous`).
    """
    n, r, c = wp.tid()
    r += row0
    p = points[n, r, c]
    if half_window == 0:
        normals[n, r, c] = orient_and_normalize(wp.cross(du[n, r, c], dv[n, r, c]), p, ok_d[n, r, c] != wp.uint8(0))
        return
    zero = type(factor)(0.0)
    su = type(p)(zero, zero, zero)
    sv = type(p)(zero, zero, zero)
    count = int(0)
    if valid[n, r, c] != wp.uint8(0):
        z = p[2]
        fz = factor * z
        for rr in range(wp.max(r - half_window, 0), wp.min(r + half_window + 1, valid.shape[1])):
            for cc in range(wp.max(c - half_window, 0), wp.min(c + half_window + 1, valid.shape[2])):
                if ok_d[n, rr, cc] != wp.uint8(0):
                    take = rr == r and cc == c
                    if not take:
                        dist = wp.max(wp.abs(rr - r), wp.abs(cc - c))
                        take = wp.abs(points[n, rr, cc][2] - z) <= fz * type(z)(dist)
                    if take:
                        su = su + du[n, rr, cc]
                        sv = sv + dv[n, rr, cc]
                        count += 1
    normals[n, r, c] = orient_and_normalize(wp.cross(su, sv), p, count > 0)


@wp.kernel
def covariance_normals_kernel(
    points: wp.array3d(dtype=Any),
    valid: wp.array3d(dtype=wp.uint8),
    half_window: int,
    factor: Any,
    row0: int,
    normals: wp.array3d(dtype=Any),
):
    """Smallest eigenvector of the covariance of the window's same-surface points; NaN unless those
    pixels span two image directions (the reference's normals_covariance says why).

    Offsets from the centre keep the sums small (as in the reference); the 3x3 eigenproblem is solved
    in float64 (wp.eig3, Jacobi). One thread per pixel, O(window^2) work.
    """
    n, r, c = wp.tid()
    r += row0
    p = points[n, r, c]
    zero = type(factor)(0.0)
    s1 = type(p)(zero, zero, zero)
    s2 = wp.outer(s1, s1)
    count = int(0)
    first_r = int(0)
    first_c = int(0)
    plane = bool(False)
    for dr in range(-half_window, half_window + 1):
        for dc in range(-half_window, half_window + 1):
            take = False
            if dr == 0 and dc == 0:
                take = valid[n, r, c] != wp.uint8(0)
            else:
                take = continuous(points, valid, n, r, c, dr, dc, factor)
            if take:
                d = points[n, r + dr, c + dc] - p
                count += 1
                s1 = s1 + d
                s2 = s2 + wp.outer(d, d)
                # The reference's off_line: a taken pixel off the image line through the centre and the first.
                if first_r * dc - first_c * dr != 0:
                    plane = True
                if first_r == 0 and first_c == 0:
                    first_r = dr
                    first_c = dc
    ok = valid[n, r, c] != wp.uint8(0) and plane
    if not ok:
        normals[n, r, c] = orient_and_normalize(s1, p, False)
        return
    cnt = type(factor)(count)
    mean = type(p)(s1[0] / cnt, s1[1] / cnt, s1[2] / cnt)
    cov = wp.mat33d()
    for i in range(3):
        for j in range(3):
            cov[i, j] = wp.float64(s2[i, j] / cnt - mean[i] * mean[j])
    q, ev = wp.eig3(cov)
    k = int(0)
    if ev[1] < ev[k]:
        k = 1
    if ev[2] < ev[k]:
        k = 2
    v = type(p)(type(factor)(q[0, k]), type(factor)(q[1, k]), type(factor)(q[2, k]))
    normals[n, r, c] = orient_and_normalize(v, p, True)


for _t, _v in ((wp.float32, wp.vec3f), (wp.float64, wp.vec3d)):
    _pts = wp.array3d(dtype=_v)
    _u8 = wp.array3d(dtype=wp.uint8)
    wp.overload(gradient_derivatives_kernel, [_pts, _u8, _t, int, _pts, _pts, _u8])
    wp.overload(gradient_normals_kernel, [_pts, _u8, _pts, _pts, _u8, int, _t, int, _pts])
    wp.overload(gradient_planes_kernel, [_pts, _u8, _t, int, wp.array4d(dtype=_t), _u8])
    wp.overload(gradient_normals_block_kernel, [_pts, _u8, wp.array4d(dtype=_t), _u8, int, _t, int, _pts])
    wp.overload(covariance_normals_kernel, [_pts, _u8, int, _t, int, _pts])


def normals_from_points(points, valid, method, window, depth_change_factor, normals=None, config=DEFAULT):
    """[N, H, W] vec3 points and uint8 validity -> [N, H, W] vec3 unit normals, NaN where invalid.

    `normals`, when given, is the output array (a JAX FFI buffer); else one is allocated.
    """
    scalar = wp.float64 if points.dtype == wp.vec3d else wp.float32
    factor = scalar(depth_change_factor)
    dev = points.device
    if normals is None:
        normals = wp.empty(points.shape, dtype=points.dtype, device=dev)
    # The native snippets step along a row by the element size: contiguous arrays only.
    contiguous = all(a.is_contiguous for a in (points, valid, normals))
    if method == "gradient" and window > 1 and contiguous and native_loops(dev, config):
        planes = wp.empty((points.shape[0], 7) + points.shape[1:], dtype=scalar, device=dev)
        ok_d = wp.empty(points.shape, dtype=wp.uint8, device=dev)
        blocks = (points.shape[0], points.shape[1], -(-points.shape[2] // NATIVE_BLOCK))
        launch_rows(gradient_planes_kernel, blocks, [points, valid, factor], [planes, ok_d], dev, config)
        launch_rows(gradient_normals_block_kernel, blocks, [points, valid, planes, ok_d, window // 2, factor],
                    [normals], dev, config)
    elif method == "gradient":
        du = wp.empty_like(points)
        dv = wp.empty_like(points)
        ok_d = wp.empty(points.shape, dtype=wp.uint8, device=dev)
        launch_rows(gradient_derivatives_kernel, points.shape, [points, valid, factor], [du, dv, ok_d], dev, config)
        launch_rows(gradient_normals_kernel, points.shape, [points, valid, du, dv, ok_d, window // 2, factor],
                    [normals], dev, config)
    else:
        launch_rows(covariance_normals_kernel, points.shape, [points, valid, window // 2, factor], [normals], dev,
                    config)
    return normals


def normals_from_depth(z, intrinsics, method, window, depth_change_factor, normals=None, config=DEFAULT):
    """[N, H, W] wp.array of metres -> [N, H, W] vec3 normals (NaN where none)."""
    points, valid = camera.depth_to_points(z, intrinsics)
    return normals_from_points(points, valid, method, window, depth_change_factor, normals, config)


def jax_stage_normals(z, intrinsics, method, window, depth_change_factor):
    """[N, H, W] metres -> [N, H, W, 3] normals by the JAX stage (finite placeholders where invalid).

    The Warp normals' backward pass: Warp computes the values, this function's VJP the gradient.
    """
    fn = jnormals.normals_gradient if method == "gradient" else jnormals.normals_covariance

    def single(d):
        m, ok = jcam.depth_to_metres(d)
        return fn(jcam.depth_to_points(m, ok, intrinsics), ok, window, depth_change_factor)[0]

    return jax.vmap(single)(z)


@functools.cache
def _normals_jax_fn(dtype, intrinsics, method, window, depth_change_factor, config):
    """JAX [N, H, W] metres -> [N, H, W, 3] normals, differentiable (backward by the JAX stage)."""
    scalar, vec = FLOATS[dtype]

    def estimate_normals_ffi(z: wp.array3d(dtype=scalar), normals: wp.array3d(dtype=vec)):
        normals_from_depth(z, intrinsics, method, window, depth_change_factor, normals, config)

    call = jax_callable(estimate_normals_ffi)
    vjp = stage_vjp(lambda z: jax_stage_normals(z, intrinsics, method, window, depth_change_factor))

    def backward(res, ct):
        z, ok = res
        # NaN outputs are constants (the JAX backend's where(ok, n, nan)): no gradient flows there.
        return (vjp(z, jnp.where(ok, ct, 0)),)

    return differentiable(lambda z: call(z, output_dims=z.shape)[0], backward,
                          lambda args, out: (args[0], jnp.isfinite(out[..., :1])))


def estimate_normals(depth, *, intrinsics, method, window, depth_change_factor, device=None, config=DEFAULT):
    """Surface normals of a depth image (see wrinkle_jax.estimate_normals; options already validated).

    Args:
      depth: [H, W] or [N, H, W] float metres or uint16 millimetres, NumPy or JAX.
      intrinsics: (fx, fy, cx, cy). method: "gradient" or "covariance". window: odd side.
      depth_change_factor: the depth-continuity threshold (fraction of depth per pixel).
      device: Warp device for NumPy inputs ("cpu" when None, "cuda:0", ...); JAX inputs run where
        they live.
      config: how the kernels run (_runtime.Config); no effect on the result.

    Returns:
      [..., H, W, 3] unit normals facing the camera, NaN where none can be estimated; NumPy for NumPy
      input, JAX for JAX input (differentiable: its backward pass is the JAX stage's).
    """
    intrinsics = tuple(float(v) for v in intrinsics)
    if is_jax(depth):
        check_jax_device(device)
        z = camera.depth_to_metres_jax(depth)
        single = z.ndim == 2
        fn = _normals_jax_fn(np.dtype(z.dtype), intrinsics, method, window, float(depth_change_factor), config)
        out = fn(z[None] if single else z)
        return out[0] if single else out
    dev = resolve_device(device)
    z = camera.depth_to_metres_np(depth)
    single = z.ndim == 2
    dt = float_dtype(z.dtype)
    zw = to_warp(z[None] if single else z, dt, dev)
    out = normals_from_depth(zw, intrinsics, method, window, float(depth_change_factor), config=config).numpy()
    return out[0] if single else out
