"""Camera stage, Warp: depth image -> metres and validity -> organized point cloud.

Mirrors reference/camera.py: one thread per pixel, the same arithmetic in the same order (so float32
points match the reference bit for bit on CPU: no FMA contraction, see `fuse_fp`).
"""
from typing import Any

import jax.numpy as jnp
import numpy as np

from ._runtime import wp

# Our own backward passes (entropy.py) replace Warp's autodiff; IEEE arithmetic without FMA
# contraction keeps bin decisions identical to NumPy's.
wp.set_module_options({"enable_backward": False, "fuse_fp": False})


@wp.kernel
def depth_to_points_kernel(
    z: wp.array3d(dtype=Any),
    fx: Any,
    fy: Any,
    cx: Any,
    cy: Any,
    points: wp.array3d(dtype=Any),
    valid: wp.array3d(dtype=wp.uint8),
):
    """points[n, r, c] = ((c - cx) / fx * z, (r - cy) / fy * z, z); (0, 0, 0) and valid 0 for holes.

    A hole is depth 0, negative, NaN or inf. One thread per pixel.
    """
    n, r, c = wp.tid()
    d = z[n, r, c]
    zero = type(d)(0.0)
    if wp.isfinite(d) and d > zero:
        x = (type(d)(c) - cx) / fx * d
        y = (type(d)(r) - cy) / fy * d
        points[n, r, c] = points.dtype(x, y, d)
        valid[n, r, c] = wp.uint8(1)
    else:
        points[n, r, c] = points.dtype(zero, zero, zero)
        valid[n, r, c] = wp.uint8(0)


for _t, _v in ((wp.float32, wp.vec3f), (wp.float64, wp.vec3d)):
    wp.overload(depth_to_points_kernel, [wp.array3d(dtype=_t), _t, _t, _t, _t, wp.array3d(dtype=_v),
                                         wp.array3d(dtype=wp.uint8)])


def depth_to_metres_np(depth):
    """Host side of depth_to_metres: uint16 millimetres -> float32 metres, as the reference does."""
    depth = np.asarray(depth)
    if depth.dtype == np.uint16:
        return depth.astype(np.float32) / np.float32(1000.0)
    return depth.astype(np.float64) if depth.dtype == np.float64 else depth.astype(np.float32)


def depth_to_metres_jax(depth):
    """depth_to_metres_np for JAX arrays."""
    if depth.dtype == jnp.uint16:
        return depth.astype(jnp.float32) / jnp.float32(1000.0)
    return depth if depth.dtype in (jnp.float32, jnp.float64) else depth.astype(jnp.float32)


def depth_to_points(z, intrinsics):
    """[N, H, W] wp.array of metres -> ([N, H, W] vec3 points, [N, H, W] uint8 validity)."""
    scalar = z.dtype
    vec = wp.vec3d if scalar == wp.float64 else wp.vec3f
    points = wp.empty(z.shape, dtype=vec, device=z.device)
    valid = wp.empty(z.shape, dtype=wp.uint8, device=z.device)
    fx, fy, cx, cy = (scalar(v) for v in intrinsics)
    wp.launch(depth_to_points_kernel, dim=z.shape, inputs=[z, fx, fy, cx, cy], outputs=[points, valid],
              device=z.device)
    return points, valid


def batch_np(depth, mask):
    """NumPy depth [H, W] or [N, H, W] and optional mask -> (z [N, H, W] metres, ok [N, H, W] uint8:
    the mask, or all ones; single: the input was one image)."""
    z = depth_to_metres_np(depth)
    single = z.ndim == 2
    if single:
        z = z[None]
    ok = np.ones(z.shape, np.uint8) if mask is None else np.broadcast_to(np.asarray(mask).astype(np.uint8), z.shape)
    return z, ok, single


def batch_jax(depth):
    """JAX depth [H, W] or [N, H, W] -> (z [N, H, W] metres, single: the input was one image)."""
    z = depth_to_metres_jax(jnp.asarray(depth))
    single = z.ndim == 2
    return (z[None] if single else z), single


def mask_jax(mask, shape, single):
    """A [H, W] or [N, H, W] mask as a bool array of the batch's `shape`."""
    m = jnp.asarray(mask).astype(bool)
    return jnp.broadcast_to(m[None] if (single and m.ndim == 2) else m, shape)
