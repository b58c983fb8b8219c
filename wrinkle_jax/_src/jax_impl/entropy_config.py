"""Implementation choices of the JAX windowed entropy (jax_impl/entropy.py), as one typed record.

Every field changes speed or memory, never the result beyond float rounding. `default_config(platform)`
gives each device's defaults; pass a record as `config=` (it is hashable, so it can be a static
argument under `jax.jit`).
"""
from __future__ import annotations

import dataclasses

WINDOW_SUMS = ("doubling", "matmul")
GATHER_CODES = ("int32", "int16")
CHUNK_UNITS = ("cache", "frame")
PLATFORMS = ("cpu", "gpu", "cuda", "rocm")


@dataclasses.dataclass(frozen=True)
class JaxEntropyConfig:
    """How the JAX windowed entropy walks its occupied (tile, bin) pairs.

    Attributes:
      window_sums: how a region's window sums are taken: "doubling" (log2(window) slice-adds per axis,
        pairwise) or "matmul" (one product with a 0/1 band matrix per axis, in full float32).
      gather_codes: the codes' type in the region gathers: "int32" (as they come) or "int16" (a
        narrowed copy, used where the bin count fits).
      chunk_unit: what the `chunk` argument counts per loop step: "cache" (chunk x 4096 region
        entries, a step that stays in a CPU's cache) or "frame" (chunk x H x W vote entries, few large
        steps for a GPU).
      materialize: write each region's one-hot image of hard votes out once (a conditional whose
        result is a buffer) instead of letting XLA fuse its gather and compare into every
        window-sum level, which recomputes it there. Hard votes only.
      tile_side: input pixels per tile side; None: a power of two >= max(32, window / 2).
      stored_counts_bytes: per frame, how many bytes of d(c log c)/dc the soft forward keeps for
        `jax.grad` (the backward reads those pairs' gradient at the votes and re-walks the others;
        0 re-walks all).
      stored_counts_per_pixel: a cap on the kept values per pixel, so that small frames do not take
        the whole budget.
    """

    window_sums: str = "doubling"
    gather_codes: str = "int32"
    chunk_unit: str = "cache"
    materialize: bool = True
    tile_side: int | None = None
    stored_counts_bytes: int = 256 * 2**20
    stored_counts_per_pixel: int = 512

    def __post_init__(self):
        for name, choices in (("window_sums", WINDOW_SUMS), ("gather_codes", GATHER_CODES),
                              ("chunk_unit", CHUNK_UNITS)):
            if getattr(self, name) not in choices:
                raise ValueError(f"JaxEntropyConfig.{name} must be one of {choices}, got {getattr(self, name)!r}.")
        if not isinstance(self.materialize, bool):
            raise TypeError(f"JaxEntropyConfig.materialize must be True or False, got {self.materialize!r}.")
        if self.tile_side is not None and not (_is_int(self.tile_side) and self.tile_side >= 1):
            raise ValueError(f"JaxEntropyConfig.tile_side must be None (the default rule) or an integer >= 1, "
                             f"got {self.tile_side!r}.")
        for name in ("stored_counts_bytes", "stored_counts_per_pixel"):
            if not (_is_int(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"JaxEntropyConfig.{name} must be an integer >= 0, got {getattr(self, name)!r}.")


def _is_int(x):
    return isinstance(x, int) and not isinstance(x, bool)


# The GPU's window sums by band products and int16 gathers: see
# `python benchmarks/scales.py --backends jax` on a GPU and on the CPU (doubling and int32 win there).
_GPU = JaxEntropyConfig(window_sums="matmul", gather_codes="int16", chunk_unit="frame", materialize=False)
_CPU = JaxEntropyConfig()


def default_config(platform: str) -> JaxEntropyConfig:
    """The defaults for a JAX platform: "cpu", or "gpu" ("cuda" and "rocm" are GPUs)."""
    if platform not in PLATFORMS:
        raise ValueError(f"default_config: platform must be one of {PLATFORMS}, got {platform!r}.")
    return _CPU if platform == "cpu" else _GPU
