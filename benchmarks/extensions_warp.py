"""Timings of the beyond-the-paper functions on the Warp backend against NumPy and JAX.

    python benchmarks/extensions_warp.py                              # this CPU, 480 x 640, window 33
    python benchmarks/extensions_warp.py --device cuda:0 --backends warp
    python benchmarks/extensions_warp.py --backends warp numpy --only continuity_connected

Warp runs NumPy inputs on `--device` (Warp's "cpu" is one thread; "cuda:0" a GPU) through the stage
functions of wrinkle_jax.kernels with the options the public functions validate to; NumPy and JAX
run through the public functions (JAX on its default device). Each case runs once to warm up (JAX and
Warp compile then), then `--repeat` times; the median is kept (results are synchronous: Warp copies
its output back to NumPy, JAX results are blocked on). The `default` sample scene, 64 x 64 bins,
hard votes, mask from the scene. Results go to wrinkle-jax-results/extensions_warp_<device>_<H>x<W>.json
with the machine and the commit.
"""
from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _provenance import RESULTS, provenance  # noqa: E402
from extensions import add_common_args, paper_windows  # noqa: E402
from wrinkle_jax._src.atomic import write_json  # noqa: E402


def timed(fn, repeat):
    import jax

    def run():
        out = fn()
        leaves = out if isinstance(out, (tuple, list)) else [out]
        for x in leaves:
            if isinstance(x, jax.Array):
                x.block_until_ready()
        return out

    run()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        run()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--device", default="cpu", help="Warp device for the warp backend: cpu, cuda:0, ...")
    ap.add_argument("--backends", nargs="+", default=["warp", "numpy", "jax"], choices=("warp", "numpy", "jax"))
    ap.add_argument("--window", type=int, default=33)
    add_common_args(ap, None, "JSON path (default wrinkle-jax-results/...)")
    args = ap.parse_args()

    import jax

    jax.config.update("jax_enable_x64", False)
    import jax.numpy as jnp
    import wrinkle_jax as wj
    from wrinkle_jax._src.reference.multiscale import pyramid_plan

    sc = wj.sample_scene("default", seed=0, shape=tuple(args.shape))
    depth, mask = sc.depth, sc.mask
    intr = tuple(wj.Intrinsics.kinect_v1(tuple(args.shape)))
    w = args.window
    windows = paper_windows(args.shape)
    bins = (args.bins, args.bins)
    cap = math.radians(5.0)
    common = dict(intrinsics=intr, mask=mask, bins=args.bins)
    # The options the public functions validate to, for the Warp stage functions.
    kw_norm = dict(intrinsics=intr, normal_method="gradient", normal_window=9, depth_change_factor=0.02)
    kw_ent = dict(bins=bins, voting="hard", joint=True, base=math.e, stride=1, inclination_range=(0.0, math.pi / 2),
                  polar_cap=cap)
    kw_cont = dict(continuity_factor=0.02, continuity_tolerance=0.01)

    cases = {}

    def case(name):
        def deco(fn):
            cases[name] = fn
            return fn
        return deco

    dev = args.device

    def warp_mod(name):
        import importlib

        return importlib.import_module(f"wrinkle_jax.kernels.{name}")

    @case("wrinkledness")
    def _(backend, d):
        if backend == "warp":
            return warp_mod("pipeline").wrinkledness(d, mask=mask, window=w, device=dev, **kw_norm, **kw_ent)
        return wj.wrinkledness(d, window=w, backend=backend, **common)

    @case("multiscale_windows")
    def _(backend, d):
        if backend == "warp":
            return warp_mod("multiscale").multiscale_wrinkledness(d, mask=mask, plan=tuple((0, x) for x in windows),
                                                                  device=dev, **kw_norm, **kw_ent)
        return wj.multiscale_wrinkledness(d, windows=windows, backend=backend, **common).maps

    @case("multiscale_pyramid")
    def _(backend, d):
        plan = tuple(pyramid_plan(windows, True, windows[0]))
        if backend == "warp":
            return warp_mod("multiscale").multiscale_wrinkledness(d, mask=mask, plan=plan, device=dev, **kw_norm,
                                                                  **kw_ent)
        return wj.multiscale_wrinkledness(d, windows=windows, pyramid=True, min_window=windows[0], backend=backend,
                                          **common).maps

    for mode in ("connected", "depth"):
        @case(f"continuity_{mode}")
        def _(backend, d, mode=mode):
            if backend == "warp":
                return warp_mod("continuity").continuous_wrinkledness(d, mask=mask, window=w, continuity=mode,
                                                                      device=dev, **kw_norm, **kw_ent, **kw_cont)
            return wj.continuous_wrinkledness(d, window=w, continuity=mode, backend=backend, **common)

    @case("concavity")
    def _(backend, d):
        if backend == "warp":
            return warp_mod("concavity").concavity(d, intrinsics=intr, mask=mask, sigma=w / 5, device=dev)
        return wj.concavity(d, intrinsics=intr, mask=mask, sigma=w / 5, backend=backend)

    @case("reweighted")
    def _(backend, d):
        if backend == "warp":
            kc = warp_mod("concavity")
            ent = warp_mod("pipeline").wrinkledness(d, mask=mask, window=w, device=dev, **kw_norm, **kw_ent)
            c = kc.concavity(d, intrinsics=intr, mask=mask, sigma=w / 5, device=dev)
            return ent * kc.concavity_weight(c, scale=20.0, device=dev)
        return wj.reweighted_wrinkledness(d, window=w, backend=backend, **common)

    @case("depth_descriptors")
    def _(backend, d):
        o = dict(window=w, cells=2, bins=(8, 8), voting="soft", normalize="l2", stride=4)
        if backend == "warp":
            return warp_mod("descriptors").depth_descriptors(d, mask=mask, device=dev, polar_cap=cap,
                                                             inclination_range=(0.0, math.pi / 2), **kw_norm, **o)
        o["bins"] = 8
        return wj.depth_descriptors(d, intrinsics=intr, mask=mask, backend=backend, **o)

    names = args.only or list(cases)
    machine = dict(platform=platform.platform(), processor=platform.processor(), cpus=os.cpu_count(),
                   python=platform.python_version(), jax=jax.__version__, jax_backend=jax.default_backend())
    try:
        import warp as wp

        machine["warp"] = wp.__version__
        machine["warp_device"] = str(wp.get_device(dev)) if "warp" in args.backends else None
        if dev.startswith("cuda"):
            machine["gpu"] = wp.get_device(dev).name
    except Exception as e:  # noqa: BLE001 - the numpy/jax timings stand without Warp
        machine["warp"] = f"unavailable: {e}"
    results = {}
    for name in names:
        for backend in args.backends:
            d = jnp.asarray(depth) if backend == "jax" else depth
            med, times = timed(lambda: cases[name](backend, d), args.repeat)
            results.setdefault(name, {})[backend] = dict(median_s=med, runs_s=times)
            print(f"{name:22s} {backend:6s} {med:9.3f} s  (runs {', '.join(f'{t:.3f}' for t in times)})", flush=True)
    out = args.out or os.path.join(RESULTS,
                                   f"extensions_warp_{dev.replace(':', '')}_{args.shape[0]}x{args.shape[1]}.json")
    os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
    write_json(out, dict(machine=machine, **provenance(short=True), shape=list(args.shape), window=w, windows=list(windows),
                       bins=args.bins, repeat=args.repeat, device=dev, results=results), indent=1)
    print("wrote", out)


if __name__ == "__main__":
    main()
