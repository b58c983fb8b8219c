"""Which chosen grasps the judge's hand can reach at all, per strategy: its planner alone, no physics.

    python benchmarks/evaluate_families.py --families-file plateau_train --cameras --figure '' --out ev
    python tools/reach_check.py wrinkle_jax/data/cloth_families_plateau_train.npz \
        ev/families-cloth_families_plateau_train+cameras-240x320.csv [--json reach.json]

The physics judge plans each grasp before it simulates it (`cloth/reach.py`): the rigid hand comes down
at the chosen point as given, or turned and tilted clear of an obstacle under the cloth ("replanned"),
or not at all ("unreachable", a failure without simulation). That plan takes a few milliseconds a grasp,
so it can judge a training split's every pick where the physics cannot (minutes a grasp on a CPU). Per
strategy of the sweep CSV (evaluate_families.py --cameras writes one per family file and frame size):
grasps, label successes, reach as given / replanned / unreachable, and label successes the hand can
reach. The scenes' cameras must be those of the sweep (--cameras, and --camera-shapes and --sensor if it
had them). The same scenes under each sensor:

    python benchmarks/evaluate_families.py --families-file plateau_train --cameras --sensor tof \
        --strategies graspability --figure '' --out ev_tof
    python tools/reach_check.py wrinkle_jax/data/cloth_families_plateau_train.npz --sensor tof \
        ev_tof/families-cloth_families_plateau_train+cameras+tof-240x320.csv
"""
from __future__ import annotations

import argparse
import collections
import csv
import json
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))


def reach_rows(families_file, sweep_csv, camera_shapes=False, sensor=None):
    """Per sweep row: scene_id, strategy, pixel, label success, reach (None: no grasp point)."""
    from wrinkle_jax._src import family_eval as fe
    from wrinkle_jax._src.cloth.gripper import plan_grasps
    from wrinkle_jax._src.cloth.scene import as_scene
    from wrinkle_jax._src.cloth.sceneset import load_family_set

    scenes = [as_scene(s) for s in load_family_set(families_file)]
    items = fe.family_items(scenes, shape=None if camera_shapes else (240, 320), cameras=True, held_out=None,
                            sensor=sensor)
    rows = [dict(r, row=float(r["row"]) if r["row"] else None, col=float(r["col"]) if r["col"] else None)
            for r in csv.DictReader(open(sweep_csv))]
    by_id = {fe._scene_id(s, i): s for i, s in enumerate(scenes)}
    targets = fe.grasp_targets(items, rows)
    out = []
    for r in rows:
        t = targets[(r["scene_id"], fe.strategy_name(r["label"]))]
        reach = None if t["point"] is None else plan_grasps([by_id[r["scene_id"]]], [t["point"]])[0]["reach"]
        out.append(dict(scene_id=r["scene_id"], strategy=fe.strategy_name(r["label"]), pixel=t["pixel"],
                        label=r["success"] == "true", reach=reach))
    return out


def summary(rows) -> list[dict]:
    by = collections.defaultdict(list)
    for r in rows:
        by[r["strategy"]].append(r)
    return [dict(strategy=s, grasps=len(rs), label=sum(r["label"] for r in rs),
                 **{k: sum(r["reach"] == k for r in rs) for k in ("as given", "replanned", "unreachable")},
                 label_and_reachable=sum(r["label"] and r["reach"] not in (None, "unreachable") for r in rs))
            for s, rs in by.items()]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("families_file")
    p.add_argument("sweep_csv")
    p.add_argument("--camera-shapes", action="store_true", help="the sweep ran with --camera-shapes")
    p.add_argument("--sensor", default=None, choices=("kinect_v1", "tof"), help="the sweep ran with --sensor")
    p.add_argument("--json", default=None, help="write the rows and the summary here")
    args = p.parse_args(argv)
    rows = reach_rows(args.families_file, args.sweep_csv, args.camera_shapes, args.sensor)
    table = summary(rows)
    print("| strategy | grasps | label | as given | replanned | unreachable | label and reachable |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for t in table:
        print(f"| {t['strategy']} | {t['grasps']} | {t['label']} | {t['as given']} | {t['replanned']} | "
              f"{t['unreachable']} | {t['label_and_reachable']} |")
    if args.json:
        from wrinkle_jax._src.atomic import write_json

        write_json(args.json, dict(families_file=args.families_file, sweep_csv=args.sweep_csv, summary=table,
                                   rows=rows), indent=1)


if __name__ == "__main__":
    main()
