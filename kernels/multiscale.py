"""Multiscale stage, Warp: wrinkledness at several support sizes, and the normal pyramid.

Mirrors reference/multiscale.py. The normals are estimated once (normals.py); each pyramid level
is `downsample_kernel` (the mean of each 2 x 2 block's valid normals, renormalised; one thread per
coarse pixel), its angles come from angles.py, and every window on a level is one call of the
sliding-window entropy stage (entropy.py), whose cost per output pixel grows with the window side,
not its area. Coarser levels are read back at the output grid by `upsample_kernel`.
`combine_kernel` combines a stack (geometric mean, mean, max), one thread per pixel.

For JAX inputs every stage is a Warp call inside the JAX graph, so the stack is differentiable in
the depth: the entropy stage through its own backward kernel (entropy.py), the normals and angles
through theirs (the JAX stage's VJP, normals.py / angles.py), and the 2 x 2 averaging and the
combination through the JAX stage's VJP (jax_impl/multiscale.py): both are a few arithmetic
operations per pixel.
"""
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from wrinkle_jax._src.jax_impl import multiscale as jms
from wrinkle_jax._src.reference.multiscale import GEOMETRIC_ZERO

from . import angles as ang
from . import camera, entropy, normals
from ._runtime import (DEFAULT, FLOATS, check_jax_device, differentiable, float_dtype, is_jax, jax_callable,
                       resolve_device, stage_vjp, to_warp, wp)

wp.set_module_options({"enable_backward": False, "fuse_fp": False})

COMBINE = {"geometric": 0, "mean": 1, "max": 2}


@wp.kernel
def downsample_kernel(normals: wp.array3d(dtype=Any), ok: wp.array3d(dtype=wp.uint8), out: wp.array3d(dtype=Any),
                      ok_out: wp.array3d(dtype=wp.uint8)):
    """out[n, i, j] = normalised sum of the valid normals of block (2i..2i+1, 2j..2j+1) (pixels past an
    odd border are invalid), (0, 0, -1) and ok_out 0 where the block has none or they cancel."""
    n, i, j = wp.tid()
    h = ok.shape[1]
    w = ok.shape[2]
    p = normals[n, 0, 0]
    zero = type(p[0])(0.0)
    s = type(p)(zero, zero, zero)
    any_ok = bool(False)
    for k in range(4):  # the reference's order: (0, 0), (1, 0), (0, 1), (1, 1)
        r = 2 * i + k % 2
        c = 2 * j + k // 2
        if r < h and c < w:
            if ok[n, r, c] != wp.uint8(0):
                s = s + normals[n, r, c]
                any_ok = True
    norm = wp.sqrt((s[0] * s[0] + s[1] * s[1]) + s[2] * s[2])
    if any_ok and norm > zero:
        out[n, i, j] = type(p)(s[0] / norm, s[1] / norm, s[2] / norm)
        ok_out[n, i, j] = wp.uint8(1)
    else:
        out[n, i, j] = type(p)(zero, zero, type(p[0])(-1.0))
        ok_out[n, i, j] = wp.uint8(0)


@wp.kernel
def upsample_kernel(level_map: wp.array3d(dtype=Any), level: int, stride: int, out: wp.array3d(dtype=Any)):
    """out[n, i, j] = level_map[n, (i stride) >> level, (j stride) >> level]."""
    n, i, j = wp.tid()
    out[n, i, j] = level_map[n, (i * stride) >> level, (j * stride) >> level]


@wp.kernel
def combine_kernel(maps: wp.array4d(dtype=Any), bounds: wp.array(dtype=Any), weights: wp.array(dtype=Any),
                   method: int, zero_below: Any, out: wp.array3d(dtype=Any)):
    """One thread per pixel: each scale divided by its bound, then the weighted geometric mean (0 where
    any scale is at most zero_below), the weighted mean or the maximum (reference combine_scales)."""
    n, i, j = wp.tid()
    zero = type(zero_below)(0.0)
    acc = zero
    all_pos = bool(True)
    for s in range(maps.shape[1]):
        m = maps[n, s, i, j] / bounds[s]
        if method == 2:
            if s == 0 or m > acc:
                acc = m
        elif method == 1:
            acc = acc + weights[s] * m
        else:
            if m > zero_below:
                acc = acc + weights[s] * wp.log(m)
            else:
                all_pos = False
    if method == 0:
        if all_pos:
            acc = wp.exp(acc)
        else:
            acc = zero
    out[n, i, j] = acc


for _t, _v in ((wp.float32, wp.vec3f), (wp.float64, wp.vec3d)):
    _n3, _u8, _f3 = wp.array3d(dtype=_v), wp.array3d(dtype=wp.uint8), wp.array3d(dtype=_t)
    wp.overload(downsample_kernel, [_n3, _u8, _n3, _u8])
    wp.overload(upsample_kernel, [_f3, int, int, _f3])
    wp.overload(combine_kernel, [wp.array4d(dtype=_t), wp.array(dtype=_t), wp.array(dtype=_t), int, _t, _f3])


# ----------------------------------------------------------------------------------- host side


def downsample(n3, ok):
    """One pyramid level of [N, H, W] vec3 normals and uint8 validity."""
    n, h, w = ok.shape
    shape = (n, -(-h // 2), -(-w // 2))
    out = wp.empty(shape, dtype=n3.dtype, device=n3.device)
    ok_out = wp.empty(shape, dtype=wp.uint8, device=n3.device)
    wp.launch(downsample_kernel, dim=shape, inputs=[n3, ok], outputs=[out, ok_out], device=n3.device)
    return out, ok_out


def _entropy_opts(opts, window, stride):
    return dict(window=int(window), bins=opts["bins"], voting=opts["voting"], joint=opts["joint"], base=opts["base"],
                stride=int(stride), inclination_range=opts["inclination_range"], polar_cap=opts["polar_cap"])


def _multiscale_np(z, ok, normal_opts, plan, opts, dev, config):
    """[N, H, W] wp.arrays -> [N, S, H', W'] NumPy stack."""
    n3 = normals.normals_from_depth(z, *normal_opts, config=config)
    okw = wp.empty(ok.shape, dtype=wp.uint8, device=dev)
    wp.launch(_valid_normals_kernel, dim=ok.shape, inputs=[n3, ok], outputs=[okw], device=dev)
    stride = opts["stride"]
    n, h, w = ok.shape
    grid = (n, -(-h // stride), -(-w // stride))
    out = [None] * len(plan)
    ok_l = okw
    for level in range(max(lv for lv, _ in plan) + 1):
        if level > 0:
            n3, ok_l = downsample(n3, ok_l)
        idx = [i for i, (lv, _) in enumerate(plan) if lv == level]
        if not idx:
            continue
        inc, az = ang.angles_from_normals(n3.flatten())
        inc, az = inc.reshape(ok_l.shape), az.reshape(ok_l.shape)
        for i in idx:
            mp = entropy.entropy_map(inc, az, ok_l, **_entropy_opts(opts, plan[i][1], stride if level == 0 else 1))
            if level > 0:
                up = wp.empty(grid, dtype=mp.dtype, device=dev)
                wp.launch(upsample_kernel, dim=grid, inputs=[mp, level, stride], outputs=[up], device=dev)
                mp = up
            out[i] = mp.numpy()
    return np.stack(out, axis=1)


@wp.kernel
def _valid_normals_kernel(n3: wp.array3d(dtype=Any), ok: wp.array3d(dtype=wp.uint8), out: wp.array3d(dtype=wp.uint8)):
    """The pixels that vote: inside the mask and with a normal."""
    n, r, c = wp.tid()
    v = n3[n, r, c]
    out[n, r, c] = wp.uint8(1) if (ok[n, r, c] != wp.uint8(0) and wp.isfinite(v[0]) and wp.isfinite(v[1])
                                   and wp.isfinite(v[2])) else wp.uint8(0)


for _v in (wp.vec3f, wp.vec3d):
    wp.overload(_valid_normals_kernel, [wp.array3d(dtype=_v), wp.array3d(dtype=wp.uint8), wp.array3d(dtype=wp.uint8)])


@functools.cache
def _downsample_jax_fn(dtype):
    """custom_vjp (normals [N, H, W, 3] finite, ok uint8) -> (coarse normals, coarse ok); Warp forward,
    the JAX stage's VJP backward."""
    vec = FLOATS[dtype][1]
    n3, u8 = wp.array3d(dtype=vec), wp.array3d(dtype=wp.uint8)

    def downsample_ffi(normals: n3, ok: u8, out: n3, ok_out: u8):
        wp.launch(downsample_kernel, dim=out.shape, inputs=[normals, ok], outputs=[out, ok_out], device=out.device)

    call = jax_callable(downsample_ffi, num_outputs=2)
    vjp = stage_vjp(lambda v, ok: jax.vmap(jms.downsample_normals)(v, ok)[0])

    def forward(nrm, ok):
        n, h, w = ok.shape
        shape = (n, -(-h // 2), -(-w // 2))
        return tuple(call(nrm, ok, output_dims={"out": shape, "ok_out": shape}))

    def backward(res, ct):
        nrm, ok = res
        return vjp(nrm, ct[0], ok != 0), None

    return differentiable(forward, backward)


def _multiscale_jax(z, mask, normal_opts, plan, opts, config):
    n3 = normals.estimate_normals(z, intrinsics=normal_opts[0], method=normal_opts[1], window=normal_opts[2],
                                  depth_change_factor=normal_opts[3], config=config)
    ok = jnp.all(jnp.isfinite(n3), axis=-1) & mask
    # Finite placeholders where not ok (as the JAX stage): NaN would poison the averaging's gradient.
    n3 = jnp.where(ok[..., None], n3, jnp.array([0, 0, -1], n3.dtype))
    stride = opts["stride"]
    n, h, w = ok.shape
    rows = np.arange(0, h, stride)
    cols = np.arange(0, w, stride)
    out = [None] * len(plan)
    ok_l = ok.astype(jnp.uint8)
    for level in range(max(lv for lv, _ in plan) + 1):
        if level > 0:
            n3, ok_l = _downsample_jax_fn(np.dtype(n3.dtype))(n3, ok_l)
        idx = [i for i, (lv, _) in enumerate(plan) if lv == level]
        if not idx:
            continue
        inc, az = ang.normal_angles(n3)
        for i in idx:
            mp = entropy.angle_entropy(inc, az, valid=ok_l != 0,
                                       **_entropy_opts(opts, plan[i][1], stride if level == 0 else 1))
            out[i] = mp if level == 0 else mp[:, rows >> level][:, :, cols >> level]
    return jnp.stack(out, axis=1)


def multiscale_wrinkledness(depth, *, intrinsics, mask=None, normal_method, normal_window, depth_change_factor, plan,
                            bins, voting, joint, base, stride, inclination_range, polar_cap, device=None,
                            config=DEFAULT):
    """The multiscale stack (see wrinkle_jax.multiscale_wrinkledness; options validated, `plan` the
    (level, window) pairs of reference.multiscale.pyramid_plan; `config`: how the kernels run,
    _runtime.Config, no effect on the result).

    Returns:
      [S, H', W'] (or [N, S, H', W']) in the depth's float type (float32 for uint16); NumPy or JAX like
      the input; for JAX input differentiable in the depth (soft votes).
    """
    normal_opts = (tuple(float(v) for v in intrinsics), normal_method, int(normal_window), float(depth_change_factor))
    plan = tuple((int(lv), int(w)) for lv, w in plan)
    opts = dict(bins=(int(bins[0]), int(bins[1])), voting=voting, joint=bool(joint), base=float(base),
                stride=int(stride), inclination_range=(float(inclination_range[0]), float(inclination_range[1])),
                polar_cap=float(polar_cap))
    if is_jax(depth, mask):
        check_jax_device(device)
        z, single = camera.batch_jax(depth)
        m = jnp.ones(z.shape, bool) if mask is None else camera.mask_jax(mask, z.shape, single)
        out = _multiscale_jax(z, m, normal_opts, plan, opts, config)
        return out[0] if single else out
    dev = resolve_device(device)
    z, ok, single = camera.batch_np(depth, mask)
    dt = float_dtype(z.dtype)
    out = _multiscale_np(to_warp(z, dt, dev), to_warp(ok, np.uint8, dev), normal_opts, plan, opts, dev, config)
    return out[0] if single else out


def _combine_launch(maps, bounds, weights, method, out=None):
    scalar = maps.dtype
    dev = maps.device
    n, s, h, w = maps.shape
    if out is None:
        out = wp.empty((n, h, w), dtype=scalar, device=dev)
    wp.launch(combine_kernel, dim=(n, h, w),
              inputs=[maps, wp.array(np.asarray(bounds), dtype=scalar, device=dev),
                      wp.array(np.asarray(weights), dtype=scalar, device=dev), COMBINE[method], scalar(GEOMETRIC_ZERO)],
              outputs=[out], device=dev)
    return out


@functools.cache
def _combine_jax_fn(dtype, method, weights, bounds):
    """custom_vjp [N, S, H, W] -> [N, H, W]; Warp forward, the JAX stage's VJP backward."""
    scalar = FLOATS[dtype][0]
    f4, f3 = wp.array4d(dtype=scalar), wp.array3d(dtype=scalar)

    def combine_scales_ffi(maps: f4, out: f3):
        _combine_launch(maps, bounds, weights, method, out)

    call = jax_callable(combine_scales_ffi)
    vjp = stage_vjp(jax.vmap(lambda x: jms.combine_scales(x, method, weights, bounds)))

    def forward(maps):
        n, s, h, w = maps.shape
        return call(maps, output_dims=(n, h, w))[0]

    return differentiable(forward, lambda res, ct: (vjp(res[0], ct),))


def combine_scales(maps, *, method, weights, bounds, device=None):
    """[..., S, H, W] -> [..., H, W] (see wrinkle_jax.combine_scales; weights and bounds validated tuples)."""
    weights = tuple(float(x) for x in weights)
    bounds = tuple(float(x) for x in bounds)
    lead = tuple(maps.shape[:-3])
    s, h, w = maps.shape[-3:]
    if is_jax(maps):
        check_jax_device(device)
        m = jnp.asarray(maps)
        dt = float_dtype(m.dtype)
        out = _combine_jax_fn(dt, method, weights, bounds)(m.astype(dt).reshape((-1, s, h, w)))
        return out.reshape(lead + (h, w))
    dev = resolve_device(device)
    m = np.asarray(maps)
    dt = float_dtype(m.dtype)
    out = _combine_launch(to_warp(m.reshape((-1, s, h, w)), dt, dev), bounds, weights, method).numpy()
    return out.reshape(lead + (h, w))
