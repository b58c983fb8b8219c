"""The benchmark scripts' shared parts: the task runner of make_scenes.py / grasp_check.py, and a tiny
scene-set run of make_scenes.py through its command line (two worker processes, a budget)."""
import json
import math
import os
import subprocess
import sys
import time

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
    # the first `workers` tasks start before the budget is spent; none after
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
