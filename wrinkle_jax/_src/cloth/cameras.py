"""Seeded camera variety for the scene families: height, tilt, tilt axis, image size
and depth sensor of each rendered view.

A `Camera` is drawn from a seed by `sample_camera`: height uniform in `CameraRanges.heights` (0.6 to
1.2 m), tilt from the vertical uniform in [0, `max_tilt`] (20 degrees), tilt axis uniform over the
circle, one of `shapes` (320 x 240 to 1280 x 960, 4:3 like the Kinect's IR image) and one of `sensors`
("kinect_v1": `KinectNoise`, "tof": `ToFNoise`). A tilted camera is aimed at the table's origin (the
towels' centre), as a camera mounted to look at the workspace is; the towel then stays in view at
every height and tilt. Intrinsics are the Kinect v1's scaled to the shape for both sensors, so the
field of view is the same and the sensors differ in their depth model only.

Seeds below `HELD_OUT_START` are for training and tuning; `HELD_OUT_SEEDS` is the test range
(`sample_camera(seed, held_out=True)` refuses a seed outside it and `held_out=False` one inside).
Each family may have its own `CameraRanges` (`FAMILY_RANGES`; larger cloths need a higher camera).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .imaging import check_image_shape
from .noise import SENSORS, KinectNoise, ToFNoise

HELD_OUT_START = 1_000_000
HELD_OUT_SEEDS = range(HELD_OUT_START, 2 * HELD_OUT_START)
SHAPES = ((240, 320), (480, 640), (720, 960), (960, 1280))


@dataclasses.dataclass(frozen=True)
class CameraRanges:
    """What `sample_camera` draws from.

    Attributes:
        heights: (low, high) metres of the camera above the table.
        max_tilt: degrees from the vertical, at most 20 (the renderer's limit).
        shapes: (H, W) image sizes, drawn with equal chance.
        sensors: names in `noise.SENSORS`, drawn with chances `sensor_weights` (None: equal).
    """

    heights: tuple[float, float] = (0.6, 1.2)
    max_tilt: float = 20.0
    shapes: tuple[tuple[int, int], ...] = SHAPES
    sensors: tuple[str, ...] = ("kinect_v1", "tof")
    sensor_weights: tuple[float, ...] | None = None

    def __post_init__(self):
        lo, hi = self.heights
        if not 0.3 <= lo <= hi <= 3.0:
            raise ValueError(f"CameraRanges.heights must be (low, high) with 0.3 <= low <= high <= 3 metres, "
                             f"got {self.heights}.")
        if not 0.0 <= self.max_tilt <= 20.0:
            raise ValueError(f"CameraRanges.max_tilt must be in [0, 20] degrees, got {self.max_tilt}.")
        if not self.shapes:
            raise ValueError("CameraRanges.shapes must name at least one (H, W).")
        for s in self.shapes:
            check_image_shape(s, 8)
        bad = [s for s in self.sensors if s not in SENSORS]
        if not self.sensors or bad:
            raise ValueError(f"CameraRanges.sensors must be names of {sorted(SENSORS)}, got {self.sensors}.")
        w = self.sensor_weights
        if w is not None and (len(w) != len(self.sensors) or min(w) < 0 or sum(w) <= 0):
            raise ValueError(f"CameraRanges.sensor_weights must be {len(self.sensors)} weights >= 0 with a "
                             f"positive sum, got {w}.")


# Larger cloths (60 x 80 cm) fill the view of a low camera: they start at 0.9 m.
FAMILY_RANGES = {"default": CameraRanges(), "large": CameraRanges(heights=(0.9, 1.2))}


@dataclasses.dataclass(frozen=True)
class Camera:
    """One view: where the camera is, what it sees with. `render(state, **camera.render_kwargs())`.

    Attributes:
        height: metres above the table.
        tilt_deg: optical axis from the vertical, degrees.
        tilt_axis_deg: azimuth of the horizontal axis the camera turns about, degrees from world +x.
        shape: (H, W) of the images.
        sensor: "kinect_v1" or "tof".
        seed: the seed it was drawn from (also the render's noise seed).
    """

    height: float
    tilt_deg: float
    tilt_axis_deg: float
    shape: tuple[int, int]
    sensor: str
    seed: int

    def noise(self) -> KinectNoise | ToFNoise:
        """The sensor's depth model at its default parameters."""
        return SENSORS[self.sensor]()

    def render_kwargs(self) -> dict:
        """Keyword arguments of `render.render` for this view."""
        return dict(shape=tuple(self.shape), camera_height=self.height, tilt_deg=self.tilt_deg,
                    tilt_axis_deg=self.tilt_axis_deg, aim=True, noise=self.noise(), seed=self.seed)

    def to_dict(self) -> dict:
        return dict(height=self.height, tilt_deg=self.tilt_deg, tilt_axis_deg=self.tilt_axis_deg,
                    shape=list(self.shape), sensor=self.sensor, seed=self.seed)

    @classmethod
    def from_dict(cls, d: dict) -> Camera:
        return cls(height=float(d["height"]), tilt_deg=float(d["tilt_deg"]), tilt_axis_deg=float(d["tilt_axis_deg"]),
                   shape=tuple(int(v) for v in d["shape"]), sensor=str(d["sensor"]), seed=int(d["seed"]))


def is_held_out(seed: int) -> bool:
    """Whether `seed` lies in the test range `HELD_OUT_SEEDS`."""
    return int(seed) in HELD_OUT_SEEDS


def _ranges_of(family, ranges):
    if ranges is not None:
        if not isinstance(ranges, CameraRanges):
            raise TypeError(f"ranges must be a CameraRanges, got {type(ranges).__name__}.")
        return ranges
    return FAMILY_RANGES.get(family, FAMILY_RANGES["default"])


def sample_camera(seed: int, family: str = "default", *, held_out: bool | None = None,
                  ranges: CameraRanges | None = None) -> Camera:
    """The camera of `seed` for `family` (its `FAMILY_RANGES` entry; families without one use the default).

    Args:
        seed: int >= 0; the same seed and ranges always give the same camera.
        family: the scene family's name.
        held_out: True: `seed` must lie in `HELD_OUT_SEEDS`; False: it must not; None: not checked.
        ranges: overrides the family's ranges.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an int >= 0, got {seed!r}.")
    if held_out is not None and is_held_out(seed) != bool(held_out):
        where = f"in {HELD_OUT_SEEDS.start}..{HELD_OUT_SEEDS.stop - 1}" if held_out else f"below {HELD_OUT_START}"
        raise ValueError(f"seed {seed} is {'not ' if held_out else ''}a held-out seed; held_out={held_out} "
                         f"needs a seed {where}.")
    r = _ranges_of(family, ranges)
    rng = np.random.default_rng([int(seed), 35])
    height = float(rng.uniform(*r.heights))
    tilt = float(rng.uniform(0.0, r.max_tilt))
    axis = float(rng.uniform(0.0, 360.0))
    shape = tuple(int(v) for v in r.shapes[int(rng.integers(len(r.shapes)))])
    p = None if r.sensor_weights is None else np.asarray(r.sensor_weights, float) / sum(r.sensor_weights)
    sensor = str(r.sensors[int(rng.choice(len(r.sensors), p=p))])
    return Camera(height=round(height, 4), tilt_deg=round(tilt, 3), tilt_axis_deg=round(axis, 2), shape=shape,
                  sensor=sensor, seed=int(seed))


def sample_cameras(count: int, family: str = "default", *, held_out: bool = False, start: int = 0,
                   ranges: CameraRanges | None = None) -> list[Camera]:
    """`count` cameras of consecutive seeds from `start` within the training range (held_out=False) or
    from `HELD_OUT_START + start` within the held-out range."""
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 0:
        raise ValueError(f"count must be an int >= 0, got {count!r}.")
    first = (HELD_OUT_START if held_out else 0) + int(start)
    last = first + int(count) - 1
    if count and (is_held_out(first) != held_out or is_held_out(last) != held_out):
        raise ValueError(f"seeds {first}..{last} leave the {'held-out' if held_out else 'training'} range; "
                         f"lower start or count.")
    return [sample_camera(s, family, held_out=held_out, ranges=ranges) for s in range(first, first + int(count))]


__all__ = ["Camera", "CameraRanges", "FAMILY_RANGES", "HELD_OUT_SEEDS", "HELD_OUT_START", "SHAPES", "is_held_out",
           "sample_camera", "sample_cameras"]
