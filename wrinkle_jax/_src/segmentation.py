"""Cloth segmentation: colour thresholding against the table, or height above the fitted table plane.

The paper segments its red towel "using a simple color thresholding procedure" (paper section 2);
``segment_cloth_rgb`` is such a procedure. ``segment_cloth_depth`` needs no colour: it fits the table
plane by RANSAC and keeps what rises above it.

Plane convention: a plane is ``(n, d)`` with unit normal ``n`` pointing towards the camera (the camera,
at the origin, is on the positive side, so ``d > 0`` is its height above the plane). The signed height
of a camera-frame point ``p`` above the table is ``n . p + d``: positive for cloth, about 0 on the
table, negative below it.
"""
from __future__ import annotations

import inspect
import math
import warnings
from typing import Any

import numpy as np
from scipy import ndimage
from skimage import color, filters, measure, morphology

from .reference import camera as _camera
from .validation import check_intrinsics

COLOUR_SPACES = ("lab", "luv", "rgb")

_MIN_BAND_POINTS = 50


# ----------------------------------------------------------------------------------------------------
# Colour


def segment_cloth_rgb(rgb, *, depth=None, intrinsics=None, depth_unit=None, colour_space: str = "lab",
                      lightness_weight: float = 0.5, threshold: float | None = None,
                      border: float = 0.05, opening_radius: int = 2, closing_radius: int = 4,
                      min_size: int = 500, fill_holes: bool = True) -> np.ndarray:
    """Segment the cloth from a table of uniform colour by colour thresholding.

    The table colour is the median colour of the image's border band (the cloth lies inside the
    view). Each pixel's distance from it in ``colour_space`` is thresholded (Otsu's threshold unless
    ``threshold`` is given); an opening removes speckle, a closing bridges small gaps, the largest
    connected component is kept and its holes are filled.

    Args:
      rgb: [H, W, 3] colour image, uint8 (0..255) or float in [0, 1].
      depth: optional [H, W] depth (float metres or uint16 millimetres) registered to ``rgb``. When
        given, only border pixels that lie on the fitted table plane (within 4 mm) set the table
        colour, so a cloth that reaches the border does not bias it.
      intrinsics: (fx, fy, cx, cy) for ``depth``; None means the Kinect v1 default scaled to the image.
      depth_unit: metres per stored unit of ``depth`` (None: 0.001 for integers, 1.0 for floats).
      colour_space: one of ``COLOUR_SPACES``: "lab" (CIE L*a*b*, default), "luv" or "rgb".
      lightness_weight: weight of the lightness channel (L*) in the distance for "lab" and "luv";
        below 1 makes the distance less sensitive to shading. Ignored for "rgb".
      threshold: colour distance above which a pixel is cloth (Delta E units for "lab"/"luv", [0, 1]
        units for "rgb"); None means Otsu's threshold on the distance image.
      border: width of the border band as a fraction of min(H, W), in (0, 0.5).
      opening_radius: radius in pixels of the disk for the opening (0 disables it).
      closing_radius: radius in pixels of the disk for the closing (0 disables it).
      min_size: a largest component with fewer pixels than this means no cloth: the mask is empty.
      fill_holes: fill the holes of the kept component.

    Returns:
      [H, W] bool mask, True on the cloth.

    Raises:
      ValueError: ``rgb`` of the wrong rank or channel count, ``depth`` of another size, bad options.
      TypeError: ``rgb`` or ``depth`` of an unsupported dtype.

    Example:
      >>> from wrinkle_jax._src import scenes
      >>> s = scenes.sample_scene("default", shape=(240, 320))
      >>> m = segment_cloth_rgb(s.rgb)
      >>> bool((m & s.mask).sum() / (m | s.mask).sum() > 0.9)
      True
    """
    img = _check_rgb(rgb)
    hw = img.shape[:2]
    if not isinstance(colour_space, str) or colour_space not in COLOUR_SPACES:
        raise ValueError(f"colour_space must be one of {COLOUR_SPACES}, got {colour_space!r}")
    lightness_weight = _check_float("lightness_weight", lightness_weight, lo=0.0)
    border = _check_fraction("border", border)
    if threshold is not None:
        threshold = _check_float("threshold", threshold, lo=0.0)
    opening_radius = _check_int("opening_radius", opening_radius)
    closing_radius = _check_int("closing_radius", closing_radius)
    min_size = _check_int("min_size", min_size)

    pts = None if depth is None else _points_from_depth(depth, intrinsics, name="depth", hw=hw, depth_unit=depth_unit)
    return _segment_rgb(img, pts, colour_space=colour_space, lightness_weight=lightness_weight, threshold=threshold,
                        border=border, opening_radius=opening_radius, closing_radius=closing_radius,
                        min_size=min_size, fill_holes=fill_holes)


def segment_rgb_points(rgb, points) -> np.ndarray:
    """`segment_cloth_rgb` with its default options, the table colour's plane fitted to camera-frame
    points [H, W, 3] in metres (NaN where invalid), e.g. those of a validated frame."""
    defaults = {k: p.default for k, p in inspect.signature(segment_cloth_rgb).parameters.items()
                if p.kind is p.KEYWORD_ONLY and k not in ("depth", "intrinsics", "depth_unit")}
    return _segment_rgb(_check_rgb(rgb), points, **defaults)


def _segment_rgb(img, pts, *, colour_space, lightness_weight, threshold, border, opening_radius, closing_radius,
                 min_size, fill_holes):
    """segment_cloth_rgb of a checked image [H, W, 3] in [0, 1] and points (None: no depth) in metres."""
    hw = img.shape[:2]
    if colour_space == "lab":
        feats = color.rgb2lab(img)
    elif colour_space == "luv":
        feats = color.rgb2luv(img)
    else:
        feats = img.astype(np.float64)
    if colour_space != "rgb":
        feats = feats * np.array([lightness_weight, 1.0, 1.0])

    band = _border_band(hw, border, border)
    if pts is not None:
        valid = np.isfinite(pts[..., 2])
        if valid.sum() >= 3:
            plane = fit_table_plane(pts)
            on_table = np.abs(height_above_plane(pts, plane)) < 0.004
            if (band & on_table).sum() >= _MIN_BAND_POINTS:
                band = band & on_table
    reference = np.median(feats[band], axis=0)
    dist = np.sqrt(np.sum((feats - reference) ** 2, axis=-1))

    if threshold is None:
        threshold = float(filters.threshold_otsu(dist)) if np.ptp(dist) > 0 else math.inf
    return _clean_mask(dist > threshold, opening_radius, closing_radius, min_size, fill_holes)


def check_rgb_image(rgb) -> np.ndarray:
    """The colour image as a NumPy array, unchanged, once it is [H, W, 3] (at least 3x3), uint8 or a
    finite float in [0, 1]; a clear error otherwise. Shared by every segmentation path (NumPy and JAX)."""
    if not hasattr(rgb, "shape") or not hasattr(rgb, "dtype"):
        try:
            rgb = np.asarray(rgb)
        except Exception:
            raise TypeError(f"rgb must be an array [H, W, 3], got {type(rgb).__name__}") from None
    arr = np.asarray(rgb)
    if arr.ndim != 3 or arr.shape[-1] != 3:
        raise ValueError(
            f"rgb must be [H, W, 3] (uint8, or float in [0, 1]), got shape {arr.shape}. "
            "Drop an alpha channel with rgb[..., :3]; stack a grey image to 3 channels.")
    if arr.shape[0] < 3 or arr.shape[1] < 3:
        raise ValueError(f"rgb must be at least 3x3 pixels, got {arr.shape[0]}x{arr.shape[1]}")
    if arr.dtype == np.uint8:
        return arr
    if arr.dtype.kind == "f":
        if not np.all(np.isfinite(arr)):
            raise ValueError("rgb holds NaN or inf; a float rgb must be finite, in [0, 1]")
        lo, hi = float(arr.min()), float(arr.max())
        if lo < 0.0 or hi > 1.0:
            raise ValueError(
                f"float rgb must be in [0, 1], got values in [{lo:g}, {hi:g}]; "
                "for 0..255 values pass uint8 (rgb.astype(np.uint8)) or divide by 255")
        return arr
    raise TypeError(f"rgb must be uint8 (0..255) or float in [0, 1], got dtype {arr.dtype}")


def _check_rgb(rgb) -> np.ndarray:
    """check_rgb_image, then float64 in [0, 1] (uint8 / 255)."""
    arr = check_rgb_image(rgb)
    return arr.astype(np.float64) / 255.0 if arr.dtype == np.uint8 else arr.astype(np.float64)


# ----------------------------------------------------------------------------------------------------
# Table plane


def fit_table_plane(points, *, valid=None, threshold: float = 0.004, iterations: int = 200,
                    seed: int = 0, border: float = 0.1) -> tuple[np.ndarray, float]:
    """Fit the table plane to an organized point cloud by RANSAC, then least squares on the inliers.

    RANSAC runs on the points of the image's border band first, where the table is visible around a
    cloth lying inside the view. If that band holds fewer than 50 valid points, or its best plane
    explains less than half of them, RANSAC runs on all valid points instead. The plane is then
    refined by a total-least-squares fit (SVD) to the inliers, twice.

    Args:
      points: [H, W, 3] camera-frame points in metres (OpenCV frame), NaN where invalid.
      valid: optional [H, W] bool; False excludes a point.
      threshold: inlier distance from the plane in metres.
      iterations: the most RANSAC hypotheses (``skimage.measure.ransac``'s ``max_trials``; it stops
        sooner once a better plane than the best so far is improbable).
      seed: seed of the RANSAC sampling (the result is deterministic given it).
      border: width of the border band as a fraction of the image height and width, in (0, 0.5).

    Returns:
      (normal, offset): normal a float64 [3] unit vector pointing towards the camera, offset a float
      (the camera's height above the plane, > 0), such that the plane is n . p + d = 0 and the height
      of a point above the table is n . p + d.

    Raises:
      ValueError: ``points`` not [H, W, 3], ``valid`` of another size, fewer than 3 valid points, or
        bad options.
      TypeError: ``points`` not a float array.
    """
    pts = _check_points(points)
    hw = pts.shape[:2]
    threshold = _check_float("threshold", threshold, lo=0.0, strict=True)
    iterations = _check_int("iterations", iterations, minimum=1)
    border = _check_fraction("border", border)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be an int, got {type(seed).__name__}")
    ok = np.all(np.isfinite(pts), axis=-1)
    if valid is not None:
        valid = np.asarray(valid)
        if valid.shape != hw:
            raise ValueError(f"valid must be a bool array of shape {hw}, got {valid.shape}")
        ok &= valid.astype(bool)
    if ok.sum() < 3:
        raise ValueError(f"fit_table_plane needs at least 3 valid points, got {int(ok.sum())}")
    rng = np.random.default_rng(seed)
    band = ok & _border_band(hw, border, border)
    cand = pts[band].astype(np.float64)
    fit = None
    if len(cand) >= _MIN_BAND_POINTS:
        fit = _ransac(cand, threshold, iterations, rng)
        if fit is not None and fit[2] < 0.5:
            fit = None
    if fit is None:
        cand = pts[ok].astype(np.float64)
        fit = _ransac(cand, threshold, iterations, rng)
    if fit is None:
        raise ValueError("fit_table_plane: the valid points are collinear or coincide; no plane fits")
    n, d, _ = fit
    for _ in range(2):
        inl = cand[np.abs(cand @ n + d) < threshold]
        if len(inl) < 3:
            break
        n, d = _lstsq_plane(inl)
    if d < 0:
        n, d = -n, -d
    return n, float(d)


class _PlaneModel:
    """skimage.measure.ransac's model of a plane n . p + d = 0 (|n| = 1): the plane through three
    points, or the total-least-squares plane of more; falsy where the points do not span a plane."""

    def __init__(self, normal=None, offset=0.0):
        self.normal, self.offset = normal, offset

    def __bool__(self):
        return self.normal is not None

    @classmethod
    def from_estimate(cls, p):
        if len(p) == 3:
            nrm = np.cross(p[1] - p[0], p[2] - p[0])
            length = np.linalg.norm(nrm)
            if not length > 1e-12:
                return cls()
            nrm = nrm / length
            return cls(nrm, float(-nrm @ p[0]))
        return cls(*_lstsq_plane(p))

    def residuals(self, p):
        return p @ self.normal + self.offset


def _ransac(p, threshold, iterations, rng):
    """Best plane (n, d, inlier fraction) by skimage's RANSAC over 3-point hypotheses, on a subset of
    at most 4000 points (the consensus of each hypothesis is counted there)."""
    sub = p if len(p) <= 4000 else p[rng.choice(len(p), 4000, replace=False)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "No inliers found": reported as None below
        model, inliers = measure.ransac(sub, _PlaneModel, min_samples=3, residual_threshold=threshold,
                                        max_trials=iterations, rng=rng)
    if not model or inliers is None:
        return None
    return model.normal, float(model.offset), float(np.count_nonzero(inliers)) / len(sub)


def _lstsq_plane(p):
    c = p.mean(axis=0)
    _, _, vt = np.linalg.svd(p - c, full_matrices=False)
    n = vt[-1]
    return n, float(-n @ c)


def height_above_plane(points, plane) -> np.ndarray:
    """Signed height of each point above a plane (n, d): n . p + d, in metres.

    Args:
      points: [H, W, 3] (or [..., 3]) camera-frame points in metres, NaN where invalid.
      plane: (normal [3], offset) as ``fit_table_plane`` returns; the normal need not be unit length
        (it is normalised, the offset with it).

    Returns:
      [H, W] float (the points' float dtype), positive towards the camera, NaN where a point is NaN.

    Raises:
      ValueError: ``points`` without a last axis of 3, or a bad plane.
    """
    pts = np.asarray(points)
    if pts.ndim < 1 or pts.shape[-1] != 3:
        raise ValueError(f"points must be [..., 3] (e.g. [H, W, 3]), got shape {pts.shape}")
    if pts.dtype.kind != "f":
        raise TypeError(f"points must be a float array in metres, got dtype {pts.dtype}")
    n, d = _check_plane(plane)
    out = pts.astype(np.float64) @ n + d
    return out.astype(pts.dtype)


def _check_plane(plane):
    try:
        n, d = plane
        n = np.asarray(n, dtype=np.float64).reshape(-1)
        d = float(d)
    except (TypeError, ValueError):
        raise ValueError(f"plane must be (normal [3], offset), got {plane!r}") from None
    length = float(np.linalg.norm(n)) if n.shape == (3,) else 0.0
    if n.shape != (3,) or not math.isfinite(d) or not math.isfinite(length) or length == 0.0:
        raise ValueError(f"plane must be (normal [3] nonzero finite, offset finite), got {plane!r}")
    return n / length, d / length


# ----------------------------------------------------------------------------------------------------
# Depth


def segment_cloth_depth(depth_m, intrinsics=None, *, depth_unit=None, min_height: float = 0.006,
                        edge_height: float = 0.0015, smooth_sigma: float = 2.0, plane=None,
                        opening_radius: int = 2, closing_radius: int = 4, min_size: int = 500,
                        fill_holes: bool = True) -> np.ndarray:
    """Segment the cloth as what rises above the table plane.

    The table plane is fitted (``fit_table_plane``) unless given; the height above it is smoothed by a
    normalized Gaussian convolution that ignores invalid pixels (a towel is about 3 mm thick and the
    Kinect's depth noise about 1.5 mm at 0.75 m, so one pixel's height cannot tell thin cloth from
    table, an average over a few pixels can; a pixel without depth takes the average of its valid
    neighbours where they carry a quarter of the kernel's weight). Pixels whose smoothed height
    exceeds ``edge_height`` are candidate cloth; after an opening and a closing, the largest connected
    component that somewhere rises above ``min_height`` is kept (the largest component at all if none
    does, e.g. a flat towel), and its holes are filled: holes in the depth inside the cloth belong to
    the cloth.

    Args:
      depth_m: [H, W] depth, float metres (0, negative, NaN or inf = invalid) or uint16 millimetres.
      intrinsics: (fx, fy, cx, cy); None means the Kinect v1 default scaled to the image.
      depth_unit: metres per stored unit (None: 0.001 for uint16, 1.0 for floats).
      min_height: metres; the kept component must reach this smoothed height somewhere, if any does.
      edge_height: metres; the smoothed-height threshold that sets the cloth's extent (about half the
        cloth thickness puts the boundary at the cloth edge).
      smooth_sigma: Gaussian sigma in pixels of the height smoothing (0 disables it).
      plane: optional (normal, offset) of the table, as ``fit_table_plane`` returns.
      opening_radius, closing_radius, fill_holes: as ``segment_cloth_rgb``.
      min_size: a kept component with fewer pixels than this means no cloth: the mask is empty.

    Returns:
      [H, W] bool mask, True on the cloth.

    Raises:
      ValueError: ``depth_m`` not [H, W] or without valid pixels, bad intrinsics or options.
      TypeError: ``depth_m`` of an unsupported dtype (integers must be uint16 millimetres).

    Example:
      >>> from wrinkle_jax._src import scenes
      >>> s = scenes.sample_scene("default", shape=(240, 320))
      >>> m = segment_cloth_depth(s.depth, s.intrinsics)
      >>> bool((m & s.mask).sum() / (m | s.mask).sum() > 0.85)
      True
    """
    pts = _points_from_depth(depth_m, intrinsics, name="depth_m", depth_unit=depth_unit)
    return _segment_points(pts, min_height=min_height, edge_height=edge_height, smooth_sigma=smooth_sigma,
                           plane=plane, opening_radius=opening_radius, closing_radius=closing_radius,
                           min_size=min_size, fill_holes=fill_holes)


def segment_cloth_points(points) -> np.ndarray:
    """`segment_cloth_depth` with its default options, on camera-frame points [H, W, 3] in metres
    (NaN where invalid), e.g. those of a validated frame."""
    defaults = {k: p.default for k, p in inspect.signature(segment_cloth_depth).parameters.items()
                if p.kind is p.KEYWORD_ONLY and k != "depth_unit"}  # the points are in metres already
    return _segment_points(points, **defaults)


def _segment_points(pts, *, min_height, edge_height, smooth_sigma, plane, opening_radius, closing_radius, min_size,
                    fill_holes):
    min_height = _check_float("min_height", min_height, lo=0.0)
    edge_height = _check_float("edge_height", edge_height, lo=0.0)
    smooth_sigma = _check_float("smooth_sigma", smooth_sigma, lo=0.0)
    opening_radius = _check_int("opening_radius", opening_radius)
    closing_radius = _check_int("closing_radius", closing_radius)
    min_size = _check_int("min_size", min_size)
    valid = np.isfinite(pts[..., 2])
    if plane is None:
        plane = fit_table_plane(pts)
    h = np.where(valid, height_above_plane(pts, plane).astype(np.float64), 0.0)
    if smooth_sigma > 0:
        w = ndimage.gaussian_filter(valid.astype(np.float64), smooth_sigma, mode="nearest")
        hs = ndimage.gaussian_filter(h, smooth_sigma, mode="nearest") / np.maximum(w, 1e-6)
        # a hole pixel takes the height its valid neighbours give it, where they carry enough weight;
        # so holes at the cloth's edge (shadows beside a lifted corner) join the cloth as well
        known = valid | (w > 0.25)
    else:
        hs, known = h, valid
    raised = known & (hs > edge_height)
    return _clean_mask(raised, opening_radius, closing_radius, min_size, fill_holes,
                       prefer=valid & (hs > min_height))


# ----------------------------------------------------------------------------------------------------
# Shared helpers


def _points_from_depth(depth, intrinsics, *, name="depth", hw=None, depth_unit=None) -> np.ndarray:
    """[H, W, 3] camera-frame points in metres from float-metre or uint16-mm depth; NaN where invalid."""
    if not hasattr(depth, "shape") or not hasattr(depth, "dtype"):
        depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f"{name} must be [H, W], got shape {tuple(depth.shape)}")
    if hw is not None and tuple(depth.shape) != tuple(hw):
        raise ValueError(f"{name} must have the rgb's size {tuple(hw)}, got {tuple(depth.shape)}")
    _check_depth(np.asarray(depth), name)
    intr = check_intrinsics(intrinsics, depth.shape)
    from . import units
    from .frame import _in_metres_or_raw

    unit = units.check_depth_unit(depth_unit, depth.dtype)
    units.check_plausible(np.asarray(depth), unit, depth_unit is not None)
    depth = _in_metres_or_raw(np.asarray(depth), np.dtype(depth.dtype), unit)
    z, valid = _camera.depth_to_metres(np.asarray(depth))
    pts = _camera.depth_to_points(z, valid, intr)
    return np.where(valid[..., None], pts, np.nan).astype(z.dtype)


def _check_depth(depth: np.ndarray, name: str) -> None:
    # validation.check_depth's rules, without its JAX tracer check (this module stays NumPy-only)
    if depth.dtype.kind in "iub" and depth.dtype != np.uint16:
        raise TypeError(f"integer {name} must be uint16 millimetres (as a Kinect gives), got "
                        f"{depth.dtype}. Convert to float metres (depth / 1000.0) or to uint16.")
    if depth.dtype.kind not in "uf":
        raise TypeError(f"{name} must be float metres or uint16 millimetres, got dtype {depth.dtype}")
    if min(depth.shape) < 3:
        raise ValueError(f"{name} must be at least 3x3 pixels, got {depth.shape[0]}x{depth.shape[1]}")
    ok = (depth > 0) & np.isfinite(depth) if depth.dtype.kind == "f" else depth > 0
    if not ok.any():
        raise ValueError(f"{name} has no valid pixel: every value is 0, negative, NaN or inf. Check "
                         "the units (metres or uint16 millimetres) and that the sensor saw the scene.")


def _clean_mask(mask, opening_radius, closing_radius, min_size, fill_holes, prefer=None):
    """Opening, closing, keep the largest component (of those touching ``prefer``, if any), fill holes."""
    if opening_radius > 0:
        mask = ndimage.binary_opening(mask, structure=morphology.disk(opening_radius))
    if closing_radius > 0:
        # pad so that the closing's erosion does not eat cloth that touches the image border
        r = closing_radius
        padded = np.pad(mask, r, mode="edge")
        mask = ndimage.binary_closing(padded, structure=morphology.disk(r))[r:-r, r:-r]
    labels = measure.label(mask, connectivity=1)
    if labels.max() == 0:
        return np.zeros(mask.shape, dtype=bool)
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    if prefer is not None:
        touching = np.zeros_like(sizes, dtype=bool)
        touching[np.unique(labels[prefer & (labels > 0)])] = True
        touching[0] = False
        if touching.any():
            sizes = np.where(touching, sizes, 0)
    best = int(np.argmax(sizes))
    if sizes[best] < min_size:
        return np.zeros(mask.shape, dtype=bool)
    out = labels == best
    if fill_holes:
        out = ndimage.binary_fill_holes(out)
    return out


def _border_band(hw, frac_h, frac_w):
    h, w = hw
    bh = max(1, int(round(frac_h * h)))
    bw = max(1, int(round(frac_w * w)))
    band = np.zeros(hw, dtype=bool)
    band[:bh] = band[-bh:] = True
    band[:, :bw] = band[:, -bw:] = True
    return band


def _check_points(points) -> np.ndarray:
    pts = np.asarray(points)
    if pts.ndim != 3 or pts.shape[-1] != 3:
        raise ValueError(f"points must be [H, W, 3] in metres, got shape {pts.shape}")
    if pts.dtype.kind != "f":
        raise TypeError(f"points must be a float array in metres, got dtype {pts.dtype}")
    return pts


def _check_float(name: str, value: Any, *, lo: float | None = None, strict: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a number, got {type(value).__name__} {value!r}") from None
    if isinstance(value, bool) or not math.isfinite(v):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    if lo is not None and (v < lo or (strict and v == lo)):
        raise ValueError(f"{name} must be {'>' if strict else '>='} {lo}, got {value!r}")
    return v


def _check_int(name: str, value: Any, *, minimum: int = 0) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or int(value) < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")
    return int(value)


def _check_fraction(name: str, value: Any) -> float:
    v = _check_float(name, value)
    if not 0.0 < v < 0.5:
        raise ValueError(f"{name} must be a fraction of the image size in (0, 0.5), got {value!r}")
    return v
