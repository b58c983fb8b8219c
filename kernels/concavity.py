"""Concavity stage, Warp: depth -> smoothed surface -> signed mean curvature -> weights.

Mirrors reference/concavity.py (see there for the maths): the Gaussian-weighted local linear fit of
the valid depth (nine moments, each a separable correlation: `moments_rows_kernel` along the rows,
`smooth_depth_kernel` along the columns and the 3 x 3 solve), then `mean_curvature_kernel` from the
fundamental forms of the back-projected grid, and `weight_kernel` for 1 / (1 + exp(H / scale)).
One thread per pixel; each correlation sums its taps in the reference's order, in the depth's float
type. Where _runtime.Config.native_loops says (default: the CPU) the three per-pixel passes run as C++
loops over a row's block of columns instead (`*_native_kernel`), bit-identical. The depths are taken relative to their mean over the valid pixels first (`valid_sum_kernel`,
a float64 sum: it only shifts what the fit sees, and cancels in its result).

Gradients (JAX inputs) are the JAX stage's VJP (jax_impl/concavity.py) at the same depth, as the
Warp normals do: the curvature is a smooth function of the depth with no histogram in it.
"""
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from wrinkle_jax._src.jax_impl import camera as jcam
from wrinkle_jax._src.jax_impl import concavity as jconc
from wrinkle_jax._src.reference.concavity import gaussian_kernel

from . import camera
from ._runtime import (DEFAULT, FLOATS, check_jax_device, differentiable, float_dtype, is_jax, jax_callable, launch_rows,
                       native_loops, native_source, resolve_device, stage_vjp, to_warp, wp)

wp.set_module_options({"enable_backward": False, "fuse_fp": False})


@wp.kernel
def valid_sum_kernel(z: wp.array3d(dtype=Any), valid: wp.array3d(dtype=wp.uint8), sums: wp.array2d(dtype=wp.float64)):
    """sums[n] += (z, 1) over the valid pixels of image n."""
    n, r, c = wp.tid()
    if valid[n, r, c] != wp.uint8(0):
        wp.atomic_add(sums, n, 0, wp.float64(z[n, r, c]))
        wp.atomic_add(sums, n, 1, wp.float64(1.0))


@wp.func
def tap_row(img: wp.array3d(dtype=Any), n: int, r: int, c: int):
    """img[n, r, c], 0 outside the image (the reference's shift fill)."""
    if r < 0 or r >= img.shape[1] or c < 0 or c >= img.shape[2]:
        return img.dtype(0.0)
    return img[n, r, c]


@wp.kernel
def moments_rows_kernel(z: wp.array3d(dtype=Any), valid: wp.array3d(dtype=wp.uint8), sums: wp.array2d(dtype=wp.float64),
                        k0: wp.array(dtype=Any), k1: wp.array(dtype=Any), k2: wp.array(dtype=Any),
                        vw: wp.array3d(dtype=Any), vz: wp.array3d(dtype=Any),
                        a0: wp.array3d(dtype=Any), a1: wp.array3d(dtype=Any), a2: wp.array3d(dtype=Any),
                        b0: wp.array3d(dtype=Any), b1: wp.array3d(dtype=Any), row0: int):
    """Correlations along the rows (axis 0) of the weights vw (taps k0, k1, k2) and of the centred
    depths vz (taps k0, k1). vw and vz must be filled first (`centre_kernel`). Rows from row0."""
    n, r, c = wp.tid()
    r = r + row0
    rad = k0.shape[0] // 2
    zero = z.dtype(0.0)
    s0 = zero
    s1 = zero
    s2 = zero
    t0 = zero
    t1 = zero
    for t in range(-rad, rad + 1):
        v = tap_row(vw, n, r + t, c)
        u = tap_row(vz, n, r + t, c)
        s0 = s0 + k0[t + rad] * v
        s1 = s1 + k1[t + rad] * v
        s2 = s2 + k2[t + rad] * v
        t0 = t0 + k0[t + rad] * u
        t1 = t1 + k1[t + rad] * u
    a0[n, r, c] = s0
    a1[n, r, c] = s1
    a2[n, r, c] = s2
    b0[n, r, c] = t0
    b1[n, r, c] = t1


# The two correlation passes as C++ snippets (wp.func_native) for the CPU: one thread per row and
# block of NATIVE_BLOCK columns, each tap's products added to the block's accumulators column by column,
# so every pixel's sum runs over its taps in the same order with the same float operations as the
# Warp-language kernels above (bit-identical: tests/test_concavity.py checks it) while the compiler
# vectorizes across the block's columns. A tap outside the image is skipped where those kernels add
# its 0: a sum that starts at +0 never becomes -0, and x + 0 is x. The arrays are the contiguous
# scratch arrays of curvature_map.
NATIVE_BLOCK = 64

_MOMENTS_ROWS_NATIVE = native_source("concavity_moments_rows.h")

_SMOOTH_COLS_NATIVE = native_source("concavity_smooth_cols.h")

for _t in (wp.float32, wp.float64):
    _f3, _k = wp.array3d(dtype=_t), wp.array(dtype=_t)

    @wp.func_native(_MOMENTS_ROWS_NATIVE)
    def moments_rows_native(vw: _f3, vz: _f3, k0: _k, k1: _k, k2: _k, a0: _f3, a1: _f3, a2: _f3, b0: _f3, b1: _f3,
                            n: int, r: int, blk: int, zero: _t): ...

    @wp.func_native(_SMOOTH_COLS_NATIVE)
    def smooth_cols_native(a0: _f3, a1: _f3, a2: _f3, b0: _f3, b1: _f3, k0: _k, k1: _k, k2: _k, min_weight: _t,
                           det_min: _t, zc: _t, zs: _f3, ok: wp.array3d(dtype=wp.uint8), n: int, r: int, blk: int): ...


@wp.kernel
def moments_rows_native_kernel(vw: wp.array3d(dtype=Any), vz: wp.array3d(dtype=Any), k0: wp.array(dtype=Any),
                               k1: wp.array(dtype=Any), k2: wp.array(dtype=Any), a0: wp.array3d(dtype=Any),
                               a1: wp.array3d(dtype=Any), a2: wp.array3d(dtype=Any), b0: wp.array3d(dtype=Any),
                               b1: wp.array3d(dtype=Any), row0: int):
    """`moments_rows_kernel` by moments_rows_native: one thread per row and block of columns."""
    n, r, blk = wp.tid()
    moments_rows_native(vw, vz, k0, k1, k2, a0, a1, a2, b0, b1, n, r + row0, blk, vw.dtype(0.0))


@wp.kernel
def smooth_depth_native_kernel(a0: wp.array3d(dtype=Any), a1: wp.array3d(dtype=Any), a2: wp.array3d(dtype=Any),
                               b0: wp.array3d(dtype=Any), b1: wp.array3d(dtype=Any),
                               sums: wp.array2d(dtype=wp.float64), k0: wp.array(dtype=Any), k1: wp.array(dtype=Any),
                               k2: wp.array(dtype=Any), min_weight: Any, det_min: Any, zs: wp.array3d(dtype=Any),
                               ok: wp.array3d(dtype=wp.uint8), row0: int):
    """`smooth_depth_kernel` by smooth_cols_native: one thread per row and block of columns."""
    n, r, blk = wp.tid()
    zc = type(min_weight)(sums[n, 0] / wp.max(sums[n, 1], wp.float64(1.0)))
    smooth_cols_native(a0, a1, a2, b0, b1, k0, k1, k2, min_weight, det_min, zc, zs, ok, n, r + row0, blk)


@wp.kernel
def centre_kernel(z: wp.array3d(dtype=Any), valid: wp.array3d(dtype=wp.uint8), sums: wp.array2d(dtype=wp.float64),
                  vw: wp.array3d(dtype=Any), vz: wp.array3d(dtype=Any)):
    """vw = valid as 0 / 1, vz = z - mean(valid z) where valid, else 0."""
    n, r, c = wp.tid()
    zc = z.dtype(sums[n, 0] / wp.max(sums[n, 1], wp.float64(1.0)))
    if valid[n, r, c] != wp.uint8(0):
        vw[n, r, c] = z.dtype(1.0)
        vz[n, r, c] = z[n, r, c] - zc
    else:
        vw[n, r, c] = z.dtype(0.0)
        vz[n, r, c] = z.dtype(0.0)


@wp.kernel
def smooth_depth_kernel(a0: wp.array3d(dtype=Any), a1: wp.array3d(dtype=Any), a2: wp.array3d(dtype=Any),
                        b0: wp.array3d(dtype=Any), b1: wp.array3d(dtype=Any), sums: wp.array2d(dtype=wp.float64),
                        k0: wp.array(dtype=Any), k1: wp.array(dtype=Any), k2: wp.array(dtype=Any), min_weight: Any,
                        det_min: Any, zs: wp.array3d(dtype=Any), ok: wp.array3d(dtype=wp.uint8), row0: int):
    """Correlations along the columns, then the intercept of the local linear fit by Cramer's rule."""
    n, r, c = wp.tid()
    r = r + row0
    rad = k0.shape[0] // 2
    zero = type(min_weight)(0.0)
    s00 = zero
    s10 = zero
    s01 = zero
    s20 = zero
    s02 = zero
    s11 = zero
    z00 = zero
    z10 = zero
    z01 = zero
    for t in range(-rad, rad + 1):
        p0 = tap_row(a0, n, r, c + t)
        p1 = tap_row(a1, n, r, c + t)
        p2 = tap_row(a2, n, r, c + t)
        q0 = tap_row(b0, n, r, c + t)
        q1 = tap_row(b1, n, r, c + t)
        w0 = k0[t + rad]
        w1 = k1[t + rad]
        w2 = k2[t + rad]
        s00 = s00 + w0 * p0
        s10 = s10 + w1 * p0
        s01 = s01 + w0 * p1
        s20 = s20 + w2 * p0
        s02 = s02 + w0 * p2
        s11 = s11 + w1 * p1
        z00 = z00 + w0 * q0
        z10 = z10 + w1 * q0
        z01 = z01 + w0 * q1
    det = s00 * (s20 * s02 - s11 * s11) - s10 * (s10 * s02 - s11 * s01) + s01 * (s10 * s11 - s20 * s01)
    det_a = z00 * (s20 * s02 - s11 * s11) - s10 * (z10 * s02 - s11 * z01) + s01 * (z10 * s11 - s20 * z01)
    good = s00 >= min_weight and det > det_min
    zc = type(min_weight)(sums[n, 0] / wp.max(sums[n, 1], wp.float64(1.0)))
    if good:
        zs[n, r, c] = det_a / det + zc
        ok[n, r, c] = wp.uint8(1)
    else:
        zs[n, r, c] = zero
        ok[n, r, c] = wp.uint8(0)


@wp.func
def grid_point(zs: wp.array3d(dtype=Any), ok: wp.array3d(dtype=wp.uint8), n: int, r: int, c: int, fx: Any, fy: Any,
               cx: Any, cy: Any):
    """The back-projected point of (r, c) as reference camera.depth_to_points; 0 where not ok or outside."""
    zero = type(fx)(0.0)
    if r < 0 or r >= zs.shape[1] or c < 0 or c >= zs.shape[2]:
        return wp.vector(zero, zero, zero)
    if ok[n, r, c] == wp.uint8(0):
        return wp.vector(zero, zero, zero)
    d = zs[n, r, c]
    return wp.vector((type(fx)(c) - cx) / fx * d, (type(fx)(r) - cy) / fy * d, d)


@wp.func
def ok_at(ok: wp.array3d(dtype=wp.uint8), n: int, r: int, c: int):
    if r < 0 or r >= ok.shape[1] or c < 0 or c >= ok.shape[2]:
        return False
    return ok[n, r, c] != wp.uint8(0)


@wp.kernel
def mean_curvature_kernel(zs: wp.array3d(dtype=Any), ok: wp.array3d(dtype=wp.uint8), fx: Any, fy: Any, cx: Any,
                          cy: Any, nan_undefined: int, out: wp.array3d(dtype=Any), row0: int):
    """Signed mean curvature (concave > 0 seen from the camera) of the point grid, as reference
    mean_curvature; undefined pixels get NaN (nan_undefined 1) or 0."""
    n, r, c = wp.tid()
    r = r + row0
    p = grid_point(zs, ok, n, r, c, fx, fy, cx, cy)
    e_ = grid_point(zs, ok, n, r, c + 1, fx, fy, cx, cy)
    w_ = grid_point(zs, ok, n, r, c - 1, fx, fy, cx, cy)
    s_ = grid_point(zs, ok, n, r + 1, c, fx, fy, cx, cy)
    n_ = grid_point(zs, ok, n, r - 1, c, fx, fy, cx, cy)
    se = grid_point(zs, ok, n, r + 1, c + 1, fx, fy, cx, cy)
    sw = grid_point(zs, ok, n, r + 1, c - 1, fx, fy, cx, cy)
    ne = grid_point(zs, ok, n, r - 1, c + 1, fx, fy, cx, cy)
    nw = grid_point(zs, ok, n, r - 1, c - 1, fx, fy, cx, cy)
    half = type(fx)(0.5)
    two = type(fx)(2.0)
    quarter = type(fx)(0.25)
    zero = type(fx)(0.0)
    pu = (e_ - w_) * half
    pv = (s_ - n_) * half
    puu = e_ - p * two + w_
    pvv = s_ - p * two + n_
    puv = (se - sw - ne + nw) * quarter
    nv = wp.cross(pu, pv)
    nn = wp.sqrt((nv[0] * nv[0] + nv[1] * nv[1]) + nv[2] * nv[2])
    if nn > zero:
        nv = wp.vector(nv[0] / nn, nv[1] / nn, nv[2] / nn)
    if (nv[0] * p[0] + nv[1] * p[1]) + nv[2] * p[2] > zero:
        nv = -nv
    e = (pu[0] * pu[0] + pu[1] * pu[1]) + pu[2] * pu[2]
    f = (pu[0] * pv[0] + pu[1] * pv[1]) + pu[2] * pv[2]
    g = (pv[0] * pv[0] + pv[1] * pv[1]) + pv[2] * pv[2]
    l_ = (puu[0] * nv[0] + puu[1] * nv[1]) + puu[2] * nv[2]
    m = (puv[0] * nv[0] + puv[1] * nv[1]) + puv[2] * nv[2]
    nn2 = (pvv[0] * nv[0] + pvv[1] * nv[1]) + pvv[2] * nv[2]
    det = e * g - f * f
    defined = nn > zero and det > zero
    for dr in range(-1, 2):
        for dc in range(-1, 2):
            if not ok_at(ok, n, r + dr, c + dc):
                defined = False
    if defined:
        out[n, r, c] = (e * nn2 - two * f * m + g * l_) / (two * det)
    elif nan_undefined != 0:
        out[n, r, c] = type(fx)(wp.nan)
    else:
        out[n, r, c] = zero


# mean_curvature_kernel for a row's block of NATIVE_BLOCK columns as a C++ snippet: the grid points
# of the three rows around it staged first (0 outside the image or where not ok; read at indices
# clamped into the image, so no load is conditional), then the same float operations per pixel in the
# same order, every branch a select, so that the compiler vectorizes across the block (bit-identical:
# tests/test_concavity.py).
_CURVATURE_NATIVE = native_source("concavity_curvature.h")

for _t in (wp.float32, wp.float64):
    @wp.func_native(_CURVATURE_NATIVE)
    def curvature_native(zs: wp.array3d(dtype=_t), ok: wp.array3d(dtype=wp.uint8), fx: _t, fy: _t, cx: _t, cy: _t,
                         nan_undefined: int, out: wp.array3d(dtype=_t), n: int, r: int, blk: int): ...


@wp.kernel
def mean_curvature_native_kernel(zs: wp.array3d(dtype=Any), ok: wp.array3d(dtype=wp.uint8), fx: Any, fy: Any,
                                 cx: Any, cy: Any, nan_undefined: int, out: wp.array3d(dtype=Any), row0: int):
    """`mean_curvature_kernel` by curvature_native: one thread per row and block of columns."""
    n, r, blk = wp.tid()
    curvature_native(zs, ok, fx, fy, cx, cy, nan_undefined, out, n, r + row0, blk)


@wp.kernel
def weight_kernel(curvature: wp.array(dtype=Any), scale: Any, out: wp.array(dtype=Any)):
    """0.5 (1 - tanh(H / (2 scale))): 1 / (1 + exp(H / scale)); NaN (undefined) counts as flat."""
    i = wp.tid()
    h = curvature[i]
    if not wp.isfinite(h):
        h = type(scale)(0.0)
    out[i] = type(scale)(0.5) * (type(scale)(1.0) - wp.tanh(h / (type(scale)(2.0) * scale)))


for _t in (wp.float32, wp.float64):
    _f3, _u8, _k = wp.array3d(dtype=_t), wp.array3d(dtype=wp.uint8), wp.array(dtype=_t)
    _s = wp.array2d(dtype=wp.float64)
    wp.overload(valid_sum_kernel, [_f3, _u8, _s])
    wp.overload(centre_kernel, [_f3, _u8, _s, _f3, _f3])
    wp.overload(moments_rows_kernel, [_f3, _u8, _s, _k, _k, _k, _f3, _f3, _f3, _f3, _f3, _f3, _f3, int])
    wp.overload(smooth_depth_kernel, [_f3, _f3, _f3, _f3, _f3, _s, _k, _k, _k, _t, _t, _f3, _u8, int])
    wp.overload(moments_rows_native_kernel, [_f3, _f3, _k, _k, _k, _f3, _f3, _f3, _f3, _f3, int])
    wp.overload(smooth_depth_native_kernel, [_f3, _f3, _f3, _f3, _f3, _s, _k, _k, _k, _t, _t, _f3, _u8, int])
    wp.overload(mean_curvature_kernel, [_f3, _u8, _t, _t, _t, _t, int, _f3, int])
    wp.overload(mean_curvature_native_kernel, [_f3, _u8, _t, _t, _t, _t, int, _f3, int])
    wp.overload(weight_kernel, [_k, _t, _k])


# ----------------------------------------------------------------------------------- host side


def _taps(sigma, dtype):
    k0 = gaussian_kernel(sigma, dtype)
    t = np.arange(len(k0), dtype=dtype) - len(k0) // 2
    return k0, t * k0, t * t * k0  # as reference smooth_depth forms them


def curvature_map(z, valid, intrinsics, sigma, nan_undefined=True, out=None, min_weight=0.5, config=DEFAULT):
    """[N, H, W] wp.arrays (depth in metres, uint8 validity) -> [N, H, W] mean curvature (1/m); config: how
    the kernels run (_runtime.Config: CPU threads, native loops), no effect on the result."""
    dev = z.device
    scalar = z.dtype
    dt = np.float64 if scalar == wp.float64 else np.float32
    k0, k1, k2 = (wp.array(k, dtype=scalar, device=dev) for k in _taps(sigma, dt))
    n = z.shape[0]
    sums = wp.zeros((n, 2), dtype=wp.float64, device=dev)
    wp.launch(valid_sum_kernel, dim=z.shape, inputs=[z, valid], outputs=[sums], device=dev)
    vw, vz, a0, a1, a2, b0, b1, zs = (wp.empty(z.shape, dtype=scalar, device=dev) for _ in range(8))
    ok = wp.empty(z.shape, dtype=wp.uint8, device=dev)
    wp.launch(centre_kernel, dim=z.shape, inputs=[z, valid, sums], outputs=[vw, vz], device=dev)
    # The three per-pixel passes in row bands, at once on CPU threads (one launch elsewhere); the
    # outputs are passed as inputs because launch_rows appends the row offset after the inputs.
    fit = [scalar(min_weight), scalar(1e-3 * sigma**4), zs, ok]
    blocks = (z.shape[0], z.shape[1], -(-z.shape[2] // NATIVE_BLOCK))  # the native kernels' threads
    if native_loops(dev, config):
        launch_rows(moments_rows_native_kernel, blocks, [vw, vz, k0, k1, k2, a0, a1, a2, b0, b1], [], dev, config)
        launch_rows(smooth_depth_native_kernel, blocks, [a0, a1, a2, b0, b1, sums, k0, k1, k2, *fit], [], dev, config)
    else:
        launch_rows(moments_rows_kernel, z.shape, [z, valid, sums, k0, k1, k2, vw, vz, a0, a1, a2, b0, b1], [], dev,
                    config)
        launch_rows(smooth_depth_kernel, z.shape, [a0, a1, a2, b0, b1, sums, k0, k1, k2, *fit], [], dev, config)
    if out is None:
        out = wp.empty(z.shape, dtype=scalar, device=dev)
    fx, fy, cx, cy = (scalar(v) for v in intrinsics)
    curvature_inputs = [zs, ok, fx, fy, cx, cy, int(bool(nan_undefined)), out]
    if native_loops(dev, config) and out.is_contiguous:  # the snippet steps along a row by the element size
        launch_rows(mean_curvature_native_kernel, blocks, curvature_inputs, [], dev, config)
    else:
        launch_rows(mean_curvature_kernel, z.shape, curvature_inputs, [], dev, config)
    return out


def weights(curvature, scale, out=None):
    """Flat [M] wp.array of curvatures -> [M] concavity weights in (0, 1)."""
    if out is None:
        out = wp.empty(curvature.shape, dtype=curvature.dtype, device=curvature.device)
    wp.launch(weight_kernel, dim=curvature.shape, inputs=[curvature, curvature.dtype(scale)], outputs=[out],
              device=curvature.device)
    return out


def jax_stage_curvature(z, valid, intrinsics, sigma):
    """[N, H, W] metres and bool validity -> (curvature with 0 where undefined, defined), by the JAX stage."""
    def single(d, v):
        zs, ok = jconc.smooth_depth(d, v, sigma)
        return jconc.mean_curvature(jcam.depth_to_points(zs, ok, intrinsics), ok)

    return jax.vmap(single)(z, valid)


@functools.cache
def _curvature_jax_fn(dtype, intrinsics, sigma):
    """custom_vjp (z [N, H, W] metres, 0 where invalid; valid uint8) -> curvature (NaN undefined)."""
    f3, u8 = wp.array3d(dtype=FLOATS[dtype][0]), wp.array3d(dtype=wp.uint8)

    def concavity_ffi(z: f3, valid: u8, out: f3):
        curvature_map(z, valid, intrinsics, sigma, out=out)

    call = jax_callable(concavity_ffi)
    vjp = stage_vjp(lambda z, valid: jax_stage_curvature(z, valid, intrinsics, sigma)[0])

    def backward(res, ct):
        z, valid, defined = res
        return vjp(z, jnp.where(defined, ct, 0), valid != 0), None

    return differentiable(lambda z, valid: call(z, valid, output_dims=z.shape)[0], backward,
                          lambda args, out: args + (jnp.isfinite(out),))


def _metres_and_validity(depth, mask, xp):
    """(z [N, H, W] in metres, 0 where invalid; valid & mask) for NumPy or JAX input."""
    if xp is np:
        z = camera.depth_to_metres_np(depth)
    else:
        z = camera.depth_to_metres_jax(xp.asarray(depth))
    single = z.ndim == 2
    if single:
        z = z[None]
    valid = xp.isfinite(z) & (z > 0)
    if mask is not None:
        m = xp.asarray(mask).astype(bool)
        valid = valid & xp.broadcast_to(m[None] if (single and m.ndim == 2) else m, valid.shape)
    return xp.where(valid, z, 0).astype(z.dtype), valid, single


def concavity(depth, *, intrinsics, mask=None, sigma, device=None):
    """Signed mean curvature of the smoothed depth (see wrinkle_jax.concavity; options validated).

    Returns:
      [..., H, W] 1/m, NaN where undefined, in the depth's float type (float32 for uint16); NumPy or JAX
      like the input; for JAX input differentiable in the depth (the JAX stage's VJP).
    """
    intrinsics = tuple(float(v) for v in intrinsics)
    sigma = float(sigma)
    if is_jax(depth, mask):
        check_jax_device(device)
        z, valid, single = _metres_and_validity(depth, mask, jnp)
        out = _curvature_jax_fn(np.dtype(z.dtype), intrinsics, sigma)(z, valid.astype(jnp.uint8))
        return out[0] if single else out
    dev = resolve_device(device)
    z, valid, single = _metres_and_validity(depth, mask, np)
    dt = float_dtype(z.dtype)
    out = curvature_map(to_warp(z, dt, dev), to_warp(valid, np.uint8, dev), intrinsics, sigma).numpy()
    return out[0] if single else out


@functools.cache
def _weight_jax_fn(dtype, scale):
    """custom_vjp [M] curvatures -> weights; Warp forward, the JAX stage's VJP backward."""
    f1 = wp.array(dtype=FLOATS[dtype][0])

    def concavity_weight_ffi(curvature: f1, out: f1):
        weights(curvature, scale, out)

    call = jax_callable(concavity_weight_ffi)
    vjp = stage_vjp(lambda x: jconc.concavity_weight(jnp.where(jnp.isfinite(x), x, 0), scale))
    return differentiable(lambda c: call(c, output_dims=c.shape)[0], lambda res, ct: (vjp(res[0], ct),))


def concavity_weight(curvature, *, scale, device=None):
    """1 / (1 + exp(H / scale)) of a curvature map (NaN counts as flat): the same shape and float type."""
    scale = float(scale)
    if is_jax(curvature):
        check_jax_device(device)
        c = jnp.asarray(curvature)
        dt = float_dtype(c.dtype)
        return _weight_jax_fn(dt, scale)(c.astype(dt).reshape(-1)).reshape(c.shape)
    dev = resolve_device(device)
    c = np.asarray(curvature)
    dt = float_dtype(c.dtype)
    return weights(to_warp(c.reshape(-1), dt, dev), scale).numpy().reshape(c.shape)
