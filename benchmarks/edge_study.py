"""Does the paper's measure fail at the cloth's edge, and does keeping away from the edge fix it?
(issue 35, item 4). Each strategy runs with several `margin`s (select_grasp keeps candidates that many
pixels inside the cloth mask: eroding the mask) on scene families, judged by the geometric label; per
(strategy, margin) the success with its 95 % interval and where the chosen pixels lie: the median
distance to the cloth's outline (true mask) and the share within 3 pixels of it.

    python benchmarks/edge_study.py --families-file plateau-test.npz pile-test.npz --margins 3 8 16 32
    python benchmarks/edge_study.py --sets default --limit 20 --shape 120 160

Writes `<out>/edge-rows.csv` (one row per grasp) and `<out>/edge-study.json`, and prints the table.
"""
from __future__ import annotations

import argparse
import os
import sys
from collections import defaultdict

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from wrinkle_jax._src.atomic import write_json, write_text  # noqa: E402

# the paper's measure at its parameters (2D hard votes, window 33 at 480 x 640) and the default strategy
STRATEGIES = {"wrinkledness": dict(strategy="wrinkledness", joint=True, voting="hard"),
              "graspability": dict(strategy="graspability")}


def items_of(args):
    from wrinkle_jax._src.family_eval import family_items

    if args.families_file:
        from wrinkle_jax._src.cloth.scene import load_scenes

        scenes = [s for f in args.families_file for s in load_scenes(f)[:args.limit]]
        cams = True if args.cameras else None
        return (family_items(scenes, shape=tuple(args.shape), cameras=cams),
                {s.scene_id: s.family for s in scenes})
    from wrinkle_jax._src.cloth.sceneset import load_scene_set

    sets = {name: load_scene_set(name)[:args.limit] for name in args.sets}
    scenes = [s for states in sets.values() for s in states]
    fam = {s.scene_id: name for name, states in sets.items() for s in states}
    return family_items(scenes, shape=tuple(args.shape)), fam


def settings_of(args):
    from wrinkle_jax._src.sweep import scale_window

    w = scale_window(33, tuple(args.shape))
    return [dict(label=f"{name} m{m}", backend=args.backend, window=w, margin=int(m), **kw)
            for name, kw in STRATEGIES.items() if name in args.strategies for m in args.margins]


def edge_distance(item, row, col):
    """Pixels from (row, col) to the nearest pixel outside the true cloth mask."""
    from scipy.ndimage import distance_transform_edt

    mask = item.surfaces[item.scene_id]["cloth_mask"]
    key = ("edt", item.scene_id)
    if key not in item.surfaces:
        item.surfaces[key] = distance_transform_edt(np.pad(mask, 1))[1:-1, 1:-1]
    return float(item.surfaces[key][row, col])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--families-file", nargs="+", metavar="PATH")
    src.add_argument("--sets", nargs="+", help="stored scene sets (family = set name)")
    ap.add_argument("--limit", type=int, default=None, help="the first N scenes of each file or set")
    ap.add_argument("--margins", type=int, nargs="+", default=[3, 8, 16, 32])
    ap.add_argument("--strategies", nargs="+", default=list(STRATEGIES), choices=list(STRATEGIES))
    ap.add_argument("--shape", type=int, nargs=2, default=(240, 320), metavar=("H", "W"))
    ap.add_argument("--backend", default="warp", choices=("numpy", "jax", "warp"))
    ap.add_argument("--cameras", action="store_true", help="--families-file: each scene under its sampled camera "
                    "(held-out cameras for held-out scenes), as evaluate_families.py --cameras")
    ap.add_argument("--out", default="wrinkle-jax-results/edge")
    args = ap.parse_args(argv)
    if any(m < 0 for m in args.margins):
        raise SystemExit(f"--margins must be >= 0 pixels, got {args.margins}")

    from wrinkle_jax._src.evaluate import evaluate, wilson_interval

    items, family = items_of(args)
    by_id = {it.scene_id: it for it in items}
    sweep = evaluate(items, settings_of(args), out=os.path.join(args.out, "edge-sweep.csv"), progress=False)[0]
    rows, groups = [], defaultdict(list)
    for r in sweep:
        d = float("nan") if r["row"] is None else edge_distance(by_id[r["scene_id"]], int(r["row"]), int(r["col"]))
        rows.append(dict(scene_id=r["scene_id"], family=family[r["scene_id"]], setting=r["label"],
                         success=bool(r["success"]), edge_px=d))
        for fam in (family[r["scene_id"]], "all"):
            groups[(fam, r["label"])].append(rows[-1])
    table = []
    for (fam, label), g in sorted(groups.items()):
        k, n = sum(x["success"] for x in g), len(g)
        lo, hi = wilson_interval(k, n)
        d = np.array([x["edge_px"] for x in g])
        table.append(dict(family=fam, setting=label, n=n, success=k / n, ci=[lo, hi],
                          edge_median_px=float(np.nanmedian(d)) if np.isfinite(d).any() else None,
                          near_edge=float(np.mean(d <= 3)) if n else None))
    lines = ["| family | setting | success | 95 % CI | chosen pixel: median px to outline | within 3 px |",
             "|---|---|---:|---:|---:|---:|"]
    for t in table:
        em = "-" if t["edge_median_px"] is None else f"{t['edge_median_px']:.1f}"
        lines.append(f"| {t['family']} | {t['setting']} | {100 * t['success']:.1f} % ({t['n']}) | "
                     f"{100 * t['ci'][0]:.0f}-{100 * t['ci'][1]:.0f} % | {em} | {100 * t['near_edge']:.0f} % |")
    text = "\n".join(lines)
    os.makedirs(args.out, exist_ok=True)
    write_text(os.path.join(args.out, "edge-rows.csv"),
               "scene_id,family,setting,success,edge_px\n" + "".join(
                   f"{r['scene_id']},{r['family']},{r['setting']},{int(r['success'])},{r['edge_px']:.2f}\n"
                   for r in rows))
    write_json(os.path.join(args.out, "edge-study.json"),
               {"command": " ".join(sys.argv), "shape": list(args.shape), "table": table}, indent=1)
    print(text)
    return table


if __name__ == "__main__":
    main()
