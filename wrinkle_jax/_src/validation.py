"""Static input checks shared by every backend.

Every public function validates here, once, before any backend runs. The checks look at shapes, dtypes
and option values only (never at array contents that a tracer hides), so they are safe under `jax.jit`,
with one exception that is worth its cost: an all-invalid depth image is reported when the values are
concrete (outside a trace).
"""
from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from .options import EntropyOptions, NormalOptions

BACKENDS = ("numpy", "jax", "warp")
VOTINGS = ("hard", "soft")
MODES = ("joint", "marginal")
NORMAL_METHODS = ("gradient", "covariance")


class Intrinsics(NamedTuple):
    """Pinhole camera intrinsics in pixels (OpenCV convention: x right, y down, z forward).

    Attributes:
      fx, fy: focal lengths in pixels.
      cx, cy: principal point in pixels (the centre of pixel (r, c) is at x = c, y = r).
    """

    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_any(cls, obj: Any) -> "Intrinsics":
        """Intrinsics from an Intrinsics, (fx, fy, cx, cy), a 3x3 camera matrix K (array or nested lists,
        OpenCV / ROS camera_info), or a dict with fx, fy, cx, cy or "K" / "k" / "camera_matrix" (9 numbers
        row-major, as in ROS camera_info).

        >>> Intrinsics.from_any([[500, 0, 320], [0, 510, 240], [0, 0, 1]])
        Intrinsics(fx=500.0, fy=510.0, cx=320.0, cy=240.0)
        """
        from .intrinsics import intrinsics_from_any

        return intrinsics_from_any(obj, cls)

    @classmethod
    def kinect_v1(cls, shape: tuple[int, int] = (480, 640)) -> "Intrinsics":
        """Kinect v1 defaults (fx = fy = 525, cx = 319.5, cy = 239.5 at 640x480) scaled to `shape`.

        Scaling keeps pixel centres aligned: c' = (c + 0.5) * s - 0.5.

        >>> Intrinsics.kinect_v1((240, 320))
        Intrinsics(fx=262.5, fy=262.5, cx=159.5, cy=119.5)
        """
        h, w = int(shape[0]), int(shape[1])
        sx, sy = w / 640.0, h / 480.0
        return cls(525.0 * sx, 525.0 * sy, (319.5 + 0.5) * sx - 0.5, (239.5 + 0.5) * sy - 0.5)


def is_tracer(x: Any) -> bool:
    try:
        import jax

        return isinstance(x, jax.core.Tracer)
    except ImportError:  # pragma: no cover - jax is a hard dependency
        return False


def check_backend(backend: str) -> str:
    if not isinstance(backend, str) or backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}.")
    return backend


def check_choice(name: str, value: Any, choices: tuple[str, ...]) -> str:
    if not isinstance(value, str) or value not in choices:
        raise ValueError(f"{name} must be one of {choices}, got {value!r}.")
    return value


def check_window(window: Any, shape: tuple[int, int], name: str = "window", minimum: int = 3) -> int:
    """A window is an odd int >= minimum that fits inside the image."""
    if isinstance(window, bool) or not isinstance(window, (int, np.integer)):
        raise TypeError(f"{name} must be an odd integer, got {type(window).__name__} {window!r}.")
    window = int(window)
    if window < minimum or window % 2 == 0:
        raise ValueError(
            f"{name} must be an odd integer >= {minimum} (e.g. 15, 33, 65), got {window}. "
            f"Use an odd side so the window is centred on its pixel."
        )
    h, w = shape
    if window > min(h, w):
        raise ValueError(
            f"{name}={window} is larger than the image ({h}x{w}); it should be at most {min(h, w)}. "
            f"Use a smaller {name} or a larger image."
        )
    return window


def check_bins(bins: Any, mode: str = "joint") -> tuple[int, int]:
    """bins is an int (same count for both angles) or a pair (n_phi, n_theta) of positive ints."""
    if isinstance(bins, (int, np.integer)) and not isinstance(bins, bool):
        pair = (int(bins), int(bins))
    elif isinstance(bins, (tuple, list)) and len(bins) == 2 and all(
        isinstance(b, (int, np.integer)) and not isinstance(b, bool) for b in bins
    ):
        pair = (int(bins[0]), int(bins[1]))
    else:
        raise TypeError(f"bins must be a positive int or a pair (n_phi, n_theta) of ints, got {bins!r}.")
    if pair[0] < 1 or pair[1] < 1:
        raise ValueError(f"bins must be positive, got {bins!r} (the paper uses 64 or (64, 64)).")
    if mode == "joint" and pair[0] * pair[1] > 2**20:
        raise ValueError(f"bins={bins!r} gives {pair[0] * pair[1]} joint bins; at most 2**20 are supported.")
    return pair


def check_positive_int(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or int(value) < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}.")
    return int(value)


def check_stride(stride: Any, hw: tuple[int, int]) -> int:
    """select_grasp's stride: positive and smaller than the image, so its grid has at least two pixels
    along each side. (The maps take any positive stride: a map of ceil(H / s) x ceil(W / s) pixels is
    well defined, one pixel included.)"""
    stride = check_positive_int("stride", stride)
    if stride >= min(hw):
        raise ValueError(f"stride={stride} is not smaller than the image ({hw[0]}x{hw[1]}): the map would hold "
                         f"{-(-hw[0] // stride)}x{-(-hw[1] // stride)} computed pixel(s). Use a stride below "
                         f"{min(hw)} (1 = every pixel; 2-4 to trade resolution for speed).")
    return stride


def check_positive_float(name: str, value: Any, allow_zero: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a number, got {type(value).__name__} {value!r}.") from None
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise ValueError(f"{name} must be a finite number {'>=' if allow_zero else '>'} 0, got {value!r}.")
    return v


def check_base(base: Any) -> float:
    if base is None:
        return math.e
    b = check_positive_float("base", base)
    if b == 1.0:
        raise ValueError("base must be > 0 and != 1 (e.g. 2 for bits, e for nats), got 1.")
    return b


def check_intrinsics(intrinsics: Any, shape: tuple[int, int]) -> Intrinsics:
    """Intrinsics in any form `Intrinsics.from_any` takes, checked against an image of `shape`; None means
    the Kinect v1 default scaled to the image (the caller warns: see `frame.make_frame`)."""
    if intrinsics is None:
        return Intrinsics.kinect_v1(shape)
    from .intrinsics import intrinsics_from_any, check_plausible

    return check_plausible(intrinsics_from_any(intrinsics, Intrinsics), shape)


def _dtype_of(x: Any) -> np.dtype:
    if hasattr(x, "dtype"):
        return np.dtype(x.dtype)
    return np.asarray(x).dtype


def check_depth(depth: Any, name: str = "depth") -> tuple[tuple[int, ...], np.dtype]:
    """depth is [H, W] or [N, H, W], float (metres) or uint16 (millimetres)."""
    if not hasattr(depth, "shape") or not hasattr(depth, "dtype"):
        depth = np.asarray(depth)
    shape = tuple(depth.shape)
    dtype = _dtype_of(depth)
    if len(shape) not in (2, 3):
        raise ValueError(
            f"{name} must be [H, W] or a batch [N, H, W], got shape {shape}. "
            f"For a depth image with a channel axis, pass depth[..., 0]."
        )
    if dtype.kind in "iub":
        if dtype != np.uint16:
            raise TypeError(
                f"integer {name} must be uint16 millimetres (as a Kinect gives), got {dtype}. "
                f"Convert to float metres (depth / 1000.0) or to uint16."
            )
    elif dtype.kind != "f":
        raise TypeError(f"{name} must be float metres or uint16 millimetres, got dtype {dtype}.")
    if shape[-2] < 3 or shape[-1] < 3:
        raise ValueError(f"{name} must be at least 3x3 pixels, got {shape[-2]}x{shape[-1]}.")
    if not is_tracer(depth):
        arr = np.asarray(depth)
        ok = (arr > 0) & np.isfinite(arr) if dtype.kind == "f" else arr > 0
        per_frame = ok.reshape((-1,) + shape[-2:]).any(axis=(1, 2))
        if not per_frame.all():
            bad = np.flatnonzero(~per_frame).tolist()
            where = "" if len(shape) == 2 else f" (frames {bad[:10]})"
            raise ValueError(
                f"{name} has no valid pixel{where}: every value is 0, negative, NaN or inf. "
                f"Check the units (metres or uint16 millimetres) and that the sensor saw the scene."
            )
    return shape, dtype


def check_same_hw(name: str, arr: Any, hw_shape: tuple[int, ...], channels: int | None = None) -> None:
    shape = tuple(np.shape(arr)) if not hasattr(arr, "shape") else tuple(arr.shape)
    want = tuple(hw_shape) + ((channels,) if channels else ())
    if shape != want:
        raise ValueError(f"{name} must have shape {want} to match the depth/angles, got {shape}.")


def check_angle_maps(inclination: Any, azimuth: Any) -> tuple[int, ...]:
    for nm, a in (("inclination", inclination), ("azimuth", azimuth)):
        if not hasattr(a, "shape"):
            raise TypeError(f"{nm} must be an array, got {type(a).__name__}.")
        if _dtype_of(a).kind != "f":
            raise TypeError(f"{nm} must be a float array of angles in radians, got dtype {_dtype_of(a)}.")
        if a.ndim not in (2, 3):
            raise ValueError(f"{nm} must be [H, W] or [N, H, W], got shape {tuple(a.shape)}.")
    if tuple(inclination.shape) != tuple(azimuth.shape):
        raise ValueError(
            f"inclination and azimuth must have the same shape, got {tuple(inclination.shape)} "
            f"and {tuple(azimuth.shape)}."
        )
    return tuple(inclination.shape)


def check_mask(name: str, mask: Any, shape: tuple[int, ...]) -> None:
    if mask is None:
        return
    mshape = tuple(mask.shape) if hasattr(mask, "shape") else tuple(np.shape(mask))
    if mshape != tuple(shape) and mshape != tuple(shape[-2:]):
        raise ValueError(f"{name} must be a boolean array of shape {tuple(shape[-2:])} (or {tuple(shape)}), got {mshape}.")
    dt = _dtype_of(mask)
    if dt.kind not in "bf" and dt.kind not in "iu":
        raise TypeError(f"{name} must be boolean, got dtype {dt}.")


def check_rgb(rgb: Any, shape: tuple[int, ...]) -> None:
    """rgb is [H, W, 3] for depth [H, W], or [N, H, W, 3] (a colour image per frame) for a batch [N, H, W]."""
    if rgb is None:
        return
    got = tuple(np.shape(rgb))
    shape = tuple(shape)
    what = "[H, W, 3]" if len(shape) == 2 else "[N, H, W, 3] (one colour image per depth frame)"
    if len(got) != len(shape) + 1 or got[-1] not in (3, 4):
        raise ValueError(f"rgb must be {what}, uint8 or float in [0, 1], for depth of shape {shape}; got shape {got}.")
    if got[:-1] != shape:
        raise ValueError(
            f"rgb must have the depth's size {shape}, got {got[:-1]}. "
            f"Register and resize the colour image to the depth image first."
        )


# ------------------------------------------------------------------ option blocks shared by stages
# The checks every wrinkledness-like function shares, in one place: each returns an option record.


def check_bool(name: str, value: Any) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be True or False, got {value!r}.")
    return bool(value)


def check_inclination_range(inclination_range: Any) -> tuple[float, float]:
    try:
        lo, hi = (float(x) for x in inclination_range)
    except (TypeError, ValueError):
        raise TypeError(f"inclination_range must be a pair (lo, hi) of radians, got {inclination_range!r}.") from None
    if not (0 <= lo < hi <= math.pi):
        raise ValueError(f"inclination_range must satisfy 0 <= lo < hi <= pi, got {inclination_range!r}.")
    return lo, hi


def check_polar_cap(polar_cap: Any, inclination_range: tuple[float, float]) -> float:
    cap = check_positive_float("polar_cap", polar_cap, allow_zero=True)
    if cap >= inclination_range[1]:
        raise ValueError(f"polar_cap must be smaller than the inclination range's top {inclination_range[1]:.3f}, "
                         f"got {cap}.")
    return cap


def normal_options(shape: tuple[int, ...], method: Any, window: Any, depth_change_factor: Any,
                   names: tuple[str, str] = ("normal_method", "normal_window")) -> NormalOptions:
    """The normals options of a depth-taking function, checked, as a NormalOptions record.

    `names` are the public keywords of the method and the window in the error messages.
    """
    check_choice(names[0], method, NORMAL_METHODS)
    nwin = check_window(window, shape[-2:], name=names[1], minimum=1 if method == "gradient" else 3)
    factor = check_positive_float("depth_change_factor", depth_change_factor)
    return NormalOptions(method=method, window=nwin, depth_change_factor=factor)


def entropy_options(shape: tuple[int, ...], window: Any, bins: Any, voting: Any, joint: Any, polar_cap: Any,
                    inclination_range: Any, base: Any, stride: Any, chunk: Any = 64, *,
                    default_cap: float | None = 0.0) -> EntropyOptions:
    """The windowed-entropy options, checked, as an EntropyOptions record.

    polar_cap None means `default_cap` radians (default_cap None: None is refused).
    """
    window = check_window(window, shape[-2:])
    joint = check_bool("joint", joint)
    nb = check_bins(bins, "joint" if joint else "marginal")
    check_choice("voting", voting, VOTINGS)
    inc_range = check_inclination_range(inclination_range)
    cap = check_polar_cap(default_cap if polar_cap is None and default_cap is not None else polar_cap, inc_range)
    return EntropyOptions(window=window, bins=nb, voting=voting, joint=joint, base=check_base(base),
                          stride=check_positive_int("stride", stride), inclination_range=inc_range, polar_cap=cap,
                          chunk=check_positive_int("chunk", chunk))


def check_entropy_config(config: Any, backend: str):
    """None, or the entropy engine config of `backend` (JaxEntropyConfig for jax, WarpEntropyConfig for
    warp); the numpy reference has no engine choices."""
    if config is None:
        return None
    if backend == "jax":
        from .jax_impl.entropy import JaxEntropyConfig as want
    elif backend == "warp":
        from wrinkle_jax.kernels import WarpEntropyConfig as want
    else:
        raise ValueError(f"config= is for the jax and warp backends' engines; backend={backend!r} takes none "
                         f"(got {type(config).__name__}).")
    if not isinstance(config, want):
        raise TypeError(f"config for backend={backend!r} must be a {want.__name__} (see its default_config), "
                        f"got {type(config).__name__}.")
    return config
