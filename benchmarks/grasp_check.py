"""Physical check of the geometric grasp label: a kinematic three-finger gripper in newton at labelled points.

    python benchmarks/grasp_check.py --scenes 12 --per-scene 3 --workers 2 --device cpu

Scenes come from the stored set (`--set`, seeded choice); on each, points are drawn from the label grid
(`labels.mesh_labels`, the default `Hand`): about half among the graspable cells and the rest among the
other cloth cells, so both outcomes are tried. Each point gets one simulated grasp
(`wrinkle_jax/_src/cloth/gripper.py`: descend, close, lift 10 cm, hold); the simulated outcome (success:
>= 2 % of the towel rose more than 5 cm; with `--judge HAND` the physics judge's verdict,
`wrinkle_jax/_src/cloth/judge.py`) is compared with the label. Writes
wrinkle-jax-results/grasp_check_<set>.json and .md: every grasp, the confusion matrix, the agreement with a
95 % Wilson interval, and Cohen's kappa.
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
from _parallel import run_tasks  # noqa: E402
from _provenance import RESULTS  # noqa: E402
from wrinkle_jax._src.atomic import write_json, write_text  # noqa: E402


def choose_points(states, per_scene, rng):
    """[(scene index, (x, y), label record)] drawn from each towel's label grid."""
    from wrinkle_jax._src.cloth.labels import Hand, mesh_labels
    hand = Hand()
    picks = []
    for si, st in enumerate(states):
        g = mesh_labels(st, hand)
        cloth = g.layers > 0
        pos = np.argwhere(g.graspable)
        neg = np.argwhere(cloth & ~g.graspable)
        n_pos = min(len(pos), (per_scene + 1) // 2)
        chosen = [("graspable", pos[i]) for i in rng.choice(len(pos), n_pos, replace=False)] if n_pos else []
        n_neg = min(len(neg), per_scene - n_pos)
        chosen += [("not", neg[i]) for i in rng.choice(len(neg), n_neg, replace=False)]
        for _, (i, j) in chosen:
            x, y = g.x0 + j * g.res, g.y0 + i * g.res
            picks.append((si, (float(x), float(y)), {
                "graspable": bool(g.graspable[i, j]), "ridge_height": float(g.ridge_height[i, j]),
                "width": float(g.width[i, j]) if np.isfinite(g.width[i, j]) else None,
                "layers": int(g.layers[i, j]), "top": float(g.top[i, j]), "reachable": bool(g.reachable[i, j])}))
    return picks


def _run(args):
    states, points, device, hand = args
    if hand:  # the physics judge: one layer of one towel held through the hold and lifted clear
        from wrinkle_jax._src.cloth.judge import judge_grasps
        return judge_grasps(states, points, hand, device=device)
    from wrinkle_jax._src.cloth.gripper import Gripper, simulate_grasps
    return simulate_grasps(states, points, Gripper(), device=device)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--set", default="default", help="stored scene set name")
    ap.add_argument("--scenes-file", default=None, help="a save_states npz instead of a stored set")
    ap.add_argument("--first", type=int, default=None, help="draw scenes only from the first N of the set")
    ap.add_argument("--scenes", type=int, default=12)
    ap.add_argument("--per-scene", type=int, default=3)
    ap.add_argument("--batch", type=int, default=6, help="grasps per newton model")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--judge", default=None, choices=["three_finger", "parallel_jaw"],
                    help="judge by cloth/judge.py with this hand (default: the lifted-share rule of simulate_grasps)")
    ap.add_argument("--out", default=RESULTS)
    args = ap.parse_args(argv)

    from wrinkle_jax._src.cloth.gripper import Gripper
    from wrinkle_jax._src.cloth.sceneset import load_scene_set
    from wrinkle_jax._src.evaluate import wilson_interval
    from wrinkle_jax._src.report import cohen_kappa

    rng = np.random.default_rng(args.seed)
    if args.scenes_file:
        from wrinkle_jax._src.cloth.state import load_states
        all_states = load_states(args.scenes_file)
    else:
        all_states = load_scene_set(args.set)
    if args.first:
        all_states = all_states[:args.first]
    idx = sorted(rng.choice(len(all_states), min(args.scenes, len(all_states)), replace=False))
    states = [all_states[i] for i in idx]
    t0 = time.perf_counter()
    picks = choose_points(states, args.per_scene, rng)
    t_label = time.perf_counter() - t0
    jobs = [picks[i:i + args.batch] for i in range(0, len(picks), args.batch)]
    tasks = [([states[si] for si, _, _ in job], [p for _, p, _ in job], args.device, args.judge) for job in jobs]
    results = [None] * len(tasks)
    for i, r in run_tasks(_run, tasks, workers=args.workers):
        results[i] = r
    sims = [r for batch in results for r in batch]
    rows = []
    for (si, p, lab), sim in zip(picks, sims):
        rows.append({"scene_id": states[si].scene_id, "point": p, "label": lab, "sim": sim})
    lab = np.array([r["label"]["graspable"] for r in rows])
    phys = np.array([r["sim"]["success"] for r in rows])
    n = len(rows)
    tp, tn = int(np.sum(lab & phys)), int(np.sum(~lab & ~phys))
    fp, fn = int(np.sum(lab & ~phys)), int(np.sum(~lab & phys))
    agree = tp + tn
    kappa = cohen_kappa(lab, phys)
    summary = {
        "grasps": n, "scenes": len(states), "agreement": agree / n if n else float("nan"),
        "agreement_ci95": wilson_interval(agree, n), "cohen_kappa": kappa,
        "confusion": {"label_yes_sim_yes": tp, "label_yes_sim_no": fp, "label_no_sim_yes": fn,
                      "label_no_sim_no": tn},
        "sim_success_given_label_yes": tp / max(tp + fp, 1), "sim_success_given_label_no": fn / max(fn + tn, 1),
        "label_s": round(t_label, 1), "wall_s": round(time.perf_counter() - t0, 1),
    }
    info = {"command": " ".join(sys.argv), "machine": platform.node(), "device": args.device,
            "set": args.set, "gripper": Gripper().__dict__ if hasattr(Gripper(), "__dict__") else None,
            "grid_shape": list(states[0].grid_shape), "summary": summary, "grasps": rows}
    os.makedirs(args.out, exist_ok=True)
    stem = os.path.join(args.out, f"grasp_check_{args.set}" + (f"_judge_{args.judge}" if args.judge else ""))
    write_json(stem + ".json", info, indent=1)
    lo, hi = summary["agreement_ci95"]
    md = [f"# Geometric label vs simulated grasp ({args.set} set, {n} grasps on {len(states)} scenes)", "",
          f"Command: `{info['command']}` on {info['machine']} ({args.device}); towel grid "
          f"{states[0].grid_shape[0]}x{states[0].grid_shape[1]}.", "",
          "| | sim: lifted | sim: not lifted |", "|---|---|---|",
          f"| label: graspable | {tp} | {fp} |", f"| label: not graspable | {fn} | {tn} |", "",
          f"Agreement {agree}/{n} = {agree / n:.2f} (95 % Wilson {lo:.2f}-{hi:.2f}), Cohen's kappa {kappa:.2f}.",
          ""]
    write_text(stem + ".md", "\n".join(md))
    print("\n".join(md))


if __name__ == "__main__":
    main()
