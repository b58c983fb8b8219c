"""The grasp benchmark's report: per scene family and overall, every strategy's success
with a 95 % Wilson interval, its paired difference to a reference strategy ("highest") with McNemar's
exact test, the time per scene, and the geometric label's agreement with the physics verdict (Cohen's
kappa), as Markdown tables and one figure.

Input: per-grasp rows, dicts (or a CSV, `read_rows`) with

    scene_id, family, strategy, success_label, success_physics, seconds

`success_physics` may be missing (None, NaN or an empty CSV cell) until the physics judge has run; a
family is judged by physics when every one of its rows has a verdict, else by the geometric label (the
tables say which), and kappa is "not measured" where no row has both. `rows_from_sweep` turns the
evaluation's sweep rows (`evaluate.evaluate`) into these rows.

McNemar's exact test: of the scenes where the two strategies disagree (the discordant pairs, b where
only the strategy succeeds and c where only the reference does), b is Binomial(b + c, 1/2) when both
succeed equally often; the two-sided p-value is `scipy.stats.binomtest(b, b + c, 0.5).pvalue`. The
exact form is used because the discordant counts are small (often under 10), where the chi-square
approximation is poor; scipy is already a dependency and its binomtest is the exact binomial test
(statsmodels' `mcnemar(exact=True)` computes the same, and is not a dependency).
"""
from __future__ import annotations

import csv
import math
import re
from pathlib import Path

import numpy as np

from .evaluate import wilson_interval

FIELDS = ("scene_id", "family", "strategy", "success_label", "success_physics", "seconds")
OVERALL = "all"


# ---------------------------------------------------------------------------------------------- statistics


def _bools(x, name):
    a = np.asarray(x)
    if a.ndim != 1:
        raise ValueError(f"{name} must be a 1-D sequence of booleans, got shape {a.shape}.")
    if a.dtype != bool:
        if not np.all(np.isin(a, (0, 1))):
            raise ValueError(f"{name} must hold booleans (or 0 / 1), got values {sorted(set(a.tolist()))[:5]}.")
        a = a.astype(bool)
    return a


def mcnemar_exact(a, b) -> dict:
    """McNemar's exact test of paired successes a[i], b[i] (the same scenes, two strategies).

    Returns dict(n, both, a_only, b_only, neither, difference = (a_only - b_only) / n, p): p is the
    two-sided exact binomial p-value of a_only among the a_only + b_only discordant pairs (1 when there
    are none).

    >>> r = mcnemar_exact([1, 1, 1, 1, 1, 1, 0, 1], [0, 0, 0, 0, 0, 0, 1, 1])
    >>> r["a_only"], r["b_only"], round(r["p"], 4)    # 2 * (1 + 7) / 2**7
    (6, 1, 0.125)
    """
    a, b = _bools(a, "a"), _bools(b, "b")
    if a.shape != b.shape:
        raise ValueError(f"mcnemar_exact needs paired outcomes of one length, got {a.size} and {b.size}.")
    a_only, b_only = int(np.sum(a & ~b)), int(np.sum(~a & b))
    n = int(a.size)
    if a_only + b_only == 0:
        p = 1.0
    else:
        from scipy.stats import binomtest

        p = float(binomtest(a_only, a_only + b_only, 0.5, alternative="two-sided").pvalue)
    return dict(n=n, both=int(np.sum(a & b)), a_only=a_only, b_only=b_only, neither=int(np.sum(~a & ~b)),
                difference=(a_only - b_only) / n if n else float("nan"), p=p)


def cohen_kappa(a, b) -> float:
    """Cohen's kappa of two binary ratings of the same items: (p_o - p_e) / (1 - p_e), p_o the observed
    agreement, p_e the agreement expected from the two raters' marginal rates. NaN for no items, or when
    both raters give one constant rating (p_e = 1: kappa is undefined).

    >>> a = [1] * 20 + [1] * 5 + [0] * 10 + [0] * 15      # 20 yes-yes, 5 yes-no, 10 no-yes, 15 no-no
    >>> b = [1] * 20 + [0] * 5 + [1] * 10 + [0] * 15
    >>> round(cohen_kappa(a, b), 6)                        # p_o = 0.7, p_e = 0.5 * 0.6 + 0.5 * 0.4
    0.4
    """
    a, b = _bools(a, "a"), _bools(b, "b")
    if a.shape != b.shape:
        raise ValueError(f"cohen_kappa needs two ratings of the same items, got {a.size} and {b.size}.")
    n = a.size
    if n == 0:
        return float("nan")
    po = float(np.mean(a == b))
    pa, pb = float(a.mean()), float(b.mean())
    pe = pa * pb + (1 - pa) * (1 - pb)
    return float("nan") if pe >= 1.0 else (po - pe) / (1 - pe)


# ---------------------------------------------------------------------------------------------- rows


def _verdict(v):
    """A success cell as True / False / None (missing)."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return None
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)) and v in (0, 1):
        return bool(v)
    s = str(v).strip().lower()
    if s in ("", "nan", "none", "na"):
        return None
    if s in ("true", "1", "yes"):
        return True
    if s in ("false", "0", "no"):
        return False
    raise ValueError(f"a success value must be true / false / 1 / 0 or empty (not judged), got {v!r}.")


def check_rows(rows) -> list[dict]:
    """Rows with their types fixed (success_* -> bool or None, seconds -> float); ValueError naming the
    first bad row."""
    out = []
    for i, r in enumerate(rows):
        missing = [f for f in FIELDS if f not in r and f != "success_physics"]
        if missing:
            raise ValueError(f"row {i} lacks {missing}; a row needs {list(FIELDS)} (success_physics may be empty).")
        try:
            label = _verdict(r["success_label"])
            if label is None:
                raise ValueError("success_label is empty")
            seconds = float(r["seconds"])
            row = dict(scene_id=str(r["scene_id"]), family=str(r["family"]), strategy=str(r["strategy"]),
                       success_label=label, success_physics=_verdict(r.get("success_physics")), seconds=seconds)
        except ValueError as e:
            raise ValueError(f"row {i} ({r.get('family')}/{r.get('scene_id')}/{r.get('strategy')}): {e}") from None
        out.append(row)
    seen = set()
    for r in out:
        key = (r["family"], r["scene_id"], r["strategy"])
        if key in seen:
            raise ValueError(f"two rows for family {key[0]!r}, scene {key[1]!r}, strategy {key[2]!r}; one each.")
        seen.add(key)
    return out


def strategy_name(label: str) -> str:
    """A setting's label without the frame's window size: "wrinkledness 2D hard w9 (w33 at 480x640)" ->
    "wrinkledness 2D hard w33", so frames of every size in a family report under one name."""
    return re.sub(r"\bw\d+ \((w\d+) at 480x640\)", r"\1", str(label))


def rows_from_sweep(sweep_rows, family: str, physics: dict | None = None) -> list[dict]:
    """The evaluation's sweep rows (`evaluate.evaluate`, `sweep.read_results`) as report rows of `family`:
    strategy = `strategy_name` of the setting's label, success_label = the row's success, seconds = its
    time_s. `physics` maps (scene_id, strategy name) to the physics verdict, where one exists."""
    physics = physics or {}
    out = []
    for r in sweep_rows:
        name = strategy_name(r["label"])
        out.append(dict(scene_id=r["scene_id"], family=family, strategy=name, success_label=bool(r["success"]),
                        success_physics=physics.get((r["scene_id"], name)), seconds=float(r["time_s"])))
    return out


def read_rows(path) -> list[dict]:
    """Report rows from a CSV with the columns `FIELDS` (success_physics may be empty)."""
    with open(path, newline="") as f:
        return check_rows(list(csv.DictReader(f)))


def write_rows(rows, path) -> None:
    """Write report rows as CSV (success_physics empty where missing), atomically."""
    from .atomic import atomic_open

    with atomic_open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FIELDS)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r[k]) for k in FIELDS})


# ---------------------------------------------------------------------------------------------- report


def _judge_of(rows):
    return "physics" if rows and all(r["success_physics"] is not None for r in rows) else "label"


def _strategy_rows(rows, judge, reference):
    """Per strategy (first-seen order): success, interval, time, paired test against `reference`."""
    key = "success_physics" if judge == "physics" else "success_label"
    by: dict[str, dict] = {}
    for r in rows:
        by.setdefault(r["strategy"], {})[(r["family"], r["scene_id"])] = r
    ref = by.get(reference)
    out = []
    for s, rs in by.items():
        ok = np.array([v[key] for v in rs.values()], bool)
        t = np.array([v["seconds"] for v in rs.values()], float)
        lo, hi = wilson_interval(int(ok.sum()), int(ok.size))
        entry = dict(strategy=s, n=int(ok.size), successes=int(ok.sum()), rate=float(ok.mean()), ci_low=lo,
                     ci_high=hi, seconds_median=float(np.median(t)), seconds_mean=float(np.mean(t)), paired=None)
        if ref is not None and s != reference:
            common = [k for k in rs if k in ref]
            if common:
                entry["paired"] = mcnemar_exact([rs[k][key] for k in common], [ref[k][key] for k in common])
        out.append(entry)
    return out


def _kappa_of(rows):
    both = [r for r in rows if r["success_physics"] is not None]
    if not both:
        return dict(n=0, agree=None, kappa=None)
    lab = [r["success_label"] for r in both]
    phy = [r["success_physics"] for r in both]
    return dict(n=len(both), agree=float(np.mean(np.equal(lab, phy))), kappa=cohen_kappa(lab, phy),
                label_rate=float(np.mean(lab)), physics_rate=float(np.mean(phy)))


def family_report(rows, *, reference: str = "highest") -> dict:
    """The report's numbers: {"reference", "families": [name, ..., "all"], "by_family": {name: {"judge",
    "scenes", "strategies": [...], "kappa": {...}}}}. "all" pools every family (pairs by family and
    scene), judged by physics only when every row has a verdict."""
    rows = check_rows(rows)
    if not rows:
        raise ValueError("family_report needs at least one row.")
    fams = list(dict.fromkeys(r["family"] for r in rows))
    groups = {f: [r for r in rows if r["family"] == f] for f in fams}
    if len(fams) > 1:
        groups[OVERALL] = rows
    out = {}
    for f, rs in groups.items():
        judge = _judge_of(rs)
        out[f] = dict(judge=judge, scenes=len({(r["family"], r["scene_id"]) for r in rs}),
                      strategies=_strategy_rows(rs, judge, reference), kappa=_kappa_of(rs))
    return dict(reference=reference, families=list(groups), by_family=out)


def _pct(x):
    return f"{100 * x:.1f}"


def _p_text(p):
    return "-" if p is None else f"{p:.2g}"


def overview_table(report) -> str:
    """Success (%) of every strategy (rows) in every family (columns)."""
    fams = report["families"]
    by = report["by_family"]
    head = " | ".join(f"{f} ({by[f]['scenes']}, {by[f]['judge']})" for f in fams)
    lines = [f"| strategy | {head} |", "| --- |" + " --- |" * len(fams)]
    strategies = list(dict.fromkeys(s["strategy"] for f in fams for s in by[f]["strategies"]))
    for s in strategies:
        cells = []
        for f in fams:
            e = next((x for x in by[f]["strategies"] if x["strategy"] == s), None)
            cells.append("-" if e is None else _pct(e["rate"]))
        lines.append(f"| {s} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def family_table(report, family) -> str:
    """One family's table: success, 95 % interval, paired difference to the reference, McNemar p, time."""
    fam = report["by_family"][family]
    ref = report["reference"]
    lines = [f"| strategy | success | 95 % CI | vs {ref} (points) | only it / only {ref} | McNemar p | "
             "time per scene, median (s) |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for e in fam["strategies"]:
        pr = e["paired"]
        diff = "-" if pr is None else f"{100 * pr['difference']:+.1f}"
        disc = "-" if pr is None else f"{pr['a_only']} / {pr['b_only']}"
        lines.append(f"| {e['strategy']} | {e['successes']}/{e['n']} = {_pct(e['rate'])} % | "
                     f"{_pct(e['ci_low'])} - {_pct(e['ci_high'])} % | {diff} | {disc} | "
                     f"{_p_text(None if pr is None else pr['p'])} | {e['seconds_median']:.3f} |")
    return "\n".join(lines)


def kappa_table(report) -> str:
    """The geometric label against the physics verdict, per family: grasps judged by both, agreement,
    kappa ("not measured" without physics verdicts)."""
    lines = ["| family | grasps judged by both | agreement | label success | physics success | Cohen's kappa |",
             "| --- | --- | --- | --- | --- | --- |"]
    for f in report["families"]:
        k = report["by_family"][f]["kappa"]
        if not k["n"]:
            lines.append(f"| {f} | 0 | - | - | - | not measured |")
            continue
        kap = "undefined" if math.isnan(k["kappa"]) else f"{k['kappa']:.2f}"
        lines.append(f"| {f} | {k['n']} | {_pct(k['agree'])} % | {_pct(k['label_rate'])} % | "
                     f"{_pct(k['physics_rate'])} % | {kap} |")
    return "\n".join(lines)


def markdown_report(report, *, figure: str | None = None, command: str | None = None) -> str:
    """The whole report as Markdown: overview, kappa, one table per family (and overall), the figure."""
    ref = report["reference"]
    parts = []
    if command:
        parts.append(f"Made by `{command}`.")
    parts += ["Success (%) per family (scenes, judge):", overview_table(report)]
    if figure:
        parts.append(f"![success per family]({figure})\n\n*Success with 95 % Wilson intervals per strategy and "
                     "family.*")
    parts += ["The geometric label against the physics verdict (all grasps of the family):", kappa_table(report)]
    for f in report["families"]:
        fam = report["by_family"][f]
        title = "All families" if f == OVERALL else f"Family `{f}`"
        parts += [f"#### {title} ({fam['scenes']} scenes, judged by {fam['judge']})", family_table(report, f)]
    parts.append(f"Paired differences are to `{ref}` over the scenes both ran; McNemar's exact test on the "
                 "discordant scenes (two-sided binomial, `scipy.stats.binomtest`).")
    return "\n\n".join(parts)


def plot_report(report, path=None):
    """Success with its 95 % interval per strategy, one panel per family (and overall)."""
    import matplotlib

    if path is not None:
        matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fams = report["families"]
    by = report["by_family"]
    strategies = list(dict.fromkeys(s["strategy"] for f in fams for s in by[f]["strategies"]))
    fig, axes = plt.subplots(1, len(fams), figsize=(3.2 * len(fams) + 3.5, 0.3 * len(strategies) + 1.8),
                             sharey=True, squeeze=False, constrained_layout=True)
    y = np.arange(len(strategies))
    for ax, f in zip(axes[0], fams):
        for i, s in enumerate(strategies):
            e = next((x for x in by[f]["strategies"] if x["strategy"] == s), None)
            if e is None:
                continue
            colour = "tab:red" if s == report["reference"] else "tab:blue"
            ax.errorbar(100 * e["rate"], i, xerr=[[100 * (e["rate"] - e["ci_low"])], [100 * (e["ci_high"] - e["rate"])]],
                        fmt="o", color=colour, capsize=2, ms=4)
        ax.set_title(f"{f} ({by[f]['scenes']}, {by[f]['judge']})", fontsize=9)
        ax.set_xlim(-2, 102)
        ax.grid(axis="x", alpha=0.3)
        ax.set_xlabel("success (%)")
    axes[0][0].set_yticks(y, strategies, fontsize=8)
    axes[0][0].invert_yaxis()
    from .plotting import finish_figure

    return finish_figure(fig, path=path)


def markers(section: str = "families-report") -> tuple[str, str]:
    """The (begin, end) lines of a written section named `section` (`BEGIN_MARKER`, `END_MARKER`: the
    default's): one document can hold several reports, each between its own pair."""
    if not section or not all(c.isalnum() or c in "-_" for c in section):
        raise ValueError(f"a report section name is letters, digits, '-' and '_', got {section!r}.")
    return (f"<!-- {section}:begin (written by benchmarks/evaluate_families.py) -->", f"<!-- {section}:end -->")


BEGIN_MARKER, END_MARKER = markers()  # the label report's pair, docs/evaluation.md


def write_between_markers(doc_path, text: str, section: str = "families-report") -> None:
    """Replace what lies between the begin and end lines of `section` (`markers`) in `doc_path` by `text`."""
    doc = Path(doc_path)
    old = doc.read_text()
    begin, end = markers(section)
    i, j = old.find(begin), old.find(end)
    if i < 0 or j < i:
        raise ValueError(f"{doc} has no section to write into: it needs the lines\n{begin}\n{end}\n"
                         "(in this order) where the report goes.")
    from .atomic import write_text

    write_text(doc, old[: i + len(begin)] + "\n\n" + text.strip() + "\n\n" + old[j:])


__all__ = ["BEGIN_MARKER", "END_MARKER", "FIELDS", "check_rows", "cohen_kappa", "family_report", "family_table",
           "kappa_table", "markdown_report", "mcnemar_exact", "overview_table", "plot_report", "read_rows",
           "rows_from_sweep", "strategy_name", "markers", "write_between_markers", "write_rows"]
