"""Make a set of scenes of one family (wrinkle_jax/_src/cloth/families.py), simulated with newton.

    python benchmarks/make_families.py --family plateau --count 128 --batch 32 --device cuda:0 --out plateau.npz
    python benchmarks/make_families.py --family pile --count 4 --batch 2 --particles 24 --device cpu --out /tmp/pile.npz
    python benchmarks/make_families.py --family crumpled --split test --count 32 ...   # the held-out seeds

Seeds: the family's training range from its start (`--split train`, the default) or its held-out test
range (`--split test`), `--first` seeds in, `--count` of them. Each batch of `--batch` scenes (of the same
number of towels) is one newton model. The set is written after every batch (`scene.save_scenes`), with
a JSON summary beside it: per scene the family, seed, towels, obstacles, frames, whether it came to
rest, the highest point and the support height under it, the sim wall time per batch, and how many
scenes were rejected (a particle below the table or inside an obstacle, or one towel through another:
not stored).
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

from wrinkle_jax._src.atomic import write_json  # noqa: E402


def scene_row(sc) -> dict:
    """One scene's summary row."""
    v = sc.vertices.astype(np.float64)
    top = int(np.argmax(v[:, 2]))
    rec = sc.config["sim"]
    return {"scene_id": sc.scene_id, "seed": sc.seed, "family": sc.family, "towels": len(sc.towels),
            "obstacles": [o.to_dict() for o in sc.obstacles], "frames": rec["frames"], "at_rest": rec["at_rest"],
            "z_max": float(v[top, 2]), "support_under_top": float(sc.support_height(v[top, 0], v[top, 1])),
            "below_table": rec["below_table"], "inside_obstacle": rec["inside_obstacle"],
            "towel_crossings": rec.get("towel_crossings", 0)}


def rejected(row) -> bool:
    """A scene is not stored when particles fell through the table, sit inside an obstacle, or one towel
    passed through another (crossing triangles): the simulation failed there, not the grasp."""
    return bool(row["below_table"] or row["inside_obstacle"] or row["towel_crossings"])


def build_parser():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--family", required=True)
    ap.add_argument("--count", type=int, default=8)
    ap.add_argument("--first", type=int, default=0, help="seeds start this far into the split's range")
    ap.add_argument("--split", choices=("train", "test"), default="train")
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--particles", type=int, default=None, help="per side (the short side); default 48")
    ap.add_argument("--max-frames", type=int, default=None)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", required=True)
    ap.add_argument("--verbose", action="store_true", help="print the simulation's progress")
    return ap


def main(argv=None):
    args = build_parser().parse_args(argv)
    from wrinkle_jax._src.cloth.families import FAMILIES, family_config, simulate_scenes
    from wrinkle_jax._src.cloth.scene import save_scenes

    if args.family not in FAMILIES:
        raise SystemExit(f"unknown --family {args.family!r}; families: {sorted(FAMILIES)}")
    spec = FAMILIES[args.family]
    seeds = (spec.train_seeds if args.split == "train" else spec.test_seeds)[args.first:args.first + args.count]
    if len(seeds) != args.count or args.count < 1:
        raise SystemExit(f"--first {args.first} --count {args.count} leaves the {args.split} range of {len(seeds)} seeds")
    over = {"max_frames": args.max_frames} if args.max_frames else {}
    cfg = family_config(args.family, args.particles, **over)
    kept, rows, dropped, batches = [], [], [], []
    for i in range(0, len(seeds), args.batch):
        chunk = list(seeds[i:i + args.batch])
        t0 = time.perf_counter()
        scenes = simulate_scenes(args.family, chunk, cfg=cfg, batch=args.batch, device=args.device,
                                 verbose=args.verbose)
        wall = time.perf_counter() - t0
        batches.append({"seeds": [chunk[0], chunk[-1]], "scenes": len(chunk), "wall_s": round(wall, 2),
                        "s_per_scene": round(wall / len(chunk), 2)})
        for sc in scenes:
            row = scene_row(sc)
            (dropped if rejected(row) else rows).append(row)
            if not rejected(row):
                kept.append(sc)
        if kept:
            save_scenes(kept, args.out)
        info = {"command": " ".join(sys.argv), "family": spec.to_dict(), "config": cfg.to_dict(),
                "device": args.device, "host": platform.node(), "stored": len(kept), "rejected": dropped,
                "batches": batches, "scenes": rows,
                "s_per_scene": round(sum(b["wall_s"] for b in batches) / sum(b["scenes"] for b in batches), 2),
                "at_rest": sum(r["at_rest"] for r in rows)}
        write_json(os.path.splitext(args.out)[0] + "_summary.json", info, indent=1)
        print(f"{len(kept) + len(dropped)}/{len(seeds)} scenes, {len(dropped)} rejected, "
              f"{wall:.1f} s this batch", flush=True)
    return info


if __name__ == "__main__":
    main()
