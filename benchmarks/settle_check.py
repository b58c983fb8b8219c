"""Is a stored towel at rest? Go on simulating it from its stored state and see what moves.

    python benchmarks/settle_check.py --scenes p48s8 --count 8 --frames 120 --batch 4 --workers 2

The stored sets were settled for a fixed 120 frames (2 s); by the drop's own criterion (every particle
slower than `rest_speed` = 2 cm/s for 10 frames in a row) hardly any came to rest, and the fastest
particle's speed stays on a plateau of a few cm/s from frame 50 on. This script tells creep (the shape
still changing, so a longer settle would give other scenes) from jitter (the solver's residual velocity,
with the shape standing still). It restarts each chosen towel from its stored vertices at zero velocity
with the towel's own TowelConfig (`DropSimulator.resume`), simulates `--frames` more frames, and reports
per towel:

* the fastest particle's speed over the run (median over frames, and the last frame's),
* displacement from the stored state after 10, 30, 60 and `--frames` frames (largest and 99th
  percentile over particles) and the highest point's change,
* the net displacement over the last 10 frames (largest, 99th percentile, median over particles, and
  how many particles moved more than 1 mm: a few particles far is a flap sagging or a jump, all of
  them a little is the whole towel creeping) against what the fastest particle's speed would carry
  it in that time (speed x 10 frames): a ratio near 1 is steady motion, near 0 jitter,
* the grasp labels of the mesh (`mesh_labels`, the evaluation's label) before and after: the share of
  label cells that flip and the intersection over union of the graspable sets.

Writes `wrinkle-jax-results/settle_check-<set>-<UTC time>.json` with machine and commit. Seeds are
chosen evenly over the set (`--count`), or given (`--seeds`).
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
sys.path.insert(0, HERE)
from _provenance import RESULTS, provenance  # noqa: E402
from _parallel import run_tasks  # noqa: E402
from wrinkle_jax._src.atomic import write_json  # noqa: E402

_SIM = {}


def _batch(task):
    """One batch of scenes in one worker: resume, then measure (returns one dict per scene)."""
    set_name, seeds, frames, slots, device, overrides = task
    from wrinkle_jax._src.cloth.labels import mesh_labels
    from wrinkle_jax._src.cloth.sim import DropSimulator, TowelConfig
    from wrinkle_jax._src.cloth.state import ClothState

    by_seed = {s.seed: s for s in _load(set_name)}
    states = [by_seed[s] for s in seeds]
    cfg = TowelConfig.from_dict(states[0].config, **overrides)
    key = (cfg, slots, device)
    if key not in _SIM:
        _SIM[key] = DropSimulator(slots, cfg, device=device)
    t0 = time.perf_counter()
    q, speed = _SIM[key].resume(states, frames)
    wall = time.perf_counter() - t0
    dt = 1.0 / cfg.fps
    out = []
    for i, st in enumerate(states):
        disp = np.linalg.norm(q[:, i] - q[0, i], axis=-1)          # [frames + 1, particles]
        last10 = np.linalg.norm(q[-1, i] - q[-11, i], axis=-1) if frames >= 10 else np.zeros(1)
        config = {**st.config, "resumed": {"frames": frames, "overrides": overrides,
                                           "max_speed": float(speed[-1, i])}}
        after = ClothState(q[-1, i].astype(np.float32), st.grid_shape, seed=st.seed, config=config,
                           scene_id=st.scene_id)
        inter, n_a, n_b, n_cloth = _label_overlap(mesh_labels(st), mesh_labels(after))
        union = n_a + n_b - inter
        row = {"scene_id": st.scene_id, "seed": st.seed, "frames": frames,
               "stored_final_max_speed": st.config["sim"]["max_speed"],
               "max_speed_median": float(np.median(speed[1:, i])), "max_speed_last": float(speed[-1, i]),
               "max_speed_min": float(speed[1:, i].min()),
               "strict_rest_frame": _rest_frame(speed[1:, i], cfg.rest_speed, cfg.rest_frames),
               **_motion_rest(q[:, i], cfg),
               "z_max_before": float(q[0, i, :, 2].max()), "z_max_after": float(q[-1, i, :, 2].max()),
               "z_min_after": float(q[-1, i, :, 2].min()),
               "last10_net_max_m": float(last10.max()),
               "last10_net_p99_m": float(np.percentile(last10, 99)),
               "last10_net_median_m": float(np.median(last10)),
               "last10_particles_over_1mm": int(np.sum(last10 > 1e-3)),
               "max_speed_max": float(speed[1:, i].max()),
               "last10_speed_bound_m": float(speed[-10:, i].max() * 10 * dt),
               "label_cells_flipped": float((union - inter) / n_cloth),
               "graspable_before": n_a, "graspable_after": n_b,
               "graspable_iou": float(inter / union) if union else 1.0,
               "wall_s_batch": round(wall, 1)}
        for f in sorted({10, 30, 60, frames}):
            if f <= frames:
                row[f"disp_max_m_{f}"] = float(disp[f].max())
                row[f"disp_p99_m_{f}"] = float(np.percentile(disp[f], 99))
                row[f"disp_median_m_{f}"] = float(np.median(disp[f]))
        n = cfg.particles
        r, c = np.divmod(np.arange(n * n), n)
        border = (r == 0) | (c == 0) | (r == n - 1) | (c == n - 1)
        top = disp[-1] >= np.percentile(disp[-1], 99)
        row["top1pct_moved_on_border"] = float(border[top].mean())  # the border is 4 / n of the particles
        row["disp_max_m_trace_every_10"] = [round(float(disp[f].max()), 5) for f in range(10, frames + 1, 10)]
        row["max_speed_trace_every_10"] = [round(float(speed[f, i]), 4) for f in range(10, frames + 1, 10)]
        # net motion over each block of 10 frames (does the creep die down?): largest, 99th pct, median
        net10 = [np.linalg.norm(q[f, i] - q[f - 10, i], axis=-1) for f in range(10, frames + 1, 10)]
        for name, fn in (("max", np.max), ("p99", lambda a: np.percentile(a, 99)), ("median", np.median)):
            row[f"net10_{name}_m_trace"] = [round(float(fn(d)), 6) for d in net10]
        out.append((row, after))
    return out


def _load(scenes):
    """A stored set by name (load_scene_set) or an .npz file of save_states."""
    from wrinkle_jax._src.cloth.sceneset import load_scenes
    return load_scenes(scenes)


def _label_overlap(a, b):
    """Graspable cells of two label grids of one resolution, matched by world position.

    Returns (cells graspable in both, graspable in a, graspable in b, cloth cells of a); a cell of a
    outside b's grid counts as not graspable in b.
    """
    i, j = np.nonzero(a.graspable)
    x, y = a.x0 + j * a.res, a.y0 + i * a.res
    bi, bj = np.rint((y - b.y0) / b.res).astype(int), np.rint((x - b.x0) / b.res).astype(int)
    inside = (bi >= 0) & (bi < b.graspable.shape[0]) & (bj >= 0) & (bj < b.graspable.shape[1])
    inter = int(np.sum(b.graspable[bi[inside], bj[inside]]))
    return inter, int(a.graspable.sum()), int(b.graspable.sum()), int(np.sum(a.layers > 0))


def _rest_frame(speed, rest_speed, rest_frames):
    """First frame (1-based) at which `rest_frames` frames in a row were under `rest_speed`, or None."""
    run = 0
    for f, s in enumerate(speed, 1):
        run = run + 1 if s < rest_speed else 0
        if run >= rest_frames:
            return f
    return None


def _motion_rest(q, cfg):
    """The net-motion rest rule of DropSimulator.run (sim.at_rest_by_motion, with the default rest_motion
    when the scene's config predates it) at every frame of one towel's continuation q [frames + 1, P, 3]:
    the first frame it holds (None if never) and the share of the frames from then on where it holds."""
    import dataclasses

    from wrinkle_jax._src.cloth.sim import at_rest_by_motion, rest_rule_defaults

    if cfg.rest_motion <= 0:
        cfg = dataclasses.replace(cfg, **rest_rule_defaults())
    k = cfg.rest_frames
    if len(q) <= k:
        return {"motion_rest_frame": None, "motion_rest_share_after": None}
    ok = at_rest_by_motion(np.linalg.norm(q[k:] - q[:-k], axis=-1), cfg)  # frames k .. len(q) - 1
    if not ok.any():
        return {"motion_rest_frame": None, "motion_rest_share_after": None}
    first = int(np.argmax(ok))
    return {"motion_rest_frame": first + k, "motion_rest_share_after": float(ok[first:].mean())}


def _dist(rows, key):
    a = np.array([r[key] for r in rows], float)
    return {q: float(np.percentile(a, p)) for q, p in (("min", 0), ("p10", 10), ("median", 50),
                                                      ("p90", 90), ("max", 100))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", default="p48s8", help="stored scene set name (load_scene_set), or an .npz")
    ap.add_argument("--count", type=int, default=8, help="scenes, chosen evenly over the set")
    ap.add_argument("--seeds", type=int, nargs="*", help="these seeds instead of --count")
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--batch", type=int, default=4, help="towels per newton model")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--friction-epsilon", type=float, default=None,
                    help="go on with this TowelConfig.friction_epsilon instead of the scene's own")
    ap.add_argument("--iterations", type=int, default=None,
                    help="go on with this many VBD iterations instead of the scene's own")
    ap.add_argument("--out", default=None)
    ap.add_argument("--save", default=None, metavar="NPZ",
                    help="also write the continued states there (save_states; e.g. for python -m "
                         "wrinkle_jax.evaluate --scenes NPZ), and the same scenes as stored beside it "
                         "(NPZ with _stored before the suffix)")
    args = ap.parse_args(argv)
    if args.frames < 1:
        ap.error(f"--frames must be at least 1, got {args.frames}")

    all_seeds = [s.seed for s in _load(args.scenes)]
    if args.seeds:
        missing = sorted(set(args.seeds) - set(all_seeds))
        if missing:
            ap.error(f"seeds {missing} are not in the set {args.scenes!r} ({len(all_seeds)} scenes)")
        seeds = list(args.seeds)
    else:
        idx = np.unique(np.linspace(0, len(all_seeds) - 1, min(args.count, len(all_seeds))).round().astype(int))
        seeds = [all_seeds[i] for i in idx]
    overrides = {k: v for k, v in (("friction_epsilon", args.friction_epsilon),
                                   ("iterations", args.iterations)) if v is not None}
    tasks = [(args.scenes, seeds[i:i + args.batch], args.frames, args.batch, args.device, overrides)
             for i in range(0, len(seeds), args.batch)]
    t0 = time.perf_counter()
    rows, after = [], []
    for _, res in run_tasks(_batch, tasks, workers=args.workers):
        rows += [r for r, _ in res]
        after += [a for _, a in res]
        for r, _ in res:
            print(f"{r['scene_id']}: speed median {r['max_speed_median']:.3f} m/s, moved max "
                  f"{r[f'disp_max_m_{args.frames}'] * 1e3:.2f} mm (p99 {r[f'disp_p99_m_{args.frames}'] * 1e3:.2f}),"
                  f" last 10 frames {r['last10_net_max_m'] * 1e3:.2f} mm of {r['last10_speed_bound_m'] * 1e3:.2f},"
                  f" labels flipped {100 * r['label_cells_flipped']:.2f} % (IoU {r['graspable_iou']:.3f})",
                  flush=True)
    rows.sort(key=lambda r: r["seed"])
    if args.save:
        from wrinkle_jax._src.cloth.state import save_states
        after.sort(key=lambda st: st.seed)
        by_seed = {st.seed: st for st in _load(args.scenes)}
        save_states(after, args.save)
        save_states([by_seed[st.seed] for st in after], os.path.splitext(args.save)[0] + "_stored.npz")
    import newton
    import warp as wp
    keys = ["max_speed_median", "max_speed_last", f"disp_max_m_{args.frames}", f"disp_p99_m_{args.frames}",
            "last10_net_max_m", "last10_net_p99_m", "last10_net_median_m", "last10_particles_over_1mm",
            "max_speed_max", "last10_speed_bound_m", "label_cells_flipped", "graspable_iou"]
    result = {"command": "python benchmarks/settle_check.py " + " ".join(argv if argv is not None else sys.argv[1:]),
              "scenes": args.scenes, "seeds": seeds, "frames": args.frames, "overrides": overrides,
              "wall_s": round(time.perf_counter() - t0, 1), "machine": platform.node(),
              "cpu": platform.processor() or platform.machine(), "device": args.device, **provenance(short=True),
              "newton": newton.__version__, "warp": wp.__version__,
              "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
              "strict_rest_reached": sum(r["strict_rest_frame"] is not None for r in rows),
              "motion_rest_reached": sum(r["motion_rest_frame"] is not None for r in rows),
              "summary": {k: _dist(rows, k) for k in keys}, "per_scene": rows}
    tag = "".join(f"-{k.replace('_', '')}{v:g}" for k, v in overrides.items())
    name = os.path.splitext(os.path.basename(args.scenes))[0]
    out = args.out or os.path.join(RESULTS, f"settle_check-{name}{tag}-"
                                   f"{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}.json")
    os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
    write_json(out, result, indent=1)
    print(f"{len(rows)} scenes, {result['wall_s']} s; strict rest reached by {result['strict_rest_reached']}, "
          f"net-motion rest by {result['motion_rest_reached']}; "
          f"wrote {out}")
    for k in keys:
        d = result["summary"][k]
        print(f"  {k}: median {d['median']:.4g} (min {d['min']:.4g}, max {d['max']:.4g})")
    return result


if __name__ == "__main__":
    main()
