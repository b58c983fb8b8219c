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
