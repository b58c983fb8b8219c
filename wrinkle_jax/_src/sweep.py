"""Parameter sweeps: a settings grid x a scene set -> a tidy results table, one row per scene and setting.

The table is a CSV file written row by row (flushed), so an interrupted sweep resumes where it stopped:
rows already in the file with the same key (setting_id, scene_id, frame shape, the scene's content hash
and the settings' schema version, see `sweep_table`) are skipped; rows of other keys stay in the file
but are not returned. One process writes a table at a time (a lock beside it). A sidecar `<name>.json` keeps the
settings, the package version and the machine. Columns: `setting_id` (a stable hash of the setting),
`setting_index`, `label`, one column per setting key (the union over the grid; empty where a setting
does not set it), `scene_id`, `scene_index`, the grasp (`row`, `col`, `x`, `y`, `z` in metres in the
camera frame, `score`), the judgement (`success`, `distance_px`, `distance_m`: from the chosen pixel to
the nearest graspable one), `shape` (HxW of the frame), `scene_hash`, `schema`, `time_s` (the grasp selection's wall time for this scene), `cpu_s` (its CPU
time, all threads of the process: on a shared machine the honest cost, as wall time there includes
waiting for a core), `error` (`select_grasp`'s message when it found no grasp; such a row counts as a
failure) and `version`.

A setting is a dict of `select_grasp` options plus two keys of its own: `label` (a display name) and
`mask` ("rgb": segment the cloth from the colour image, as the paper does, the default; "true": the
renderer's ground-truth mask; "depth": segment from depth alone).

Scale-out (the same code on a laptop, one GPU or several):
- frames: with `devices=`, settings of the plain `"wrinkledness"` strategy on the JAX or Warp backend
  run in batches `[N, H, W]` split across the local devices (`sweep_shard`); the grasp is then picked
  per frame on the host by select_grasp's own candidates step. Results are identical to a one-device
  run (tests).
- grid: under `jax.distributed` (several processes or hosts), process p of P runs settings p, p + P,
  ... into its own part file; process 0 merges the parts after a barrier (`merge_results`).

The command line (`python -m wrinkle_jax.sweep`) writes its table under `./wrinkle-jax-results/` in the
current directory unless `--out` names another path.
"""
from __future__ import annotations

import itertools
import sys
import time
from pathlib import Path
from typing import Iterable

import numpy as np

from .sweep_grasp import cloth_mask, grasp_one, pick_grasp
from .sweep_scenes import SAMPLE_GRASPABLE, SceneItem, cloth_scene_items, feature_judge, sample_scene_items
from .sweep_shard import _PICK_DEFAULTS, _batched_rows, local_devices, shardable, sharded_wrinkledness
from .progress import Progress
from .sweep_table import (KEY_COLUMNS, MASK_SOURCES, RESULT_COLUMNS, SCHEMA_VERSION, Table, _check_settings,
                          _columns, _encode, _write_meta, comparable, machine_info, merge_results, read_results,
                          row_key, setting_id, setting_label)

# Where the command-line tools write when no --out is given: a folder under the current directory.
RESULTS_DIR = "wrinkle-jax-results"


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


def window_label(window: int, shape, reference=(480, 640)) -> str:
    """The label of a window given for 480 x 640 and scaled to `shape`: the pixels used, and the
    paper's pixels where they differ ("w17 (w33 at 480x640)")."""
    used = scale_window(window, shape, reference)
    return f"w{used}" if used == window else f"w{used} (w{window} at {reference[0]}x{reference[1]})"


def default_grid(shape=(240, 320), backend="warp") -> list[dict]:
    """The default sweep grid of the paper's measure: windows 15 / 33 / 65 given for 480 x 640 (scaled to
    `shape` and labelled with the pixels used), hard and soft votes, joint (2-D) and marginal (1-D)
    histograms; 64 x 64 bins, strategy "wrinkledness"."""
    out = []
    for w in (15, 33, 65):
        for voting in ("hard", "soft"):
            for joint in (True, False):
                out.append(dict(label=f"{'2D' if joint else '1D'} {voting} {window_label(w, shape)}",
                                strategy="wrinkledness", window=scale_window(w, shape), voting=voting,
                                joint=joint, backend=backend))
    return out


def parse_grid(specs, *, backend=None) -> list[dict]:
    """A grid from command-line axes: ["window=9,17,33", "voting=hard,soft"] -> grid(window=(9, 17, 33), ...).

    Values are typed as `read_results` types cells (int, float, true / false, else text); windows are
    pixels of the actual frame. strategy defaults to "wrinkledness" and backend to `backend`.
    """
    from .sweep_table import _decode

    axes = {}
    for spec in specs:
        key, sep, vals = spec.partition("=")
        key = key.strip().replace("-", "_")
        if not sep or not key or not vals.strip():
            raise ValueError(f"--grid takes KEY=V1,V2,... (e.g. window=9,17,33 voting=hard,soft), got {spec!r}.")
        if key in axes:
            raise ValueError(f"--grid names {key!r} twice; give its values once, comma-separated.")
        axes[key] = [_decode(v.strip()) for v in vals.split(",") if v.strip()]
    axes.setdefault("strategy", "wrinkledness")
    if backend is not None:
        axes.setdefault("backend", backend)
    return grid(**axes)



# --------------------------------------------------------------------------------------------- runner


def _process_info(process_index, process_count):
    if process_index is not None or process_count is not None:
        if process_index is None or process_count is None or not 0 <= process_index < process_count:
            raise ValueError(f"process_index must be in [0, process_count), got {process_index}, {process_count}.")
        return int(process_index), int(process_count)
    import jax

    return jax.process_index(), jax.process_count()


def part_path(out: Path, index: int, count: int) -> Path:
    return out.with_name(f"{out.stem}.part{index}of{count}{out.suffix}")


def _barrier(name):
    import jax
    from jax.experimental import multihost_utils

    if jax.process_count() > 1:
        multihost_utils.sync_global_devices(name)



def _check_items(scenes) -> list:
    items = list(scenes)
    if not items:
        raise ValueError("the scene set is empty.")
    sids = [it.scene_id for it in items]
    if len(set(sids)) != len(sids):
        raise ValueError("scene_ids must be unique within a sweep.")
    return items


def _scene_key(item) -> tuple:
    """(scene_id, shape, scene_hash, schema) of a scene, as its rows' cells hold them."""
    shape = getattr(item, "frame_shape", None)
    if shape is None:
        shape = tuple(np.shape(item.depth)[:2])
    digest = getattr(item, "content_hash", None)
    if digest is None:
        from .sweep_scenes import SceneItem

        digest = SceneItem(item.scene_id, depth=item.depth, rgb=item.rgb, intrinsics=item.intrinsics,
                           mask=item.mask).content_hash
    return item.scene_id, f"{shape[0]}x{shape[1]}", digest, str(SCHEMA_VERSION)


class _Sink:
    """Where a process's rows go: its table (each row flushed as it comes, so a resume finds it), memory
    and the progress bar."""

    def __init__(self, columns, ids, table, bar, skeys):
        from wrinkle_jax import __version__

        self.columns, self.ids, self.table, self.bar, self.skeys = columns, ids, table, bar, skeys
        self.keys = columns[3:-len(RESULT_COLUMNS)]  # the settings' own columns
        self.version, self.rows = __version__, []

    def add(self, idx, setting, item, si, res):
        row = {"setting_id": self.ids[idx], "setting_index": idx, "label": setting_label(setting)}
        row.update({k: setting.get(k) for k in self.keys})
        row.update(res)
        _, shape, digest, schema = self.skeys[si]
        row.update(scene_id=item.scene_id, scene_index=si, shape=shape, scene_hash=digest, schema=int(schema),
                   version=self.version)
        if self.table is not None:
            self.table.append([_encode(row.get(c)) for c in self.columns])
        self.rows.append(row)
        self.bar.update(1)

    def close(self):
        if self.table is not None:
            self.table.close()
        self.bar.close()


def _run_chunks(items, mine, ids, done, devs, bsize, warmup, sink, skeys):
    """Every setting of `mine` on the scenes, a chunk of scenes at a time (bsize with devices, else 1).

    A chunk's scenes are released after it, so a lazily rendered scene is rendered once per chunk, not
    once per setting; rows already `done` are skipped.
    """
    step = bsize if devs else 1
    warmed, masks_cache = set(), {}
    for start in range(0, len(items), step):
        chunk = range(start, min(len(items), start + step))
        for idx, setting in mine:
            todo = [si for si in chunk if _key(ids[idx], skeys[si]) not in done]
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
                results = _batched_rows([items[si] for si in todo], setting, devs, masks_cache)
            else:
                results = (grasp_one(items[si], setting) for si in todo)  # each row written as it comes
            for si, res in zip(todo, results):
                sink.add(idx, setting, items[si], si, res)
        masks_cache.clear()
        for si in chunk:
            if hasattr(items[si], "release"):
                items[si].release()


def _key(sid, skey):
    scene_id, shape, digest, schema = skey
    return (sid, scene_id, shape, digest, schema)  # the order of KEY_COLUMNS


def run_sweep(scenes: Iterable, settings: Iterable[dict], *, out=None, resume: bool = True, progress: bool = True,
              warmup: bool = True, devices=None, batch_size: int | None = None, process_index: int | None = None,
              process_count: int | None = None, merge: bool = True) -> list[dict]:
    """Run every setting on every scene; one row per (scene, setting), appended to `out` as it comes.

    Args:
      scenes: SceneItems (or objects with scene_id, depth, rgb, intrinsics, mask and judge), e.g.
        `sample_scene_items()` or `cloth_scene_items(load_scene_set())`. Their order is the table's.
      settings: dicts of select_grasp options (plus "label", "mask"), e.g. from `grid()`.
      out: CSV path, or None to keep the table in memory only. A sidecar `.json` holds the metadata.
      resume: skip rows already in `out` of the same key (setting, scene id and content, frame shape,
        schema); False starts afresh. Another process writing `out` is refused (`SweepLocked`).
      progress: a progress line on stderr when it is a terminal (True), also when it is not ("always"),
        or none (False).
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
    items = _check_items(scenes)
    if batch_size is not None and (isinstance(batch_size, bool) or int(batch_size) < 1):
        raise ValueError(f"batch_size (--batch-size) must be a whole number >= 1, got {batch_size!r}.")
    pidx, pcount = _process_info(process_index, process_count)
    mine = [(i, s) for i, s in enumerate(settings) if i % pcount == pidx]
    path = None if out is None else Path(out)
    my_path = path if (path is None or pcount == 1) else part_path(path, pidx, pcount)
    bar = None
    table = None if my_path is None else Table(my_path, columns, resume)
    try:
        done = set() if table is None else table.done
        if my_path is not None and pidx == 0:
            _write_meta(path, settings, {"process_count": pcount, "scenes": len(items), "devices": str(devices),
                                         "schema": SCHEMA_VERSION})
        ids = {i: setting_id(s) for i, s in mine}
        skeys = [_scene_key(it) for it in items]
        wanted = {_key(ids[i], k) for i, _ in mine for k in skeys}
        n_done = len(wanted & done)
        bar = Progress(len(items) * len(mine), f"sweep {pidx + 1}/{pcount}" if pcount > 1 else "sweep",
                       enabled=progress, initial=n_done, unit="rows")
        devs = None if devices is None else local_devices(devices)
        bsize = (4 * len(devs) if devs else 1) if batch_size is None else int(batch_size)
        sink = _Sink(columns, ids, table, bar, skeys)
        _run_chunks(items, mine, ids, done, devs, bsize, warmup, sink, skeys)
    finally:
        if bar is not None:
            bar.close()
        if table is not None:
            table.close()
    if my_path is None:
        rows_out = sink.rows
    else:
        rows_out, seen = [], set()
        for r in read_results(my_path) if my_path.exists() else []:
            k = row_key(r)
            if k in wanted and k not in seen:  # a table written twice over (older versions) holds repeats
                seen.add(k)
                rows_out.append(r)
    if pcount > 1 and merge and path is not None:
        _barrier("wrinkle_jax.sweep.done")
        if pidx == 0:
            merge_results([part_path(path, p, pcount) for p in range(pcount)], path)
    return rows_out


def init_distributed(coordinator_address=None, num_processes=None, process_id=None, **kw):
    """`jax.distributed.initialize` for a sweep split across processes; returns (process index, count).

    Args:
      coordinator_address: "host:port" of process 0. None (the default): JAX's own cluster detection
        (e.g. SLURM) finds the coordinator, the process count and this process's id.
      num_processes, process_id: the process count and this process's id (None: detected).
      kw: further `jax.distributed.initialize` options (e.g. initialization_timeout).
    """
    import jax

    jax.distributed.initialize(coordinator_address=coordinator_address,
                               num_processes=None if num_processes is None else int(num_processes),
                               process_id=None if process_id is None else int(process_id), **kw)
    return jax.process_index(), jax.process_count()


def _count(lo, what):
    """An argparse type: a whole number >= lo."""
    def parse(text):
        import argparse

        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what} must be a whole number, got {text!r}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"{what} must be >= {lo}, got {v}")
        return v
    return parse


def add_scene_arguments(p):
    """--scenes, --seeds, --limit, --shape: which frames a sweep or an evaluation runs on."""
    p.add_argument("--scenes", default=None,
                   help="stored cloth scene set name (wrinkle_jax/data/cloth_scenes_<name>.npz), a .npz path, "
                   "or 'sample' (the procedural sample scenes); default: default ('sample' when Warp, which "
                   "renders the cloth scenes, is not installed)")
    p.add_argument("--seeds", type=_count(1, "--seeds"), default=4, help="seeds per sample scene variant (--scenes sample)")
    p.add_argument("--limit", type=_count(1, "--limit"), default=None, help="the first N scenes only")
    p.add_argument("--shape", type=_count(8, "--shape"), nargs=2, default=(240, 320), metavar=("H", "W"))


def build_parser():
    import argparse

    p = argparse.ArgumentParser(
        prog="python -m wrinkle_jax.sweep",
        description="Run a sweep grid over a scene set into a resumable CSV table: by default windows 15/33/65 "
        "given for 480x640 and scaled to the frames, hard/soft votes, 1D/2D histograms, strategy "
        "wrinkledness; or the grid of --grid.")
    add_scene_arguments(p)
    p.add_argument("--backend", default=None, choices=("numpy", "jax", "warp"),
                   help="backend of the maps (default warp; jax when Warp is not installed)")
    p.add_argument("--grid", nargs="+", default=None, metavar="KEY=V1,V2",
                   help="the settings grid instead of the default, e.g. --grid window=9,17,33 voting=hard,soft "
                   "(select_grasp options; windows in pixels of the frames; strategy wrinkledness and the "
                   "backend unless given)")
    p.add_argument("--devices", default=None,
                   help="shard frames across local devices: 'all' or a count (default: one scene at a time "
                   "through select_grasp; on a GPU pass --devices all so the maps run there)")
    p.add_argument("--batch-size", type=_count(1, "--batch-size"), default=None,
                   help="frames per sharded step (default 4 per device)")
    p.add_argument("--out", default=None,
                   help=f"CSV path (default {RESULTS_DIR}/sweep-<scenes>-<H>x<W>-<backend>.csv under the "
                   "current directory)")
    p.add_argument("--no-resume", action="store_true")
    p.add_argument("--no-progress", action="store_true", help="no progress line")
    p.add_argument("--progress", action="store_true",
                   help="a progress line on stderr even when it is not a terminal (default: only on one)")
    p.add_argument("--distributed", action="store_true",
                   help="jax.distributed.initialize first; the grid is split across processes (without "
                   "--coordinator, JAX's cluster detection finds the processes)")
    p.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                   help="address of process 0 for --distributed (default: detected by JAX)")
    p.add_argument("--num-processes", type=int, default=None,
                   help="process count for --distributed (default: detected)")
    p.add_argument("--process-id", type=int, default=None,
                   help="this process's id for --distributed (default: detected)")
    return p


def has_warp() -> bool:
    try:
        import warp  # noqa: F401
    except ImportError:
        return False
    return True


WARP_EXTRA = "pip install 'wrinkle-jax[warp]'"


def resolve_backend_and_scenes(p, backend, scenes, *, fallback="jax"):
    """The backend and scene set to use: Warp's defaults when it is installed; without it, the defaults
    fall back (`fallback`, the procedural sample scenes), one line on stderr each, and an explicit
    request for Warp (--backend warp, a cloth scene set to render) is refused naming the extra."""
    need = (backend in (None, "warp")) or (scenes != "sample")
    if not need or has_warp():
        return backend or "warp", scenes or "default"
    if backend == "warp":
        p.error(f"--backend warp needs Warp, which is not installed: {WARP_EXTRA} (or --backend jax / numpy)")
    if scenes not in (None, "sample"):
        p.error(f"--scenes {scenes}: rendering the cloth scenes needs Warp, which is not installed: "
                f"{WARP_EXTRA} (or --scenes sample)")
    if backend is None:
        print(f"warp not installed: using backend {fallback} ({WARP_EXTRA} for the default)", file=sys.stderr)
    if scenes is None:
        print("warp not installed: using --scenes sample (the procedural scenes; the cloth scene set needs "
              f"Warp to render: {WARP_EXTRA})", file=sys.stderr)
    return backend or fallback, scenes or "sample"


def _load_items(args, shape):
    if args.scenes == "sample":
        return sample_scene_items(seeds=range(args.seeds), shape=shape)
    from .cloth.sceneset import load_scenes

    return cloth_scene_items(load_scenes(args.scenes), shape=shape)


def _out_path(p, args, shape):
    from .atomic import OutputError, check_output_dir

    stem = f"sweep-{Path(args.scenes).stem}-{shape[0]}x{shape[1]}-{args.backend}"
    out = Path(args.out) if args.out else Path(RESULTS_DIR) / f"{stem}.csv"
    if out.is_dir():
        p.error(f"--out {str(out)!r} is a folder; give the CSV file's path")
    try:
        check_output_dir(out.parent or Path("."), "--out's folder")
    except OutputError as e:
        p.error(str(e))
    return out


def main(argv=None):
    from .atomic import OutputError

    p = build_parser()
    args = p.parse_args(argv)
    args.backend, args.scenes = resolve_backend_and_scenes(p, args.backend, args.scenes)
    shape = tuple(args.shape)
    try:
        settings = parse_grid(args.grid, backend=args.backend) if args.grid else default_grid(shape, backend=args.backend)
    except ValueError as e:
        p.error(str(e))
    out = _out_path(p, args, shape)
    if args.distributed:
        init_distributed(args.coordinator, args.num_processes, args.process_id)
    items = _load_items(args, shape)
    if args.limit is not None:
        items = items[: args.limit]
    devices = None if args.devices is None else ("all" if args.devices == "all" else int(args.devices))
    progress = False if args.no_progress else ("always" if args.progress else True)
    t0 = time.perf_counter()
    try:
        rows = run_sweep(items, settings, out=out, resume=not args.no_resume, progress=progress, devices=devices,
                         batch_size=args.batch_size)
    except (OutputError, ValueError) as e:
        print(f"{p.prog}: error: {e}", file=sys.stderr)
        return 1
    wall = time.perf_counter() - t0
    by: dict[str, list] = {}
    for r in rows:
        by.setdefault(r["label"], []).append(r)
    width = max([14] + [len(str(k)) for k in by])
    for label, rs in by.items():
        k = sum(bool(r["success"]) for r in rs)
        print(f"{label:{width}s} {k:4d}/{len(rs):<4d} success  {np.median([r['time_s'] for r in rs]):.3f} s/scene")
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
    "parse_grid",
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
    "window_label",
    "shardable",
    "sharded_wrinkledness",
]
