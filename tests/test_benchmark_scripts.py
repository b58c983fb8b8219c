"""The benchmark scripts' shared parts: the task runner of make_scenes.py / grasp_check.py, a tiny
scene-set run of make_scenes.py through its command line (two worker processes, a budget), and the
seed-by-seed comparison of two scene sets."""
import json
import math
import os
import subprocess
import sys
import time

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
from _parallel import run_tasks  # noqa: E402


@pytest.mark.parametrize("workers", [1, 2])
def test_run_tasks_returns_every_result_with_its_index(workers):
    got = dict(run_tasks(math.sqrt, [0.0, 4.0, 9.0, 16.0, 25.0], workers=workers))
    assert got == {0: 0.0, 1: 2.0, 2: 3.0, 3: 4.0, 4: 5.0}


@pytest.mark.parametrize("workers", [1, 2])
def test_run_tasks_starts_nothing_after_the_budget(workers):
    notes = []
    t0 = time.perf_counter()
    got = list(run_tasks(time.sleep, [0.4] * 6, workers=workers, budget_s=0.1, log=notes.append))
    # the first `workers` tasks start together (however long a worker takes to spawn); none after
    assert len(got) == workers and time.perf_counter() - t0 < 6 * 0.4 + 30
    assert notes and f"not starting the last {6 - workers} of 6" in notes[0]


def test_make_scenes_cli_tiny_set(tmp_path):
    out = tmp_path / "tiny.npz"
    cmd = [sys.executable, os.path.join(ROOT, "benchmarks", "make_scenes.py"), "--count", "3", "--batch", "1",
           "--workers", "2", "--particles", "6", "--max-frames", "3", "--device", "cpu",
           '--config', '{"min_frames": 1}', "--out", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-3000:]
    from wrinkle_jax._src.cloth.state import load_states

    info = json.loads((tmp_path / "tiny_summary.json").read_text())
    states = load_states(out)
    assert info["stored"] == len(states) and info["stored"] + len(info["rejected_under_table"]) == 3
    assert [s.seed for s in states] == sorted(s.seed for s in states)  # seed order, whatever finished first
    assert all(s.grid_shape == (6, 6) for s in states)
    assert [st["seed"] for st in info["scenes"]] == [s.seed for s in states]


def test_paired_ap_pairs_scenes_by_id_not_by_position():
    from train_scorer import paired_ap

    record = {"runs": {"a": {"metrics": {"test": {"ap": {"s1": 0.9, "s2": 0.5, "s3": 0.7}}}}},
              "baselines": {"b": {"test": {"ap": {"s3": 0.6, "s1": 0.8, "s2": 0.5}}}}}
    (row,) = paired_ap(record, "test", n_boot=200)
    assert (row["a"], row["b"], row["n"], row["wins"]) == ("a", "baseline:b", 3, 2)
    assert row["mean_diff"] == pytest.approx(0.2 / 3)
    assert row["ci95"][0] <= row["mean_diff"] <= row["ci95"][1]


def test_compare_scene_sets_pairs_by_seed():
    from compare_scene_sets import compare

    def row(seed, z_min, z_max):
        return {"seed": seed, "z_min": z_min, "z_max": z_max, "frac_above_1cm": z_max / 10}

    a = {"scenes": [row(0, 0.001, 0.02), row(2, 0.001, 0.03)], "rejected_under_table": [row(1, -0.001, 0.02)]}
    b = {"scenes": [row(2, 0.002, 0.05), row(1, 0.002, 0.04), row(0, 0.002, 0.01)],  # other order, one more seed
         "rejected_under_table": [row(3, -0.002, 0.01)]}
    res = compare(a, b)
    assert res["seeds"] == 3 and res["seed_range"] == [0, 2]  # seed 3 is only in B
    assert res["rejected"] == {"a": 1, "b": 0} and res["rejected_seeds"]["a"] == [1]
    assert res["kept_by_both"] == 2
    assert res["z_max"]["b_higher"] == 2 and np.isclose(res["z_max"]["median_b_minus_a"], 0.02)
    assert [r["seed"] for r in res["per_seed"]] == [0, 1, 2]
    with pytest.raises(ValueError, match="share no seed"):
        compare(a, {"scenes": [row(9, 0.0, 0.0)], "rejected_under_table": []})


def test_compare_scene_sets_particle_moves_pair_towels_by_seed():
    from types import SimpleNamespace

    from compare_scene_sets import particle_moves

    v = np.zeros((4, 3))
    moved = v.copy()
    moved[:, 2] = [0.001, 0.001, 0.002, 0.010]  # median 1.5 mm, farthest 10 mm
    a = [SimpleNamespace(seed=5, vertices=v), SimpleNamespace(seed=7, vertices=v)]
    b = [SimpleNamespace(seed=9, vertices=v), SimpleNamespace(seed=5, vertices=moved)]
    res = particle_moves(a, b)
    assert res["seeds"] == 1 and res["per_seed"][0]["seed"] == 5
    assert res["per_seed"][0]["median_m"] == pytest.approx(0.0015) and res["per_seed"][0]["max_m"] == pytest.approx(0.01)
    with pytest.raises(ValueError, match="same towel grid"):
        particle_moves(a, [SimpleNamespace(seed=5, vertices=np.zeros((9, 3)))])
    with pytest.raises(ValueError, match="share no seed"):
        particle_moves(a, [SimpleNamespace(seed=1, vertices=v)])


def test_compare_evaluations_pairs_by_strategy_and_scene(tmp_path):
    """Paired by (label, scene id) over the rows both tables have; errors left out; McNemar exact."""
    from compare_evaluations import compare, main, mcnemar_p

    assert mcnemar_p(0, 0) == 1.0 and mcnemar_p(0, 5) == pytest.approx(2 / 32) and mcnemar_p(3, 3) == 1.0
    assert mcnemar_p(1, 6) == pytest.approx(2 * 8 / 128)

    def row(label, scene, ok, rc=(10, 10), error=None):
        return {"label": label, "scene_id": scene, "success": ok, "row": rc[0], "col": rc[1], "error": error}

    a = [row("hi", "s0", True), row("hi", "s1", False), row("hi", "s2", True), row("c", "s0", False),
         row("c", "s1", True, error="boom")]
    b = [row("c", "s0", True, (13, 14)), row("hi", "s1", True, (10, 12)), row("hi", "s0", True),
         row("hi", "s3", False), row("c", "s1", True)]
    res = compare(a, b)
    assert res["scenes"] == 2 and [s["label"] for s in res["strategies"]] == ["hi", "c"]
    hi, c = res["strategies"]
    assert (hi["scenes"], hi["success_a"], hi["success_b"], hi["a_only"], hi["b_only"]) == (2, 1, 2, 0, 1)
    assert hi["b_only_scenes"] == ["s1"] and hi["same_pixel"] == 1 and hi["move_px_max"] == 2.0
    assert (c["scenes"], c["b_only"], c["move_px_median"]) == (1, 1, 5.0)  # s1's A row has an error
    with pytest.raises(ValueError, match="share no"):
        compare(a, [row("hi", "s9", True)])
    import csv
    paths = []
    for name, rows in (("a", a), ("b", b)):
        paths.append(tmp_path / f"{name}.csv")
        with open(paths[-1], "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows([{k: ("" if v is None else str(v).lower() if isinstance(v, bool) else v)
                          for k, v in r.items()} for r in rows])
    assert main([str(paths[0]), str(paths[1]), "--out", str(tmp_path / "c.json")])["strategies"] == res["strategies"]
    assert json.loads((tmp_path / "c.json").read_text())["strategies"][0]["b_only"] == 1


def test_make_scenes_merge_keeps_seed_order_and_refuses_shared_seeds(tmp_path):
    from make_scenes import main as make_scenes

    base = ["--batch", "1", "--particles", "6", "--max-frames", "3", "--device", "cpu", "--config", '{"min_frames": 1}']
    make_scenes(["--first-seed", "2", "--count", "2", "--out", str(tmp_path / "b.npz")] + base)
    make_scenes(["--first-seed", "0", "--count", "2", "--out", str(tmp_path / "a.npz")] + base)
    from wrinkle_jax._src.cloth.state import load_states

    make_scenes(["--merge", str(tmp_path / "b.npz"), str(tmp_path / "a.npz"), "--out", str(tmp_path / "m.npz")])
    info = json.loads((tmp_path / "m_summary.json").read_text())
    states = load_states(tmp_path / "m.npz")
    kept = [s.seed for s in states]
    assert kept == sorted(kept) and set(kept) | {r["seed"] for r in info["rejected_under_table"]} == {0, 1, 2, 3}
    assert [st["seed"] for st in info["scenes"]] == kept and info["summary"]["count"] == len(kept)
    assert len(info["commands"]) == 2
    with pytest.raises(ValueError, match="more than one"):
        make_scenes(["--merge", str(tmp_path / "a.npz"), str(tmp_path / "m.npz"), "--out", str(tmp_path / "x.npz")])


def test_settle_check_goes_on_from_a_tiny_set(tmp_path):
    """settle_check.py on a tiny set made by make_scenes.py (6 x 6 towels in the air after 3 frames):
    the continued states come back with the record, the stored ones beside them unchanged, and the
    JSON measures the motion (the towels are still falling, so they move and do not rest)."""
    from make_scenes import main as make_scenes
    from settle_check import main as settle_check
    from wrinkle_jax._src.cloth.state import load_states

    sets = tmp_path / "tiny.npz"
    make_scenes(["--count", "2", "--batch", "2", "--particles", "6", "--max-frames", "3", "--device", "cpu",
                 "--config", '{"min_frames": 1}', "--out", str(sets)])
    stored = load_states(sets)
    for st in stored:  # 3 frames, fewer than rest_frames: the net motion is over the 2 frames there were
        rec = st.config["sim"]
        assert rec["net_motion_frames"] == 2 and 0 < rec["net_motion_median_m"] <= rec["net_motion_m"]
        assert rec["frames"] == rec["batch_frames"] == 3 and not rec["at_rest"]
    res = settle_check(["--scenes", str(sets), "--frames", "12", "--batch", "2", "--out", str(tmp_path / "r.json"),
                        "--save", str(tmp_path / "after.npz"), "--iterations", "3"])
    assert json.loads((tmp_path / "r.json").read_text())["seeds"] == res["seeds"] == [s.seed for s in stored]
    assert res["overrides"] == {"iterations": 3} and res["strict_rest_reached"] == 0
    assert res["motion_rest_reached"] == 0  # falling
    after, again = load_states(tmp_path / "after.npz"), load_states(tmp_path / "after_stored.npz")
    for a, b, row in zip(stored, again, res["per_scene"]):
        np.testing.assert_allclose(b.vertices, a.vertices, atol=2e-4)
        assert row["disp_max_m_12"] > row["disp_max_m_10"] > 0.001  # still falling
        assert row["disp_p99_m_12"] <= row["disp_max_m_12"] and 0 <= row["graspable_iou"] <= 1
        assert 0 < row["last10_net_median_m"] <= row["last10_net_p99_m"] <= row["last10_net_max_m"]
        assert 0 < row["last10_particles_over_1mm"] <= 36  # 6 x 6 particles, falling or landing
        assert (row["last10_particles_over_1mm"] >= 18) == (row["last10_net_median_m"] > 1e-3)
        assert row["max_speed_max"] >= row["max_speed_last"] > 0
        # one block of 10 frames in 12: frames 0-10, i.e. the displacement at frame 10
        assert row["net10_max_m_trace"] == [pytest.approx(row["disp_max_m_10"], abs=1e-6)]
        assert row["net10_median_m_trace"] == [pytest.approx(row["disp_median_m_10"], abs=1e-6)]
    for a, st, row in zip(after, stored, res["per_scene"]):
        assert a.seed == st.seed and a.config["resumed"]["frames"] == 12
        assert np.linalg.norm(a.vertices - st.vertices, axis=1).max() == pytest.approx(row["disp_max_m_12"], abs=2e-4)


def test_make_scenes_resettles_a_stored_set(tmp_path):
    """make_scenes.py --resettle goes on from a stored set (6 x 6 towels in the air after 3 frames) with
    the net-motion rule: same seeds and ids, the drop's record kept, a settle record with the rule's
    fields as overrides, and the towels moved on (they fall)."""
    from make_scenes import main as make_scenes
    from wrinkle_jax._src.cloth.state import load_states

    sets, out = tmp_path / "tiny.npz", tmp_path / "again.npz"
    make_scenes(["--count", "2", "--batch", "2", "--particles", "6", "--max-frames", "3", "--device", "cpu",
                 "--config", '{"min_frames": 1, "rest_motion": 0.0, "take_at_rest": false}', "--out", str(sets)])
    make_scenes(["--resettle", str(sets), "--batch", "2", "--max-frames", "14", "--device", "cpu", "--out", str(out)])
    before, after = load_states(sets), load_states(out)
    assert [s.scene_id for s in after] == [s.scene_id for s in before]
    for a, b in zip(after, before):
        assert a.config["sim"] == b.config["sim"] and a.seed == b.seed
        rec = a.config["settle"]
        assert rec["overrides"] == {"max_frames": 14, "min_frames": 11, "rest_motion": 5e-4, "take_at_rest": True}
        assert 11 <= rec["frames"] <= 14 and rec["batch_frames"] <= 14
        assert a.vertices[:, 2].mean() < b.vertices[:, 2].mean() - 1e-3  # falling on
    summary = json.loads((tmp_path / "again_summary.json").read_text())
    assert summary["stored"] + len(summary["rejected_under_table"]) == 2
    assert [r["frames"] for r in summary["scenes"]] == [a.config["settle"]["frames"] for a in after]
    part = tmp_path / "part.npz"  # a part of the set: the stored towels from seed 1 on, one of them
    make_scenes(["--resettle", str(sets), "--first-seed", "1", "--count", "1", "--batch", "2", "--max-frames", "14",
                 "--device", "cpu", "--out", str(part)])
    (p,) = load_states(part)
    assert p.seed == before[1].seed == 1 and p.config["settle"]["batch"] == 1  # (another slot, so other rounding)
    assert p.vertices[:, 2].mean() < before[1].vertices[:, 2].mean() - 1e-3
    with pytest.raises(SystemExit):
        make_scenes(["--resettle", str(sets), "--first-seed", "5", "--device", "cpu", "--out", str(part)])
    rest = tmp_path / "rest.npz"  # --skip: the towels the parts made so far do not hold (seed 0 here)
    make_scenes(["--resettle", str(sets), "--skip", str(part), "--batch", "2", "--max-frames", "14",
                 "--device", "cpu", "--out", str(rest)])
    assert [t.seed for t in load_states(rest)] == [0]
    with pytest.raises(SystemExit):
        make_scenes(["--resettle", str(sets), "--skip", str(part), str(rest), "--device", "cpu", "--out", str(part)])
    with pytest.raises(SystemExit):  # --skip belongs to --resettle: alone it would be ignored
        make_scenes(["--skip", str(part), "--count", "1", "--device", "cpu", "--out", str(tmp_path / "x.npz")])
    assert not (tmp_path / "x.npz").exists()


def test_settle_check_motion_rest_frame():
    """The net-motion rest rule over a continuation: a towel that falls until frame 14 and then lies
    still is at rest from frame 24 (10 frames later), and one particle of 16 jumping at frame 25 breaks
    it for that frame only."""
    from settle_check import _motion_rest
    from wrinkle_jax._src.cloth.sim import TowelConfig

    cfg = TowelConfig(particles=4)
    q = np.zeros((31, 16, 3))
    q[:15, :, 2] = np.linspace(0.1, 0.0, 15)[:, None]
    assert _motion_rest(q, cfg) == {"motion_rest_frame": 24, "motion_rest_share_after": 1.0}
    q[25, 0, 0] = 0.01
    assert _motion_rest(q, cfg) == {"motion_rest_frame": 24, "motion_rest_share_after": pytest.approx(6 / 7)}
    # a stored config (rest_motion 0: made before the rule) is judged by today's default rule
    assert _motion_rest(q, TowelConfig(particles=4, rest_motion=0.0))["motion_rest_frame"] == 24
    q[:, :, 2] = np.linspace(0.1, 0.0, 31)[:, None]  # falling all the time
    assert _motion_rest(q, cfg)["motion_rest_frame"] is None


def test_scales_gpu_memory_rows_are_judged_only_when_the_peak_is_their_own():
    """JAX on CUDA may keep a running peak that no row can reset: a memory row that did not raise it
    reports an earlier row's peak and must come out as not measured, not as a miss."""
    import argparse

    import scales

    assert scales.gpu_peak_kind(True, 10, 5) == "device peak_bytes_in_use"
    assert scales.gpu_peak_kind(False, 10, 12).startswith("device running peak, raised by this row")
    assert scales.gpu_peak_kind(False, None, 12).startswith("device running peak, raised by this row")
    assert scales.gpu_peak_kind(False, 12, 12) == scales.RUNNING_PEAK_NOT_THIS_ROW
    row = dict(section="memory", backend="jax", voting="soft", median_s=0.1, size=(960, 1280), window=65, bins=(64, 64))
    rows = [dict(row, peak_bytes=5.7e9, peak_kind=scales.RUNNING_PEAK_NOT_THIS_ROW),
            dict(row, backend="warp", peak_bytes=1.2e9, peak_kind=scales.gpu_peak_kind(False, 1.0e9, 1.2e9)),
            dict(row, backend="numpy", peak_bytes=None, peak_kind="not measured: Warp's CUDA memory pool is off")]
    args = argparse.Namespace(device="gpu", target_size="480x640", voting="soft")
    checks = {c["target"].split(": ")[1].split(" (")[0]: c for c in scales.target_checks(rows, args)
              if c["target"].startswith("peak memory")}
    assert checks["jax"]["status"] == "not measured" and "ratio" not in checks["jax"]
    assert checks["warp"]["status"] == "pass" and checks["warp"]["ratio"] == pytest.approx(1.2e9 / 1.5e9)
    # a row without a peak (Warp's pool off: its scratch unseen) is not measured, and says why
    assert checks["numpy"]["status"] == "not measured" and "pool is off" in checks["numpy"]["note"]


def test_scales_dry_run_on_cpu(tmp_path, capsys, monkeypatch):
    """benchmarks/scales.py end to end on tiny frames: every section's rows, the ratio targets re-timed
    interleaved (their verdict from those medians, the sequential ratio beside), the memory rows judged
    at their own size, the JSON and the plot written. The window sweep runs at the targets' size and
    windows (15, 65), so its rows are measured once and the targets reuse them (compilation is the cost)."""
    import functools

    import scales

    # the interleaved blocks shortened from 0.25 s to 0.02 s of calls (still an untimed call and at
    # least one timed one each): 12 ratios x 3 rounds x 2 blocks of 0.25 s were 18 s of timing alone;
    # two rounds (a b, then b a: both orders, the medians over rounds) instead of three
    monkeypatch.setattr(scales, "interleaved", functools.partial(scales.interleaved, block_s=0.02))
    out = tmp_path / "res"
    assert scales.main(["--sections", "window,targets,memory", "--backends", "jax,warp", "--peers", "skimage",
                        "--sweep-size", "72x88", "--windows", "15,65", "--target-size", "72x88", "--memory-size", "72x88",
                        "--scenes", "masked,full",
                        "--repeats", "1", "--budget", "0.2", "--interleave", "2", "--out", str(out), "--tag", "t"]) == 0
    (js,) = out.glob("scales-cpu-t-*.json")
    assert js.with_suffix(".png").exists()
    rec = json.loads(js.read_text())
    rows = rec["rows"]
    assert {r["section"] for r in rows} == {"window", "targets", "memory"} and all("median_s" in r for r in rows)
    assert {r["window"] for r in rows if r["section"] == "window"} == {15, 65}
    # the targets' window rows are the window sweep's measurements, reused, not measured again
    assert all(r.get("reused") for r in rows
               if r["section"] == "targets" and r["window"] in (15, 65) and r["scene"] == "masked")
    ratios = [c for c in rec["targets"] if not c["target"].startswith(("peak memory", "M2"))]
    assert len(ratios) == 12  # 3 CPU targets x 2 backends x 2 scenes-or-kinds, + window and grad per backend
    # the second milestone's ratios are on the towel frame, not asked for here: not measured, not a miss
    m2 = [c for c in rec["targets"] if c["target"].startswith("M2 CPU")]
    assert len(m2) == 4 and all(c["status"] == "not measured" for c in m2)
    for c in ratios:
        assert c["interleaved_rounds"] == 2 and c["ratio"] == pytest.approx(c["interleaved_s"][0] / c["interleaved_s"][1])
        faster = "faster" in c["target"]
        assert c["status"] == ("pass" if (c["ratio"] >= c["limit"] if faster else c["ratio"] <= c["limit"]) else "miss")
    mem = {c["target"].split(": ")[1].split(" (")[0]: c for c in rec["targets"] if c["target"].startswith("peak memory")}
    assert set(mem) == {"jax", "warp"} and all("72x88 w65 64x64 hard" in c["target"] for c in mem.values())
    assert mem["jax"]["status"] == "pass"  # XLA's memory_analysis: always this program's own
    # Warp on CPU: the growth of the process's peak RSS, which has no reset; none is "not measured", never "pass"
    warp_row = next(r for r in rows if r["section"] == "memory" and r["backend"] == "warp")
    if warp_row["peak_bytes"] is None:
        assert mem["warp"]["status"] == "not measured" and "no reset" in mem["warp"]["note"]
    else:
        assert warp_row["peak_bytes"] > 0 and mem["warp"]["status"] == "pass"
    printed = capsys.readouterr().out
    assert f"wrote results (JSON) to {js}" in printed and f"wrote figure (PNG) to {js.with_suffix('.png')}" in printed
    # --interleave 0: the sequential ratios are the verdict; on the stored towel's full noisy frame (Warp
    # only: its kernels are compiled once per machine, JAX's rows would each compile)
    assert scales.main(["--sections", "targets", "--backends", "warp", "--peers", "", "--target-size", "72x80",
                        "--scenes", "towel", "--repeats", "1", "--budget", "0.1", "--interleave", "0",
                        "--out", str(out), "--tag", "s"]) == 0
    (js,) = out.glob("scales-cpu-s-*.json")
    assert not js.with_suffix(".png").exists()  # nothing to plot in a targets-only run
    rec = json.loads(js.read_text())
    assert "towel" in {r["scene"] for r in rec["rows"]} and all("median_s" in r for r in rec["rows"])
    checks = [c for c in rec["targets"] if "ratio" in c]
    assert checks and all("interleaved_rounds" not in c for c in checks)
    assert {"M2 CPU soft <= 3x hard, full frame: warp",
            "M2 CPU window 65 <= 1.3x window 15, full frame: warp"} <= {c["target"] for c in checks}


def test_scales_memory_row_without_a_peak_of_its_own_is_not_measured():
    """A peak of 0 bytes (CPU Warp: the process's peak RSS did not grow, ru_maxrss has no reset) or None is
    "not measured"; before, the 0 read as "pass"."""
    import scales

    row = dict(section="memory", backend="warp", voting="hard", median_s=0.1, size=(960, 1280), window=65,
               bins=(64, 64))
    for peak in (0, None):
        (c,) = scales.memory_checks([dict(row, peak_bytes=peak, peak_kind="not measured: no reset")])
        assert c["status"] == "not measured" and "ratio" not in c
    # a measured row is judged twice: the first milestone's 1.5 GB and the second's ("M2") 1 GB
    c, m2 = scales.memory_checks([dict(row, peak_bytes=3e8, peak_kind="process peak RSS growth")])
    assert c["status"] == "pass" and c["ratio"] == pytest.approx(0.2)
    assert m2["target"].startswith("M2 peak memory <= 1 GB") and m2["ratio"] == pytest.approx(0.3)
    (c, m2) = scales.memory_checks([dict(row, peak_bytes=1.2e9, peak_kind="process peak RSS growth")])
    assert c["status"] == "pass" and m2["status"] == "miss"


def test_scales_figure_has_no_overlapping_labels_and_no_legend_over_data():
    """Each panel's tick labels are apart, and its legend lies outside the axes (below them)."""
    import argparse

    import scales

    rows = []
    for b, f in (("jax", 1.0), ("warp", 0.5), ("skimage", 2.0)):
        rows += [dict(section="pixels", backend=b, size=(h, 4 * h // 3), median_s=f * h * h * 1e-6,
                      per_frame_s=f * h * h * 1e-6) for h in (120, 240, 480, 960)]
        rows += [dict(section="window", backend=b, window=w, median_s=f * w * 1e-3, per_frame_s=f * w * 1e-3)
                 for w in (15, 33, 65)]
        rows += [dict(section="bins", backend=b, bins=(n, n), median_s=f * 1e-2, per_frame_s=f * n * 1e-4)
                 for n in (16, 32, 64)]
    stride = {k: dict(median_time_s=0.4 / k, max_distance_px=3.0 * k) for k in (1, 2, 4, 8)}
    args = argparse.Namespace(device="cpu", voting="hard", mode="joint", grad=False, batch=1)
    fig = scales.results_figure(rows, {"pixels/jax": 1.0}, ["jax", "warp", "skimage"], stride, {"cpu": "test"}, args)
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    axes = [ax for ax in fig.axes if ax.get_legend() is not None]
    assert len(axes) == 4
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            boxes = [t.get_window_extent(r) for t in axis.get_ticklabels() if t.get_visible() and t.get_text()]
            assert all(not a.overlaps(b) for i, a in enumerate(boxes) for b in boxes[i + 1:]), ax.get_title()
    for ax in axes:
        assert not ax.get_legend().get_window_extent(r).overlaps(ax.get_window_extent(r)), ax.get_title()


def test_scales_machine_info_takes_the_commit_from_the_caller(monkeypatch):
    """On a machine whose git history is a stale copy, WRINKLE_JAX_COMMIT names the code run; what git
    said there is kept beside it."""
    import scales

    monkeypatch.delenv("WRINKLE_JAX_COMMIT", raising=False)
    plain = scales.machine_info()
    assert "git_said" not in plain
    monkeypatch.setenv("WRINKLE_JAX_COMMIT", "0123abc")
    info = scales.machine_info()
    assert info["commit"] == "0123abc" and info["dirty"] is None
    assert info["git_said"] == {"commit": plain["commit"], "dirty": plain["dirty"]}


def test_check_quality_counts_each_kind_of_site(tmp_path):
    """tools/check_quality.py on a tiny tree: one site of each kind is found, and a clean tree passes."""
    sys.path.insert(0, os.path.join(ROOT, "tools"))
    import check_quality

    lib = tmp_path / "wrinkle_jax"
    lib.mkdir()
    body = "\n".join(f"    x{i} = {i}" for i in range(85))
    (lib / "a.py").write_text(
        '"""Module doc: the soft pass took 12.5 ms on an H100 (see DESIGN.md)."""\nimport os\n\n\n'
        f"def long():\n{body}\n    return os.environ.get('X')  # 2.7x faster since 2026-12-21\n\n\n"
        "def short():\n    s = '3 ms'  # a plain string, not prose: not counted\n    return s\n")
    (tmp_path / "README.md").write_text("x" * 9000)
    (tmp_path / "benchmarks" / "results").mkdir(parents=True)
    for i in range(41):
        (tmp_path / "benchmarks" / "results" / f"r{i}.json").write_text("{}")
    report = check_quality.measure(tmp_path, duplicates=False)
    assert [s.split(" ")[1] for s in report["long_functions"]] == ["long"]
    assert report["environment_sites"] == ["wrinkle_jax/a.py:91"]
    assert [s.split(":")[1] for s in report["lab_note_lines"]] == ["1", "91"]
    assert [s.split(":")[1] for s in report["outside_references"]] == ["1"]
    assert report["readme_bytes"] == 9000 and report["results_files"] == 41
    verdicts = {k: ok for k, _, _, ok in check_quality.verdicts(report)}
    assert verdicts == {"big_files": True, "long_functions": False, "environment_sites": True,  # one env site allowed
                        "lab_note_lines": True, "outside_references": False, "readme_bytes": False,
                        "results_files": False}
    (lib / "a.py").write_text('"""Clean: decisions only, see `python benchmarks/scales.py`."""\n')
    (tmp_path / "README.md").write_text("short")
    for i in range(41):
        (tmp_path / "benchmarks" / "results" / f"r{i}.json").unlink()
    assert all(ok for *_, ok in check_quality.verdicts(check_quality.measure(tmp_path, duplicates=False)))


@pytest.mark.parametrize("backend", ["numpy", "warp"])
def test_pipeline_two_stages_make_the_wrinkledness_map(backend):
    """The 'normals + entropy' row is the floor of the 'wrinkledness batch' row only if both make one map
    (angle_entropy's default polar cap is 0, wrinkledness's 5 degrees: without it they differ)."""
    import wrinkle_jax as wj
    from _pipeline import _two_stages, check_same_map, map_difference

    sc = wj.sample_scene("default", seed=0, shape=(48, 64))
    depth = np.stack([sc.depth] * 2)
    check_same_map(wj, depth, sc.intrinsics, backend)
    n = wj.estimate_normals(depth, intrinsics=sc.intrinsics, backend=backend)
    plain = np.asarray(wj.angle_entropy(*wj.normal_angles(n, backend=backend), backend=backend))
    whole = np.asarray(wj.wrinkledness(depth, intrinsics=sc.intrinsics, backend=backend))
    assert map_difference(plain, whole) is not None  # the cap matters beyond rounding: the check can fail
    w = np.asarray(whole, dtype=np.float64)
    assert map_difference(w + 1e-6, w) is None  # float32 rounding passes
    moved = w.copy()
    moved.flat[: int(0.04 * moved.size)] += 0.01  # 4 % of the pixels moved a vote: more than rounding
    assert map_difference(moved, w) is not None
    holes = w.copy()
    holes.flat[0] = np.nan
    assert map_difference(holes, w) is not None
    np.testing.assert_array_equal(np.asarray(_two_stages(wj, depth, sc.intrinsics, backend)), whole)


def _physics_run(folder, family, verdicts, *, stability=False):
    """A tiny evaluate_families.py --physics --out folder: verdicts = {(scene, strategy): (label, physics, pixel)}."""
    from wrinkle_jax._src.report import write_rows

    folder.mkdir()
    rows = [dict(scene_id=s, family=family, strategy=k, success_label=lab, success_physics=phy,
                 seconds=0.3 if k == "graspability" else 0.1)
            for (s, k), (lab, phy, _) in verdicts.items()]
    write_rows(rows, folder / "families-rows.csv")
    grasps = [dict(r, pixel=list(verdicts[(r["scene_id"], r["strategy"])][2]), reason=None if r["success_physics"]
                   else "empty hand", physics_seconds=2.0, **({"agreement": 0.9} if stability else {}))
              for r in rows]
    (folder / "families-grasps.json").write_text(json.dumps(grasps))
    physics = dict(hand="three_finger", grasps=len(rows), simulated=len(rows), physics_s=2.0 * len(rows),
                   s_per_grasp=2.0, stability=[dict(family=family, strategy="highest", grasps=1, agreement=0.9,
                                                    fully_stable=0)] if stability else [])
    (folder / "families-report.json").write_text(json.dumps(dict(families=[family], command=f"run {family}",
                                                                 physics=physics)))
    return folder


def test_physics_results_into_writes_a_stability_entry_under_an_existing_key(tmp_path):
    from physics_results import build, load_run, main

    a = {("a0", "highest"): (False, False, (1, 1)), ("a1", "highest"): (True, True, (3, 3))}
    results = tmp_path / "r.json"
    results.write_text(json.dumps(dict(other=1, plain=build([load_run(_physics_run(tmp_path / "a", "fa", a))],
                                                              machine="m", commit="c"))))
    s = _physics_run(tmp_path / "s", "fa", {("a1", "highest"): (True, True, (3, 3))}, stability=True)
    grasps = json.loads((s / "families-grasps.json").read_text())
    grasps[0]["perturbed"] = [dict(name="shift x+", success=True, reason=None),
                              dict(name="tilt +x", success=False, reason="dropped")]
    (s / "families-grasps.json").write_text(json.dumps(grasps))
    main(["--stability", str(s), "--machine", "m2", "--commit", "c2", "--into", f"{results}:plain/stability_more"])
    whole = json.loads(results.read_text())
    entry = whole["plain"]["stability_more"]
    assert whole["other"] == 1 and entry["commit"] == "c2" and entry["nominal_vs_runs"]["physics_agree"] == 1
    assert entry["table"][0]["by_kind"] == {"shift": 1.0, "tilt": 0.0}
    assert entry["grasps"][0]["perturbed"][1] == dict(name="tilt +x", success=False, reason="dropped")
    for bad in ([f"{results}:stability_more"], [f"{results}:nothing/x"], [f"{tmp_path / 'no.json'}:plain/x"],
                [f"{results}:plain/stability_more"], [f"{results}:plain/grasps"], [f"{results}:plain/"]):
        with pytest.raises(SystemExit):
            main(["--stability", str(s), "--machine", "m", "--commit", "c", "--into", *bad])
    # with run folders: the whole result as a new entry, here at the top level; never over a stored one
    main([str(tmp_path / "a"), "--machine", "m3", "--commit", "c3", "--into", f"{results}:again"])
    whole = json.loads(results.read_text())
    assert whole["again"]["commit"] == "c3" and whole["again"]["grasps"] == whole["plain"]["grasps"]
    assert whole["plain"]["stability_more"] == entry and whole["other"] == 1
    for bad in ([f"{results}:again"], [f"{results}:x", "--out", str(tmp_path / "o.json")]):
        with pytest.raises(SystemExit):
            main([str(tmp_path / "a"), "--machine", "m", "--commit", "c", "--into", *bad])


def test_physics_results_pools_stability_entries_and_replaces_only_when_asked(tmp_path):
    from physics_results import build, load_run, main

    a = {("a0", "highest"): (False, False, (1, 1)), ("a1", "highest"): (True, True, (3, 3))}
    results = tmp_path / "r.json"
    results.write_text(json.dumps(dict(plain=build([load_run(_physics_run(tmp_path / "a", "fa", a))],
                                                   machine="m", commit="c"))))
    for name, scene, agree in (("one", "a0", 0.5), ("two", "a1", 1.0)):
        s = _physics_run(tmp_path / name, "fa", {(scene, "highest"): a[(scene, "highest")]}, stability=True)
        grasps = json.loads((s / "families-grasps.json").read_text())
        grasps[0]["agreement"] = agree
        (s / "families-grasps.json").write_text(json.dumps(grasps))
        main(["--stability", str(s), "--machine", "m", "--commit", "c", "--into", f"{results}:plain/{name}"])
    main(["--pool-stability", "one", "two", "--machine", "m", "--commit", "c", "--into", f"{results}:plain/all"])
    pooled = json.loads(results.read_text())["plain"]["all"]
    assert pooled["grasps"] == 2 and pooled["pooled"] == ["one", "two"]
    rows = {r["family"]: r for r in pooled["table"]}
    assert rows["fa"]["agreement"] == 0.75 and rows["fa"]["fully_stable"] == 1
    with pytest.raises(SystemExit):  # a taken name, an entry that is not there, a scene in two entries
        main(["--pool-stability", "one", "--machine", "m", "--commit", "c", "--into", f"{results}:plain/all"])
    with pytest.raises(SystemExit):
        main(["--pool-stability", "one", "three", "--machine", "m", "--commit", "c", "--into", f"{results}:plain/x"])
    with pytest.raises(SystemExit):  # a plain runs' entry is not a stability entry
        main(["--pool-stability", "plain", "--machine", "m", "--commit", "c", "--into", f"{results}:x"])
    with pytest.raises(ValueError):
        main(["--pool-stability", "one", "one", "--machine", "m", "--commit", "c", "--into", f"{results}:plain/x"])
    main(["--pool-stability", "one", "--machine", "m", "--commit", "c2", "--into", f"{results}:plain/all", "--replace"])
    pooled = json.loads(results.read_text())["plain"]["all"]
    assert pooled["grasps"] == 1 and pooled["commit"] == "c2" and pooled["table"][0]["agreement"] == 0.5


def test_physics_results_pools_runs_and_pairs_an_earlier_file(tmp_path):
    from physics_results import build, load_run

    a = {("a0", "highest"): (False, False, (1, 1)), ("a0", "graspability"): (True, True, (2, 2)),
         ("a1", "highest"): (False, False, (3, 3)), ("a1", "graspability"): (True, True, (4, 4))}
    b = {("b0", "highest"): (True, True, (5, 5)), ("b0", "graspability"): (True, False, (6, 6))}
    runs = [load_run(_physics_run(tmp_path / "a", "fa", a)), load_run(_physics_run(tmp_path / "b", "fb", b))]
    stab = [load_run(_physics_run(tmp_path / "s", "fa", {("a0", "highest"): (False, False, (1, 1))}, stability=True)),
            load_run(_physics_run(tmp_path / "t", "fb", {("b0", "highest"): (True, True, (5, 5))}, stability=True))]
    earlier = {"commit": "old", "grasps": {"fa": [
        dict(family="fa", scene_id="a0", strategy="graspability", pixel=[2, 2], label=True, physics=False),  # differs
        dict(family="fa", scene_id="a1", strategy="highest", pixel=[3, 3], label=False, physics=False),  # agrees
        dict(family="fa", scene_id="a1", strategy="graspability", pixel=[9, 9], label=True, physics=True),  # moved
        dict(family="fz", scene_id="z0", strategy="highest", pixel=[0, 0], label=True, physics=True)]}}  # unpaired
    out = build(runs, stability=stab, earlier=earlier, machine="m", commit="c")
    fa, fb, pooled = out["summary"]["fa"], out["summary"]["fb"], out["summary"]["all"]
    assert fa["per_strategy"]["graspability"]["physics"] == 2 and fa["per_strategy"]["highest"]["physics"] == 0
    assert fa["per_strategy"]["graspability"]["vs_highest"]["a_only"] == 2
    assert fb["agree"] == 1 and fb["grasps"] == 2 and fb["physics"]["s_per_grasp"] == 2.0
    assert pooled["scenes"] == 3 and pooled["per_strategy"]["graspability"]["physics"] == 2
    assert pooled["per_strategy"]["highest"]["vs_graspability"]["b_only"] == 2  # a0, a1: only graspability
    assert [pooled["per_strategy"][k]["seconds_median"] for k in ("highest", "graspability")] == [0.1, 0.3]
    assert pooled["physics"]["simulated"] == 6 and out["command"] == ["run fa", "run fb"]
    cmp = out["compare_with_earlier"]
    assert (cmp["pairs"], cmp["same_pixel"], cmp["physics_agree"], cmp["unpaired_earlier"]) == (3, 2, 1, 1)
    assert [(d["scene_id"], d["earlier"]["physics"], d["later"]["physics"]) for d in cmp["physics_differ"]] == [
        ("a0", False, True)]
    st = out["stability"]  # the --stability runs pooled: a row per family and one over all
    assert st["nominal_vs_runs"]["physics_agree"] == 2 and st["command"] == ["run fa", "run fb"]
    assert [(t["family"], t["grasps"], t["agreement"]) for t in st["table"]] == [
        ("all", 2, 0.9), ("fa", 1, 0.9), ("fb", 1, 0.9)]
    assert st["s_per_grasp"] == 2.0 and [g["family"] for g in st["grasps"]] == ["fa", "fb"]
    with pytest.raises(ValueError, match="more than one --stability run"):
        build(runs, stability=stab + stab[:1], machine="m", commit="c")
    with pytest.raises(ValueError, match="more than one run"):
        build(runs + runs[:1], machine="m", commit="c")
    assert out["hand"] == "three_finger"  # named, so evaluate_families.py --resume-from can check it
    jaw = tmp_path / "j"
    _physics_run(jaw, "fj", {("j0", "highest"): (True, True, (7, 7))})
    rep = json.loads((jaw / "families-report.json").read_text())
    rep["physics"]["hand"] = "parallel_jaw"
    (jaw / "families-report.json").write_text(json.dumps(rep))
    with pytest.raises(ValueError, match="give runs of one hand"):
        build(runs + [load_run(jaw)], machine="m", commit="c")
    (tmp_path / "b" / "families-grasps.json").unlink()
    with pytest.raises(ValueError, match="lacks"):
        load_run(tmp_path / "b")


def test_trace_summary_counts_device_busy_time_and_own_python_time(tmp_path):
    """tools/select_grasp_profile.py --trace: a device's busy time is the union of its events inside the
    call (overlaps once, gaps not), its ops are summed by name, and a Python function's own time leaves out
    its callees'."""
    import gzip

    sys.path.insert(0, os.path.join(ROOT, "tools"))
    import select_grasp_profile as sgp

    lib = sorted(sgp._library_functions())  # "file.py:line" of the library's functions
    top, pick = next(n for n in lib if n.startswith("grasp.py:")), next(n for n in lib if n.startswith("strategies.py:"))
    assert "array.py:615" not in lib

    def x(pid, tid, ts, dur, name):
        return dict(ph="X", pid=pid, tid=tid, ts=ts, dur=dur, name=name)

    events = [dict(ph="M", pid=1, name="process_name", args=dict(name="/host:CPU")),
              dict(ph="M", pid=1, tid=7, name="thread_name", args=dict(name="python")),
              dict(ph="M", pid=2, name="process_name", args=dict(name="/device:GPU:0")),
              x(1, 7, 0, 1000, f"${top} select_grasp"),     # the call: 1 ms
              x(1, 7, 0, 50, "$x.py:1 first"),               # a child at its parent's start
              x(1, 7, 50, 50, "$x.py:2 second"),             # a sibling where the first ends
              x(1, 7, 100, 600, f"${pick} scores"),
              x(1, 7, 200, 300, "$array.py:615 _value"),
              x(1, 7, 2000, 100, "$select_grasp_profile.py:86 call"),  # not the library's: outside the call
              x(2, 9, 100, 200, "fusion"), x(2, 9, 250, 100, "fusion"),  # overlapping: 250 us busy
              x(2, 9, 600, 100, "entropy_kernel"),
              x(2, 9, 5000, 100, "later")]                      # after the call: not counted
    folder = tmp_path / "plugins" / "profile" / "run"
    folder.mkdir(parents=True)
    with gzip.open(folder / "vm.trace.json.gz", "wt") as f:
        json.dump({"traceEvents": events}, f)
    s = sgp._trace_summary(str(tmp_path))
    assert s["span_ms"] == 1.0
    gpu = s["devices"]["/device:GPU:0"]
    assert gpu["busy_ms"] == pytest.approx(0.35) and gpu["events"] == 3
    assert gpu["ops_ms"] == {"fusion": 0.3, "entropy_kernel": 0.1} and gpu["after_call_ms"] == 0.1
    assert s["python_self_ms"] == {f"{top} select_grasp": 0.3, f"{pick} scores": 0.3, "array.py:615 _value": 0.3,
                                   "x.py:1 first": 0.05, "x.py:2 second": 0.05}
    # the library's functions only, by file and def line (array.py is jax's)
    assert s["python_inclusive_ms"] == {f"{top} select_grasp": 1.0, f"{pick} scores": 0.6}
