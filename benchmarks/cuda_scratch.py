"""CUDA: the soft entropy map's forward and value_and_grad against the histogram scratch cap.

On CUDA every thread of a sliding launch owns a private histogram (n_codes counts) in global memory,
and `kernels/entropy.py` gives a launch as many threads as tasks while their histograms fit in
SCRATCH_BYTES (and SCRATCH_SHARE of the device's memory). The backward pass keeps 32 bytes a bin
(counts, c log c, the state of the soft votes and their adjoints) against the soft forward's 8, so
under one cap it gets a quarter of the threads:
6144 for 64 x 64 bins under 768 MB, 46 a streaming multiprocessor on an H100. This script times
`angle_entropy(..., backend="warp")` under jax.jit, forward and jax.value_and_grad, at batch 32 of the
sample scene (480 x 640, window 33, 64 x 64 joint bins, soft votes) for several caps (and, with
--backward-tiles, other tiles for the backward pass alone), checks that the map and the gradients do
not change with them, and writes the rows as JSON. (The defaults since 2026-12-21: a 6 GiB cap and
CUDA_BACKWARD_TILES, from these runs; results/gpu-20261221b/h200-scratch/.)

    python benchmarks/cuda_scratch.py --caps 768,1536,3072,6144 --json out.json      # on a GPU
    python benchmarks/cuda_scratch.py --caps 6144 --backward-tiles 4x16,2x8 --json out.json  # backward tiles
    python benchmarks/cuda_scratch.py --caps 6144 --block none/none,cuda/none,cuda/cuda --json out.json  # block kernels
    python benchmarks/cuda_scratch.py --device cpu --size 60x80 --batch 2 --caps 768,1536  # a dry run

Since 2026-12-21 the CUDA passes run the block-shared kernels by default (BLOCK_FORWARD,
BLOCK_BACKWARD "cuda"), which keep their histograms in shared memory and use no scratch cap or tiles:
the cap and tile rows time the thread kernels only where --block turns the block kernels off
("none/none"), which the rows without --block settings do not; each row records the setting it ran.
"""
import argparse
import os
import statistics
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
sys.path.insert(0, HERE)

from warp_kernels import add_batch_args, jax_batch, write_batch_json  # noqa: E402


def median_time(fn, repeats):
    import jax

    jax.block_until_ready(fn())  # warm-up (compiles)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_batch_args(p)
    p.add_argument("--caps", default="768,1536,3072,6144", help="SCRATCH_BYTES values to time, in MiB")
    p.add_argument("--backward-tiles", default=None,
                   help="comma list of RxC tiles to time for the backward pass alone (the forward keeps its "
                        "plan), each under the first cap of --caps")
    p.add_argument("--block", default=None,
                   help="comma list of FORWARD/BACKWARD settings of the block kernels to time (cuda, none, all; "
                        "e.g. none/none,cuda/none,cuda/cuda), each under the first cap and the default tiles")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)

    import jax
    import jax.numpy as jnp

    import wrinkle_jax as wj
    from wrinkle_jax.kernels import entropy as ent

    h, w = (int(v) for v in args.size.split("x"))
    (ji, ja, jv), dev = jax_batch(args.size, args.batch, args.device)
    opts = dict(window=args.window, bins=64, voting="soft", backend="warp")
    rows, ref = [], None
    default_cap, default_plan = ent.SCRATCH_BYTES, ent._plan
    default_block = (ent.BLOCK_FORWARD, ent.BLOCK_BACKWARD)
    caps = [int(c) for c in args.caps.split(",")]
    settings = [(cap, None, default_block) for cap in caps]
    if args.backward_tiles:
        settings += [(caps[0], tuple(int(v) for v in t.split("x")), default_block)
                     for t in args.backward_tiles.split(",")]
    if args.block:
        settings += [(caps[0], None, tuple(b.split("/"))) for b in args.block.split(",")]

    def plan_with(tile):
        def plan(device, n_images, n_rows_out, n_cols_out, n_codes, bytes_per_code, window=1, width=None, tiles=None):
            if tile is None or bytes_per_code != 32:  # 32 bytes a bin: the backward pass
                return default_plan(device, n_images, n_rows_out, n_cols_out, n_codes, bytes_per_code, window, width,
                                    tiles=tiles)
            tr, tc = tile
            tasks = n_images * -(-n_rows_out // tr) * -(-n_cols_out // tc)
            return tr, tc, tasks, max(1, min(tasks, ent.SCRATCH_BYTES // (n_codes * bytes_per_code)))
        return plan

    try:
        for cap, tile, block in settings:
            ent.SCRATCH_BYTES = cap * 2**20
            ent._plan = plan_with(tile)
            ent.BLOCK_FORWARD, ent.BLOCK_BACKWARD = block
            f = jax.jit(lambda i, a, v: wj.angle_entropy(i, a, valid=v, **opts))
            g = jax.jit(jax.value_and_grad(lambda i, a, v: jnp.sum(wj.angle_entropy(i, a, valid=v, **opts)),
                                           argnums=(0, 1)))
            t_f = median_time(lambda: f(ji, ja, jv), args.repeats)
            t_g = median_time(lambda: g(ji, ja, jv), args.repeats)
            out = np.asarray(f(ji, ja, jv))
            _, (gi, ga) = g(ji, ja, jv)
            gi, ga = np.asarray(gi), np.asarray(ga)
            if ref is None:
                ref = (out, gi, ga)
            scale = max(float(np.nanmax(np.abs(ref[1]))), float(np.nanmax(np.abs(ref[2]))), 1e-30)
            # The thread kernels' launch plan, None for a pass that ran the block kernels (no plan)
            wdev = ent.resolve_device("cuda" if args.device == "gpu" else "cpu")
            n_codes = 64 * 64 + 1
            plan_f = plan_b = (None,) * 4
            if not ent.use_block(wdev, ent.SOFT, n_codes, w, h):
                plan_f = ent._plan(wdev, args.batch, h, w, n_codes, 8 if args.device == "gpu" else 16, args.window, w)
            if not ent.use_block(wdev, ent.BACKWARD, n_codes, w, h):
                plan_b = ent._plan(wdev, args.batch, h, w, n_codes, 32, args.window, w, tiles=ent.CUDA_BACKWARD_TILES)
            row = {"block": "/".join(block), "scratch_mib": cap,
                   "backward_tile": None if plan_b[0] is None else "x".join(map(str, plan_b[:2])),
                   "forward_ms_per_frame": t_f * 1e3 / args.batch,
                   "value_and_grad_ms_per_frame": t_g * 1e3 / args.batch, "grad_over_forward": t_g / t_f,
                   "threads_forward": plan_f[3], "threads_backward": plan_b[3], "tasks": plan_f[2],
                   "map_max_abs_diff": float(np.nanmax(np.abs(out - ref[0]))),
                   "grad_max_abs_diff_rel": max(float(np.nanmax(np.abs(gi - ref[1]))),
                                                float(np.nanmax(np.abs(ga - ref[2])))) / scale}
            rows.append(row)
            print("  ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()),
                  flush=True)
    finally:
        ent.SCRATCH_BYTES, ent._plan = default_cap, default_plan
        ent.BLOCK_FORWARD, ent.BLOCK_BACKWARD = default_block
    if args.json:
        write_batch_json(args.json, dev, args, rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
