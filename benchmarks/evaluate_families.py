"""The grasp benchmark's report per scene family (issue 35, item 3), written into docs/evaluation.md.

    # run the evaluation on stored sets (family = set name) and write the report
    python benchmarks/evaluate_families.py --sets default p48s8_rested --limit 20 --shape 120 160 \
        --backend warp --doc docs/evaluation.md
    # or from rows made elsewhere (physics verdicts included), or from evaluation CSVs
    python benchmarks/evaluate_families.py --rows rows.csv --doc docs/evaluation.md
    python benchmarks/evaluate_families.py --sweep-csv plateau=eval-plateau.csv piles=eval-piles.csv --doc ...

Rows (one per grasp): scene_id, family, strategy, success_label, success_physics (empty until the
physics judge has run), seconds; `wrinkle_jax._src.report` has the statistics (Wilson intervals,
McNemar's exact test against `--reference`, Cohen's kappa of label against physics). Writes
`<out>/families-rows.csv`, `<out>/families-report.json`, the figure (`--figure`, default
docs/evaluation_families.png) and the Markdown between the markers of `--doc` (or prints it).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from wrinkle_jax._src import report as rep  # noqa: E402


def _evaluate_set(name, args, out):
    """Sweep rows of the evaluation on stored set `name` (resumable CSV under out)."""
    from wrinkle_jax._src.evaluate import evaluate, scene_items, strategy_settings

    shape = tuple(args.shape)
    items = scene_items(name, shape=shape, limit=args.limit, split=args.split)
    if not items:
        raise ValueError(f"--sets {name} --split {args.split} holds no scenes.")
    settings = strategy_settings(shape, backend=args.backend, probe_item=items[0], strategies=args.strategies)
    rows, _ = evaluate(items, settings, out=out / f"families-{Path(name).stem}-{shape[0]}x{shape[1]}.csv",
                       progress=False)
    return rows


def _sweep_csv(spec):
    from wrinkle_jax._src.sweep_table import read_results

    family, sep, path = spec.partition("=")
    if not sep or not family or not path:
        raise ValueError(f"--sweep-csv takes FAMILY=PATH, got {spec!r}.")
    return rep.rows_from_sweep(read_results(path), family)


def collect_rows(args, out) -> list[dict]:
    rows = []
    for path in args.rows or ():
        rows += rep.read_rows(path)
    for spec in args.sweep_csv or ():
        rows += _sweep_csv(spec)
    for name in args.sets or ():
        rows += rep.rows_from_sweep(_evaluate_set(name, args, out), Path(name).stem)
    return rep.check_rows(rows)


def build_parser():
    p = argparse.ArgumentParser(prog="python benchmarks/evaluate_families.py", description=__doc__.split("\n")[0])
    src = p.add_argument_group("rows (any mix; at least one)")
    src.add_argument("--sets", nargs="+", help="stored scene sets to evaluate now; family = set name")
    src.add_argument("--rows", nargs="+", help="CSVs of report rows (scene_id, family, strategy, success_label, "
                     "success_physics, seconds)")
    src.add_argument("--sweep-csv", nargs="+", metavar="FAMILY=PATH",
                     help="row CSVs of python -m wrinkle_jax.evaluate, one family each")
    p.add_argument("--limit", type=int, default=None, help="--sets: the first N scenes of each")
    p.add_argument("--split", default="all", choices=("all", "train", "val", "test"))
    p.add_argument("--shape", type=int, nargs=2, default=(240, 320), metavar=("H", "W"))
    p.add_argument("--backend", default="warp", choices=("numpy", "jax", "warp"))
    p.add_argument("--strategies", nargs="+", default=None, help="subset of STRATEGIES (default: all)")
    p.add_argument("--reference", default="highest", help="the strategy paired differences are taken to")
    p.add_argument("--out", default="wrinkle-jax-results/families", help="folder for rows, JSON, evaluation CSVs")
    p.add_argument("--doc", default=None, help="Markdown file with the report markers to write into (else: print)")
    p.add_argument("--figure", default="docs/evaluation_families.png", help="the figure's path ('' for none)")
    return p


def main(argv=None):
    p = build_parser()
    args = p.parse_args(argv)
    if not (args.sets or args.rows or args.sweep_csv):
        p.error("give rows: --sets, --rows or --sweep-csv.")
    if args.limit is not None and args.limit < 1:
        p.error(f"--limit must be >= 1, got {args.limit}.")
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        rows = collect_rows(args, out)
        report = rep.family_report(rows, reference=args.reference)
        rep.write_rows(rows, out / "families-rows.csv")
        command = " ".join(["python benchmarks/evaluate_families.py"] + list(argv if argv is not None else sys.argv[1:]))
        figure_ref = None
        if args.figure:
            rep.plot_report(report, args.figure)
            if args.doc:
                figure_ref = os.path.relpath(os.path.abspath(args.figure), os.path.dirname(os.path.abspath(args.doc)))
        text = rep.markdown_report(report, figure=figure_ref, command=command)
        (out / "families-report.json").write_text(json.dumps(dict(report, command=command,
                                                                  wall_s=time.perf_counter() - t0), indent=1))
        if args.doc:
            rep.write_between_markers(args.doc, text)
            print(f"{len(rows)} rows, {len(report['families'])} families -> {args.doc}")
        else:
            print(text)
    except (ValueError, OSError) as e:
        print(f"{p.prog}: error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
