"""The physics judge (`wrinkle_jax/_src/cloth/judge.py`) on constructed scenes, with its stability.

    python benchmarks/judge_check.py --particles 24 --device cpu
    python benchmarks/judge_check.py --stage stability --scenes fold flat

Scenes (40 cm towels, `--particles` a side, 2.5 mm above the table where flat):
- fold: a towel folded back over itself at x = 5 cm round a 1 cm loop (a 2 cm fold); grasped on the loop.
- flat: a flat towel, grasped at its centre.
- two_layer: folded in half flat (a 3 mm loop at x = 0), grasped on the flap 8 cm from the hinge; also
  `two_layer_through`: the same with the fingertips allowed down to 1 mm above the table
  (`min_tip_height`), so the hand pinches through both layers.
- two_towels: the fold towel and its mirror image side by side, their loops 1 cm apart, grasped between
  them.
- pile: the fold towel with a second towel draped over its fold (on its flap, round the loop, down to
  the table), grasped on the fold (the hand takes both).
Stages: `nominal` (every scene, one model per hand), `stability` (the chosen scenes with their ten
perturbations each, one model). Writes wrinkle-jax-results/judge_check.json (and prints a summary):
verdicts, reasons, wall time per grasp.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
sys.path.insert(0, HERE)
from _provenance import RESULTS  # noqa: E402

from wrinkle_jax._src.atomic import write_json  # noqa: E402
from wrinkle_jax._src.cloth.cases import draped_state  # noqa: E402


def make_scenes(n: int, size: float = 0.4) -> dict:
    """name -> (ClothScene, grasp point, Gripper overrides); towels `size` on a side."""
    from wrinkle_jax._src.cloth.cases import folded_state
    from wrinkle_jax._src.cloth.scene import ClothScene
    from wrinkle_jax._src.cloth.state import ClothState, heightfield_state

    flat_h = lambda x, y: 0.0025 + 0 * x  # noqa: E731
    fold = folded_state(flat_h, fold_x=0.05, loop_radius=0.01, size=(size, size), grid_shape=(n, n), scene_id="fold")
    flat = heightfield_state(flat_h, size=(size, size), grid_shape=(n, n), scene_id="flat")
    half = folded_state(flat_h, fold_x=0.0, loop_radius=0.003, size=(size, size), grid_shape=(n, n),
                        scene_id="two_layer")
    mirror = fold.vertices * np.array([-1.0, 1.0, 1.0]) + np.array([0.13, 0.0, 0.0])
    mirror = mirror.reshape(n, n, 3)[:, ::-1].reshape(-1, 3)  # keep the grid's orientation (rows along +y)
    other = ClothState(mirror, (n, n), config=dict(fold.config), scene_id="fold_mirror")
    return {
        "fold": (ClothScene((fold,), scene_id="fold"), (0.055, 0.0), {}),
        "flat": (ClothScene((flat,), scene_id="flat"), (0.0, 0.0), {}),
        "two_layer": (ClothScene((half,), scene_id="two_layer"), (-0.08, 0.0), {}),
        "two_layer_through": (ClothScene((half,), scene_id="two_layer"), (-0.08, 0.0), {"min_tip_height": 0.001}),
        "two_towels": (ClothScene((fold, other), family="pile", scene_id="two_towels"), (0.065, 0.0), {}),
        "pile": (ClothScene((fold, draped_state(n, size, x0=0.1 - size / 2 + np.pi * 0.01)), family="pile",
                            scene_id="pile"), (0.055, 0.0), {}),
    }


def _slim(v: dict) -> dict:
    return {k: (round(x, 4) if isinstance(x, float) else x) for k, x in v.items() if k != "towels"} | {
        "towels": [{k: (round(x, 4) if isinstance(x, float) else x) for k, x in t.items()} for t in v.get("towels", [])]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--particles", type=int, default=24)
    ap.add_argument("--size", type=float, default=0.4, help="towel edge [m]")
    ap.add_argument("--quick", action="store_true", help="descend, close and lift in 0.15, 0.2, 0.3 s (the hold stays)")
    ap.add_argument("--substeps", type=int, default=4)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--stage", nargs="+", default=["nominal", "stability"], choices=["nominal", "stability"])
    ap.add_argument("--hands", nargs="+", default=["three_finger", "parallel_jaw"])
    ap.add_argument("--scenes", nargs="+", default=["fold", "flat"], help="scenes for the stability stage")
    ap.add_argument("--out", default=os.path.join(RESULTS, "judge_check.json"))
    args = ap.parse_args(argv)
    from wrinkle_jax._src.cloth.judge import JUDGE_GRIPPER, judge_grasps, stability

    scenes = make_scenes(args.particles, args.size)
    base = dataclasses.replace(JUDGE_GRIPPER, t_descend=0.15, t_close=0.2, t_lift=0.3) if args.quick else JUDGE_GRIPPER
    info = {"command": " ".join(sys.argv), "machine": platform.node(), "device": args.device,
            "particles": args.particles, "substeps": args.substeps,
            "size": args.size, "gripper": dataclasses.asdict(base), "nominal": {}, "stability": {}}

    def save():
        os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
        write_json(args.out, info, indent=1)

    for hand in args.hands if "nominal" in args.stage else []:
        groups = {}  # one model per gripper (the through-pinch has its own floor)
        for name, (sc, p, over) in scenes.items():
            groups.setdefault(tuple(sorted(over.items())), []).append(name)
        for over, names in groups.items():
            g = dataclasses.replace(base, **dict(over))
            t0 = time.perf_counter()
            out = judge_grasps([scenes[k][0] for k in names], [scenes[k][1] for k in names], hand, gripper=g,
                               device=args.device, substeps=args.substeps)
            wall = time.perf_counter() - t0
            for k, v in zip(names, out):
                info["nominal"].setdefault(hand, {})[k] = _slim(v) | {"model_grasps": len(names),
                                                                      "s_per_grasp": round(wall / len(names), 1)}
                print(hand, k, json.dumps(_slim(v)), flush=True)
            save()
    if "stability" in args.stage:
        for hand in args.hands[:1]:
            names = args.scenes
            t0 = time.perf_counter()
            st = stability([scenes[k][0] for k in names], [scenes[k][1] for k in names], hand, gripper=base,
                           device=args.device, substeps=args.substeps)
            wall = time.perf_counter() - t0
            st["points"] = [{"scene": k, "nominal": _slim(r["nominal"]), "perturbed": r["perturbed"],
                             "agreement": r["agreement"]} for k, r in zip(names, st["points"])]
            st["s_per_grasp"] = round(wall / st["grasps"], 1)
            info["stability"][hand] = st
            print(hand, "stability", json.dumps({k: v for k, v in st.items() if k != "points"}),
                  [(r["scene"], r["nominal"]["success"], r["agreement"]) for r in st["points"]], flush=True)
            save()


if __name__ == "__main__":
    main()
