"""Reading depth and colour frames from files, with errors that say what was expected."""
from __future__ import annotations

import os

import numpy as np

DEPTH_SUFFIXES = (".npy", ".npz", ".png", ".tif", ".tiff")


def _existing(path, what):
    """(path as str, its lower-case suffix); FileNotFoundError naming `what` if it is not there."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"{what} file not found: {path!r}")
    return path, os.path.splitext(path)[1].lower()


def _numpy_file(path, ext, key, extra_keys=()):
    """(array, extras) of an .npy, or of an .npz: the array named `key` (else its only array), and
    those of `extra_keys` it holds."""
    if ext == ".npy":
        return np.load(path, allow_pickle=False), {}
    with np.load(path, allow_pickle=False) as f:
        keys = list(f.keys())
        if key not in f and len(keys) != 1:
            also = f" (and optionally {', '.join(repr(k) for k in extra_keys)})" if extra_keys else ""
            raise ValueError(f"{path!r} holds arrays {keys}; expected one named {key!r}{also}.")
        return f[key if key in f else keys[0]], {k: f[k] for k in extra_keys if k in f}


def load_depth(path):
    """Read a depth frame.

    Args:
      path: .npy (an [H, W] array), .npz (key "depth", else its only array; optional keys "rgb",
        "intrinsics" (4 numbers or a 3x3 K) and "depth_unit" are returned too), or a 16-bit PNG/TIFF
        in millimetres (a float TIFF is metres) unless a depth_unit says otherwise.

    Returns:
      (depth, extras): depth [H, W] float metres or uint16 mm, extras a dict with "rgb" and/or
      "intrinsics" when the file has them.
    """
    path, ext = _existing(path, "depth")
    extras = {}
    try:
        if ext in (".npy", ".npz"):
            depth, extras = _numpy_file(path, ext, "depth", ("rgb", "intrinsics", "depth_unit"))
        elif ext in (".tif", ".tiff"):
            import tifffile

            depth = tifffile.imread(path)
        elif ext == ".png":
            import imageio.v3 as iio

            depth = iio.imread(path)
        else:
            raise ValueError(f"unsupported depth file type {ext!r} for {path!r}; use one of {DEPTH_SUFFIXES}.")
    except (OSError, ValueError, EOFError) as e:
        if isinstance(e, ValueError) and str(e).startswith(("unsupported", f"{path!r} holds")):
            raise
        raise ValueError(f"could not read depth file {path!r}: {e}") from None
    depth = np.asarray(depth)
    if depth.ndim == 3 and depth.shape[-1] == 1:
        depth = depth[..., 0]
    if depth.ndim != 2:
        raise ValueError(f"depth file {path!r} must hold one [H, W] image, got shape {depth.shape}.")
    if ext in (".png", ".tif", ".tiff") and depth.dtype.kind in "iu" and depth.dtype != np.uint16:
        raise ValueError(
            f"{path!r} is a {depth.dtype} image; depth images must be 16-bit millimetres (uint16), as a "
            f"Kinect writes them. An 8-bit image is probably a visualisation, not depth."
        )
    if "intrinsics" in extras:
        extras["intrinsics"] = tuple(float(x) for x in np.ravel(extras["intrinsics"]))
    if "depth_unit" in extras:
        extras["depth_unit"] = float(np.ravel(extras["depth_unit"])[0])
    return depth, extras


def load_rgb(path):
    """Read an RGB image ([H, W, 3] uint8; an alpha channel is dropped, grey is an error)."""
    path, ext = _existing(path, "rgb")
    try:
        if ext == ".npy":
            rgb = np.load(path, allow_pickle=False)
        else:
            import imageio.v3 as iio

            rgb = iio.imread(path)
    except (OSError, ValueError) as e:
        raise ValueError(f"could not read rgb file {path!r}: {e}") from None
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[-1] not in (3, 4):
        raise ValueError(f"rgb file {path!r} must hold an [H, W, 3] colour image, got shape {rgb.shape}.")
    return rgb[..., :3]


def load_intrinsics(path):
    """Read camera intrinsics from a JSON or YAML file.

    Args:
      path: .json, .yaml or .yml holding any form `Intrinsics.from_any` takes: {"fx", "fy", "cx", "cy"},
        {"K": [9 numbers]} (ROS 1 CameraInfo), {"k": [...]} (ROS 2), a ROS camera_info calibration file
        (camera_matrix: {data: [...]}), {"intrinsics": ...}, a 3x3 list or 4 numbers. YAML needs PyYAML.

    Returns:
      Intrinsics.
    """
    from .validation import Intrinsics

    path, ext = _existing(path, "intrinsics")
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"could not read intrinsics file {path!r}: {e}") from None
    if ext == ".json":
        import json

        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise ValueError(f"intrinsics file {path!r} is not valid JSON: {e}") from None
    elif ext in (".yaml", ".yml"):
        data = _load_yaml(text, path)
    else:
        raise ValueError(f"unsupported intrinsics file type {ext!r} for {path!r}; use .json, .yaml or .yml.")
    try:
        return Intrinsics.from_any(data)
    except (TypeError, ValueError) as e:
        raise ValueError(f"intrinsics file {path!r}: {e}") from None


def _load_yaml(text, path):
    try:
        import yaml
    except ImportError:
        raise ImportError(f"reading the YAML file {path!r} needs PyYAML: pip install pyyaml (or write the "
                          f"intrinsics as JSON).") from None
    try:
        # `ros2 topic echo` output may hold several documents separated by ---: the first message counts.
        docs = [d for d in yaml.safe_load_all(text) if d is not None]
    except yaml.YAMLError as e:
        raise ValueError(f"intrinsics file {path!r} is not valid YAML: {e}") from None
    if not docs:
        raise ValueError(f"intrinsics file {path!r} is empty.")
    return docs[0]


POINT_SUFFIXES = (".npy", ".npz", ".pcd", ".ply")


def load_points(path):
    """Read an organised point cloud [H, W, 3] (camera frame, metres, NaN holes).

    Args:
      path: .npy ([H, W, 3]), .npz (key "points", else its only array), an organised .pcd (FIELDS with
        x y z, HEIGHT > 1, DATA ascii or binary) or an organised .ply (ascii or binary, its image size in
        the header as PCL writes it: obj_info num_cols / num_rows).

    Returns:
      (points, extras): points [H, W, 3] float, extras a dict (.pcd, .ply: "fields", the file's field names).
    """
    path, ext = _existing(path, "point cloud")
    extras = {}
    try:
        if ext in (".npy", ".npz"):
            pts, extras = _numpy_file(path, ext, "points")
        elif ext == ".pcd":
            from .pcd import read_pcd

            pts, extras = read_pcd(path)
        elif ext == ".ply":
            from .ply import read_ply

            pts, extras = read_ply(path)
        else:
            raise ValueError(f"unsupported point cloud file type {ext!r} for {path!r}; use one of {POINT_SUFFIXES}.")
    except (OSError, EOFError) as e:
        raise ValueError(f"could not read point cloud file {path!r}: {e}") from None
    from .points import check_points

    try:
        pts = check_points(np.asarray(pts))
    except (TypeError, ValueError) as e:
        raise ValueError(f"point cloud file {path!r}: {e}") from None
    if pts.ndim != 3:
        raise ValueError(f"point cloud file {path!r} must hold one organised cloud [H, W, 3], got {pts.shape}.")
    return pts, extras
