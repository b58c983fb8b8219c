"""wrinkle_jax.nn without Flax names the extra that installs it (issue 33), in a real subprocess."""
import subprocess
import sys


def test_import_without_flax_names_the_nn_extra(tmp_path):
    code = "import sys; sys.modules['flax'] = None\ntry:\n    import wrinkle_jax.nn\nexcept ImportError as e:\n    print(e)"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "wrinkle_jax.nn needs flax: pip install 'wrinkle-jax[nn]' (or pip install flax)", r.stdout
