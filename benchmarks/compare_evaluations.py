"""Compare two evaluation tables of the same scenes, strategy by strategy (e.g. a set and its re-settled copy).

    python benchmarks/compare_evaluations.py wrinkle-jax-results/evaluation/evaluation-p48s8-240x320.csv \
        wrinkle-jax-results/evaluation/evaluation-p48s8_rested-240x320.csv --out benchmarks/results/evaluation_p48s8_vs_rested.json

Reads the row CSVs that `python -m wrinkle_jax.evaluate` writes (one row per scene and strategy) and pairs
them by strategy label and scene id: per strategy, over the scenes both tables scored, the successes in
A and in B, the scenes where only A or only B succeeded, the exact two-sided McNemar p-value of those
discordant pairs (a binomial test at 1/2), how many grasps are the same pixel, and the median and largest
move of the grasp in pixels. Rows with an error are left out of the pairing.
"""
from __future__ import annotations

import argparse
import math
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
from wrinkle_jax._src.atomic import write_json  # noqa: E402


def mcnemar_p(a_only: int, b_only: int) -> float:
    """Exact two-sided McNemar p-value: the binomial tail of the discordant pairs at 1/2 (1.0 when none)."""
    n, k = a_only + b_only, min(a_only, b_only)
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0 ** n
    return min(1.0, 2.0 * tail)


def _by_key(rows):
    return {(r["label"], r["scene_id"]): r for r in rows if not r.get("error")}


def compare(rows_a, rows_b) -> dict:
    ra, rb = _by_key(rows_a), _by_key(rows_b)
    keys = sorted(set(ra) & set(rb))
    if not keys:
        raise ValueError("the two tables share no (strategy, scene) row; compare evaluations of the same scenes.")
    labels = list(dict.fromkeys(r["label"] for r in rows_a if (r["label"], r["scene_id"]) in rb))
    out = {"scenes": len({k[1] for k in keys}), "strategies": []}
    for label in labels:
        ks = [k for k in keys if k[0] == label]
        sa = np.array([bool(ra[k]["success"]) for k in ks])
        sb = np.array([bool(rb[k]["success"]) for k in ks])
        move = np.array([math.hypot(ra[k]["row"] - rb[k]["row"], ra[k]["col"] - rb[k]["col"]) for k in ks])
        a_only, b_only = int(np.sum(sa & ~sb)), int(np.sum(sb & ~sa))
        out["strategies"].append({
            "label": label, "scenes": len(ks), "success_a": int(sa.sum()), "success_b": int(sb.sum()),
            "a_only": a_only, "b_only": b_only, "mcnemar_p": mcnemar_p(a_only, b_only),
            "same_pixel": int(np.sum(move == 0)), "move_px_median": float(np.median(move)),
            "move_px_max": float(move.max()),
            "a_only_scenes": [k[1] for k, x, y in zip(ks, sa, sb) if x and not y],
            "b_only_scenes": [k[1] for k, x, y in zip(ks, sa, sb) if y and not x]})
    return out


def markdown(res) -> str:
    lines = ["| strategy | scenes | success A | success B | only A | only B | McNemar p | same pixel | move median / max (px) |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for s in res["strategies"]:
        lines.append(f"| {s['label']} | {s['scenes']} | {s['success_a']} | {s['success_b']} | {s['a_only']} | "
                     f"{s['b_only']} | {s['mcnemar_p']:.2g} | {s['same_pixel']} | "
                     f"{s['move_px_median']:.1f} / {s['move_px_max']:.1f} |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("a", help="row CSV of evaluation A")
    ap.add_argument("b", help="row CSV of evaluation B")
    ap.add_argument("--out", default=None, help="write the comparison as JSON here")
    args = ap.parse_args(argv)
    from wrinkle_jax._src.sweep import read_results

    res = compare(read_results(args.a), read_results(args.b))
    res.update({"a": args.a, "b": args.b})
    print(f"{res['scenes']} scenes in both tables")
    print(markdown(res))
    if args.out:
        write_json(args.out, res, indent=1)
    return res


if __name__ == "__main__":
    main()
