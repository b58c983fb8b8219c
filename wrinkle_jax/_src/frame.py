"""The validated depth frame: checked, in metres and paired with its intrinsics and mask once.

Every depth-taking public function builds a `Frame` at its entry (`make_frame`); the stages below
take its arrays without checking or converting again.
"""
from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from . import validation as v
from .validation import Intrinsics


@dataclasses.dataclass(frozen=True, eq=False)
class Frame:
    """One depth image [H, W] or a batch [N, H, W], validated.

    Attributes:
      depth: the depth as given (float metres or uint16 millimetres), for backends that read it raw.
      z: [..., H, W] depth in metres, 0 where not valid (float32 for uint16 input); None for "warp".
      valid: [..., H, W] bool, the pixels with a depth; None for "warp".
      mask: [..., H, W] bool cloth mask (all True when none was given; as given for "warp").
      intrinsics: the camera's Intrinsics.
      shape: the depth's shape.
      batched: whether the depth is a batch [N, H, W].
      has_mask: whether a mask was given.
      backend: "numpy" or "jax" (the array kind of z, valid and mask), or "warp".
    """

    depth: Any
    z: Any
    valid: Any
    mask: Any
    intrinsics: Intrinsics
    shape: tuple
    batched: bool
    has_mask: bool
    backend: str

    @property
    def hw(self) -> tuple[int, int]:
        return tuple(self.shape[-2:])

    @property
    def user_mask(self):
        """The mask as given (None if none was)."""
        return self.mask if self.has_mask else None


def xp_of(backend: str):
    """jax.numpy for the "jax" backend, NumPy for the others."""
    if backend == "jax":
        import jax.numpy as jnp

        return jnp
    return np


def mask_array(xp, mask, shape):
    """A bool mask broadcast to shape (all True for None)."""
    if mask is None:
        return xp.ones(shape, bool)
    return xp.broadcast_to(xp.asarray(mask).astype(bool), shape)


def make_frame(depth, *, intrinsics=None, mask=None, backend: str = "numpy", checked_shape=None) -> Frame:
    """Validate depth, intrinsics and mask, and convert the depth to metres.

    Args:
      depth: [H, W] or [N, H, W], float metres or uint16 millimetres; 0, negative, NaN or inf are holes.
      intrinsics: Intrinsics, (fx, fy, cx, cy) or None (Kinect v1 scaled to the image).
      mask: optional [H, W] or [N, H, W] bool.
      backend: "numpy", "jax" or "warp" (the Warp kernels read `depth` as given).
      checked_shape: the depth's shape when the caller has already run `validation.check_depth`.

    Returns:
      Frame.
    """
    shape = tuple(checked_shape) if checked_shape is not None else v.check_depth(depth)[0]
    v.check_mask("mask", mask, shape)
    intr = v.check_intrinsics(intrinsics, shape[-2:])
    kind = "jax" if backend == "jax" else "numpy"
    if backend == "warp":
        # The Warp kernels read the raw depth where it lives (a JAX array stays on its device).
        return Frame(depth=depth, z=None, valid=None, mask=mask, intrinsics=intr, shape=shape,
                     batched=len(shape) == 3, has_mask=mask is not None, backend="warp")
    from .dispatch import run

    # One compiled call for JAX (eager op-by-op dispatch of the conversion would cost more than it).
    z, valid, m = run(_metres_core, kind, (depth, mask), shape=shape)
    return Frame(depth=depth, z=z, valid=valid, mask=m, intrinsics=intr, shape=shape, batched=len(shape) == 3,
                 has_mask=mask is not None, backend=kind)


def _metres_core(xp, depth, mask, *, shape):
    """(z, valid, mask) of a depth image: metres, validity and the mask broadcast to the depth."""
    if xp is np:
        from .reference import camera
    else:
        from .jax_impl import camera
    z, valid = camera.depth_to_metres(depth)
    return z, valid, mask_array(xp, mask, shape)
