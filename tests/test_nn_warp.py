"""nn with backend="warp" (issue 33, item 12): the Warp entropy channels under jax.jit and nnx.jit, real
Warp kernels on CPU, against the JAX backend's features; WrinkleFeatures(backend=). The gradients:
test_nn_warp_grad.py.

Before the fix, `features(backend="warp")` under jit raised "backend='warp' has only the bilinear soft
vote (temperature=1.0)" though no temperature was given (the default 1.0 was made a traced array
before the check)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx
from helpers_nn_warp import CFG, OPTS, PLANE, H, W, frame
from tolerances import CURVATURE, DESCRIPTORS, ENTROPY, assert_close

from wrinkle_jax import nn

pytest.importorskip("warp")


def assert_features_close(dtype, warp, ref):
    """Channels of feature_names(CFG.scales): entropies, curvature, height, descriptor entropies."""
    warp, ref = np.asarray(warp), np.asarray(ref)
    assert warp.shape == ref.shape and warp.shape[-1] == len(CFG.names)
    s = len(CFG.scales)
    assert_close(ENTROPY, dtype, "warp", warp[..., :s], ref[..., :s])
    assert_close(CURVATURE, dtype, "warp", warp[..., s], ref[..., s])
    assert_close(DESCRIPTORS, dtype, "warp", warp[..., s + 1], ref[..., s + 1])  # height: same JAX code
    assert_close(ENTROPY, dtype, "warp", warp[..., s + 2:], ref[..., s + 2:])
    assert np.ptp(ref[..., 0]) > 0.1  # the frame has structure: the comparison is not of constants


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_warp_features_under_jax_jit_match_jax(dtype):
    d = frame(dtype)
    ref = nn.features(d, backend="jax", **OPTS)
    out = jax.jit(lambda x: nn.features(x, backend="warp", **OPTS))(jnp.asarray(d))
    assert_features_close(dtype, out, ref)


def test_warp_features_batched_under_jit_match_jax():
    d = np.stack([frame(seed=0), frame(seed=1)])
    ref = nn.features(d, backend="jax", **OPTS)
    out = jax.jit(lambda x: nn.features(x, backend="warp", **OPTS))(jnp.asarray(d))
    assert out.shape == (2, H, W, len(CFG.names))
    assert_features_close("float64", out, ref)


def test_warp_module_under_nnx_jit_matches_jax_module():
    d = jnp.asarray(frame())
    mw = nn.WrinkleFeatures(CFG, backend="warp", param_dtype=jnp.float64)
    mj = nn.WrinkleFeatures(CFG, backend="jax", param_dtype=jnp.float64)
    assert mw.backend == "warp" and mj.backend == "jax"
    raw_w = nnx.jit(lambda m, x: m.raw_features(x, plane=PLANE))(mw, d)
    raw_j = mj.raw_features(d, plane=PLANE)
    assert_features_close("float64", raw_w, raw_j)
    out_w = nnx.jit(lambda m, x: m(x, plane=PLANE))(mw, d)
    assert_close(ENTROPY, "float64", "warp", out_w, mj(d, plane=PLANE))


def test_warp_temperature_errors_name_the_cause():
    d = frame()
    with pytest.raises(NotImplementedError, match=r"temperature=1.5"):
        nn.features(d, temperature=1.5, backend="warp", **OPTS)
    with pytest.raises(NotImplementedError, match="traced"):
        jax.jit(lambda x, t: nn.features(x, temperature=t, backend="warp", **OPTS))(d, 1.0)
    with pytest.raises(NotImplementedError, match="temperature=1.2"):
        nn.WrinkleFeatures(CFG, backend="warp", temperature=1.2)
    with pytest.raises(ValueError, match="backend"):
        nn.WrinkleFeatures(CFG, backend="torch")
