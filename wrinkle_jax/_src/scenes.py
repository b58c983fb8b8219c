"""Embedded procedural sample scenes: a towel on a table seen from above by a Kinect-like camera.

The scenes stand in for the paper's recordings (Ramisa et al. 2011, section 2): a small red towel on a flat
table of uniform colour, seen from a zenithal camera at about 0.75 m. They are rendered from an explicit
height field, so every scene carries its ground truth (cloth mask, true height above the table, the
table plane, the pixel positions of its wrinkles and folds and the cause of every depth hole).

Geometry (all lengths in metres):

* Camera: pinhole, OpenCV frame (x right, y down, z forward), Kinect v1 intrinsics scaled to the image
  (fx = 525 W/640, fy = 525 H/480, cx = 320 W/640 - 0.5, cy = 240 H/480 - 0.5); docs/conventions.md
  has the frame, units and angles every module follows.
* Table: a plane whose normal is tilted by a seeded 0.3 to 2 degrees from the optical axis; the optical
  axis meets it at ``distance``. ``Scene.table_plane`` is ``(n, d)`` with ``n`` the unit normal pointing
  towards the camera, so the height of a point ``p`` above the table is ``n . p + d`` (``d`` is the
  camera's height above the table).
* Towel: a seeded, slightly rotated rectangle of about 0.40 x 0.30 m and 3 mm thickness. Its height
  field is the layer count times the thickness (a fold doubles it, with a rounded loop of a few mm along
  the fold edge) plus wrinkles (Gaussian-profile ridges, bumps, plateaus) on top. The height field is
  sampled on a 1 mm grid in the towel's frame; every pixel ray is marched down to its first crossing
  with that surface, so occlusions come out right.

Sensor model when ``noise=True``: the package's Kinect v1 model (`cloth.noise.apply_kinect_noise`) with
the parameters `cloth.noise.SAMPLE_SCENE_NOISE`, a plain form of it (see Khoshelham and Elberink 2012):

* depth noise: Gaussian, sigma = 1.5 mm * (z / 0.75 m)^2, then rounding to integer millimetres;
* holes (depth 0), each recorded in ``Scene.holes``:
  - shadows (HOLE_SHADOW): the IR projector sits 7.5 cm along +x of the camera. Points it cannot see
    (found by marching from each point towards it) have no depth, and flanks turned away from it
    (normal leaning towards -x) lose depth with a probability rising from 0 to 1 as their angle to
    the projector ray goes from 50 to 70 degrees; so holes lie on the -x (left) side of steep flanks;
  - grazing angles (HOLE_GRAZING): probability rising from 0 at 70 degrees to 1 at 85 degrees between
    the surface normal and the camera or the projector ray, on either side;
  - a few (3 to 8) small elliptic dropout blobs anywhere (HOLE_SPECKLE, also named HOLE_DROPOUT),
    semi-axes 2 to 5.5 px.
* RGB (registered to the depth image, same pixel grid): a red towel on a light wood-coloured table,
  Lambertian shading from the true normals under a lamp above and to the left (ambient 0.35), soft
  cast shadows, a faint terry texture and a darker hem on the towel, a faint wood grain on the table,
  vignetting and a left-to-right light falloff, a slight optical blur, and with ``noise`` Gaussian
  pixel noise (sigma 1.5/255). Texture and shading do not depend on ``noise``.

Everything is a deterministic function of ``(name, seed, shape, distance, noise)``; the scene geometry
(in metres) depends only on ``(name, seed)``, so other shapes render the same towel at another
resolution.
"""
from __future__ import annotations

import dataclasses
import math
import zlib
from typing import Any

import numpy as np

from .cloth.imaging import check_image_shape
from .cloth.noise import (HOLE_GRAZING, HOLE_NONE, HOLE_SHADOW, HOLE_SPECKLE, SAMPLE_SCENE_NOISE, KinectNoise,
                          noise_model)
from .scenes_render import render
from .scenes_spec import build_spec
from .validation import Intrinsics

SCENE_NAMES = ("default", "center_wrinkle", "corner_wrinkle", "high_flat", "two_layers", "concave")

# Codes in Scene.holes: the Kinect model's hole causes (`cloth.noise`); the dropout blobs are speckle.
HOLE_DROPOUT = HOLE_SPECKLE
__all__ = ["SCENE_NAMES", "Scene", "sample_scene", "HOLE_NONE", "HOLE_SPECKLE", "HOLE_DROPOUT", "HOLE_SHADOW",
           "HOLE_GRAZING"]

_MIN_SIDE = 32


@dataclasses.dataclass(frozen=True, eq=False)
class Scene:
    """A rendered sample scene with its ground truth. Arrays are read-only.

    Attributes:
      depth: [H, W] uint16 depth in millimetres along the optical axis, 0 at holes (as a Kinect gives).
      rgb: [H, W, 3] uint8 sRGB colour image, registered to ``depth``.
      mask: [H, W] bool, True where the pixel sees the towel.
      height: [H, W] float32 true height in metres of the seen surface above the table plane; 0 on the
        table (so 0 wherever ``mask`` is False).
      intrinsics: ``Intrinsics(fx, fy, cx, cy)`` in pixels (a tuple), Kinect v1 scaled to the image.
      name: the variant, one of ``SCENE_NAMES``.
      seed: the seed it was drawn with.
      features: named features -> pixel positions (row, col) as ints, or lists of them. Every scene has
        ``"towel_center"``; the variants add ``"ridges"``, ``"corner_wrinkle"``, ``"fold"`` (default),
        ``"peak"`` (center_wrinkle), ``"corner_wrinkle"`` (corner_wrinkle), ``"plateau"`` and
        ``"wrinkle"`` (high_flat), ``"fold"`` and ``"wrinkles"`` (two_layers), ``"concavity"`` and
        ``"wrinkle"`` (concave). A position is where the camera sees the top of the feature.
      table_plane: ((nx, ny, nz), d): unit table normal pointing towards the camera and offset, so that
        height above the table = n . p + d for a camera-frame point p in metres.
      holes: [H, W] uint8 cause of each hole, the codes of `cloth.noise`: HOLE_NONE (0, valid depth),
        HOLE_SPECKLE (1, the dropout blobs; alias HOLE_DROPOUT), HOLE_SHADOW (2), HOLE_GRAZING (3).
        All zero when rendered with ``noise=False``.
    """

    depth: np.ndarray
    rgb: np.ndarray
    mask: np.ndarray
    height: np.ndarray
    intrinsics: Intrinsics
    name: str
    seed: int
    features: dict[str, Any]
    table_plane: tuple[tuple[float, float, float], float]
    holes: np.ndarray

    @property
    def depth_m(self) -> np.ndarray:
        """[H, W] float32 depth in metres, NaN at holes."""
        z = self.depth.astype(np.float32) / np.float32(1000.0)
        z[self.depth == 0] = np.nan
        return z

    @property
    def tilt_deg(self) -> float:
        """Angle in degrees between the table normal and the optical axis."""
        return math.degrees(math.acos(min(1.0, -self.table_plane[0][2])))


def sample_scene(name: str = "default", *, seed: int = 0, shape: tuple[int, int] = (480, 640),
                 distance: float = 0.75, noise: bool | KinectNoise = True) -> Scene:
    """Render a procedural towel-on-a-table scene as a Kinect-like camera sees it from above.

    Variants (after the paper's five experiments, plus the general case):

    * ``"default"``: three or four ridges (some curved), a wrinkle at one corner, another corner folded
      over (double layer with a rounded fold edge), large flat regions.
    * ``"center_wrinkle"``: one clear peak near the centre of an otherwise flat towel (two faint creases
      run out from it).
    * ``"corner_wrinkle"``: one wrinkle at a corner, flat elsewhere.
    * ``"high_flat"``: the highest point is a broad, almost flat plateau (a thick flat stack, about 4 cm
      high); a real wrinkle elsewhere is at least 8 mm lower.
    * ``"two_layers"``: about two thirds of the towel covered by a fold; two small wrinkles in the
      uncovered strip.
    * ``"concave"``: a bowl-like dent (about 1 cm deep) in a mound of cloth, next to a convex wrinkle.

    Args:
      name: one of ``SCENE_NAMES``.
      seed: integer seed; geometry depends on ``(name, seed)`` only, noise also on ``shape``.
      shape: (H, W), each at least 32.
      distance: metres from the camera to the table along the optical axis, in (0.3, 3].
      noise: True: the Kinect noise model of the sample scenes (`cloth.noise.SAMPLE_SCENE_NOISE`:
        depth noise, holes, RGB noise); a `KinectNoise`: that model (as `cloth.render` takes); False:
        none, the depth is the true depth rounded to millimetres and has no holes.

    Returns:
      A ``Scene``.

    Raises:
      ValueError: unknown ``name``, bad ``shape`` or ``distance``.
      TypeError: ``seed`` not an integer, ``noise`` neither a bool nor a ``KinectNoise``.

    Example:
      >>> scene = sample_scene("center_wrinkle", seed=1)
      >>> scene.depth.shape, scene.depth.dtype, scene.rgb.shape
      ((480, 640), dtype('uint16'), (480, 640, 3))
      >>> bool(scene.height[scene.mask].max() > 0.015)
      True
    """
    if not isinstance(name, str) or name not in SCENE_NAMES:
        raise ValueError(f"name must be one of {SCENE_NAMES}, got {name!r}")
    shape = check_image_shape(shape, _MIN_SIDE)
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be an int, got {type(seed).__name__}")
    seed = int(seed)
    try:
        distance = float(distance)
    except (TypeError, ValueError):
        raise ValueError(f"distance must be a number of metres, got {distance!r}") from None
    if not (0.3 < distance <= 3.0):
        raise ValueError(f"distance must be in (0.3, 3] metres, got {distance}")
    model = noise_model(noise, SAMPLE_SCENE_NOISE)

    key = [seed % 2**64, zlib.crc32(name.encode())]
    geo_rng = np.random.default_rng(key + [0])
    noise_rng = np.random.default_rng(key + [1, shape[0], shape[1]])
    # texture has its own stream, so that it is the same with and without noise
    texture_rng = np.random.default_rng(key + [2, shape[0], shape[1]])
    spec = build_spec(name, geo_rng)
    fields = render(spec, shape, distance, model, noise_rng, texture_rng)
    for v in fields.values():
        if isinstance(v, np.ndarray):
            v.flags.writeable = False
    return Scene(name=name, seed=seed, **fields)
