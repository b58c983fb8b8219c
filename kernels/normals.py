"""Normals stage, Warp: organized point cloud -> unit normals facing the camera.

Mirrors reference/normals.py (same methods, names and border policy; see there for the maths):
  gradient   - `gradient_derivatives_kernel` (central differences and their validity), then
               `gradient_normals_kernel` (window average over same-surface neighbours, cross product);
  covariance - `covariance_normals_kernel` (window covariance, smallest eigenvector via wp.eig3).
One thread per pixel; work per pixel O(window^2); on CPU the rows run in bands on several cores
(_runtime.launch_rows, _runtime.Config.cpu_threads). Sums run in the reference's order (rows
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
                       launch_rows, native_loops, resolve_device, stage_vjp, to_warp, wp)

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


# The window sum of gradient_normals_kernel as a C++ snippet (wp.func_native) on raw pointers: the
# same float operations in the same order, so the normals are bit-identical (tests/test_normals.py
# checks it). On the CPU most of that kernel's time is Warp's indexing of 3-D arrays (a negative-index
# wrap and three stride multiplies per access, four arrays a neighbour), which the snippet skips; it
# runs where _runtime.Config.native_loops says (default: the CPU). Returns cross(sum du, sum dv), the
# zero vector when no neighbour is taken (which orient_and_normalize turns into NaN, as for count 0).
_GRADIENT_SUM_NATIVE = """
typedef decltype(fz) S;
typedef wp::vec_t<3, S> V;
V su(S(0.0)), sv(S(0.0));
const int height = ok_d.shape[1], width = ok_d.shape[2];
const int r0 = r - half_window > 0 ? r - half_window : 0;
const int r1 = r + half_window + 1 < height ? r + half_window + 1 : height;
const int c0 = c - half_window > 0 ? c - half_window : 0;
const int c1 = c + half_window + 1 < width ? c + half_window + 1 : width;
for (int rr = r0; rr < r1; ++rr) {
    const char* prow = (const char*)points.data + n * points.strides[0] + rr * points.strides[1];
    const char* urow = (const char*)du.data + n * du.strides[0] + rr * du.strides[1];
    const char* vrow = (const char*)dv.data + n * dv.strides[0] + rr * dv.strides[1];
    const char* orow = (const char*)ok_d.data + n * ok_d.strides[0] + rr * ok_d.strides[1];
    const int adr = rr - r < 0 ? r - rr : rr - r;
    for (int cc = c0; cc < c1; ++cc) {
        if (*(const wp::uint8*)(orow + cc * ok_d.strides[2]) != 0) {
            bool take = rr == r && cc == c;
            if (!take) {
                const int adc = cc - c < 0 ? c - cc : cc - c;
                const int dist = adr > adc ? adr : adc;
                take = wp::abs((*(const V*)(prow + cc * points.strides[2]))[2] - z) <= fz * S(dist);
            }
            if (take) {
                su = su + *(const V*)(urow + cc * du.strides[2]);
                sv = sv + *(const V*)(vrow + cc * dv.strides[2]);
            }
        }
    }
}
return wp::cross(su, sv);
"""


@wp.func_native(_GRADIENT_SUM_NATIVE)
def gradient_sum_native(points: wp.array3d(dtype=wp.vec3f), du: wp.array3d(dtype=wp.vec3f),
                        dv: wp.array3d(dtype=wp.vec3f), ok_d: wp.array3d(dtype=wp.uint8), n: int, r: int, c: int,
                        half_window: int, fz: wp.float32, z: wp.float32) -> wp.vec3f: ...


@wp.func_native(_GRADIENT_SUM_NATIVE)
def gradient_sum_native(points: wp.array3d(dtype=wp.vec3d), du: wp.array3d(dtype=wp.vec3d),  # noqa: F811
                        dv: wp.array3d(dtype=wp.vec3d), ok_d: wp.array3d(dtype=wp.uint8), n: int, r: int, c: int,
                        half_window: int, fz: wp.float64, z: wp.float64) -> wp.vec3d: ...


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
    native: int,
    row0: int,
    normals: wp.array3d(dtype=Any),
):
    """Sum du, dv over the (2 half_window + 1)^2 neighbours that have differences and lie on the
    centre's surface, cross them, orient and normalise. half_window 0 = plain central differences.
    One thread per pixel, O(window^2) work; native != 0: the sum by gradient_sum_native.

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
    if valid[n, r, c] != wp.uint8(0) and native != 0:
        z = p[2]
        normals[n, r, c] = orient_and_normalize(gradient_sum_native(points, du, dv, ok_d, n, r, c, half_window,
                                                                    factor * z, z), p, True)
        return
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
    wp.overload(gradient_normals_kernel, [_pts, _u8, _pts, _pts, _u8, int, _t, int, int, _pts])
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
    if method == "gradient":
        du = wp.empty_like(points)
        dv = wp.empty_like(points)
        ok_d = wp.empty(points.shape, dtype=wp.uint8, device=dev)
        launch_rows(gradient_derivatives_kernel, points.shape, [points, valid, factor], [du, dv, ok_d], dev, config)
        launch_rows(gradient_normals_kernel, points.shape,
                    [points, valid, du, dv, ok_d, window // 2, factor, native_loops(dev, config)], [normals], dev,
                    config)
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
