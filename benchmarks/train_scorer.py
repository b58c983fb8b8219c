"""Train the learned grasp scorer on the stored scene set, three variants, and store the weights.

    python benchmarks/train_scorer.py                                   # CPU, 120 x 160, minutes
    python benchmarks/train_scorer.py --device gpu --shape 480 640      # the GPU machine, full resolution

Variants (wrinkle_jax/_src/nn/train.py): "frozen" (the module's features at its default parameters,
precomputed once per scene and cached in a temporary directory), "nofeatures" (depth, validity and
mask only: the ablation), "learned" (starts from the frozen model and trains the module's
parameters with the scorer; features are recomputed every step). Split by scene (split_scene_set,
seed 0: 60 / 20 / 20 %). Writes wrinkle_jax/data/scorer_<variant>.npz (float32, compressed; the
"learned", "learned_frozen" and "learned_nofeatures" strategies of select_grasp load them) and a
JSON record in wrinkle-jax-results/ with timings, losses, model sizes and val / test success rates.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
sys.path.insert(0, HERE)
from _provenance import RESULTS  # noqa: E402
from wrinkle_jax._src.atomic import write_json  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", choices=("cpu", "gpu"), default="cpu")
    ap.add_argument("--shape", type=int, nargs=2, default=(120, 160), metavar=("H", "W"))
    ap.add_argument("--scenes", default="default", help="stored scene set name (load_scene_set)")
    ap.add_argument("--family", nargs="+", default=None, help="instead of --scenes: stored families (each "
                    "cloth_families_<F>_train split 80/20 into train and val by seed order, cloth_families_<F>_test "
                    "its test split; several families pooled, val and test also reported per family)")
    ap.add_argument("--limit", type=int, default=None, help="use only the first N scenes (quick runs)")
    ap.add_argument("--variants", nargs="+", default=["frozen", "nofeatures", "learned"])
    ap.add_argument("--epochs", type=int, default=40)
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--width", type=int, default=16)
    ap.add_argument("--learn-steps", type=int, default=60, help="optimisation steps of the 'learned' variant")
    ap.add_argument("--learn-lr", type=float, default=1e-3, help="the network's step in the 'learned' variant")
    ap.add_argument("--module-lr", type=float, default=3e-2, help="the module parameters' step ('learned')")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--baselines", nargs="*", default=["graspability", "wrinkledness"],
                    help="hand-designed strategies judged on the same val / test scenes, for comparison")
    ap.add_argument("--cache-dir", default=None, help="feature / render cache (default: a temp dir)")
    ap.add_argument("--out-dir", default=os.path.join(os.path.dirname(HERE), "wrinkle_jax", "data"))
    ap.add_argument("--results", default=None)
    ap.add_argument("--eval-only", action="store_true",
                    help="no training: load the stored weights of --variants from --out-dir and write their val / "
                    "test metrics (peak success, per-scene average precision, top-1%% precision) and the "
                    "baselines' to --results (default results/train_scorer-<device>-<H>x<W>-eval.json)")
    ap.add_argument("--eval-splits", nargs="+", default=["val", "test"], choices=("train", "val", "test", "all"),
                    help="--eval-only: the splits to evaluate ('all': every scene, for a set the weights never saw)")
    args = ap.parse_args(argv)
    if args.device == "cpu":
        os.environ.setdefault("JAX_PLATFORMS", "cpu")

    import jax

    from wrinkle_jax._src.cloth.sceneset import load_scene_set, split_scene_set
    from wrinkle_jax._src.nn import train as T
    from wrinkle_jax._src.nn.scorer import load_scorer, save_scorer

    if args.device == "gpu" and jax.devices()[0].platform != "gpu":
        raise SystemExit(f"--device gpu but JAX sees {jax.devices()}")
    if args.family:
        splits = family_splits(args.family, args.limit)
        states = splits["train"] + splits["val"] + splits["test"]
        args.scenes = "families:" + "+".join(args.family)
    else:
        states = load_scene_set(args.scenes)
        if args.limit:
            states = states[: args.limit]
        splits = split_scene_set(states, seed=0)
    shape = tuple(args.shape)
    command = "python benchmarks/train_scorer.py " + " ".join(argv if argv is not None else sys.argv[1:])
    record = dict(command=command, machine=platform.node(), processor=platform.processor(),
                  jax=jax.__version__, device=str(jax.devices()[0]), scenes=args.scenes,
                  n_scenes=len(states), started=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), runs={})
    stem = f"train_scorer-{args.device}-{shape[0]}x{shape[1]}" + (f"-{'-'.join(args.family)}" if args.family else "") + (
        ("-eval" if args.scenes == "default" else f"-eval-{os.path.basename(args.scenes)}") if args.eval_only else "")
    results = args.results or os.path.join(RESULTS, stem + ".json")
    os.makedirs(os.path.dirname(results) or ".", exist_ok=True)
    if args.eval_only:
        parts = dict(splits, all=states)
        data = {k: [T.prepare(st, shape, cache_dir=args.cache_dir) for st in parts[k]] for k in args.eval_splits}
        for variant in args.variants:
            model = load_scorer(os.path.join(args.out_dir, f"scorer_{variant}.npz"))
            if tuple(model.shape) != shape:
                raise SystemExit(f"scorer_{variant}.npz was trained at {tuple(model.shape)}, not --shape {shape}.")
            t0 = time.perf_counter()
            m = {k: T.evaluate(model, v) for k, v in data.items()}
            record["runs"][variant] = dict(weights_meta=json.loads(model.meta), metrics=m,
                                           eval_s=round(time.perf_counter() - t0, 1))
            print(variant, {k: {q: m[k][q] for q in ("success_rate", "mean_ap", "precision_top1pct")} for k in m},
                  flush=True)
        run_baselines(args, T, data, record, results)
        split = "test" if "test" in args.eval_splits else args.eval_splits[-1]
        record["paired_ap_split"] = split
        record["paired_ap"] = paired_ap(record, split)
        for row in record["paired_ap"]:
            print(split + " AP {a} - {b}: {mean_diff:+.4f} (95 % bootstrap {ci95[0]:+.4f} .. {ci95[1]:+.4f}), "
                  "{a} better on {wins} of {n} scenes".format(**row), flush=True)
        write_json(results, record, indent=1)
        print("wrote", results)
        return
    models = {}

    def baselines():  # on the val / test samples the scorers are judged on
        data = {k: [T.prepare(st, shape, cache_dir=args.cache_dir) for st in splits[k]] for k in ("val", "test")}
        run_baselines(args, T, data, record, results)

    for variant in args.variants:
        if variant == "learned" and "baselines" not in record:
            baselines()  # before the slow variant
        init = None
        kw = dict(epochs=args.epochs, lr=args.lr)
        if variant == "learned":
            init = models.get("frozen")
            if init is None:
                init, rep0 = T.train(splits, variant="frozen", shape=shape, epochs=args.epochs, batch=args.batch,
                                     lr=args.lr, width=args.width, seed=args.seed, cache_dir=args.cache_dir)
            kw = dict(learn_steps=args.learn_steps, lr=args.learn_lr, module_lr=args.module_lr)
        print(f"== {variant}", flush=True)
        model, rep = T.train(splits, variant=variant, shape=shape, batch=args.batch, width=args.width,
                             seed=args.seed, cache_dir=args.cache_dir, init=init,
                             log=lambda s: print("  " + s, flush=True), **kw)
        models[variant] = model
        path = os.path.join(args.out_dir, f"scorer_{variant}.npz")
        meta = dict(command=command, variant=variant, shape=list(shape), metrics=rep["metrics"],
                    device=rep["device"])
        model.meta = json.dumps(meta)
        os.makedirs(args.out_dir, exist_ok=True)
        save_scorer(model, path)
        rep["weights"] = os.path.relpath(path, os.path.dirname(HERE))
        rep["weights_bytes"] = os.path.getsize(path)
        record["runs"][variant] = rep
        print(json.dumps({k: rep[k] for k in ("variant", "n_params", "weights_bytes", "prepare_s", "features_s",
                                              "train_s", "loss_first", "loss_last")}), flush=True)
        print("  val", {k: rep["metrics"]["val"][k] for k in ("success_rate", "n")},
              "test", {k: rep["metrics"]["test"][k] for k in ("success_rate", "n")}, flush=True)
        os.makedirs(os.path.dirname(results), exist_ok=True)
        write_json(results, record, indent=1)
    if "baselines" not in record:
        baselines()
    if args.family:
        record["per_family"] = per_family(record, splits)
        for fam, r in record["per_family"].items():
            print(fam, {k: f"{v['test']['successes']}/{v['test']['n']}" for k, v in r.items()}, flush=True)
        write_json(results, record, indent=1)
    print("wrote", results)


def family_splits(families, limit=None):
    """{train, val, test} lists of ClothScenes of the stored `families`: each family's training split
    (cloth_families_<F>_train) cut 80/20 into train and val by seed order, its held-out split the test."""
    from wrinkle_jax._src.cloth.sceneset import load_family_set

    splits = {"train": [], "val": [], "test": []}
    for fam in families:
        train, test = load_family_set(f"{fam}_train"), load_family_set(f"{fam}_test")
        if limit:
            train, test = train[:limit], test[:limit]
        if len(train) < 2:
            raise SystemExit(f"--family {fam}: its training split holds {len(train)} scene(s); at least 2 are "
                             "needed (one for validation).")
        n_val = max(1, len(train) // 5)
        splits["train"] += train[:-n_val]
        splits["val"] += train[-n_val:]
        splits["test"] += test
    return splits


def per_family(record, splits):
    """{family: {variant or baseline:<name>: {split: dict(successes, n, success_rate)}}} for val and test,
    from the per-scene successes of the runs and baselines (in the split's scene order)."""
    models = {v: r["metrics"] for v, r in record["runs"].items()}
    models.update({f"baseline:{k}": b for k, b in record.get("baselines", {}).items()})
    out: dict = {}
    for split in ("val", "test"):
        fams = [sc.family or "scenes" for sc in splits[split]]
        for name, m in models.items():
            if split not in m:
                continue
            for fam in dict.fromkeys(fams):
                hits = [s for s, f in zip(m[split]["successes"], fams) if f == fam]
                out.setdefault(fam, {}).setdefault(name, {})[split] = dict(
                    successes=int(sum(hits)), n=len(hits), success_rate=float(sum(hits) / len(hits)))
    return out


def paired_ap(record, split="test", n_boot=4000, seed=0):
    """Per-scene AP differences on one split between every two models (variants and baselines) with a
    paired bootstrap 95 % interval of the mean difference (the same scenes under both)."""
    import numpy as np

    aps = {v: r["metrics"][split]["ap"] for v, r in record["runs"].items()}  # {scene_id: AP}
    aps.update({f"baseline:{k}": b[split]["ap"] for k, b in record.get("baselines", {}).items()})
    names, rows, rng = list(aps), [], np.random.default_rng(seed)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            ids = sorted(set(aps[a]) & set(aps[b]))
            if not ids:
                continue
            d = np.array([aps[a][k] - aps[b][k] for k in ids])
            boot = d[rng.integers(0, d.size, (n_boot, d.size))].mean(1)
            rows.append(dict(a=a, b=b, n=int(d.size), mean_diff=float(d.mean()),
                             ci95=[float(x) for x in np.percentile(boot, [2.5, 97.5])], wins=int((d > 0).sum())))
    return rows


def run_baselines(args, T, data, record, results):
    """The hand-designed --baselines on data = {split: [Sample]} (the scorers' own samples)."""
    record["baselines"] = {}
    if not args.baselines:
        return
    for name in args.baselines:
        r = {k: T.baseline(v, name) for k, v in data.items()}
        record["baselines"][name] = r
        print(f"baseline {name}: " + " ".join(f"{k} {r[k]['success_rate']:.3f} (mean AP {r[k]['mean_ap']:.3f})"
                                              for k in data), flush=True)
    write_json(results, record, indent=1)


if __name__ == "__main__":
    main()
