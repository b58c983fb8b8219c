"""Sweeps resume right (issue 33): rows keyed by frame shape and scene content, one writer per table, clear
errors for bad counts, a chosen grid, window labels in the pixels used, and a run without Warp."""
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from wrinkle_jax import sweep
from wrinkle_jax._src import sweep_table

ROOT = Path(__file__).resolve().parents[1]
SETTINGS = [dict(strategy="highest"), dict(label="w5", strategy="wrinkledness", window=5, bins=8, backend="numpy")]
# Makes `import warp` fail in a subprocess as in an install without the warp extra (a real import error,
# raised by the import system itself; nothing of the package is patched).
NO_WARP = textwrap.dedent("""
    import sys
    class _NoWarp:
        def find_spec(self, name, path=None, target=None):
            if name == "warp" or name.startswith("warp."):
                raise ImportError("No module named 'warp'", name="warp")
    sys.meta_path.insert(0, _NoWarp())
""")


def _items(shape, names=("center_wrinkle", "high_flat")):
    return sweep.sample_scene_items(names, seeds=[0], shape=shape)


def _keys(rows):
    return sorted((r["setting_id"], r["scene_id"], r["shape"]) for r in rows)


def test_resume_does_not_reuse_rows_of_another_frame_shape(tmp_path):
    out = tmp_path / "t.csv"
    big = sweep.run_sweep(_items((60, 80)), SETTINGS, out=out, progress=False, warmup=False)
    small = sweep.run_sweep(_items((50, 80)), SETTINGS, out=out, progress=False, warmup=False)
    fresh = sweep.run_sweep(_items((50, 80)), SETTINGS, progress=False, warmup=False)
    assert {r["shape"] for r in big} == {"60x80"} and {r["shape"] for r in small} == {"50x80"}
    assert sweep.comparable(small) == sweep.comparable(fresh)
    assert len(sweep.read_results(out)) == len(big) + len(small)  # both kept in the file, each returned alone
    again = sweep.run_sweep(_items((60, 80)), SETTINGS, out=out, progress=False, warmup=False)
    assert sweep.comparable(again) == sweep.comparable(big)
    assert len(sweep.read_results(out)) == len(big) + len(small)  # nothing recomputed


def test_resume_does_not_reuse_rows_of_a_scene_whose_content_changed(tmp_path):
    base = _items((60, 80), names=("center_wrinkle",))[0]
    same = dict(rgb=base.rgb, intrinsics=base.intrinsics, mask=base.mask, judge=base.judge)
    a = sweep.SceneItem("scene", depth=base.depth, **same)
    shifted = np.roll(base.depth, 15, axis=1)
    b = sweep.SceneItem("scene", depth=shifted, **same)
    assert a.content_hash != b.content_hash and len(a.content_hash) == 12
    out = tmp_path / "t.csv"
    ra = sweep.run_sweep([a], SETTINGS[:1], out=out, progress=False, warmup=False)
    rb = sweep.run_sweep([b], SETTINGS[:1], out=out, progress=False, warmup=False)
    fresh = sweep.run_sweep([sweep.SceneItem("scene", depth=shifted, **same)], SETTINGS[:1], progress=False)
    assert ra[0]["scene_hash"] != rb[0]["scene_hash"]
    assert (rb[0]["row"], rb[0]["col"]) == (fresh[0]["row"], fresh[0]["col"]) != (ra[0]["row"], ra[0]["col"])


def test_schema_version_is_part_of_the_key(tmp_path, monkeypatch):
    out = tmp_path / "t.csv"
    sweep.run_sweep(_items((60, 80)), SETTINGS[:1], out=out, progress=False, warmup=False)
    monkeypatch.setattr(sweep_table, "SCHEMA_VERSION", sweep_table.SCHEMA_VERSION + 1)
    from wrinkle_jax._src import sweep as impl

    monkeypatch.setattr(impl, "SCHEMA_VERSION", sweep_table.SCHEMA_VERSION)
    rows = sweep.run_sweep(_items((60, 80)), SETTINGS[:1], out=out, progress=False, warmup=False)
    assert {r["schema"] for r in rows} == {sweep_table.SCHEMA_VERSION}
    assert len(sweep.read_results(out)) == 2 * len(rows)


def test_a_table_with_repeated_and_torn_rows_resumes_without_crashing(tmp_path):
    """What two unlocked writers left behind before: rows twice over and a torn row mid-file."""
    out = tmp_path / "t.csv"
    full = sweep.run_sweep(_items((60, 80)), SETTINGS, out=out, progress=False, warmup=False)
    lines = out.read_text().splitlines(keepends=True)
    out.write_text("".join(lines[:2] + [lines[2][:25] + "\n"] + lines[1:] + lines[1:]))
    again = sweep.run_sweep(_items((60, 80)), SETTINGS, out=out, progress=False, warmup=False)
    assert sweep.comparable(again) == sweep.comparable(full)


def test_hex_digests_are_read_back_as_text(tmp_path):
    out = tmp_path / "t.csv"
    cols = ["setting_id", "scene_id", "scene_hash", "row"]
    out.write_text(",".join(cols) + "\n" + "1234567e10,42,12e456789012,3\n")
    (r,) = sweep.read_results(out)
    assert r == dict(setting_id="1234567e10", scene_id="42", scene_hash="12e456789012", row=3)


def _hold_lock(path):
    """A process that holds the table's lock (as a running sweep does) until it is killed."""
    code = (f"import sys, time; from pathlib import Path; from wrinkle_jax._src import sweep_table as t; "
            f"t._acquire(Path({str(path)!r})); print('held', flush=True); time.sleep(60)")
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "held"
    return p


def test_a_second_process_on_the_same_table_is_refused_until_the_first_dies(tmp_path):
    out = tmp_path / "t.csv"
    holder = _hold_lock(out)
    try:
        with pytest.raises(sweep_table.SweepLocked, match=f"being written by another sweep \\(process {holder.pid}\\)"):
            sweep.run_sweep(_items((60, 80)), SETTINGS[:1], out=out, progress=False)
        assert not out.exists()
        cmd = [sys.executable, "-m", "wrinkle_jax.sweep", "--scenes", "sample", "--seeds", "1", "--limit", "1",
               "--shape", "60", "80", "--backend", "numpy", "--grid", "strategy=highest", "--out", str(out)]
        r = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path)
        assert r.returncode == 1 and "being written by another sweep" in r.stderr
        assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    finally:
        holder.send_signal(signal.SIGKILL)  # no clean-up runs: the kernel drops the flock with the process
        holder.wait()
    rows = sweep.run_sweep(_items((60, 80)), SETTINGS[:1], out=out, progress=False)
    assert len(rows) == 2 and not sweep_table.lock_path(out).exists()


@pytest.mark.parametrize("args, flag", [
    (["--limit", "-1"], "--limit"), (["--limit", "0"], "--limit"), (["--batch-size", "0"], "--batch-size"),
    (["--shape", "0", "0"], "--shape"), (["--limit", "x"], "--limit"), (["--grid", "window"], "--grid"),
    (["--grid", "window=5", "window=7"], "twice"),
])
def test_bad_counts_and_grids_are_clear_errors(args, flag, tmp_path):
    cmd = [sys.executable, "-m", "wrinkle_jax.sweep", "--scenes", "sample", "--backend", "numpy",
           "--out", str(tmp_path / "t.csv")] + args
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert flag in r.stderr.splitlines()[-1] and "Traceback" not in r.stderr
    assert not (tmp_path / "t.csv").exists()


def test_batch_size_zero_in_the_api_names_the_option():
    with pytest.raises(ValueError, match="batch_size"):
        sweep.run_sweep(_items((60, 80)), SETTINGS[:1], progress=False, devices=1, batch_size=0)


def test_grid_option_and_window_labels(tmp_path):
    assert sweep.parse_grid(["window=9,17", "voting=hard,soft"], backend="jax") == sweep.grid(
        window=(9, 17), voting=("hard", "soft"), strategy="wrinkledness", backend="jax")
    assert sweep.parse_grid(["joint=true,false", "temperature=0.5"]) == sweep.grid(
        joint=(True, False), temperature=0.5, strategy="wrinkledness")
    labels = [s["label"] for s in sweep.default_grid((120, 160))]
    assert "2D hard w3 (w15 at 480x640)" in labels and "2D hard w17 (w65 at 480x640)" in labels
    assert "2D hard w65" in [s["label"] for s in sweep.default_grid((480, 640))]
    for s in sweep.default_grid((120, 160)):
        assert s["label"].split()[2] == f"w{s['window']}"
    out = tmp_path / "g.csv"
    cmd = [sys.executable, "-m", "wrinkle_jax.sweep", "--scenes", "sample", "--seeds", "1", "--limit", "1",
           "--shape", "60", "80", "--backend", "numpy", "--grid", "window=5,7", "voting=hard,soft", "bins=8",
           "--out", str(out), "--no-progress"]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    rows = sweep.read_results(out)
    assert sorted((x["window"], x["voting"]) for x in rows) == [(5, "hard"), (5, "soft"), (7, "hard"), (7, "soft")]
    assert {x["backend"] for x in rows} == {"numpy"} and {x["bins"] for x in rows} == {8}


def _no_warp_run(module, args, cwd):
    code = NO_WARP + f"import runpy; sys.argv = [{module!r}] + {list(args)!r}; " \
                     f"runpy.run_module({module!r}, run_name='__main__')"
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=cwd)


def test_sweep_without_warp_uses_jax_and_says_so(tmp_path):
    r = _no_warp_run("wrinkle_jax.sweep", ["--seeds", "1", "--limit", "1", "--shape", "60", "80",
                                           "--grid", "window=5", "bins=8", "--no-progress"], tmp_path)
    assert r.returncode == 0, r.stderr
    assert "warp not installed: using backend jax" in r.stderr
    assert "warp not installed: using --scenes sample" in r.stderr
    rows = sweep.read_results(tmp_path / "wrinkle-jax-results" / "sweep-sample-60x80-jax.csv")
    assert len(rows) == 1 and rows[0]["backend"] == "jax" and rows[0]["error"] is None
    for args, what in ((["--backend", "warp"], "--backend warp"), (["--scenes", "default"], "--scenes default")):
        r = _no_warp_run("wrinkle_jax.sweep", args + ["--out", str(tmp_path / "x.csv")], tmp_path)
        assert r.returncode == 2 and what in r.stderr and "pip install 'wrinkle-jax[warp]'" in r.stderr
        assert "Traceback" not in r.stderr and not (tmp_path / "x.csv").exists()


def test_evaluate_without_warp_uses_jax_or_refuses_and_leaves_nothing(tmp_path):
    out = tmp_path / "ev"
    r = _no_warp_run("wrinkle_jax.evaluate", ["--scenes", "default", "--out", str(out)], tmp_path)
    assert r.returncode == 2 and "pip install 'wrinkle-jax[warp]'" in r.stderr and "Traceback" not in r.stderr
    assert not out.exists() or not any(out.iterdir())  # no header-only table
    t0 = time.perf_counter()
    r = _no_warp_run("wrinkle_jax.evaluate", ["--seeds", "1", "--limit", "1", "--shape", "60", "80", "--strategies",
                                              "highest", "centroid", "--no-cases", "--out", str(out)], tmp_path)
    assert r.returncode == 0, r.stderr
    assert "warp not installed: using backend jax" in r.stderr and time.perf_counter() - t0 < 120
    names = sorted(p.name for p in out.iterdir())
    assert names == ["evaluation-sample-60x80-summary.json", "evaluation-sample-60x80.csv",
                     "evaluation-sample-60x80.json", "evaluation-sample-60x80.md", "evaluation-sample-60x80.png"]
    assert len(sweep.read_results(out / "evaluation-sample-60x80.csv")) == 2
