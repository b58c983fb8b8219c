"""What both renderers (the cloth scenes and the procedural sample scenes) share: the image shape
check, the albedos, the lamp and the sRGB curve."""
from __future__ import annotations

import math

import numpy as np

# Linear albedos. The paper's towel is small and red; the table is of a uniform colour.
TOWEL_RGB = (0.50, 0.035, 0.04)
TABLE_RGB = (0.43, 0.39, 0.33)
# Unit vector towards the lamp (world frame, z up): above the table, towards -x and +y (upper left in
# the image of a camera looking down).
LIGHT_DIR = tuple(np.array([-0.3, 0.45, 1.0]) / math.sqrt(0.09 + 0.2025 + 1.0))


def check_image_shape(shape, minimum: int) -> tuple[int, int]:
    """(H, W) as two ints, each at least `minimum`; ValueError otherwise."""
    try:
        dims = tuple(shape)
    except TypeError:
        dims = ()
    ok = (len(dims) == 2
          and all(isinstance(d, (int, np.integer)) and not isinstance(d, (bool, np.bool_)) for d in dims))
    if not ok or min(dims) < minimum:
        raise ValueError(f"shape must be a pair of ints (H, W), each at least {minimum}, got {shape!r}.")
    return int(dims[0]), int(dims[1])


def smootherstep(x):
    """Perlin's smootherstep of x clipped to [0, 1]: 0 to 1 with zero first and second derivatives at
    both ends."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (x * (6.0 * x - 15.0) + 10.0)


def srgb(linear):
    """Linear [0, 1] values (float32) to sRGB, same dtype."""
    linear = np.clip(linear, 0.0, 1.0)
    return np.where(linear <= 0.0031308, 12.92 * linear,
                    1.055 * linear ** np.float32(1 / 2.4) - np.float32(0.055)).astype(linear.dtype, copy=False)
