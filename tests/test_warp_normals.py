"""estimate_normals and normal_angles on the Warp backend: reference equivalence, JAX, batches."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

wp = pytest.importorskip("warp")
jax = pytest.importorskip("jax")
import jax.numpy as jnp  # noqa: E402

import wrinkle_jax as wj  # noqa: E402
from tolerances import ANGLES, NORMALS, assert_close  # noqa: E402


@st.composite
def depth_case(draw, max_side=40):
    h = draw(st.integers(9, max_side))
    w = draw(st.integers(9, max_side))
    rng = np.random.default_rng(draw(st.integers(0, 2**31 - 1)))
    rr, cc = np.mgrid[0:h, 0:w]
    # A tilted, wavy surface with a step (a depth edge) and sensor noise.
    z = 0.7 + rng.uniform(-2e-3, 2e-3) * cc + rng.uniform(-2e-3, 2e-3) * rr
    z = z + rng.uniform(0, 0.03) * np.sin(cc / rng.uniform(1.5, 6) + rng.uniform(0, 6))
    z = z + rng.uniform(0, 0.03) * np.cos(rr / rng.uniform(1.5, 6))
    z = z + np.where(cc > rng.integers(0, w), rng.choice([0.0, 0.05, 0.2]), 0.0)
    z = z + rng.normal(0, draw(st.sampled_from([0.0, 1e-3])), (h, w))
    holes = rng.random((h, w)) < draw(st.sampled_from([0.0, 0.05, 0.3]))
    z[holes] = rng.choice([0.0, np.nan, np.inf, -1.0], int(holes.sum()))
    z[rng.integers(0, h), rng.integers(0, w)] = 0.5  # an isolated near point
    dtype = draw(st.sampled_from(["float32", "float64", "uint16"]))
    if dtype == "uint16":
        depth = np.where(np.isfinite(z) & (z > 0), np.round(z * 1000), 0).astype(np.uint16)
    else:
        depth = z.astype(dtype)
    method = draw(st.sampled_from(["gradient", "covariance"]))
    window = draw(st.sampled_from([1, 3, 5, 7] if method == "gradient" else [3, 5, 7]))
    factor = draw(st.sampled_from([0.005, 0.02, 0.1]))
    return depth, dict(method=method, window=window, depth_change_factor=factor)


def _degenerate(depth, opts):
    """Pixels whose covariance has a (nearly) repeated smallest eigenvalue: the normal is ill-defined
    there (e.g. three collinear points), and any two eigen-solvers may pick different ones."""
    from wrinkle_jax._src.reference import camera, normals

    z, valid = camera.depth_to_metres(depth)
    pts = camera.depth_to_points(z.astype(np.float64), valid, wj.Intrinsics.kinect_v1(depth.shape))
    h = opts["window"] // 2
    cnt = np.zeros(z.shape)
    s1 = np.zeros(pts.shape)
    s2 = np.zeros(pts.shape[:2] + (3, 3))
    for dr in range(-h, h + 1):
        for dc in range(-h, h + 1):
            take = valid if not (dr or dc) else normals.continuous(z, valid, dr, dc, opts["depth_change_factor"])
            d = np.where(take[..., None], normals.shift(pts, dr, dc, 0) - pts, 0)
            cnt += take
            s1 += d
            s2 += d[..., :, None] * d[..., None, :]
    mean = s1 / np.maximum(cnt, 1)[..., None]
    cov = s2 / np.maximum(cnt, 1)[..., None, None] - mean[..., :, None] * mean[..., None, :]
    ev = np.linalg.eigvalsh(cov)
    return (ev[..., 1] - ev[..., 0]) <= 1e-3 * np.maximum(ev[..., 2], 1e-30)


@settings(max_examples=40, deadline=None)
@given(depth_case(), st.sampled_from([1, 2]))
def test_native_window_sum_equals_warp_language_loop(case, threads):
    """gradient_normals_kernel's native window sum (kernels/_runtime.NATIVE_LOOPS) and its
    Warp-language loop give bit-identical normals (NaN where the same), on one or two row bands."""
    from wrinkle_jax.kernels import _runtime

    depth, opts = case
    opts = dict(opts, method="gradient")
    saved = _runtime.NATIVE_LOOPS, _runtime.CPU_THREADS
    try:
        _runtime.CPU_THREADS = threads
        out = {}
        for loops in ("none", "cpu"):
            _runtime.NATIVE_LOOPS = loops
            out[loops] = wj.estimate_normals(depth, backend="warp", **opts)
    finally:
        _runtime.NATIVE_LOOPS, _runtime.CPU_THREADS = saved
    np.testing.assert_array_equal(out["none"], out["cpu"])


@settings(max_examples=50)
@given(depth_case())
def test_normals_match_reference(case):
    depth, opts = case
    ref = wj.estimate_normals(depth, **opts)
    out = wj.estimate_normals(depth, backend="warp", **opts)
    assert isinstance(out, np.ndarray) and out.dtype == ref.dtype and out.shape == ref.shape
    np.testing.assert_array_equal(np.isnan(out), np.isnan(ref))
    if opts["method"] == "covariance":
        bad = _degenerate(depth, opts)
        out, ref = out[~bad], ref[~bad]
    assert_close(NORMALS, ref.dtype, "warp", out, ref)


def test_normals_jax_jit_vmap_and_gradient():
    rng = np.random.default_rng(0)
    rr, cc = np.mgrid[0:20, 0:23]
    d = 0.7 + 0.02 * np.sin(cc / 3.0) + 0.01 * np.cos(rr / 4.0) + 1e-3 * rng.normal(size=(2, 20, 23))
    d[0, 3, 4] = 0
    for method, window in (("gradient", 3), ("covariance", 5)):
        opts = dict(method=method, window=window)
        ref = wj.estimate_normals(d, **opts)
        out = jax.jit(lambda x: wj.estimate_normals(x, backend="warp", **opts))(jnp.asarray(d))
        assert isinstance(out, jax.Array)
        assert_close(NORMALS, np.float64, "warp", out, ref)
        out = jax.vmap(lambda x: wj.estimate_normals(x, backend="warp", **opts))(jnp.asarray(d))
        assert_close(NORMALS, np.float64, "warp", out, ref)
    # The Warp normals' backward pass is the JAX stage's: the same gradient as backend="jax".
    opts = dict(method="gradient", window=3)
    loss = lambda x, b: jnp.nansum(wj.estimate_normals(x, backend=b, **opts)[..., :2] ** 2)  # noqa: E731
    gw = jax.grad(loss)(jnp.asarray(d[0]), "warp")
    gj = jax.grad(loss)(jnp.asarray(d[0]), "jax")
    np.testing.assert_allclose(np.asarray(gw), np.asarray(gj), atol=1e-8 * float(jnp.max(jnp.abs(gj))))


@st.composite
def normals_case(draw):
    n = draw(st.integers(1, 300))
    rng = np.random.default_rng(draw(st.integers(0, 2**31 - 1)))
    v = rng.normal(size=(n, 3))
    v[:, 2] = -np.abs(v[:, 2])
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    special = np.array([[0, 0, -1], [0, 0, 1], [-1, 0, 0], [-1, -0.0, 0], [1e-9, 0, -1], [0, 1, 0]], float)
    v = np.concatenate([v, special / np.linalg.norm(special, axis=1, keepdims=True)])
    v[rng.random(len(v)) < 0.1] = np.nan
    v[rng.random(len(v)) < 0.05, 0] = np.nan  # NaN in one component only
    dtype = draw(st.sampled_from([np.float32, np.float64]))
    shape = draw(st.sampled_from([(-1, 3), (1, -1, 3)]))
    return v.astype(dtype).reshape(shape)


@settings(max_examples=30)
@given(normals_case())
def test_angles_match_reference(normals):
    ri, ra = wj.normal_angles(normals)
    wi, wa = wj.normal_angles(normals, backend="warp")
    assert wi.dtype == ri.dtype and wi.shape == ri.shape
    np.testing.assert_array_equal(np.isnan(wi), np.isnan(ri))
    np.testing.assert_array_equal(np.isnan(wa), np.isnan(ra))
    assert np.all((wa[np.isfinite(wa)] >= -math.pi) & (wa[np.isfinite(wa)] < math.pi))
    assert_close(ANGLES, ri.dtype, "warp", wi, ri)
    # Azimuth is circular: one ulp at the +-pi seam may wrap to the other side.
    d = np.angle(np.exp(1j * (wa.astype(np.float64) - ra.astype(np.float64))))
    assert_close(ANGLES, ri.dtype, "warp", np.nan_to_num(d), np.zeros_like(d))
    ji, ja = wj.normal_angles(jnp.asarray(normals), backend="warp")
    if jax.default_backend() == "cpu":  # else CUDA's libm: ulps, and the +-pi seam, may differ
        np.testing.assert_array_equal(np.asarray(ji), wi)
        np.testing.assert_array_equal(np.asarray(ja), wa)
    else:
        assert_close(ANGLES, ri.dtype, "warp", ji, wi)


def test_angles_jit_vmap_grad():
    rng = np.random.default_rng(1)
    v = rng.normal(size=(4, 5, 6, 3))
    v[..., 2] = -np.abs(v[..., 2])
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    ri, ra = wj.normal_angles(v)
    f = jax.jit(jax.vmap(lambda x: wj.normal_angles(x, backend="warp")))
    wi, wa = f(jnp.asarray(v))
    assert_close(ANGLES, np.float64, "warp", wi, ri)
    assert_close(ANGLES, np.float64, "warp", wa, ra)

    def loss(x, backend):
        inc, az = wj.normal_angles(x, backend=backend)
        return jnp.sum(jnp.sin(az) * inc)

    np.testing.assert_allclose(jax.grad(loss)(jnp.asarray(v), "warp"), jax.grad(loss)(jnp.asarray(v), "jax"),
                               atol=1e-10)
