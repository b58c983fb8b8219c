"""Writes that survive faults (issue 33): atomic.py's helpers, a SIGKILL at random moments during a large
write (the file is the old content or the new, never broken), and a write past the file-size limit (the
error is one line, the old file survives)."""
import glob
import json
import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from wrinkle_jax._src import atomic
from wrinkle_jax._src.atomic import OutputError

ROOT = Path(__file__).resolve().parents[1]


def _temps(folder):
    return glob.glob(os.path.join(folder, ".*.tmp"))


def test_atomic_open_replaces_only_when_complete(tmp_path):
    p = tmp_path / "a.txt"
    atomic.write_text(p, "old\n")
    with pytest.raises(RuntimeError):
        with atomic.atomic_open(p, "w") as f:
            f.write("half of the new")
            raise RuntimeError("interrupted")
    assert p.read_text() == "old\n" and not _temps(tmp_path)
    with atomic.atomic_open(p, "w") as f:
        f.write("new\n")
    assert p.read_text() == "new\n" and not _temps(tmp_path)
    with pytest.raises(ValueError, match="mode must be 'w' or 'wb'"):
        with atomic.atomic_open(p, "a"):
            pass


def test_permissions_of_the_old_file_are_kept(tmp_path):
    p = tmp_path / "a.bin"
    atomic.write_bytes(p, b"1")
    os.chmod(p, 0o640)
    atomic.write_bytes(p, b"2")
    assert p.read_bytes() == b"2" and (os.stat(p).st_mode & 0o777) == 0o640


def test_json_npz_and_figure_helpers(tmp_path):
    atomic.write_json(tmp_path / "r.json", {"a": [1, 2]})
    assert json.loads((tmp_path / "r.json").read_text()) == {"a": [1, 2]}
    atomic.save_npz(tmp_path / "bare", x=np.arange(3))  # exactly this name: NumPy would add .npz
    assert (tmp_path / "bare").exists() and not (tmp_path / "bare.npz").exists()
    with np.load(tmp_path / "bare") as f:
        assert f["x"].tolist() == [0, 1, 2]
    assert atomic.npz_name("w") == "w.npz" and atomic.npz_name(tmp_path / "w.npz") == str(tmp_path / "w.npz")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure()
    atomic.save_figure(fig, tmp_path / "f.png")
    plt.close(fig)
    assert (tmp_path / "f.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_unwritable_places_are_one_line_output_errors(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(OutputError, match="is an existing file"):
        atomic.check_output_dir(tmp_path / "file")
    with pytest.raises(OutputError, match="which is a file"):
        atomic.check_output_dir(tmp_path / "file" / "sub")
    with pytest.raises(OutputError, match="cannot write") as e:
        atomic.write_text(tmp_path / "file" / "x.json", "{}")
    assert "\n" not in str(e.value)
    assert atomic.check_output_dir(tmp_path / "new" / "deeper") == str(tmp_path / "new" / "deeper")


WRITER = textwrap.dedent("""
    import sys, numpy as np
    from wrinkle_jax._src.atomic import save_npz
    path, n = sys.argv[1], int(sys.argv[2])
    print("ready", flush=True)
    k = 0
    while True:
        k += 1
        save_npz(path, compressed=False, gen=np.array(k), data=np.full(n, k % 251, np.uint8))
""")


def _check_npz(path, n):
    with np.load(path) as f:
        k = int(f["gen"])
        data = f["data"]
        assert data.shape == (n,) and np.all(data == k % 251)
    return k


def test_sigkill_during_large_writes_leaves_the_old_or_the_new_file(tmp_path):
    n = 50_000_000  # ~50 MB per write: a write lasts long enough for a kill to land inside it
    path = tmp_path / "big.npz"
    atomic.save_npz(path, compressed=False, gen=np.array(0), data=np.zeros(n, np.uint8))
    rng = random.Random(33)
    gens, mid_write = [0], 0
    # Kills at random moments until two have landed inside a write (the temporary file's window is
    # only part of each rewrite; on a fast disk five kills could all miss it), at most 25.
    for _ in range(25):
        if mid_write >= 2:
            break
        p = subprocess.Popen([sys.executable, "-c", WRITER, str(path), str(n)], stdout=subprocess.PIPE, text=True)
        assert p.stdout.readline().strip() == "ready"
        time.sleep(rng.uniform(0.05, 1.5))
        p.send_signal(signal.SIGKILL)
        p.wait()
        mid_write += bool(_temps(tmp_path))  # the killed write's temporary file: the kill hit a write
        gens.append(_check_npz(path, n))  # loads, and holds one whole generation
        for t in _temps(tmp_path):
            os.unlink(t)
    assert mid_write >= 1, "no kill landed during a write; the test did not test anything"


def _setrlimit_prefix(limit):
    return (f"import resource, signal; signal.signal(signal.SIGXFSZ, signal.SIG_IGN); "
            f"resource.setrlimit(resource.RLIMIT_FSIZE, ({limit}, {limit})); ")


def test_a_write_past_the_size_limit_keeps_the_old_file_and_says_so_in_one_line(tmp_path):
    """RLIMIT_FSIZE makes writes beyond the limit fail with EFBIG, as a full disk fails them (ENOSPC)."""
    path = tmp_path / "set.npz"
    atomic.save_npz(path, data=np.arange(10))
    old = path.read_bytes()
    code = _setrlimit_prefix(100_000) + textwrap.dedent(f"""
        import numpy as np
        from wrinkle_jax._src.atomic import save_npz, OutputError
        try:
            save_npz({str(path)!r}, compressed=False, data=np.ones(1_000_000))
        except OutputError as e:
            print(e)
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == f"cannot write {str(path)!r}: File too large"
    assert path.read_bytes() == old and not _temps(tmp_path)


def test_sweep_command_on_a_full_file_system_is_one_line(tmp_path):
    out = tmp_path / "t.csv"
    code = _setrlimit_prefix(2000) + ("import sys, runpy; sys.argv = ['wrinkle_jax.sweep'] + sys.argv[1:]; "
                                      "runpy.run_module('wrinkle_jax.sweep', run_name='__main__')")
    args = ["--scenes", "sample", "--seeds", "1", "--shape", "60", "80", "--backend", "numpy", "--grid",
            "strategy=highest,centroid", "--out", str(out), "--no-progress"]
    r = subprocess.run([sys.executable, "-c", code] + args, capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 1, r.stderr
    last = r.stderr.strip().splitlines()
    assert "Traceback" not in r.stderr and len(last) == 1 and "File too large" in last[0]
    from wrinkle_jax import sweep

    assert out.read_bytes().endswith(b"\n")  # the row that did not fit is taken back whole
    rows = sweep.read_results(out)
    assert 0 < len(rows) < 12 and all(x["scene_hash"] for x in rows)


def _synthetic_set(path, seeds, grid=40):
    """A scene set as make_scenes.py writes it (npz + _summary.json), without simulating."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from make_scenes import scene_stats, summarise, summary_path

    from wrinkle_jax._src.cloth.state import ClothState, save_states

    rng = np.random.default_rng(seeds[0])
    u = np.linspace(-0.2, 0.2, grid)
    xx, yy = np.meshgrid(u, u)
    states = []
    for s in seeds:
        z = 0.01 + 0.01 * rng.random((grid, grid))
        v = np.stack([xx, yy, z], -1).reshape(-1, 3).astype(np.float32)
        states.append(ClothState(v, (grid, grid), seed=s, config={"sim": {"frames": 1, "at_rest": True,
                                                                           "max_speed": 0.0}},
                                 scene_id=f"s{s:04d}"))
    save_states(states, path)
    stats = [scene_stats(st) for st in states]
    atomic.write_json(summary_path(str(path)), {"command": "synthetic", "scenes": stats, "rejected_under_table": [],
                                                "summary": summarise(stats)})


def test_sigkill_during_make_scenes_merge_into_its_input_keeps_the_set(tmp_path):
    from wrinkle_jax._src.cloth.state import load_states

    a, b = tmp_path / "a.npz", tmp_path / "b.npz"
    _synthetic_set(a, list(range(0, 150)))
    _synthetic_set(b, list(range(150, 300)))
    old_a, summary = a.read_bytes(), tmp_path / "a_summary.json"
    old_summary = summary.read_bytes()
    cmd = [sys.executable, str(ROOT / "benchmarks" / "make_scenes.py"), "--merge", str(a), str(b), "--out", str(a)]
    rng = random.Random(7)
    for _ in range(3):
        a.write_bytes(old_a)
        summary.write_bytes(old_summary)
        p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(rng.uniform(0.5, 3.0))
        p.send_signal(signal.SIGKILL)
        p.wait()
        n = len(load_states(a))
        assert n in (150, 300)
    a.write_bytes(old_a)
    summary.write_bytes(old_summary)
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert [s.seed for s in load_states(a)] == list(range(300))
    r = subprocess.run(cmd, capture_output=True, text=True)  # merging again: seeds in both sets
    assert r.returncode == 1 and "more than one" in r.stderr and "Traceback" not in r.stderr
