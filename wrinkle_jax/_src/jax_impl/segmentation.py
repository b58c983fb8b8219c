"""Cloth segmentation and the table plane, JAX: `segmentation.py`'s defaults as one traceable program.

The NumPy module `wrinkle_jax._src.segmentation` is the specification; this one mirrors its default
path (the colour mask in CIE L*a*b*, the depth mask, the RANSAC table plane) with static shapes, so
`select_grasp` runs it on the backend's device:

- colour: skimage's `rgb2lab` formulas, the border band's median colour, Otsu's threshold on a
  256-bin histogram of the distance (as `skimage.filters.threshold_otsu`);
- cleaning: binary opening and closing with disks as shifted ANDs and ORs (scipy's border rules:
  outside is background; the closing runs on the edge-padded mask), then the largest 4-connected
  component by label propagation (each pixel takes its neighbours' smallest label, labels hook
  their roots and jump to their labels' labels until nothing changes), labels being the smallest
  flat index of the component, so ties go to the first component in raster order as in
  `skimage.measure.label`; holes filled as the background not connected to the border;
- plane: RANSAC with a fixed number of 3-point hypotheses drawn from fixed random numbers (a seed;
  the consensus counted on a subset drawn with replacement), the best plane refitted by total least squares on
  its inliers (the eigenvector of the smallest eigenvalue of their covariance), then twice more on
  the inliers among all candidates, as `fit_table_plane` does.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from skimage import morphology
from skimage.color import colorconv

from .loops import until_unchanged
from .order import nanmedian

_SUBSET = 4000
_MIN_BAND_POINTS = 50


# ----------------------------------------------------------------------------------------- colour


def _linear(c):
    """sRGB -> linear (skimage.color.rgb2xyz's companding)."""
    return np.where(c > 0.04045, ((c + 0.055) / 1.055) ** 2.4, c / 12.92) if isinstance(c, np.ndarray) else \
        jnp.where(c > 0.04045, ((c + 0.055) / 1.055) ** 2.4, c / 12.92)


def rgb_to_lab(img):
    """[H, W, 3] uint8, or float in [0, 1] -> CIE L*a*b* (D65, 2 degrees) float32, as skimage.color.rgb2lab.

    uint8 channels are companded by a 256-entry table made in float64 (no power per pixel)."""
    if img.dtype == jnp.uint8:
        table = jnp.asarray(_linear(np.arange(256) / 255.0), jnp.float32)
        lin = [table[img[..., i]] for i in range(3)]
    else:
        lin = [_linear(img[..., i]) for i in range(3)]
    mat = colorconv.xyz_from_rgb
    white = colorconv.xyz_tristimulus_values(illuminant="D65", observer="2")
    arr = [(lin[0] * float(mat[i, 0]) + lin[1] * float(mat[i, 1]) + lin[2] * float(mat[i, 2])) / float(white[i])
           for i in range(3)]
    # x, y, z made by a loop over the three planes (lax.map), so they exist as arrays: fused into the
    # stack below, XLA evaluates them per output channel, five cube roots a pixel instead of three.
    x, y, z = jax.lax.map(lambda a: jnp.where(a > 0.008856, jnp.cbrt(a), 7.787 * a + 16.0 / 116.0), jnp.stack(arr))
    return jnp.stack([116.0 * y - 16.0, 500.0 * (x - y), 200.0 * (y - z)], axis=-1)


# Double-single arithmetic (a value as hi + lo, two float32s: about 48 bits), by the error-free
# transformations of Dekker and Knuth, for Otsu's argmax below.


def _two_sum(a, b):
    s = a + b
    bb = s - a
    return s, (a - (s - bb)) + (b - bb)


def _split(a):
    c = 4097.0 * a
    hi = c - (c - a)
    return hi, a - hi


def _ds_mul(a, b):
    p = a[0] * b[0]
    (ah, al), (bh, bl) = _split(a[0]), _split(b[0])
    e = ((ah * bh - p) + ah * bl + al * bh) + al * bl
    return _two_sum(p, e + (a[0] * b[1] + a[1] * b[0]))


def _ds_sub(a, b):
    s, e = _two_sum(a[0], -b[0])
    return _two_sum(s, e + (a[1] - b[1]))


def _ds_div(a, b):
    q1 = a[0] / b[0]
    r = _ds_sub(a, _ds_mul((q1, jnp.zeros_like(q1)), b))
    return _two_sum(q1, r[0] / b[0])


def _ds_int(x):
    """An int32 array (|x| < 2^31) as an exact double-single value."""
    low = jnp.bitwise_and(x, 4095)
    return _two_sum((x - low).astype(jnp.float32), low.astype(jnp.float32))  # normalised: |lo| <= ulp(hi) / 2


def otsu_threshold(x, nbins=256):
    """skimage.filters.threshold_otsu of x (any shape) on nbins bins over [min, max].

    With uniform bins the between-class variance is step^2 (N S1 - S1_total w1)^2 / (w1 w2), S1 the
    cumulative sum of count x bin index: its argmax depends on the integer counts alone. The maximum
    is flat (neighbouring bins agree to about 1e-7 relative), below float32's resolution, so the
    variance is taken in double-single arithmetic."""
    x = x.reshape(-1)
    lo, hi = jnp.min(x), jnp.max(x)
    edges = jnp.linspace(lo, hi, nbins + 1).astype(x.dtype)
    idx = jnp.clip(jnp.searchsorted(edges, x, side="right") - 1, 0, nbins - 1)
    counts = jnp.zeros(nbins, jnp.int32).at[idx].add(1)
    centers = (edges[:-1] + edges[1:]) / 2
    w1 = jnp.cumsum(counts)
    s1 = jnp.cumsum(counts * jnp.arange(nbins, dtype=jnp.int32))
    n, s_tot = w1[-1], s1[-1]
    w1, s1 = w1[:-1], s1[:-1]
    w2 = n - w1
    num = _ds_sub(_ds_mul(_ds_int(jnp.full_like(s1, n)), _ds_int(s1)),
                  _ds_mul(_ds_int(jnp.full_like(w1, s_tot)), _ds_int(w1)))
    den = _ds_mul(_ds_int(jnp.maximum(w1, 1)), _ds_int(jnp.maximum(w2, 1)))
    var_hi, var_lo = _ds_div(_ds_mul(num, num), den)
    # threshold_otsu trims empty bins at both ends first: positions outside stay out of the argmax
    nonzero = counts > 0
    first = jnp.argmax(nonzero)
    last = nbins - 1 - jnp.argmax(nonzero[::-1])
    k = jnp.arange(nbins - 1)
    inside = (k >= first) & (k < last) & (w1 > 0) & (w2 > 0)
    var_hi = jnp.where(inside, var_hi, -jnp.inf)
    top = inside & (var_hi == jnp.max(var_hi))
    best = jnp.argmax(jnp.where(top, var_lo, -jnp.inf))
    return jnp.where(hi > lo, centers[best], jnp.inf)


def border_band(hw, frac):
    """The reference's border band as a NumPy bool array (static: it depends on the shape only)."""
    h, w = hw
    bh, bw = max(1, int(round(frac * h))), max(1, int(round(frac * w)))
    band = np.zeros(hw, dtype=bool)
    band[:bh] = band[-bh:] = True
    band[:, :bw] = band[:, -bw:] = True
    return band


def colour_mask(rgb, pts, *, lightness_weight=0.5, border=0.05, opening_radius=2, closing_radius=4,
                min_size=500):
    """`segment_cloth_rgb(rgb, depth=...)` with colour_space "lab" and its defaults.

    rgb: [H, W, 3] uint8, or float in [0, 1]; pts: [H, W, 3] camera-frame points, NaN where invalid.
    """
    dist = colour_distance(rgb, pts, lightness_weight=lightness_weight, border=border)
    return clean_mask(dist > otsu_threshold(dist), opening_radius, closing_radius, min_size, True)


def colour_distance(rgb, pts, *, lightness_weight=0.5, border=0.05):
    """Each pixel's distance in weighted Lab to the table's colour (the median of the border band's table
    pixels): what `colour_mask` thresholds by Otsu before its clean-up."""
    hw = rgb.shape[:2]
    rows, cols = np.nonzero(border_band(hw, border))
    valid = jnp.isfinite(pts[..., 2])
    n, d, ok = fit_plane(pts, valid)
    on_table = (jnp.abs(height_above(pts, n, d)) < 0.004) & valid
    use_table = ok & (jnp.sum(valid) >= 3) & (jnp.sum(on_table[rows, cols]) >= _MIN_BAND_POINTS)
    keep = jnp.where(use_table, on_table[rows, cols], True)
    # The distance and its threshold in float64, as the reference: a pixel's class is a comparison
    # with a histogram bin's centre, and float32 colours moved pixels across bin edges.
    feats = rgb_to_lab(rgb) * jnp.asarray([lightness_weight, 1.0, 1.0], jnp.float32)
    band_feats = jnp.where(keep[:, None], feats[rows, cols], jnp.nan)
    reference = jax.vmap(nanmedian, in_axes=1)(band_feats)
    return jnp.sqrt(jnp.sum((feats - reference) ** 2, axis=-1))


# ------------------------------------------------------------------------------------ morphology


def _shift(a, dr, dc, fill):
    """out[r, c] = a[r + dr, c + dc], fill outside."""
    h, w = a.shape
    p = jnp.pad(a, ((max(0, -dr), max(0, dr)), (max(0, -dc), max(0, dc))), constant_values=fill)
    r0, c0 = max(0, dr), max(0, dc)
    return p[r0 : r0 + h, c0 : c0 + w]


def _disk_rows(radius):
    """The disk's rows as (row offset, half-width), as skimage.morphology.disk draws it."""
    disk = morphology.disk(radius)
    return [(r - radius, int(disk[r].sum()) // 2) for r in range(disk.shape[0]) if disk[r].any()]


def _disk_filter(mask, radius, erosion):
    """AND (erosion) or OR (dilation) of mask over the disk around each pixel, outside background.

    The disk is a union of centred row segments: a 1-D min / max filter along the rows per
    half-width (`lax.reduce_window`), then the rows' shifts combined (49 shifted copies for radius 4
    otherwise)."""
    h, w = mask.shape
    rows = _disk_rows(radius)
    m = jnp.pad(mask.astype(jnp.uint8), ((radius, radius), (radius, radius)))
    op, init = (jax.lax.min, jnp.uint8(1)) if erosion else (jax.lax.max, jnp.uint8(0))
    seg = {}
    for _, half in rows:
        if half not in seg:
            seg[half] = jax.lax.reduce_window(m[:, radius - half : radius + w + half], init, op, (1, 2 * half + 1),
                                              (1, 1), "VALID")  # [h + 2 radius, w]
    out = None
    for dr, half in rows:
        part = seg[half][radius + dr : radius + dr + h]
        out = part if out is None else op(out, part)
    return out.astype(bool)


def erode(mask, radius):
    """scipy.ndimage.binary_erosion with disk(radius), outside the image background."""
    return _disk_filter(mask, radius, True)


def dilate(mask, radius):
    """scipy.ndimage.binary_dilation with disk(radius) (symmetric), outside the image background."""
    return _disk_filter(mask, radius, False)


def components(fg, seeds=None):
    """4-connected components of fg: [H, W] int32 labels, 1 + the smallest flat index of the pixel's
    component (0 off fg; and 0 on any component holding a `seeds` pixel)."""
    h, w = fg.shape
    big = h * w + 1
    init = jnp.where(fg, jnp.arange(1, h * w + 1, dtype=jnp.int32).reshape(h, w), big)
    if seeds is not None:
        init = jnp.where(fg & seeds, 0, init)
    table0 = jnp.concatenate([jnp.zeros(1, jnp.int32), init.reshape(-1), jnp.full(1, big, jnp.int32)])

    def step(table):
        lab = table[1 : h * w + 1].reshape(h, w)
        m = lab
        for dr, dc in ((0, 1), (0, -1), (1, 0), (-1, 0)):
            m = jnp.where(fg, jnp.minimum(m, _shift(lab, dr, dc, big)), big)
        t = table.at[1 : h * w + 1].set(m.reshape(-1))
        # hook: a label's root takes the smaller label. Only where a neighbour's is smaller: a foreground
        # entry is never above its index (and off fg, m = lab = big hooks big onto itself), so the other
        # updates change nothing, and on a GPU they are atomics on a few addresses (the background's, a
        # grown component's root) that queue behind each other.
        hook = jnp.where(m < lab, lab, h * w + 2).reshape(-1)  # h * w + 2: out of range, dropped
        t = t.at[hook].min(m.reshape(-1), mode="drop")
        t = t[t]
        return t[t]

    table = until_unchanged(step, table0)
    lab = table[1 : h * w + 1].reshape(h, w)
    return jnp.where(fg & (lab < big), lab, 0)


def clean_mask(mask, opening_radius, closing_radius, min_size, fill_holes, prefer=None):
    """`segmentation._clean_mask`: opening, closing, the largest component (of those touching prefer,
    if any does), holes filled; empty if that component has fewer than min_size pixels."""
    h, w = mask.shape
    if opening_radius > 0:
        mask = dilate(erode(mask, opening_radius), opening_radius)
    if closing_radius > 0:
        r = closing_radius
        padded = jnp.pad(mask, r, mode="edge")
        mask = erode(dilate(padded, r), r)[r:-r, r:-r]
    lab = components(mask).reshape(-1)
    # the background (label 0) counts nowhere: its updates are dropped, not queued on one address
    sizes = jnp.zeros(h * w + 1, jnp.int32).at[jnp.where(lab > 0, lab, h * w + 1)].add(1, mode="drop")
    if prefer is not None:
        touching = jnp.zeros(h * w + 1, bool).at[jnp.where(prefer.reshape(-1) & (lab > 0), lab, h * w + 1)].set(
            True, mode="drop")
        sizes = jnp.where(jnp.any(touching), jnp.where(touching, sizes, 0), sizes)
    best = jnp.argmax(sizes)
    out = ((lab == best) & (best > 0)).reshape(h, w)
    if fill_holes:
        edge = np.ones((h, w), bool)
        edge[1:-1, 1:-1] = False  # the image's border: background there is connected to the outside
        outside = components(~out, seeds=edge)
        out = out | (~out & (outside != 0))
    return out & (sizes[best] >= min_size)


# ------------------------------------------------------------------------------------------ plane


def _lstsq(p, w):
    """Total-least-squares plane (n, d) of the points p (3 component arrays [M]) with 0/1 weights w [M]."""
    s = jnp.maximum(jnp.sum(w), 1)
    c = [jnp.sum(a * w) / s for a in p]
    q = [(a - ca) for a, ca in zip(p, c)]
    cov = jnp.stack([jnp.stack([jnp.sum(q[i] * q[j] * w) for j in range(3)]) for i in range(3)])
    _, vecs = jnp.linalg.eigh(cov)
    n = vecs[:, 0]
    return n, -(n[0] * c[0] + n[1] * c[1] + n[2] * c[2])


def _height(p, n, d):
    return (p[0] * n[0] + p[1] * n[1]) + p[2] * n[2] + d


@functools.cache
def _draws(seed, iterations):
    """The RANSAC's random numbers, fixed by the seed: uniform [0, 1) positions of the subset's points
    among the candidates, and each hypothesis's three subset indices. Constants of the program (made
    once per seed), so no random-number generator is compiled into it."""
    rng = np.random.default_rng(seed)
    u = rng.random((2, _SUBSET))
    tri = rng.integers(0, _SUBSET, size=(2, iterations, 3))
    return u, tri.astype(np.int32)


def _ransac(p, ok, draws, threshold, iterations):
    """(n, d, inlier fraction, found) of the best 3-point plane of the ok points of p (3 arrays [M])."""
    u, tri_idx = draws
    cnt = jnp.sum(ok)
    cum = jnp.cumsum(ok.astype(jnp.int32))
    pos = jnp.minimum(jnp.floor(jnp.asarray(u, jnp.float32) * cnt).astype(jnp.int32), jnp.maximum(cnt - 1, 0))
    sub = jnp.stack(p, axis=-1)[jnp.searchsorted(cum, pos, side="right")]  # [S, 3]: the pos-th candidate
    tri = sub[jnp.asarray(tri_idx)]  # [I, 3, 3]
    nrm = jnp.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = jnp.linalg.norm(nrm, axis=-1)
    good = length > 1e-12
    nrm = nrm / jnp.where(good, length, 1)[:, None]
    off = -jnp.sum(nrm * tri[:, 0], axis=-1)
    inl = jnp.abs(sub @ nrm.T + off) < threshold  # [S, I]
    count = jnp.where(good, jnp.sum(inl, axis=0), -1)
    best = jnp.argmax(count)
    n, d = _lstsq([sub[:, i] for i in range(3)], inl[:, best].astype(sub.dtype))
    found = (count[best] >= 3) & (cnt >= 3)
    return n, d, count[best] / _SUBSET, found


def fit_plane(points, valid, *, threshold=0.004, iterations=200, seed=0, border=0.1):
    """`fit_table_plane(points, valid=valid)` with its defaults: (normal [3], offset, ok).

    points: [H, W, 3] metres (any value where not valid); valid: [H, W] bool. ok is False where the
    reference raises (fewer than 3 valid points, no plane found)."""
    hw = valid.shape
    ok = (valid & jnp.all(jnp.isfinite(points), axis=-1)).reshape(-1)
    p = [jnp.where(ok, points[..., i].reshape(-1), 0) for i in range(3)]  # component planes: see mean_curvature
    band = ok & jnp.asarray(border_band(hw, border)).reshape(-1)
    u, tri = _draws(seed, iterations)
    nb, db, frac, found_b = _ransac(p, band, (u[0], tri[0]), threshold, iterations)
    na, da, _, found_a = _ransac(p, ok, (u[1], tri[1]), threshold, iterations)
    use_band = (jnp.sum(band) >= _MIN_BAND_POINTS) & found_b & (frac >= 0.5)
    n, d = jnp.where(use_band, nb, na), jnp.where(use_band, db, da)
    cand = jnp.where(use_band, band, ok)
    for _ in range(2):
        inl = cand & (jnp.abs(_height(p, n, d)) < threshold)
        n2, d2 = _lstsq(p, inl.astype(p[0].dtype))
        more = jnp.sum(inl) >= 3
        n, d = jnp.where(more, n2, n), jnp.where(more, d2, d)
    flip = d < 0
    n, d = jnp.where(flip, -n, n), jnp.where(flip, -d, d)
    return n, d, (jnp.sum(ok) >= 3) & (use_band | found_a)


def height_above(points, n, d):
    """n . p + d of [H, W, 3] points, [H, W]."""
    return _height([points[..., i] for i in range(3)], n.astype(points.dtype), d.astype(points.dtype))


# ------------------------------------------------------------------------------------------ depth


@functools.cache
def _smooth_taps(sigma):
    """scipy.ndimage.gaussian_filter's taps (truncate 4)."""
    r = int(4.0 * sigma + 0.5)
    x = np.arange(-r, r + 1, dtype=np.float64)
    k = np.exp(-0.5 * (x / sigma) ** 2)
    return k / k.sum()


def _gaussian_nearest(img, sigma):
    """scipy.ndimage.gaussian_filter(img, sigma, mode="nearest") as two shifted-slice sums."""
    k = _smooth_taps(sigma)
    r = len(k) // 2
    out = img
    for axis in (0, 1):
        n = out.shape[axis]
        pad = [(r, r), (0, 0)] if axis == 0 else [(0, 0), (r, r)]
        p = jnp.pad(out, pad, mode="edge")
        acc = None
        for t in range(len(k)):
            term = jax.lax.slice_in_dim(p, t, t + n, axis=axis) * out.dtype.type(k[t])
            acc = term if acc is None else acc + term
        out = acc
    return out


def depth_mask(pts, *, min_height=0.006, edge_height=0.0015, smooth_sigma=2.0, opening_radius=2,
               closing_radius=4, min_size=500):
    """`segment_cloth_points(pts)`: the cloth as what rises above the fitted table plane."""
    valid = jnp.isfinite(pts[..., 2])
    n, d, _ = fit_plane(pts, valid)
    h = jnp.where(valid, height_above(jnp.where(valid[..., None], pts, 0), n, d), 0.0)
    w = _gaussian_nearest(valid.astype(pts.dtype), smooth_sigma)
    hs = _gaussian_nearest(h, smooth_sigma) / jnp.maximum(w, 1e-6)
    known = valid | (w > 0.25)
    raised = known & (hs > edge_height)
    prefer = valid & (hs > min_height)
    return clean_mask(raised, opening_radius, closing_radius, min_size, True, prefer=prefer)
