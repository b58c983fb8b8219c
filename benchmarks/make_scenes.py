"""Generate the stored cloth scene set: seeded towels dropped and settled with newton (VBD, self-contact).

    python benchmarks/make_scenes.py --count 256 --batch 64 --device cuda:0        # GPU machine
    python benchmarks/make_scenes.py --count 8 --batch 2 --workers 2 --particles 24 # CPU, parallel processes

Seeds are `--first-seed` .. `--first-seed + count - 1`; each batch of `--batch` seeds is one newton model
(towels side by side on one table, see wrinkle_jax/_src/cloth/sim.py). With `--workers N` the batches run
in N processes (CPU). The set is written after every batch (so a run stopped by `--budget-s` or a timeout
keeps what it has), as `save_states` npz, together with a JSON summary: per scene the max height above
the table, the share of particles above 1 cm, frames simulated and whether it came to rest, and the
distribution of those over the set. Scenes with any particle below the table (z < 0) are not stored; the
summary counts them.

    python benchmarks/make_scenes.py --merge a.npz b.npz --out c.npz  # sets of runs over other seeds
    python benchmarks/make_scenes.py --resettle p48s8 --batch 102 --device cuda:0 --out p48s8r.npz

`--resettle` goes on from a stored set's towels (`DropSimulator.settle`, the set's own config) until each
is at rest by the net-motion rule (the stored sets were stopped at a fixed 120 frames, before the rule
existed) and writes them as a new set: same seeds and ids, each config's `sim` the drop's record and
`settle` the continuation's. `--first-seed` and `--count` take a part of the set (the stored towels from
that seed on, the first COUNT of them; `--skip` leaves out the seeds of sets already made), so a long
re-settle can run in chunks and be merged:

    python benchmarks/make_scenes.py --resettle p48s8 --skip wrinkle_jax/data/cloth_scenes_p48s8_rested.npz \\
        --count 60 --batch 1 --workers 2 --device cpu --max-frames 360 --budget-s 7000 --out part.npz
    python benchmarks/make_scenes.py --merge wrinkle_jax/data/cloth_scenes_p48s8_rested.npz part.npz \\
        --out wrinkle_jax/data/cloth_scenes_p48s8_rested.npz

merges sets made by separate runs (other seed ranges, other machines) into one, in seed order, with one
summary (the runs' commands, every stored and rejected scene, the distributions recomputed); a seed in
more than one set is an error. The stored states are copied, not re-encoded: every scene keeps its bits,
so results measured on a set still hold for its scenes in the merged one. `--out` may be one of the inputs.
"""
from __future__ import annotations

import argparse
import collections
import json
import os
import platform
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
sys.path.insert(0, HERE)
from _parallel import run_tasks  # noqa: E402

from wrinkle_jax._src.atomic import OutputError, check_output_dir, write_json  # noqa: E402
from wrinkle_jax._src.progress import Progress  # noqa: E402


def scene_stats(state) -> dict:
    """One scene's row of the summary (the settle record for a re-settled set, else the drop's)."""
    z = state.vertices[:, 2].astype(np.float64)
    rec = state.config.get("settle") or state.config["sim"]
    return {"scene_id": state.scene_id, "seed": state.seed, "z_min": float(z.min()), "z_max": float(z.max()),
            "frac_above_1cm": float(np.mean(z > 0.01)), "frac_above_2cm": float(np.mean(z > 0.02)),
            "frames": rec["frames"], "at_rest": rec["at_rest"], "final_max_speed": rec["max_speed"],
            "net_motion_m": rec.get("net_motion_m"),  # sets made before 2026-12-18 12:30: None
            "net_motion_p99_m": rec.get("net_motion_p99_m"),  # and before 14:00
            "at_rest_motion": rec.get("at_rest_motion")}


def summarise(stats: list[dict]) -> dict:
    def dist(key):
        a = np.array([s[key] for s in stats], float)
        return {q: float(np.percentile(a, p)) for q, p in
                (("min", 0), ("p10", 10), ("p25", 25), ("median", 50), ("p75", 75), ("p90", 90), ("max", 100))}
    return {"count": len(stats), "at_rest": int(sum(s["at_rest"] for s in stats)),
            "at_rest_by_motion": int(sum(bool(s.get("at_rest_motion")) for s in stats)),
            "z_max_m": dist("z_max"), "z_min_m": dist("z_min"), "frac_above_1cm": dist("frac_above_1cm"),
            "frac_above_2cm": dist("frac_above_2cm"), "frames": dist("frames"),
            "z_max_histogram_cm": np.histogram([s["z_max"] * 100 for s in stats],
                                               bins=[0, 1, 2, 3, 4, 5, 6, 8, 10, 15, np.inf])[0].tolist()}


def summary_path(npz: str) -> str:
    """The JSON summary written beside a set."""
    return os.path.splitext(npz)[0] + "_summary.json"


def merge_sets(paths, out):
    """One set (and summary) from the sets at `paths`, each made by make_scenes.py; returns the summary.

    The states' stored arrays are copied (merge_state_files), so every scene keeps its bits and what was
    measured on it still holds (re-encoding decoded states moved vertices by ~3e-7 m per merge, enough to
    move a few grasps of the evaluation).
    """
    from wrinkle_jax._src.cloth.state import load_states, merge_state_files

    states, stats, rejected, commands, wall, machines, devices = [], [], [], [], 0.0, set(), set()
    for p in paths:
        with open(summary_path(p)) as f:
            info = json.load(f)
        states += load_states(p)
        stats += info["scenes"]
        rejected += info["rejected_under_table"]
        commands += info.get("commands", [info.get("command", "")])
        wall += float(info.get("wall_s", 0.0))
        machines.add(info.get("machine", "?"))
        devices.add(info.get("device", "?"))
    seeds = [s.seed for s in states] + [r["seed"] for r in rejected]
    dup = sorted(x for x, n in collections.Counter(seeds).items() if n > 1)
    if dup:
        raise ValueError(f"seeds {dup} are in more than one of the sets {paths}; merge sets of distinct seeds.")
    stats.sort(key=lambda s: s["seed"])
    rejected.sort(key=lambda s: s["seed"])
    merge_state_files(paths, out)  # atomic (save_npz): a kill leaves the old set or the new one
    info = {"commands": commands, "merged_from": list(paths), "machine": ", ".join(sorted(machines)),
            "device": ", ".join(sorted(devices)), "wall_s": round(wall, 1), "requested": len(seeds),
            "stored": len(states), "rejected_under_table": rejected, "summary": summarise(stats), "scenes": stats}
    write_json(summary_path(out), info, indent=1)
    return info


_SIMS = {}


def _settle_batch(args):
    """One batch of stored scenes (by seed, from a set by name or npz) settled on until at rest."""
    scenes, seeds, slots, cfg_kw, device, verbose = args
    from wrinkle_jax._src.cloth.sceneset import load_scenes
    from wrinkle_jax._src.cloth.sim import DropSimulator, TowelConfig
    by_seed = {s.seed: s for s in load_scenes(scenes)}
    states = [by_seed[s] for s in seeds]
    own = {TowelConfig.from_dict(s.config) for s in states}
    if len(own) != 1:
        raise ValueError(f"--resettle: the scenes of one batch ({seeds}) were made with different configs; "
                         f"re-settle such sets part by part.")
    cfg = TowelConfig.from_dict(states[0].config, **cfg_kw)
    key = ("settle", slots, cfg, device)
    if key not in _SIMS:
        _SIMS[key] = DropSimulator(slots, cfg, device=device)
    return _SIMS[key].settle(states, verbose=verbose)


def _run_batch(args):
    """One batch of seeds; each process builds its simulator once and re-uses it for every batch."""
    seeds, slots, cfg_kw, device, verbose = args
    from wrinkle_jax._src.cloth.sim import DropSimulator, TowelConfig
    key = (slots, tuple(sorted(cfg_kw.items())), device)
    if key not in _SIMS:
        _SIMS[key] = DropSimulator(slots, TowelConfig(**cfg_kw), device=device)
    return _SIMS[key].run(seeds, verbose=verbose)


def _seeds(ap, args, cfg_kw):
    """The seeds to drop (or, with --resettle, to go on from), and the TowelConfig fields of the run."""
    if args.resettle:
        from wrinkle_jax._src.cloth.sceneset import load_scenes
        from wrinkle_jax._src.cloth.sim import TowelConfig, rest_rule_defaults
        d = TowelConfig()
        stored = load_scenes(args.resettle)
        shapes = {s.grid_shape for s in stored}
        if len(shapes) != 1:
            ap.error(f"--resettle needs a set of one towel size, {args.resettle!r} has {sorted(shapes)}")
        # the stored config's material and time step; today's rest rules (their configs have them off)
        cfg_kw = {**rest_rule_defaults(), "min_frames": d.rest_frames + 1, "max_frames": d.max_frames, **cfg_kw}
        cfg_kw.pop("particles", None)
        from wrinkle_jax._src.cloth.state import load_states
        done = {t.seed for path in args.skip for t in load_states(path)}
        seeds = sorted(s.seed for s in stored if s.seed >= args.first_seed and s.seed not in done)[:args.count]
        if not seeds:
            ap.error(f"--resettle {args.resettle!r}: no stored towel with seed >= {args.first_seed}"
                     + (f" outside the {len(done)} seeds of --skip" if done else ""))
        args.count = len(seeds)
    else:
        args.count = 256 if args.count is None else args.count
        seeds = list(range(args.first_seed, args.first_seed + args.count))
    return seeds, cfg_kw


def build_parser():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--count", type=int, default=None, help="towels to drop (default 256); with --resettle, "
                    "the first COUNT stored towels from --first-seed on (default all)")
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--batch", type=int, default=64, help="towels per newton model")
    ap.add_argument("--workers", type=int, default=1, help="CPU processes (batches run in parallel)")
    ap.add_argument("--device", default=None, help="warp device: cpu, cuda:0 (default: warp's default)")
    ap.add_argument("--particles", type=int, default=None, help="particles per side (default TowelConfig)")
    ap.add_argument("--max-frames", type=int, default=None)
    ap.add_argument("--substeps", type=int, default=None, help="per frame (even, for graph capture)")
    ap.add_argument("--iterations", type=int, default=None, help="VBD iterations per substep")
    ap.add_argument("--config", default=None,
                    help='more TowelConfig fields as JSON, e.g. \'{"buckle_wavelength": [0.08, 0.16]}\'')
    ap.add_argument("--verbose", action="store_true", help="print progress every 20 frames")
    ap.add_argument("--budget-s", type=float, default=None, help="start no new batch after this many seconds (with any --workers)")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(HERE), "wrinkle_jax", "data",
                                                  "cloth_scenes_default.npz"))
    ap.add_argument("--resettle", default=None, metavar="SET",
                    help="go on from a stored set (name or npz) until each towel is at rest by the net-motion "
                         "rule (TowelConfig defaults, or --config), instead of dropping new towels; --count "
                         "and --first-seed pick a part of the set, --max-frames counts the frames added")
    ap.add_argument("--skip", nargs="+", default=[], metavar="NPZ",
                    help="with --resettle: leave out the towels whose seeds these sets already hold (the parts "
                         "done so far), before --count")
    ap.add_argument("--merge", nargs="+", default=None, metavar="NPZ",
                    help="merge these sets (each with its _summary.json) into --out instead of simulating")
    ap.add_argument("--no-progress", action="store_true", help="no progress line (default: on a terminal)")
    return ap


def main(argv=None):
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        check_output_dir(os.path.dirname(os.path.abspath(args.out)), "--out's folder")
    except OutputError as e:
        ap.error(str(e))
    if args.skip and not args.resettle:
        ap.error("--skip leaves out towels of a set being re-settled: pass it with --resettle SET "
                 "(new drops take --first-seed and --count instead)")
    if args.merge:
        info = merge_sets(args.merge, args.out)
        print(f"merged {len(args.merge)} sets: {info['stored']} scenes ({len(info['rejected_under_table'])} rejected) "
              f"-> {args.out}")
        return

    import warp as wp
    from wrinkle_jax._src.cloth.state import save_states

    cfg_kw = {}
    if args.particles:
        cfg_kw["particles"] = args.particles
    for key in ("max_frames", "substeps", "iterations"):
        if getattr(args, key) is not None:
            cfg_kw[key] = getattr(args, key)
    if args.config:
        cfg_kw.update({k: (tuple(v) if isinstance(v, list) else v) for k, v in json.loads(args.config).items()})
    seeds, cfg_kw = _seeds(ap, args, cfg_kw)
    batches = [seeds[i:i + args.batch] for i in range(0, len(seeds), args.batch)]
    t0 = time.perf_counter()
    kept, stats, rejected = [], [], []
    summary = summary_path(args.out)

    def take(states):
        for s in states:
            st = scene_stats(s)
            if st["z_min"] < 0.0:
                rejected.append(st)
            else:
                kept.append(s)
                stats.append(st)
        kept.sort(key=lambda s: s.seed)  # batches may finish out of order with several workers
        stats.sort(key=lambda s: s["seed"])
        save_states(kept, args.out)
        info = {"command": " ".join(sys.argv), "machine": platform.node(), "device": str(wp.get_device(args.device)),
                "wall_s": round(time.perf_counter() - t0, 1), "requested": args.count, "stored": len(kept),
                "rejected_under_table": rejected, "summary": summarise(stats), "scenes": stats}
        if wp.get_device(args.device).is_cuda:
            info["gpu"] = wp.get_device(args.device).name
        write_json(summary, info, indent=1)
        bar.update(1)
        print(f"[{time.perf_counter() - t0:.0f} s] stored {len(kept)} scenes ({len(rejected)} rejected) -> "
              f"{args.out} ({os.path.getsize(args.out) / 1e6:.2f} MB)", flush=True)

    if args.resettle:
        fn, tasks = _settle_batch, [(args.resettle, b, args.batch, cfg_kw, args.device, args.verbose) for b in batches]
    else:
        fn, tasks = _run_batch, [(b, args.batch, cfg_kw, args.device, args.verbose) for b in batches]
    bar = Progress(len(tasks), "scenes", enabled=not args.no_progress, unit="batches")
    try:
        for _, states in run_tasks(fn, tasks, workers=args.workers, budget_s=args.budget_s,
                                   log=lambda s: print(s, flush=True)):
            take(states)
    finally:
        bar.close()
    print(json.dumps(summarise(stats), indent=1))


def _cli():
    """main() for the command line: a bad input or a failed write is one line and exit status 1."""
    try:
        main()
    except (OutputError, FileNotFoundError, ValueError) as e:
        print(f"make_scenes.py: error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(_cli())
