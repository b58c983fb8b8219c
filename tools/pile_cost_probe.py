"""Per-frame cost of a pile scene in newton VBD against one towel of it alone (issue 35: piles were
20-50x slower per frame than the one-towel families).

    nice -n 10 python tools/pile_cost_probe.py --particles 16 --frames 12
    nice -n 10 python tools/pile_cost_probe.py --particles 16 --frames 12 --no-rebuild   # before the fix

Builds `sim.DropSimulator` for the first pile seed of the test split with `--towels` towels, one slot,
and times `--frames` frames (after one untimed frame that compiles and warms up): the pile slot and a
slot of the pile's first towel alone (same particles per towel). `--no-rebuild` skips the rebuild of
the self-contact BVH at the start poses that `DropSimulator` does for multi-towel slots (what it did
before), to measure its effect.
Also prints the number of vertex-triangle and edge-edge contact candidates newton found.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _time_frames(sim, poses, frames, rebuild):
    if not rebuild:
        sim.solver.rebuild_bvh = lambda state: None  # as before the fix: the tree of the flat towels, refitted
    sim._set(poses)
    sim._step()  # warm-up (kernel load), untimed
    t0 = time.perf_counter()
    for _ in range(frames):
        sim._step()
    per = (time.perf_counter() - t0) / frames
    info = sim.solver.trimesh_collision_info
    vt = int(np.asarray(info.vertex_colliding_triangles_count.numpy()).sum())
    ee = int(np.asarray(info.edge_colliding_edges_count.numpy()).sum())
    return per, vt, ee


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--particles", type=int, default=16)
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--towels", type=int, default=2, choices=(2, 3), help="the pile scene's towels")
    ap.add_argument("--no-rebuild", action="store_true")
    args = ap.parse_args(argv)
    from wrinkle_jax._src.cloth.families import FAMILIES, family_config, scene_poses
    from wrinkle_jax._src.cloth.sim import DropSimulator

    cfg = family_config("pile", args.particles)
    seed = next(s for s in FAMILIES["pile"].test_seeds if len(scene_poses("pile", s, cfg)[0]) == args.towels)
    poses = scene_poses("pile", seed, cfg)[0]
    spacing = 1.5 * max(cfg.extent) + 0.5
    for k, slot in ((1, poses[:1]), (args.towels, poses)):
        sim = DropSimulator(1, cfg, spacing=spacing, capture=False, towels_per_slot=k)
        per, vt, ee = _time_frames(sim, list(slot), args.frames, not args.no_rebuild)
        print(f"seed {seed} particles {args.particles} towels {k} BVH rebuilt {k > 1 and not args.no_rebuild}: "
              f"{per:.3f} s/frame, contacts vt {vt} ee {ee}", flush=True)


if __name__ == "__main__":
    main()
