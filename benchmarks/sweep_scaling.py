"""Frames per second of the sharded sweep against the number of devices, and a check that every device
count gives identical maps and grasps.

CPU host devices (this machine):
    python benchmarks/sweep_scaling.py --host-devices 4 --devices 1 2 4
    (sets XLA_FLAGS=--xla_force_host_platform_device_count=4 itself and re-executes)
One or several GPUs (NCCL_NVLS_ENABLE=0 is set for every process):
    python benchmarks/sweep_scaling.py --devices 1 2 4 8 --shape 480 640 --frames 64 --machine "8x H100"

For each backend and device count: `sharded_wrinkledness` on the same N frames, one untimed warm-up
(compilation, Warp module loads), then the median of --repeat timed runs (each ends with the maps on
the host, so it is synchronised); frames/s = N / median; efficiency = (fps_d / fps_1) / d. Then the grasp
rows of `run_sweep(devices=d)` on those frames must equal the one-device rows exactly. Writes
wrinkle-jax-results/sweep-scaling-<tag>.json and .png.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from _provenance import RESULTS, provenance  # noqa: E402


def parse():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--devices", type=int, nargs="+", default=[1, 2, 4], help="device counts to measure")
    p.add_argument("--host-devices", type=int, default=None,
                   help="force this many CPU host devices (XLA_FLAGS) and run on the CPU")
    p.add_argument("--backends", nargs="+", default=["jax", "warp"], choices=("jax", "warp"))
    p.add_argument("--shape", type=int, nargs=2, default=(120, 160), metavar=("H", "W"))
    p.add_argument("--frames", type=int, default=16, help="frames per batch (N)")
    p.add_argument("--window", type=int, default=None, help="window (default the paper's 33 scaled to the shape)")
    p.add_argument("--bins", type=int, default=64)
    p.add_argument("--voting", default="hard", choices=("hard", "soft"))
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--scenes", default="sample", help="'sample' or a stored cloth scene set name")
    p.add_argument("--machine", default=None, help="machine and cards, for the record")
    p.add_argument("--tag", default=None)
    p.add_argument("--out", default=RESULTS)
    return p.parse_args()


def frames(args):
    import numpy as np

    from wrinkle_jax import sweep

    shape = tuple(args.shape)
    if args.scenes == "sample":
        seeds = range(-(-args.frames // 6))
        items = sweep.sample_scene_items(seeds=seeds, shape=shape)[: args.frames]
    else:
        from wrinkle_jax._src.cloth.sceneset import load_scene_set

        items = sweep.cloth_scene_items(load_scene_set(args.scenes)[: args.frames], shape=shape)
    depth = np.stack([np.asarray(it.depth) for it in items])
    mask = np.stack([np.asarray(it.mask, bool) for it in items])
    return items, depth, mask


def main():
    args = parse()
    os.environ.setdefault("NCCL_NVLS_ENABLE", "0")
    if args.host_devices and "--xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
        env = dict(os.environ, JAX_PLATFORMS="cpu",
                   XLA_FLAGS=(os.environ.get("XLA_FLAGS", "") +
                              f" --xla_force_host_platform_device_count={args.host_devices}").strip())
        sys.exit(subprocess.call([sys.executable] + sys.argv, env=env))

    import jax
    import numpy as np

    import wrinkle_jax as wj
    from wrinkle_jax import sweep

    devs = jax.local_devices()
    counts = [d for d in args.devices if d <= len(devs)]
    skipped = [d for d in args.devices if d > len(devs)]
    shape = tuple(args.shape)
    window = args.window or sweep.scale_window(33, shape)
    items, depth, mask = frames(args)
    intr = items[0].intrinsics
    opts = dict(window=window, bins=args.bins, voting=args.voting)
    record = {"machine": args.machine or f"{os.cpu_count()} CPU cores, {len(devs)} {devs[0].platform} devices",
              "device_kind": devs[0].device_kind, "platform": devs[0].platform, "n_local_devices": len(devs),
              "host_devices_forced": args.host_devices, "shape": list(shape), "frames": int(depth.shape[0]),
              "options": opts, "repeat": args.repeat, "scenes": args.scenes, "versions": sweep.machine_info(),
              "wrinkle_jax": wj.__version__, "skipped_device_counts": skipped, "results": []}
    record.update(provenance(short=True))
    for be in args.backends:
        base_map, base_rows, fps1 = None, None, None
        setting = [dict(strategy="wrinkledness", backend=be, mask="true", **opts)]
        for d in counts:
            run = lambda: sweep.sharded_wrinkledness(depth, mask=mask, intrinsics=intr, devices=d,  # noqa: E731
                                                     backend=be, **opts)
            t = time.perf_counter()
            m = run()
            first = time.perf_counter() - t
            times = []
            for _ in range(args.repeat):
                t = time.perf_counter()
                m = run()
                times.append(time.perf_counter() - t)
            med = statistics.median(times)
            rows = sweep.run_sweep(items, setting, progress=False, devices=d, batch_size=len(items))
            if base_map is None:
                base_map, base_rows, fps1 = m, sweep.comparable(rows), depth.shape[0] / med
            fps = depth.shape[0] / med
            res = {"backend": be, "devices": d, "first_call_s": first, "times_s": times, "median_s": med,
                   "frames_per_s": fps, "speedup": fps / fps1, "efficiency": fps / fps1 / d,
                   "maps_identical_to_1": bool(np.array_equal(m, base_map)),
                   "grasps_identical_to_1": sweep.comparable(rows) == base_rows}
            record["results"].append(res)
            print(f"{be:5s} devices={d}: {fps:8.2f} frames/s  speedup {res['speedup']:.2f}  efficiency "
                  f"{res['efficiency']:.2f}  identical maps {res['maps_identical_to_1']} grasps "
                  f"{res['grasps_identical_to_1']}  (first call {first:.1f} s)", flush=True)
    tag = args.tag or (f"{devs[0].platform}-{len(devs)}dev-{shape[0]}x{shape[1]}-"
                       f"{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"sweep-scaling-{tag}.json").write_text(json.dumps(record, indent=1, default=str))
    plot(record, out / f"sweep-scaling-{tag}.png")
    print(f"wrote {out / f'sweep-scaling-{tag}.json'}")


def plot(record, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8), constrained_layout=True)
    for be in sorted({r["backend"] for r in record["results"]}):
        rs = [r for r in record["results"] if r["backend"] == be]
        d = [r["devices"] for r in rs]
        a.plot(d, [r["frames_per_s"] for r in rs], "o-", label=be)
        b.plot(d, [r["efficiency"] for r in rs], "o-", label=be)
    a.set_xlabel("devices")
    a.set_ylabel("frames / s")
    b.set_xlabel("devices")
    b.set_ylabel("scaling efficiency")
    b.set_ylim(0, 1.2)
    for ax in (a, b):
        ax.grid(alpha=0.3)
        ax.legend()
    fig.suptitle(f"{record['machine']}: {record['frames']} frames {record['shape'][0]}x{record['shape'][1]}, "
                 f"window {record['options']['window']}, {record['options']['bins']}^2 bins", fontsize=9)
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
