"""nn with backend="warp" (issue 33, item 12): the Warp entropy channels under jax.jit, nnx.jit and
jax.grad, real Warp kernels on CPU, against the JAX backend's features; WrinkleFeatures(backend=).

Before the fix, `features(backend="warp")` under jit raised "backend='warp' has only the bilinear soft
vote (temperature=1.0)" though no temperature was given (the default 1.0 was made a traced array
before the check)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx
from tolerances import CURVATURE, DESCRIPTORS, ENTROPY, GRAD_FD, assert_close

from wrinkle_jax import nn

pytest.importorskip("warp")

H, W = 40, 48
PLANE = ((0.0, 0.0, -1.0), 0.75)
CFG = nn.FeatureConfig(scales=(3, 5), bins=(8, 8), descriptor_bins=(2, 2), descriptor_window=5, normal_window=1)
OPTS = dict(scales=CFG.scales, bins=CFG.bins, descriptor_bins=CFG.descriptor_bins,
            descriptor_window=CFG.descriptor_window, normal_window=CFG.normal_window, plane=PLANE)


def frame(dtype="float64", seed=0):
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:H, :W]
    d = 0.75 - 0.02 * np.sin(xx / 2.5 + seed) * np.cos(yy / 3.5) ** 2 - 1e-4 * rng.standard_normal((H, W))
    d[5:7, 10:14] = 0  # a hole
    return d.astype(dtype)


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


def test_warp_features_gradient_in_depth_matches_jax():
    d = jnp.asarray(frame())

    def loss(x, backend):
        f = nn.features(x, backend=backend, **OPTS)
        return jnp.sum(f[..., 0] + 0.5 * f[..., 1])

    g_warp = jax.jit(jax.grad(lambda x: loss(x, "warp")))(d)
    g_jax = jax.jit(jax.grad(lambda x: loss(x, "jax")))(d)  # the reference, jitted: one compilation, not op by op
    assert float(jnp.max(jnp.abs(g_jax))) > 1.0  # the entropies do depend on depth here
    np.testing.assert_allclose(np.asarray(g_warp), np.asarray(g_jax), atol=GRAD_FD["atol"], rtol=GRAD_FD["rtol"])


def test_warp_module_nnx_grad_reaches_the_parameters_it_uses():
    d = jnp.asarray(frame())
    m = np.zeros((H, W), bool)
    m[4:36, 4:44] = True
    mod = nn.WrinkleFeatures(CFG, backend="warp", param_dtype=jnp.float64)
    # under nnx.jit: one compilation of the whole gradient (op by op, each primitive is compiled apart)
    grads = nnx.jit(nnx.grad(lambda mm: jnp.sum(mm(d, mask=m, plane=PLANE)[..., -1] ** 2)))(mod)
    assert float(jnp.abs(grads.mix[...]).sum()) > 0
    assert float(jnp.abs(grads.scale_logits[...]).sum()) > 0
    # The Warp kernels vote bilinearly: the entropy temperature is fixed at 1 and gets no gradient.
    assert float(grads.temperature[...]) == 0.0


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
