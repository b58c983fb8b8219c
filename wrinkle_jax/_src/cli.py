"""The `wrinkle-jax` command (also `python -m wrinkle_jax`): choose a grasp on depth frames, point
clouds, or the embedded sample scene.

One input (or none: the sample scene) writes <out>/grasp.json and <out>/grasp.png, as before; several
inputs (files or globs) write <out>/<stem>/grasp.json and grasp.png per frame plus one JSON Lines
summary <out>/grasps.jsonl. `--out` is checked before any computation; every file goes through
`atomic` (a failed write leaves the old file). Exit codes: 0 done, 2 bad input or output folder (one
line on stderr), 1 a write that failed part-way.
"""
from __future__ import annotations

import argparse
import glob
import json
import math
import os
import sys
import time
import warnings

from . import atomic, verbosity
from .optional import require

POINT_SUFFIXES = (".pcd", ".ply")
# Errors the library raises for bad input; each becomes one line on stderr.
INPUT_ERRORS = (FileNotFoundError, ValueError, TypeError, ImportError, NotImplementedError)


class InputError(Exception):
    """A problem with the command's inputs, reported as one line and exit code 2."""


def _version() -> str:
    from .. import __version__

    return __version__


def build_parser():
    from .grasp import STRATEGIES
    from .scenes import SCENE_NAMES

    p = argparse.ArgumentParser(
        prog="wrinkle-jax",
        description="Where to grasp cloth lying on a table: the peak of the graspability map (by default: "
        "the wrinkledness - entropy of local surface-normal angles, Ramisa et al. 2011 - combined with "
        "convexity; --strategy wrinkledness is the paper's plain measure). Without an input file it runs "
        "on the embedded sample scene.",
    )
    p.add_argument("inputs", nargs="*", metavar="FILE",
                   help="depth frames (.npy, .npz (key 'depth'), 16-bit PNG/TIFF in mm, float TIFF in m) or "
                   "organised point clouds ([H, W, 3] .npy/.npz in metres, .pcd, .ply); several files or "
                   "quoted globs ('frames/*.npy') give one result per frame and <out>/grasps.jsonl")
    p.add_argument("--version", action="version", version=f"wrinkle-jax {_version()}")
    p.add_argument("--rgb", help="registered colour image (PNG/JPEG/.npy) used to segment the cloth")
    p.add_argument("--scene", default="default", choices=SCENE_NAMES, help="sample scene when no file is given")
    p.add_argument("--seed", type=int, default=0, help="sample scene seed")
    p.add_argument("--out", default="out", help="output folder for grasp.json and grasp.png (default: out)")
    p.add_argument("--no-figure", action="store_true", help="skip the figure")
    p.add_argument("--depth-unit", type=float, default=None, metavar="M",
                   help="metres per stored depth unit: 0.001 for millimetres, 0.00025 for a RealSense L515, "
                   "1 for metres (default: integer depth is mm, float depth is m)")
    p.add_argument("--intrinsics", nargs="+", metavar="FX FY CX CY | FILE",
                   help="pinhole intrinsics: four numbers fx fy cx cy, or a JSON/YAML file holding them, a 3x3 "
                   "K or a ROS camera_info (default: Kinect v1 scaled to the image, with a warning)")
    p.add_argument("--backend", default="numpy", choices=("numpy", "jax", "warp"))
    p.add_argument("--strategy", default="graspability", choices=STRATEGIES,
                   help="graspability (default: entropy + convexity), wrinkledness (the paper), reweighted, "
                   "convexity, highest, volume, centroid, learned (needs wrinkle-jax[nn])")
    p.add_argument("--continuity", default="none", choices=("none", "connected", "depth"),
                   help="keep each window to its centre's layer of cloth (slower; default none)")
    p.add_argument("--reach", type=float, default=0.03, help="hand reach in metres for the volume cue and the pinch "
                   "factor")
    p.add_argument("--pinch-height", type=float, default=0.03, help="graspability: metres of three-finger drop at "
                   "which the pinch factor reaches 1 (0: no pinch factor)")
    p.add_argument("--window", type=int, default=33, help="odd window side in pixels (paper: 33)")
    p.add_argument("--bins", type=int, nargs="+", default=[64], metavar="N",
                   help="bins per angle, or two numbers n_phi n_theta (default 64)")
    p.add_argument("--voting", default="hard", choices=("hard", "soft"))
    p.add_argument("--mode", default="joint", choices=("joint", "marginal"),
                   help="joint 2-D histogram or two 1-D histograms")
    p.add_argument("--stride", type=int, default=1, help="compute every k-th pixel")
    p.add_argument("--polar-cap", type=float, default=None,
                   help="degrees; normals this close to the viewing axis share one bin (default 5, 0 = literal grid)")
    p.add_argument("--top-k", type=int, default=5)
    p.add_argument("--verbose", action="store_true",
                   help="show the Warp backend's own messages (banner, module loads) and per-frame timings")
    return p


# ------------------------------------------------------------------------------------ inputs


def expand_inputs(patterns):
    """Files named on the command line, globs expanded (sorted); an unmatched glob is an InputError."""
    files = []
    for pat in patterns:
        if glob.has_magic(pat) and not os.path.exists(pat):
            hits = sorted(glob.glob(pat))
            if not hits:
                raise InputError(f"no file matches {pat!r}")
            files.extend(hits)
        else:
            files.append(pat)
    return list(dict.fromkeys(files))


def parse_intrinsics(values):
    """--intrinsics: None, four numbers, or one JSON/YAML file (wrinkle_jax.load_intrinsics)."""
    if not values:
        return None
    if len(values) == 4:
        try:
            return tuple(float(x) for x in values)
        except ValueError:
            pass
    if len(values) != 1:
        raise InputError(f"--intrinsics takes four numbers (fx fy cx cy) or one file, got {len(values)} values")
    path = values[0]
    if not os.path.exists(path):
        raise InputError(f"--intrinsics file not found: {path!r} (or give four numbers fx fy cx cy)")
    from . import io

    return io.load_intrinsics(path)


def is_point_cloud(path) -> bool:
    """True for .pcd/.ply, and for .npy/.npz holding one [H, W, 3] array (an organised cloud)."""
    import numpy as np

    ext = os.path.splitext(path)[1].lower()
    if ext in POINT_SUFFIXES:
        return True
    try:
        if ext == ".npy":
            return _cloud_shape(np.load(path, mmap_mode="r", allow_pickle=False).shape)
        if ext == ".npz":
            with np.load(path, allow_pickle=False) as f:
                if "points" in f:
                    return True
                return "depth" not in f and len(f.files) == 1 and _cloud_shape(f[f.files[0]].shape)
    except (OSError, ValueError, EOFError):
        return False  # load_depth reports the unreadable file
    return False


def _cloud_shape(shape) -> bool:
    return len(shape) == 3 and shape[-1] == 3 and shape[0] > 3 and shape[1] > 3


def load_frame(path, args):
    """(frame kwargs for select_grasp, rgb, shape) of one input file."""
    import numpy as np

    from . import io

    if is_point_cloud(path):
        points, extras = io.load_points(path)
        return {"points": points}, extras.get("rgb"), list(np.shape(points)[:2])
    depth, extras = io.load_depth(path)
    return {"depth": depth, "intrinsics": extras.get("intrinsics")}, extras.get("rgb"), list(np.shape(depth))


# ------------------------------------------------------------------------------------ one frame


def grasp_options(args):
    """select_grasp keyword arguments from the command's options."""
    bins = args.bins[0] if len(args.bins) == 1 else tuple(args.bins)
    return dict(
        strategy=args.strategy, top_k=args.top_k, window=args.window, bins=bins, voting=args.voting,
        joint=args.mode == "joint", stride=args.stride, backend=args.backend, reach=args.reach,
        pinch_height=args.pinch_height or None,
        continuity=None if args.continuity == "none" else args.continuity,
        polar_cap=None if args.polar_cap is None else math.radians(args.polar_cap),
    )


def applied_options(args):
    """The options as applied, for grasp.json (the polar cap in degrees, its default resolved)."""
    from .options import DEFAULT_POLAR_CAP_DEG

    return dict(
        strategy=args.strategy, backend=args.backend, window=args.window, bins=list(args.bins),
        voting=args.voting, mode=args.mode, stride=args.stride,
        polar_cap_degrees=DEFAULT_POLAR_CAP_DEG if args.polar_cap is None else args.polar_cap,
        top_k=args.top_k, reach=args.reach, pinch_height=args.pinch_height or None, continuity=args.continuity,
    )


def run_frame(frame, rgb, intrinsics, args):
    """select_grasp on one frame (the command's --intrinsics before the file's); returns (result, seconds)."""
    from .grasp import select_grasp

    kw = dict(frame)
    if intrinsics is not None:
        kw["intrinsics"] = intrinsics
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = select_grasp(rgb=rgb, depth_unit=args.depth_unit, **kw, **grasp_options(args))
    seconds = time.perf_counter() - t0
    show_warnings(caught)
    return result, seconds


_SHOWN = set()


def show_warnings(caught):
    """The library's warnings as one line each on stderr, each text once per run (not per frame)."""
    for w in caught:
        text = str(w.message)
        if text not in _SHOWN:
            _SHOWN.add(text)
            print(f"wrinkle-jax: warning: {text}", file=sys.stderr)


def summary_of(result, *, source, seconds, shape, args):
    """grasp.json: the result's own fields (GraspResult.to_dict: pixel, point, intrinsics and depth unit
    as applied, ...) plus what the command knows (version, source, time, shape, options)."""
    d = result.to_dict()
    d.update(version=_version(), source=source, seconds=round(seconds, 3), shape=list(shape),
             options=applied_options(args))
    return d


def write_result(out_dir, summary, result, rgb, args):
    """grasp.json (+ grasp.png) into out_dir through atomic writes; returns the paths written."""
    os.makedirs(out_dir, exist_ok=True)
    json_path = os.path.join(out_dir, "grasp.json")
    atomic.write_json(json_path, summary)
    paths = {"json": json_path}
    if not args.no_figure:
        from .plotting import plot_grasp

        fig_path = os.path.join(out_dir, "grasp.png")
        plot_grasp(result, rgb=rgb, path=fig_path, title=f"wrinkle-jax: {summary['source']}")
        paths["figure"] = fig_path
    return paths


def report(summary, paths, backend):
    r, c = summary["pixel"]
    x, y, z = summary["point"]
    print(f"source:   {summary['source']}")
    print(f"grasp:    pixel (row {r}, col {c}), point ({x:.4f}, {y:.4f}, {z:.4f}) m, "
          f"score {summary['score']:.4f} [{summary['strategy']}, backend {backend}, {summary['seconds']:.2f} s]")
    for k, p in paths.items():
        print(f"{k + ':':9s} {p}")


# ------------------------------------------------------------------------------------ main


def _fail(msg, code=2):
    print(f"wrinkle-jax: error: {msg}", file=sys.stderr)
    return code


def check_optional(args):
    """Refuse at once, naming the extra, when the chosen backend or strategy needs a missing package."""
    if args.backend == "warp":
        require("warp", "warp", "--backend warp")
    if args.strategy.startswith("learned"):
        require("flax", "nn", f"--strategy {args.strategy}")


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    if len(args.bins) not in (1, 2):
        parser.error(f"--bins takes one or two numbers, got {len(args.bins)}")
    verbosity.set_verbose(args.verbose)
    try:
        out = atomic.check_output_dir(args.out)
        files = expand_inputs(args.inputs)
        intrinsics = parse_intrinsics(args.intrinsics)
        if args.rgb and len(files) > 1:
            raise InputError("--rgb names one colour image; give it with one depth file only")
        check_optional(args)
    except (atomic.OutputError, InputError, *INPUT_ERRORS) as e:
        return _fail(e)
    try:
        if len(files) <= 1:
            return _single(files[0] if files else None, out, intrinsics, args)
        return _several(files, out, intrinsics, args)
    except atomic.OutputError as e:
        return _fail(e, code=1)


def _single(path, out, intrinsics, args):
    """One frame (or the sample scene): <out>/grasp.json and grasp.png, as the command always wrote."""
    import numpy as np

    from . import io
    from .scenes import sample_scene

    try:
        if path:
            frame, rgb, shape = load_frame(path, args)
            source = path
        else:
            scene = sample_scene(args.scene, seed=args.seed)
            frame, rgb, shape = {"depth": scene.depth, "intrinsics": scene.intrinsics}, scene.rgb, list(np.shape(scene.depth))
            source = f"sample scene {args.scene!r} (seed {args.seed})"
        if args.rgb:
            rgb = io.load_rgb(args.rgb)
        result, seconds = run_frame(frame, rgb, intrinsics, args)
    except (InputError, *INPUT_ERRORS) as e:
        return _fail(e)
    summary = summary_of(result, source=source, seconds=seconds, shape=shape, args=args)
    report(summary, write_result(out, summary, result, rgb, args), args.backend)
    return 0


def _stems(files):
    """One output folder name per file: its stem, made unique with -2, -3, ... where stems repeat."""
    seen, names = {}, []
    for f in files:
        stem = os.path.splitext(os.path.basename(f))[0] or "frame"
        seen[stem] = seen.get(stem, 0) + 1
        names.append(stem if seen[stem] == 1 else f"{stem}-{seen[stem]}")
    return names


def _several(files, out, intrinsics, args):
    """One result per file under <out>/<stem>/, and <out>/grasps.jsonl (one line a frame, errors too)."""
    lines, failed = [], 0
    jsonl = os.path.join(out, "grasps.jsonl")
    for i, (path, name) in enumerate(zip(files, _stems(files))):
        try:
            frame, rgb, shape = load_frame(path, args)
            result, seconds = run_frame(frame, rgb, intrinsics, args)
        except (InputError, *INPUT_ERRORS) as e:
            failed += 1
            print(f"wrinkle-jax: error: {e}", file=sys.stderr)
            lines.append(json.dumps({"source": path, "error": str(e)}))
        else:
            summary = summary_of(result, source=path, seconds=seconds, shape=shape, args=args)
            paths = write_result(os.path.join(out, name), summary, result, rgb, args)
            if args.verbose:
                report(summary, paths, args.backend)
            r, c = summary["pixel"]
            print(f"[{i + 1}/{len(files)}] {path}: grasp (row {r}, col {c}) score {summary['score']:.4f}")
            keep = {k: v for k, v in summary.items() if k != "candidates"}
            lines.append(json.dumps(dict(keep, json=paths["json"])))
        atomic.write_text(jsonl, "".join(line + "\n" for line in lines))
    print(f"summary:  {jsonl} ({len(files) - failed} of {len(files)} frames)")
    return 2 if failed else 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
