"""A Kinect v1 depth noise model: disparity noise and quantisation, projector shadows, grazing-angle
dropouts, speckle holes, range limits.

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

All pixel lengths are given at the sensor's native 640 px width and scaled with the image.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy import ndimage

# Surface kinds of the ray caster (kernels/render.py).
NONE, TABLE, CLOTH = 0, 1, 2

# Hole causes in RenderedScene.holes.
HOLE_NONE = 0
HOLE_SPECKLE = 1
HOLE_SHADOW = 2
HOLE_GRAZING = 3
HOLE_RANGE = 4
HOLE_NAMES = {HOLE_NONE: "valid", HOLE_SPECKLE: "speckle", HOLE_SHADOW: "projector shadow",
              HOLE_GRAZING: "grazing angle", HOLE_RANGE: "out of range / no surface"}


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
            loses its depth with a probability rising linearly from 0 at start to 1 at end.
        speckle_fraction: fraction of the pixels lost in small speckle blobs.
        speckle_px: blob size (sigma of the smoothed random field), pixels at 640 px width.
        min_range, max_range: metres; depth outside is a hole (Kinect v1: about 0.4 to 4 m).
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

    def __post_init__(self):
        for name in ("baseline", "disparity_sigma", "disparity_step", "correlation_px", "speckle_fraction",
                     "speckle_px", "min_range", "max_range"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"KinectNoise.{name} must be a finite number >= 0, got {v!r}.")
        if self.baseline <= 0:
            raise ValueError(f"KinectNoise.baseline must be > 0 metres, got {self.baseline}.")
        if not self.speckle_fraction < 1:
            raise ValueError(f"KinectNoise.speckle_fraction must be in [0, 1), got {self.speckle_fraction}.")
        g0, g1 = self.grazing_deg
        if not (0 <= g0 < g1 <= 90):
            raise ValueError(f"KinectNoise.grazing_deg must be (start, end) with 0 <= start < end <= 90, "
                             f"got {self.grazing_deg}.")
        if not self.min_range < self.max_range:
            raise ValueError(f"KinectNoise needs min_range < max_range, got {self.min_range}, {self.max_range}.")

    def depth_sigma(self, z, fx_native=525.0):
        """Random depth error (metres) at depth z for a surface facing the sensor, before quantisation."""
        return np.asarray(z, np.float64) ** 2 * self.disparity_sigma / (self.baseline * fx_native)

    def depth_step(self, z, fx_native=525.0):
        """Depth quantisation step (metres) at depth z."""
        return np.asarray(z, np.float64) ** 2 * self.disparity_step / (self.baseline * fx_native)


def _unit_noise(rng, shape, sigma):
    """Gaussian white noise smoothed by a Gaussian of `sigma` px, rescaled to unit per-pixel std."""
    white = rng.standard_normal(shape)
    if sigma <= 0:
        return white
    delta = np.zeros((int(8 * sigma) * 2 + 1,) * 2)
    delta[delta.shape[0] // 2, delta.shape[1] // 2] = 1.0
    norm = math.sqrt(float((ndimage.gaussian_filter(delta, sigma) ** 2).sum()))
    return ndimage.gaussian_filter(white, sigma, mode="reflect") / norm


def apply_kinect_noise(true_depth, kind, cam_normals, proj_shadow, intrinsics, noise: KinectNoise, rng):
    """The Kinect model on a noise-free render: (depth [H, W] float32 metres, 0 at holes; holes uint8).

    Args:
        true_depth: [H, W] noise-free depth along the optical axis, metres (0: no surface).
        kind: [H, W] surface kind (NONE, TABLE, CLOTH).
        cam_normals: [H, W, 3] unit normals in the camera frame, facing the camera.
        proj_shadow: [H, W] bool, the projector cannot see the pixel's surface point.
        intrinsics: (fx, fy, cx, cy) of the image.
        noise: the parameters.
        rng: numpy Generator.
    """
    h, w = true_depth.shape
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    scale = w / 640.0
    f_native = fx / scale  # disparities are measured on the 640-wide IR image
    z = true_depth.astype(np.float64)
    surf = (kind != NONE) & (z > 0)
    holes = np.zeros((h, w), np.uint8)

    zs = np.where(surf, z, 1.0)
    d = noise.baseline * f_native / zs
    if noise.disparity_sigma > 0:
        d = d + noise.disparity_sigma * _unit_noise(rng, (h, w), noise.correlation_px * scale)
    else:
        rng.standard_normal((h, w))  # keep the stream aligned whatever the options
    if noise.disparity_step > 0:
        d = np.round(d / noise.disparity_step) * noise.disparity_step
    depth = noise.baseline * f_native / np.maximum(d, 1e-6)
    if noise.round_mm:
        depth = np.round(depth * 1000.0) / 1000.0

    # grazing angles, to the camera and to the projector
    f32 = np.float32
    zs32 = zs.astype(f32)
    px = ((np.arange(w, dtype=f32) - f32(cx)) / f32(fx))[None, :] * zs32
    py = ((np.arange(h, dtype=f32) - f32(cy)) / f32(fy))[:, None] * zs32
    n = cam_normals.astype(f32)
    n_dot_p = n[..., 0] * px + n[..., 1] * py + n[..., 2] * zs32
    cos_cam = -n_dot_p / np.sqrt(px * px + py * py + zs32 * zs32)
    qx = f32(noise.baseline) - px  # towards the projector at (b, 0, 0)
    cos_proj = (n[..., 0] * qx - n[..., 1] * py - n[..., 2] * zs32) / np.sqrt(qx * qx + py * py + zs32 * zs32)
    cos = np.minimum(cos_cam, cos_proj)
    ang = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    g0, g1 = noise.grazing_deg
    p_graze = np.clip((ang - g0) / (g1 - g0), 0.0, 1.0)
    grazing = surf & (rng.random((h, w)) < p_graze)

    if noise.speckle_fraction > 0:
        field = _unit_noise(rng, (h, w), noise.speckle_px * scale)
        speckle = field > np.quantile(field, 1.0 - noise.speckle_fraction)
    else:
        speckle = np.zeros((h, w), bool)

    holes[speckle] = HOLE_SPECKLE
    holes[grazing] = HOLE_GRAZING
    if noise.shadows:
        holes[surf & proj_shadow] = HOLE_SHADOW
    holes[~surf | (z < noise.min_range) | (z > noise.max_range)] = HOLE_RANGE
    depth = np.where(holes == HOLE_NONE, depth, 0.0).astype(np.float32)
    return depth, holes
