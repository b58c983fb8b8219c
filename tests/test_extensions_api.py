"""The public face of the extensions (issue 4): exported, keyword-only options with backend=, clear errors."""
import inspect

import numpy as np
import pytest

import wrinkle_jax as wj

EXTENSIONS = ("multiscale_wrinkledness", "combine_scales", "angle_descriptors", "depth_descriptors",
              "descriptor_entropy", "concavity", "concavity_weight", "reweighted_wrinkledness",
              "continuous_wrinkledness", "graspability")


def test_exported():
    for name in EXTENSIONS + ("Multiscale", "Graspability", "GRASP_WEIGHTS"):
        assert name in wj.__all__ and hasattr(wj, name)
    assert set(wj.STRATEGIES) >= {"graspability", "wrinkledness", "reweighted", "convexity", "highest", "volume"}


@pytest.mark.parametrize("name", EXTENSIONS + ("select_grasp",))
def test_options_are_keyword_only_and_include_backend(name):
    sig = inspect.signature(getattr(wj, name))
    positional = [p for p in sig.parameters.values() if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    # depth may default to None only where the keyword-only points= can stand in for it (select_grasp)
    takes_points = "points" in sig.parameters and sig.parameters["points"].kind == inspect.Parameter.KEYWORD_ONLY
    assert all(p.default is inspect.Parameter.empty or (takes_points and p.name == "depth" and p.default is None)
               for p in positional), name
    assert sig.parameters["backend"].kind == inspect.Parameter.KEYWORD_ONLY
    assert sig.parameters["backend"].default == "numpy"


def test_select_grasp_default_is_graspability_and_the_paper_one_option_away():
    sig = inspect.signature(wj.select_grasp)
    assert sig.parameters["strategy"].default == "graspability"
    from wrinkle_jax._src.cli import build_parser

    assert build_parser().parse_args([]).strategy == "graspability"
    assert build_parser().parse_args(["--strategy", "wrinkledness"]).strategy == "wrinkledness"


D = np.full((20, 24), 0.7)
# Two crossing waves, each step between neighbours below the normals' depth-edge threshold: every
# extension's output varies over this frame (a flat one gives 0 against 0 for most of them).
_R, _C = np.mgrid[:20, :24]
WRINKLED = 0.7 + 0.012 * np.sin(2 * np.pi * _C / 7) + 0.008 * np.cos(2 * np.pi * _R / 5)


def _angles_of_wrinkled():
    return wj.normal_angles(wj.estimate_normals(WRINKLED))


@pytest.mark.parametrize("call", [
    lambda b: wj.multiscale_wrinkledness(WRINKLED, windows=(3,), backend=b).maps,
    lambda b: wj.angle_descriptors(*_angles_of_wrinkled(), window=3, backend=b),
    lambda b: wj.depth_descriptors(WRINKLED, window=3, backend=b),
    lambda b: wj.concavity(WRINKLED, backend=b),
    lambda b: wj.reweighted_wrinkledness(WRINKLED, window=3, backend=b),
    lambda b: wj.continuous_wrinkledness(WRINKLED, window=3, backend=b),
    lambda b: wj.graspability(WRINKLED, window=3, continuity="connected", backend=b).score,
])
def test_every_extension_has_a_warp_backend(call):
    # Equality over random inputs is the stage modules' job (test_concavity.py, ...); here: each entry point takes
    # backend="warp" and gives the reference's shape and values on a wrinkled frame.
    ref = np.asarray(call("numpy"))
    assert np.nanmax(ref) > np.nanmin(ref)  # the comparison below can fail
    pytest.importorskip("warp")
    out = np.asarray(call("warp"))
    assert out.shape == ref.shape
    np.testing.assert_allclose(out, ref, atol=1e-5, equal_nan=True)


def test_bad_backend_and_depth_are_rejected_like_the_core():
    with pytest.raises(ValueError, match="backend"):
        wj.concavity(D, backend="torch")
    with pytest.raises(ValueError, match="no valid pixel"):
        wj.graspability(np.zeros((20, 24)), window=3)
    with pytest.raises(ValueError, match="plane"):
        wj.graspability(D, window=3, plane=(np.zeros(2), 0.7))
