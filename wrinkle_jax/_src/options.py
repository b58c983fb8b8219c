"""The option records every public function builds once from its keyword arguments.

Frozen dataclasses: hashable, so they pass to `jax.jit` as static arguments and key the jitted
callables of `dispatch`. `validation.normal_options` and `validation.entropy_options` build them from
the public keywords (checking each); the stages below take them as they are.
"""
from __future__ import annotations

import dataclasses
import math

DEFAULT_INCLINATION_RANGE = (0.0, math.pi / 2)
# Normals within this angle of the viewing axis share one bin: noisy flat cloth otherwise spreads its
# votes over every azimuth bin and scores like a fold (see docs/conventions.md, the polar cap).
DEFAULT_POLAR_CAP_DEG = 5.0


@dataclasses.dataclass(frozen=True)
class NormalOptions:
    """How normals are estimated from the point grid (see `estimate_normals`).

    Attributes:
      method: "gradient" or "covariance".
      window: odd side of the neighbourhood in pixels.
      depth_change_factor: relative depth jump per pixel that separates surfaces.
    """

    method: str = "gradient"
    window: int = 9
    depth_change_factor: float = 0.02


@dataclasses.dataclass(frozen=True)
class EntropyOptions:
    """The windowed angle-entropy options (see `angle_entropy`).

    Attributes:
      window: odd window side in pixels.
      bins: (n_phi, n_theta).
      voting: "hard" or "soft".
      joint: the 2-D histogram's entropy (True) or the sum of the two 1-D ones (False).
      base: logarithm base (e for nats).
      stride: output grid spacing in pixels.
      inclination_range: (lo, hi) radians.
      polar_cap: radians, 0 for none.
      chunk: the JAX backend's memory knob (ignored by the others).
    """

    window: int = 33
    bins: tuple[int, int] = (64, 64)
    voting: str = "hard"
    joint: bool = True
    base: float = math.e
    stride: int = 1
    inclination_range: tuple[float, float] = DEFAULT_INCLINATION_RANGE
    polar_cap: float = 0.0
    chunk: int = 64

    def kwargs(self, chunk: bool = False) -> dict:
        """The options as keywords of the stage functions (with `chunk` only if asked)."""
        d = dataclasses.asdict(self)
        if not chunk:
            d.pop("chunk")
        return d
