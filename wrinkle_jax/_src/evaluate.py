"""Grasp-strategy evaluation over a scene set, on top of the sweep runner.

Every strategy `select_grasp` offers (read from `STRATEGIES` at run time, so later strategies such as
"learned" join by themselves) plus the paper's variants of its measure (1-D vs 2-D histograms, hard vs
soft votes, windows 15 / 33 / 65 given for 480 x 640 and scaled to the frames) -> per strategy: the
grasp success rate with a 95 % Wilson interval, the distance from the chosen point to the nearest
graspable one (median and mean, pixels and metres), and the time per scene. `python -m
wrinkle_jax.evaluate` runs it, writes the tidy table (CSV, resumable, with the sweep's sidecar JSON),
a JSON summary (`-summary.json`), a Markdown table, a figure, and the paper's five cases with each
strategy's choice drawn (its figure 4), into `./wrinkle-jax-results/` under the current directory unless
`--out` names another folder.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from .atomic import OutputError, check_output_dir, save_figure, write_json, write_text
from .sweep import RESULTS_DIR, add_scene_arguments, resolve_backend_and_scenes, run_sweep, scale_window, window_label
from .sweep_scenes import SAMPLE_GRASPABLE, _feature_points, cloth_scene_items, sample_scene_items
from .sweep_table import machine_info, setting_id, setting_label

# The paper's variants of its measure (section 2 and figures 2-3): label -> options of "wrinkledness".
# Windows are the paper's pixels at 480 x 640.
PAPER_VARIANTS = (
    ("2D hard w33", dict(joint=True, voting="hard", window=33)),
    ("2D soft w33", dict(joint=True, voting="soft", window=33)),
    ("1D hard w33", dict(joint=False, voting="hard", window=33)),
    ("1D soft w33", dict(joint=False, voting="soft", window=33)),
    ("2D hard w15", dict(joint=True, voting="hard", window=15)),
    ("2D hard w65", dict(joint=True, voting="hard", window=65)),
)


def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion (95 % for the default z).

    >>> [round(x, 4) for x in wilson_interval(8, 10)]
    [0.4902, 0.9433]
    """
    if n <= 0:
        return (float("nan"), float("nan"))
    if not 0 <= successes <= n:
        raise ValueError(f"successes must be in [0, n], got {successes} of {n}.")
    from scipy.stats import binomtest, norm

    ci = binomtest(int(successes), int(n)).proportion_ci(confidence_level=float(2 * norm.cdf(z) - 1),
                                                         method="wilson")
    return float(ci.low), float(ci.high)


def average_precision(scores, labels) -> float:
    """Average precision of a score map against boolean labels (the area under the precision-recall
    step curve, thresholds at the distinct scores, ties ranked together): sum over thresholds t, from
    the highest, of (recall(t) - recall(t_prev)) * precision(t). NaN where there is no positive label;
    scores that are NaN rank last. A ranking measure of the whole map, where the success of its peak
    only asks about one pixel.

    >>> round(average_precision([0.9, 0.8, 0.7, 0.6], [True, False, True, False]), 4)  # (1 + 2/3) / 2
    0.8333
    >>> average_precision([1.0, 1.0], [True, False])   # a tie: both ranked at once, precision 1/2
    0.5
    """
    s = np.asarray(scores, np.float64).ravel()
    y = np.asarray(labels, bool).ravel()
    if s.shape != y.shape:
        raise ValueError(f"average_precision needs scores and labels of one size, got {s.size} and {y.size}.")
    n_pos = int(y.sum())
    if n_pos == 0:
        return float("nan")
    s = np.where(np.isnan(s), -np.inf, s)
    order = np.argsort(-s, kind="stable")
    s, y = s[order], y[order]
    last = np.r_[np.nonzero(s[1:] != s[:-1])[0], s.size - 1]  # the last index of each run of equal scores
    tp = np.cumsum(y)[last]
    precision = tp / (last + 1)
    recall_step = np.diff(np.r_[0, tp]) / n_pos
    return float(np.sum(recall_step * precision))


class Unavailable(Exception):
    """A strategy that cannot run in this install (e.g. a learned scorer whose weights are not trained)."""


# Extras that install the optional packages a strategy may need.
_EXTRAS = {"warp": "warp", "flax": "nn", "optax": "nn"}


def _missing(e: ImportError) -> str:
    """An ImportError as one line naming the extra that installs the missing package."""
    top = (e.name or "").split(".")[0]
    if "pip install" in str(e):  # already names its extra (optional.require)
        return str(e)
    if top in _EXTRAS:
        return f"needs {top}, which is not installed: pip install 'wrinkle-jax[{_EXTRAS[top]}]'"
    return f"{type(e).__name__}: {e}"


def _probe_backend(strategy, backend, item):
    """The backend a strategy runs on: `backend` if it offers it, else "jax", else "numpy".

    Raises:
      Unavailable: the strategy fails for another reason than the backend or the scene (missing
        weights, a missing optional package).
    """
    from .grasp import select_grasp

    for be in dict.fromkeys((backend, "jax", "numpy")):
        try:
            select_grasp(item.depth, rgb=item.rgb, intrinsics=item.intrinsics, strategy=strategy, backend=be,
                         window=min(9, min(np.shape(item.depth)) // 2 * 2 - 1))
            return be
        except NotImplementedError:
            continue
        except ValueError as e:
            if "backend" in str(e):
                continue
            return be  # a scene-level failure: the backend itself is fine
        except ImportError as e:
            raise Unavailable(_missing(e)) from e
        except (FileNotFoundError, OSError) as e:
            raise Unavailable(f"{type(e).__name__}: {e}") from e
    return "numpy"


def strategy_settings(shape=(240, 320), *, backend="warp", probe_item=None, strategies=None,
                      skipped: dict | None = None) -> list[dict]:
    """The evaluation's settings: every strategy of STRATEGIES (window 33 at 480 x 640 scaled to `shape`),
    with "wrinkledness" replaced by the paper's six variants (PAPER_VARIANTS).

    Args:
      shape: the frames' (H, W); windows scale with the width.
      backend: the preferred backend; a strategy that does not offer it (found by running it once on
        `probe_item`) falls back to "jax", then "numpy". Without probe_item: taken as given.
      strategies: None = wrinkle_jax.STRATEGIES (at call time).
      skipped: a dict that receives {strategy: reason} for strategies the probe found unavailable in
        this install (e.g. learned scorers without trained weights); they are left out.
    """
    from .grasp import STRATEGIES
    from .strategies import MAPLESS

    strategies = STRATEGIES if strategies is None else tuple(strategies)
    w33 = scale_window(33, shape)
    out = []
    for s in strategies:
        if s == "wrinkledness":
            for label, opts in PAPER_VARIANTS:
                o = dict(opts, window=scale_window(opts["window"], shape))
                label = label.replace(f"w{opts['window']}", window_label(opts["window"], shape))
                out.append(dict(label=f"wrinkledness {label}", strategy="wrinkledness", backend=backend, **o))
            continue
        if s in MAPLESS:
            out.append(dict(label=s, strategy=s, backend="numpy"))
            continue
        try:
            be = backend if probe_item is None else _probe_backend(s, backend, probe_item)
        except Unavailable as e:
            if skipped is not None:
                skipped[s] = str(e)
            print(f"strategy {s!r} left out: {e}", file=sys.stderr)
            continue
        out.append(dict(label=s, strategy=s, backend=be, window=w33))
    return out


def summarize(rows) -> list[dict]:
    """Per setting (in first-seen order): n, successes, success rate and its 95 % Wilson interval,
    distances to the nearest graspable point (median / mean over scenes with a graspable point; pixels
    and metres), time per scene (wall and CPU; median, mean, seconds) and the number of scenes without
    a grasp."""
    groups: dict[str, list[dict]] = {}
    for r in rows:
        groups.setdefault(r["setting_id"], []).append(r)
    out = []
    for sid, rs in groups.items():
        n = len(rs)
        k = sum(bool(r["success"]) for r in rs)
        lo, hi = wilson_interval(k, n)
        dpx = np.array([r["distance_px"] for r in rs], float)
        dm = np.array([r["distance_m"] for r in rs], float)
        t = np.array([r["time_s"] for r in rs], float)
        c = np.array([np.nan if r.get("cpu_s") is None else r["cpu_s"] for r in rs], float)
        fin = np.isfinite(dm)
        out.append(dict(
            setting_id=sid, label=rs[0]["label"], strategy=rs[0].get("strategy"), backend=rs[0].get("backend"),
            window=rs[0].get("window"), n=n, successes=k, success_rate=k / n, ci_low=lo, ci_high=hi,
            distance_px_median=float(np.median(dpx[fin])) if fin.any() else float("nan"),
            distance_m_median=float(np.median(dm[fin])) if fin.any() else float("nan"),
            distance_m_mean=float(np.mean(dm[fin])) if fin.any() else float("nan"),
            time_s_median=float(np.median(t)), time_s_mean=float(np.mean(t)),
            cpu_s_median=float(np.median(c)), cpu_s_mean=float(np.mean(c)),
            no_grasp=sum(1 for r in rs if r.get("error")),
        ))
    return out


def markdown_table(summary) -> str:
    """The summary as a Markdown table (success %, 95 % CI, distances, time per scene)."""
    lines = ["| strategy | backend | window | success | 95 % CI | distance to graspable, median (mm) | "
             "mean (mm) | time per scene, wall (s) | CPU (s) |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for s in summary:
        lines.append(
            f"| {s['label']} | {s['backend']} | {s['window'] if s['window'] is not None else '-'} | "
            f"{s['successes']}/{s['n']} = {100 * s['success_rate']:.1f} % | "
            f"{100 * s['ci_low']:.1f} - {100 * s['ci_high']:.1f} % | {1000 * s['distance_m_median']:.1f} | "
            f"{1000 * s['distance_m_mean']:.1f} | {s['time_s_median']:.3f} | "
            f"{s.get('cpu_s_median', float('nan')):.3f} |")
    return "\n".join(lines)


def _saved(fig, path, **savefig_kw):
    """The figure itself, or None once it is written to `path` (and closed)."""
    if path is None:
        return fig
    import matplotlib.pyplot as plt

    try:
        save_figure(fig, path, dpi=110, **savefig_kw)
    finally:
        plt.close(fig)
    return None


def plot_summary(summary, path=None, *, title=None):
    """Success rate with its 95 % interval per strategy, and success against time per scene."""
    import matplotlib

    if path is not None:
        matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    order = sorted(range(len(summary)), key=lambda i: summary[i]["success_rate"])
    fig, (a, b) = plt.subplots(1, 2, figsize=(13, 0.35 * len(summary) + 2.2), constrained_layout=True,
                               gridspec_kw=dict(width_ratios=(1.3, 1)))
    y = np.arange(len(order))
    rate = np.array([summary[i]["success_rate"] for i in order])
    lo = np.array([summary[i]["ci_low"] for i in order])
    hi = np.array([summary[i]["ci_high"] for i in order])
    a.barh(y, 100 * rate, color="tab:blue", alpha=0.75)
    a.errorbar(100 * rate, y, xerr=[100 * np.maximum(rate - lo, 0), 100 * np.maximum(hi - rate, 0)], fmt="none",
               ecolor="k", capsize=3)
    a.set_yticks(y, [summary[i]["label"] for i in order])
    a.set_xlabel("grasp success (%), 95 % Wilson interval")
    a.set_xlim(0, 100)
    for i in order:
        s = summary[i]
        b.errorbar(s["time_s_median"], 100 * s["success_rate"],
                   yerr=[[100 * max(s["success_rate"] - s["ci_low"], 0)],
                         [100 * max(s["ci_high"] - s["success_rate"], 0)]],
                   fmt="o", capsize=2)
        b.annotate(s["label"], (s["time_s_median"], 100 * s["success_rate"]), fontsize=7, xytext=(4, 2),
                   textcoords="offset points")
    b.set_xscale("log")
    b.set_xlabel("time per scene (s, median)")
    b.set_ylabel("grasp success (%)")
    b.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    return _saved(fig, path)


def paper_case_items(shape=(240, 320)):
    """The paper's five cases as sweep items: `cloth.cases.paper_cases()` rendered and labelled when that
    module exists, else the procedural sample scenes built after the same five experiments.

    Returns:
      (items, source) with source "cloth.cases" or "sample_scene".
    """
    try:
        from .cloth import cases
    except ImportError:
        cases = None
    from .sweep import has_warp

    if cases is not None and hasattr(cases, "paper_cases") and has_warp():  # rendering them needs Warp
        states = cases.paper_cases()
        items = cloth_scene_items(list(states.values()), shape=shape)
        for it, name in zip(items, states):
            it.scene_id = name
        return items, "cloth.cases"
    names = ("center_wrinkle", "corner_wrinkle", "high_flat", "two_layers", "concave")
    return sample_scene_items(names, seeds=[0], shape=shape), "sample_scene"


_MARKERS = "o^sDv<>pP*hX"


def plot_cases(items, settings, path=None, *, results=None):
    """The paper's figure 4 for every strategy: each case's image with each strategy's grasp (filled
    marker: success, open: failure); the graspable pixels tinted where labels exist.

    Args:
      items: SceneItems (e.g. `paper_case_items()`); settings: the strategies' settings.
      results: optional rows of a sweep on these items (else computed here).
    Returns:
      (figure or None when saved, rows).
    """
    import matplotlib

    if path is not None:
        matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    rows = results if results is not None else run_sweep(items, settings, progress=False, warmup=False)
    by = {(r["scene_id"], r["setting_id"]): r for r in rows}
    n = len(items)
    fig, axes = plt.subplots(1, n, figsize=(4.0 * n, 4.6), constrained_layout=True, squeeze=False)
    cmap = plt.get_cmap("tab20")
    handles = {}
    for ax, it in zip(axes[0], items):
        ax.imshow(it.rgb)
        labels = it._get("labels") if hasattr(it, "_get") else None
        if labels is not None:
            g = np.zeros(labels.graspable.shape + (4,))
            g[labels.graspable] = (0.0, 1.0, 1.0, 0.35)
            ax.imshow(g)
        feats = it._get("features") if hasattr(it, "_get") else None
        if feats is not None and labels is None:  # sample scenes: the graspable feature points
            name = it.scene_id.rsplit("-", 1)[0]
            pts = _feature_points(feats, SAMPLE_GRASPABLE.get(name, ()))
            if len(pts):
                ax.plot(pts[:, 1], pts[:, 0], "x", color="cyan", ms=10, mew=2.5, linestyle="none", zorder=5)
        ok = 0
        for j, s in enumerate(settings):
            r = by.get((it.scene_id, setting_id(s)))
            if r is None or r["row"] is None:
                continue
            ok += bool(r["success"])
            colour = cmap(j % 20)
            h, = ax.plot(r["col"], r["row"], _MARKERS[j % len(_MARKERS)], ms=9, mec=colour, mew=1.8,
                         mfc=colour if r["success"] else "none", linestyle="none")
            handles.setdefault(setting_label(s), h)
        if it.mask is not None and np.any(it.mask):  # zoom onto the towel
            rr, cc = np.nonzero(it.mask)
            pad = max(4, int(0.06 * max(np.shape(it.mask))))
            ax.set_xlim(max(cc.min() - pad, 0) - 0.5, min(cc.max() + pad, it.mask.shape[1] - 1) + 0.5)
            ax.set_ylim(min(rr.max() + pad, it.mask.shape[0] - 1) + 0.5, max(rr.min() - pad, 0) - 0.5)
        ax.set_title(f"{it.scene_id}: {ok}/{len(settings)} succeed", fontsize=10)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.legend(list(handles.values()), list(handles), loc="lower center", ncol=min(6, len(handles)), fontsize=8,
               bbox_to_anchor=(0.5, -0.02))
    fig.get_layout_engine().set(rect=(0, 0.1, 1, 0.9))
    for it in items:
        it.release()
    return _saved(fig, path, bbox_inches="tight"), rows


def scene_items(source="default", *, shape=(240, 320), split=None, limit=None, seeds=None):
    """Scene items for the evaluation: a stored cloth scene set by name or a `.npz` path written by
    `save_states` (optionally one split), or "sample" (the procedural scenes, seeds 0..seeds-1)."""
    if source == "sample":
        items = sample_scene_items(seeds=range(4 if seeds is None else int(seeds)), shape=shape)
    else:
        from .cloth.sceneset import load_scenes, split_scene_set

        states = load_scenes(source)
        if split not in (None, "all"):
            states = split_scene_set(states)[split]
        items = cloth_scene_items(states, shape=shape)
    return items if limit is None else items[: int(limit)]


def evaluate(items, settings, *, out=None, progress=True, resume=True) -> tuple[list[dict], list[dict]]:
    """Run the settings over the items (run_sweep) and summarise: returns (rows, summary)."""
    rows = run_sweep(items, settings, out=out, progress=progress, resume=resume)
    return rows, summarize(rows)


def build_parser():
    p = argparse.ArgumentParser(
        prog="python -m wrinkle_jax.evaluate",
        description="Evaluate every grasp strategy of select_grasp over a scene set: success rate (95 % "
        "Wilson interval), distance to the nearest graspable point, time per scene; and the paper's "
        "five cases with each strategy's choice.")
    add_scene_arguments(p)
    p.add_argument("--split", default="all", choices=("all", "train", "val", "test"),
                   help="part of the stored set to evaluate on (default all)")
    p.add_argument("--backend", default=None, choices=("numpy", "jax", "warp"),
                   help="backend of the entropy maps (default warp, jax when Warp is not installed; strategies "
                   "without it fall back)")
    p.add_argument("--strategies", nargs="+", default=None, help="subset of STRATEGIES (default: all)")
    p.add_argument("--out", default=RESULTS_DIR,
                   help=f"folder for the table, summary, figures (default {RESULTS_DIR} under the current directory)")
    p.add_argument("--tag", default=None, help="file name stem (default evaluation-<scenes>-<H>x<W>)")
    p.add_argument("--no-cases", action="store_true", help="skip the five paper cases figure")
    p.add_argument("--no-resume", action="store_true", help="start the table afresh")
    p.add_argument("--no-progress", action="store_true", help="no progress line")
    p.add_argument("--progress", action="store_true",
                   help="a progress line on stderr even when it is not a terminal (default: only on one)")
    return p


def main(argv=None):
    p = build_parser()
    args = p.parse_args(argv)
    args.backend, args.scenes = resolve_backend_and_scenes(p, args.backend, args.scenes)
    try:
        out = Path(check_output_dir(args.out, "--out"))
    except OutputError as e:
        p.error(str(e))
    try:
        return _run(args, argv, out)
    except (OutputError, ValueError) as e:
        print(f"{p.prog}: error: {e}", file=sys.stderr)
        return 1


def _run(args, argv, out):
    shape, backend = tuple(args.shape), args.backend
    tag = args.tag or f"evaluation-{Path(args.scenes).stem}-{shape[0]}x{shape[1]}"
    t0 = time.perf_counter()
    items = scene_items(args.scenes, shape=shape, split=args.split, limit=args.limit, seeds=args.seeds)
    if not items:
        raise ValueError(f"--scenes {args.scenes} --split {args.split} holds no scenes.")
    skipped: dict = {}
    settings = strategy_settings(shape, backend=backend, probe_item=items[0], strategies=args.strategies,
                                 skipped=skipped)
    progress = False if args.no_progress else ("always" if args.progress else True)
    rows, summary = evaluate(items, settings, out=out / f"{tag}.csv", progress=progress,
                             resume=not args.no_resume)
    wall = time.perf_counter() - t0
    table = markdown_table(summary)
    plot_summary(summary, out / f"{tag}.png",
                 title=f"{len(items)} scenes ({args.scenes}, {args.split}), {shape[0]} x {shape[1]}, backend {backend}")
    record = {"scenes": args.scenes, "split": args.split, "n_scenes": len(items), "shape": list(shape),
              "backend": backend, "wall_s": wall, "summary": summary, "settings": settings, "unavailable": skipped,
              "machine": machine_info(),
              "command": " ".join(["python -m wrinkle_jax.evaluate"] + list(argv or sys.argv[1:]))}
    if not args.no_cases:
        citems, source = paper_case_items(shape)
        _, crow = plot_cases(citems, settings, out / f"{tag}-cases.png")
        record["cases"] = {"source": source, "rows": [
            {k: r[k] for k in ("scene_id", "label", "row", "col", "success", "distance_m")} for r in crow]}
    write_json(out / f"{tag}-summary.json", record, indent=1, default=str)
    write_text(out / f"{tag}.md", table + "\n")
    print(table)
    print(f"\n{len(items)} scenes x {len(settings)} strategies in {wall:.1f} s (rows: {out / (tag + '.csv')})")
    return 0


__all__ = ["PAPER_VARIANTS", "Unavailable", "evaluate", "main", "markdown_table", "paper_case_items", "plot_cases",
           "plot_summary", "scene_items", "strategy_settings", "summarize", "wilson_interval"]
