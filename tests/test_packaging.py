"""`pip install .` (not editable): the wheel carries what the package needs, and the installed copy runs
every command from a folder outside the clone."""
import os
import pathlib
import site
import subprocess
import sys
import venv
import zipfile

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    # Build isolation fetches the build backend (setuptools>=68, wheel) from the package index, as
    # `pip install .` does for a user.
    p = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(out), str(ROOT)],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout + p.stderr
    (whl,) = out.glob("wrinkle_jax-*.whl")
    return whl


def test_wheel_ships_license_types_kernels_and_data(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    assert "wrinkle_jax/py.typed" in names and "wrinkle_jax/__main__.py" in names
    assert any(n.endswith(".dist-info/licenses/LICENSE") or n.endswith(".dist-info/LICENSE") for n in names)
    for pattern in ("*.h", "*.cuh"):
        shipped = {n.rsplit("/", 1)[1] for n in names if n.startswith("wrinkle_jax/kernels/native/")}
        here = {p.name for p in (ROOT / "kernels" / "native").glob(pattern)}
        assert here and here <= shipped, (pattern, here - shipped)
    data = {p.name for p in (ROOT / "wrinkle_jax" / "data").iterdir() if p.suffix in (".npz", ".json", ".md")}
    assert data and {f"wrinkle_jax/data/{n}" for n in data} <= set(names)
    assert not [n for n in names if n.startswith(("tests/", "benchmarks/", "kernels/"))]


def test_wheel_metadata_has_one_version_extras_and_classifiers(wheel):
    import wrinkle_jax

    z = zipfile.ZipFile(wheel)
    meta = z.read(next(n for n in z.namelist() if n.endswith(".dist-info/METADATA"))).decode()
    assert f"Version: {wrinkle_jax.__version__}\n" in meta
    assert wheel.name.startswith(f"wrinkle_jax-{wrinkle_jax.__version__}-")
    for extra in ("warp", "nn", "dev"):
        assert f"Provides-Extra: {extra}\n" in meta
    assert "Classifier: License :: OSI Approved :: MIT License" in meta and "Classifier: Typing :: Typed" in meta
    assert 'version = "' not in (ROOT / "pyproject.toml").read_text()  # written once, in __init__.py


def test_installed_copy_runs_every_command_from_another_folder(wheel, tmp_path):
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    py = env_dir / "bin" / "python"
    target = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                            capture_output=True, text=True, check=True).stdout.strip()
    # The dependencies come from this interpreter's environment (no network for them).
    deps = [p for p in sys.path if p.endswith("site-packages") and os.path.isdir(p)] + site.getsitepackages()
    pathlib.Path(target, "deps.pth").write_text("\n".join(dict.fromkeys(deps)) + "\n")
    with zipfile.ZipFile(wheel) as z:  # what `pip install wheel --no-deps` lays out: the wheel unpacked
        z.extractall(target)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH",)}

    def run(*args):
        p = subprocess.run([str(py), *args], cwd=elsewhere, capture_output=True, text=True, env=env, timeout=600)
        assert p.returncode == 0, (args, p.stderr)
        return p.stdout

    where = run("-c", "import wrinkle_jax; print(wrinkle_jax.__file__)")
    assert where.strip().startswith(target), where
    import wrinkle_jax

    assert run("-m", "wrinkle_jax", "--version").strip() == f"wrinkle-jax {wrinkle_jax.__version__}"
    for module in ("wrinkle_jax.sweep", "wrinkle_jax.evaluate"):
        assert "usage:" in run("-m", module, "--help")
    out = run("-m", "wrinkle_jax", "--out", "o", "--no-figure", "--window", "9", "--bins", "8", "--scene",
              "center_wrinkle")
    assert "grasp:" in out and (elsewhere / "o" / "grasp.json").is_file()
    n = run("-c", "from wrinkle_jax._src.cloth.sceneset import load_scene_set, scene_set_path; "
            "print(scene_set_path()); print(len(load_scene_set()))").split()
    assert n[0].startswith(target) and int(n[1]) > 0  # the stored scene set, from the installed copy
