"""The grasp benchmark's report (issue 35, item 3): McNemar's exact test, Cohen's kappa, Wilson intervals,
the per-family tables, and the command that writes them into a Markdown file."""
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from wrinkle_jax._src import report as rep
from wrinkle_jax._src.evaluate import evaluate, scene_items, strategy_settings, wilson_interval

ROOT = Path(__file__).resolve().parents[1]


def _pairs(a_only, b_only, both=0, neither=0):
    a = [1] * a_only + [0] * b_only + [1] * both + [0] * neither
    b = [0] * a_only + [1] * b_only + [1] * both + [0] * neither
    return a, b


@pytest.mark.parametrize("a_only, b_only, p", [
    (6, 1, 2 * (1 + 7) / 2 ** 7),                  # 0.125
    (0, 5, 2 / 2 ** 5),                            # 0.0625
    (10, 2, 2 * (1 + 12 + 66) / 2 ** 12),          # 0.03857
    (3, 3, 1.0),                                   # balanced: min(1, 2 * 0.65625)
    (0, 0, 1.0),                                   # no discordant pair
])
def test_mcnemar_exact_against_hand_computed_values(a_only, b_only, p):
    r = rep.mcnemar_exact(*_pairs(a_only, b_only, both=4, neither=2))
    assert (r["a_only"], r["b_only"], r["both"], r["neither"]) == (a_only, b_only, 4, 2)
    assert r["n"] == a_only + b_only + 6
    assert r["p"] == pytest.approx(p, rel=1e-12)
    assert r["difference"] == pytest.approx((a_only - b_only) / r["n"])


def test_mcnemar_exact_refuses_unpaired_or_non_boolean_input():
    with pytest.raises(ValueError, match="one length"):
        rep.mcnemar_exact([1, 0], [1])
    with pytest.raises(ValueError, match="booleans"):
        rep.mcnemar_exact([0.5, 1], [1, 1])


def test_cohen_kappa_against_hand_computed_values():
    a = [1] * 20 + [1] * 5 + [0] * 10 + [0] * 15        # 20 yes-yes, 5 yes-no, 10 no-yes, 15 no-no
    b = [1] * 20 + [0] * 5 + [1] * 10 + [0] * 15
    assert rep.cohen_kappa(a, b) == pytest.approx((0.7 - 0.5) / (1 - 0.5))         # 0.4
    a2 = [1] * 45 + [1] * 15 + [0] * 25 + [0] * 15      # p_o = 0.6, p_e = 0.6 * 0.7 + 0.4 * 0.3 = 0.54
    b2 = [1] * 45 + [0] * 15 + [1] * 25 + [0] * 15
    assert rep.cohen_kappa(a2, b2) == pytest.approx((0.6 - 0.54) / 0.46)           # 0.1304
    assert rep.cohen_kappa([1, 1, 0, 0], [1, 0, 1, 0]) == pytest.approx(0.0)
    assert rep.cohen_kappa([1, 0], [0, 1]) == pytest.approx(-1.0)
    assert rep.cohen_kappa([1, 0, 1], [1, 0, 1]) == pytest.approx(1.0)
    assert math.isnan(rep.cohen_kappa([1, 1], [1, 1])) and math.isnan(rep.cohen_kappa([], []))


@pytest.mark.parametrize("k, n", [(8, 10), (0, 20), (20, 20), (37, 40)])
def test_wilson_interval_against_its_formula(k, n):
    z = 1.959963984540054
    centre = (k + z * z / 2) / (n + z * z)
    half = z / (n + z * z) * math.sqrt(k * (n - k) / n + z * z / 4)
    lo, hi = wilson_interval(k, n)
    assert lo == pytest.approx(max(centre - half, 0.0), abs=1e-12)
    assert hi == pytest.approx(min(centre + half, 1.0), abs=1e-12)


def _row(scene, family, strategy, label, physics=None, seconds=0.1):
    return dict(scene_id=scene, family=family, strategy=strategy, success_label=label, success_physics=physics,
                seconds=seconds)


def test_family_report_pairs_judges_and_kappa():
    rows = []
    for i in range(10):                  # family A: physics judged; "best" wins 6 scenes where highest fails
        rows.append(_row(f"s{i}", "A", "highest", i < 4, physics=i < 3, seconds=0.01))
        rows.append(_row(f"s{i}", "A", "best", True, physics=i != 9, seconds=0.2 + i))
    for i in range(4):                   # family B: no physics verdict yet
        rows.append(_row(f"s{i}", "B", "highest", True))
        rows.append(_row(f"s{i}", "B", "best", i < 2))
    r = rep.family_report(rows)
    assert r["families"] == ["A", "B", "all"]
    a, b, all_ = (r["by_family"][f] for f in r["families"])
    assert (a["judge"], b["judge"], all_["judge"]) == ("physics", "label", "label")
    best_a = next(e for e in a["strategies"] if e["strategy"] == "best")
    assert (best_a["successes"], best_a["n"]) == (9, 10)
    assert best_a["paired"]["a_only"] == 6 and best_a["paired"]["b_only"] == 0
    assert best_a["paired"]["p"] == pytest.approx(2 / 2 ** 6)
    assert best_a["seconds_median"] == pytest.approx(0.2 + 4.5)
    # the pooled table pairs by (family, scene): s0..s3 of A and of B are different scenes
    best_all = next(e for e in all_["strategies"] if e["strategy"] == "best")
    assert best_all["n"] == 14 and best_all["paired"]["n"] == 14
    assert (best_all["paired"]["a_only"], best_all["paired"]["b_only"]) == (6, 2)
    # kappa over A's 20 grasps: label and physics disagree on s3 (highest) and s9 (best)
    lab = [i < 4 for i in range(10)] + [True] * 10
    phy = [i < 3 for i in range(10)] + [i != 9 for i in range(10)]
    assert a["kappa"]["n"] == 20 and a["kappa"]["kappa"] == pytest.approx(rep.cohen_kappa(lab, phy))
    assert b["kappa"]["n"] == 0
    md = rep.markdown_report(r)
    assert "| B | 0 | - | - | - | not measured |" in md
    assert "| best | 9/10 = 90.0 % |" in md and "| +60.0 | 6 / 0 | 0.031 |" in md


def test_strategy_names_drop_the_frame_window():
    assert rep.strategy_name("wrinkledness 2D hard w9 (w33 at 480x640)") == "wrinkledness 2D hard w33"
    assert rep.strategy_name("wrinkledness 2D hard w65") == "wrinkledness 2D hard w65"
    assert rep.strategy_name("graspability") == "graspability"
    sweep = [dict(scene_id="a", label="wrinkledness 1D soft w17 (w33 at 480x640)", success=None, time_s=0.5)]
    assert rep.rows_from_sweep(sweep, "F") == [dict(scene_id="a", family="F", strategy="wrinkledness 1D soft w33",
                                                    success_label=False, success_physics=None, seconds=0.5)]


def test_rows_are_checked():
    good = _row("s0", "A", "highest", True)
    with pytest.raises(ValueError, match="lacks"):
        rep.check_rows([{k: v for k, v in good.items() if k != "seconds"}])
    with pytest.raises(ValueError, match="true / false"):
        rep.check_rows([dict(good, success_physics="maybe")])
    with pytest.raises(ValueError, match="two rows"):
        rep.check_rows([good, dict(good)])
    with pytest.raises(ValueError, match="at least one row"):
        rep.family_report([])
    assert rep.check_rows([dict(good, success_physics="", success_label="1")])[0]["success_physics"] is None


@pytest.fixture(scope="module")
def small_evaluation(tmp_path_factory):
    """A real evaluation: three strategies on the six sample scenes at 60 x 80."""
    shape = (60, 80)
    items = scene_items("sample", shape=shape, seeds=1)
    settings = strategy_settings(shape, backend="numpy", strategies=["highest", "centroid", "graspability"])
    out = tmp_path_factory.mktemp("families") / "eval-sample.csv"
    rows, summary = evaluate(items, settings, out=out, progress=False)
    return rows, summary, out


def test_table_from_a_small_real_evaluation(small_evaluation):
    rows, summary, _ = small_evaluation
    r = rep.family_report(rep.rows_from_sweep(rows, "sample"))
    fam = r["by_family"]["sample"]
    assert fam["scenes"] == 6 and fam["judge"] == "label" and r["families"] == ["sample"]
    for s in summary:                    # the report's counts are the evaluation's own
        e = next(x for x in fam["strategies"] if x["strategy"] == s["label"])
        assert (e["successes"], e["n"]) == (s["successes"], s["n"])
        assert (e["ci_low"], e["ci_high"]) == pytest.approx((s["ci_low"], s["ci_high"]))
        assert e["seconds_median"] == pytest.approx(s["time_s_median"])
    table = rep.family_table(r, "sample")
    assert table.count("\n") == 1 + len(summary) and "| highest |" in table


def test_the_command_writes_between_the_markers(small_evaluation, tmp_path):
    _, _, csv_path = small_evaluation
    doc = tmp_path / "doc.md"
    doc.write_text(f"# Title\n\nbefore\n\n{rep.BEGIN_MARKER}\nold text\n{rep.END_MARKER}\n\nafter\n")
    cmd = [sys.executable, str(ROOT / "benchmarks" / "evaluate_families.py"), "--sweep-csv",
           f"sample={csv_path}", "--doc", str(doc), "--out", str(tmp_path / "out"),
           "--figure", str(tmp_path / "fig.png")]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    text = doc.read_text()
    assert text.startswith("# Title\n\nbefore\n\n") and text.endswith(f"{rep.END_MARKER}\n\nafter\n")
    assert "old text" not in text and "#### Family `sample` (6 scenes, judged by label)" in text
    assert "![success per family](fig.png)" in text and (tmp_path / "fig.png").stat().st_size > 1000
    back = rep.read_rows(tmp_path / "out" / "families-rows.csv")
    assert len(back) == 18 and all(r["success_physics"] is None for r in back)
    doc.write_text("no markers here\n")
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 1 and "families-report:begin" in done.stderr and "Traceback" not in done.stderr
    assert np.all([doc.read_text() == "no markers here\n"])


@pytest.mark.parametrize("name", ["grasp_check_p48s8_rested-gpu.json", "grasp_check_p48s8.json"])
def test_kappa_reproduces_the_stored_gripper_check(name):
    """The stored label-vs-gripper checks (benchmarks/grasp_check.py, its own kappa code) as report rows."""
    import json

    d = json.loads((ROOT / "benchmarks" / "results" / name).read_text())
    rows = [_row(f"{g['scene_id']}-{i}", "check", "sampled point", g["label"]["graspable"],
                 physics=g["sim"]["success"]) for i, g in enumerate(d["grasps"])]
    k = rep.family_report(rows)["by_family"]["check"]["kappa"]
    assert k["n"] == d["summary"]["grasps"]
    assert k["kappa"] == pytest.approx(d["summary"]["cohen_kappa"], abs=1e-12)
    assert k["agree"] == pytest.approx(d["summary"]["agreement"], abs=1e-12)


def test_stored_verdicts_judge_the_sweep_rows_into_a_named_section(small_evaluation, tmp_path):
    """--verdicts attaches the stored hand verdicts of each row's (scene, pixel) (a verdict belongs to
    the pixel, not to the strategy), so a family whose selected rows all have one is judged by physics;
    --doc-section writes between its own markers and leaves the label report's section alone."""
    import json

    rows, _, csv_path = small_evaluation
    picks = [r for r in rows if r["label"] in ("highest", "graspability") and r["row"] is not None]
    flip = {(r["scene_id"], (int(r["row"]), int(r["col"]))): not r["success"] for r in picks}
    verdicts = [dict(scene_id=s, pixel=list(px), success=ok, seconds=1.0, reason=None) for (s, px), ok in flip.items()]
    (tmp_path / "v.json").write_text(json.dumps(dict(hand="three_finger", stability=False, verdicts=verdicts)))
    begin, end = rep.markers("families-physics-report")
    assert rep.markers() == (rep.BEGIN_MARKER, rep.END_MARKER)
    doc = tmp_path / "doc.md"
    doc.write_text(f"{rep.BEGIN_MARKER}\nlabel report\n{rep.END_MARKER}\n\n{begin}\nold\n{end}\n")
    cmd = [sys.executable, str(ROOT / "benchmarks" / "evaluate_families.py"), "--sweep-csv", f"sample={csv_path}",
           "--verdicts", str(tmp_path / "v.json"), "--strategies", "highest", "graspability", "--doc", str(doc),
           "--doc-section", "families-physics-report", "--out", str(tmp_path / "out"), "--figure", ""]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    text = doc.read_text()
    assert "label report" in text and "old" not in text.split(begin)[1]
    assert "#### Family `sample` (6 scenes, judged by physics)" in text
    back = rep.read_rows(tmp_path / "out" / "families-rows.csv")
    assert {r["strategy"] for r in back} == {"highest", "graspability"} and len(back) == 12
    for r in back:  # every row took the verdict stored for its pixel (here the label's opposite)
        assert r["success_physics"] is (not r["success_label"])
    before = doc.read_text()
    bad = subprocess.run([c if c != "families-physics-report" else "no markers!" for c in cmd], capture_output=True,
                         text=True, timeout=300)
    assert bad.returncode == 2 and "section name" in bad.stderr and "Traceback" not in bad.stderr
    assert doc.read_text() == before
    wrong = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "evaluate_families.py"), "--rows", "x.csv",
                            "--verdicts", "v.json"], capture_output=True, text=True, timeout=300)
    assert wrong.returncode != 0 and "give --sweep-csv" in wrong.stderr
