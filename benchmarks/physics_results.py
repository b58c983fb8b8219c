"""Curate the physics judge's runs of `evaluate_families.py --physics` into one results JSON.

    python benchmarks/physics_results.py RUN_DIR... [--stability RUN_DIR...] [--compare EARLIER.json] \
        --machine "..." --card "..." --commit fda3ff0 --out benchmarks/results/families-physics-gpu-h200.json
    python benchmarks/physics_results.py RUN_DIR... --machine ... --commit C --into RESULTS.json:NEW_KEY
    python benchmarks/physics_results.py --stability RUN_DIR... --machine "..." --card "..." --commit C \
        --into benchmarks/results/families-physics-gpu-h200.json:with_support_floor/stability_rest
    python benchmarks/physics_results.py --pool-stability stability stability_rest --machine ... --commit C \
        --into benchmarks/results/families-physics-gpu-h200.json:with_support_floor/stability_all --replace

Each RUN_DIR is an `--out` folder of one run (one family or several): its `families-rows.csv`,
`families-report.json` and `families-grasps.json`. The rows of every run are pooled into one report
(`wrinkle_jax._src.report.family_report`: per family and over all, each strategy's success with its 95 %
Wilson interval, the paired difference to `highest` with McNemar's exact p, its median seconds a scene in
the sweep, kappa of the label against physics), with each run's physics time. `--stability` adds the
pooled table of `--stability` runs, and checks their nominal verdicts against the pooled runs' on the
same (scene, pixel). `--compare` pairs the grasps of an earlier file of this kind (its `grasps`) with
these by (family, scene, strategy): how many chose the same pixel and, on those, how many verdicts agree
(the physics on two machines, or two commits). `--into PATH:NAME` writes the result as a new entry NAME
(or KEY/NAME, inside KEY) of an existing results file instead of a whole file, the rest unchanged; with
`--stability` runs alone it writes their entry under KEY, a plain runs' entry (a later batch of scenes);
`--pool-stability NAME... --into PATH:KEY/NAME` pools stability entries under KEY into one table.
`--replace` lets `--into` replace a stored entry (a key grown to more scenes).
"""
from __future__ import annotations

import argparse
import json
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
from wrinkle_jax._src import report  # noqa: E402
from wrinkle_jax._src.atomic import write_json  # noqa: E402
from wrinkle_jax._src.family_eval import stability_summary  # noqa: E402

RUN_FILES = ("families-rows.csv", "families-report.json", "families-grasps.json")


def _round(x):
    """Floats to 6 significant digits (enough that the tables round as from the run), NaN as null, recursively."""
    if isinstance(x, float):
        return None if x != x else float(f"{x:.6g}")
    if isinstance(x, dict):
        return {k: _round(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_round(v) for v in x]
    return x


def load_run(folder) -> dict:
    missing = [f for f in RUN_FILES if not os.path.isfile(os.path.join(folder, f))]
    if missing:
        raise ValueError(f"{folder} is not an evaluate_families.py --physics --out folder: it lacks {missing}.")
    with open(os.path.join(folder, "families-report.json")) as f:
        rep = json.load(f)
    if "physics" not in rep:
        raise ValueError(f"{folder}/families-report.json has no physics section; was the run made with --physics?")
    with open(os.path.join(folder, "families-grasps.json")) as f:
        grasps = json.load(f)
    return dict(rows=report.read_rows(os.path.join(folder, "families-rows.csv")), report=rep, grasps=grasps)


def compact_grasp(g) -> dict:
    """One grasp as the results file keeps it (the keys of the earlier CPU file, plus what pile needs)."""
    keys = ("reason", "reach", "towels_lifted", "layers_pinched", "in_hand_at_lift", "in_hand_at_hold_end",
            "off_table_share", "top", "tip_grip")
    out = dict(family=g["family"], scene_id=g["scene_id"], strategy=g["strategy"], pixel=g["pixel"],
               label=g["success_label"], physics=g["success_physics"], **{k: g.get(k) for k in keys},
               seconds=g.get("physics_seconds"))
    if "agreement" in g:
        out["agreement"] = g["agreement"]
    return out


def compare_grasps(earlier, later) -> dict:
    """Pair two lists of compact grasps by (family, scene, strategy); on the pairs with the same pixel,
    count equal physics verdicts and equal labels, and list the pairs that differ."""
    by = {(g["family"], g["scene_id"], g["strategy"]): g for g in later}
    pairs = [(g, by[k]) for g in earlier if (k := (g["family"], g["scene_id"], g["strategy"])) in by]
    same = [(a, b) for a, b in pairs if list(a["pixel"]) == list(b["pixel"])]
    differ = [dict(family=a["family"], scene_id=a["scene_id"], strategy=a["strategy"], pixel=a["pixel"],
                   earlier=dict(physics=a["physics"], reason=a.get("reason"), in_hand_at_hold_end=a.get("in_hand_at_hold_end")),
                   later=dict(physics=b["physics"], reason=b.get("reason"), in_hand_at_hold_end=b.get("in_hand_at_hold_end")))
              for a, b in same if a["physics"] != b["physics"]]
    return dict(pairs=len(pairs), same_pixel=len(same), physics_agree=len(same) - len(differ),
                label_agree=sum(a["label"] == b["label"] for a, b in same),
                kappa=report.cohen_kappa([a["physics"] for a, _ in same], [b["physics"] for _, b in same]),
                unpaired_earlier=len(earlier) - len(pairs), physics_differ=differ)


def _physics_time(runs):
    """Grasps simulated and their seconds, summed over runs' physics reports."""
    phys = [r["report"]["physics"] for r in runs]
    return sum(p["simulated"] for p in phys), sum(p["physics_s"] for p in phys)


def _refuse_repeats(keys, message):
    """A (family, scene, strategy) in two runs would be counted twice: refuse it."""
    seen = set()
    for key in keys:
        if key in seen:
            raise ValueError(message.format("/".join(key)))
        seen.add(key)


def _per_family(rep, rep_default, runs, family):
    """The report's numbers of one family, in the earlier file's summary shape plus the report's; each
    strategy paired with `highest` (the report's reference) and with the default, `graspability`."""
    fam = rep["by_family"][family]
    vs_default = {s["strategy"]: s["paired"] for s in rep_default["by_family"][family]["strategies"]}
    runs = [r for r in runs if family == report.OVERALL or family in r["report"]["families"]]
    simulated, seconds = _physics_time(runs)
    k = fam["kappa"]
    return dict(scenes=fam["scenes"], judge=fam["judge"], grasps=k["n"],
                agree=round(k["agree"] * k["n"]) if k["n"] else 0, kappa=k["kappa"],
                per_strategy={s["strategy"]: dict(grasps=s["n"], physics=s["successes"], rate=s["rate"],
                                                  ci95=[s["ci_low"], s["ci_high"]], vs_highest=s["paired"],
                                                  vs_graspability=vs_default.get(s["strategy"]),
                                                  seconds_median=s.get("seconds_median"))
                              for s in fam["strategies"]},
                physics=dict(chosen=sum(r["report"]["physics"]["grasps"] for r in runs), simulated=simulated,
                             physics_s=seconds,
                             s_per_grasp=seconds / simulated if simulated else None))


def stability_key(stability, grasps, hand) -> dict:
    """The results entry of --stability runs (pooled; each (family, scene) in one run): their commands,
    the table (`stability_summary`, per kind of perturbation too), seconds a grasp with its ten
    perturbations (of the runs' own time; resumed verdicts keep the seconds of the run that made them),
    their nominal verdicts against `grasps` (compact grasps of the plain runs, same scene and pixel), and
    each grasp's nominal verdict, agreement and perturbed verdicts (name, success, reason)."""
    nominal = [compact_grasp(g) for run in stability for g in run["grasps"]]
    _refuse_repeats(((g["family"], g["scene_id"], g["strategy"]) for g in nominal),
                    "{} is in more than one --stability run: give each (family, scene) one folder.")
    if {run["report"]["physics"].get("hand") for run in stability} != {hand}:
        raise ValueError(f"the --stability runs must be judged by the runs' hand, {hand}.")
    raw = [g for run in stability for g in run["grasps"]]
    seconds = [g["physics_seconds"] for g in raw if g.get("physics_seconds") is not None]
    return dict(command=[run["report"]["command"] for run in stability], table=stability_summary(raw),
                s_per_grasp=sum(seconds) / len(seconds) if seconds else None,
                nominal_vs_runs=compare_grasps(nominal, grasps),
                grasps=[dict(family=g["family"], scene_id=g["scene_id"], strategy=g["strategy"],
                             physics=g["success_physics"], agreement=g.get("agreement"),
                             perturbed=[dict(name=p["name"], success=p["success"], reason=p.get("reason"))
                                        for p in g.get("perturbed") or ()]) for g in raw])


def build(runs, *, stability=None, earlier=None, **meta) -> dict:
    rows = [r for run in runs for r in run["rows"]]
    _refuse_repeats(((r["family"], r["scene_id"], r["strategy"]) for r in rows),
                    "{} is in more than one run: give each (family, scene) one run folder.")
    rep = report.family_report(rows)
    rep_default = report.family_report(rows, reference="graspability")
    grasps = [compact_grasp(g) for run in runs for g in run["grasps"]]
    label_by_key = {(r["family"], r["scene_id"], r["strategy"]): r["success_label"] for r in rows}
    for g in grasps:  # the grasps file and the rows are one run's: they must say the same
        if label_by_key.get((g["family"], g["scene_id"], g["strategy"])) != g["label"]:
            raise ValueError(f"grasp {g['family']}/{g['scene_id']}/{g['strategy']} has no matching row.")
    hands = {run["report"]["physics"].get("hand") for run in runs}
    if len(hands) != 1 or None in hands:  # a results file names the one hand of its verdicts (--resume-from)
        raise ValueError(f"the runs were judged by hands {sorted(map(str, hands))}: give runs of one hand.")
    out = dict(command=[run["report"]["command"] for run in runs], hand=hands.pop(), **meta,
               summary={f: _per_family(rep, rep_default, runs, f) for f in rep["families"]}, grasps={})
    for g in grasps:
        out["grasps"].setdefault(g["family"], []).append(g)
    if stability:  # one or more --stability runs (a family each, or several), pooled like the runs
        out["stability"] = stability_key(stability, grasps, out["hand"])
    if earlier is not None:
        old = [g for fam in earlier["grasps"].values() for g in fam]
        out["compare_with_earlier"] = dict(commit=earlier.get("commit"), machine=earlier.get("machine"),
                                           **compare_grasps(old, grasps))
    return _round(out)


def write_under(into, make_entry, replace=False):
    """Write make_entry(parent) as a new entry of an existing results file: into = PATH:KEY, KEY a name
    at the top level or a/b/name inside an object (the name must be free unless replace: a stored entry
    is replaced only when asked, as when a key grows to more scenes; git keeps the old one)."""
    path, _, key = into.rpartition(":")
    parts = key.split("/")
    if not path or not os.path.isfile(path) or not parts[-1]:
        raise SystemExit(f"--into {into!r}: give PATH:NAME (or PATH:KEY/NAME) of an existing results file, the "
                         f"new entry's name last.")
    with open(path) as f:
        whole = json.load(f)
    parent = whole
    for part in parts[:-1]:
        parent = parent.get(part) if isinstance(parent, dict) else None
        if not isinstance(parent, dict):
            raise SystemExit(f"--into {into!r}: {path} has no object under {part!r}.")
    if parts[-1] in parent and not replace:
        raise SystemExit(f"--into {into!r}: {'/'.join(parts[:-1]) or path} already has {parts[-1]!r}; choose a "
                         f"new name (or --replace it).")
    parent[parts[-1]] = make_entry(parent)
    write_json(path, whole, indent=1)
    return parent[parts[-1]]


def _print_stability(into, entry):
    print(into, *(f"{s['family']} {s['grasps']} {100 * s['agreement']:.0f} %" for s in entry["table"]), sep="\n  ")


def pool_stability(into, names, meta, replace=False):
    """The pooled stability entry of sibling stability entries: into = PATH:KEY/NAME, names the entries
    under KEY (each (family, scene) in one of them): `stability_summary` of all their grasps (per kind of
    perturbation only where every grasp kept its perturbed verdicts)."""
    def entry(parent):
        missing = [n for n in names if not isinstance(parent.get(n), dict) or "table" not in parent[n]
                   or not isinstance(parent[n].get("grasps"), list)]
        if missing:  # a plain runs' entry has grasps by family and no stability table: not one to pool
            raise SystemExit(f"--into {into!r}: no stability entries {missing} beside it.")
        grasps = [g for n in names for g in parent[n]["grasps"]]
        _refuse_repeats(((g["family"], g["scene_id"], g["strategy"]) for g in grasps),
                        "{} is in more than one of the pooled entries.")
        return _round(dict(pooled=list(names), grasps=len(grasps), table=stability_summary(grasps), **meta))

    _print_stability(into, write_under(into, entry, replace))


def merge_stability(into, stability, meta, replace=False):
    """The stability entry of `stability` runs alone under into = PATH:KEY/NAME, KEY the plain runs' entry
    (its grasps and hand: the nominal verdicts are checked against its grasps)."""
    def entry(parent):
        if not isinstance(parent.get("grasps"), dict) or "hand" not in parent:
            raise SystemExit(f"--into {into!r}: --stability runs alone go under a results entry (with grasps and "
                             f"hand), as KEY/NAME.")
        stored = [g for fam in parent["grasps"].values() for g in fam]
        return _round(dict(stability_key(stability, stored, parent["hand"]), **meta))

    _print_stability(into, write_under(into, entry, replace))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="*", help="evaluate_families.py --physics --out folders")
    ap.add_argument("--stability", nargs="+", default=None,
                    help="the --out folders of --stability runs (pooled: give each (family, scene) one folder)")
    ap.add_argument("--compare", default=None, help="an earlier results JSON of this kind")
    ap.add_argument("--machine", required=True)
    ap.add_argument("--card", default=None)
    ap.add_argument("--commit", required=True, help="the commit the runs ran at")
    ap.add_argument("--note", default=None)
    ap.add_argument("--out", default=None, help="the results JSON to write (whole)")
    ap.add_argument("--into", metavar="PATH:NAME", default=None,
                    help="write the result as a new entry NAME (or KEY/NAME) of the existing results file PATH, "
                         "the rest unchanged; --stability folders alone: their entry under KEY, a plain runs' "
                         "entry whose grasps their nominal verdicts are compared with "
                         "(PATH:with_support_floor/stability_rest)")
    ap.add_argument("--pool-stability", nargs="+", metavar="NAME", default=None,
                    help="with --into PATH:KEY/NAME alone: pool these stability entries under KEY into NAME "
                         "(e.g. --pool-stability stability stability_rest --into PATH:with_support_floor/stability_all)")
    ap.add_argument("--replace", action="store_true", help="let --into replace an entry of that name")
    args = ap.parse_args(argv)
    meta = dict(machine=args.machine, card=args.card, commit=args.commit, note=args.note)
    if args.into and args.out:
        ap.error("give --out (a whole file) or --into (an entry of an existing one), not both.")
    if args.pool_stability:
        if not args.into or args.runs or args.stability or args.compare:
            ap.error("--pool-stability takes --into PATH:KEY/NAME alone (no run folders, --stability or --compare).")
        return pool_stability(args.into, args.pool_stability, meta, args.replace)
    if args.into and not args.runs:
        if not args.stability or args.compare:
            ap.error("--into without run folders takes --stability folders alone (no --compare).")
        return merge_stability(args.into, [load_run(d) for d in args.stability], meta, args.replace)
    if not args.runs or not (args.out or args.into):
        ap.error("give the run folders and --out or --into (or --stability folders alone with --into).")
    earlier = None
    if args.compare:
        with open(args.compare) as f:
            earlier = json.load(f)
        if "grasps" not in earlier:
            raise SystemExit(f"{args.compare} has no `grasps`: not a physics results file.")
    out = build([load_run(d) for d in args.runs], stability=[load_run(d) for d in args.stability or ()],
                earlier=earlier, **meta)
    if args.into:
        write_under(args.into, lambda parent: out, args.replace)
    else:
        write_json(args.out, out, indent=1)
    for f, s in out["summary"].items():
        print(f, s["scenes"], {k: v["physics"] for k, v in s["per_strategy"].items()}, "kappa", s["kappa"])


if __name__ == "__main__":
    main()
