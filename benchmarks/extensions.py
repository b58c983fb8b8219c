"""Timings of the beyond-the-paper functions against the plain measure (docs/extensions.md).

    python benchmarks/extensions.py --backend numpy --shape 480 640
    python benchmarks/extensions.py --backend jax --shape 240 320 --bins 16

Each case runs once to warm up (JAX compiles then) and `--repeat` times timed; the fastest run is kept
(the CPU may be shared: the minimum is the least disturbed).
Results go to wrinkle-jax-results/extensions_<backend>_<H>x<W>.json with the machine and the commit.
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _provenance import RESULTS, commit_label  # noqa: E402
from wrinkle_jax._src.atomic import write_json  # noqa: E402


def timed(fn, repeat):
    import jax

    out = fn()
    jax.block_until_ready(out) if not isinstance(out, tuple) else None
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        try:
            jax.block_until_ready(out)
        except Exception:  # noqa: BLE001 - numpy results or NamedTuples of them
            pass
        times.append(time.perf_counter() - t0)
    return min(times)


def add_common_args(ap, out_default, out_help):
    """The options this benchmark and extensions_warp.py share: frame size, bins, repeats, cases, output."""
    ap.add_argument("--shape", type=int, nargs=2, default=(480, 640))
    ap.add_argument("--bins", type=int, default=64)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--only", nargs="*", default=None, help="case names to run")
    ap.add_argument("--out", default=out_default, help=out_help)


def paper_windows(shape):
    """The paper's windows 15, 33 and 65 (for 480 x 640) scaled to a frame of `shape`, each odd and >= 3."""
    scale = shape[0] / 480
    return tuple(max(3, int(round(x * scale)) // 2 * 2 + 1) for x in (15, 33, 65))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--backend", default="numpy", choices=("numpy", "jax"))
    add_common_args(ap, RESULTS, "output folder")
    args = ap.parse_args()

    import jax

    jax.config.update("jax_enable_x64", False)
    import numpy as np

    import wrinkle_jax as wj

    sc = wj.sample_scene("default", seed=0, shape=tuple(args.shape))
    w15, w33, w65 = paper_windows(args.shape)
    # the pyramid's smallest window: the odd side at or below w33 / 2, so the three windows land on
    # levels 0, 1 and 2 at any image size (15 at 480 x 640, 7 at 240 x 320)
    wmin = max(3, (w33 // 2) - (1 - (w33 // 2) % 2))
    depth = sc.depth
    if args.backend == "jax":
        import jax.numpy as jnp

        depth = jnp.asarray(depth.astype(np.float32) / 1000)
    common = dict(intrinsics=sc.intrinsics, mask=sc.mask, bins=args.bins, backend=args.backend)
    cases = {
        f"wrinkledness w{w65}": lambda: wj.wrinkledness(depth, window=w65, **common),
        f"wrinkledness w{w15}+w{w33}+w{w65} separately": lambda: [wj.wrinkledness(depth, window=w, **common)
                                                                 for w in (w15, w33, w65)],
        f"multiscale windows ({w15},{w33},{w65}) shared": lambda: wj.multiscale_wrinkledness(
            depth, windows=(w15, w33, w65), **common).maps,
        f"multiscale pyramid ({w15},{w33},{w65})": lambda: wj.multiscale_wrinkledness(
            depth, windows=(w15, w33, w65), pyramid=True, min_window=wmin, **common).maps,
        f"wrinkledness w{w33}": lambda: wj.wrinkledness(depth, window=w33, **common),
        f"continuous_wrinkledness w{w33} connected": lambda: wj.continuous_wrinkledness(depth, window=w33, **common),
        f"reweighted_wrinkledness w{w33}": lambda: wj.reweighted_wrinkledness(depth, window=w33, **common),
        f"graspability w{w33}": lambda: wj.graspability(depth, window=w33, **common).score,
        f"depth_descriptors w{w33} 2x2 cells 8x8 bins stride 4": lambda: wj.depth_descriptors(
            depth, window=w33, cells=2, bins=8, stride=4, intrinsics=sc.intrinsics, mask=sc.mask,
            backend=args.backend),
    }
    results = {}
    for name, fn in cases.items():
        if args.only and not any(o in name for o in args.only):
            continue
        t = timed(fn, args.repeat)
        results[name] = round(t, 3)
        print(f"{t:9.3f} s  {name}", flush=True)
    meta = dict(backend=args.backend, shape=list(args.shape), bins=args.bins, repeat=args.repeat,
                machine=f"{platform.machine()} {platform.processor() or ''} {os.cpu_count()} cores".strip(),
                devices=[str(d) for d in jax.devices()], commit=commit_label(), seconds=results)
    out = os.path.join(args.out, f"extensions_{args.backend}_{args.shape[0]}x{args.shape[1]}.json")
    os.makedirs(os.path.dirname(out), exist_ok=True)
    write_json(out, meta, indent=2)
    print("wrote", out)


if __name__ == "__main__":
    main()
