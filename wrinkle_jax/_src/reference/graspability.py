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
point the hand's fingers cannot get under scores 0, however wrinkled or convex it is.
"""
from __future__ import annotations

import numpy as np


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


def _min_shifted(m, img, dy, dx):
    """m[r, c] = min(m[r, c], img[r + dy, c + dx]) where that lies inside the image, in place."""
    h, w = img.shape
    if abs(dy) >= h or abs(dx) >= w:
        return  # the whole ray sample lies outside the image
    dst = m[max(0, -dy):min(h, h - dy), max(0, -dx):min(w, w - dx)]
    np.minimum(dst, img[max(0, dy):min(h, h + dy), max(0, dx):min(w, w + dx)], out=dst)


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
            _min_shifted(m, hh, dy, dx)
        fin = np.isfinite(m)
        drops.append(np.where(fin, np.where(ok, height, 0) - np.where(fin, m, 0), 0.0))
    third = n_directions // 3
    best = None
    for a in range(third):
        d = np.minimum(np.minimum(drops[a], drops[a + third]), drops[a + 2 * third])
        best = d if best is None else np.maximum(best, d)
    return np.where(ok, best, 0.0)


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
