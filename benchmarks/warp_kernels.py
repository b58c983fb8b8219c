"""Micro-benchmark of the Warp entropy kernels (the dominant cost of wrinkledness(..., backend="warp")).

For iterating on kernels/entropy.py; the project's benchmark with peers and plots is scales.py.
Checks the kernels against the NumPy reference first (a crop of the frame), then times, on the
sample scene (cloth mask: most of the frame casts no vote) and on the full frame (every valid
normal votes):
  * the kernels on wp.arrays (entropy_map), hard and soft, windows 15 / 33 / 65;
  * angle_entropy under jax.jit, forward and jax.value_and_grad (soft), as scales.py calls it;
  * optionally skimage.filters.rank.entropy on the same 4096-level code image (--skimage);
  * optionally a previous version of kernels/entropy.py (--before FILE), in the same run.
Times: one warm-up, then the median of --repeats calls (device synchronised).

  python benchmarks/warp_kernels.py                      # CPU, a few minutes on 2 cores
  python benchmarks/warp_kernels.py --device cuda --batch 32 --variants   # GPU, tuning variants
"""
import argparse
import importlib.util
import json
import math
import os
import statistics
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
sys.path.insert(0, HERE)
from _provenance import provenance  # noqa: E402


def scene(shape, full):
    """float32 angles and validity of the sample scene; full: every finite normal votes (no cloth mask)."""
    import wrinkle_jax as wj

    sc = wj.sample_scene("default", seed=0, shape=shape)
    n = wj.estimate_normals(sc.depth, intrinsics=sc.intrinsics)
    inc, az = wj.normal_angles(n)
    valid = np.isfinite(inc) & np.isfinite(az)
    if not full:
        valid &= sc.mask
    return np.nan_to_num(inc).astype(np.float32), np.nan_to_num(az).astype(np.float32), valid


def add_batch_args(p):
    """The options of a jax_batch timing (cuda_scratch.py, jax_tuning.py): device, size, batch, window."""
    p.add_argument("--device", default="gpu", choices=("gpu", "cpu"))
    p.add_argument("--size", default="480x640")
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--window", type=int, default=33)


def jax_batch(size, batch, device):
    """(inclination, azimuth, valid) of the masked sample scene at size "HxW", `batch` copies stacked,
    on JAX's first `device` ("gpu" or "cpu") device; and that device."""
    import jax
    import jax.numpy as jnp

    h, w = (int(v) for v in size.split("x"))
    dev = jax.devices(device)[0]
    return [jax.device_put(jnp.asarray(np.stack([a] * batch)), dev) for a in scene((h, w), full=False)], dev


def write_batch_json(path, dev, args, rows):
    """The rows of a jax_batch timing (cuda_scratch.py, jax_tuning.py) as JSON with the machine."""
    import platform

    import jax

    h, w = (int(v) for v in args.size.split("x"))
    info = {"device": str(dev), "device_kind": getattr(dev, "device_kind", ""), "jax": jax.__version__,
            "python": platform.python_version(), "size": [h, w], "batch": args.batch, "window": args.window,
            **provenance()}
    with open(path, "w") as fh:
        json.dump({"machine": info, "rows": rows}, fh, indent=1)


CPU_TIMES = []


def timed(fn, sync, repeats):
    """Median wall time of `repeats` calls after one warm-up; the median process CPU time goes to
    CPU_TIMES (on a shared machine the CPU time of single-threaded work is the steadier number)."""
    sync(fn())
    times, cpu = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        sync(fn())
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    CPU_TIMES.append(statistics.median(cpu))
    return statistics.median(times)


def load_before(path, name="_entropy_before"):
    """A previous kernels/entropy.py as module wrinkle_jax.kernels.<name> (same package)."""
    import wrinkle_jax.kernels  # noqa: F401

    spec = importlib.util.spec_from_file_location("wrinkle_jax.kernels." + name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def opts_of(window, voting, bins=(64, 64), joint=True):
    return dict(window=window, bins=bins, voting=voting, joint=joint, base=math.e, stride=1,
                inclination_range=(0.0, math.pi / 2), polar_cap=0.0)


def check(mods, dev, fails):
    """Every module's kernels against the NumPy reference on a crop of the frame (both scenes)."""
    import wrinkle_jax as wj
    from wrinkle_jax.kernels._runtime import to_warp

    for full in (False, True):
        inc, az, valid = scene((480, 640), full)
        sl = (slice(150, 260), slice(200, 330))
        inc, az, valid = inc[sl], az[sl], valid[sl]
        for voting, window, bins, joint, cap in (("hard", 33, (64, 64), True, 0.0), ("soft", 33, (64, 64), True, 0.0),
                                                 ("soft", 15, (16, 16), False, 0.1), ("hard", 9, (8, 8), False, 0.1)):
            o = dict(opts_of(window, voting, bins, joint), polar_cap=cap)
            ref = wj.angle_entropy(inc, az, valid=valid, window=window, bins=bins, voting=voting, joint=joint,
                                   polar_cap=cap)
            for name, mod in mods.items():
                args = [to_warp(a[None], dt, dev) for a, dt in ((inc, np.float32), (az, np.float32), (valid, np.uint8))]
                out = mod.entropy_map(*args, **o).numpy()[0]
                err = float(np.max(np.abs(out.astype(np.float64) - ref)))
                if dev.is_cuda and getattr(mod, "BLOCK_FORWARD", "none") != "none":  # the thread kernels too
                    saved, mod.BLOCK_FORWARD = mod.BLOCK_FORWARD, "none"
                    try:
                        thr = mod.entropy_map(*args, **o).numpy()[0]
                    finally:
                        mod.BLOCK_FORWARD = saved
                    d = float(np.max(np.abs(out.astype(np.float64) - thr)))
                    same = bool(np.array_equal(out, thr))
                    print(f"{'ok  ' if d < 5e-5 else 'FAIL'} check {name} block vs thread kernels full={full} {voting} "
                          f"w{window}: max |difference| = {d:.2e}, bit-identical {same}", flush=True)
                    if d >= 5e-5:
                        fails.append((name, "block", full, voting, window))
                ok = err < 5e-5
                print(f"{'ok  ' if ok else 'FAIL'} check {name} full={full} {voting} w{window} {bins} joint={joint} "
                      f"cap={cap}: max |warp - reference| = {err:.2e}", flush=True)
                if not ok:
                    fails.append((name, full, voting, window))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--device", default="cpu", help="Warp device: cpu or cuda")
    p.add_argument("--size", default="480x640")
    p.add_argument("--windows", default="15,33,65")
    p.add_argument("--batch", type=int, default=1)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--before", default=None, help="a previous kernels/entropy.py to time in the same run")
    p.add_argument("--also", default=None, help="another kernels/entropy.py variant to time (as 'also')")
    p.add_argument("--before-windows", default="15,33", help="windows at which to time --before")
    p.add_argument("--votings", default="hard,soft")
    p.add_argument("--scenes", default="masked,full")
    p.add_argument("--no-check", action="store_true", help="skip the reference check")
    p.add_argument("--skimage", action="store_true", help="also time skimage rank entropy (hard, joint 64x64)")
    p.add_argument("--no-jax", action="store_true", help="skip the jax.jit / value_and_grad timings")
    p.add_argument("--variants", action="store_true", help="CUDA: also time strip / cache / scratch variants")
    p.add_argument("--cpu-threads", default=None, help="comma list of CPU_THREADS values to time (CPU)")
    p.add_argument("--native", default=None,
                   help="comma list of NATIVE_LOOPS values to time (none, cpu, all): the native inner loops or not")
    p.add_argument("--block", default=None,
                   help="comma list of BLOCK_FORWARD values to time (cuda, none, all): the block-shared forward or not")
    p.add_argument("--block-dims", default=None,
                   help="comma list of BLOCK_DIM values (threads a block of the block kernels) to time with --block")
    p.add_argument("--json", default=None, help="write the rows here")
    args = p.parse_args(argv)

    import warp as wp

    wp.config.quiet = True
    import jax

    from wrinkle_jax.kernels import _runtime as rt
    from wrinkle_jax.kernels import entropy as ent
    from wrinkle_jax.kernels._runtime import resolve_device, to_warp

    dev = resolve_device(args.device)
    mods = {"after": ent}
    if args.before:
        mods["before"] = load_before(args.before)
    if args.also:
        mods["also"] = load_before(args.also, "_entropy_also")
    print(f"device {dev} ({wp.get_device(dev).name}), warp {wp.__version__}, jax {jax.__version__}, "
          f"cores {os.cpu_count()}", flush=True)
    fails = []
    if not args.no_check:
        check(mods, dev, fails)
    h, w = (int(v) for v in args.size.split("x"))
    windows = [int(v) for v in args.windows.split(",")]
    args.before_windows = [int(v) for v in args.before_windows.split(",")]
    rows = []

    def row(**kw):
        rows.append(kw)
        print("  ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in kw.items()), flush=True)

    for full in (False, True):
        if ("full" if full else "masked") not in args.scenes.split(","):
            continue
        inc, az, valid = scene((h, w), full)
        frac = float(valid.mean())
        b = args.batch
        bi, ba, bv = (np.stack([a] * b) if b > 1 else a[None] for a in (inc, az, valid))
        wargs = [to_warp(bi, np.float32, dev), to_warp(ba, np.float32, dev), to_warp(bv, np.uint8, dev)]
        scene_name = "full" if full else "masked"

        def sync(_):
            wp.synchronize_device(dev)

        if args.skimage and dev.is_cpu:
            import peers

            codes = peers.codes_hard(inc, az, valid, (64, 64), True)
            t = timed(lambda: peers.skimage_entropy(codes, valid, 33), lambda x: None, 1)
            row(scene=scene_name, valid=frac, impl="skimage", voting="hard", window=33, per_frame_ms=t * 1e3,
                cpu_ms=CPU_TIMES[-1] * 1e3)
        for voting in args.votings.split(","):
            for window in windows:
                o = opts_of(window, voting)
                for name, mod in mods.items():
                    if name == "before" and (window not in args.before_windows or (window == 65 and full)):
                        continue  # tens of seconds on a CPU
                    variants = [("", {})]
                    if name == "after" and dev.is_cpu and args.cpu_threads:
                        variants = [(f"cpu_threads={v}", {"CPU_THREADS": int(v)}) for v in args.cpu_threads.split(",")]
                    if name == "after" and dev.is_cuda and args.variants and window == 33:
                        variants = [(f"tile={tl} cache={c} layout={lay}", {"CUDA_TILES": (tl,), "CUDA_SOFT_CACHE": c,
                                                                          "SCRATCH_LAYOUT": lay})
                                    for tl in ((8, 32), (4, 16), (16, 64), (2, 320), (32, 32))
                                    for c in ((False, True) if voting == "soft" else (False,))
                                    for lay in ("thread", "bin")]
                        variants.append(("tile=(8, 32) scratch=2048M", {"SCRATCH_BYTES": 2048 * 2**20}))
                    if name == "after" and args.native:
                        variants = [((lab + " " if lab else "") + f"native={v}", {**setting, "NATIVE_LOOPS": v})
                                    for lab, setting in variants for v in args.native.split(",")]
                    if name == "after" and args.block:
                        variants = [((lab + " " if lab else "") + f"block={v}", {**setting, "BLOCK_FORWARD": v})
                                    for lab, setting in variants for v in args.block.split(",")]
                        if args.block_dims:  # the block kernels at other block sizes (a compilation each)
                            variants += [(lab + f" block_dim={d}", {**setting, "BLOCK_DIM": int(d)})
                                         for lab, setting in variants if setting.get("BLOCK_FORWARD") != "none"
                                         for d in args.block_dims.split(",")]
                    for label, setting in variants:
                        targets = {k: rt if k in ("CPU_THREADS", "NATIVE_LOOPS") else mod for k in setting}
                        old = {k: getattr(targets[k], k) for k in setting}
                        for k, v in setting.items():
                            setattr(targets[k], k, v)
                        t = timed(lambda: mod.entropy_map(*wargs, **o), sync, args.repeats)
                        for k, v in old.items():
                            setattr(targets[k], k, v)
                        row(scene=scene_name, valid=frac, impl=name, voting=voting, window=window, batch=b,
                            variant=label, per_frame_ms=t * 1e3 / b, cpu_ms=CPU_TIMES[-1] * 1e3 / b)
        if args.no_jax:
            continue
        import jax.numpy as jnp

        import wrinkle_jax as wj

        jdev = jax.devices("gpu")[0] if dev.is_cuda else jax.devices("cpu")[0]
        ji, ja, jv = (jax.device_put(jnp.asarray(a), jdev) for a in (bi, ba, bv))
        for window in (33,):
            for voting in ("hard", "soft"):
                f = jax.jit(lambda i, a, v, voting=voting: wj.angle_entropy(i, a, valid=v, window=window, bins=64,
                                                                             voting=voting, backend="warp"))
                t = timed(lambda: f(ji, ja, jv), jax.block_until_ready, args.repeats)
                row(scene=scene_name, valid=frac, impl="after-jax-jit", voting=voting, window=window, batch=b,
                    per_frame_ms=t * 1e3 / b)
            g = jax.jit(jax.value_and_grad(lambda i, a, v: jnp.sum(wj.angle_entropy(
                i, a, valid=v, window=33, bins=64, voting="soft", backend="warp")), argnums=(0, 1)))
            t = timed(lambda: g(ji, ja, jv), jax.block_until_ready, args.repeats)
            row(scene=scene_name, valid=frac, impl="after-jax-value-and-grad", voting="soft", window=33, batch=b,
                per_frame_ms=t * 1e3 / b)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"device": str(dev), "name": wp.get_device(dev).name, **provenance(), "rows": rows,
                       "fails": fails}, fh, indent=1)
    if fails:
        print("FAILED checks:", fails)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
