"""Depth units: metres per stored unit, the dtype defaults and the plausibility check.

Defaults are the conventions before `depth_unit=` existed: integer depth is millimetres (0.001),
float depth is metres (1.0). A depth whose median valid value is outside 0.1-10 m in the applied
unit is refused with the unit it most likely is in.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

PLAUSIBLE_M = (0.1, 10.0)

# Units a depth camera stores, by name (the candidates the plausibility error proposes).
KNOWN_UNITS = ((1.0, "metres"), (0.001, "millimetres"), (0.00025, "0.25 mm (RealSense L515)"),
               (0.0001, "0.1 mm"), (0.01, "centimetres"))


def default_unit(dtype: np.dtype) -> float:
    return 0.001 if np.dtype(dtype).kind in "iu" else 1.0


def check_depth_unit(depth_unit: Any, dtype: np.dtype) -> float:
    """The metres per stored unit applied to a depth of `dtype` (None: the dtype's default)."""
    if depth_unit is None:
        return default_unit(dtype)
    if isinstance(depth_unit, bool):
        raise TypeError(f"depth_unit must be metres per stored unit (e.g. 0.001 for millimetres), got {depth_unit!r}.")
    try:
        unit = float(depth_unit)
    except (TypeError, ValueError):
        raise TypeError(f"depth_unit must be a number, metres per stored unit (0.001 for millimetres, 0.00025 "
                        f"for a RealSense L515, 1.0 for metres), got {depth_unit!r}.") from None
    if not math.isfinite(unit) or unit <= 0:
        raise ValueError(f"depth_unit must be a finite number > 0 (metres per stored unit), got {depth_unit!r}.")
    return unit


def _describe(dtype: np.dtype, unit: float, given: bool) -> str:
    if given:
        return f"depth_unit={unit:g}"
    kind = "integer depth is read as millimetres" if np.dtype(dtype).kind in "iu" else "float depth is read as metres"
    return f"the default depth_unit={unit:g} ({kind})"


def check_plausible(raw: np.ndarray, unit: float, given: bool) -> None:
    """ValueError when the median valid depth in metres is outside PLAUSIBLE_M; `raw` is concrete."""
    raw = np.asarray(raw)
    if _median_surely_plausible(raw, unit):
        return
    _check_median(raw, unit, given)


# Relative margin of the counting test below: a median this close to a limit takes the exact median.
_MARGIN = 1e-3


def _median_surely_plausible(raw: np.ndarray, unit: float) -> bool:
    """True when the median valid value lies inside PLAUSIBLE_M (in the applied unit) with a margin, decided
    by counting instead of sorting: the median of n values is >= t when at most (n - 1) // 2 of them are
    below t (both middle values of an even count are then >= t, and so is their mean), and <= t likewise.

    Exact, not sampled: False sends every other depth (outside, near a limit, no valid pixel) to the exact
    median, so the check accepts and refuses what the median alone decides. Counting takes a few passes of
    comparisons, where the median partitions a float64 copy of every valid value.
    """
    lo, hi = (x / unit * f for x, f in zip(PLAUSIBLE_M, (1 + _MARGIN, 1 - _MARGIN)))
    if raw.dtype.kind == "f":
        valid = (raw > 0) & np.isfinite(raw)
        lo, hi = np.float64(lo), np.float64(hi)  # compared in float64: no limit rounded to the depth's dtype
    elif raw.dtype.kind in "iu":
        valid = raw > 0
        # integers: v < ceil(t) is v < t and v > floor(t) is v > t; thresholds kept inside the dtype's range
        lo, hi = math.ceil(lo), min(math.floor(hi), int(np.iinfo(raw.dtype).max))
        if lo > hi:
            return False
    else:
        return False
    n = int(np.count_nonzero(valid))
    half = (n - 1) // 2
    if n == 0 or int(np.count_nonzero(valid & (raw < lo))) > half:
        return False
    return int(np.count_nonzero(valid & (raw > hi))) <= half


def _check_median(raw: np.ndarray, unit: float, given: bool) -> None:
    """`check_plausible` by the median itself (the decision and the message)."""
    vals = raw[(raw > 0) & np.isfinite(raw)] if raw.dtype.kind == "f" else raw[raw > 0]
    if vals.size == 0:
        return  # check_depth reports depth without a valid pixel
    med_raw = float(np.median(vals.astype(np.float64)))
    med = med_raw * unit
    lo, hi = PLAUSIBLE_M
    if lo <= med <= hi:
        return
    fits = [(u, name) for u, name in KNOWN_UNITS if lo <= med_raw * u <= hi]
    if fits:
        # KNOWN_UNITS is in order of how common the unit is: the first that fits is the likeliest.
        u, name = fits[0]
        # integer depth comes in several device units (D405 0.1 mm, L515 0.25 mm): name the runner-up too
        others = "".join(f" (or {n}: depth_unit={x:g})" for x, n in fits[1:2]) if raw.dtype.kind in "iu" else ""
        hint = (f"it looks like {name}" + (" stored as float" if raw.dtype.kind == "f" and u != 1.0 else "")
                + f": pass depth_unit={u:g} (--depth-unit {u:g} on the command line){others}")
    else:
        hint = ("no common unit (m, mm, 0.25 mm, 0.1 mm, cm) puts it in a camera's range: check the depth "
                "image, and pass depth_unit= (metres per stored unit)")
    raise ValueError(f"median valid depth is {med:.4g} m with {_describe(raw.dtype, unit, given)}, outside the "
                     f"plausible {lo:g}-{hi:g} m; {hint}.")
