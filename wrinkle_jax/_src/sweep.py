"""Parameter sweeps: a settings grid x a scene set -> a tidy results table, one row per scene and setting.

The table is a CSV file written row by row (flushed), so an interrupted sweep resumes where it stopped:
rows already in the file, keyed by (setting_id, scene_id), are skipped. A sidecar `<name>.json` keeps the
settings, the package version and the machine. Columns: `setting_id` (a stable hash of the setting),
`setting_index`, `label`, one column per setting key (the union over the grid; empty where a setting
does not set it), `scene_id`, `scene_index`, the grasp (`row`, `col`, `x`, `y`, `z` in metres in the
camera frame, `score`), the judgement (`success`, `distance_px`, `distance_m`: from the chosen pixel to
the nearest graspable one), `time_s` (the grasp selection's wall time for this scene), `cpu_s` (its CPU
time, all threads of the process: on a shared machine the honest cost, as wall time there includes
waiting for a core), `error` (`select_grasp`'s message when it found no grasp; such a row counts as a
failure) and `version`.

A setting is a dict of `select_grasp` options plus two keys of its own: `label` (a display name) and
`mask` ("rgb": segment the cloth from the colour image, as the paper does, the default; "true": the
renderer's ground-truth mask; "depth": segment from depth alone).

Scale-out (the same code on a laptop, one GPU or several):
- frames: with `devices=`, settings of the plain `"wrinkledness"` strategy on the JAX or Warp backend
  run in batches `[N, H, W]` split across the local devices (`jax.jit` with a `NamedSharding` over a
  1-D mesh "frames", each device's block computed by `jax.shard_map`; for backend="warp" the Warp FFI
  kernels run on the device each block lives on); the grasp is then picked per frame on the host by
  the same rule as `select_grasp`. Results are identical to a one-device run (tests).
- grid: under `jax.distributed` (several processes or hosts), process p of P runs settings p, p + P,
  ... into its own part file; process 0 merges the parts after a barrier (`merge_results`).
"""
from __future__ import annotations

import csv
import hashlib
import itertools
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

OWN_KEYS = ("label", "mask")
MASK_SOURCES = ("rgb", "true", "depth")
RESULT_COLUMNS = ("scene_id", "scene_index", "row", "col", "x", "y", "z", "score", "success", "distance_px",
                  "distance_m", "time_s", "cpu_s", "error", "version")
# select_grasp's defaults for the options the batched path reads (kept equal by tests/test_sweep.py).
_PICK_DEFAULTS = dict(top_k=5, nms_radius=None, window=33, stride=1, margin=3)
_SHARDABLE_OPTS = ("window", "bins", "voting", "joint", "stride", "polar_cap", "normal_method", "normal_window")


# ------------------------------------------------------------------------------------------ scenes


class SceneItem:
    """One scene of a sweep: a depth frame, its colour image, camera, cloth mask and a judge.

    The data can be given directly or made on first access by `factory` (a callable returning a dict
    with keys depth, rgb, intrinsics, mask, judge), so a sweep that resumes does not re-render scenes
    it has finished; `release()` drops the data again.

    Attributes:
      scene_id: unique name of the scene in its set.
      depth: [H, W] float metres or uint16 millimetres (0 / NaN = hole).
      rgb: [H, W, 3] uint8 or None.
      intrinsics: Intrinsics or (fx, fy, cx, cy).
      mask: [H, W] bool ground-truth cloth mask (or None).
      judge: callable pixel (row, col) -> dict(success=bool, distance_px=float, distance_m=float).
    """

    def __init__(self, scene_id: str, *, factory: Callable[[], dict] | None = None, **data):
        if factory is None and "depth" not in data:
            raise ValueError("SceneItem needs either factory= or depth= (with rgb, intrinsics, mask, judge).")
        self.scene_id = str(scene_id)
        self._factory = factory
        self._data = dict(data) if data else None

    def _get(self, key):
        if self._data is None:
            self._data = dict(self._factory())
        return self._data.get(key)

    depth = property(lambda self: self._get("depth"))
    rgb = property(lambda self: self._get("rgb"))
    intrinsics = property(lambda self: self._get("intrinsics"))
    mask = property(lambda self: self._get("mask"))
    judge = property(lambda self: self._get("judge"))

    def release(self):
        if self._factory is not None:
            self._data = None

    def __repr__(self):
        return f"SceneItem({self.scene_id!r})"


# The features of each procedural sample scene a three-finger hand can close on (scenes.Scene.features).
SAMPLE_GRASPABLE = {
    "default": ("ridges", "corner_wrinkle"),
    "center_wrinkle": ("peak",),
    "corner_wrinkle": ("corner_wrinkle",),
    "high_flat": ("wrinkle",),
    "two_layers": ("wrinkles",),
    "concave": ("wrinkle",),
}


def _feature_points(features, keys):
    pts = []
    for k in keys:
        f = features[k]
        if len(f) == 2 and all(isinstance(x, (int, np.integer)) for x in f):
            pts.append(tuple(int(x) for x in f))
        else:
            pts.extend(tuple(int(x) for x in p) for p in f)
    return np.asarray(pts, dtype=np.float64)


def feature_judge(points, *, tolerance_px, metres_per_px):
    """A judge for scenes whose graspable places are known points: success within tolerance_px."""
    points = np.asarray(points, np.float64).reshape(-1, 2)

    def judge(pixel):
        d = float(np.min(np.hypot(points[:, 0] - pixel[0], points[:, 1] - pixel[1])))
        return {"success": bool(d <= tolerance_px), "distance_px": d, "distance_m": d * metres_per_px}

    return judge


def sample_scene_items(names=None, seeds=range(4), *, shape=(240, 320), tolerance_px=None, noise=True):
    """The procedural sample scenes (`wrinkle_jax.sample_scene`) as sweep items, rendered lazily.

    Their ground truth is a set of feature points (`SAMPLE_GRASPABLE`: ridge peaks, the wrinkle of the
    paper's experiments), not a per-pixel label: a grasp succeeds within `tolerance_px` of one (None =
    12 px at 320 columns, scaled with the width; the README's measurements use the same rule), and
    `distance_m` is the pixel distance times the metres per pixel at the table's depth.
    """
    from .scenes import SCENE_NAMES, sample_scene

    names = SCENE_NAMES if names is None else tuple(names)
    tol = 12.0 * shape[1] / 320 if tolerance_px is None else float(tolerance_px)
    items = []
    for name in names:
        for seed in seeds:
            def factory(name=name, seed=int(seed)):
                sc = sample_scene(name, seed=seed, shape=tuple(shape), noise=noise)
                z = sc.depth[sc.depth > 0]
                mpp = float(np.median(z)) / 1000.0 / float(sc.intrinsics[0])
                judge = feature_judge(_feature_points(sc.features, SAMPLE_GRASPABLE[name]), tolerance_px=tol,
                                      metres_per_px=mpp)
                return dict(depth=sc.depth, rgb=sc.rgb, intrinsics=sc.intrinsics, mask=sc.mask, judge=judge,
                            features=sc.features)
            items.append(SceneItem(f"{name}-{int(seed)}", factory=factory))
    return items


def cloth_scene_items(states, *, shape=(240, 320), noise=True, hand=None, camera_height=0.75):
    """Simulated towels (ClothState, e.g. `load_scene_set()`) as sweep items: rendered (`cloth.render`)
    and labelled (`cloth.labels.grasp_labels`) on first access, judged by `cloth.labels.judge`.

    The Kinect noise of scene i is seeded with the state's seed, so every re-render is the same frame.
    """
    def make(state):
        from .cloth import labels as lab
        from .cloth import render as ren

        sc = ren.render(state, shape=tuple(shape), camera_height=camera_height, noise=noise, seed=int(state.seed))
        labels = lab.grasp_labels(sc) if hand is None else lab.grasp_labels(sc, hand=hand)
        return dict(depth=sc.depth, rgb=sc.rgb, intrinsics=sc.intrinsics, mask=sc.cloth_mask,
                    judge=lambda px: lab.judge(labels, px), rendered=sc, labels=labels)

    items = []
    for i, st in enumerate(states):
        sid = st.scene_id or f"state{i}"
        items.append(SceneItem(sid, factory=lambda st=st: make(st)))
    return items


# ---------------------------------------------------------------------------------------- settings


def grid(**axes) -> list[dict]:
    """The cartesian product of option values: grid(window=(17, 33), voting=("hard", "soft")) -> 4 dicts.

    A scalar (or a string) is a fixed value. The first axis varies slowest.
    """
    keys, values = [], []
    for k, vals in axes.items():
        keys.append(k)
        values.append(list(vals) if isinstance(vals, (list, tuple, range)) else [vals])
    return [dict(zip(keys, combo)) for combo in itertools.product(*values)]


def scale_window(window: int, shape, reference=(480, 640)) -> int:
    """A window side given for 480 x 640 frames at the same field of view, for `shape` (nearest odd,
    at least 3): 15, 33, 65 -> 7, 17, 33 at 240 x 320."""
    s = shape[1] / reference[1]
    return max(3, 2 * int(round((window * s - 1) / 2)) + 1)


def default_grid(shape=(240, 320), backend="warp") -> list[dict]:
    """The default sweep grid of the paper's measure: windows 15 / 33 / 65 (scaled to `shape`), hard and
    soft votes, joint (2-D) and marginal (1-D) histograms; 64 x 64 bins, strategy "wrinkledness"."""
    out = []
    for w in (15, 33, 65):
        for voting in ("hard", "soft"):
            for joint in (True, False):
                out.append(dict(label=f"{'2D' if joint else '1D'} {voting} w{w}", strategy="wrinkledness",
                                window=scale_window(w, shape), voting=voting, joint=joint, backend=backend))
    return out


def _jsonable(v):
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, list):
        return [_jsonable(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in sorted(v.items())}
    return v


def setting_id(setting: dict) -> str:
    """A stable 10-hex-digit id of a setting (its options as canonical JSON; the label does not count)."""
    opts = {k: v for k, v in setting.items() if k != "label"}
    blob = json.dumps(_jsonable(opts), sort_keys=True, separators=(",", ":"))
    return hashlib.sha1(blob.encode()).hexdigest()[:10]


def setting_label(setting: dict) -> str:
    if "label" in setting:
        return str(setting["label"])
    return " ".join(f"{k}={v}" for k, v in setting.items())


def _check_settings(settings) -> list[dict]:
    from .grasp import STRATEGIES

    settings = list(settings)
    if not settings:
        raise ValueError("settings is empty: give at least one dict of select_grasp options (see grid()).")
    for s in settings:
        if not isinstance(s, dict):
            raise TypeError(f"each setting must be a dict of select_grasp options, got {type(s).__name__}.")
        if s.get("mask", "rgb") not in MASK_SOURCES:
            raise ValueError(f"setting 'mask' must be one of {MASK_SOURCES}, got {s['mask']!r} in {s}.")
        if "strategy" in s and s["strategy"] not in STRATEGIES:
            raise ValueError(f"setting strategy must be one of {STRATEGIES}, got {s['strategy']!r} in {s}.")
        for k in ("depth", "rgb", "intrinsics"):
            if k in s:
                raise ValueError(f"setting key {k!r} is the scene's; remove it from {s}.")
    ids = [setting_id(s) for s in settings]
    if len(set(ids)) != len(ids):
        dup = sorted({i for i in ids if ids.count(i) > 1})
        raise ValueError(f"the grid holds the same setting twice (ids {dup}); remove the duplicates.")
    return settings


# ------------------------------------------------------------------------------------------ table IO


def _encode(v) -> str:
    if v is None:
        return ""
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, (int, np.integer, str)):
        return str(v)
    return json.dumps(_jsonable(v), sort_keys=True)


def _decode(s: str):
    if s == "":
        return None
    if s in ("true", "false"):
        return s == "true"
    for cast in (int, float):
        try:
            return cast(s)
        except ValueError:
            pass
    if s[0] in "[{":
        try:
            return json.loads(s)
        except ValueError:
            pass
    return s


def read_results(path) -> list[dict]:
    """Rows of a sweep CSV as dicts with typed values (bool, int, float, lists; None where empty)."""
    path = Path(path)
    with open(path, newline="") as f:
        return [{k: _decode(v) for k, v in row.items()} for row in csv.DictReader(f)]


def _columns(settings) -> list[str]:
    keys = []
    for s in settings:
        for k in s:
            if k != "label" and k not in keys:
                keys.append(k)
    clash = set(keys) & set(RESULT_COLUMNS + ("setting_id", "setting_index", "label"))
    if clash:
        raise ValueError(f"setting keys {sorted(clash)} clash with result columns; rename them.")
    return ["setting_id", "setting_index", "label"] + keys + list(RESULT_COLUMNS)


def _open_table(path: Path, columns, resume):
    """Open path for appending rows; returns (file, writer, done keys). Drops a torn last line."""
    done = set()
    if path.exists() and resume:
        raw = path.read_bytes()
        if raw and not raw.endswith(b"\n"):
            raw = raw[: raw.rfind(b"\n") + 1]  # the interrupted row: recompute it
            path.write_bytes(raw)
        if raw:
            with open(path, newline="") as f:
                reader = csv.reader(f)
                header = next(reader, None)
                if header != list(columns):
                    raise ValueError(
                        f"{path} holds a sweep with other columns ({header}); expected {list(columns)}. "
                        f"Use another out= path, or resume=False to overwrite it."
                    )
                for row in reader:
                    if len(row) == len(columns):
                        done.add((row[0], row[columns.index("scene_id")]))
    else:
        raw = b""
    path.parent.mkdir(parents=True, exist_ok=True)
    f = open(path, "a" if raw else "w", newline="")
    w = csv.writer(f)
    if not raw:
        w.writerow(columns)
        f.flush()
    return f, w, done


def machine_info() -> dict:
    import jax

    info = {"python": platform.python_version(), "platform": platform.platform(), "machine": platform.machine(),
            "cpu_count": os.cpu_count(), "numpy": np.__version__, "jax": jax.__version__}
    try:
        info["devices"] = [str(d) for d in jax.local_devices()]
    except RuntimeError:  # pragma: no cover - no backend
        pass
    return info


def _write_meta(path: Path, settings, extra):
    from wrinkle_jax import __version__

    meta = {"version": __version__, "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "machine": machine_info(), "settings": [dict(setting_id=setting_id(s), **_jsonable(s)) for s in settings]}
    meta.update(extra)
    path.with_suffix(".json").write_text(json.dumps(meta, indent=1, default=str))


# ----------------------------------------------------------------------------------- grasp selection


def _mask_for(item, source):
    """The cloth mask select_grasp would use for this mask source (None: let select_grasp segment)."""
    if source == "true":
        if item.mask is None:
            raise ValueError(f"scene {item.scene_id} has no ground-truth mask; use mask='rgb' or 'depth'.")
        return np.asarray(item.mask, bool)
    return None


def _grasp_kwargs(item, setting):
    source = setting.get("mask", "rgb")
    kw = {k: v for k, v in setting.items() if k not in OWN_KEYS}
    kw["intrinsics"] = item.intrinsics
    if source == "rgb":
        if item.rgb is None:
            raise ValueError(f"scene {item.scene_id} has no rgb image; use mask='true' or 'depth'.")
        kw["rgb"] = item.rgb
    elif source == "true":
        kw["mask"] = _mask_for(item, source)
    return kw


def _judge(item, pixel, result):
    j = dict(item.judge(tuple(int(p) for p in pixel)))
    return {"success": bool(j["success"]), "distance_px": float(j["distance_px"]),
            "distance_m": float(j.get("distance_m", float("nan")))}


def _failed(message):
    return {"row": None, "col": None, "x": None, "y": None, "z": None, "score": None, "success": False,
            "distance_px": float("nan"), "distance_m": float("nan"), "error": message}


def grasp_one(item, setting) -> dict:
    """select_grasp on one scene with one setting, timed and judged: the result columns of one row."""
    from .grasp import select_grasp

    kw = _grasp_kwargs(item, setting)
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        g = select_grasp(item.depth, **kw)
    except ValueError as e:  # no cloth found, no candidate inside the mask: a failed grasp
        out = _failed(str(e))
        out.update(time_s=time.perf_counter() - t0, cpu_s=time.process_time() - c0)
        return out
    dt, dc = time.perf_counter() - t0, time.process_time() - c0
    out = {"row": g.pixel[0], "col": g.pixel[1], "x": g.point[0], "y": g.point[1], "z": g.point[2],
           "score": g.score, "time_s": dt, "cpu_s": dc, "error": None}
    out.update(_judge(item, g.pixel, g))
    return out


def shardable(setting) -> bool:
    """Settings the batched, sharded path computes: the plain wrinkledness on JAX or Warp."""
    extra = set(setting) - set(OWN_KEYS) - set(_SHARDABLE_OPTS) - set(_PICK_DEFAULTS) - {"strategy", "backend"}
    return (setting.get("strategy") == "wrinkledness" and setting.get("backend") in ("jax", "warp")
            and setting.get("continuity") is None and not extra)


def cloth_mask(item, source, depth_m=None, intrinsics=None):
    """The cloth mask as select_grasp computes it for a mask source ("rgb", "true", "depth")."""
    from . import segmentation
    from . import validation as v
    from .reference.camera import depth_to_metres

    if source == "true":
        return _mask_for(item, source)
    if depth_m is None:
        z, valid = depth_to_metres(np.asarray(item.depth))
        depth_m = np.where(valid, z, np.nan)
    if source == "rgb":
        return np.asarray(segmentation.segment_cloth_rgb(np.asarray(item.rgb), depth=depth_m)).astype(bool)
    intr = v.check_intrinsics(item.intrinsics if intrinsics is None else intrinsics, depth_m.shape)
    return np.asarray(segmentation.segment_cloth_depth(depth_m, intr)).astype(bool)


def pick_grasp(wmap, depth, mask, intrinsics, *, stride=1, margin=3, top_k=5, nms_radius=None, window=33):
    """select_grasp's choice for strategy "wrinkledness" from a precomputed map (the batched path).

    Args:
      wmap: [H', W'] wrinkledness on the stride grid. depth: [H, W]. mask: [H, W] bool cloth mask.
    Returns:
      (pixel (row, col), point (x, y, z), score).
    """
    from scipy import ndimage

    from . import validation as v
    from .grasp import peaks, point_at, upsample_nearest
    from .reference.camera import depth_to_metres, depth_to_points

    shape = np.shape(depth)
    intr = v.check_intrinsics(intrinsics, shape)
    z, valid = depth_to_metres(np.asarray(depth))
    points = depth_to_points(z, valid, intr)
    mask = np.asarray(mask, bool)
    if not mask.any():
        raise ValueError("the cloth mask is empty: no cloth was found.")
    allowed = mask
    if margin > 0:
        eroded = ndimage.binary_erosion(mask, iterations=margin)
        allowed = eroded if eroded.any() else mask
    score = upsample_nearest(np.asarray(wmap, np.float64), stride, shape)
    if stride > 1:
        g = np.zeros(shape, bool)
        g[::stride, ::stride] = True
        allowed = allowed & g if (allowed & g).any() else allowed
    score = np.where(allowed, score, np.nan)
    found = peaks(score, top_k=top_k, nms_radius=window if nms_radius is None else nms_radius)
    if not found:
        raise ValueError("no valid grasp candidate inside the cloth mask (is the mask all holes?).")
    r, c = found[0]
    return (int(r), int(c)), point_at(points, valid, (r, c)), float(score[r, c])


# ------------------------------------------------------------------------------------------ sharding


def local_devices(devices=None):
    """None or "all": every local JAX device; an int n: the first n; or a list of jax devices."""
    import jax

    devs = jax.local_devices()
    if devices is None or devices == "all":
        return list(devs)
    if isinstance(devices, (int, np.integer)) and not isinstance(devices, bool):
        if not 1 <= devices <= len(devs):
            raise ValueError(f"devices={devices}: this process has {len(devs)} local devices ({devs}).")
        return list(devs[: int(devices)])
    devices = list(devices)
    if not devices:
        raise ValueError("devices is empty; pass None for all local devices.")
    return devices


_SHARDED = {}


def sharded_wrinkledness(depth, *, mask=None, intrinsics=None, devices=None, backend="jax", **opts):
    """wrinkledness of a batch [N, H, W] with its frames split across local devices.

    `jax.jit` with a `NamedSharding` over a 1-D mesh ("frames") places block k of the batch on device k;
    `jax.shard_map` computes each block where it lives (no collective: frames are independent), with the
    JAX kernels or, for backend="warp", Warp's FFI kernels on that device. N is padded to a multiple of
    the device count by repeating the last frame; the padding is dropped from the result.

    Args:
      depth: [N, H, W] float metres or uint16 mm (NumPy). mask: [N, H, W] bool or None.
      intrinsics: one camera for the whole batch. devices: see `local_devices`.
      backend: "jax" or "warp". opts: `wrinkledness` options (window, bins, voting, joint, stride, ...).
    Returns:
      [N, H', W'] NumPy array, the same values as `wrinkledness(depth, backend=backend, ...)`.
    """
    import jax
    from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

    from .api import wrinkledness

    if backend not in ("jax", "warp"):
        raise ValueError(f"sharded_wrinkledness runs backend 'jax' or 'warp', got {backend!r}.")
    depth = np.asarray(depth)
    if depth.ndim != 3:
        raise ValueError(f"depth must be a batch [N, H, W], got shape {depth.shape}.")
    # Metres on the host, as the NumPy paths convert them: on the device XLA rewrites uint16 / 1000 as a
    # multiplication by 0.001, one ulp apart, which moves hard votes across bin edges (measured: up to
    # 0.07 nats at 240 x 320, window 33, through backend="warp" with JAX uint16 input).
    from .reference.camera import depth_to_metres

    depth = depth_to_metres(depth)[0]
    mask = np.ones(depth.shape, bool) if mask is None else np.broadcast_to(np.asarray(mask, bool), depth.shape)
    devs = local_devices(devices)
    n, d = depth.shape[0], len(devs)
    pad = (-n) % d
    if pad:
        depth = np.concatenate([depth, np.repeat(depth[-1:], pad, 0)])
        mask = np.concatenate([mask, np.repeat(mask[-1:], pad, 0)])
    intr = None if intrinsics is None else tuple(float(x) for x in intrinsics)
    key = (tuple(devs), backend, intr, tuple(sorted((k, _encode(v)) for k, v in opts.items())))
    if key not in _SHARDED:
        mesh = Mesh(np.array(devs), ("frames",))
        sharding = NamedSharding(mesh, P("frames"))

        def block(dd, mm):
            return wrinkledness(dd, mask=mm, intrinsics=intr, backend=backend, **opts)

        try:
            mapped = jax.shard_map(block, mesh=mesh, in_specs=(P("frames"), P("frames")), out_specs=P("frames"),
                                   check_vma=False)
        except (AttributeError, TypeError):  # pragma: no cover - older JAX
            from jax.experimental.shard_map import shard_map

            mapped = shard_map(block, mesh=mesh, in_specs=(P("frames"), P("frames")), out_specs=P("frames"),
                               check_rep=False)
        fn = jax.jit(mapped, in_shardings=(sharding, sharding), out_shardings=sharding)
        _SHARDED[key] = (fn, sharding)
    fn, sharding = _SHARDED[key]
    out = fn(jax.device_put(depth, sharding), jax.device_put(mask, sharding))
    return np.asarray(out)[:n]


def _batched_rows(items, setting, devices, masks_cache=None):
    """Rows for one shardable setting on a batch of items: masks on the host, maps sharded, picks.

    time_s of a row = its frame's segmentation time (measured once per frame and mask source, cached in
    masks_cache across the settings of a chunk) + the sharded maps' time over the batch's frames + its
    pick time: the same work select_grasp times on the per-scene path.
    """
    opts = {k: setting[k] for k in _SHARDABLE_OPTS if k in setting}
    pick = {k: setting.get(k, dflt) for k, dflt in _PICK_DEFAULTS.items()}
    source = setting.get("mask", "rgb")
    intr = [tuple(float(x) for x in it.intrinsics) for it in items]
    if len(set(intr)) != 1 or len({np.shape(it.depth) for it in items}) != 1:
        raise ValueError("a batch needs frames of one shape and one camera; group the scene set by camera.")
    cache = {} if masks_cache is None else masks_cache
    masks, seg_t, errors = [], [], {}
    for i, it in enumerate(items):
        key = (it.scene_id, source)
        if key not in cache:
            t0, c0 = time.perf_counter(), time.process_time()
            try:
                m, err = cloth_mask(it, source, intrinsics=intr[0]), None
            except ValueError as e:
                m, err = None, str(e)
            cache[key] = (m, err, (time.perf_counter() - t0, time.process_time() - c0))
        m, err, ts = cache[key]
        if err is not None:
            errors[i] = err
        masks.append(np.ones(np.shape(it.depth), bool) if m is None else m)
        seg_t.append(ts)
    depth = np.stack([np.asarray(it.depth) for it in items])
    t0, c0 = time.perf_counter(), time.process_time()
    maps = sharded_wrinkledness(depth, mask=np.stack(masks), intrinsics=intr[0], devices=devices,
                                backend=setting["backend"], **opts)
    t_map, c_map = (time.perf_counter() - t0) / len(items), (time.process_time() - c0) / len(items)
    rows = []
    for i, it in enumerate(items):
        t0, c0 = time.perf_counter(), time.process_time()
        if i in errors:
            r = _failed(errors[i])
        else:
            try:
                px, pt, sc = pick_grasp(maps[i], it.depth, masks[i], intr[0], stride=pick["stride"],
                                        margin=pick["margin"], top_k=pick["top_k"], nms_radius=pick["nms_radius"],
                                        window=pick["window"])
                r = {"row": px[0], "col": px[1], "x": pt[0], "y": pt[1], "z": pt[2], "score": sc, "error": None}
            except ValueError as e:
                r = _failed(str(e))
        r["time_s"] = seg_t[i][0] + t_map + (time.perf_counter() - t0)
        r["cpu_s"] = seg_t[i][1] + c_map + (time.process_time() - c0)
        if r["row"] is not None:
            r.update(_judge(it, (r["row"], r["col"]), None))
        rows.append(r)
    return rows


# --------------------------------------------------------------------------------------------- runner


def _progress(total, initial, enabled, desc):
    if not enabled:
        return None
    try:
        from tqdm.auto import tqdm
    except ImportError:
        return _PlainProgress(total, initial, desc)
    return tqdm(total=total, initial=initial, desc=desc, unit="row", file=sys.stderr)


class _PlainProgress:
    """A progress line on stderr every 5 % when tqdm is not installed."""

    def __init__(self, total, initial, desc):
        self.total, self.n, self.desc, self._next = total, initial, desc, 0

    def update(self, k=1):
        self.n += k
        if self.total and self.n >= self._next:
            print(f"{self.desc}: {self.n}/{self.total} rows", file=sys.stderr, flush=True)
            self._next = self.n + max(1, self.total // 20)

    def close(self):
        pass


def _process_info(process_index, process_count):
    if process_index is not None or process_count is not None:
        if process_index is None or process_count is None or not 0 <= process_index < process_count:
            raise ValueError(f"process_index must be in [0, process_count), got {process_index}, {process_count}.")
        return int(process_index), int(process_count)
    import jax

    return jax.process_index(), jax.process_count()


def part_path(out: Path, index: int, count: int) -> Path:
    return out.with_name(f"{out.stem}.part{index}of{count}{out.suffix}")


def run_sweep(scenes: Iterable, settings: Iterable[dict], *, out=None, resume: bool = True, progress: bool = True,
              warmup: bool = True, devices=None, batch_size: int | None = None, process_index: int | None = None,
              process_count: int | None = None, merge: bool = True) -> list[dict]:
    """Run every setting on every scene; one row per (scene, setting), appended to `out` as it comes.

    Args:
      scenes: SceneItems (or objects with scene_id, depth, rgb, intrinsics, mask and judge), e.g.
        `sample_scene_items()` or `cloth_scene_items(load_scene_set())`. Their order is the table's.
      settings: dicts of select_grasp options (plus "label", "mask"), e.g. from `grid()`.
      out: CSV path, or None to keep the table in memory only. A sidecar `.json` holds the metadata.
      resume: skip rows already in `out` (same setting_id and scene_id); False starts afresh.
      progress: a tqdm bar (or plain progress lines on stderr without tqdm).
      warmup: run each setting once, untimed, on the first scene before timing it (JIT compilation and
        Warp module loads then stay out of time_s).
      devices: None (the default): every row through select_grasp, one scene at a time. "all", a count
        or a list of local JAX devices: `shardable` settings run in batches across those devices
        (`sharded_wrinkledness`), the others still one scene at a time; a batched row's time_s is its
        frame's segmentation and pick plus the batch's map time over its frames. On a GPU machine
        pass devices="all": select_grasp's backend="warp" on NumPy frames runs Warp on the CPU.
      batch_size: frames per batched step (default 4 per device).
      process_index, process_count: this process's share of the grid (default: from jax.distributed;
        1 process when it is not initialised). With several processes, process p writes the settings
        p, p + P, ... to `<out stem>.part<p>of<P>.csv`; with merge=True process 0 waits for the others
        (a barrier over `jax.distributed`) and merges them into `out`.

    Returns:
      the rows of this process's table (including resumed ones), as dicts with typed values.
    """
    settings = _check_settings(settings)
    columns = _columns(settings)
    items = list(scenes)
    if not items:
        raise ValueError("the scene set is empty.")
    sids = [it.scene_id for it in items]
    if len(set(sids)) != len(sids):
        raise ValueError("scene_ids must be unique within a sweep.")
    pidx, pcount = _process_info(process_index, process_count)
    mine = [(i, s) for i, s in enumerate(settings) if i % pcount == pidx]
    path = None if out is None else Path(out)
    my_path = path if (path is None or pcount == 1) else part_path(path, pidx, pcount)
    from wrinkle_jax import __version__

    if my_path is not None:
        f, writer, done = _open_table(my_path, columns, resume)
        if pidx == 0:
            _write_meta(path, settings, {"process_count": pcount, "scenes": len(items), "devices": str(devices)})
    else:
        f = writer = None
        done = set()
    ids = {i: setting_id(s) for i, s in mine}
    total = len(items) * len(mine)
    bar = _progress(total, sum(1 for i, _ in mine for sid in sids if (ids[i], sid) in done), progress,
                    f"sweep {pidx + 1}/{pcount}" if pcount > 1 else "sweep")
    devs = None if devices is None else local_devices(devices)
    bsize = (4 * len(devs) if devs else 1) if batch_size is None else int(batch_size)
    rows_out: list[dict] = []
    warmed = set()
    masks_cache: dict = {}

    def emit(idx, setting, item, si, res):
        row = {"setting_id": ids[idx], "setting_index": idx, "label": setting_label(setting)}
        row.update({k: setting.get(k) for k in columns[3:-len(RESULT_COLUMNS)]})
        row.update(res)
        row.update(scene_id=item.scene_id, scene_index=si, version=__version__)
        if writer is not None:
            writer.writerow([_encode(row.get(c)) for c in columns])
            f.flush()
        rows_out.append(row)
        if bar is not None:
            bar.update(1)

    try:
        for start in range(0, len(items), bsize if devs else 1):
            chunk = list(range(start, min(len(items), start + (bsize if devs else 1))))
            for idx, setting in mine:
                todo = [si for si in chunk if (ids[idx], sids[si]) not in done]
                if not todo:
                    continue
                batched = devs is not None and shardable(setting)
                if warmup and idx not in warmed:
                    warmed.add(idx)
                    if batched:
                        _batched_rows([items[si] for si in todo], setting, devs, masks_cache)
                    else:
                        grasp_one(items[todo[0]], setting)
                if batched:
                    for si, res in zip(todo, _batched_rows([items[si] for si in todo], setting, devs, masks_cache)):
                        emit(idx, setting, items[si], si, res)
                else:
                    for si in todo:
                        emit(idx, setting, items[si], si, grasp_one(items[si], setting))
            masks_cache.clear()
            for si in chunk:
                if hasattr(items[si], "release"):
                    items[si].release()
    finally:
        if f is not None:
            f.close()
        if bar is not None:
            bar.close()
    if my_path is not None:
        rows_out = read_results(my_path)
    if pcount > 1 and merge and path is not None:
        _barrier("wrinkle_jax.sweep.done")
        if pidx == 0:
            merge_results([part_path(path, p, pcount) for p in range(pcount)], path)
    return rows_out


def _barrier(name):
    import jax
    from jax.experimental import multihost_utils

    if jax.process_count() > 1:
        multihost_utils.sync_global_devices(name)


def merge_results(parts, out) -> Path:
    """Merge part tables (same columns) into one CSV, in (scene_index, setting_index) order, as a
    single-process run writes it."""
    rows, header = [], None
    for p in parts:
        with open(p, newline="") as f:
            r = csv.reader(f)
            h = next(r)
            if header is None:
                header = h
            elif h != header:
                raise ValueError(f"{p} has other columns than {parts[0]}; these parts are not one sweep.")
            rows.extend(x for x in r if len(x) == len(h))
    si, gi = header.index("scene_index"), header.index("setting_index")
    rows.sort(key=lambda x: (int(x[si]), int(x[gi])))
    out = Path(out)
    tmp = out.with_suffix(out.suffix + ".tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)
    tmp.replace(out)
    return out


def init_distributed(coordinator_address=None, num_processes=None, process_id=None, **kw):
    """jax.distributed.initialize from arguments or the environment variables WRINKLE_COORDINATOR,
    WRINKLE_NUM_PROCESSES, WRINKLE_PROCESS_ID (then JAX's own cluster detection, e.g. SLURM)."""
    import jax

    env = os.environ
    addr = coordinator_address or env.get("WRINKLE_COORDINATOR")
    n = num_processes if num_processes is not None else env.get("WRINKLE_NUM_PROCESSES")
    pid = process_id if process_id is not None else env.get("WRINKLE_PROCESS_ID")
    if addr is None:
        jax.distributed.initialize(**kw)
    else:
        jax.distributed.initialize(coordinator_address=addr, num_processes=int(n), process_id=int(pid), **kw)
    return jax.process_index(), jax.process_count()


def comparable(rows, *, drop=("time_s", "cpu_s", "version")) -> list[tuple]:
    """Rows as sorted tuples without the timing columns: for checking that two runs agree exactly."""
    out = []
    for r in rows:
        out.append(tuple(sorted((k, _encode(v)) for k, v in r.items() if k not in drop)))
    return sorted(out)


def build_parser():
    import argparse

    p = argparse.ArgumentParser(
        prog="python -m wrinkle_jax.sweep",
        description="Run the default sweep grid (windows 15/33/65 scaled to the frames, hard/soft votes, "
        "1D/2D histograms; strategy wrinkledness) over a scene set into a resumable CSV table.")
    p.add_argument("--scenes", default="default", help="stored cloth scene set name, a .npz path, or 'sample'")
    p.add_argument("--seeds", type=int, default=4, help="seeds per sample scene variant (--scenes sample)")
    p.add_argument("--limit", type=int, default=None, help="first N scenes only")
    p.add_argument("--shape", type=int, nargs=2, default=(240, 320), metavar=("H", "W"))
    p.add_argument("--backend", default="warp", choices=("numpy", "jax", "warp"))
    p.add_argument("--devices", default=None,
                   help="shard frames across local devices: 'all' or a count (default: one scene at a time "
                   "through select_grasp; on a GPU pass --devices all so the maps run there)")
    p.add_argument("--batch-size", type=int, default=None, help="frames per sharded step (default 4 per device)")
    p.add_argument("--out", default=None,
                   help="CSV path (default benchmarks/results/sweep-<scenes>-<H>x<W>-<backend>.csv)")
    p.add_argument("--no-resume", action="store_true")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--distributed", action="store_true",
                   help="jax.distributed.initialize first (WRINKLE_COORDINATOR, WRINKLE_NUM_PROCESSES, "
                   "WRINKLE_PROCESS_ID or JAX's cluster detection); the grid is split across processes")
    return p


def main(argv=None):
    args = build_parser().parse_args(argv)
    if args.distributed:
        init_distributed()
    shape = tuple(args.shape)
    if args.scenes == "sample":
        items = sample_scene_items(seeds=range(args.seeds), shape=shape)
    else:
        from .cloth.sceneset import load_scenes

        states = load_scenes(args.scenes)
        items = cloth_scene_items(states, shape=shape)
    if args.limit is not None:
        items = items[: args.limit]
    devices = None if args.devices is None else ("all" if args.devices == "all" else int(args.devices))
    stem = f"sweep-{Path(args.scenes).stem}-{shape[0]}x{shape[1]}-{args.backend}"
    out = Path(args.out or f"benchmarks/results/{stem}.csv")
    t0 = time.perf_counter()
    rows = run_sweep(items, default_grid(shape, backend=args.backend), out=out, resume=not args.no_resume,
                     progress=not args.no_progress, devices=devices, batch_size=args.batch_size)
    wall = time.perf_counter() - t0
    by: dict[str, list] = {}
    for r in rows:
        by.setdefault(r["label"], []).append(r)
    for label, rs in by.items():
        k = sum(bool(r["success"]) for r in rs)
        print(f"{label:14s} {k:4d}/{len(rs):<4d} success  {np.median([r['time_s'] for r in rs]):.3f} s/scene")
    print(f"{len(rows)} rows in {wall:.1f} s wall ({out})")
    return 0


__all__ = [
    "MASK_SOURCES",
    "SAMPLE_GRASPABLE",
    "SceneItem",
    "cloth_mask",
    "cloth_scene_items",
    "comparable",
    "default_grid",
    "feature_judge",
    "grasp_one",
    "grid",
    "init_distributed",
    "local_devices",
    "machine_info",
    "main",
    "merge_results",
    "pick_grasp",
    "read_results",
    "run_sweep",
    "sample_scene_items",
    "scale_window",
    "setting_id",
    "shardable",
    "sharded_wrinkledness",
]
