"""The JAX backend's knobs on a batch: `chunk` (vote entries a while-loop step holds, the API's memory
knob), the input-space tile side (jax_impl.entropy.TILE_SIDE; default a power of two >= max(32, window),
half that on a GPU), the soft counts the forward keeps for the backward (STORE_COUNTS_MB) and the
backward's accumulator (BWD_SCATTER: tiles | frame) and its path for the kept chunks (BWD_STORED:
gather | loop), timed for the soft map's forward and
jax.value_and_grad under jax.jit, as scales.py times its `jax` rows, with each program's XLA buffers
(memory_analysis) and the map's and the gradient's largest difference from the first setting's.

    python benchmarks/jax_tuning.py --chunks 64,256 --tile-sides 0,32,128 --json out.json   # on a GPU
    python benchmarks/jax_tuning.py --store-mb 0,256 --scatters tiles,frame                 # the backward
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
    p.add_argument("--scatters", default=None, help="comma list of BWD_SCATTER values (tiles, frame)")
    p.add_argument("--stored", default=None,
                   help="comma list of BWD_STORED values (gather: the kept chunks' gradient read at the votes; "
                        "loop: scattered from the pairs)")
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
    defaults = je.TILE_SIDE, je.STORE_COUNTS_MB, je.BWD_SCATTER, je.BWD_STORED
    stores = [int(v) for v in args.store_mb.split(",")] if args.store_mb else [je.STORE_COUNTS_MB]
    scatters = args.scatters.split(",") if args.scatters else [je.BWD_SCATTER]
    storeds = args.stored.split(",") if args.stored else [je.BWD_STORED]
    settings = [(side, chunk, mb, sc, st) for side in (int(v) for v in args.tile_sides.split(","))
                for chunk in (int(v) for v in args.chunks.split(",")) for mb in stores for sc in scatters
                for st in storeds]
    try:
        for side, chunk, mb, sc, st in settings:
            je.TILE_SIDE, je.STORE_COUNTS_MB, je.BWD_SCATTER, je.BWD_STORED = side or None, mb, sc, st
            jax.clear_caches()  # the API's own jit would keep the previous tile side's trace
            opts = dict(window=args.window, bins=64, voting="soft", backend="jax", chunk=chunk)
            f = jax.jit(lambda i, a, v, o=opts: wj.angle_entropy(i, a, valid=v, **o))
            t_f = median_time(lambda: f(ji, ja, jv), args.repeats)
            out = np.asarray(f(ji, ja, jv))
            row = {"tile_side": side or "default", "chunk": chunk, "store_mb": mb, "scatter": sc, "stored": st,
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
        je.TILE_SIDE, je.STORE_COUNTS_MB, je.BWD_SCATTER, je.BWD_STORED = defaults
        jax.clear_caches()
    if args.json:
        write_batch_json(args.json, dev, args, rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
