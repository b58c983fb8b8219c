"""wrinkledness on the Warp backend: depth -> normals -> angles -> entropy, against the reference."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

wp = pytest.importorskip("warp")
jax = pytest.importorskip("jax")
import jax.numpy as jnp  # noqa: E402

import wrinkle_jax as wj  # noqa: E402
from helpers_warp import window_votes  # noqa: E402
from tolerances import ENTROPY, assert_close  # noqa: E402


def _towel(shape, seed, holes=0.05):
    """A wavy cloth-like depth map in metres with a fold, sensor noise and holes."""
    rng = np.random.default_rng(seed)
    h, w = shape[-2:]
    rr, cc = np.mgrid[0:h, 0:w]
    z = 0.7 + 0.015 * np.sin(cc / rng.uniform(1.5, 4)) * np.cos(rr / rng.uniform(2, 5))
    z = z - 0.03 * np.exp(-((cc - w / 2) ** 2) / 8.0)
    z = z + rng.normal(0, 5e-4, shape)
    z[rng.random(shape) < holes] = 0
    return z


def vote_move_bound(votes, moves=2):
    """The most the entropy (nats) of a window of S votes changes when `moves` votes change bins:
    each changes two counts c by one, and |d(c log c)| <= log S + 1, so |dH| <= 2 (log S + 1) / S."""
    s = np.maximum(votes, 1).astype(np.float64)
    return np.where(votes > 1, moves * 2 * (np.log(s) + 1) / s, 0.0)


@st.composite
def pipeline_case(draw):
    h = draw(st.integers(9, 32))
    w = draw(st.integers(9, 32))
    depth = _towel((h, w), draw(st.integers(0, 2**31 - 1)), holes=draw(st.sampled_from([0.0, 0.1])))
    dtype = draw(st.sampled_from(["float64", "uint16"]))
    depth = (np.round(depth * 1000).astype(np.uint16) if dtype == "uint16" else depth)
    method = draw(st.sampled_from(["gradient", "covariance"]))
    mask = (np.random.default_rng(h * w).random((h, w)) < 0.85) if draw(st.booleans()) else None
    opts = dict(
        window=draw(st.sampled_from([k for k in (3, 5, 7, 9) if k <= min(h, w)])),
        bins=draw(st.sampled_from([8, (6, 12), 16])),
        voting=draw(st.sampled_from(["hard", "soft"])),
        joint=draw(st.booleans()),
        normal_method=method,
        normal_window=draw(st.sampled_from([1, 3, 5] if method == "gradient" else [3, 5])),
        polar_cap=draw(st.sampled_from([None, 0.0, 0.2])),
        stride=draw(st.integers(1, 3)),
        mask=mask,
    )
    return depth, opts


@settings(max_examples=25)
@given(pipeline_case())
def test_wrinkledness_matches_reference(case):
    depth, opts = case
    ref = wj.wrinkledness(depth, **opts)
    out = wj.wrinkledness(depth, backend="warp", **opts)
    assert out.shape == ref.shape
    dt = np.float32 if depth.dtype == np.uint16 else np.float64
    assert out.dtype == dt
    if dt == np.float32 and opts["voting"] == "hard":
        # float32 arccos / atan2 may differ from NumPy's by an ulp, which can move a hard vote across
        # a bin edge: then a few windows differ, each by at most what moving a vote or two can change.
        n = wj.estimate_normals(depth, method=opts["normal_method"], window=opts["normal_window"])
        valid = np.isfinite(n[..., 0]) & (True if opts["mask"] is None else opts["mask"])
        diff = np.abs(out - ref)
        assert np.mean(diff > 1e-4) < 0.05
        moves = 2 if opts["joint"] else 4  # marginal: a pixel's phi and theta votes may both move
        bound = vote_move_bound(window_votes(valid, opts["window"], opts["stride"]), moves)
        assert np.all(diff <= bound + ENTROPY[("float32", "warp")][0])
    else:
        assert_close(ENTROPY, dt, "warp", out, ref)


def test_wrinkledness_float32_soft_jax_jit_vmap():
    depth = _towel((2, 22, 27), 1).astype(np.float32)
    mask = np.random.default_rng(1).random((2, 22, 27)) < 0.9
    opts = dict(window=7, bins=(8, 10), voting="soft", normal_window=3, stride=2)
    ref = wj.wrinkledness(depth, mask=mask, **opts)
    out = wj.wrinkledness(depth, mask=mask, backend="warp", **opts)
    assert out.dtype == np.float32
    assert_close(ENTROPY, np.float32, "warp", out, ref)
    f = jax.jit(lambda d, m: wj.wrinkledness(d, mask=m, backend="warp", **opts))
    g = jax.vmap(lambda d, m: wj.wrinkledness(d, mask=m, backend="warp", **opts))
    for got in (f(jnp.asarray(depth), jnp.asarray(mask)), g(jnp.asarray(depth), jnp.asarray(mask))):
        if jax.default_backend() == "cpu":  # the same kernels on the same device: identical
            np.testing.assert_array_equal(np.asarray(got), out)
        else:
            assert_close(ENTROPY, np.float32, "warp", got, out)


def test_wrinkledness_soft_gradient_matches_jax_backend():
    depth = _towel((18, 21), 2)
    mask = np.random.default_rng(2).random(depth.shape) < 0.9
    opts = dict(window=5, bins=(6, 8), voting="soft", normal_window=3, mask=mask)  # polar cap on (default)
    cot = np.random.default_rng(3).normal(size=depth.shape)

    def loss(d, backend):
        return jnp.sum(wj.wrinkledness(d, backend=backend, **opts) * cot)

    gw = jax.grad(loss)(jnp.asarray(depth), "warp")
    gj = jax.grad(loss)(jnp.asarray(depth), "jax")
    assert float(jnp.max(jnp.abs(gj))) > 1.0
    np.testing.assert_allclose(np.asarray(gw), np.asarray(gj), atol=1e-8 * float(jnp.max(jnp.abs(gj))))
