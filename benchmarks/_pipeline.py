"""The whole-call rows of `scales.py --sections pipeline`: what a user waits for, per backend.

Rows (each the median of timed calls after a warm-up call, on the sample scene at --target-size):
  select_grasp          the default call (strategy "graspability", the cloth segmented from the colour
                        image), one frame; frames a second = 1 / median. With --device gpu every input is
                        put on the card first (a JAX array), so both backends run there
  select_grasp batch    the same on [N, H, W] depth and [N, H, W, 3] colour (a list of per-frame results, one
                        batched device call), N = --grasp-batch (CPU default 8, GPU 32)
  wrinkledness batch    `wrinkledness` on [N, H, W] depth with its defaults, N = --batch
  normals + entropy     its two stages called apart on the same batch (estimate_normals + normal_angles,
                        then angle_entropy with wrinkledness's polar cap), the floor the whole
                        `wrinkledness` call is held to: the same map (checked before timing), so the
                        same work
"""
from __future__ import annotations

import numpy as np


def _sync(x):
    """Results back on the host: the call is over when its numbers are."""
    if hasattr(x, "pixel"):
        return x
    if isinstance(x, (list, tuple)):
        return [_sync(y) for y in x]
    return np.asarray(x)


def pipeline_rows(args, backends, timed, log):
    import wrinkle_jax as wj

    h, w = (int(x) for x in args.target_size.split("x"))
    sc = wj.sample_scene("default", seed=0, shape=(h, w))
    n, ng = args.batch, getattr(args, "grasp_batch", None) or args.batch
    depth_b = np.stack([sc.depth] * n)
    # The batched select_grasp on distinct frames (the scene's seeds), so no result is shared between frames.
    frames = [wj.sample_scene("default", seed=i, shape=(h, w)) for i in range(ng)]
    depth_g, rgb_g = np.stack([f.depth for f in frames]), np.stack([f.rgb for f in frames])
    depth_1, rgb_1 = sc.depth, sc.rgb
    if args.device == "gpu":
        # On the card for both backends: the Warp backend runs NumPy inputs on Warp's CPU device
        # (device=None is "cpu"), JAX arrays where they live.
        import jax

        depth_b, depth_g, rgb_g, depth_1, rgb_1 = jax.device_put((depth_b, depth_g, rgb_g, depth_1, rgb_1))
    rows = []
    for be in backends:
        check_same_map(wj, depth_b, sc.intrinsics, be)
        calls = {
            "select_grasp": lambda be=be: wj.select_grasp(depth_1, rgb=rgb_1, intrinsics=sc.intrinsics, backend=be),
            "select_grasp batch": lambda be=be: wj.select_grasp(depth_g, rgb=rgb_g, intrinsics=sc.intrinsics,
                                                                backend=be),
            "wrinkledness batch": lambda be=be: wj.wrinkledness(depth_b, intrinsics=sc.intrinsics, backend=be),
            "normals + entropy": lambda be=be: _two_stages(wj, depth_b, sc.intrinsics, be),
        }
        for name, fn in calls.items():
            frames = 1 if name == "select_grasp" else ng if name == "select_grasp batch" else n
            row = {"section": "pipeline", "call": name, "backend": be, "size": [h, w], "batch": frames}
            try:
                row.update(timed(lambda: _sync(fn()), lambda x: None, args.repeats, args.budget))
            except Exception as e:  # a call this version does not offer (e.g. batched select_grasp) says so
                row["error"] = f"{type(e).__name__}: {e}"[:300]
                log(f"pipeline {be:13s} {name:20s} error: {row['error']}")
                rows.append(row)
                continue
            row["per_frame_s"] = row["median_s"] / frames
            row["frames_per_s"] = 1.0 / row["per_frame_s"]
            log(f"pipeline {be:13s} {name:20s} N={frames:<3d} {row['median_s'] * 1e3:10.2f} ms "
                f"{row['per_frame_s'] * 1e3:10.3f} ms/frame {row['frames_per_s']:9.1f} frames/s")
            rows.append(row)
    return rows


def _two_stages(wj, depth_b, intrinsics, backend):
    """`wrinkledness`'s map from its stages called apart, with its defaults: angle_entropy's own polar cap
    is 0, wrinkledness's 5 degrees, which sends near-vertical normals to a cap bin and changes the work."""
    import math

    from wrinkle_jax._src.options import DEFAULT_POLAR_CAP_DEG

    n = wj.estimate_normals(depth_b, intrinsics=intrinsics, backend=backend)
    inc, az = wj.normal_angles(n, backend=backend)
    return wj.angle_entropy(inc, az, backend=backend, polar_cap=math.radians(DEFAULT_POLAR_CAP_DEG))


def check_same_map(wj, depth_b, intrinsics, backend):
    """The two rows time the same work only if they make the same map, to float32 rounding: raise if not.

    Same means the README's agreement: within 5e-5 nats, except where rounding moved a vote across a bin
    edge (at most 0.015 nats at window 33, on a few per cent of the pixels). On a GPU the whole call and
    its stages are different XLA programs, fused differently, so bit equality is too strict there; the
    polar cap's 5 degrees against 0 (the bug this check caught) moves far more pixels than that.
    """
    whole = wj.wrinkledness(depth_b, intrinsics=intrinsics, backend=backend)
    problem = map_difference(whole, _two_stages(wj, depth_b, intrinsics, backend))
    if problem:
        raise AssertionError(f"wrinkledness and its stages called apart differ on {backend} ({problem}): the two "
                             "rows would time different work")


def map_difference(a, b):
    """None if the two maps are one to float32 rounding (`check_same_map`), else what differs."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    same_nan = np.array_equal(np.isnan(a), np.isnan(b))
    d = np.abs(np.nan_to_num(a) - np.nan_to_num(b))
    fin = np.isfinite(a) & np.isfinite(b)  # the share is of the pixels both maps define
    moved, largest = float(np.mean(d[fin] > 5e-5)) if fin.any() else 0.0, float(d.max(initial=0.0))
    if same_nan and moved <= 0.03 and largest <= 0.015:
        return None
    return (f"largest difference {largest:.3g}, {100 * moved:.2f} % of pixels beyond 5e-5 nats, holes "
            f"{'alike' if same_nan else 'differ'}")


def pipeline_checks(rows, args, verdict):
    """The whole-call targets: frames a second on the GPU, seconds a frame on the CPU, and `wrinkledness`
    on a batch no slower per frame than its two stages called apart."""
    def row(call, be):
        return next((r for r in rows if r.get("section") == "pipeline" and r["call"] == call and r["backend"] == be
                     and "per_frame_s" in r), None)

    checks = []
    gpu = args.device == "gpu"
    for be in ("jax", "warp"):
        one, many = row("select_grasp", be), row("select_grasp batch", be)
        if gpu:
            ng = getattr(args, "grasp_batch", None) or args.batch
            for r, limit, what in ((one, 30, "single frames"), (many, 300, f"batches of {ng}")):
                name = f"GPU select_grasp >= {limit} frames/s, {what}: {be}"
                checks.append({"target": name, "status": "not measured"} if r is None else
                              verdict(name, r["frames_per_s"], limit, "faster", f"{r['per_frame_s'] * 1e3:.2f} ms a frame"))
        elif be == "warp":
            name = "CPU select_grasp <= 0.3 s a frame: warp"
            checks.append({"target": name, "status": "not measured"} if one is None else
                          verdict(name, one["per_frame_s"] / 0.3, 1.0, "ratio", f"{one['per_frame_s']:.2f} s a frame"))
        whole, parts = row("wrinkledness batch", be), row("normals + entropy", be)
        name = f"{args.device.upper()} wrinkledness batch <= its normals + entropy stages, per frame: {be}"
        checks.append({"target": name, "status": "not measured"} if whole is None or parts is None else
                      verdict(name, whole["per_frame_s"] / parts["per_frame_s"], 1.0, "ratio",
                              f"{whole['per_frame_s'] * 1e3:.2f} vs {parts['per_frame_s'] * 1e3:.2f} ms a frame"))
    return checks
