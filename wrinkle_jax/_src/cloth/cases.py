"""The paper's five grasp experiments (Ramisa et al. 2011, section 2), constructed as towel meshes.

Each case is a `ClothState` of a 40 x 40 cm towel whose mid-surface rests
`THICKNESS` above the table; the features are explicit height fields (`heightfield_state`) or, for
the fold, an explicitly folded mesh (two layers joined by a rounded loop). Their geometry is fixed
(no seed): each one has the property the paper describes, checked in tests/test_cloth_labels.py
with the geometric label (`labels.grasp_labels`, default `Hand`):

1. ``center_wrinkle``: one clear peak in the centre of an otherwise flat towel (two faint creases, too
   low to grasp, run out from it). Graspable only around the peak.
2. ``corner_wrinkle``: a similar but smaller wrinkle across one corner (+x, +y), with little cloth
   around it. Graspable only there.
3. ``high_flat``: the highest cloth is a broad, almost flat mound (a 14 x 12 cm ellipse, 4.5 cm
   high: too wide to close on); a lower, narrow fold elsewhere is graspable.
4. ``two_layers``: the +x part of the towel is folded over onto the rest (fold line x = 4 cm), so
   the flap covers about two thirds of what is seen (64 %); two small wrinkles lie in the uncovered
   strip. Every graspable pixel is in that strip, on one layer; the flap is two layers.
5. ``concave``: a dent (9 mm below its rim, the rim 2.7 cm from its centre) in the top of a 3 cm
   mound, next to a convex 1.6 cm wrinkle. The dent is not graspable (and no graspable point lies
   within `labels.JUDGE_TOLERANCE` of its centre); the wrinkle is. The paper's measure rates the
   dent higher than the wrinkle (its failure case).

`CASE_FEATURES` gives each case's named world points (x, y) in metres (the peak, the plateau's
centre, the dent, ...), for tests and figures.
"""
from __future__ import annotations

import math

import numpy as np

from .state import ClothState, heightfield_state

__all__ = ["paper_cases", "CASE_NAMES", "CASE_FEATURES", "THICKNESS", "folded_state", "draped_state"]

CASE_NAMES = ("center_wrinkle", "corner_wrinkle", "high_flat", "two_layers", "concave")
THICKNESS = 0.002  # metres from the table to a flat towel's mid-surface (half a 4 mm towel)
SIZE = (0.4, 0.4)

CASE_FEATURES = {
    "center_wrinkle": {"peak": (0.0, 0.0)},
    "corner_wrinkle": {"wrinkle": (0.125, 0.125)},
    "high_flat": {"plateau": (-0.07, 0.02), "fold": (0.12, -0.06)},
    "two_layers": {"wrinkles": [(-0.168, 0.09), (-0.168, -0.08)], "fold_line_x": 0.04},
    "concave": {"dent": (-0.05, 0.02), "wrinkle": (0.12, -0.02)},
}


def _gauss(d, sigma):
    return np.exp(-0.5 * (d / sigma) ** 2)


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _ridge(x, y, centre, heading, height, sigma, length):
    """A Gaussian-profile ridge along `heading` (radians), tapered smoothly over its last quarter."""
    c, s = math.cos(heading), math.sin(heading)
    dx, dy = x - centre[0], y - centre[1]
    along = dx * c + dy * s
    across = -dx * s + dy * c
    taper = _smoothstep((0.5 * length - np.abs(along)) / (0.25 * length))
    return height * _gauss(across, sigma) * taper


def _center_wrinkle(x, y):
    r = np.hypot(x, y)
    peak = 0.035 * np.exp(-0.5 * (r / 0.018) ** 2)
    creases = sum(_ridge(x, y, (0.06 * math.cos(a), 0.06 * math.sin(a)), a, 0.004, 0.006, 0.1)
                  for a in (0.4, 0.4 + math.pi * 0.9))
    return THICKNESS + np.maximum(peak, creases)


def _corner_wrinkle(x, y):
    return THICKNESS + _ridge(x, y, CASE_FEATURES["corner_wrinkle"]["wrinkle"], -math.pi / 4, 0.02, 0.007, 0.09)


def _high_flat(x, y):
    cx, cy = CASE_FEATURES["high_flat"]["plateau"]
    q = (((x - cx) / 0.07) ** 2 + ((y - cy) / 0.06) ** 2) ** 4  # elliptic outline, flat top
    dome = 1.0 + 0.04 * (1.0 - ((x - cx) / 0.07) ** 2 - ((y - cy) / 0.06) ** 2)  # unique, central top
    plateau = 0.045 * np.exp(-q) * dome
    fold = _ridge(x, y, CASE_FEATURES["high_flat"]["fold"], math.pi / 2.4, 0.025, 0.008, 0.12)
    return THICKNESS + np.maximum(plateau, fold)


def _concave(x, y):
    dx, dy = CASE_FEATURES["concave"]["dent"]
    r = np.hypot(x - dx, y - dy)
    mound = 0.03 * _gauss(r, 0.045)
    dent = 0.016 * _gauss(r, 0.014)
    wrinkle = _ridge(x, y, CASE_FEATURES["concave"]["wrinkle"], math.pi / 2, 0.016, 0.006, 0.12)
    return THICKNESS + np.maximum(mound - dent, wrinkle)


def _two_layer_wrinkles(x, y):
    return sum(_ridge(x, y, c, math.pi / 2, 0.018, 0.006, 0.07) for c in CASE_FEATURES["two_layers"]["wrinkles"])


def folded_state(height, *, fold_x: float, loop_radius: float = 0.003, size=SIZE, grid_shape=(96, 96),
                 scene_id="folded", config=None) -> ClothState:
    """A towel lying flat on the table (mid-surface at `height(x, y)`) whose part beyond x = fold_x is
    folded back over the rest, joined by a half-circle loop of `loop_radius`.

    The folded part keeps its arc length: a particle a metres past the fold line goes round the loop,
    then lies at x = fold_x - (a - pi r), z = height(fold_x, y) + 2 r, so the flap covers
    [2 fold_x - x_max + pi r, fold_x] of the lower layer.
    """
    rows, cols = grid_shape
    xs = np.linspace(-size[0] / 2, size[0] / 2, cols)
    ys = np.linspace(-size[1] / 2, size[1] / 2, rows)
    xx, yy = np.meshgrid(xs, ys)
    base = np.broadcast_to(np.asarray(height(np.minimum(xx, fold_x), yy), np.float64), xx.shape)
    a = np.maximum(xx - fold_x, 0.0)
    r = loop_radius
    z_fold = np.broadcast_to(np.asarray(height(np.full_like(yy, fold_x), yy), np.float64), xx.shape)
    phi = np.minimum(a / r, math.pi)
    x_out = np.where(xx <= fold_x, xx,
                     np.where(a <= math.pi * r, fold_x + r * np.sin(phi), fold_x - (a - math.pi * r)))
    z_out = np.where(xx <= fold_x, base,
                     np.where(a <= math.pi * r, z_fold + r - r * np.cos(phi), z_fold + 2 * r))
    v = np.stack([x_out, yy, z_out], -1).reshape(-1, 3)
    cfg = {"kind": "folded", "size": list(size), "fold_x": fold_x, "loop_radius": loop_radius}
    cfg.update(config or {})
    return ClothState(v, (rows, cols), seed=0, config=cfg, scene_id=scene_id)


def draped_state(n, size=0.4, x0=-0.069, edge=0.05, base=0.0025, thick=0.005, loop=0.01, scene_id="draped"):
    """A towel (n x n particles, `size` m) lying over another's fold (`folded_state(fold_x=edge, loop_radius=loop)`): flat on its flap
    from x0, round the loop's outside one cloth thickness away, down its far side and on along the table."""
    top, r, cz = base + 2 * loop + thick, loop + thick, base + loop
    s = np.linspace(0.0, size, n)  # arc length along the towel's columns
    a1 = edge - x0
    a2, a3 = a1 + np.pi / 2 * r, a1 + np.pi / 2 * r + (cz - base)
    x = np.where(s < a1, x0 + s, np.where(s < a2, edge + r * np.sin((s - a1) / r),
                                          np.where(s < a3, edge + r, edge + r + s - a3)))
    z = np.where(s < a1, top, np.where(s < a2, cz + r * np.cos((s - a1) / r), np.where(s < a3, cz - (s - a2), base)))
    y = np.linspace(-size / 2, size / 2, n)
    v = np.stack([np.broadcast_to(x, (n, n)), np.broadcast_to(y[:, None], (n, n)), np.broadcast_to(z, (n, n))], -1)
    return ClothState(v.reshape(-1, 3), (n, n), config={"kind": "draped", "size": [size, size]}, scene_id=scene_id)


def paper_cases(grid_shape=(96, 96)) -> dict[str, ClothState]:
    """The paper's five experiments as towels (module docstring), keyed by `CASE_NAMES`.

    Args:
        grid_shape: particles per side (96 resolves the fold's loop and the 6 mm wrinkles).
    """
    hf = {"center_wrinkle": _center_wrinkle, "corner_wrinkle": _corner_wrinkle, "high_flat": _high_flat,
          "concave": _concave}
    out = {}
    for name in CASE_NAMES:
        cfg = {"case": name, "paper": "Ramisa et al. 2011, section 2"}
        if name == "two_layers":
            out[name] = folded_state(lambda x, y: THICKNESS + _two_layer_wrinkles(x, y),
                                     fold_x=CASE_FEATURES["two_layers"]["fold_line_x"], grid_shape=grid_shape,
                                     scene_id=name, config=cfg)
        else:
            out[name] = heightfield_state(hf[name], size=SIZE, grid_shape=grid_shape, scene_id=name, config=cfg)
    return out
