"""Graspability stage, NumPy reference: cues -> [0, 1] on the cloth -> weighted mean.

Cues (paper section 3: "point height, total 3D volume, normal orientation or the aforementioned
concavity measure combined with the entropy-based measure"):
  entropy   - the wrinkledness map;
  convexity - the concavity weight (reference/concavity.py): 1 on sharp convex folds, 0 in concavities;
  height    - height of the surface above the table plane;
  volume    - the volume of cloth above the table within the hand's reach: the sum, over the pixels
              of a disk of radius `reach` around the pixel, of height x the pixel's footprint
              (z^2 / (fx fy) square metres, a fronto-parallel footprint: the camera looks down).
Each cue is rescaled to [0, 1] by its minimum and maximum over the cloth; the score is the weighted
arithmetic mean of the rescaled cues (weights sum to 1; defaults and why in
extensions.GRASP_WEIGHTS). The score is then scaled by the pinch factor (`three_finger_drop`): a
point the hand's fingers cannot get under scores 0, however wrinkled or convex it is; nor one where
they would stop on a support under the cloth before they got under it (`support_floor`).
"""
from __future__ import annotations

import numpy as np
from scipy import ndimage

from .concavity import smooth_depth


def disk_offsets(radius):
    """Half-widths of the disk's rows: for dr in [-radius, radius], the dc with dr^2 + dc^2 <= radius^2."""
    return [(dr, int(np.floor(np.sqrt(radius * radius - dr * dr) + 1e-9))) for dr in range(-radius, radius + 1)]


def disk_sum(img, radius):
    """Sum of img over the disk of `radius` pixels centred on every pixel (zero outside the image).

    One row of the disk at a time: a 1-D box sum along the row from a cumulative sum.
    """
    h, w = img.shape
    c = np.zeros((h, w + 1), np.float64)
    c[:, 1:] = np.cumsum(img, axis=1, dtype=np.float64)
    cols = np.arange(w)
    out = np.zeros((h, w), np.float64)
    for dr, half in disk_offsets(radius):
        lo, hi = np.clip(cols - half, 0, w), np.clip(cols + half + 1, 0, w)
        rowsum = c[:, hi] - c[:, lo]  # [h, w]: the disk row centred on each column, for every row
        r0, r1 = max(0, -dr), min(h, h - dr)
        if r0 < r1:
            out[r0:r1] += rowsum[r0 + dr : r1 + dr]
    return out


def local_volume(height, z, ok, fx, fy, radius):
    """Cloth volume (m^3) above the table within a disk of `radius` pixels: [H, W].

    Args:
      height: [H, W] metres above the table; z: [H, W] depth in metres; ok: [H, W] bool, the cloth
        pixels with depth (others contribute nothing, and negative heights count as 0).
    """
    cell = np.where(ok, np.maximum(height, 0) * z * z / (fx * fy), 0)
    return disk_sum(cell, radius)


# The pinch factor's rays: the label's three-finger hand (cloth/labels.py) with 12 finger directions
# (every 30 degrees, so 4 rotations of the hand), each ray sampled at 10 points spread over the reach.
# The label samples 24 directions at every 2.5 mm; the cue needs the fold's height above its
# surroundings, not its exact crest, and 12 x 10 shifts keep its cost the same at every resolution.
PINCH_DIRECTIONS = 12
PINCH_SAMPLES = 10


def ray_offsets(radius, n_directions=PINCH_DIRECTIONS, samples=PINCH_SAMPLES):
    """Per finger direction phi_k = 2 pi k / n_directions, the distinct pixel offsets (dy, dx) of its ray:
    `samples` points spread evenly over 1..radius pixels (every pixel when radius <= samples); n_directions
    a multiple of 3, so that three fingers 120 degrees apart fall on directions."""
    if n_directions % 3:
        raise ValueError(f"three_finger_drop needs n_directions a multiple of 3 (fingers 120 degrees apart), "
                         f"got {n_directions}.")
    radius = int(radius)
    ts = (range(1, radius + 1) if radius <= samples
          else sorted({max(1, int(round(radius * (i + 1) / samples))) for i in range(samples)}))
    out = []
    for k in range(n_directions):
        phi = 2 * np.pi * k / n_directions
        offs = []
        for t in ts:
            o = (int(round(t * np.sin(phi))), int(round(t * np.cos(phi))))
            if o not in offs:
                offs.append(o)
        out.append(offs)
    return out


def _shifted(op, m, img, dy, dx):
    """m[r, c] = op(m[r, c], img[r + dy, c + dx]) where that lies inside the image, in place (op: np.minimum
    or np.maximum)."""
    h, w = img.shape
    if abs(dy) >= h or abs(dx) >= w:
        return  # the whole ray sample lies outside the image
    dst = m[max(0, -dy):min(h, h - dy), max(0, -dx):min(w, w - dx)]
    op(dst, img[max(0, dy):min(h, h + dy), max(0, dx):min(w, w + dx)], out=dst)


def three_finger_drop(height, ok, radius, n_directions=PINCH_DIRECTIONS, samples=PINCH_SAMPLES):
    """How far the surface at each pixel stands above its surroundings for a three-finger hand: [H, W] metres.

    The label's hand (cloth/labels.py) on the observed surface: finger k, along phi_k, gets under the
    fold by drop_k = height(p) - min(height along phi_k within `radius` pixels) (the ray's samples
    where `ok`: holes and pixels outside the image are skipped; a ray with none drops 0); the result
    is the max over the hand's rotations (fingers 120 degrees apart) of its three fingers' smallest
    drop. Flat cloth and a box's top give 0; so does the cloth's edge over a box (the finger pointing
    over the box does not drop), where the convexity and entropy cues peak; a fold standing clear of
    the cloth around it gives its height. 0 where not `ok`.

    Args:
      height: [H, W] metres above the table; ok: [H, W] bool, the pixels with depth (table included:
        the table is what the fingers get down to).
    """
    hh = np.where(ok, height, np.inf)
    drops = []
    for offs in ray_offsets(radius, n_directions, samples):
        m = np.full(hh.shape, np.inf)
        for dy, dx in offs:
            _shifted(np.minimum, m, hh, dy, dx)
        fin = np.isfinite(m)
        drops.append(np.where(fin, np.where(ok, height, 0) - np.where(fin, m, 0), 0.0))
    third = n_directions // 3
    best = None
    for a in range(third):
        d = np.minimum(np.minimum(drops[a], drops[a + third]), drops[a + 2 * third])
        best = d if best is None else np.maximum(best, d)
    return np.where(ok, best, 0.0)


# The support floor (`support_floor`): a rigid hand's fingers stop on what holds the cloth up, which the
# camera does not see; cloth that lies flat above the table is taken to lie on such a support (a box, a
# lower layer), cloth that folds is not. The sizes are the judge's hand (cloth/gripper.py): its fingers
# sweep from opening / 2 = 3.5 cm inwards, 6 mm thick; the cloth is 5 mm (two 2.5 mm particle radii).
# Flat: the height, smoothed (a local linear fit of sigma = half the window), varies by less than the
# tolerance over a 2 cm square (half-side 1 cm); between 3 and 5 mm the surface counts partly (a ramp, so that the
# NumPy and JAX maps do not flip at a threshold). Chosen on the plateau family's 68 training scenes (the
# label, and whether the judge's hand reaches the pick at all: tools/reach_check.py, its planner alone):
# unreachable picks 27 -> 3, label 37 -> 43, label and reachable 20 -> 41; the other families' training
# labels unchanged (pile 30, crumpled 48, large_material 31 of as many). Tried there: rays of 12
# directions for the sweep (14 unreachable), a Gaussian mean and a hard 4 mm threshold (1, label 39),
# half-sides of 1.5 and 2 cm with the sweep grown by the difference (15-28 unreachable; they spare the
# stored set default's 3 scenes where a tent of flat cloth over a fold reads as a support).
SUPPORT_SWEEP = 0.041
SUPPORT_FLAT_RADIUS = 0.01
SUPPORT_TOLERANCE = (0.003, 0.005)
CLOTH_THICKNESS = 0.005


def flat_share(height, ok, flat_radius):
    """How flat the surface is around each pixel, in [0, 1]: 1 where the smoothed height varies by less
    than SUPPORT_TOLERANCE[0] over the square of half-side `flat_radius` pixels (its valid pixels), 0
    above SUPPORT_TOLERANCE[1], linear between; 0 where not `ok` or the smoothing has too few neighbours.
    Returns (share, smoothed height)."""
    hs, fit = smooth_depth(np.where(ok, height, 0.0), ok, flat_radius / 2)
    good = ok & fit
    side = 2 * int(flat_radius) + 1
    hi = np.where(good, hs, -np.inf)
    lo = np.where(good, hs, np.inf)
    for axis in (0, 1):  # a square's max and min, one axis after the other; outside the image ignored
        hi = ndimage.maximum_filter1d(hi, side, axis=axis, mode="constant", cval=-np.inf)
        lo = ndimage.minimum_filter1d(lo, side, axis=axis, mode="constant", cval=np.inf)
    t0, t1 = SUPPORT_TOLERANCE
    share = np.clip((t1 - (hi - lo)) / (t1 - t0), 0, 1)
    return np.where(good, share, 0.0), np.where(good, hs, 0.0)


def disk_max(img, radius):
    """Max of img over the disk of `radius` pixels centred on every pixel (outside the image ignored).

    One row of the disk at a time: a 1-D running max along the row (its half-width), shifted by the row.
    """
    h, w = img.shape
    rows = {half: ndimage.maximum_filter1d(img, 2 * half + 1, axis=1, mode="constant", cval=-np.inf)
            for half in {half for _, half in disk_offsets(radius)}}
    out = np.full((h, w), -np.inf)
    for dr, half in disk_offsets(radius):
        _shifted(np.maximum, out, rows[half], dr, 0)
    return out


def support_floor(height, ok, flat_radius, sweep):
    """The highest support under the hand's fingers around each pixel: [H, W] metres above the table.

    The support under a pixel: flat_share x (smoothed height - CLOTH_THICKNESS), at least 0 (the table);
    the floor: its max over the disk of radius `sweep` (the fingers' sweep: the hand may turn, and its
    three fingers, 6 mm thick, cover much of the circle as they close). Folds, which are not flat, hold
    nothing up; the cloth over a box's top does, and so does a towel lying flat on another. (Rays of 12
    directions instead of the disk missed parts of a box: 14 of the 68 training picks unreachable, not 3.)
    """
    share, hs = flat_share(height, ok, flat_radius)
    return disk_max(share * np.maximum(hs - CLOTH_THICKNESS, 0.0), sweep)


def supported_drop(drop, height, floor):
    """The drop the fingers can take: no lower than the floor under them, min(drop, height - floor) >= 0."""
    return np.minimum(drop, np.maximum(height - floor, 0.0))


def pinch_factor(drop, pinch_height):
    """clip(drop / pinch_height, 0, 1): 1 on folds at least `pinch_height` metres above their surroundings."""
    return np.clip(drop / pinch_height, 0, 1)


def rescale_on(x, on):
    """(x - min) / (max - min) with min and max over the pixels `on`; clipped to [0, 1]; 0 if constant."""
    lo = np.min(np.where(on, x, np.inf))
    hi = np.max(np.where(on, x, -np.inf))
    span = hi - lo
    out = (x - lo) / np.where(span > 0, span, 1)
    return np.where(span > 0, np.clip(out, 0, 1), 0)


def combine_cues(cues, weights):
    """Weighted mean of rescaled cues: sum_k weights[k] * cues[k] (weights sum to 1)."""
    return sum(weights[k] * cues[k] for k in weights)
