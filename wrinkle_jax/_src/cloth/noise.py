"""The depth sensors' models, shared by both scene kinds: `KinectNoise` (Kinect v1, structured light:
depth error, projector shadows, grazing-angle dropouts, speckle holes, range limits) and `ToFNoise`
(a continuous-wave time-of-flight camera: multipath in folds, flying pixels at depth edges, amplitude-
dependent noise, low-signal and saturation holes). `apply_noise` applies either, chosen by its type;
both report the same hole codes (`HOLE_*`).

The Kinect v1 measures the disparity d (pixels) of its projected IR pattern between the IR camera and
the projector, a baseline b = 7.5 cm apart, and reports z = b f / d (Khoshelham and Elberink,
"Accuracy and resolution of Kinect depth data for indoor mapping applications", Sensors 2012).
Disparities are resolved in 1/8 pixel steps, so the depth step grows as z^2 / (8 b f) (1.8 mm at
0.75 m with f = 525 px), and so does the random error: sigma_z = z^2 sigma_d / (b f). sigma_d = 0.1 px
gives sigma_z = 1.43 mm at 0.75 m, the axial noise Nguyen, Izadi and Lovell measured there ("Modeling
Kinect sensor noise for improved 3D reconstruction and tracking", 3DIMPVT 2012: 1.2 mm + 1.9 mm
(z - 0.4 m)^2 for surfaces facing the sensor). The disparity is matched over a correlation window, so
neighbouring pixels' errors are correlated (`correlation_px`). Holes: points the projector cannot
light (shadows behind steep folds, on the side away from the projector), surfaces seen or lit at
grazing angles (the pattern smears; Nguyen et al. find the noise growing sharply past 70 degrees),
small speckle blobs where the pattern is not matched, and the range limits.

One implementation serves both renderers: the cloth renderer (`render.py`) uses `KinectNoise()`, the
procedural sample scenes (`wrinkle_jax._src.scenes`) use `SAMPLE_SCENE_NOISE`, the simpler model they
were made with (Gaussian axial error, smooth hole ramps, a one-sided loss on flanks turned away from
the projector, a few elliptic dropout blobs). Each renderer describes its frame as a `SensorView`.

All pixel lengths are given at the sensor's native 640 px width and scaled with the image.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy import ndimage

from .imaging import smootherstep

# Surface kinds of the ray caster (kernels/render.py).
NONE, TABLE, CLOTH = 0, 1, 2

# Hole causes in RenderedScene.holes and Scene.holes (the sample scenes' dropout blobs are speckle).
HOLE_NONE = 0
HOLE_SPECKLE = 1
HOLE_SHADOW = 2
HOLE_GRAZING = 3
HOLE_RANGE = 4
HOLE_NAMES = {HOLE_NONE: "valid", HOLE_SPECKLE: "speckle", HOLE_SHADOW: "projector shadow",
              HOLE_GRAZING: "grazing angle", HOLE_RANGE: "out of range / no surface"}

RGB_SIGMA = 1.5 / 255.0  # Gaussian pixel noise of the colour camera, on [0, 1] sRGB values

_CHOICES = {"depth_error": ("disparity", "axial"), "ramp": ("linear", "smooth"), "speckle": ("field", "blobs")}


@dataclasses.dataclass(frozen=True)
class KinectNoise:
    """Parameters of the Kinect v1 depth model (defaults: see the module docstring for sources).

    Attributes:
        baseline: projector offset along the camera's +x axis, metres (Kinect v1: 7.5 cm).
        disparity_sigma: random disparity error, pixels at 640 px width (0.1 -> 1.43 mm at 0.75 m).
        disparity_step: disparity quantisation, pixels at 640 px width (Kinect v1: 1/8); 0: none.
        correlation_px: sigma (pixels at 640 px width) of the Gaussian that correlates the disparity
            error between neighbours (the matching window); 0: independent pixels. The per-pixel sigma
            stays `disparity_sigma`.
        round_mm: report whole millimetres, as the Kinect's uint16 output does.
        shadows: holes where the projector cannot see the surface point.
        grazing_deg: (start, end): a surface whose normal is this far from the camera or projector ray
            loses its depth with a probability rising from 0 at start to 1 at end.
        speckle_fraction: fraction of the pixels lost in small speckle blobs (``speckle="field"``).
        speckle_px: blob size (sigma of the smoothed random field), pixels at 640 px width.
        min_range, max_range: metres; depth outside is a hole (Kinect v1: about 0.4 to 4 m).
        depth_error: "disparity" (the disparity model above) or "axial": Gaussian depth error of
            sigma `axial_sigma` (z / 0.75 m)^2, independent per pixel, drawn after the holes.
        axial_sigma: the axial error's sigma at 0.75 m, metres.
        ramp: how a hole's probability rises between its start and end angle: "linear" or "smooth"
            (smootherstep).
        flank_deg: (start, end) or None: flanks whose normal leans away from the projector
            (`SensorView.away`) lose depth with a probability rising from start to end degrees between
            the normal and the projector ray (the pattern is stretched there); a projector shadow.
        speckle: "field" (the top `speckle_fraction` of a smoothed random field, under every other
            cause) or "blobs": a few elliptic blobs anywhere, over every other cause but the range.
        speckle_blobs: (least, most) blobs with ``speckle="blobs"``.
        speckle_blob_px: semi-axes drawn in this range, pixels at 640 px width (plus half a pixel).
    """

    baseline: float = 0.075
    disparity_sigma: float = 0.1
    disparity_step: float = 0.125
    correlation_px: float = 1.0
    round_mm: bool = True
    shadows: bool = True
    grazing_deg: tuple[float, float] = (70.0, 85.0)
    speckle_fraction: float = 0.003
    speckle_px: float = 1.5
    min_range: float = 0.4
    max_range: float = 4.0
    depth_error: str = "disparity"
    axial_sigma: float = 0.0015
    ramp: str = "linear"
    flank_deg: tuple[float, float] | None = None
    speckle: str = "field"
    speckle_blobs: tuple[int, int] = (3, 8)
    speckle_blob_px: tuple[float, float] = (1.5, 5.0)

    def __post_init__(self):
        for name in ("baseline", "disparity_sigma", "disparity_step", "correlation_px", "speckle_fraction",
                     "speckle_px", "min_range", "max_range", "axial_sigma"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"KinectNoise.{name} must be a finite number >= 0, got {v!r}.")
        if self.baseline <= 0:
            raise ValueError(f"KinectNoise.baseline must be > 0 metres, got {self.baseline}.")
        if not self.speckle_fraction < 1:
            raise ValueError(f"KinectNoise.speckle_fraction must be in [0, 1), got {self.speckle_fraction}.")
        for name in ("grazing_deg", "flank_deg"):
            g = getattr(self, name)
            if g is None and name == "flank_deg":
                continue
            if not (0 <= g[0] < g[1] <= 90):
                raise ValueError(f"KinectNoise.{name} must be (start, end) with 0 <= start < end <= 90, "
                                 f"got {g}.")
        if not self.min_range < self.max_range:
            raise ValueError(f"KinectNoise needs min_range < max_range, got {self.min_range}, {self.max_range}.")
        for name, choices in _CHOICES.items():
            if getattr(self, name) not in choices:
                raise ValueError(f"KinectNoise.{name} must be one of {choices}, got {getattr(self, name)!r}.")
        lo, hi = self.speckle_blobs
        if not 0 <= lo <= hi:
            raise ValueError(f"KinectNoise.speckle_blobs must be (least, most) with 0 <= least <= most, "
                             f"got {self.speckle_blobs}.")

    def depth_sigma(self, z, fx_native=525.0):
        """Random depth error (metres) at depth z for a surface facing the sensor, before quantisation."""
        return np.asarray(z, np.float64) ** 2 * self.disparity_sigma / (self.baseline * fx_native)

    def depth_step(self, z, fx_native=525.0):
        """Depth quantisation step (metres) at depth z."""
        return np.asarray(z, np.float64) ** 2 * self.disparity_step / (self.baseline * fx_native)


# The model of the procedural sample scenes (their depth and holes are made with it, bit for bit).
SAMPLE_SCENE_NOISE = KinectNoise(disparity_step=0.0, min_range=0.0, depth_error="axial", ramp="smooth",
                                 flank_deg=(50.0, 70.0), speckle="blobs")


def noise_model(noise, default):
    """A renderer's `noise` argument as a sensor model: True -> `default`, False or None -> None (no
    noise), a `KinectNoise` or `ToFNoise` -> itself."""
    if isinstance(noise, (KinectNoise, ToFNoise)):
        return noise
    if noise is None or isinstance(noise, (bool, np.bool_)):
        return default if noise else None
    raise TypeError(f"noise must be True, False, a KinectNoise or a ToFNoise, got {type(noise).__name__}.")


@dataclasses.dataclass(frozen=True, eq=False)
class SensorView:
    """A noise-free frame as the depth model needs it. Every array is [H, W], camera frame.

    Attributes:
        depth: true depth along the optical axis, metres; 0 where the ray meets no surface.
        cos_camera: cosine of the angle between the surface normal and the ray to the camera.
        cos_projector: the same for the ray to the projector.
        projector_shadow: bool, the projector cannot see the pixel's surface point.
        away: bool, the normal leans away from the projector (read with `KinectNoise.flank_deg`).
        sampled: bool, the pixels that draw a chance of a grazing or flank hole (in row-major order);
            None: all of them.
    """

    depth: np.ndarray
    cos_camera: np.ndarray
    cos_projector: np.ndarray
    projector_shadow: np.ndarray
    away: np.ndarray
    sampled: np.ndarray | None = None


def incidence_cosines(true_depth, cam_normals, intrinsics, baseline):
    """(cos_camera, cos_projector) float32 [H, W] of a depth image and its camera-frame unit normals."""
    h, w = true_depth.shape
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    f32 = np.float32
    zs32 = np.where(true_depth > 0, true_depth.astype(np.float64), 1.0).astype(f32)
    px = ((np.arange(w, dtype=f32) - f32(cx)) / f32(fx))[None, :] * zs32
    py = ((np.arange(h, dtype=f32) - f32(cy)) / f32(fy))[:, None] * zs32
    n = cam_normals.astype(f32)
    n_dot_p = n[..., 0] * px + n[..., 1] * py + n[..., 2] * zs32
    cos_cam = -n_dot_p / np.sqrt(px * px + py * py + zs32 * zs32)
    qx = f32(baseline) - px  # towards the projector at (b, 0, 0)
    cos_proj = (n[..., 0] * qx - n[..., 1] * py - n[..., 2] * zs32) / np.sqrt(qx * qx + py * py + zs32 * zs32)
    return cos_cam, cos_proj


def add_pixel_noise(img, rng):
    """Add the colour camera's Gaussian pixel noise (`RGB_SIGMA`) to `img` (float32 sRGB in [0, 1]), in
    place; returns it."""
    img += np.float32(RGB_SIGMA) * rng.standard_normal(img.shape, dtype=np.float32)
    return img


def _ramp(angle, limits, kind):
    """Probability rising from 0 at limits[0] to 1 at limits[1] degrees."""
    x = (angle - limits[0]) / (limits[1] - limits[0])
    return np.clip(x, 0.0, 1.0) if kind == "linear" else smootherstep(x)


def _angle(cos):
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def _unit_noise(rng, shape, sigma):
    """Gaussian white noise smoothed by a Gaussian of `sigma` px, rescaled to unit per-pixel std."""
    white = rng.standard_normal(shape)
    if sigma <= 0:
        return white
    delta = np.zeros((int(8 * sigma) * 2 + 1,) * 2)
    delta[delta.shape[0] // 2, delta.shape[1] // 2] = 1.0
    norm = math.sqrt(float((ndimage.gaussian_filter(delta, sigma) ** 2).sum()))
    return ndimage.gaussian_filter(white, sigma, mode="reflect") / norm


def _disparity_depth(z, f_native, scale, noise, rng):
    """Depth (metres) after the disparity error and its quantisation."""
    zs = np.where(z > 0, z, 1.0)
    d = noise.baseline * f_native / zs
    if noise.disparity_sigma > 0:
        d = d + noise.disparity_sigma * _unit_noise(rng, z.shape, noise.correlation_px * scale)
    else:
        rng.standard_normal(z.shape)  # keep the stream aligned whatever the options
    if noise.disparity_step > 0:
        d = np.round(d / noise.disparity_step) * noise.disparity_step
    return noise.baseline * f_native / np.maximum(d, 1e-6)


def _axial_depth(z, noise, rng):
    sigma = noise.axial_sigma * (z / 0.75) ** 2
    return z + sigma * rng.standard_normal(z.shape)


def _chance_holes(view, noise, rng):
    """(flank, grazing): bool [H, W] holes drawn pixel by pixel from their angle's probability."""
    sel = view.sampled
    pick = (lambda a: a) if sel is None else (lambda a: a[sel])
    cos_cam, cos_proj = pick(view.cos_camera), pick(view.cos_projector)
    flank = None
    if noise.flank_deg is not None:
        p_flank = np.where(pick(view.away), _ramp(_angle(cos_proj), noise.flank_deg, noise.ramp), 0.0)
        flank = rng.random(cos_cam.shape) < p_flank
    p_graze = _ramp(_angle(np.minimum(cos_cam, cos_proj)), noise.grazing_deg, noise.ramp)
    grazing = rng.random(cos_cam.shape) < p_graze
    if sel is not None:
        flank = None if flank is None else _scatter(flank, sel)
        grazing = _scatter(grazing, sel)
    return flank, grazing


def _scatter(values, sel):
    out = np.zeros(sel.shape, bool)
    out[sel] = values
    return out


def _speckle_field(rng, shape, noise, scale):
    if noise.speckle_fraction <= 0:
        return np.zeros(shape, bool)
    field = _unit_noise(rng, shape, noise.speckle_px * scale)
    return field > np.quantile(field, 1.0 - noise.speckle_fraction)


def _speckle_blobs(rng, shape, noise, scale):
    """A few small elliptic blobs anywhere in the image."""
    hgt, wid = shape
    out = np.zeros(shape, bool)
    lo, hi = noise.speckle_blobs
    for _ in range(int(rng.integers(lo, hi + 1))):
        r0, c0 = rng.uniform(0, hgt), rng.uniform(0, wid)
        ra, rb = rng.uniform(*noise.speckle_blob_px, size=2) * scale + 0.5
        th = rng.uniform(0, math.pi)
        rmax = int(math.ceil(max(ra, rb)))
        i0, i1 = max(0, int(r0) - rmax), min(hgt, int(r0) + rmax + 2)
        j0, j1 = max(0, int(c0) - rmax), min(wid, int(c0) + rmax + 2)
        dy, dx = np.mgrid[i0:i1, j0:j1]
        dy, dx = dy - r0, dx - c0
        u = (dx * math.cos(th) + dy * math.sin(th)) / ra
        v = (-dx * math.sin(th) + dy * math.cos(th)) / rb
        out[i0:i1, j0:j1] |= u * u + v * v <= 1.0
    return out


def apply_kinect_noise(view: SensorView, intrinsics, noise: KinectNoise, rng):
    """The Kinect model on a noise-free frame: (depth [H, W] float32 metres, 0 at holes; holes uint8).

    Args:
        view: the frame (`SensorView`).
        intrinsics: (fx, fy, cx, cy) of the image.
        noise: the parameters.
        rng: numpy Generator; drawn in this order: the disparity error ("disparity"), the flank and
            grazing chances, the speckle, the axial error ("axial").

    Hole causes, the later winning: field speckle, grazing, flank, projector shadow, blobs, range.
    """
    h, w = view.depth.shape
    scale = w / 640.0
    z = view.depth.astype(np.float64)
    surf = z > 0
    if noise.depth_error == "disparity":
        depth = _disparity_depth(z, float(intrinsics[0]) / scale, scale, noise, rng)
    flank, grazing = _chance_holes(view, noise, rng)
    if noise.speckle == "field":
        speckle = _speckle_field(rng, (h, w), noise, scale)
    else:
        speckle = _speckle_blobs(rng, (h, w), noise, scale)
    if noise.depth_error == "axial":
        depth = _axial_depth(z, noise, rng)
    if noise.round_mm:
        depth = np.round(depth * 1000.0) / 1000.0

    holes = np.zeros((h, w), np.uint8)
    if noise.speckle == "field":
        holes[speckle] = HOLE_SPECKLE
    holes[surf & grazing] = HOLE_GRAZING
    if flank is not None:
        holes[surf & flank] = HOLE_SHADOW
    if noise.shadows:
        holes[surf & view.projector_shadow] = HOLE_SHADOW
    if noise.speckle == "blobs":
        holes[speckle] = HOLE_SPECKLE
    holes[~surf | (z < noise.min_range) | (z > noise.max_range)] = HOLE_RANGE
    depth = np.where(holes == HOLE_NONE, depth, 0.0).astype(np.float32)
    return depth, holes


# ----------------------------------------------------------------------------------------------------
# Time of flight


@dataclasses.dataclass(frozen=True)
class ToFNoise:
    """Parameters of the continuous-wave time-of-flight depth model (a Kinect v2-like camera).

    The illuminator sits at the lens (coaxial), so there are no projector shadows, and the return's
    amplitude is a = cos(angle to the camera ray) (ref_depth / z)^2 (a Lambertian surface of uniform
    albedo; 1 facing the camera at ref_depth). The model, in the order it is applied:

    1. Multipath: light that reaches a pixel's surface point by way of another part of the surface
       travels further, so concave regions (the valleys between folds, the corner where a fold meets
       the table) read too far. The bias is `multipath_gain` times the concavity: how far the point
       lies behind its neighbourhood's mean depth (a Gaussian of `multipath_radius` metres, the
       mean of a plane being the plane itself), 0 on convex and flat surfaces.
    2. Flying pixels: a pixel whose footprint straddles a depth discontinuity (a jump of more than
       `flying_jump` metres to one of its 8 neighbours) mixes the two returns and reports a depth in
       between: with probability `flying_prob`, z + w (z_neighbour - z) with w ~ U(0, 1), towards the
       neighbour of the largest jump.
    3. Axial noise: Gaussian, independent per pixel, sigma = axial_sigma / sqrt(a) (shot-noise limited:
       sigma grows as 1 / sqrt(amplitude), i.e. linearly with depth and as 1 / sqrt(cos) at grazing
       angles), capped at `max_sigma`.
    4. Holes: low signal (a below `low_signal[1]`: the hole probability rises linearly to 1 at
       `low_signal[0]`; grazing angles, far surfaces) -> HOLE_GRAZING; saturation (a above
       `saturation`: close, facing surfaces) and the range limits -> HOLE_RANGE; `dropout_fraction`
       of isolated pixels -> HOLE_SPECKLE.

    Attributes:
        axial_sigma: metres, the axial noise facing the camera at ref_depth.
        ref_depth: metres, where the amplitude is 1.
        max_sigma: metres, cap of the axial noise.
        multipath_gain: depth bias per metre of concavity (0: no multipath).
        multipath_radius: metres, the scale (Gaussian sigma on the surface) of the interreflections.
        flying_jump: metres, a depth jump to a neighbour above this makes a mixed pixel.
        flying_prob: chance that a pixel at such a jump reports a mixed depth.
        low_signal: (all lost, none lost) amplitudes of the low-signal hole ramp.
        saturation: amplitude above which the pixel saturates (a hole); inf: never.
        dropout_fraction: fraction of isolated pixels lost anywhere.
        min_range, max_range: metres; depth outside is a hole (Kinect v2: 0.5 to 4.5 m).
        round_mm: report whole millimetres (uint16 output).
    """

    axial_sigma: float = 0.0015
    ref_depth: float = 1.0
    max_sigma: float = 0.02
    multipath_gain: float = 0.5
    multipath_radius: float = 0.01
    flying_jump: float = 0.01
    flying_prob: float = 0.7
    low_signal: tuple[float, float] = (0.04, 0.2)
    saturation: float = 4.0
    dropout_fraction: float = 0.001
    min_range: float = 0.5
    max_range: float = 4.5
    round_mm: bool = True

    def __post_init__(self):
        for name in ("axial_sigma", "ref_depth", "max_sigma", "multipath_gain", "multipath_radius", "flying_jump",
                     "flying_prob", "dropout_fraction", "min_range", "max_range"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"ToFNoise.{name} must be a finite number >= 0, got {v!r}.")
        for name in ("ref_depth", "flying_jump", "multipath_radius"):
            if getattr(self, name) <= 0:
                raise ValueError(f"ToFNoise.{name} must be > 0, got {getattr(self, name)}.")
        if not (self.flying_prob <= 1 and self.dropout_fraction < 1):
            raise ValueError(f"ToFNoise.flying_prob must be in [0, 1] and dropout_fraction in [0, 1), got "
                             f"{self.flying_prob}, {self.dropout_fraction}.")
        lo, hi = self.low_signal
        if not 0 <= lo < hi:
            raise ValueError(f"ToFNoise.low_signal must be (all lost, none lost) with 0 <= first < second, "
                             f"got {self.low_signal}.")
        if not (isinstance(self.saturation, (int, float)) and self.saturation > hi):
            raise ValueError(f"ToFNoise.saturation must be a number above low_signal[1] = {hi} (inf: never), "
                             f"got {self.saturation!r}.")
        if not self.min_range < self.max_range:
            raise ValueError(f"ToFNoise needs min_range < max_range, got {self.min_range}, {self.max_range}.")

    @property
    def baseline(self) -> float:
        """The illuminator's offset from the lens: 0 (coaxial), so the renderer's projector is the camera."""
        return 0.0

    def amplitude(self, z, cos_camera):
        """Relative return amplitude at depth z (metres) and incidence cosine."""
        z = np.asarray(z, np.float64)
        return np.clip(cos_camera, 0.0, 1.0) * (self.ref_depth / np.where(z > 0, z, np.inf)) ** 2

    def depth_sigma(self, z, cos_camera=1.0):
        """Axial noise (metres) at depth z and incidence cosine."""
        a = self.amplitude(z, cos_camera)
        return np.minimum(self.axial_sigma / np.sqrt(np.maximum(a, 1e-12)), self.max_sigma)


def _fill_nearest(z, valid):
    """z with every invalid pixel set to its nearest valid one's value."""
    if valid.all() or not valid.any():
        return z
    idx = ndimage.distance_transform_edt(~valid, return_distances=False, return_indices=True)
    return z[tuple(idx)]


def tof_concavity(z, fx, radius):
    """Concavity (metres, >= 0) of a depth image: how far each point lies behind the Gaussian mean of
    its neighbourhood (sigma `radius` metres, in pixels at the median depth). The image is padded by
    odd reflection, so a plane's mean is the plane itself up to the image border; 0 where z is 0."""
    surf = z > 0
    if not surf.any():
        return np.zeros_like(z)
    sigma = float(radius * fx / np.median(z[surf]))
    filled = _fill_nearest(z, surf)
    pad = int(math.ceil(3 * sigma)) + 1
    padded = np.pad(filled, pad, mode="reflect", reflect_type="odd")
    mean = ndimage.gaussian_filter(padded, sigma, truncate=3.0)[pad:-pad, pad:-pad]
    return np.where(surf, np.maximum(filled - mean, 0.0), 0.0)


def _flying_pixels(z, surf, noise, rng):
    """Depth with mixed pixels at discontinuities, and the bool map of the pixels mixed."""
    h, w = z.shape
    zp = np.pad(np.where(surf, z, np.nan), 1, constant_values=np.nan)
    best = np.zeros((h, w))
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            if dr or dc:
                d = zp[1 + dr:1 + dr + h, 1 + dc:1 + dc + w] - z
                d = np.where(np.isfinite(d), d, 0.0)
                best = np.where(np.abs(d) > np.abs(best), d, best)
    edge = surf & (np.abs(best) > noise.flying_jump)
    u, wgt = rng.random((h, w)), rng.random((h, w))
    mixed = edge & (u < noise.flying_prob)
    return np.where(mixed, z + wgt * best, z), mixed


def apply_tof_noise(view: SensorView, intrinsics, noise: ToFNoise, rng):
    """The time-of-flight model on a noise-free frame: (depth [H, W] float32 metres, 0 at holes; holes
    uint8, the Kinect model's codes). `view.cos_projector`, `projector_shadow` and `away` are not read
    (the illuminator is coaxial); pixels outside `view.sampled` are taken to face the camera.

    rng draws, in this order: the flying pixels (chance, weight), the axial noise, the low-signal
    chance, the dropouts. Hole causes, the later winning: dropout, low signal, saturation and range.
    """
    h, w = view.depth.shape
    z = view.depth.astype(np.float64)
    surf = z > 0
    depth = z
    if noise.multipath_gain > 0:
        depth = depth + noise.multipath_gain * tof_concavity(z, float(intrinsics[0]), noise.multipath_radius)
    depth, _ = _flying_pixels(depth, surf, noise, rng)
    # Pixels outside `view.sampled` carry no incidence angle; they face the camera (the sample scenes' table).
    cos_cam = np.where(surf, view.cos_camera if view.sampled is None else np.where(view.sampled, view.cos_camera, 1.0),
                       0.0)
    sigma = noise.depth_sigma(z, cos_cam)
    depth = depth + np.where(surf, sigma, 0.0) * rng.standard_normal((h, w))
    amp = noise.amplitude(z, cos_cam)
    lo, hi = noise.low_signal
    low = rng.random((h, w)) < np.clip((hi - amp) / (hi - lo), 0.0, 1.0)
    dropout = rng.random((h, w)) < noise.dropout_fraction
    if noise.round_mm:
        depth = np.round(depth * 1000.0) / 1000.0
    holes = np.zeros((h, w), np.uint8)
    holes[dropout] = HOLE_SPECKLE
    holes[surf & low] = HOLE_GRAZING
    holes[~surf | (amp > noise.saturation) | (depth < noise.min_range) | (depth > noise.max_range)] = HOLE_RANGE
    return np.where(holes == HOLE_NONE, depth, 0.0).astype(np.float32), holes


def apply_noise(view: SensorView, intrinsics, noise, rng):
    """The sensor model `noise` (a `KinectNoise` or a `ToFNoise`) on a noise-free frame: (depth float32
    metres, 0 at holes; holes uint8 `HOLE_*`). The one application path of both renderers."""
    if isinstance(noise, KinectNoise):
        return apply_kinect_noise(view, intrinsics, noise, rng)
    if isinstance(noise, ToFNoise):
        return apply_tof_noise(view, intrinsics, noise, rng)
    raise TypeError(f"noise must be a KinectNoise or a ToFNoise, got {type(noise).__name__}.")


SENSORS = {"kinect_v1": KinectNoise, "tof": ToFNoise}
