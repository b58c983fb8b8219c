"""The strategy evaluation: Wilson intervals, the strategy list, judged grasps on rendered towels, the CLI."""
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import wrinkle_jax as wj
from wrinkle_jax import evaluate, sweep


@pytest.mark.parametrize("k, n, lo, hi", [
    (8, 10, 0.4901624, 0.9433178),  # statsmodels proportion_confint(8, 10, method="wilson")
    (0, 10, 0.0, 0.2775328),
    (10, 10, 0.7224672, 1.0),
    (57, 200, 0.2269500, 0.3511535),
])
def test_wilson_interval_matches_known_values(k, n, lo, hi):
    a, b = evaluate.wilson_interval(k, n)
    assert a == pytest.approx(lo, abs=1e-6) and b == pytest.approx(hi, abs=1e-6)


@pytest.mark.parametrize("k, n", [(1, 3), (30, 31), (123, 456)])
def test_wilson_interval_solves_the_score_equation(k, n):
    # the interval's ends are the p where |k/n - p| = z sqrt(p (1 - p) / n): roots of a quadratic
    z, ph = 1.959963984540054, k / n
    roots = np.sort(np.roots([1 + z * z / n, -(2 * ph + z * z / n), ph * ph]).real)
    np.testing.assert_allclose(evaluate.wilson_interval(k, n), roots, atol=1e-12)


def test_wilson_interval_edges_and_errors():
    assert all(math.isnan(x) for x in evaluate.wilson_interval(0, 0))
    z = 1.959963984540054
    assert evaluate.wilson_interval(0, 7)[1] == pytest.approx(z * z / (7 + z * z))  # closed form at k = 0
    with pytest.raises(ValueError, match="successes must be in"):
        evaluate.wilson_interval(11, 10)


@given(st.lists(st.booleans(), min_size=1, max_size=40).flatmap(
    lambda labels: st.tuples(st.just(labels), st.permutations(range(len(labels))))))
@settings(max_examples=60, deadline=None)
def test_average_precision_is_the_mean_precision_at_each_positive(case):
    # with distinct scores (a drawn ranking), AP is the mean over positives of the precision at that
    # positive's rank
    labels, ranking = case
    y = np.array(labels)
    scores = np.array(ranking, float)
    ap = evaluate.average_precision(scores, y)
    if not y.any():
        assert math.isnan(ap)
        return
    ranked = y[np.argsort(-scores)]
    hits = np.cumsum(ranked)
    expected = np.mean([hits[i] / (i + 1) for i in np.nonzero(ranked)[0]])
    assert ap == pytest.approx(expected, abs=1e-12)
    # a monotone transform of the scores ranks the same; reversing a perfect ranking is worse
    assert evaluate.average_precision(np.exp(scores / 10), y) == pytest.approx(ap, abs=1e-12)
    perfect = 100.0 * y + scores  # every positive above every negative, scores distinct
    assert evaluate.average_precision(perfect, y) == pytest.approx(1.0, abs=1e-12)
    if not y.all():
        assert evaluate.average_precision(-perfect, y) < 1.0


def test_average_precision_ties_nans_and_errors():
    assert evaluate.average_precision([1, 1, 1, 1], [True, False, False, False]) == pytest.approx(0.25)
    assert evaluate.average_precision([3, 2, 2, 1], [True, True, False, False]) == pytest.approx((1 + 2 / 3) / 2)
    assert evaluate.average_precision([np.nan, 0.5], [True, False]) == pytest.approx(0.5)  # NaN ranks last
    assert evaluate.average_precision([0.2, 0.1], [True, True]) == 1.0
    with pytest.raises(ValueError, match="one size"):
        evaluate.average_precision([1, 2, 3], [True, False])


def test_strategy_settings_cover_every_strategy_and_the_paper_variants():
    st = evaluate.strategy_settings((240, 320))
    assert {s["strategy"] for s in st} == set(wj.STRATEGIES)
    variants = [s for s in st if s["strategy"] == "wrinkledness"]
    assert len(variants) == 6
    assert {(s["joint"], s["voting"]) for s in variants} == {(True, "hard"), (True, "soft"), (False, "hard"),
                                                             (False, "soft")}
    assert sorted({s["window"] for s in variants}) == [7, 17, 33]  # 15, 33, 65 at 480 x 640
    assert len({sweep.setting_id(s) for s in st}) == len(st)


def test_summarize_counts_and_distances():
    rows = [dict(setting_id="a", label="A", strategy="highest", backend="numpy", window=None, success=s,
                 distance_px=d, distance_m=d / 1000, time_s=t, error=None)
            for s, d, t in [(True, 0.0, 0.1), (False, 10.0, 0.3), (True, 0.0, 0.2), (False, math.inf, 0.2)]]
    for r in rows:
        r["cpu_s"] = r["time_s"] / 2
    (s,) = evaluate.summarize(rows)
    assert (s["n"], s["successes"], s["success_rate"]) == (4, 2, 0.5)
    assert (s["ci_low"], s["ci_high"]) == evaluate.wilson_interval(2, 4)
    assert s["distance_m_median"] == pytest.approx(0.0) and s["distance_m_mean"] == pytest.approx(10 / 3000)
    assert s["time_s_median"] == pytest.approx(0.2) and s["cpu_s_median"] == pytest.approx(0.1)
    assert "2/4 = 50.0 %" in evaluate.markdown_table([s])


def _towels():
    from wrinkle_jax._src.cloth.state import heightfield_state

    def ridge(x, y):  # one narrow fold 3 cm high
        return 0.002 + 0.03 * np.exp(-0.5 * ((x - 0.05) / 0.008) ** 2)

    def plateau(x, y):  # a broad flat stack 4 cm high (not graspable on top) and a 2 cm fold elsewhere
        box = 0.04 / ((1 + np.exp(-(x + 0.03) / 0.004)) * (1 + np.exp((x - 0.15) / 0.004)))
        box = box / ((1 + np.exp(-(y + 0.1) / 0.004)) * (1 + np.exp((y - 0.1) / 0.004)))
        return 0.002 + box + 0.02 * np.exp(-0.5 * ((x + 0.12) / 0.007) ** 2)

    return [heightfield_state(ridge, scene_id="ridge"), heightfield_state(plateau, scene_id="plateau")]


def test_grasps_on_rendered_towels_are_judged_by_the_mesh_labels():
    pytest.importorskip("warp")
    items = []
    for it in sweep.cloth_scene_items(_towels(), shape=(96, 128)):
        it._get("depth")  # render and label once; the data-holding copy is never released
        items.append(sweep.SceneItem(it.scene_id, **it._data))
    settings = evaluate.strategy_settings((96, 128), strategies=("highest", "centroid", "convexity"), backend="numpy")
    rows, summary = evaluate.evaluate(items, settings, progress=False)
    got = {(r["scene_id"], r["strategy"]): r for r in rows}
    assert got[("ridge", "highest")]["success"] is True  # the highest point is the fold's crest
    hp = got[("plateau", "highest")]
    assert hp["success"] is False and hp["distance_m"] > 0.02  # the top of the flat stack is not graspable
    fresh = {it.scene_id: it for it in items}
    for r in rows:  # the rows hold the labels' own judgement of the chosen pixel
        j = fresh[r["scene_id"]].judge((r["row"], r["col"]))
        assert (j["success"], j["distance_px"]) == (r["success"], pytest.approx(r["distance_px"]))
    assert fresh["plateau"]._get("labels").graspable.any()  # the lower fold is graspable
    assert {s["label"] for s in summary} == {"highest", "centroid", "convexity"}


@pytest.mark.parametrize("out", [None, "given/folder"])
def test_cli_writes_table_summary_and_figures(out, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    rc = evaluate.main(["--scenes", "sample", "--seeds", "1", "--limit", "3", "--shape", "60", "80",
                        "--backend", "numpy", "--strategies", "highest", "centroid", "--tag", "t", "--no-progress",
                        "--no-cases"] + ([] if out is None else ["--out", str(tmp_path / out)]))
    assert rc == 0
    folder = tmp_path / ("wrinkle-jax-results" if out is None else out)  # by default under the current directory
    assert sorted(p.name for p in tmp_path.rglob("*") if p.is_file()) == sorted(
        ["t.csv", "t.json", "t-summary.json", "t.md", "t.png"])
    rec = json.loads((folder / "t-summary.json").read_text())
    assert rec["n_scenes"] == 3 and [s["label"] for s in rec["summary"]] == ["highest", "centroid"]
    assert len(sweep.read_results(folder / "t.csv")) == 6
    assert (folder / "t.png").stat().st_size > 0
    assert "| highest |" in (folder / "t.md").read_text() and "| centroid |" in capsys.readouterr().out


def test_cases_figure_draws_every_strategy_choice(tmp_path):
    items = sweep.sample_scene_items(("high_flat", "concave"), seeds=[0], shape=(60, 80))
    settings = evaluate.strategy_settings((60, 80), strategies=("highest", "centroid"), backend="numpy")
    fig, rows = evaluate.plot_cases(items, settings, tmp_path / "cases.png")
    assert fig is None and (tmp_path / "cases.png").stat().st_size > 0
    assert sorted((r["scene_id"], r["label"]) for r in rows) == [
        ("concave-0", "centroid"), ("concave-0", "highest"), ("high_flat-0", "centroid"), ("high_flat-0", "highest")]
    assert [r["success"] for r in rows if r["scene_id"] == "high_flat-0" and r["label"] == "highest"] == [False]


def test_paper_case_items_are_the_five_cases():
    items, source = evaluate.paper_case_items((60, 80))
    assert [it.scene_id for it in items] == ["center_wrinkle", "corner_wrinkle", "high_flat", "two_layers",
                                             "concave"]
    assert source in ("cloth.cases", "sample_scene")
