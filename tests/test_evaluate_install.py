"""evaluate in an install without an optional package (issue 33): the strategy that needs it is left out
with a line naming the extra, the others run; and its outputs are written whole."""
import subprocess
import sys
import textwrap

from wrinkle_jax import sweep

NO_FLAX = textwrap.dedent("""
    import sys
    class _NoFlax:
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in ("flax", "optax"):
                raise ImportError(f"No module named {name!r}", name=name)
    sys.meta_path.insert(0, _NoFlax())
""")


def test_learned_strategy_without_flax_is_left_out_naming_the_nn_extra(tmp_path):
    out = tmp_path / "ev"
    args = ["--scenes", "sample", "--seeds", "1", "--limit", "1", "--shape", "60", "80", "--backend", "numpy",
            "--strategies", "learned", "highest", "--no-cases", "--out", str(out)]
    code = NO_FLAX + (f"import runpy; sys.argv = ['wrinkle_jax.evaluate'] + {args!r}; "
                      "runpy.run_module('wrinkle_jax.evaluate', run_name='__main__')")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "strategy 'learned' left out: wrinkle_jax.nn needs flax: pip install 'wrinkle-jax[nn]'" in r.stderr
    rows = sweep.read_results(out / "evaluation-sample-60x80.csv")
    assert [x["strategy"] for x in rows] == ["highest"]
    assert not list(out.glob(".*.tmp")) and not list(out.glob("*.lock"))
