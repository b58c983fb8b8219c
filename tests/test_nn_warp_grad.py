"""nn with backend="warp" (issue 33, item 12) under jax.grad and nnx.grad: the depth gradient of the Warp
entropy channels against the JAX backend's, and the module's parameter gradients (real Warp kernels on
CPU). Apart from test_nn_warp.py (the forward features) so that xdist's --dist loadfile can run the two
side by side: they share no compilation."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx
from helpers_nn_warp import CFG, H, OPTS, PLANE, W, frame
from tolerances import GRAD_FD

from wrinkle_jax import nn

pytest.importorskip("warp")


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
