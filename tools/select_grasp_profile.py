"""Time the whole `select_grasp` call per backend on the sample scene, and where "warp" runs its kernels.

    python tools/select_grasp_profile.py sg.json                       # 480x640, batch 8, jax and warp
    python tools/select_grasp_profile.py sg.json --profile             # and cProfiles: warp x1, each backend's batch
    python tools/select_grasp_profile.py sg.json --shape 120 160 --batch 2 --repeats 3   # a quick check
    python tools/select_grasp_profile.py sg.json --kernels             # and two kernels on each placement
    python tools/select_grasp_profile.py sg.json --last-step --backends jax --inputs numpy  # the last step alone
    python tools/select_grasp_profile.py sg.json --trace tr --batch 32  # where a batch call's time goes, per device
    python tools/select_grasp_profile.py sg.json --scene-parts --batch 32  # the scene program's parts on a batch

Each case is select_grasp with its defaults (the "graspability" strategy, the cloth segmented from the
colour image) on NumPy inputs and on JAX inputs (jnp.asarray of the same arrays; --inputs picks), one frame
[H, W] and a batch [N, H, W] of sample frames (seeds 0..N-1). Two warm-up calls, then the median of
--repeats. On "jax" and "warp" the call returns its grasps with the maps left on the device (fetched when
read, `grasp_maps.Maps`; they come out of the programs the grasp waits for, so nothing is left running):
its time is what a caller of .pixel/.point/.candidates waits for; --read-maps adds a row per case ("maps":
"read") timing the call and a read of every map of every result. The JSON names the JAX devices,
Warp's CUDA device if any, where the warp backend placed its kernels (`dispatch.warp_placement`) and the
commit (benchmarks/_provenance.py). --kernels also times the Warp wrinkledness (select_grasp's defaults)
and concavity (sigma window / 5) on one frame of float32 metres, given NumPy arrays (Warp's CPU) and given
JAX arrays (their JAX-callable path on JAX's default device): what `warp_placement` chooses between.
"""
from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import statistics
import sys
import time
import warnings

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, ".."))
sys.path.insert(0, os.path.join(HERE, "..", "benchmarks"))
from _provenance import provenance  # noqa: E402
from extensions_warp import timed  # noqa: E402
from wrinkle_jax._src.atomic import write_json  # noqa: E402


def _scenes(shape, n):
    import numpy as np

    import wrinkle_jax as wj

    scenes = [wj.sample_scene("default", seed=i, shape=tuple(shape)) for i in range(max(n, 1))]
    return scenes[0], np.stack([s.depth for s in scenes[:n]]), np.stack([s.rgb for s in scenes[:n]])


def _timed(fn, repeats):
    """Seconds of `repeats` calls after two warm-ups (extensions_warp.timed adds the second: its own
    warm-up, then the timed calls, each waiting for JAX results)."""
    fn()
    return timed(fn, repeats)[1]


def _devices():
    import jax

    info = {"jax_backend": jax.default_backend(), "jax_devices": [str(d) for d in jax.devices()],
            "device": getattr(jax.devices()[0], "device_kind", str(jax.devices()[0]))}
    from wrinkle_jax._src.dispatch import warp_kernels

    try:
        wp = warp_kernels("_runtime").wp  # Warp as the library loads it (its log level, initialised)
        info["warp_cuda"] = wp.get_device("cuda:0").name if wp.is_cuda_available() else None
    except ImportError:
        info["warp_cuda"] = None
    return info


def _cases(args):
    import jax.numpy as jnp

    import wrinkle_jax as wj

    one, depth, rgb = _scenes(args.shape, args.batch)
    inputs = {"numpy": (one.depth, one.rgb, depth, rgb),
              "jax": tuple(jnp.asarray(a) for a in (one.depth, one.rgb, depth, rgb))}
    for backend in args.backends:
        for kind in args.inputs:
            d1, c1, dn, cn = inputs[kind]
            for frames, d, c in ((1, d1, c1), (args.batch, dn, cn)):
                def call(d=d, c=c, backend=backend):
                    return wj.select_grasp(d, rgb=c, intrinsics=one.intrinsics, backend=backend)

                yield dict(backend=backend, input=kind, frames=frames), call
                if args.read_maps:
                    yield dict(backend=backend, input=kind, frames=frames, maps="read"), lambda call=call: _read(call())


def _read(results):
    """Every map of every result, as a user reading them gets them."""
    return [dict(r.maps) for r in (results if isinstance(results, list) else [results])]


def _kernel_rows(args):
    import jax.numpy as jnp
    import numpy as np

    from wrinkle_jax._src.dispatch import warp_kernels

    one = _scenes(args.shape, 1)[0]
    z = np.asarray(one.depth).astype(np.float32) / np.float32(1000.0)
    intr = tuple(one.intrinsics)
    k, kc = warp_kernels(), warp_kernels("concavity")
    opts = dict(intrinsics=intr, normal_method="gradient", normal_window=9, depth_change_factor=0.02, window=33,
                bins=(64, 64), voting="hard", joint=True, base=float(np.e), stride=1,
                inclination_range=(0.0, float(np.pi / 2)), polar_cap=float(np.radians(10.0)))
    calls = {"wrinkledness": lambda d: k.wrinkledness(d, **opts),
             "concavity": lambda d: kc.concavity(d, intrinsics=intr, sigma=33 / 5)}
    rows = []
    for name, fn in calls.items():
        for kind, d in (("numpy", z), ("jax", jnp.asarray(z))):
            times = _timed(lambda fn=fn, d=d: np.asarray(fn(d)), args.repeats)
            rows.append(dict(kernel=name, input=kind, median_s=statistics.median(times), seconds=times))
            print(f"kernel {name:12s} {kind:5s} {1e3 * statistics.median(times):9.1f} ms", flush=True)
    return rows


def _last_step_rows(args):
    """The last step of a batch alone, host against device, alternated call by call on one batch's maps (the
    "jax" backend's, "graspability", top_k 5, nms_radius 33, margin 3): "host" fetches the score maps and
    runs grasp.allowed_score and grasp._pick frame by frame, as the eager path did; "device" runs
    grasp_device.device_pick over the batch and fetches the candidates only."""
    import jax
    import numpy as np

    from wrinkle_jax._src import grasp
    from wrinkle_jax._src.grasp_device import candidates_of, device_pick

    _, depth, rgb = _scenes(args.shape, args.batch)
    one = _scenes(args.shape, 1)[0]
    from wrinkle_jax._src.frame import make_frame

    frame = make_frame(depth, intrinsics=one.intrinsics)
    (masks, _, _, _, points, _), (z, valid, mask) = grasp.device_scene(frame, rgb, None, keep=True)
    score = jax.numpy.asarray(np.stack([r.maps["graspability"] for r in
                                        grasp.select_grasp(depth, rgb=rgb, intrinsics=one.intrinsics, backend="jax")]),
                              jax.numpy.float32)
    hvalid = np.asarray(frame.valid)
    pick = dict(top_k=5, nms_radius=33)

    def host():
        maps = np.asarray(jax.device_get(score), np.float64)
        return [grasp._pick(grasp.allowed_score(maps[i], mask=masks[i], margin=3), points[i], hvalid[i],
                            zero_score=False, **pick) for i in range(len(maps))]

    def device():
        _, picked = device_pick(score, mask, valid, points, stride=1, margin=3, **pick)
        return [candidates_of(p, points[i], hvalid[i], zero_score=False) for i, p in enumerate(picked)]

    assert host() == device()  # the same candidates (also the warm-up of both)
    times = {"host": [], "device": []}
    for _ in range(args.repeats):
        for name, fn in (("host", host), ("device", device)):
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    rows = [dict(last_step=k, frames=args.batch, median_s=statistics.median(t), seconds=t) for k, t in times.items()]
    for r in rows:
        print(f"last step {r['last_step']:6s} x{args.batch:<3d} {1e3 * r['median_s']:9.1f} ms a batch", flush=True)
    return rows


def _profiled(call, lines=40):
    """cProfile of one call after a warm-up, sorted by cumulative time: its text."""
    call()
    prof = cProfile.Profile()
    prof.enable()
    call()
    prof.disable()
    text = io.StringIO()
    pstats.Stats(prof, stream=text).sort_stats("cumulative").print_stats(lines)
    return text.getvalue()


def _scene_part_rows(args):
    """The scene program (`grasp._scene_fn`: segmentation, table plane, height, median cloth depth) and its
    parts, each jitted and vmapped over the batch of sample frames on JAX's default device, median of
    --repeats after a warm-up: ms a batch. The median cloth depth also by `jnp.nanmedian` (a sort), the
    choice `jax_impl/order.py` made for the CPU."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from wrinkle_jax._src.frame import make_frame
    from wrinkle_jax._src.grasp import _rgb01, _scene_fn
    from wrinkle_jax._src.jax_impl import camera as jcam
    from wrinkle_jax._src.jax_impl import order as jorder
    from wrinkle_jax._src.jax_impl import segmentation as jseg

    one, depth, rgb = _scenes(args.shape, args.batch)
    frame = make_frame(depth, intrinsics=one.intrinsics)
    intr = tuple(frame.intrinsics)
    z, valid, rgb = jnp.asarray(frame.z), jnp.asarray(frame.valid), jnp.asarray(_rgb01(rgb))
    pts = jax.jit(jax.vmap(lambda z, v: jnp.where(v[..., None], jcam.depth_to_points(z, v, intr), jnp.nan)))(z, valid)
    rows = []

    def part(name, fn, *a):
        f = jax.jit(jax.vmap(fn))
        times = _timed(lambda: jax.block_until_ready(f(*a)), args.repeats)
        rows.append(dict(part=name, frames=args.batch, median_s=statistics.median(times), seconds=times))
        print(f"scene part {name:26s} {1e3 * statistics.median(times):9.2f} ms a batch of {args.batch}", flush=True)
        return f(*a)

    part("scene program", lambda z, v, r: _scene_fn(intr, True, False, False)(z, v, r, None), z, valid, rgb)
    mask = part("colour_mask", jseg.colour_mask, rgb, pts)
    part("fit_plane", jseg.fit_plane, pts, valid)
    part("rgb_to_lab", jseg.rgb_to_lab, rgb)
    # the clean-up's parts on what colour_mask gives them: the colour distance, its Otsu threshold
    dist = part("colour_distance", jseg.colour_distance, rgb, pts)
    raw = part("otsu_threshold", lambda d: d > jseg.otsu_threshold(d), dist)
    part("clean_mask", lambda m: jseg.clean_mask(m, 2, 4, 500, True), raw)
    part("components", jseg.components, raw)
    cloth = jnp.where(mask, pts[..., 2], jnp.nan)
    part("nanmedian (radix select)", jorder.nanmedian, cloth)
    part("jnp.nanmedian (sort)", jnp.nanmedian, cloth)
    return rows


def _trace_summary(folder, top=25):
    """What one traced call spent, from the trace `jax.profiler` wrote under folder: its span (the library's
    select_grasp event), each device's busy time in it (the union of its events' intervals: idle device
    time is the host's), per stream, by program, by JAX name stack and by op, the device time it queued
    that ran after it returned, the library's Python functions by inclusive time and every Python function
    by its own time."""
    import glob
    import gzip
    import json

    paths = sorted(glob.glob(os.path.join(folder, "**", "*.trace.json.gz"), recursive=True))
    if not paths:
        raise SystemExit(f"no *.trace.json.gz under {folder}: jax.profiler wrote no trace there.")
    events = json.load(gzip.open(paths[-1]))["traceEvents"]
    names = {e["pid"]: e["args"]["name"] for e in events if e.get("ph") == "M" and e.get("name") == "process_name"}
    threads = {(e["pid"], e["tid"]): e["args"]["name"] for e in events
               if e.get("ph") == "M" and e.get("name") == "thread_name"}
    spans = [dict(e, dur=e.get("dur", 0.0), order=i) for i, e in enumerate(events) if e.get("ph") == "X"]
    if not spans:
        raise SystemExit(f"{paths[-1]} holds no timed events.")
    ours = _library_functions()
    py = [e for e in spans if threads.get((e["pid"], e.get("tid"))) == "python" and e["name"].startswith("$")]
    # the call: the library's select_grasp (grasp.py), not a caller whose name holds the word
    call = [e for e in py if e["name"][1:].startswith("grasp.py:") and e["name"].endswith(" select_grasp")]
    t0 = min(e["ts"] for e in call) if call else min(e["ts"] for e in spans)
    t1 = max(e["ts"] + e["dur"] for e in call) if call else max(e["ts"] + e["dur"] for e in spans)
    out = dict(span_ms=(t1 - t0) / 1e3, devices={})
    for pid, pname in names.items():
        if pname.startswith("/device:"):
            out["devices"][pname] = _device_summary([e for e in spans if e["pid"] == pid], t0, t1, threads, top)
    incl: dict[str, float] = {}
    own: dict[str, float] = {}
    stack: list[list] = []  # [end, name, children's time, duration] of the open calls
    # by start, the longer first at one start, the file's order last (a tracer writes a parent first)
    for e in sorted((e for e in py if t0 <= e["ts"] <= t1), key=lambda e: (e["ts"], -e["dur"], e["order"])):
        while stack and stack[-1][0] <= e["ts"]:
            end, n, kids, dur = stack.pop()
            own[n] = own.get(n, 0.0) + dur - kids
        if stack:
            stack[-1][2] += e["dur"]
        stack.append([e["ts"] + e["dur"], e["name"][1:], 0.0, e["dur"]])
        if e["name"][1:].split(" ")[0] in ours:
            incl[e["name"][1:]] = incl.get(e["name"][1:], 0.0) + e["dur"]
    for end, n, kids, dur in stack:
        own[n] = own.get(n, 0.0) + dur - kids
    out["python_inclusive_ms"] = _ranked(incl, top)  # the library's functions (a recursive one counts per level)
    out["python_self_ms"] = _ranked(own, top)  # any function's own time, outside its callees
    return out


def _device_summary(events, t0, t1, threads, top):
    """One device's part of `_trace_summary`: of its events that start within [t0, t1], the busy time
    (their union), per stream (thread), by op, by program (XLA module) and by the JAX name stack's first
    levels where the trace says, the three longest; and the time of those it ran after t1."""
    mine = [e for e in events if t0 <= e["ts"] <= t1]
    lanes: dict[str, list] = {}  # its streams, to see copies apart from kernels
    ops: dict[str, float] = {}
    modules: dict[str, float] = {}
    scopes: dict[str, float] = {}
    for e in mine:
        lanes.setdefault(str(threads.get((e["pid"], e.get("tid")), e.get("tid"))), []).append(e)
        args = e.get("args", {})
        stack = str(args.get("tf_op") or args.get("long_name") or args.get("name_scope") or "?")
        for table, key in ((ops, e["name"]), (modules, str(args.get("hlo_module", "?"))),
                           (scopes, "/".join(stack.split("/")[:4]))):
            table[key] = table.get(key, 0.0) + e["dur"]
    return dict(busy_ms=_union(mine) / 1e3, events=len(mine),
                after_call_ms=sum(e["dur"] for e in events if e["ts"] > t1) / 1e3,  # queued, run after the call
                streams_ms={n: round(_union(es) / 1e3, 3) for n, es in lanes.items()},
                ops_ms=_ranked(ops, top), modules_ms=_ranked(modules, top), scopes_ms=_ranked(scopes, top),
                longest=[dict(name=e["name"], dur_ms=e["dur"] / 1e3, args=e.get("args", {}))
                         for e in sorted(mine, key=lambda e: -e["dur"])[:3]])


def _ranked(times, top):
    """The top entries of {name: microseconds}, longest first, as {name (120 characters): ms}."""
    return {n[:120]: round(t / 1e3, 3) for n, t in sorted(times.items(), key=lambda kv: -kv[1])[:top]}


def _union(events):
    """Microseconds covered by the union of the events' [ts, ts + dur] intervals."""
    busy, end = 0.0, -1e30
    for a, b in sorted((e["ts"], e["ts"] + e["dur"]) for e in events):
        if b > end:
            busy += b - max(a, end)
            end = b
    return busy


def _library_functions():
    """"file.py:line" of every function the library defines (the tracer's name of a Python call, which
    carries no folder: jax has an api.py too), at its def line and at its first decorator's."""
    import ast

    found = set()
    for root, _, files in os.walk(os.path.join(HERE, "..", "wrinkle_jax")):
        for f in files:
            if f.endswith(".py"):
                with open(os.path.join(root, f)) as src:
                    tree = ast.parse(src.read())
                for node in ast.walk(tree):
                    if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                        found.update(f"{f}:{n.lineno}" for n in (node, *node.decorator_list))
    return found


def _traced(call, folder):
    """One call after a warm-up under `jax.profiler.trace` (folder), and its `_trace_summary`."""
    import jax

    call()
    with jax.profiler.trace(folder, create_perfetto_trace=False):
        call()
        # device work the call queued but did not wait for lands in the trace (after_call_ms), not lost
        time.sleep(0.5)
    return _trace_summary(folder)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("out", help="JSON file to write")
    p.add_argument("--shape", type=int, nargs=2, default=(480, 640), metavar=("H", "W"))
    p.add_argument("--batch", type=int, default=8, help="frames of the batch case (default 8)")
    p.add_argument("--repeats", type=int, default=5, help="timed calls after the warm-up (median; default 5)")
    p.add_argument("--backends", nargs="+", default=["jax", "warp"], choices=["numpy", "jax", "warp"])
    p.add_argument("--inputs", nargs="+", default=["numpy", "jax"], choices=["numpy", "jax"],
                   help="the inputs' kinds: NumPy arrays, JAX arrays (default both)")
    p.add_argument("--read-maps", action="store_true", help="also time each case with every map read")
    p.add_argument("--last-step", action="store_true", help="time a batch's last step alone, host against device")
    p.add_argument("--profile", action="store_true", help="print a cProfile of one warp call (one frame, NumPy) "
                   "and of one batch call per backend")
    p.add_argument("--kernels", action="store_true", help="time two Warp kernels on NumPy and on JAX arrays")
    p.add_argument("--scene-parts", action="store_true", help="time the scene program and its parts on the batch")
    p.add_argument("--trace", metavar="DIR", help="trace one batch call per backend (jax.profiler, under DIR) and "
                   "summarise it: its span, each device's busy time and top ops, the library's Python functions")
    args = p.parse_args(argv)
    if args.batch < 2 or args.repeats < 1:
        p.error("--batch must be >= 2 and --repeats >= 1")
    warnings.simplefilter("ignore", UserWarning)
    from wrinkle_jax._src.dispatch import warp_placement

    info = dict(_devices(), shape=list(args.shape), batch=args.batch, repeats=args.repeats, **provenance())
    if "warp" in args.backends:
        info["warp_placement"] = warp_placement()
    rows = []
    for case, call in _cases(args):
        times = _timed(call, args.repeats)
        med = statistics.median(times)
        row = dict(case, median_s=med, ms_per_frame=1e3 * med / case["frames"],
                   frames_per_s=case["frames"] / med, seconds=times)
        rows.append(row)
        print(f"{case['backend']:5s} {case['input']:5s} x{case['frames']:<3d} {row['ms_per_frame']:9.1f} ms a frame "
              f"{row['frames_per_s']:8.1f} fps{'  (maps read)' if case.get('maps') else ''}", flush=True)
    info["rows"] = rows
    if args.kernels:
        info["kernels"] = _kernel_rows(args)
    if args.last_step:
        info["last_step"] = _last_step_rows(args)
    if args.profile:  # one frame on warp, and the batch on every backend asked for (NumPy inputs)
        for key, pick in (("profile_warp", lambda c: c["backend"] == "warp" and c["frames"] == 1),
                          *((f"profile_{b}_batch", lambda c, b=b: c["backend"] == b and c["frames"] > 1)
                            for b in args.backends if b != "numpy")):
            call = next((c for case, c in _cases(args) if case["input"] == args.inputs[0] and not case.get("maps")
                         and pick(case)), None)
            if call is not None:
                info[key] = _profiled(call)
                print(f"== {key}\n{info[key]}")
    if args.scene_parts:
        info["scene_parts"] = _scene_part_rows(args)
    if args.trace:  # the batch call of every backend asked for, on the first kind of inputs
        for b in args.backends:
            call = next((c for case, c in _cases(args) if case["input"] == args.inputs[0] and not case.get("maps")
                         and case["backend"] == b and case["frames"] > 1), None)
            if call is not None and b != "numpy":
                info[f"trace_{b}_batch"] = s = _traced(call, os.path.join(args.trace, b))
                print(f"== trace {b} x{args.batch}: span {s['span_ms']:.1f} ms; " + "; ".join(
                    f"{d} busy {x['busy_ms']:.1f} ms" for d, x in s["devices"].items()))
                for d, x in s["devices"].items():
                    for key in ("modules_ms", "scopes_ms", "ops_ms"):
                        print(f"  {d} {key}")
                        for n, t in list(x[key].items())[:15]:
                            print(f"   {t:9.3f} ms  {n}")
                for key in ("python_inclusive_ms", "python_self_ms"):
                    print(f"  {key}")
                    for n, t in list(s[key].items())[:20]:
                        print(f"   {t:9.3f} ms  {n}")
    write_json(args.out, info, indent=1)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
