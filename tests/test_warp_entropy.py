"""angle_entropy on the Warp backend: reference equivalence, jit / vmap / batches, gradients, devices.

Warp runs on its "cpu" device here (one thread per launch); tests that need CUDA skip without it.
"""
import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

wp = pytest.importorskip("warp")
jax = pytest.importorskip("jax")
import jax.numpy as jnp  # noqa: E402

import wrinkle_jax as wj  # noqa: E402
from tolerances import ENTROPY, GRAD_FD, assert_close  # noqa: E402
from wrinkle_jax import kernels  # noqa: E402

HAS_CUDA = any(d.is_cuda for d in wp.get_devices())
needs_cuda = pytest.mark.skipif(not HAS_CUDA, reason="needs a CUDA device")


def assert_same_kernels(jax_out, numpy_out, dtype, table=ENTROPY):
    """JAX input runs on JAX's default device, NumPy input on Warp's CPU: identical results when
    both are the CPU, within the float tolerance otherwise (CUDA's libm differs by ulps)."""
    if jax.default_backend() == "cpu":
        np.testing.assert_array_equal(np.asarray(jax_out), numpy_out)
    else:
        assert_close(table, dtype, "warp", jax_out, numpy_out)


@pytest.fixture
def x64():
    """float64 in JAX for this test (conftest enables it for the session; restore whatever was set)."""
    old = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", old)


@st.composite
def entropy_case(draw, min_side=9, max_side=40):
    h = draw(st.integers(min_side, max_side))
    w = draw(st.integers(min_side, max_side))
    window = draw(st.sampled_from(list(range(3, min(15, h, w) + 1, 2))))
    n_phi = draw(st.integers(1, 16))
    n_theta = draw(st.integers(1, 16))
    lo, hi = draw(st.sampled_from([(0.0, math.pi / 2), (0.1, 1.3)]))
    dtype = draw(st.sampled_from([np.float64, np.float32]))
    rng = np.random.default_rng(draw(st.integers(0, 2**31 - 1)))
    kind = draw(st.sampled_from(["uniform", "edges", "clustered"]))
    if kind == "uniform":
        inc = rng.uniform(0, math.pi, (h, w))  # beyond hi clamps to the last bin
        az = rng.uniform(-math.pi, math.pi, (h, w))
    elif kind == "edges":
        # Exactly at and next to bin edges (and at the +-pi seam): where a vote's bin is decided.
        eps = rng.choice([0.0, 0.0, 1e-12, -1e-12, 1e-7, -1e-7], (h, w))
        inc = lo + rng.integers(0, n_phi + 1, (h, w)) * (hi - lo) / n_phi + eps
        az = -math.pi + rng.integers(0, n_theta + 1, (h, w)) * 2 * math.pi / n_theta + eps
        inc = np.clip(inc, 0, math.pi)
        az = np.where(az >= math.pi, az - 2 * math.pi, az)
        az = np.where(az < -math.pi, az + 2 * math.pi, az)
    else:  # a flat-ish surface: most normals near the pole, where the cap matters
        inc = np.abs(rng.normal(0.1, 0.15, (h, w)))
        az = rng.uniform(-math.pi, math.pi, (h, w))
    holes = rng.random((h, w)) < draw(st.sampled_from([0.0, 0.1, 0.5]))
    inc[holes] = np.nan
    az[holes & (rng.random((h, w)) < 0.5)] = np.nan
    masking = draw(st.sampled_from(["none", "random", "blobs"]))
    valid = None
    if masking == "random":
        valid = rng.random((h, w)) < 0.8
    elif masking == "blobs":  # a cloth-like mask: large empty areas, where the kernels skip empty windows
        valid = np.zeros((h, w), bool)
        for _ in range(int(rng.integers(1, 4))):
            y0, x0 = rng.integers(0, h), rng.integers(0, w)
            valid[y0:y0 + int(rng.integers(1, h // 2 + 2)), x0:x0 + int(rng.integers(1, w // 2 + 2))] = True
    voting = draw(st.sampled_from(["hard", "soft"]))
    opts = dict(
        window=window,
        bins=(n_phi, n_theta),
        voting=voting,
        joint=draw(st.booleans()),
        stride=draw(st.sampled_from([1, 2, 3, 5])) if window == 3 else draw(st.integers(1, 3)),
        polar_cap=draw(st.sampled_from([0.0, 0.05, 0.3])),
        base=draw(st.sampled_from([None, 2.0])),
        inclination_range=(lo, hi),
        valid=valid,
    )
    return inc.astype(dtype), az.astype(dtype), opts


@settings(max_examples=60)
@given(entropy_case())
def test_matches_reference(case):
    inc, az, opts = case
    ref = wj.angle_entropy(inc, az, backend="numpy", **opts)
    out = wj.angle_entropy(inc, az, backend="warp", **opts)
    assert isinstance(out, np.ndarray) and out.dtype == inc.dtype
    s = opts["stride"]
    assert out.shape == ref.shape == (math.ceil(inc.shape[0] / s), math.ceil(inc.shape[1] / s))
    assert_close(ENTROPY, inc.dtype, "warp", out, ref)


@settings(max_examples=15)
@given(entropy_case(max_side=24))
def test_jax_input_matches_numpy_input(case):
    inc, az, opts = case
    out_np = wj.angle_entropy(inc, az, backend="warp", **opts)
    if opts["valid"] is not None:
        opts["valid"] = jnp.asarray(opts["valid"])
    out = wj.angle_entropy(jnp.asarray(inc), jnp.asarray(az), backend="warp", **opts)
    assert isinstance(out, jax.Array) and out.dtype == inc.dtype
    assert_same_kernels(out, out_np, inc.dtype)


def _angles(shape, seed, dtype=np.float64):
    rng = np.random.default_rng(seed)
    inc = np.abs(rng.normal(0.4, 0.4, shape))
    az = rng.uniform(-math.pi, math.pi, shape)
    inc[rng.random(shape) < 0.05] = np.nan
    return inc.astype(dtype), az.astype(dtype)


def test_skimage_oracle_full_frame_border_and_stride():
    # Larger than the hypothesis cases: many strips of the sliding pass and the image border.
    inc, az = _angles((70, 90), 0)
    for opts in (dict(window=15, bins=16), dict(window=9, bins=(8, 12), stride=2, joint=False, polar_cap=0.1)):
        for voting in ("hard", "soft"):
            ref = wj.angle_entropy(inc, az, voting=voting, **opts)
            out = wj.angle_entropy(inc, az, voting=voting, backend="warp", **opts)
            assert_close(ENTROPY, np.float64, "warp", out, ref)


def test_constant_angles_zero_and_empty_windows_zero():
    inc = np.full((12, 14), 0.4)
    az = np.full((12, 14), 1.0)
    for voting in ("hard", "soft"):
        assert np.all(wj.angle_entropy(inc, az, window=5, backend="warp", voting="hard") == 0)
    inc[:, :7] = np.nan  # windows wholly inside the hole hold no vote
    out = wj.angle_entropy(inc, az, window=3, voting="soft", backend="warp")
    assert np.all(out[:, :5] == 0) and np.all(np.isfinite(out))


def test_four_codes_give_two_bits():
    # A 2-periodic pattern of the four bins of a 2 x 2 grid: a window of 2k x 2k... odd windows hold
    # (k+1, k) splits; the whole-image window at the centre is within 1e-3 of 2 bits.
    h = w = 31
    rr, cc = np.mgrid[0:h, 0:w]
    code = 2 * (rr % 2) + (cc % 2)
    inc = (code // 2 + 0.5) * (math.pi / 2) / 2
    az = -math.pi + (code % 2 + 0.5) * math.pi
    out = wj.angle_entropy(inc, az, window=31, bins=(2, 2), base=2, backend="warp")
    p = np.array([16 * 16, 16 * 15, 15 * 16, 15 * 15]) / 31**2
    assert out[15, 15] == pytest.approx(-(p * np.log2(p)).sum(), abs=1e-12)


@pytest.mark.parametrize("voting", ["hard", "soft"])
def test_deterministic(voting):
    inc, az = _angles((40, 37), 1)
    a = wj.angle_entropy(inc, az, window=9, bins=12, voting=voting, polar_cap=0.1, backend="warp")
    b = wj.angle_entropy(inc, az, window=9, bins=12, voting=voting, polar_cap=0.1, backend="warp")
    np.testing.assert_array_equal(a, b)


def test_batch_jit_and_vmap():
    inc, az = _angles((3, 21, 26), 2)
    opts = dict(window=7, bins=(6, 9), voting="soft", polar_cap=0.2, stride=2)
    ref = np.stack([wj.angle_entropy(i, a, **opts) for i, a in zip(inc, az)])
    out_np = wj.angle_entropy(inc, az, backend="warp", **opts)
    assert_close(ENTROPY, np.float64, "warp", out_np, ref)
    ji, ja = jnp.asarray(inc), jnp.asarray(az)
    f = jax.jit(lambda i, a: wj.angle_entropy(i, a, backend="warp", **opts))
    assert_close(ENTROPY, np.float64, "warp", f(ji, ja), ref)
    g = jax.vmap(lambda i, a: wj.angle_entropy(i, a, backend="warp", **opts))
    assert_close(ENTROPY, np.float64, "warp", g(ji, ja), ref)
    # vmap over batches: [2, 3, H, W] arrives as one launch of 6 images.
    two = jax.vmap(lambda i, a: wj.angle_entropy(i, a, backend="warp", **opts))
    out2 = two(jnp.stack([ji, ji[::-1]]), jnp.stack([ja, ja[::-1]]))
    assert_close(ENTROPY, np.float64, "warp", out2, np.stack([ref, ref[::-1]]))
    # an unbatched valid mask broadcast against a vmapped batch
    valid = np.random.default_rng(0).random((21, 26)) > 0.3
    h = jax.vmap(lambda i, a: wj.angle_entropy(i, a, valid=jnp.asarray(valid), backend="warp", **opts))
    ref_v = np.stack([wj.angle_entropy(i, a, valid=valid, **opts) for i, a in zip(inc, az)])
    assert_close(ENTROPY, np.float64, "warp", h(ji, ja), ref_v)


GRAD_CASES = [
    dict(window=5, bins=(6, 8), joint=True, polar_cap=0.0, stride=1),
    dict(window=5, bins=(6, 8), joint=True, polar_cap=0.3, stride=2),
    dict(window=7, bins=(5, 7), joint=False, polar_cap=0.0, stride=1, base=2.0),
    dict(window=3, bins=(4, 6), joint=False, polar_cap=0.3, stride=3),
]


@pytest.mark.parametrize("mask", ["random", "blobs"])
@pytest.mark.parametrize("opts", GRAD_CASES)
def test_soft_gradient_matches_jax_backend(opts, mask, x64):
    inc, az = _angles((15, 19), 3)
    valid = np.random.default_rng(3).random(inc.shape) > 0.1
    if mask == "blobs":  # large empty areas, where the kernels skip empty windows
        valid = np.zeros(inc.shape, bool)
        valid[2:7, 3:9] = True
        valid[10:14, 12:17] = True
    cot = np.random.default_rng(4).normal(size=wj.angle_entropy(inc, az, voting="soft", **opts).shape)

    def loss(i, a, backend):
        return jnp.sum(wj.angle_entropy(i, a, voting="soft", valid=valid, backend=backend, **opts) * cot)

    ji, ja = jnp.asarray(inc), jnp.asarray(az)
    gw = jax.grad(loss, argnums=(0, 1))(ji, ja, "warp")
    gj = jax.grad(loss, argnums=(0, 1))(ji, ja, "jax")
    for a, b in zip(gw, gj):
        assert np.all(np.isfinite(a))
        np.testing.assert_allclose(np.asarray(a), np.nan_to_num(np.asarray(b)), atol=1e-10, rtol=1e-9)
    assert float(jnp.max(jnp.abs(gw[0]))) > 0.1  # the test is not vacuous


def test_soft_gradient_finite_differences(x64):
    from jax.test_util import check_grads

    inc, az = _angles((11, 12), 5)
    inc, az = np.nan_to_num(inc, nan=0.3), az
    opts = dict(window=5, bins=(5, 6), voting="soft", polar_cap=0.2, backend="warp")
    f = lambda i, a: wj.angle_entropy(i, a, **opts)  # noqa: E731
    check_grads(f, (jnp.asarray(inc), jnp.asarray(az)), order=1, modes=["rev"], atol=GRAD_FD["atol"],
                rtol=GRAD_FD["rtol"], eps=GRAD_FD["eps"])


def test_float32_gradient_close_to_float64(x64):
    inc, az = _angles((15, 17), 6)
    opts = dict(window=5, bins=8, voting="soft", backend="warp")
    loss = lambda i, a: jnp.sum(wj.angle_entropy(i, a, **opts))  # noqa: E731
    g64 = jax.grad(loss)(jnp.asarray(inc), jnp.asarray(az))
    g32 = jax.grad(loss)(jnp.asarray(inc, jnp.float32), jnp.asarray(az, jnp.float32))
    assert g32.dtype == jnp.float32
    # float32 angles move the bilinear weights by ~1e-7 relative; the gradient follows.
    np.testing.assert_allclose(np.asarray(g32), np.asarray(g64), atol=1e-3, rtol=1e-3)


def test_hard_gradient_is_zero_and_jit_grad_vmap(x64):
    inc, az = _angles((3, 13, 14), 7)
    ji, ja = jnp.asarray(inc), jnp.asarray(az)
    hard = jax.grad(lambda i: jnp.sum(wj.angle_entropy(i, ja[0], window=5, backend="warp")))(ji[0])
    assert np.all(np.asarray(hard) == 0)
    opts = dict(window=5, bins=7, voting="soft", joint=False)
    fw = jax.jit(jax.vmap(jax.grad(lambda i, a: jnp.sum(wj.angle_entropy(i, a, backend="warp", **opts)))))
    fj = jax.jit(jax.vmap(jax.grad(lambda i, a: jnp.sum(wj.angle_entropy(i, a, backend="jax", **opts)))))
    np.testing.assert_allclose(np.asarray(fw(ji, ja)), np.nan_to_num(np.asarray(fj(ji, ja))), atol=1e-10)


def test_unsupported_device_is_an_error():
    inc, az = _angles((9, 9), 8)
    opts = dict(valid=None, window=3, bins=(4, 4), voting="hard", joint=True, base=math.e, stride=1,
                inclination_range=(0.0, math.pi / 2), polar_cap=0.0)
    with pytest.raises(ValueError, match="device must be one of"):
        kernels.angle_entropy(inc, az, device="tpu:0", **opts)
    with pytest.raises(ValueError, match="device must be one of"):
        kernels.angle_entropy(inc, az, device="cuda:99", **opts)
    with pytest.raises(ValueError, match="NumPy inputs only"):
        kernels.angle_entropy(jnp.asarray(inc), jnp.asarray(az), device="cpu", **opts)
    out = kernels.angle_entropy(inc, az, device="cpu", **opts)
    assert_close(ENTROPY, np.float64, "warp", out, wj.angle_entropy(inc, az, window=3, bins=4))


@needs_cuda
@pytest.mark.parametrize("voting", ["hard", "soft"])
def test_cuda_matches_cpu(voting):
    inc, az = _angles((2, 60, 75), 9)
    opts = dict(valid=None, window=11, bins=(16, 16), voting=voting, joint=voting == "hard", base=math.e,
                stride=2, inclination_range=(0.0, math.pi / 2), polar_cap=0.1)
    cpu = kernels.angle_entropy(inc, az, device="cpu", **opts)
    gpu = kernels.angle_entropy(inc, az, device="cuda:0", **opts)
    # Integer counts and fixed-point Q: independent of the thread layout; CUDA's log may differ from
    # the CPU's by an ulp, which moves a fixed-point c log c by one unit (2^-40 or finer).
    np.testing.assert_allclose(gpu, cpu, atol=1e-12, rtol=0)


@needs_cuda
def test_cuda_jax_gradient(x64):
    if not any(d.platform == "gpu" for d in jax.devices()):
        pytest.skip("JAX has no GPU here")
    inc, az = _angles((20, 24), 10)
    opts = dict(window=7, bins=8, voting="soft", polar_cap=0.1)
    gpu = jax.devices("gpu")[0]
    ji, ja = jax.device_put(jnp.asarray(inc), gpu), jax.device_put(jnp.asarray(az), gpu)
    gw = jax.grad(lambda i: jnp.sum(wj.angle_entropy(i, ja, backend="warp", **opts)))(ji)
    gj = jax.grad(lambda i: jnp.sum(wj.angle_entropy(i, ja, backend="jax", **opts)))(ji)
    np.testing.assert_allclose(np.asarray(gw), np.nan_to_num(np.asarray(gj)), atol=1e-9)


def test_import_wrinkle_jax_does_not_import_warp_and_missing_warp_says_how_to_install():
    code = "import sys, wrinkle_jax; assert 'warp' not in sys.modules, 'warp imported'"
    subprocess.run([sys.executable, "-c", code], check=True)
    code = (
        "import sys; sys.modules['warp'] = None\n"
        "try:\n    import wrinkle_jax.kernels\nexcept ImportError as e:\n"
        "    assert 'pip install warp-lang' in str(e), e\nelse:\n    raise SystemExit('no ImportError')\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


@settings(max_examples=40, deadline=None)
@given(entropy_case(), st.sampled_from([None, (3, 4, 3, "thread"), (2, 7, 5, "bin")]))
def test_native_loops_equal_warp_language_loops(case, plan):
    """The sliding kernels' native inner loops (kernels/_runtime.NATIVE_LOOPS, C++ on raw pointers)
    and the Warp-language loops they replace give bit-identical maps, hard and soft, and (soft)
    bit-identical gradients, with any layout."""
    from wrinkle_jax.kernels import _runtime
    from wrinkle_jax.kernels import entropy as kentropy

    inc, az, opts = case
    cot = np.random.default_rng(inc.size).normal(size=wj.angle_entropy(inc, az, **opts).shape)

    def grads():
        def loss(i, a):
            return jnp.sum(wj.angle_entropy(i, a, backend="warp", **opts) * cot)
        return [np.asarray(g) for g in jax.grad(loss, argnums=(0, 1))(jnp.asarray(inc), jnp.asarray(az))]

    saved = _runtime.NATIVE_LOOPS, kentropy.FORCE_PLAN, kentropy.SCRATCH_LAYOUT
    try:
        kentropy.FORCE_PLAN = None if plan is None else plan[:3]
        kentropy.SCRATCH_LAYOUT = "thread" if plan is None else plan[3]
        out = {}
        for loops in ("none", "cpu"):
            _runtime.NATIVE_LOOPS = loops
            out[loops] = [wj.angle_entropy(inc, az, backend="warp", **opts)]
            if opts["voting"] == "soft":
                out[loops] += grads()
    finally:
        _runtime.NATIVE_LOOPS, kentropy.FORCE_PLAN, kentropy.SCRATCH_LAYOUT = saved
    for a, b in zip(out["none"], out["cpu"], strict=True):
        np.testing.assert_array_equal(a, b)


@settings(max_examples=60, deadline=None)
@given(entropy_case(), st.sampled_from([256, 32, 7, 1]))
def test_block_forward_equals_thread_kernels(case, block_dim):
    """The block-shared forward kernel (kernels/entropy.py block_forward_kernel, CUDA's forward),
    run on the CPU with its block's threads emulated one by one (BLOCK_FORWARD "all"), gives maps
    bit-identical to the thread kernels', hard and soft, joint and marginal, any stride, with any
    number of threads a block (the round-robin deal of the votes, runs shorter and longer than a
    block)."""
    from wrinkle_jax.kernels import entropy as kentropy

    inc, az, opts = case
    ref = wj.angle_entropy(inc, az, backend="warp", **opts)
    saved = kentropy.BLOCK_FORWARD, kentropy.BLOCK_DIM
    try:
        kentropy.BLOCK_FORWARD, kentropy.BLOCK_DIM = "all", block_dim
        out = wj.angle_entropy(inc, az, backend="warp", **opts)
    finally:
        kentropy.BLOCK_FORWARD, kentropy.BLOCK_DIM = saved
    np.testing.assert_array_equal(out, ref)


@settings(max_examples=30, deadline=None)
@given(entropy_case(max_side=28), st.sampled_from([256, 32, 7, 1]), st.sampled_from([1400, 40, 5]))
def test_block_backward_equals_thread_kernels(case, block_dim, chunk):
    """The block-shared backward kernel (block_backward_kernel: micro-steps of read and write phases,
    bins cut into chunks), run on the CPU with its block's threads emulated one by one
    (BLOCK_BACKWARD "all"), gives the thread kernels' gradients to float64 rounding, any number of
    threads a block (few threads: many micro-steps a step) and chunk of bins (one or many)."""
    from wrinkle_jax.kernels import entropy as kentropy

    inc, az, opts = case
    opts = dict(opts, voting="soft")
    inc, az = inc.astype(np.float64), az.astype(np.float64)
    cot = np.random.default_rng(inc.size).normal(size=wj.angle_entropy(inc, az, **opts).shape)

    def grads():
        def loss(i, a):
            return jnp.sum(wj.angle_entropy(i, a, backend="warp", **opts) * cot)
        return [np.asarray(g) for g in jax.grad(loss, argnums=(0, 1))(jnp.asarray(inc), jnp.asarray(az))]

    assert jax.config.jax_enable_x64  # conftest: float64 stays float64
    ref = grads()
    saved = kentropy.BLOCK_BACKWARD, kentropy.BLOCK_DIM, kentropy.BLOCK_BACKWARD_CHUNK
    try:
        kentropy.BLOCK_BACKWARD, kentropy.BLOCK_DIM, kentropy.BLOCK_BACKWARD_CHUNK = "all", block_dim, chunk
        out = grads()
    finally:
        kentropy.BLOCK_BACKWARD, kentropy.BLOCK_DIM, kentropy.BLOCK_BACKWARD_CHUNK = saved
    scale = max(1.0, max(float(np.max(np.abs(g))) for g in ref))
    for a, b in zip(out, ref, strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * scale)


def test_block_plan_and_bad_setting(monkeypatch):
    """Which passes take the block kernels: CUDA passes whose forward counts fit BLOCK_BINS of shared
    memory (hard counts take half the room; the backward cuts its bins into chunks), of images at
    most BLOCK_MAX_COLS wide; an unknown BLOCK_FORWARD / BLOCK_BACKWARD is an error."""
    from wrinkle_jax.kernels import entropy as kentropy

    cpu, cuda = wp.get_device("cpu"), type("Dev", (), {"is_cpu": False})()
    n = kentropy.BLOCK_BINS
    use = kentropy.use_block
    assert use(cuda, kentropy.SOFT, 64 * 64 + 1, 640, 480)
    assert use(cuda, kentropy.SOFT, n) and not use(cuda, kentropy.SOFT, n + 1)
    assert use(cuda, kentropy.HARD, 2 * n) and not use(cuda, kentropy.HARD, 2 * n + 1)
    assert use(cuda, kentropy.BACKWARD, 128 * 128 + 1, 1280, 960)
    assert not use(cuda, kentropy.SOFT, 17, kentropy.BLOCK_MAX_COLS + 1, 10)
    assert not use(cuda, kentropy.BACKWARD, 17, 10, 65536)
    assert not use(cpu, kentropy.SOFT, 17) and not use(cpu, kentropy.BACKWARD, 17)
    monkeypatch.setattr(kentropy, "BLOCK_FORWARD", "all")
    assert use(cpu, kentropy.SOFT, 17) and not use(cpu, kentropy.BACKWARD, 17)
    monkeypatch.setattr(kentropy, "BLOCK_FORWARD", "none")
    monkeypatch.setattr(kentropy, "BLOCK_BACKWARD", "all")
    assert not use(cuda, kentropy.SOFT, 17) and use(cpu, kentropy.BACKWARD, 17)
    monkeypatch.setattr(kentropy, "BLOCK_FORWARD", "gpu")
    with pytest.raises(ValueError, match="BLOCK_FORWARD.*'cuda', 'all' or 'none'.*got 'gpu'"):
        use(cuda, kentropy.SOFT, 17)
    monkeypatch.setattr(kentropy, "BLOCK_BACKWARD", 1)
    with pytest.raises(ValueError, match="BLOCK_BACKWARD.*got 1"):
        use(cuda, kentropy.BACKWARD, 17)


@pytest.mark.parametrize("plan", [(3, 4, 3, "thread"), (2, 7, 1000, "bin"), (1, 1, 2, "thread"), (5, 3, 1, "bin")])
def test_cuda_layout_on_cpu(plan, x64, monkeypatch):
    """The CUDA launch layout (tiles, threads sharing tasks and scratch, both scratch layouts), run
    on the CPU: forward and backward must not depend on it. Hard and soft maps are exact (integer
    counts, fixed-point Q), so they are bit-identical whatever the layout."""
    from wrinkle_jax.kernels import entropy as kentropy

    inc, az = _angles((2, 23, 29), 11)
    opts = dict(window=5, bins=(6, 7), polar_cap=0.2, stride=2)
    cot = np.random.default_rng(12).normal(size=(2, 12, 15))
    results = {}
    for forced in (None, plan):
        monkeypatch.setattr(kentropy, "FORCE_PLAN", None if forced is None else forced[:3])
        monkeypatch.setattr(kentropy, "SCRATCH_LAYOUT", "thread" if forced is None else forced[3])
        res = [wj.angle_entropy(inc, az, voting=v, joint=j, backend="warp", **opts)
               for v in ("hard", "soft") for j in (True, False)]
        res.append(jax.grad(lambda i, a: jnp.sum(wj.angle_entropy(i, a, voting="soft", backend="warp", **opts) * cot),
                            argnums=(0, 1))(jnp.asarray(inc), jnp.asarray(az)))
        results[forced] = res
    for a, b in zip(results[None][:4], results[plan][:4]):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(results[None][4], results[plan][4]):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-12)


def test_fast_log_matches_libm():
    """The CPU kernels' table-driven log (kernels/entropy.py fast_log) against NumPy's log over the
    counts it meets (1e-9 up to window^2 of the largest windows), at powers of two, table edges and
    next to 1: within 4e-15 absolute and 1e-13 relative."""
    from wrinkle_jax.kernels import entropy as kentropy

    @wp.kernel
    def logs(x: wp.array(dtype=wp.float64), out: wp.array(dtype=wp.float64)):
        i = wp.tid()
        out[i] = kentropy.fast_log(x[i])

    rng = np.random.default_rng(3)
    n_tab = 2**kentropy._LOG_BITS  # the table's entries and the edges between them
    edges = np.ldexp(1.0 + np.arange(2 * n_tab + 1) / (2 * n_tab), rng.integers(-30, 16, 2 * n_tab + 1))
    x = np.concatenate([np.exp(rng.uniform(math.log(1e-9), math.log(1e5), 200_000)), np.arange(1.0, 5000.0),
                        np.ldexp(1.0, np.arange(-30, 17)), edges, np.nextafter(edges, 0), np.nextafter(edges, 3e5),
                        [1.0 - 2**-53, 1.0 + 2**-52, 1e-9, 4225.0, 66049.0]])
    out = wp.zeros(len(x), dtype=wp.float64, device="cpu")
    wp.launch(logs, dim=len(x), inputs=[wp.array(x, dtype=wp.float64, device="cpu")], outputs=[out], device="cpu")
    got, ref = out.numpy(), np.log(x)
    err = np.abs(got - ref)
    assert err.max() <= 4e-15, (err.max(), x[np.argmax(err)])
    rel = err[np.abs(ref) > 1e-2] / np.abs(ref[np.abs(ref) > 1e-2])
    assert rel.max() <= 1e-13, rel.max()
    assert got[np.flatnonzero(x == 1.0)[0]] == 0.0


def test_cpu_bands_balance_estimated_cost():
    """_bands cuts the tasks into contiguous ranges covering all of them, of about equal cost where the
    costs are uneven, and into equal counts without costs."""
    from wrinkle_jax.kernels import _runtime
    from wrinkle_jax.kernels import entropy as kentropy

    cpu = wp.get_device("cpu")
    old = _runtime.CPU_THREADS
    try:
        _runtime.CPU_THREADS = 3
        costs = np.array([0, 0, 0, 0, 50, 50, 10, 10, 10, 10, 10, 10, 0, 0, 0, 0], np.int64)
        bands = kentropy._bands(cpu, len(costs), 1, costs)
        assert bands[0][0] == 0 and bands[-1][1] == len(costs)
        assert all(a[1] == b[0] for a, b in zip(bands[:-1], bands[1:]))
        # goals 53.3 and 106.7 of 160: the nearer edges hold 50 and 110
        assert [int(costs[a:b].sum()) for a, b in bands] == [50, 60, 50]
        assert kentropy._bands(cpu, 9, 1) == [(0, 3), (3, 6), (6, 9)]
        assert kentropy._bands(cpu, 2, 1, np.array([5, 0])) == [(0, 1), (1, 2)]
        assert kentropy._bands(cpu, len(costs), 1, lambda: costs) == bands  # costs computed on demand
        assert kentropy._bands(cpu, 9, 1, lambda: None) == [(0, 3), (3, 6), (6, 9)]

        def never():
            raise AssertionError("costs computed for a pass that is not split")

        assert kentropy._bands(cpu, 1, 1, never) == [(0, 1)]
        assert kentropy._bands(cpu, 9, 4, never) == [(0, 9)]  # a multi-threaded launch is one band
        assert kentropy._band_costs(None, 1, 7, 1, 4, 5, 8, 10) is None  # tiles narrower than a row
        _runtime.CPU_THREADS = 1
        assert kentropy._bands(cpu, len(costs), 1, costs) == [(0, len(costs))]
        assert kentropy._bands(cpu, len(costs), 1, never) == [(0, len(costs))]
    finally:
        _runtime.CPU_THREADS = old


def test_cpu_plan_bounds_the_window_rebuild():
    """CPU tiles are whole rows, about CPU_TILES_PER_BAND a thread, but none so short that rebuilding a
    tile's first window (w^2) costs more than CPU_TILE_REBUILD_SHARE of sliding it (2 w W a row),
    unless the frame is so small that fewer than 4 tiles a thread would be left."""
    from wrinkle_jax.kernels import _runtime
    from wrinkle_jax.kernels import entropy as kentropy

    cpu = wp.get_device("cpu")
    old = _runtime.CPU_THREADS
    try:
        _runtime.CPU_THREADS = 2
        share = kentropy.CPU_TILE_REBUILD_SHARE
        for (h, w, window), want in {(480, 640, 33): 4, (120, 160, 65): 11, (240, 320, 65): 6,
                                     (40, 23, 7): 5}.items():
            tr, tc, tasks, threads = kentropy._plan(cpu, 1, h, w, 4096, 4, window, w)
            assert (tr, tc, threads) == (want, w, 1), (h, w, window, tr)
            assert tasks == -(-h // tr) and tasks >= 8
            if tasks > 8 * 2:  # not held back by the 4 tiles a thread
                assert window / (2 * tr * w) <= share
        _runtime.CPU_THREADS = 1
        assert kentropy._plan(cpu, 1, 480, 640, 4096, 4, 33, 640)[:3] == (480, 640, 1)
    finally:
        _runtime.CPU_THREADS = old


def test_cuda_plan_threads_fit_the_scratch_cap_and_the_device_share():
    """CUDA plans: as many threads as tasks while their histograms fit under SCRATCH_BYTES and
    SCRATCH_SHARE of the device's memory (the backward pass, 32 bytes a bin, is the one it limits)."""
    from types import SimpleNamespace

    from wrinkle_jax.kernels import entropy as kentropy

    big = SimpleNamespace(is_cpu=False, total_memory=80 * 2**30)  # an H100: the 6 GiB cap holds
    tr, tc, tasks, threads = kentropy._plan(big, 32, 480, 640, 4096, 32, 33, 640)
    assert (tr, tc) == kentropy.CUDA_TILES[0] and tasks == 32 * 60 * 20
    assert threads == min(tasks, kentropy.SCRATCH_BYTES // (4096 * 32)) == 38400
    small = SimpleNamespace(is_cpu=False, total_memory=16 * 2**30)  # 1/8 of 16 GiB: 2 GiB of scratch
    assert kentropy._plan(small, 32, 480, 640, 4096, 32, 33, 640)[3] == 2 * 2**30 // (4096 * 32) == 16384
    unknown = SimpleNamespace(is_cpu=False, total_memory=0)  # no size reported: the cap alone
    assert kentropy._plan(unknown, 32, 480, 640, 4096, 32, 33, 640)[3] == 38400
    one = kentropy._plan(big, 1, 960, 1280, 4096, 32, 65, 1280)  # one frame: bounded by its tasks
    assert one[3] == one[2] == 120 * 40
    # the backward pass's own tiles: (4, 32) at batch 32 (76800 tasks, as many threads as the cap holds)
    back = kentropy._plan(big, 32, 480, 640, 4096, 32, 33, 640, tiles=kentropy.CUDA_BACKWARD_TILES)
    assert back == (4, 32, 32 * 120 * 20, kentropy.SCRATCH_BYTES // (4096 * 32)) == (4, 32, 76800, 49152)
    assert kentropy._plan(big, 1, 100, 120, 4096, 32, 33, 120, tiles=kentropy.CUDA_BACKWARD_TILES)[:2] == (2, 8)


@pytest.mark.parametrize("n_threads", [2, 3])
def test_cpu_bands_follow_the_votes(n_threads, x64, monkeypatch):
    """Votes only in a few rows (a cloth in one part of the frame): the bands are cut by estimated
    cost, not into equal row counts, and the maps (hard and soft, stride 1 and 2, a batch whose frames
    differ) and the gradient equal one band's."""
    from wrinkle_jax.kernels import _runtime
    from wrinkle_jax.kernels import entropy as kentropy

    inc, az = _angles((2, 40, 23), 21)
    valid = np.zeros(inc.shape, bool)
    valid[0, 3:12, 4:20] = True
    valid[1, 30:38, :] = True
    cot = np.random.default_rng(22).normal(size=inc.shape)
    seen = []
    real_bands = kentropy._bands

    def spy(device, tasks, threads, costs=None):
        bands = real_bands(device, tasks, threads, costs)
        seen.append(bands)
        return bands

    monkeypatch.setattr(kentropy, "_bands", spy)
    results = []
    for p in (1, n_threads):
        monkeypatch.setattr(_runtime, "CPU_THREADS", p)
        res = [wj.angle_entropy(inc, az, valid=valid, voting=v, window=w, stride=s, bins=(8, 9), backend="warp")
               for v in ("hard", "soft") for w, s in ((7, 1), (5, 2))]
        res.append(jax.grad(lambda i, a: jnp.sum(wj.angle_entropy(i, a, valid=jnp.asarray(valid), voting="soft",
                                                                  window=7, bins=(8, 9), backend="warp") * cot),
                            argnums=(0, 1))(jnp.asarray(inc), jnp.asarray(az)))
        results.append(res)
    cut = [b for b in seen if len(b) > 1]
    equal = [[(t * i // len(b), t * (i + 1) // len(b)) for i in range(len(b))] for b in cut for t in [b[-1][1]]]
    assert cut and all(b != e for b, e in zip(cut, equal)), cut  # not the equal-count split
    for a, b in zip(results[0][:4], results[1][:4]):
        np.testing.assert_array_equal(a, b)
        assert np.max(a) > 0.5
    for a, b in zip(results[0][4], results[1][4]):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-12)
        assert float(jnp.max(jnp.abs(a))) > 0.1


@pytest.mark.parametrize("n_threads", [2, 3])
def test_cpu_row_bands_run_from_threads(n_threads, x64, monkeypatch):
    """_runtime.CPU_THREADS > 1: the frame is cut into row bands launched concurrently from Python threads;
    the maps are bit-identical to one band, the gradient equal up to the order of its float sums."""
    from wrinkle_jax.kernels import _runtime

    inc, az = _angles((2, 31, 26), 13)
    opts = dict(window=7, bins=(8, 9), polar_cap=0.1)
    cot = np.random.default_rng(14).normal(size=inc.shape)
    results = []
    for p in (1, n_threads):
        monkeypatch.setattr(_runtime, "CPU_THREADS", p)
        res = [wj.angle_entropy(inc[0], az[0], voting=v, joint=j, backend="warp", **opts)
               for v in ("hard", "soft") for j in (True, False)]
        res.append(wj.angle_entropy(inc, az, voting="soft", backend="warp", **opts))
        res.append(jax.grad(lambda i, a: jnp.sum(wj.angle_entropy(i, a, voting="soft", backend="warp", **opts) * cot),
                            argnums=(0, 1))(jnp.asarray(inc), jnp.asarray(az)))
        results.append(res)
    for a, b in zip(results[0][:5], results[1][:5]):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(results[0][5], results[1][5]):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-12)
        assert float(jnp.max(jnp.abs(a))) > 0.1
