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
      depth: the depth for backends that read it raw: as given when it is float32/64 metres or uint16
        millimetres, else converted to float metres (float16 and other units: float32).
      z: [..., H, W] depth in metres, 0 where not valid (float32 for uint16 input); None for "warp".
      valid: [..., H, W] bool, the pixels with a depth; None for "warp".
      mask: [..., H, W] bool cloth mask (all True when none was given; as given for "warp").
      intrinsics: the camera's Intrinsics.
      shape: the depth's shape.
      batched: whether the depth is a batch [N, H, W].
      has_mask: whether a mask was given.
      backend: "numpy" or "jax" (the array kind of z, valid and mask), or "warp".
      depth_unit: the metres per stored unit applied to the depth as given.
      intrinsics_assumed: whether the intrinsics are the Kinect v1 default (none were given).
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
    depth_unit: float = 1.0
    intrinsics_assumed: bool = False

    @property
    def hw(self) -> tuple[int, int]:
        return tuple(self.shape[-2:])

    @property
    def user_mask(self):
        """The mask as given (None if none was)."""
        return self.mask if self.has_mask else None

    def take(self, index) -> "Frame":
        """Frames of a batch: an int gives one frame [H, W] (as `make_frame` of that frame alone gives it),
        a sequence of ints a smaller batch."""
        if not self.batched:
            raise ValueError("Frame.take: the frame is not a batch.")
        one = isinstance(index, (int, np.integer))
        index = int(index) if one else np.asarray(index, dtype=int)

        def pick(a, full_rank=True):
            if a is None or (not full_rank and a.ndim == 2):
                return a  # a mask given for every frame at once stays one [H, W] mask
            return a[index]

        shape = self.shape[1:] if one else (len(index),) + tuple(self.shape[1:])
        return dataclasses.replace(self, depth=pick(self.depth), z=pick(self.z), valid=pick(self.valid),
                                   mask=pick(self.mask, full_rank=False), shape=shape, batched=not one)


def xp_of(backend: str):
    """jax.numpy for the "jax" backend, NumPy for the others."""
    if backend == "jax":
        import jax.numpy as jnp

        return jnp
    return np


def mask_array(xp, mask, shape):
    """A bool mask broadcast to shape (all True for None); see `to_bool`."""
    if mask is None:
        return xp.ones(shape, bool)
    return xp.broadcast_to(to_bool(xp, xp.asarray(mask)), shape)


def to_bool(xp, mask):
    """A mask as bool: for a float mask, finite and non-zero (NaN is not cloth); else nonzero."""
    if mask.dtype.kind == "f":
        return xp.isfinite(mask) & (mask != 0)
    return mask.astype(bool)


def _xp_of_array(x):
    return np if isinstance(x, (np.ndarray, np.generic, list, tuple)) else xp_of("jax")


def make_frame(depth, *, intrinsics=None, mask=None, backend: str = "numpy", checked_shape=None,
               depth_unit=None, warn: bool = True) -> Frame:
    """Validate depth, intrinsics and mask, and convert the depth to metres.

    Args:
      depth: [H, W] or [N, H, W], float or uint16; 0, negative, NaN or inf are holes.
      intrinsics: any form `Intrinsics.from_any` takes, or None (Kinect v1 scaled to the image, with a
        UserWarning when `warn`).
      mask: optional [H, W] or [N, H, W] bool (a float mask: finite and non-zero is cloth).
      backend: "numpy", "jax" or "warp" (the Warp kernels read `Frame.depth`).
      checked_shape: the depth's shape when the caller has already run `validation.check_depth`.
      depth_unit: metres per stored unit; None = 0.001 for integer depth (mm), 1.0 for float (m).
      warn: warn when intrinsics are assumed.

    Returns:
      Frame.

    Raises:
      ValueError: besides the shape/dtype checks, a concrete depth whose median valid value is outside
        0.1-10 m in the applied unit (the message names the likely unit).
    """
    if checked_shape is not None:
        shape, dtype = tuple(checked_shape), np.dtype(depth.dtype) if hasattr(depth, "dtype") else None
    else:
        shape, dtype = v.check_depth(depth)
    if dtype is None:
        depth = np.asarray(depth)
        dtype = depth.dtype
    from . import units
    from .intrinsics import warn_assumed

    unit = units.check_depth_unit(depth_unit, dtype)
    if not v.is_tracer(depth):
        units.check_plausible(depth, unit, depth_unit is not None)
    v.check_mask("mask", mask, shape)
    intr = v.check_intrinsics(intrinsics, shape[-2:])
    if intrinsics is None and warn:
        warn_assumed(intr, shape[-2:])
    depth = _in_metres_or_raw(depth, dtype, unit)
    kind = "jax" if backend == "jax" else "numpy"
    common = dict(intrinsics=intr, shape=shape, batched=len(shape) == 3, has_mask=mask is not None,
                  depth_unit=unit, intrinsics_assumed=intrinsics is None)
    if backend == "warp":
        # The Warp kernels read the depth where it lives (a JAX array stays on its device).
        wmask = None if mask is None else to_bool(_xp_of_array(mask), _xp_of_array(mask).asarray(mask))
        return Frame(depth=depth, z=None, valid=None, mask=wmask, backend="warp", **common)
    from .dispatch import run

    # One compiled call for JAX (eager op-by-op dispatch of the conversion would cost more than it).
    z, valid, m = run(_metres_core, kind, (depth, mask), shape=shape)
    return Frame(depth=depth, z=z, valid=valid, mask=m, backend=kind, **common)


def _in_metres_or_raw(depth, dtype: np.dtype, unit: float):
    """The depth as the stages read it: as given in the dtypes' default units (float32/64 metres, uint16
    millimetres), else float metres (float32, float64 for float64 input; float16 is upcast)."""
    from .units import default_unit

    if unit == default_unit(dtype) and dtype in (np.float32, np.float64, np.uint16):
        return depth
    xp = _xp_of_array(depth)
    ftype = np.float64 if dtype == np.float64 else np.float32
    per_metre = round(1.0 / unit)
    if per_metre >= 1 and abs(per_metre * unit - 1.0) < 1e-12:
        # Dividing by the (exact) count per metre rounds once, as the uint16 mm default (/ 1000) does:
        # the same metres in any such unit give the same float depth bit for bit.
        return xp.asarray(depth).astype(ftype) / ftype(per_metre)
    return xp.asarray(depth).astype(ftype) * ftype(unit)
def _metres_core(xp, depth, mask, *, shape):
    """(z, valid, mask) of a depth image: metres, validity and the mask broadcast to the depth."""
    if xp is np:
        from .reference import camera
    else:
        from .jax_impl import camera
    z, valid = camera.depth_to_metres(depth)
    return z, valid, mask_array(xp, mask, shape)
