"""The wrinkledness pipeline on Warp: depth -> (camera) points -> (normals) -> (angles) -> (entropy).

Chains the stage kernels on one device without leaving it. For JAX inputs the map is differentiable
in the depth: the entropy stage has its own Warp backward (entropy.py), and the depth -> angles part
of the backward is the JAX stage's VJP (wrinkle_jax._src.jax_impl), evaluated at the same depth. The
forward values are all Warp's.
"""
import functools

import jax.numpy as jnp
import numpy as np

from wrinkle_jax._src.jax_impl import angles as jangles

from . import angles as ang
from . import camera, entropy, normals
from ._runtime import (DEFAULT, FLOATS, check_jax_device, differentiable, float_dtype, is_jax, jax_callable,
                       resolve_device, stage_vjp, to_warp, wp)


def angles_from_depth(z, intrinsics, method, window, depth_change_factor, inc=None, az=None, config=DEFAULT):
    """[N, H, W] wp.array of metres -> ([N, H, W], [N, H, W]) inclination, azimuth (NaN: no normal)."""
    n = normals.normals_from_depth(z, intrinsics, method, window, depth_change_factor, config=config)
    if inc is None:
        inc = wp.empty(z.shape, dtype=z.dtype, device=z.device)
        az = wp.empty(z.shape, dtype=z.dtype, device=z.device)
    ang.angles_from_normals(n.flatten(), inc.flatten(), az.flatten())
    return inc, az


@functools.cache
def _angles_jax_fn(dtype, normal_opts, config):
    """JAX [N, H, W] metres -> (inclination, azimuth); Warp forward, the JAX stages' VJP backward."""
    f3 = wp.array3d(dtype=FLOATS[dtype][0])

    def angles_from_depth_ffi(z: f3, inc: f3, az: f3):
        angles_from_depth(z, *normal_opts, inc=inc, az=az, config=config)

    call = jax_callable(angles_from_depth_ffi, num_outputs=2)
    vjp = stage_vjp(lambda z: jangles.normal_angles(normals.jax_stage_normals(z, *normal_opts)))

    def backward(res, ct):
        z, ok = res
        return (vjp(z, tuple(jnp.where(ok, c, 0) for c in ct)),)

    return differentiable(lambda z: tuple(call(z, output_dims=z.shape)), backward,
                          lambda args, out: (args[0], jnp.isfinite(out[0])))


def angles_from_depth_jax(z, normal_opts, config=DEFAULT):
    """JAX [N, H, W] metres -> (inclination, azimuth); Warp forward, JAX-stage backward."""
    return _angles_jax_fn(np.dtype(z.dtype), normal_opts, config)(z)


def wrinkledness(depth, *, intrinsics, mask=None, normal_method, normal_window, depth_change_factor, window, bins,
                 voting, joint, base, stride, inclination_range, polar_cap, device=None, config=DEFAULT):
    """Wrinkledness map of a depth image (see wrinkle_jax.wrinkledness; options already validated).

    Args:
      depth: [H, W] or [N, H, W] float metres or uint16 millimetres, NumPy or JAX.
      mask: optional [H, W] or [N, H, W] bool; pixels outside cast no vote.
      device: Warp device for NumPy inputs ("cpu" if None); JAX inputs run where they live.
      config: how the kernels run (_runtime.Config); no effect on the result.
      The other options: see kernels.estimate_normals and kernels.angle_entropy.

    Returns:
      [..., ceil(H / stride), ceil(W / stride)] entropy map in the depth's float type (float32 for
      uint16); for JAX input differentiable in the depth (through soft votes).
    """
    normal_opts = (tuple(float(v) for v in intrinsics), normal_method, int(normal_window),
                   float(depth_change_factor))
    opts = dict(window=int(window), bins=(int(bins[0]), int(bins[1])), voting=voting, joint=bool(joint),
                base=float(base), stride=int(stride),
                inclination_range=(float(inclination_range[0]), float(inclination_range[1])),
                polar_cap=float(polar_cap))
    if is_jax(depth, mask):
        check_jax_device(device)
        z, single = camera.batch_jax(depth)
        inc, az = angles_from_depth_jax(z, normal_opts, config)
        ok = jnp.isfinite(inc) & jnp.isfinite(az)
        if mask is not None:
            ok = ok & camera.mask_jax(mask, ok.shape, single)
        out = entropy._entropy_jax_fn(z.dtype, opts)(inc, az, ok.astype(jnp.uint8))
        return out[0] if single else out
    dev = resolve_device(device)
    z, ok, single = camera.batch_np(depth, mask)
    dt = float_dtype(z.dtype)
    inc, az = angles_from_depth(to_warp(z, dt, dev), *normal_opts, config=config)
    out = entropy.entropy_map(inc, az, to_warp(ok, np.uint8, dev), **opts).numpy()
    return out[0] if single else out
