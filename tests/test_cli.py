"""The `wrinkle-jax` command: sample scene by default, depth files of every supported kind, errors."""
import json
import os
import subprocess
import sys

import imageio.v3 as iio
import numpy as np
import pytest
import tifffile

import wrinkle_jax as wj
from wrinkle_jax._src.cli import main

SMALL = dict(shape=(120, 160))


def run(args, capsys):
    rc = main(args)
    out = capsys.readouterr()
    return rc, out.out, out.err


class Ran:
    """main(args) in this process, read as a finished process is (returncode, stdout, stderr), for the
    checks a subprocess needs no fresh interpreter for (what the command prints, writes and refuses)."""

    def __init__(self, args, capsys):
        self.returncode, self.stdout, self.stderr = run(list(map(str, args)), capsys)


def test_default_runs_on_the_sample_scene_and_writes_json_and_figure(tmp_path, capsys):
    rc, out, err = run(["--out", str(tmp_path), "--window", "17", "--bins", "32"], capsys)
    assert rc == 0, err
    data = json.loads((tmp_path / "grasp.json").read_text())
    assert data["strategy"] == "graspability" and len(data["pixel"]) == 2 and len(data["point"]) == 3
    assert data["source"].startswith("sample scene")
    png = iio.imread(tmp_path / "grasp.png")
    assert png.ndim == 3 and png.shape[0] > 300
    assert "grasp:" in out


@pytest.fixture(scope="module")
def scene():
    return wj.sample_scene("center_wrinkle", seed=1, **SMALL)


@pytest.mark.parametrize("kind", ["npy", "npz", "png", "tif", "tif_float"])
def test_depth_files(kind, scene, tmp_path, capsys):
    path = tmp_path / f"depth.{kind.split('_')[0]}"
    if kind == "npy":
        np.save(path, scene.depth)
    elif kind == "npz":
        np.savez(path, depth=scene.depth, rgb=scene.rgb, intrinsics=np.array(scene.intrinsics))
    elif kind == "png":
        iio.imwrite(path, scene.depth)
    elif kind == "tif":
        tifffile.imwrite(path, scene.depth)
    else:
        tifffile.imwrite(path, scene.depth_m.astype(np.float32))
    rc, out, err = run([str(path), "--out", str(tmp_path), "--window", "9", "--bins", "16", "--no-figure",
                        "--intrinsics", *map(str, scene.intrinsics)], capsys)
    assert rc == 0, err
    data = json.loads((tmp_path / "grasp.json").read_text())
    assert scene.mask[tuple(data["pixel"])]


def test_options_reach_the_pipeline(scene, tmp_path, capsys):
    np.save(tmp_path / "d.npy", scene.depth)
    iio.imwrite(tmp_path / "rgb.png", scene.rgb)
    rc, _, err = run([str(tmp_path / "d.npy"), "--rgb", str(tmp_path / "rgb.png"), "--out", str(tmp_path),
                      "--window", "9", "--bins", "8", "12", "--voting", "soft", "--mode", "marginal",
                      "--stride", "2", "--strategy", "wrinkledness", "--top-k", "3", "--backend", "jax"], capsys)
    assert rc == 0, err
    p = json.loads((tmp_path / "grasp.json").read_text())["params"]
    assert p["window"] == 9 and p["bins"] == [8, 12] and p["voting"] == "soft" and p["joint"] is False
    assert p["stride"] == 2 and p["backend"] == "jax"


@pytest.mark.parametrize(
    "setup,words",
    [
        (lambda d: None, ["not found"]),
        (lambda d: iio.imwrite(d / "x.png", np.zeros((20, 20), np.uint8)), ["16-bit", "uint8"]),
        (lambda d: np.save(d / "x.npy", np.zeros((4, 20, 20, 2))), ["[H, W]"]),
        (lambda d: np.save(d / "x.npy", np.zeros((20, 20))), ["no valid pixel"]),
        (lambda d: (d / "x.npy").write_bytes(b"not numpy"), ["could not read"]),
        (lambda d: np.savez(d / "x.npz", a=np.ones((5, 5)), b=np.ones((5, 5))), ["'depth'"]),
    ],
)
def test_bad_files_give_clear_errors(setup, words, tmp_path, capsys):
    setup(tmp_path)
    files = [p for p in tmp_path.iterdir()]
    path = str(files[0]) if files else str(tmp_path / "missing.npy")
    rc, out, err = run([path, "--out", str(tmp_path / "o"), "--no-figure"], capsys)
    assert rc == 2
    for w in words:
        assert w in err, (w, err)


def test_console_script_installed():
    out = subprocess.run([sys.executable, "-m", "wrinkle_jax._src.cli", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "--backend" in out.stdout


# ------------------------------------------------------------------------------------ as a user runs it
# Real subprocesses of `python -m wrinkle_jax`, from a folder outside the repository, where a fresh
# interpreter is what is checked: the default command, warnings printed once, a child's file-size limit,
# hidden optional packages, Warp's start-up lines. What the command prints, writes and refuses is
# checked through main() in this process (Ran), which the subprocess runs too.

FAST = ["--window", "9", "--bins", "16"]


def cli(args, cwd, *, prelude="", timeout=600):
    """`python -m wrinkle_jax ARGS` in `cwd`; prelude runs first (e.g. to hide an optional package)."""
    cmd = [sys.executable, "-m", "wrinkle_jax", *map(str, args)]
    if prelude:
        cmd = [sys.executable, "-c", f"{prelude}\nimport runpy, sys\nsys.argv[0] = 'wrinkle-jax'\n"
               "runpy.run_module('wrinkle_jax', run_name='__main__')", *map(str, args)]
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout)


def one_line_error(p, *words):
    assert p.returncode == 2, (p.returncode, p.stderr)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("wrinkle-jax: error:"), p.stderr
    assert "Traceback" not in p.stderr and p.stdout == ""
    for w in words:
        assert w in lines[0], (w, lines[0])


@pytest.fixture(scope="module")
def frames(tmp_path_factory, scene):
    d = tmp_path_factory.mktemp("frames")
    np.save(d / "a.npy", scene.depth)
    np.save(d / "b.npy", scene.depth[:, ::-1].copy())
    (d / "K.json").write_text(json.dumps({"K": [[131.25, 0, 79.5], [0, 131.25, 59.5], [0, 0, 1]]}))
    return d


@pytest.fixture(scope="module")
def two_frames(frames, tmp_path_factory):
    """One run of the command on a.npy and a glob matching b.npy (assumed intrinsics, figures drawn),
    whose process and outputs several tests read: each run is a fresh interpreter importing JAX."""
    tmp = tmp_path_factory.mktemp("two_frames")
    out = tmp / "out"
    return cli([frames / "a.npy", str(frames / "b*.npy"), "--out", out, *FAST], tmp), out


def test_version_and_module_entry_point(tmp_path, capsys):
    from importlib.metadata import version

    with pytest.raises(SystemExit) as e:  # argparse's version action: main() in this process
        main(["--version"])
    assert e.value.code in (0, None) and capsys.readouterr().out.strip() == f"wrinkle-jax {wj.__version__}"
    assert wj.__version__ == version("wrinkle-jax")
    p = cli(["--help"], tmp_path)  # `python -m wrinkle_jax`: a real subprocess
    assert p.returncode == 0 and "--depth-unit" in p.stdout and "--intrinsics" in p.stdout


def test_default_command_gives_the_readme_grasp(tmp_path):
    p = cli(["--out", tmp_path / "out", "--no-figure"], tmp_path)
    assert p.returncode == 0, p.stderr
    data = json.loads((tmp_path / "out" / "grasp.json").read_text())
    assert data["pixel"] == [291, 369] and f"{data['score']:.4f}" == "0.9851"
    assert "pixel (row 291, col 369)" in p.stdout and "score 0.9851" in p.stdout


def test_grasp_json_describes_itself(frames, tmp_path, capsys):
    p = Ran([frames / "a.npy", "--out", tmp_path, "--no-figure", "--intrinsics", frames / "K.json", *FAST], capsys)
    assert p.returncode == 0, p.stderr
    d = json.loads((tmp_path / "grasp.json").read_text())
    assert d["version"] == wj.__version__ and d["depth_unit"] == 0.001  # uint16 frame: millimetres
    assert d["intrinsics"] == {"fx": 131.25, "fy": 131.25, "cx": 79.5, "cy": 59.5}
    assert d["options"]["polar_cap_degrees"] == 5.0 and d["params"]["polar_cap"] == pytest.approx(np.radians(5))
    assert d["options"]["window"] == 9 and d["options"]["bins"] == [16]
    r, c = d["pixel"]
    assert d["pixel_rc"] == {"row": r, "col": c} and d["pixel_uv"] == {"u": c, "v": r}
    assert d["shape"] == [120, 160] and d["source"].endswith("a.npy") and d["seconds"] > 0


def test_depth_unit_gives_the_same_grasp(two_frames, scene, tmp_path, capsys):
    base, out = two_frames  # a.npy: uint16 millimetres
    np.save(tmp_path / "mm.npy", scene.depth.astype(np.float32))  # float millimetres: metres by default
    # main() in this process: the option's meaning, not the process boundary (two_frames is the subprocess)
    rc, _, err = run([str(tmp_path / "mm.npy"), "--out", str(tmp_path / "mm"), "--no-figure", "--depth-unit", "0.001",
                      *FAST], capsys)
    assert base.returncode == 0 and rc == 0, (base.stderr, err)
    a, b = (json.loads(p.read_text()) for p in (out / "a" / "grasp.json", tmp_path / "mm" / "grasp.json"))
    assert a["depth_unit"] == 0.001 and a["pixel"] == b["pixel"] and b["depth_unit"] == 0.001


def test_several_files_and_globs_write_one_result_each_and_jsonl(frames, two_frames):
    p, out = two_frames
    assert p.returncode == 0, p.stderr
    lines = [json.loads(ln) for ln in (out / "grasps.jsonl").read_text().splitlines()]
    assert [ln["source"] for ln in lines] == [str(frames / "a.npy"), str(frames / "b.npy")]
    for ln, stem in zip(lines, "ab"):
        d = json.loads((out / stem / "grasp.json").read_text())
        assert ln["pixel"] == d["pixel"] and ln["json"] == str(out / stem / "grasp.json")
        assert (out / stem / "grasp.png").stat().st_size > 1000
    assert not (out / "grasp.json").exists()
    # the second frame is the first mirrored left-right: its grasp mirrors too
    assert lines[1]["pixel"] == [lines[0]["pixel"][0], 159 - lines[0]["pixel"][1]]


def test_unmatched_glob_and_bad_intrinsics_are_one_line(frames, tmp_path, capsys):
    one_line_error(Ran([str(tmp_path / "nothing*.npy"), "--out", tmp_path / "o"], capsys), "no file matches")
    one_line_error(Ran([frames / "a.npy", "--intrinsics", "1", "2", "--out", tmp_path / "o"], capsys),
                   "four numbers")


@pytest.mark.parametrize("case", ["existing file", "under a file", "no permission"])
def test_bad_out_is_refused_before_any_work(case, frames, tmp_path, capsys):
    (tmp_path / "f").write_text("keep me")
    out = {"existing file": tmp_path / "f", "under a file": tmp_path / "f" / "sub"}.get(case)
    words = [repr(str(out)), "existing file" if case == "existing file" else "which is a file"]
    if case == "no permission":
        if os.geteuid() == 0:  # root writes past any mode bits; sysfs refuses even root a new folder
            out, words = "/sys/wrinkle-jax-out", ["cannot be created", "not permitted"]
        else:
            (tmp_path / "ro").mkdir(mode=0o555)
            out, words = tmp_path / "ro" / "out", ["cannot be created", "denied"]
    p = Ran([frames / "a.npy", "--out", out, *FAST], capsys)
    one_line_error(p, *words)
    assert (tmp_path / "f").read_text() == "keep me"


def test_write_error_is_one_line_and_keeps_the_old_files(frames, two_frames, tmp_path):
    import shutil

    assert two_frames[0].returncode == 0, two_frames[0].stderr
    out = tmp_path / "out"  # the files an earlier run on a.npy wrote
    shutil.copytree(two_frames[1] / "a", out)
    old_png, old_json = (out / "grasp.png").read_bytes(), (out / "grasp.json").read_bytes()

    # files past 8 KB fail with EFBIG, as on a full disk (set in the child, before it imports anything)
    small_disk = ("import resource, signal; signal.signal(signal.SIGXFSZ, signal.SIG_IGN); "
                  "resource.setrlimit(resource.RLIMIT_FSIZE, (8192, 8192))")
    p = cli([frames / "b.npy", "--out", out, *FAST], tmp_path, prelude=small_disk)
    assert p.returncode == 1 and "Traceback" not in p.stderr, p.stderr
    err = [ln for ln in p.stderr.splitlines() if ln.startswith("wrinkle-jax: error:")]
    assert len(err) == 1 and "grasp.png" in err[0] and "File too large" in err[0], p.stderr
    assert (out / "grasp.png").read_bytes() == old_png
    assert json.loads((out / "grasp.json").read_text())["source"].endswith("b.npy")  # small: written
    assert old_json != (out / "grasp.json").read_bytes()
    assert not [f for f in os.listdir(out) if f.endswith(".tmp")]


@pytest.mark.parametrize("hidden,args,extra", [
    ("flax", ["--strategy", "learned"], "nn"),
    ("warp", ["--backend", "warp"], "warp"),
])
def test_missing_optional_package_names_its_extra(hidden, args, extra, frames, tmp_path):
    p = cli([frames / "a.npy", "--out", tmp_path / "o", *args], tmp_path,
            prelude=f"import sys; sys.modules[{hidden!r}] = None")
    one_line_error(p, f"pip install 'wrinkle-jax[{extra}]'")


def test_warp_is_quiet_unless_verbose(frames, tmp_path):
    pytest.importorskip("warp")
    quiet = cli([frames / "a.npy", "--out", tmp_path / "q", "--no-figure", "--backend", "warp", *FAST], tmp_path)
    assert quiet.returncode == 0, quiet.stderr
    text = quiet.stdout + quiet.stderr
    assert "Warp 1." not in text and not [ln for ln in text.splitlines() if ln.startswith("Module ")], text
    loud = cli([frames / "a.npy", "--out", tmp_path / "v", "--no-figure", "--backend", "warp", "--verbose", *FAST],
               tmp_path)
    assert loud.returncode == 0 and "Warp 1." in loud.stdout + loud.stderr


def test_compile_notice_follows_the_kernel_cache(tmp_path):
    """The first-run line is printed when a module has no cached binary: none after a run, all in an
    empty cache folder."""
    pytest.importorskip("warp")
    from wrinkle_jax.kernels import _runtime as rt

    cpu = rt.wp.get_device("cpu")
    wj.wrinkledness(np.full((12, 16), 700, np.uint16), intrinsics=(13.125, 13.125, 7.5, 5.5), window=3, bins=4,
                    backend="warp")
    assert "wrinkle_jax.kernels.normals" not in rt.cold_modules(cpu)
    old = rt.wp.config.kernel_cache_dir
    try:
        rt.wp.config.kernel_cache_dir = str(tmp_path)
        assert "wrinkle_jax.kernels.normals" in rt.cold_modules(cpu)
    finally:
        rt.wp.config.kernel_cache_dir = old


def test_assumed_intrinsics_warn_once_in_one_line(two_frames):
    p, _ = two_frames  # two frames, no intrinsics given
    assert p.returncode == 0, p.stderr
    warned = [ln for ln in p.stderr.splitlines() if "intrinsics" in ln]
    assert len(warned) == 1 and warned[0].startswith("wrinkle-jax: warning: no intrinsics given"), p.stderr
    assert "select_grasp(" not in p.stderr  # no source line under the warning


def test_point_cloud_and_yaml_intrinsics_give_the_depth_grasp(frames, scene, tmp_path, capsys):
    from wrinkle_jax._src.reference.camera import depth_to_points

    pts = np.asarray(depth_to_points(scene.depth.astype(np.float32) / 1000, scene.depth > 0, scene.intrinsics))
    pts[scene.depth == 0] = np.nan
    np.save(tmp_path / "cloud.npy", pts.astype(np.float32))
    (tmp_path / "cam.yaml").write_text("camera_matrix:\n  rows: 3\n  cols: 3\n  data: [131.25, 0, 79.5, 0, "
                                       "131.25, 59.5, 0, 0, 1]\n")
    # main() in this process: what the files mean, not the process boundary
    depth = run([str(frames / "a.npy"), "--intrinsics", str(tmp_path / "cam.yaml"), "--out", str(tmp_path / "d"),
                 "--no-figure", *FAST], capsys)
    cloud = run([str(tmp_path / "cloud.npy"), "--out", str(tmp_path / "c"), "--no-figure", *FAST], capsys)
    assert depth[0] == 0 and cloud[0] == 0, (depth[2], cloud[2])
    a, b = (json.loads((tmp_path / k / "grasp.json").read_text()) for k in "dc")
    assert a["intrinsics"] == {"fx": 131.25, "fy": 131.25, "cx": 79.5, "cy": 59.5}
    assert a["pixel"] == b["pixel"] and b["depth_unit"] == 1.0
    assert b["intrinsics"]["fx"] == pytest.approx(131.25, rel=1e-5)


@pytest.mark.parametrize("hidden,code,extra", [
    ("warp", "import numpy as np, wrinkle_jax as wj; wj.wrinkledness(np.full((40, 40), 700, np.uint16), "
             "window=9, backend='warp')", "warp"),
    ("newton", "from wrinkle_jax._src.cloth import sim; sim._import_newton()", "sim"),
])
def test_library_names_the_extra_of_a_missing_package(hidden, code, extra, tmp_path):
    p = subprocess.run([sys.executable, "-c", f"import sys; sys.modules[{hidden!r}] = None\n{code}"], cwd=tmp_path,
                       capture_output=True, text=True)
    assert p.returncode != 0
    last = p.stderr.strip().splitlines()[-1]
    assert last.startswith("ImportError:") and f"needs {hidden}" in last, p.stderr
    assert f"pip install 'wrinkle-jax[{extra}]'" in last, last
