"""Time the floor of the soft entropy map on this machine: the logs it must take and the bytes it must move.

    python tools/floor_probe.py floor.json                        # CUDA if Warp sees a GPU, else the CPU
    python tools/floor_probe.py floor.json --size 120x160 --batch 1

At window w with soft votes (K = 4 bins a vote) the sliding method takes 2 w K logs per output pixel
(264 at window 33); the map needs the angles in and the map out, 13 bytes a pixel. Two Warp kernels do
exactly that much work and nothing else: one thread a pixel summing `logs` logs (float64 and float32),
and one reading 9 bytes and writing 4 a pixel. Each is timed after a warm-up, synchronised, median of
--repeats, per frame of the batch. docs/kernels.md says what the figures mean.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import numpy as np
import warp as wp


@wp.kernel
def logs64(x: wp.array(dtype=wp.float64), k: int, out: wp.array(dtype=wp.float64)):
    i = wp.tid()
    s = wp.float64(0.0)
    v = x[i]
    for j in range(k):
        s += wp.log(v + wp.float64(j))
    out[i] = s


@wp.kernel
def logs32(x: wp.array(dtype=wp.float32), k: int, out: wp.array(dtype=wp.float32)):
    i = wp.tid()
    s = float(0.0)
    v = x[i]
    for j in range(k):
        s += wp.log(v + float(j))
    out[i] = s


@wp.kernel
def bytes13(a: wp.array(dtype=wp.float32), b: wp.array(dtype=wp.float32), m: wp.array(dtype=wp.uint8),
            out: wp.array(dtype=wp.float32)):
    i = wp.tid()
    out[i] = a[i] + b[i] * float(m[i])


def median_s(fn, device, repeats):
    fn()
    wp.synchronize_device(device)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        wp.synchronize_device(device)
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out", help="JSON file to write")
    p.add_argument("--size", default="480x640")
    p.add_argument("--batch", type=int, default=None, help="frames (default 32 on CUDA, 1 on the CPU)")
    p.add_argument("--logs", type=int, default=264, help="logs a pixel (2 x window x 4: 264 at window 33)")
    p.add_argument("--repeats", type=int, default=20)
    args = p.parse_args(argv)
    wp.config.quiet = True
    wp.init()
    device = "cuda:0" if wp.is_cuda_available() else "cpu"
    n = args.batch or (32 if device != "cpu" else 1)
    h, w = (int(s) for s in args.size.split("x"))
    pixels = n * h * w
    res = {"device": wp.get_device(device).name, "size": [h, w], "batch": n, "logs_per_pixel": args.logs}
    rng = np.random.default_rng(0)
    for name, kernel, dtype, wdtype in (("float64", logs64, np.float64, wp.float64),
                                        ("float32", logs32, np.float32, wp.float32)):
        x = wp.array(rng.uniform(1, 100, pixels).astype(dtype), device=device)
        out = wp.zeros(pixels, dtype=wdtype, device=device)
        t = median_s(lambda: wp.launch(kernel, dim=pixels, inputs=[x, args.logs, out], device=device), device,
                     args.repeats)
        res[f"logs_{name}_ms_per_frame"] = t / n * 1e3
    a, b = (wp.array(np.ones(pixels, np.float32), device=device) for _ in range(2))
    m, out = wp.array(np.ones(pixels, np.uint8), device=device), wp.zeros(pixels, dtype=wp.float32, device=device)
    t = median_s(lambda: wp.launch(bytes13, dim=pixels, inputs=[a, b, m, out], device=device), device, args.repeats)
    res["bytes13_ms_per_frame"] = t / n * 1e3
    print(json.dumps(res, indent=1))
    tmp = f"{args.out}.tmp{os.getpid()}"  # a crash leaves the old file or the new one
    with open(tmp, "w") as f:
        json.dump(res, f, indent=1)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
