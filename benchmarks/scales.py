"""How the wrinkledness entropy stage scales, against its peers, and whether the project's speed targets are met.

    python benchmarks/scales.py                       # CPU defaults, about five minutes on 2 cores
    python benchmarks/scales.py --device gpu          # the GPU preset (batch 32, soft, up to 960x1280)
    python benchmarks/scales.py --sections targets --voting soft --grad ...

Sections (`--sections`, comma list):
  pixels   time against image size (--sizes), at --window, --bins, --voting, --mode
  window   time against window side (--windows) at --sweep-size
  bins     time against bins per axis (--bins-sweep) at --sweep-size
  targets  the issue's target cases at --target-size (480x640): hard / soft / marginal, forward and
           value_and_grad, windows 15 and 65, skimage on the masked and on the full frame
  memory   peak memory for one 960x1280 frame, window 65, 64 x 64 bins
  stride   the `stride` trade: time of select_grasp(strategy="wrinkledness") and how far its grasp
           lands from the dense map's (seeds --stride-seeds)
  pipeline the whole calls a user waits for: select_grasp with its defaults (one frame and a batch),
           wrinkledness on a batch beside its two stages called apart (benchmarks/_pipeline.py)

The targets section also times a stored physics-simulated towel rendered with its table and Kinect-like
noise, every pixel voting (scene "towel"): the frame a camera gives when no mask is at hand. Targets
named "M2" are the second speed milestone's (on that frame where it says "full frame").

Each timing: one warm-up call (compilation), then repeats until `--budget` seconds or `--repeats`
calls, each synchronised (`block_until_ready`, results copied back), the median kept. A target that is a
ratio of two rows is then timed again in alternating blocks (`--interleave` rounds, A B then B A, so a
drift of the machine's speed falls on both alike; a block is an untimed call and then back-to-back
calls for at least 0.25 s, its median kept, so neither function is timed cold straight after the
other), and judged on the medians of that; the sequential ratio stays in the JSON beside it
(`ratio_sequential`). Rows:
  numpy      the NumPy reference (the specification; skips empty bins, works in each bin's bounding box)
  jax        the JAX backend (sparse (tile, bin) walk, see wrinkle_jax/_src/jax_impl/entropy.py)
  warp       the Warp backend through the public API (skipped with a note when Warp is missing)
  skimage    skimage.filters.rank.entropy on the hard-vote code image (joint; an exact oracle) or two
             calls on the bin images (marginal), CPU, hard votes only; `scene` says on which frame:
             "masked" = the cloth only (skimage skips masked pixels, so this is its cheap case),
             "full" = every pixel with a normal (table included), the frame skimage usually gets
  plain-jax  the obvious port: one-hot bins, cumsum integral images, a scan over 64-bin chunks
  jax-dense  the JAX backend's former dense method (dense over all bins, reduce_window box sums), for
             before/after numbers in one run (peer, off by default: --peers skimage,plain-jax,jax-dense)
Peak memory: host peak traced by tracemalloc for numpy/skimage (NumPy reports its buffers to it); for
JAX on CPU the compiled program's buffers (XLA memory_analysis: arguments + outputs + temporaries);
on GPU the device's peak_bytes_in_use, reset per row where the runtime allows; JAX 0.11 on CUDA does
not, so the peak is the process's running high-water mark and a row that did not raise it is marked
as not measured (run `--sections memory --backends X` alone, one process per backend), and every GPU
row also gets XLA's memory_analysis of its program (`xla_program_bytes`). Warp rows: on CPU the
process's peak RSS growth; on GPU the device peak plus the high-water mark of Warp's CUDA memory pool
(`warp_pool_high_bytes`: the scratch the kernels allocate there, which JAX's peak does not see; the sum
is an upper bound).
Results go to wrinkle-jax-results/ under the current directory (or --out) as JSON (machine, CPU/GPU,
versions, commit) and a log-log plot with fitted scaling exponents (no plot for a run without sweeps or
stride rows).

Implementation choices of the entropy engines are fields of their typed configs
(`kernels.entropy.WarpEntropyConfig`, `jax_impl.entropy.JaxEntropyConfig`); `--warp-config` and
`--jax-config` time the backends with fields changed, e.g. an A/B of one choice in two runs:

    python benchmarks/scales.py --sections targets --backends warp --warp-config '{"<field>": <value>}'
"""
from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import resource
import statistics
import sys
import time
import tracemalloc

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
sys.path.insert(0, HERE)
from _pipeline import pipeline_checks, pipeline_rows  # noqa: E402
from _provenance import RESULTS, provenance  # noqa: E402

from wrinkle_jax._src import atomic  # noqa: E402  (every file written: temporary file, then renamed)

SECTIONS = ("pixels", "window", "bins", "targets", "memory", "stride", "pipeline")


def parse_size(s):
    h, w = s.lower().split("x")
    return int(h), int(w)


def machine_info():
    info = {"platform": platform.platform(), "python": platform.python_version(), "cores": os.cpu_count()}
    try:
        with open("/proc/cpuinfo") as f:
            info["cpu"] = next((l.split(":", 1)[1].strip() for l in f if l.startswith("model name")), None)
    except OSError:
        info["cpu"] = platform.processor()
    try:
        info["loadavg_at_start"] = os.getloadavg()
    except OSError:
        pass
    try:
        import jax

        info["jax"] = jax.__version__
        info["jax_devices"] = [str(d) for d in jax.devices()]
        gpus = [d for d in jax.devices() if d.platform == "gpu"]
        if gpus:
            info["gpu"] = getattr(gpus[0], "device_kind", str(gpus[0]))
    except Exception as e:  # pragma: no cover
        info["jax_error"] = str(e)
    for mod in ("numpy", "skimage", "warp"):
        try:
            m = __import__(mod)
            info[mod] = getattr(m, "__version__", None) or getattr(getattr(m, "config", None), "version", None)
        except Exception:
            info[mod] = None
    info.update(provenance())  # commit, dirty (WRINKLE_JAX_COMMIT on the GPU machine, git_said beside it)
    return info


_SCENES = {}


def scene_angles(shape, seed=0, scene="masked"):
    """Angles and validity of a scene rendered at `shape` (realistic cloth statistics).

    scene "masked": only the cloth of the sample scene votes (its mask); "full": every pixel of the
    sample scene with a normal; "towel": every pixel with a normal of a stored physics-simulated towel
    (the default set's first scene) rendered with its table and Kinect-like noise, the frame a camera
    gives without a mask.
    """
    key = (tuple(shape), seed, scene == "towel")
    if key not in _SCENES:
        _SCENES[key] = _render_angles(tuple(shape), seed, scene == "towel")
    inc, az, finite, mask = _SCENES[key]
    return inc, az, (finite & mask) if scene == "masked" else finite


def _render_angles(shape, seed, towel):
    import wrinkle_jax as wj

    if towel:
        sc = wj.load_scene_set("default", shape=shape, noise=True)[seed]
    else:
        sc = wj.sample_scene("default", seed=seed, shape=shape)
    n = wj.estimate_normals(sc.depth, intrinsics=sc.intrinsics)
    inc, az = wj.normal_angles(n)
    return (np.nan_to_num(inc).astype(np.float32), np.nan_to_num(az).astype(np.float32), np.isfinite(inc),
            np.asarray(sc.mask))


def timed(fn, sync, repeats, budget):
    """Warm up once, then the median of up to `repeats` calls within `budget` seconds."""
    t0 = time.perf_counter()
    sync(fn())
    first = time.perf_counter() - t0
    times = []
    start = time.perf_counter()
    while len(times) < repeats and (not times or time.perf_counter() - start + times[-1] < budget):
        t = time.perf_counter()
        sync(fn())
        times.append(time.perf_counter() - t)
    return {"first_s": first, "median_s": statistics.median(times), "repeats": len(times), "min_s": min(times)}


def case_key(case):
    return json.dumps({k: v for k, v in case.items() if k != "section"}, sort_keys=True, default=str)


def interleaved(a, b, rounds, budget, block_s=0.25):
    """Time calls a and b = (fn, sync) in alternating blocks, a b then b a, for `rounds` rounds (at least
    3, fewer rounds past `budget` seconds once 3 are done): (median a, median b, rounds), each the median
    over rounds of a block's median. A block is one untimed call, then timed calls back to back until
    they add up to `block_s` (at least one): single calls straight after the other function read slow
    on this VM (Warp's 8 ms hard map 12-15 ms after each 0.5 s skimage call, warm-up call or not; the
    second core idles meanwhile), while a block comes back to the steady state that sequential repeats
    measure."""
    ta, tb = [], []
    start = time.perf_counter()

    def block(fn, sync):
        sync(fn())
        times = []
        while not times or sum(times) < block_s:
            t = time.perf_counter()
            sync(fn())
            times.append(time.perf_counter() - t)
        return statistics.median(times)

    for i in range(max(rounds, 1)):
        for (fn, sync), out in ((a, ta), (b, tb)) if i % 2 == 0 else ((b, tb), (a, ta)):
            out.append(block(fn, sync))
        if i + 1 >= min(3, rounds) and time.perf_counter() - start > budget:
            break
    return statistics.median(ta), statistics.median(tb), len(ta)


def _rss_bytes():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def entropy_config(backend, args):
    """The typed config the entropy stage of `backend` runs with: its device's default_config with the
    fields of --warp-config / --jax-config (JSON) replaced, or None (the library's own default)."""
    import dataclasses

    text = {"warp": args.warp_config, "jax": args.jax_config}.get(backend)
    if not text:
        return None
    if backend == "warp":
        from wrinkle_jax.kernels import entropy as mod

        base = mod.default_config("cuda" if args.device == "gpu" else "cpu")
    else:
        from wrinkle_jax._src.jax_impl import entropy as mod

        base = mod.default_config("gpu" if args.device == "gpu" else "cpu")
    def frozen(v):  # JSON lists as tuples: the configs are hashable (static under jit)
        return tuple(frozen(x) for x in v) if isinstance(v, list) else v

    return dataclasses.replace(base, **{k: frozen(v) for k, v in json.loads(text).items()})


def run_case(case, args):
    """One row: a backend or peer on one configuration. Returns a dict (with its timed call, (fn, sync),
    under "_call", for main to take out), or None when it does not apply."""
    import jax
    import jax.numpy as jnp

    import peers
    import wrinkle_jax as wj

    (h, w), window, bins, voting, joint, backend = (case[k] for k in ("size", "window", "bins", "voting", "joint", "backend"))
    grad, n, scene = case.get("grad", False), case.get("batch", 1), case.get("scene", "masked")
    gpu = args.device == "gpu"
    if backend in ("numpy", "skimage") and (gpu or n > 1 or grad):
        return None
    if backend == "skimage" and voting != "hard":
        return None
    if backend == "numpy" and h * w > args.numpy_max_pixels:
        return None
    if backend in ("plain-jax", "jax-dense") and (h * w > args.plain_max_pixels or
                                                  case["section"] not in args.plain_sections.split(",")):
        return None
    if grad and voting != "soft":
        return None
    inc, az, valid = scene_angles((h, w), scene=scene)
    if n > 1:
        inc, az, valid = (np.stack([a] * n) for a in (inc, az, valid))
    opts = dict(window=window, bins=bins, voting=voting, joint=joint)
    mem, mem_kind = None, None

    if backend in ("numpy", "skimage"):
        if backend == "skimage":
            codes = peers.codes_hard(inc, az, valid, bins, joint)
            fn = lambda: peers.skimage_entropy(codes, valid, window)  # noqa: E731
        else:
            fn = lambda: wj.angle_entropy(inc, az, valid=valid, **opts)  # noqa: E731
        tracemalloc.start()
        r = timed(fn, lambda x: None, args.repeats, args.budget)
        call = (fn, lambda x: None)
        mem, mem_kind = tracemalloc.get_traced_memory()[1], "tracemalloc peak"
        tracemalloc.stop()
    else:
        dev = jax.devices("gpu")[0] if gpu else jax.devices("cpu")[0]
        ji, ja, jv = (jax.device_put(jnp.asarray(a), dev) for a in (inc, az, valid))
        if backend in ("plain-jax", "jax-dense"):
            port = peers.plain_jax_port if backend == "plain-jax" else peers.dense_jax_backend
            f1 = port(window, bins, voting, joint)
            f = jax.jit(jax.vmap(f1)) if n > 1 else f1
        else:
            cfg = entropy_config(backend, args)
            extra = {} if cfg is None else {"config": cfg}
            f = jax.jit(lambda i, a, v: wj.angle_entropy(i, a, valid=v, backend=backend, **opts, **extra))
        target = f
        if grad:
            target = jax.jit(jax.value_and_grad(lambda i, a, v: jnp.sum(f(i, a, v)), argnums=(0, 1)))
        reset, peak0 = False, None
        if gpu:
            try:
                dev.reset_memory_stats() if hasattr(dev, "reset_memory_stats") else None
            except Exception:
                pass
            s0 = dev.memory_stats() or {}
            peak0 = s0.get("peak_bytes_in_use")
            # a reset that worked leaves the peak at what is in use now (checked, not assumed)
            reset = peak0 is not None and peak0 <= s0.get("bytes_in_use", -1)
        rss0 = _rss_bytes()
        try:
            r = timed(lambda: target(ji, ja, jv), jax.block_until_ready, args.repeats, args.budget)
        except Exception as e:  # a backend that cannot run this case says why in the results
            return {**case, "error": f"{type(e).__name__}: {e}"[:400]}
        call = (lambda: target(ji, ja, jv), jax.block_until_ready)
        xla = _xla_bytes(target, ji, ja, jv) if gpu or backend != "warp" else None  # CPU Warp: RSS instead
        warp_high = None
        if gpu:
            stats = dev.memory_stats() or {}
            mem = stats.get("peak_bytes_in_use")
            mem_kind = gpu_peak_kind(reset, peak0, mem)
            if backend == "warp" and mem is not None and mem_kind != RUNNING_PEAK_NOT_THIS_ROW:
                # Warp's scratch inside the kernel calls comes from Warp's own CUDA pool, which JAX's
                # peak does not see: add the pool's high-water mark (an upper bound of the sum)
                warp_high = _warp_pool_high()
                if warp_high is None:
                    mem_kind = "not measured: Warp's CUDA memory pool is off (its allocations are not counted)"
                    mem = None
                else:
                    mem, mem_kind = mem + warp_high, mem_kind + " + Warp CUDA pool high-water mark"
        elif backend == "warp":
            grew = _rss_bytes() - rss0
            # ru_maxrss has no reset: a row that stays below an earlier peak measured nothing (not 0 bytes)
            mem, mem_kind = ((grew, "process peak RSS growth") if grew > 0 else
                             (None, "not measured: the process's peak RSS was set before this row (no reset); run "
                                    "the memory section alone, one backend per process"))
        else:
            mem, mem_kind = xla, "XLA memory_analysis (args + outputs + temps)"
    out = {**case, **r, "_call": call, "per_frame_s": r["median_s"] / n, "peak_bytes": mem, "peak_kind": mem_kind,
           "device": args.device, "process_max_rss_bytes": _rss_bytes()}
    if gpu:
        out["xla_program_bytes"] = xla
        if backend == "warp":
            out["warp_pool_high_bytes"] = warp_high
    return out


def _xla_bytes(target, *args):
    """The compiled program's own buffers by XLA's memory_analysis (arguments + outputs + temporaries;
    allocations inside Warp calls are not seen), or None where the runtime does not say."""
    try:
        ma = target.lower(*args).compile().memory_analysis()
        return int(ma.temp_size_in_bytes + ma.argument_size_in_bytes + ma.output_size_in_bytes)
    except Exception:
        return None


def _warp_pool_high():
    """High-water mark of Warp's CUDA memory pool on the current device (never reset: the process's),
    None if the pool is off or this Warp cannot say."""
    import warp as wp

    dev = wp.get_device("cuda:0")
    try:
        if not wp.is_mempool_enabled(dev):
            return None
        return int(wp.get_mempool_used_mem_high(dev))
    except (AttributeError, RuntimeError, ValueError):
        return None


def fit_exponent(xs, ys):
    xs, ys = np.asarray(xs, float), np.asarray(ys, float)
    ok = (xs > 0) & (ys > 0)
    if ok.sum() < 2:
        return None
    return float(np.polyfit(np.log(xs[ok]), np.log(ys[ok]), 1)[0])


def label(r):
    return r["backend"] + {"full": "/full", "towel": "/towel"}.get(r.get("scene"), "")


def print_row(r):
    c = r
    if "error" in r:
        print(f"{r['section']:8s} {label(r):13s} {c['size'][0]:4d}x{c['size'][1]:<4d} error: {r['error']}")
        return
    mb = "" if r.get("peak_bytes") is None else f"{r['peak_bytes'] / 2**20:.0f}"
    extra = " grad" if r.get("grad") else ""
    print(f"{r['section']:8s} {label(r):13s} {c['size'][0]:4d}x{c['size'][1]:<4d} {c['window']:4d} "
          f"{c['bins'][0]:3d}x{c['bins'][1]:<3d} {c['voting']:4s} {'joint' if c['joint'] else 'marg':5s} "
          f"{c.get('batch', 1):3d}{extra:5s} {r['median_s']*1e3:10.1f} {r['per_frame_s']*1e3:10.2f} "
          f"{r['first_s']:7.1f} {mb:>8s}", flush=True)


def stride_trade(args, backend, log):
    """Time of select_grasp(strategy="wrinkledness") per stride, and the grasp's distance to dense."""
    import wrinkle_jax as wj

    h, w = parse_size(args.target_size)
    out = []
    for seed in [int(s) for s in args.stride_seeds.split(",") if s]:
        sc = wj.sample_scene("default", seed=seed, shape=(h, w))
        dense = None
        for k in [int(s) for s in args.strides.split(",")]:
            def fn():
                return wj.select_grasp(sc.depth, mask=sc.mask, intrinsics=sc.intrinsics, strategy="wrinkledness",
                                       window=args.window, bins=args.bins, voting=args.voting, stride=k,
                                       backend=backend)
            r = timed(fn, lambda x: None, args.repeats, args.budget)
            g = fn()
            if dense is None:
                dense = g.pixel
            d = float(math.hypot(g.pixel[0] - dense[0], g.pixel[1] - dense[1]))
            row = {"section": "stride", "backend": backend, "seed": seed, "stride": k, "size": [h, w],
                   "window": args.window, "bins": [args.bins, args.bins], "voting": args.voting,
                   "median_s": r["median_s"], "first_s": r["first_s"], "repeats": r["repeats"],
                   "pixel": [int(g.pixel[0]), int(g.pixel[1])], "distance_to_dense_px": d}
            out.append(row)
            log(f"stride   {backend:13s} seed {seed} stride {k}: {r['median_s']*1e3:8.1f} ms, grasp {row['pixel']}, "
                f"{d:5.1f} px from the dense map's")
    summary = {}
    for k in sorted({r["stride"] for r in out}):
        rs = [r for r in out if r["stride"] == k]
        summary[k] = {"median_time_s": statistics.median(r["median_s"] for r in rs),
                      "within_12px": sum(r["distance_to_dense_px"] <= 12 for r in rs), "frames": len(rs),
                      "max_distance_px": max(r["distance_to_dense_px"] for r in rs)}
    return out, summary


RUNNING_PEAK_NOT_THIS_ROW = "device running peak, set before this row (not this row's: no reset)"


def gpu_peak_kind(reset: bool, peak_before, peak_after) -> str:
    """What a GPU row's peak_bytes_in_use means. Without a working reset (seen with JAX 0.11.2 on an
    H100) the peak is the process's high-water mark: this row's own only if the row raised it, else an
    earlier row's, which says nothing of this one."""
    if reset or peak_after is None:
        return "device peak_bytes_in_use"
    if peak_before is None or peak_after > peak_before:
        return "device running peak, raised by this row (buffers still held by earlier rows included)"
    return RUNNING_PEAK_NOT_THIS_ROW


def find(rows, **kw):
    for r in rows:
        if "median_s" in r and all((tuple(r.get(k)) if isinstance(r.get(k), list) else r.get(k)) == v
                                   for k, v in kw.items()):
            return r
    return None


def target_checks(rows, args, remeasure=None):
    """Each speed target: the measured ratio, pass or miss, and by how much."""
    return ratio_checks(rows, args, remeasure) + memory_checks(rows)


def verdict(name, ratio, limit, kind, note="", **extra):
    """One target's check: kind "faster" (ratio = a peer's time over ours, needs >= limit) or "ratio"
    (needs <= limit); pass or miss, and by how much."""
    if kind == "faster":
        ok = ratio >= limit
        miss = "" if ok else f"{limit / ratio:.1f}x short"
    else:
        ok = ratio <= limit
        miss = "" if ok else f"{ratio / limit:.2f}x over"
    return {"target": name, "ratio": ratio, "limit": limit, "status": "pass" if ok else "miss", "by": miss,
            "note": note, **extra}


def ratio_checks(rows, args, remeasure=None):
    """The targets that compare two rows (or a row with a limit). remeasure(num, den), where given,
    returns (num seconds, den seconds, rounds) timed interleaved, or None; the verdict then uses those."""
    gpu = args.device == "gpu"
    size = parse_size(args.target_size)
    b64 = (64, 64)
    checks = []
    add = ratio_adder(checks, remeasure)

    base = dict(size=size, window=33, bins=b64, joint=True)
    if not gpu:
        for be in ("jax", "warp"):
            for scene in ("masked", "full"):
                add(f"CPU hard joint: {be} >= 50x faster than skimage ({scene} frame)",
                    find(rows, section="targets", backend="skimage", voting="hard", scene=scene, **base),
                    find(rows, section="targets", backend=be, voting="hard", scene=scene, grad=False, **base), 50, "faster")
            add(f"CPU soft <= 3x hard: {be}",
                find(rows, section="targets", backend=be, voting="soft", scene="masked", grad=False, **base),
                find(rows, section="targets", backend=be, voting="hard", scene="masked", grad=False, **base), 3, "ratio")
            add(f"CPU marginal: {be} >= 2x faster than two skimage calls",
                find(rows, section="targets", backend="skimage", voting="hard", scene="masked", size=size, window=33, bins=b64, joint=False),
                find(rows, section="targets", backend=be, voting="hard", scene="masked", grad=False, size=size, window=33, bins=b64, joint=False), 2, "faster")
    for be in ("jax", "warp"):
        w15 = find(rows, section="targets", backend=be, voting=args.voting, scene="masked", grad=False, size=size, window=15, bins=b64, joint=True)
        w65 = find(rows, section="targets", backend=be, voting=args.voting, scene="masked", grad=False, size=size, window=65, bins=b64, joint=True)
        add(f"{args.device.upper()} window 65 <= 2x window 15: {be}", w65, w15, 2, "ratio")
        fwd = find(rows, section="targets", backend=be, voting="soft", scene="masked", grad=False, **base)
        vg = find(rows, section="targets", backend=be, voting="soft", scene="masked", grad=True, **base)
        add(f"{args.device.upper()} value_and_grad soft <= 3x forward: {be}", vg, fwd, 3, "ratio")
    if gpu:
        plain = find(rows, section="targets", backend="plain-jax", voting="soft", scene="masked", grad=False, **base)
        warp = find(rows, section="targets", backend="warp", voting="soft", scene="masked", grad=False, **base)
        jaxr = find(rows, section="targets", backend="jax", voting="soft", scene="masked", grad=False, **base)
        add("GPU warp >= 50x faster than the plain JAX port (soft, batch)", plain, warp, 50, "faster")
        add("GPU pure JAX >= 5x faster than the plain JAX port (soft, batch)", plain, jaxr, 5, "faster")
        if warp is not None:
            ms = warp["per_frame_s"] * 1e3
            checks.append(verdict("GPU warp <= 0.5 ms per frame (soft, batch)", ms / 0.5, 1.0, "ratio",
                                  f"{ms:.3f} ms per frame at batch {warp.get('batch')}"))
    return checks + milestone2_checks(rows, args, remeasure)


def ratio_adder(checks, remeasure):
    """add(name, num, den, limit, kind, note): one ratio target appended to `checks`, re-timed by
    `remeasure` (interleaved blocks) where it is given."""

    def add(name, num, den, limit, kind, note=""):
        if num is None or den is None:
            checks.append({"target": name, "status": "not measured", "note": note})
            return
        ratio = num["per_frame_s"] / den["per_frame_s"]
        extra = {}
        again = remeasure(num, den) if remeasure is not None else None
        if again is not None:
            # same batch on both sides: the ratio of the call medians is the per-frame ratio
            extra = {"ratio_sequential": ratio, "interleaved_rounds": again[2],
                     "interleaved_s": [again[0], again[1]]}
            ratio = again[0] / again[1]
        checks.append(verdict(name, ratio, limit, kind, note, **extra))

    return add


def milestone2_checks(rows, args, remeasure=None):
    """The second speed milestone's targets ("M2"), on the towel's full noisy frame unless named "mask"."""
    gpu, dev = args.device == "gpu", args.device.upper()
    checks = []
    add = ratio_adder(checks, remeasure)
    size = parse_size(args.target_size)
    base = dict(size=size, window=33, bins=(64, 64), joint=True, scene="towel")

    def t(be, voting, grad=False, **kw):
        return find(rows, section="targets", backend=be, voting=voting, grad=grad, **{**base, **kw})

    def absolute(name, r, limit_ms):
        if r is None:
            checks.append({"target": name, "status": "not measured"})
            return
        ms = r["per_frame_s"] * 1e3
        checks.append(verdict(name, ms / limit_ms, 1.0, "ratio", f"{ms:.3f} ms per frame at batch {r.get('batch')}"))

    if gpu:
        absolute("M2 GPU warp <= 0.15 ms per frame, cloth mask (soft, batch)",
                 t("warp", "soft", scene="masked"), 0.15)
        absolute("M2 GPU warp <= 0.5 ms per frame, full frame (soft, batch)", t("warp", "soft"), 0.5)
        add("M2 GPU value_and_grad soft <= 2x forward, full frame: warp", t("warp", "soft", True), t("warp", "soft"),
            2, "ratio")
        add("M2 GPU window 65 <= 1.3x window 15, full frame: warp", t("warp", args.voting, window=65),
            t("warp", args.voting, window=15), 1.3, "ratio")
        add("M2 GPU jax >= 30x faster than the plain JAX port, full frame (soft, batch)", t("plain-jax", "soft"),
            t("jax", "soft"), 30, "faster")
        absolute("M2 GPU jax <= 1.5 ms per frame, full frame (soft, batch)", t("jax", "soft"), 1.5)
        add("M2 GPU window 65 <= 2x window 15, full frame: jax", t("jax", args.voting, window=65),
            t("jax", args.voting, window=15), 2, "ratio")
    else:
        add("M2 CPU hard joint: warp >= 100x faster than skimage, full frame", t("skimage", "hard"), t("warp", "hard"),
            100, "faster")
        add("M2 CPU soft <= 3x hard, full frame: warp", t("warp", "soft"), t("warp", "hard"), 3, "ratio")
        add("M2 CPU window 65 <= 1.3x window 15, full frame: warp", t("warp", args.voting, window=65),
            t("warp", args.voting, window=15), 1.3, "ratio")
        add("M2 CPU hard joint: jax >= 10x faster than skimage, full frame", t("skimage", "hard"), t("jax", "hard"),
            10, "faster")
    return checks


def memory_checks(rows):
    """Peak memory of each memory row against 1.5 GB."""
    checks = []
    for r in rows:
        if r.get("section") != "memory" or "median_s" not in r:
            continue
        (h, w), (nb0, nb1) = r["size"], r["bins"]
        name = f"peak memory <= 1.5 GB, {h}x{w} w{r['window']} {nb0}x{nb1} {r['voting']}: {label(r)}"
        if r.get("peak_kind") == RUNNING_PEAK_NOT_THIS_ROW:
            checks.append({"target": name, "status": "not measured", "note": "an earlier row's running peak (no "
                           "reset on this runtime): run the memory section alone, one backend per process"})
        elif r.get("peak_bytes") is None or r["peak_bytes"] <= 0:  # 0 bytes is a peak nobody measured
            checks.append({"target": name, "status": "not measured", "note": r.get("peak_kind") or "no peak reported"})
        else:
            checks.append(verdict(f"{name} ({r.get('peak_kind')})", r["peak_bytes"] / 1.5e9, 1.0, "ratio"))
            checks.append(verdict(f"M2 {name.replace('1.5 GB', '1 GB')} ({r.get('peak_kind')})", r["peak_bytes"] / 1e9,
                                  1.0, "ratio"))
    return checks


def towel_cases(towel, ours, peer_list, gpu, voting):
    """The targets section's rows on the towel's full noisy frame (the second milestone's cases)."""
    if gpu:
        cases = [dict(towel, voting="soft", backend=b) for b in ours + [x for x in peer_list if x == "plain-jax"]]
        cases += [dict(towel, voting="hard", backend="warp")] if "warp" in ours else []
    else:
        cases = [dict(towel, voting="hard", backend=b) for b in ours + [x for x in peer_list if x == "skimage"]]
        cases += [dict(towel, voting="soft", backend=b) for b in ours]
    cases += [dict(towel, voting="soft", grad=True, backend=b) for b in ours]
    for wdw in (15, 65):
        cases += [dict(towel, voting=voting, window=wdw, backend=b) for b in ours]
    return cases


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cpu", choices=("cpu", "gpu"))
    p.add_argument("--sections", default=None, help=f"comma list of {', '.join(SECTIONS)} (default: all)")
    p.add_argument("--backends", default="numpy,jax,warp", help="comma list of numpy, jax, warp")
    p.add_argument("--peers", default="skimage,plain-jax", help="comma list of skimage, plain-jax ('' for none)")
    p.add_argument("--sizes", default=None, help="pixel sweep, HxW comma list (CPU 120x160,240x320,480x640; "
                   "GPU adds 960x1280)")
    p.add_argument("--windows", default="15,33,65", help="window sweep (at --sweep-size)")
    p.add_argument("--bins-sweep", default="16,32,64", help="bins per axis sweep (at --sweep-size)")
    p.add_argument("--sweep-size", default=None, help="size of the window and bins sweeps (CPU 240x320, GPU 480x640)")
    p.add_argument("--target-size", default="480x640")
    p.add_argument("--scenes", default="masked,full,towel",
                   help="frames of the targets section: masked (the sample's cloth), full (the sample, every pixel), "
                        "towel (a stored towel with its table and noise, every pixel)")
    p.add_argument("--memory-size", default="960x1280")
    p.add_argument("--window", type=int, default=33)
    p.add_argument("--bins", type=int, default=64)
    p.add_argument("--voting", default=None, choices=("hard", "soft"), help="CPU default hard, GPU soft")
    p.add_argument("--mode", default="joint", choices=("joint", "marginal"))
    p.add_argument("--batch", type=int, default=None, help="frames per call (CPU default 1, GPU 32)")
    p.add_argument("--grad", action="store_true", help="time jax.value_and_grad in the sweeps (soft voting only)")
    p.add_argument("--strides", default="1,2,4,8")
    p.add_argument("--stride-seeds", default="0,1,2")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--budget", type=float, default=3.0, help="seconds of repeats per measurement")
    p.add_argument("--interleave", type=int, default=5,
                   help="rounds of the interleaved re-timing of each ratio target (at least 3 unless 0 = off; "
                        "stops after 2 x --budget seconds)")
    p.add_argument("--numpy-max-pixels", type=int, default=1280 * 960)
    p.add_argument("--plain-max-pixels", type=int, default=None,
                   help="largest frame for the plain JAX port (CPU default 240x320: 32 s a call at 480x640)")
    p.add_argument("--plain-sections", default=None,
                   help="sections where the plain port (and jax-dense) run (CPU default pixels: a 240x320 call "
                        "takes 11-30 s there; GPU default pixels,window,bins,targets)")
    p.add_argument("--warp-config", default=None,
                   help='fields of the Warp entropy config to change, as JSON (a JSON object of field: value); '
                        "default: the library's config for the device")
    p.add_argument("--jax-config", default=None,
                   help="fields of the JAX entropy config to change, as JSON; default: the library's config")
    p.add_argument("--out", default=RESULTS)
    p.add_argument("--tag", default="")
    args = p.parse_args(argv)
    gpu = args.device == "gpu"
    args.sizes = args.sizes or ("120x160,240x320,480x640,960x1280" if gpu else "120x160,240x320,480x640")
    args.sweep_size = args.sweep_size or ("480x640" if gpu else "240x320")
    args.voting = args.voting or ("soft" if gpu else "hard")
    args.batch = args.batch or (32 if gpu else 1)
    if args.plain_sections is None:
        args.plain_sections = "pixels,window,bins,targets" if gpu else "pixels"
    if args.plain_max_pixels is None:
        args.plain_max_pixels = 10**9 if gpu else 240 * 320
    sections = SECTIONS if not args.sections else tuple(s for s in args.sections.split(",") if s)
    t_start = time.perf_counter()
    notes = []

    def log(s):
        print(s, flush=True)

    backends = [b for b in args.backends.split(",") if b]
    peer_list = [b for b in args.peers.split(",") if b]
    if gpu:
        import jax

        if not any(d.platform == "gpu" for d in jax.devices()):
            p.error("--device gpu: JAX sees no GPU (jax.devices() = %s)" % jax.devices())
        backends = [b for b in backends if b != "numpy"]
        peer_list = [b for b in peer_list if b != "skimage"]
    if "warp" in backends:
        try:
            import warp  # noqa: F401
            from wrinkle_jax import kernels  # noqa: F401
        except ImportError as e:
            notes.append(f"warp rows skipped: Warp not importable ({e})")
            log(notes[-1])
            backends.remove("warp")
    mode_joint = args.mode == "joint"
    bins2 = (args.bins, args.bins)
    base = dict(window=args.window, bins=bins2, voting=args.voting, joint=mode_joint, batch=args.batch,
                grad=args.grad, scene="masked")
    everyone = backends + peer_list
    cases = []
    if "pixels" in sections:
        for s in args.sizes.split(","):
            cases += [dict(base, section="pixels", size=parse_size(s), backend=b) for b in everyone]
    if "window" in sections:
        for wdw in args.windows.split(","):
            cases += [dict(base, section="window", size=parse_size(args.sweep_size), window=int(wdw), backend=b)
                      for b in everyone]
    if "bins" in sections:
        for b_ in args.bins_sweep.split(","):
            cases += [dict(base, section="bins", size=parse_size(args.sweep_size), bins=(int(b_), int(b_)), backend=b)
                      for b in everyone]
    if "targets" in sections:
        t = dict(section="targets", size=parse_size(args.target_size), window=33, bins=(64, 64), joint=True,
                 batch=args.batch, grad=False, scene="masked")
        ours = [b for b in backends if b != "numpy"]
        if gpu:
            cases += [dict(t, voting="soft", backend=b) for b in ours + [x for x in peer_list if x in ("plain-jax", "jax-dense")]]
        else:
            for scene in [x for x in ("masked", "full") if x in args.scenes.split(",")]:
                cases += [dict(t, voting="hard", scene=scene, backend=b) for b in ours + [x for x in peer_list if x == "skimage"]]
            cases += [dict(t, voting="soft", backend=b) for b in ours]
            cases += [dict(t, voting="hard", joint=False, backend=b) for b in ours + [x for x in peer_list if x == "skimage"]]
        cases += [dict(t, voting="soft", grad=True, backend=b) for b in ours]
        for wdw in (15, 65):
            cases += [dict(t, voting=args.voting, window=wdw, backend=b) for b in ours]
        if "towel" in args.scenes.split(","):
            cases += towel_cases(dict(t, scene="towel"), ours, peer_list, gpu, args.voting)
    if "memory" in sections:
        cases += [dict(section="memory", size=parse_size(args.memory_size), window=65, bins=(64, 64), voting=args.voting,
                       joint=True, batch=1, grad=False, scene="masked", backend=b) for b in backends]

    info = machine_info()
    log(f"machine: {info.get('cpu')} x{info.get('cores')}, load {info.get('loadavg_at_start')}, gpu: {info.get('gpu')}, "
        f"jax {info.get('jax')}, warp {info.get('warp')}, commit {str(info.get('commit'))[:10]}"
        f"{' (dirty)' if info.get('dirty') else ''}")
    log(f"{'section':8s} {'backend':13s} {'size':>9s} {'win':>4s} {'bins':>7s} {'vote':4s} {'mode':5s} {'N':>3s}"
        f"{'':5s} {'median ms':>10s} {'ms/frame':>10s} {'first s':>7s} {'peak MB':>8s}")
    rows = []
    done = {}
    row_keys = {}  # id(row) -> its case key (the rows list keeps every row alive)
    # The timed call of each row the targets section uses (such a row may have been measured first in
    # another section), for the interleaved re-timing of the ratio targets; let go once that is done (a
    # call holds its row's inputs).
    target_keys = {case_key(c) for c in cases if c["section"] == "targets"}
    calls = {}

    def measure(batch):
        for c in batch:
            key = case_key(c)
            if key in done:  # the same measurement in another section: reuse it
                row = dict(done[key], section=c["section"], reused=True)
            else:
                row = run_case(c, args)
                if row is None:
                    continue
                call = row.pop("_call", None)
                if key in target_keys and call is not None:
                    calls[key] = call
                done[key] = row
            rows.append(row)
            row_keys[id(row)] = key
            print_row(row)

    def remeasure(num, den):
        a, b = calls.get(row_keys.get(id(num))), calls.get(row_keys.get(id(den)))
        if a is None or b is None or args.interleave < 1:
            return None
        return interleaved(a, b, args.interleave, 2 * args.budget)

    measure([c for c in cases if c["section"] != "memory"])
    # the ratio targets, re-timed interleaved while their calls are at hand, then let go (their inputs
    # would otherwise sit in memory under the memory rows)
    ratios = ratio_checks(rows, args, remeasure)
    calls.clear()
    measure([c for c in cases if c["section"] == "memory"])

    stride_rows, stride_summary = [], {}
    if "stride" in sections:
        sb = next((b for b in ("warp", "jax", "numpy") if b in backends), None)
        if sb is not None:
            stride_rows, stride_summary = stride_trade(args, sb, log)
            log("stride trade (select_grasp strategy='wrinkledness', %s, %s): %s" % (
                sb, args.target_size, {k: {"ms": round(v["median_time_s"] * 1e3, 1), "within 12 px": f"{v['within_12px']}/{v['frames']}",
                                           "max px": round(v["max_distance_px"], 1)} for k, v in stride_summary.items()}))

    pipe_rows = []
    if "pipeline" in sections:
        pipe_rows = pipeline_rows(args, [b for b in backends if b != "numpy"] or backends, timed, log)
        rows += pipe_rows

    fits = {}
    for sweep, xkey in (("pixels", lambda r: r["size"][0] * r["size"][1]), ("window", lambda r: r["window"]),
                        ("bins", lambda r: r["bins"][0] * r["bins"][1])):
        for b in everyone:
            rs = [r for r in rows if r.get("section") == sweep and r["backend"] == b and "median_s" in r]
            if rs:
                fits[f"{sweep}/{b}"] = fit_exponent([xkey(r) for r in rs], [r["median_s"] for r in rs])
    log("scaling exponents (time ~ x^k): " + str({k: (round(v, 2) if v is not None else None) for k, v in fits.items()}))

    checks = ratios + memory_checks(rows) + (pipeline_checks(rows, args, verdict) if pipe_rows else [])
    log("\ntargets (ratios from this run; [sequential ratio, rounds interleaved]):")
    for ch in checks:
        if "ratio" in ch:
            seq = (f" [{ch['ratio_sequential']:.3g}, {ch['interleaved_rounds']}]"
                   if "ratio_sequential" in ch else "")
            log(f"  {ch['status']:4s}  {ch['target']}: {ch['ratio']:.3g}{seq} (limit {ch['limit']}) {ch['by']} "
                f"{ch.get('note', '')}")
        else:
            log(f"  ----  {ch['target']}: {ch['status']} {ch.get('note', '')}")
    wall = time.perf_counter() - t_start
    log(f"wall time {wall:.0f} s; load average now {os.getloadavg()}")

    os.makedirs(args.out, exist_ok=True)
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    name = f"scales-{args.device}{'-' + args.tag if args.tag else ''}-{stamp}"
    info["loadavg_at_end"] = os.getloadavg()
    out = {"machine": info, "args": vars(args), "wall_s": wall, "notes": notes, "rows": rows, "exponents": fits,
           "stride": {"rows": stride_rows, "summary": stride_summary}, "targets": checks}
    json_path = os.path.abspath(os.path.join(args.out, name + ".json"))
    atomic.write_json(json_path, out, indent=1, default=str)
    log(f"wrote results (JSON) to {json_path}")
    plotted = any(r.get("section") in ("pixels", "window", "bins") and "median_s" in r for r in rows) or stride_summary
    if not plotted:  # a run without sweeps or stride (e.g. --sections targets): no empty figure
        log("no plot: no pixels / window / bins / stride rows")
    else:
        png = os.path.abspath(os.path.join(args.out, name + ".png"))
        try:
            plot_results(rows, fits, everyone, stride_summary, info, args, png)
            log(f"wrote figure (PNG) to {png}")
        except Exception as e:  # pragma: no cover
            log(f"plot skipped: {e}")
    return 0


SWEEP_PANELS = (("pixels", "frame size (H x W)", lambda r: r["size"][0] * r["size"][1]),
                ("window", "window side (px)", lambda r: r["window"]),
                ("bins", "joint bins", lambda r: r["bins"][0] * r["bins"][1]))


def _log_ticks(ax, axis, values, labels=None):
    """Ticks at the measured values only (log axes spanning less than a decade otherwise label their minor
    ticks, which overlap); labels rotated so that long ones ("480x640") do not run into each other."""
    values = sorted(set(values))
    if axis == "x":
        ax.set_xticks(values, labels or [f"{x:g}" for x in values], rotation=30, ha="right")
    else:
        lo, hi = min(values), max(values)
        ticks = np.geomspace(lo, hi, 4) if hi > lo * 1.01 else [lo]
        ax.set_yticks(ticks, [f"{t:.2g}" for t in ticks])
    ax.minorticks_off()


def _legend_below(ax, handles=None, labels=None):
    """The legend under the axes (never over the data); constrained_layout makes room for it."""
    if handles is None:
        handles, labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(handles, labels, fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.28), ncol=2,
                  frameon=False)


def plot_results(rows, fits, everyone, stride_summary, info, args, path):
    """Write `results_figure` to `path`."""
    import matplotlib.pyplot as plt

    fig = results_figure(rows, fits, everyone, stride_summary, info, args)
    atomic.save_figure(fig, path, dpi=90)
    plt.close(fig)


def results_figure(rows, fits, everyone, stride_summary, info, args):
    """The log-log figure: one panel per sweep that has rows, and the stride trade."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [(sw, xl, xk) for sw, xl, xk in SWEEP_PANELS
              if any(r.get("section") == sw and "median_s" in r for r in rows)]
    n = len(panels) + bool(stride_summary)
    fig, axes = plt.subplots(1, n, figsize=(5.2 * n, 4.8), constrained_layout=True, squeeze=False)
    for ax, (sweep, xlabel, xkey) in zip(axes[0], panels):
        xs, ys, names = [], [], {}
        for b in everyone:
            rs = [r for r in rows if r.get("section") == sweep and r["backend"] == b and "median_s" in r]
            if rs:
                k = fits.get(f"{sweep}/{b}")
                ax.loglog([xkey(r) for r in rs], [r["per_frame_s"] for r in rs], "o-",
                          label=f"{b} (k={k:.2f})" if k is not None else b)
                xs += [xkey(r) for r in rs]
                ys += [r["per_frame_s"] for r in rs]
                names.update({xkey(r): f"{r['size'][0]}x{r['size'][1]}" for r in rs if sweep == "pixels"})
        _log_ticks(ax, "x", xs, [names[x] for x in sorted(set(xs))] if names else None)
        _log_ticks(ax, "y", ys)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("seconds per frame")
        ax.set_title(f"time vs {sweep}")
        _legend_below(ax)
    if stride_summary:
        ax = axes[0][-1]
        ks = sorted(stride_summary)
        times = [stride_summary[k]["median_time_s"] for k in ks]
        h1 = ax.loglog(ks, times, "o-", label="select_grasp time (s)")
        _log_ticks(ax, "x", ks)
        _log_ticks(ax, "y", times)
        ax.set_xlabel("stride")
        ax.set_ylabel("seconds")
        ax2 = ax.twinx()
        h2 = ax2.plot(ks, [stride_summary[k]["max_distance_px"] for k in ks], "s--", color="C3",
                      label="max px from the dense grasp")
        ax2.set_ylabel("px from the dense grasp (max over seeds)")
        ax.set_title("stride trade")
        _legend_below(ax, h1 + h2, [h.get_label() for h in h1 + h2])
    fig.suptitle(f"{args.device}: {info.get('gpu') or info.get('cpu')}, {args.voting}, {args.mode}"
                 f"{', value_and_grad' if args.grad else ''}, batch {args.batch} (masked sample scene)", fontsize=10)
    return fig


if __name__ == "__main__":
    sys.exit(main())
