"""The sweep runner: grid, tidy table, resume after interruption, the batched pick, sharding across forced
host devices and the grid across two jax.distributed processes on loopback."""
import csv
import inspect
import json
import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import wrinkle_jax as wj
from wrinkle_jax import sweep
from wrinkle_jax._src import sweep as _sw
from wrinkle_jax._src.progress import Progress

from tolerances import ENTROPY

SHAPE = (60, 80)
ROOT = Path(__file__).resolve().parents[1]
# Small but real settings: the baselines and the paper's measure on the NumPy reference.
SETTINGS = [
    dict(strategy="highest"),
    dict(strategy="centroid", mask="true"),
    dict(label="w5 hard", strategy="wrinkledness", window=5, bins=8, backend="numpy"),
    dict(label="w5 soft 1D", strategy="wrinkledness", window=5, bins=8, voting="soft", joint=False, backend="numpy"),
]


def items(n_seeds=1, names=("center_wrinkle", "corner_wrinkle", "high_flat")):
    return sweep.sample_scene_items(names, seeds=range(n_seeds), shape=SHAPE)


def test_public_module_exports_the_runner():
    assert sweep.__all__ == _sw.__all__
    missing = [n for n in sweep.__all__ if getattr(sweep, n, None) is not getattr(_sw, n)]
    assert not missing, missing


def test_grid_is_the_cartesian_product_and_ids_are_stable():
    g = sweep.grid(strategy="wrinkledness", window=(5, 9), voting=["hard", "soft"])
    assert g == [dict(strategy="wrinkledness", window=5, voting="hard"),
                 dict(strategy="wrinkledness", window=5, voting="soft"),
                 dict(strategy="wrinkledness", window=9, voting="hard"),
                 dict(strategy="wrinkledness", window=9, voting="soft")]
    a = dict(window=5, strategy="wrinkledness")
    assert sweep.setting_id(a) == sweep.setting_id(dict(strategy="wrinkledness", window=5, label="x"))
    assert sweep.setting_id(a) != sweep.setting_id(dict(a, window=7))
    assert [sweep.scale_window(w, (240, 320)) for w in (15, 33, 65)] == [7, 17, 33]
    assert [sweep.scale_window(w, (480, 640)) for w in (15, 33, 65)] == [15, 33, 65]
    d = sweep.default_grid((240, 320))
    assert len(d) == 12 and len({sweep.setting_id(s) for s in d}) == 12


@pytest.mark.parametrize("bad, match", [
    ([], "settings is empty"),
    ([dict(strategy="nope")], "strategy must be one of"),
    ([dict(mask="paint")], "'mask' must be one of"),
    ([dict(window=5), dict(window=5, label="again")], "same setting twice"),
    ([dict(depth=1)], "is the scene's"),
    ([dict(score=1)], "clash with result columns"),
])
def test_bad_settings_are_rejected(bad, match):
    with pytest.raises(ValueError, match=match):
        sweep.run_sweep(items(), bad, progress=False)


def test_table_rows_columns_and_sidecar(tmp_path):
    out = tmp_path / "t.csv"
    rows = sweep.run_sweep(items(), SETTINGS, out=out, progress=False)
    assert len(rows) == 3 * len(SETTINGS)
    with open(out, newline="") as f:
        header = next(csv.reader(f))
    assert header[:3] == ["setting_id", "setting_index", "label"]
    for col in ("strategy", "window", "bins", "voting", "joint", "backend", "mask", "scene_id", "row", "col",
                "success", "distance_px", "distance_m", "time_s", "version"):
        assert col in header
    back = sweep.read_results(out)
    assert [(r["setting_id"], r["scene_id"]) for r in back] == [(r["setting_id"], r["scene_id"]) for r in rows]
    r = back[0]
    assert isinstance(r["success"], bool) and isinstance(r["row"], int) and r["version"] == wj.__version__
    assert all(r["time_s"] > 0 for r in back)
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["version"] == wj.__version__ and len(meta["settings"]) == len(SETTINGS)
    # the rows are select_grasp's own choices, judged against the scene's ground truth
    it = items()[2]
    g = wj.select_grasp(it.depth, rgb=it.rgb, intrinsics=it.intrinsics, strategy="highest")
    row = next(x for x in back if x["scene_id"] == it.scene_id and x["strategy"] == "highest")
    assert (row["row"], row["col"]) == g.pixel
    assert row["success"] == it.judge(g.pixel)["success"]
    # high_flat: the highest point is the plateau, which is not the wrinkle
    assert row["success"] is False and row["distance_px"] > 10


class _Interrupt:
    """A scene set whose k-th scene interrupts the sweep (as Ctrl-C would) the first time it loads."""

    def __init__(self, base, k):
        self.base, self.k, self.loads = base, k, []

    def items(self):
        out = []
        for i, it in enumerate(self.base):
            def factory(i=i, it=it):
                self.loads.append(it.scene_id)
                if i == self.k and self.k >= 0:
                    self.k = -1
                    raise KeyboardInterrupt
                return {key: it._get(key) for key in ("depth", "rgb", "intrinsics", "mask", "judge")}
            out.append(sweep.SceneItem(it.scene_id, factory=factory, fingerprint=it._fingerprint,
                                       shape=it.frame_shape))
        return out


def test_interrupted_sweep_resumes_where_it_stopped(tmp_path):
    full = sweep.run_sweep(items(), SETTINGS, progress=False, warmup=False)
    out = tmp_path / "r.csv"
    src = _Interrupt(items(), k=2)
    with pytest.raises(KeyboardInterrupt):
        sweep.run_sweep(src.items(), SETTINGS, out=out, progress=False, warmup=False)
    assert len(sweep.read_results(out)) == 2 * len(SETTINGS)
    src.loads.clear()
    resumed = sweep.run_sweep(src.items(), SETTINGS, out=out, progress=False, warmup=False)
    assert src.loads == [items()[2].scene_id]  # finished scenes are not loaded (rendered) again
    assert sweep.comparable(resumed) == sweep.comparable(full)
    # a row torn by the interruption is recomputed, not kept
    raw = out.read_bytes()
    out.write_bytes(raw[: raw.rfind(b"\n", 0, len(raw) - 1) + 20])
    with pytest.warns(RuntimeWarning, match="incomplete last line"):
        assert len(sweep.read_results(out)) == len(full) - 1
    with pytest.warns(RuntimeWarning, match="incomplete last line"):
        again = sweep.run_sweep(items(), SETTINGS, out=out, progress=False, warmup=False)
    assert sweep.comparable(again) == sweep.comparable(full)
    assert out.read_bytes().count(b"\n") == 1 + len(full)
    with pytest.raises(ValueError, match="other columns"):
        sweep.run_sweep(items(), [dict(strategy="highest", top_k=2)], out=out, progress=False)


def test_progress_line_counts_rate_and_eta_and_is_silent_off_a_terminal(capsys):
    bar = Progress(10, "sweep", enabled="always", unit="rows")
    for _ in range(10):
        bar.update(1)
    bar.close()
    err = capsys.readouterr().err
    assert "sweep: 1/10 rows (10 %)" in err and "sweep: 10/10 rows (100 %)" in err
    assert "rows/s" in err and "ETA" in err
    quiet = Progress(10, "sweep", enabled=True, unit="rows")  # stderr is not a terminal under pytest
    for _ in range(10):
        quiet.update(1)
    quiet.close()
    assert capsys.readouterr().err == ""
    with pytest.raises(ValueError, match="progress must be"):
        Progress(10, "sweep", enabled="yes")


def test_pick_defaults_match_select_grasp():
    sig = inspect.signature(wj.select_grasp).parameters
    for k, v in _sw._PICK_DEFAULTS.items():
        assert sig[k].default == v, k


@pytest.mark.parametrize("opts, pick", [
    (dict(window=9, bins=16), {}),
    (dict(window=7, bins=8, voting="soft", stride=2), {}),
    (dict(window=7, bins=8, stride=3), dict(margin=0, top_k=2, nms_radius=4)),
    (dict(window=5, bins=8, joint=False), dict(margin=6, top_k=1)),
])
def test_batched_pick_equals_select_grasp(opts, pick):
    for it in items(names=("default", "two_layers")):
        mask = sweep.cloth_mask(it, "rgb")
        w = wj.wrinkledness(it.depth, intrinsics=it.intrinsics, mask=mask, **opts)
        px, pt, score = sweep.pick_grasp(w, it.depth, mask, it.intrinsics, stride=opts.get("stride", 1),
                                         window=opts["window"], **pick)
        g = wj.select_grasp(it.depth, rgb=it.rgb, intrinsics=it.intrinsics, strategy="wrinkledness", **opts, **pick)
        assert px == g.pixel and pt == g.point and score == g.score


def test_cli_writes_under_the_current_directory_unless_out_is_given(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    args = ["--scenes", "sample", "--seeds", "1", "--limit", "1", "--shape", "60", "80", "--backend", "numpy",
            "--no-progress"]
    assert sweep.main(args) == 0
    written = sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*") if p.is_file())
    assert written == ["wrinkle-jax-results/sweep-sample-60x80-numpy.csv",
                       "wrinkle-jax-results/sweep-sample-60x80-numpy.json"]
    default = sweep.read_results(tmp_path / written[0])
    assert len(default) == len(sweep.default_grid((60, 80)))
    assert sweep.main(args + ["--out", str(tmp_path / "elsewhere" / "t.csv")]) == 0
    assert sweep.comparable(sweep.read_results(tmp_path / "elsewhere" / "t.csv")) == sweep.comparable(default)
    assert "12 rows" in capsys.readouterr().out


def test_distributed_setup_comes_from_arguments_not_the_environment(monkeypatch):
    import jax

    calls = []
    monkeypatch.setattr(jax.distributed, "initialize", lambda **kw: calls.append(kw))
    for k, v in (("WRINKLE_COORDINATOR", "10.0.0.1:1234"), ("WRINKLE_NUM_PROCESSES", "8"),
                 ("WRINKLE_PROCESS_ID", "3")):
        monkeypatch.setenv(k, v)
    sweep.init_distributed()
    sweep.init_distributed("127.0.0.1:5000", "2", 1, initialization_timeout=5)
    assert calls == [dict(coordinator_address=None, num_processes=None, process_id=None),
                     dict(coordinator_address="127.0.0.1:5000", num_processes=2, process_id=1,
                          initialization_timeout=5)]
    a = _sw.build_parser().parse_args(["--distributed", "--coordinator", "h:1", "--num-processes", "2",
                                       "--process-id", "1"])
    assert (a.distributed, a.coordinator, a.num_processes, a.process_id) == (True, "h:1", 2, 1)


_SHARDED_SCRIPT = textwrap.dedent("""
    import json, sys
    import numpy as np, jax
    import wrinkle_jax as wj
    from wrinkle_jax import sweep
    assert len(jax.local_devices()) == 4, jax.local_devices()
    its = sweep.sample_scene_items(("default", "concave", "two_layers"), seeds=(0, 1), shape=(40, 48))
    depth = np.stack([it.depth for it in its])  # N = 6: padded to 8 on 4 devices
    mask = np.stack([it.mask for it in its])
    out = {}
    atol, rtol = (float(x) for x in sys.argv[1:3])
    for be in ("jax", "warp"):
        opts = dict(window=7, bins=8, voting="soft" if be == "jax" else "hard")
        one = sweep.sharded_wrinkledness(depth, mask=mask, intrinsics=its[0].intrinsics, devices=1, backend=be, **opts)
        four = sweep.sharded_wrinkledness(depth, mask=mask, intrinsics=its[0].intrinsics, devices=4, backend=be, **opts)
        ref = wj.wrinkledness(depth, mask=mask, intrinsics=its[0].intrinsics, backend="numpy", **opts)
        out[be] = dict(identical=bool(np.array_equal(one, four)),
                       close=bool(np.allclose(four, ref, atol=atol, rtol=rtol)), shape=list(four.shape))
    # the runner: Warp maps sharded over 1 and 4 devices (other batch sizes), and select_grasp per scene
    st = [dict(strategy="wrinkledness", backend="warp", window=7, bins=8, mask="true"),
          dict(strategy="wrinkledness", backend="warp", window=7, bins=8, voting="soft"),
          dict(strategy="highest")]
    r1 = sweep.run_sweep(its, st, progress=False, devices=1, batch_size=4)
    r4 = sweep.run_sweep(its, st, progress=False, devices="all")
    single = sweep.run_sweep(its, st, progress=False)
    out["sweep_identical"] = sweep.comparable(r1) == sweep.comparable(r4)
    out["same_pixels_as_select_grasp"] = sorted((r["setting_id"], r["scene_id"], r["row"], r["col"]) for r in r4) == \\
        sorted((r["setting_id"], r["scene_id"], r["row"], r["col"]) for r in single)
    print("RESULT" + json.dumps(out))
""")


def _result(proc):
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = [x for x in proc.stdout.splitlines() if x.startswith("RESULT")][-1]
    return json.loads(line[len("RESULT"):])


def test_sharded_frames_identical_on_four_host_devices():
    pytest.importorskip("warp")
    # four host devices added to the session's XLA_FLAGS (conftest's optimisation level kept: replacing
    # the flags compiled this child's programs at full LLVM optimisation)
    flags = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4").strip()
    env = dict(os.environ, XLA_FLAGS=flags, JAX_PLATFORMS="cpu")
    atol, rtol = ENTROPY[("float32", "jax")]
    assert ENTROPY[("float32", "warp")] == (atol, rtol)
    proc = subprocess.run([sys.executable, "-c", _SHARDED_SCRIPT, str(atol), str(rtol)], env=env,
                          capture_output=True, text=True,
                          timeout=300, cwd=ROOT)
    res = _result(proc)
    for be in ("jax", "warp"):
        assert res[be]["identical"] and res[be]["close"], res
        assert res[be]["shape"] == [6, 40, 48]
    assert res["sweep_identical"] and res["same_pixels_as_select_grasp"], res


_DIST_SCRIPT = textwrap.dedent("""
    import sys
    from wrinkle_jax import sweep
    pid, port, out = int(sys.argv[1]), sys.argv[2], sys.argv[3]
    assert sweep.init_distributed(f"127.0.0.1:{port}", 2, pid, initialization_timeout=60) == (pid, 2)
    its = sweep.sample_scene_items(("center_wrinkle", "high_flat", "concave"), seeds=(0,), shape=(60, 80))
    st = [dict(strategy="highest"), dict(strategy="centroid", mask="true"),
          dict(label="w5 hard", strategy="wrinkledness", window=5, bins=8, backend="numpy")]
    rows = sweep.run_sweep(its, st, out=out, progress=False)
    print("RESULT", len(rows), sorted({r["setting_index"] for r in rows}))
""")


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_grid_split_across_two_processes_on_loopback(tmp_path):
    out = tmp_path / "dist.csv"
    port = str(_free_port())
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    procs = [subprocess.Popen([sys.executable, "-c", _DIST_SCRIPT, str(p), port, str(out)], env=env, cwd=ROOT,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for p in (0, 1)]
    outs = [p.communicate(timeout=240) for p in procs]
    for p, (so, se) in zip(procs, outs):
        assert p.returncode == 0, se[-3000:]
    lines = [next(x for x in so.splitlines() if x.startswith("RESULT")) for so, _ in outs]
    assert lines == ["RESULT 6 [0, 2]", "RESULT 3 [1]"]  # process p runs settings p, p + 2, ...
    assert (tmp_path / "dist.part0of2.csv").exists() and (tmp_path / "dist.part1of2.csv").exists()
    st = [dict(strategy="highest"), dict(strategy="centroid", mask="true"),
          dict(label="w5 hard", strategy="wrinkledness", window=5, bins=8, backend="numpy")]
    its = sweep.sample_scene_items(("center_wrinkle", "high_flat", "concave"), seeds=(0,), shape=(60, 80))
    single = sweep.run_sweep(its, st, out=tmp_path / "single.csv", progress=False)
    merged = sweep.read_results(out)
    assert sweep.comparable(merged) == sweep.comparable(single)
    key = lambda r: (r["scene_id"], r["setting_id"])  # noqa: E731
    assert [key(r) for r in merged] == [key(r) for r in single]  # the merge restores the single-run order


def test_sharded_map_takes_list_options_and_matches_the_reference():
    its = sweep.sample_scene_items(("two_layers",), seeds=(0, 1), shape=(40, 48))
    depth = np.stack([it.depth for it in its])
    mask = np.stack([it.mask for it in its])
    kw = dict(mask=mask, intrinsics=its[0].intrinsics, window=5)
    got = sweep.sharded_wrinkledness(depth, devices=1, backend="jax", bins=[8, 4], **kw)  # a list, as JSON gives
    np.testing.assert_array_equal(got, sweep.sharded_wrinkledness(depth, devices=1, backend="jax", bins=(8, 4), **kw))
    atol, rtol = ENTROPY[("float32", "jax")]
    np.testing.assert_allclose(got, wj.wrinkledness(depth, backend="numpy", bins=(8, 4), **kw), atol=atol, rtol=rtol)


def test_sharded_warp_maps_equal_the_numpy_input_path_for_uint16_depth():
    pytest.importorskip("warp")
    # at this frame, window and seed, uint16 / 1000 computed by XLA on the device (a multiplication by
    # 0.001) moved the map by up to 0.07 nats: the sweep converts on the host, as the NumPy paths do
    its = sweep.sample_scene_items(("center_wrinkle",), seeds=(3,), shape=(240, 320))
    depth = np.stack([it.depth for it in its])
    mask = np.stack([it.mask for it in its])
    assert depth.dtype == np.uint16
    got = sweep.sharded_wrinkledness(depth, mask=mask, intrinsics=its[0].intrinsics, devices=1, backend="warp",
                                     window=33)
    want = wj.wrinkledness(depth, mask=mask, intrinsics=its[0].intrinsics, backend="warp", window=33)
    np.testing.assert_array_equal(got, want)


def test_progress_line_on_a_terminal_is_redrawn_in_place():
    import io

    from wrinkle_jax._src.progress import Progress

    class Tty(io.StringIO):
        def isatty(self):
            return True

    s = Tty()
    with Progress(3, "scenes", unit="batches", stream=s) as bar:
        for _ in range(3):
            bar.update(1)
    text = s.getvalue()
    assert text.startswith("\rscenes: ") and text.endswith("\n") and text.count("\n") == 1
    assert "scenes: 3/3 batches (100 %)" in text
