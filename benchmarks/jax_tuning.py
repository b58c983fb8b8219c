"""The JAX backend's knobs on a batch: `chunk` (vote entries a while-loop step holds, the API's memory
knob), the input-space tile side (jax_impl.entropy.TILE_SIDE; default a power of two >= max(32, window / 2)),
the soft counts the forward keeps for the backward (STORE_COUNTS_MB), how a region's window sums are
taken (WINDOW_SUMS: doubling | matmul) and the codes' type in the region gathers (GATHER_CODES: int32 |
int16), timed for the soft map's forward and jax.value_and_grad under jax.jit, as scales.py times its
`jax` rows, with each program's XLA buffers (memory_analysis) and the map's and the gradient's largest
difference from the first setting's.

    python benchmarks/jax_tuning.py --chunks 64,256 --tile-sides 0,32,128 --json out.json   # on a GPU
    python benchmarks/jax_tuning.py --store-mb 0,256 --window-sums doubling,matmul         # the backward
    python benchmarks/jax_tuning.py --device cpu --size 60x80 --batch 2 --chunks 64,128     # a dry run
"""
import argparse
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
sys.path.insert(0, HERE)

from warp_kernels import add_batch_args, jax_batch, write_batch_json  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_batch_args(p)
    p.add_argument("--chunks", default="64,128,256")
    p.add_argument("--tile-sides", default="0", help="comma list of TILE_SIDE values (0: the default rule)")
    p.add_argument("--store-mb", default=None,
                   help="comma list of STORE_COUNTS_MB values (soft counts a frame's forward keeps for the backward)")
    p.add_argument("--window-sums", default=None,
                   help="comma list of WINDOW_SUMS values (doubling: slice-adds; matmul: 0/1 band products)")
    p.add_argument("--gather-codes", default=None,
                   help="comma list of GATHER_CODES values (int16, int32: the codes' type in the region gathers)")
    p.add_argument("--no-grad", action="store_true", help="time the forward only")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)

    import jax
    import jax.numpy as jnp

    import wrinkle_jax as wj
    from cuda_scratch import median_time
    from scales import _xla_bytes
    from wrinkle_jax._src.jax_impl import entropy as je

    (ji, ja, jv), dev = jax_batch(args.size, args.batch, args.device)
    rows, ref, ref_grads = [], None, None
    defaults = je.TILE_SIDE, je.STORE_COUNTS_MB, je.WINDOW_SUMS, je.GATHER_CODES
    stores = [int(v) for v in args.store_mb.split(",")] if args.store_mb else [je.STORE_COUNTS_MB]
    sums = args.window_sums.split(",") if args.window_sums else [je.WINDOW_SUMS]
    codes = args.gather_codes.split(",") if args.gather_codes else [je.GATHER_CODES]
    settings = [(side, chunk, mb, ws, gc) for side in (int(v) for v in args.tile_sides.split(","))
                for chunk in (int(v) for v in args.chunks.split(",")) for mb in stores for ws in sums for gc in codes]
    try:
        for side, chunk, mb, ws, gc in settings:
            je.TILE_SIDE, je.STORE_COUNTS_MB, je.WINDOW_SUMS, je.GATHER_CODES = side or None, mb, ws, gc
            jax.clear_caches()  # the API's own jit would keep the previous tile side's trace
            opts = dict(window=args.window, bins=64, voting="soft", backend="jax", chunk=chunk)
            f = jax.jit(lambda i, a, v, o=opts: wj.angle_entropy(i, a, valid=v, **o))
            t_f = median_time(lambda: f(ji, ja, jv), args.repeats)
            out = np.asarray(f(ji, ja, jv))
            row = {"tile_side": side or "default", "chunk": chunk, "store_mb": mb,
                   "window_sums": ws or "default", "gather_codes": gc or "default",
                   "forward_ms_per_frame": t_f * 1e3 / args.batch,
                   "forward_xla_mb": (_xla_bytes(f, ji, ja, jv) or 0) / 2**20}
            if not args.no_grad:
                g = jax.jit(jax.value_and_grad(lambda i, a, v, o=opts: jnp.sum(wj.angle_entropy(i, a, valid=v, **o)),
                                               argnums=(0, 1)))
                t_g = median_time(lambda: g(ji, ja, jv), args.repeats)
                row.update(value_and_grad_ms_per_frame=t_g * 1e3 / args.batch, grad_over_forward=t_g / t_f,
                           grad_xla_mb=(_xla_bytes(g, ji, ja, jv) or 0) / 2**20)
                grads = [np.asarray(x) for x in g(ji, ja, jv)[1]]
                ref_grads = grads if ref_grads is None else ref_grads
                # against the first setting's, relative to its largest entry (float32 sums reorder)
                row["grad_max_rel_diff"] = max(float(np.abs(x - y).max() / max(np.abs(y).max(), 1e-30))
                                               for x, y in zip(grads, ref_grads))
            if ref is None:
                ref = out
            row["map_max_abs_diff"] = float(np.nanmax(np.abs(out - ref)))
            rows.append(row)
            print("  ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()),
                  flush=True)
    finally:
        je.TILE_SIDE, je.STORE_COUNTS_MB, je.WINDOW_SUMS, je.GATHER_CODES = defaults
        jax.clear_caches()
    if args.json:
        write_batch_json(args.json, dev, args, rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
