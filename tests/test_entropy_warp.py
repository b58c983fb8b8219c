"""Entropy stage, Warp backend: every Warp device (cpu; cuda skipped when absent) against the reference and
the JAX backend, its gradients, then the Warp engine's own checks (its layouts, native loops, block kernels
and plans, passed as WarpEntropyConfig). The other backends are in tests/test_entropy.py."""
import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import wrinkle_jax as wj
from conftest import case_id
from helpers_entropy import ANGLE_FLAGS, entropy, warp_case, warp_config, warp_entropy
from helpers_warp import DEVICES as WARP_DEVICES
from helpers_warp import needs_cuda, needs_warp, wp, x64  # noqa: F401 (x64: fixture)
from tolerances import ENTROPY, GRAD_FD, assert_close


# ------------------------------------------------------------------------------------- Warp backend


def _angles(shape, seed, dtype=np.float64):
    rng = np.random.default_rng(seed)
    inc = np.abs(rng.normal(0.4, 0.4, shape))
    az = rng.uniform(-math.pi, math.pi, shape)
    inc[rng.random(shape) < 0.05] = np.nan
    return inc.astype(dtype), az.astype(dtype)


def assert_same_kernels(jax_out, numpy_out, dtype):
    """JAX input runs on JAX's default device, NumPy input on Warp's CPU: identical results when
    both are the CPU, within the float tolerance otherwise (CUDA's libm differs by ulps)."""
    if jax.default_backend() == "cpu":
        np.testing.assert_array_equal(np.asarray(jax_out), numpy_out)
    else:
        assert_close(ENTROPY, dtype, "warp", jax_out, numpy_out)


@pytest.mark.parametrize("device", WARP_DEVICES)
@pytest.mark.parametrize("flags", ANGLE_FLAGS, ids=case_id)
@settings(max_examples=7)
@given(data=st.data())
def test_warp_matches_reference(flags, data, device):
    inc, az, opts = data.draw(warp_case(flags), label="case")
    ref = wj.angle_entropy(inc, az, backend="numpy", **opts)
    out = entropy(inc, az, "warp", device, **opts)
    assert isinstance(out, np.ndarray) and out.dtype == inc.dtype
    s = opts["stride"]
    assert out.shape == ref.shape == (math.ceil(inc.shape[0] / s), math.ceil(inc.shape[1] / s))
    assert_close(ENTROPY, inc.dtype, "warp", out, ref)


@pytest.mark.parametrize("voting", ["hard", "soft"])
@pytest.mark.parametrize("device", WARP_DEVICES)
def test_warp_float32_differences_are_small(voting, device):
    """float32 angles against the float64 reference of the same values: every pixel within 2e-5 (the
    soft weights move by float32 rounding; no hard vote lands in another bin on these angles)."""
    inc, az = _angles((2, 48, 64), 30, np.float32)
    valid = np.random.default_rng(31).random(inc.shape) > 0.2
    opts = dict(window=9, bins=(16, 16), voting=voting, polar_cap=0.1, stride=1, valid=valid)
    out = entropy(inc, az, "warp", device, **opts)
    ref = wj.angle_entropy(inc.astype(np.float64), az.astype(np.float64), backend="numpy", **opts)
    assert out.dtype == np.float32
    diff = np.abs(out.astype(np.float64) - ref)
    assert diff.max() <= 2e-5, diff.max()
    assert ref.max() > 1.0  # not vacuous


@needs_warp
@pytest.mark.parametrize("flags", ANGLE_FLAGS, ids=case_id)
@settings(max_examples=2)
@given(data=st.data())
def test_warp_jax_input_matches_numpy_input(flags, data):
    inc, az, opts = data.draw(warp_case(flags, max_side=24), label="case")
    out_np = wj.angle_entropy(inc, az, backend="warp", **opts)
    if opts["valid"] is not None:
        opts["valid"] = jnp.asarray(opts["valid"])
    out = wj.angle_entropy(jnp.asarray(inc), jnp.asarray(az), backend="warp", **opts)
    assert isinstance(out, jax.Array) and out.dtype == inc.dtype
    assert_same_kernels(out, out_np, inc.dtype)


@pytest.mark.parametrize("device", WARP_DEVICES)
def test_warp_full_frame_border_and_stride(device):
    # Larger than the hypothesis cases: many strips of the sliding pass and the image border.
    inc, az = _angles((70, 90), 0)
    for opts in (dict(window=15, bins=16), dict(window=9, bins=(8, 12), stride=2, joint=False, polar_cap=0.1)):
        for voting in ("hard", "soft"):
            ref = wj.angle_entropy(inc, az, voting=voting, **opts)
            out = entropy(inc, az, "warp", device, voting=voting, **opts)
            assert_close(ENTROPY, np.float64, "warp", out, ref)


@pytest.mark.parametrize("voting", ["hard", "soft"])
@pytest.mark.parametrize("device", WARP_DEVICES)
def test_warp_constant_angles_constant_map_and_empty_windows_zero(voting, device):
    """Equal angles everywhere: every window holds the same distribution, so the map is constant: 0 for
    hard votes, the entropy of one pixel's split vote for soft ones; windows inside a hole are 0."""
    inc = np.full((12, 14), 0.4)
    az = np.full((12, 14), 1.0)
    cfg = warp_config(device)  # through the kernels on every device, as on CUDA
    out = entropy(inc, az, "warp", device, cfg, window=5, voting=voting)
    one_vote = wj.angle_entropy(inc[:3, :3], az[:3, :3], window=3, voting=voting)[1, 1]  # the reference
    assert_close(ENTROPY, np.float64, "warp", out, np.full(out.shape, one_vote))
    assert (one_vote == 0) == (voting == "hard") and (voting == "soft" or np.all(out == 0))
    inc[:, :7] = np.nan  # windows wholly inside the hole hold no vote
    out = entropy(inc, az, "warp", device, cfg, window=3, voting=voting)
    assert np.all(out[:, :6] == 0) and np.all(np.isfinite(out))
    assert_close(ENTROPY, np.float64, "warp", out[:, 7:], np.full(out[:, 7:].shape, one_vote))


@pytest.mark.parametrize("device", WARP_DEVICES)
def test_warp_four_codes_give_two_bits(device):
    # A 2-periodic pattern of the four bins of a 2 x 2 grid: the whole-image window at the centre
    # holds (16, 15) splits on each axis.
    h = w = 31
    rr, cc = np.mgrid[0:h, 0:w]
    code = 2 * (rr % 2) + (cc % 2)
    inc = (code // 2 + 0.5) * (math.pi / 2) / 2
    az = -math.pi + (code % 2 + 0.5) * math.pi
    out = entropy(inc, az, "warp", device, window=31, bins=(2, 2), base=2)
    p = np.array([16 * 16, 16 * 15, 15 * 16, 15 * 15]) / 31**2
    assert out[15, 15] == pytest.approx(-(p * np.log2(p)).sum(), abs=1e-12)


@pytest.mark.parametrize("voting", ["hard", "soft"])
@pytest.mark.parametrize("device", WARP_DEVICES)
def test_warp_deterministic(voting, device):
    inc, az = _angles((40, 37), 1)
    a = entropy(inc, az, "warp", device, window=9, bins=12, voting=voting, polar_cap=0.1)
    b = entropy(inc, az, "warp", device, window=9, bins=12, voting=voting, polar_cap=0.1)
    np.testing.assert_array_equal(a, b)


@needs_warp
def test_warp_batch_jit_and_vmap():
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


@needs_warp
@pytest.mark.parametrize("mask", ["random", "blobs"])
@pytest.mark.parametrize("opts", GRAD_CASES)
def test_warp_soft_gradient_matches_jax_backend(opts, mask, x64):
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


@needs_warp
def test_warp_soft_gradient_finite_differences(x64):
    from jax.test_util import check_grads

    inc, az = _angles((11, 12), 5)
    inc, az = np.nan_to_num(inc, nan=0.3), az
    opts = dict(window=5, bins=(5, 6), voting="soft", polar_cap=0.2, backend="warp")
    f = lambda i, a: wj.angle_entropy(i, a, **opts)  # noqa: E731
    check_grads(f, (jnp.asarray(inc), jnp.asarray(az)), order=1, modes=["rev"], atol=GRAD_FD["atol"],
                rtol=GRAD_FD["rtol"], eps=GRAD_FD["eps"])


@needs_warp
def test_warp_float32_gradient_close_to_float64(x64):
    inc, az = _angles((15, 17), 6)
    opts = dict(window=5, bins=8, voting="soft", backend="warp")
    loss = lambda i, a: jnp.sum(wj.angle_entropy(i, a, **opts))  # noqa: E731
    g64 = jax.grad(loss)(jnp.asarray(inc), jnp.asarray(az))
    g32 = jax.grad(loss)(jnp.asarray(inc, jnp.float32), jnp.asarray(az, jnp.float32))
    assert g32.dtype == jnp.float32
    # float32 angles move the bilinear weights by ~1e-7 relative; the gradient follows.
    np.testing.assert_allclose(np.asarray(g32), np.asarray(g64), atol=1e-3, rtol=1e-3)


@needs_warp
def test_warp_hard_gradient_is_zero_and_jit_grad_vmap(x64):
    inc, az = _angles((3, 13, 14), 7)
    ji, ja = jnp.asarray(inc), jnp.asarray(az)
    hard = jax.grad(lambda i: jnp.sum(wj.angle_entropy(i, ja[0], window=5, backend="warp")))(ji[0])
    assert np.all(np.asarray(hard) == 0)
    opts = dict(window=5, bins=7, voting="soft", joint=False)
    fw = jax.jit(jax.vmap(jax.grad(lambda i, a: jnp.sum(wj.angle_entropy(i, a, backend="warp", **opts)))))
    fj = jax.jit(jax.vmap(jax.grad(lambda i, a: jnp.sum(wj.angle_entropy(i, a, backend="jax", **opts)))))
    np.testing.assert_allclose(np.asarray(fw(ji, ja)), np.nan_to_num(np.asarray(fj(ji, ja))), atol=1e-10)


@needs_warp
def test_warp_unsupported_device_is_an_error():
    from wrinkle_jax import kernels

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
@pytest.mark.parametrize("block", [True, False])
def test_warp_cuda_matches_cpu(voting, block):
    """CUDA (block kernels, and the thread kernels with block=False) against the CPU."""
    inc, az = _angles((2, 60, 75), 9)
    opts = dict(window=11, bins=(16, 16), voting=voting, joint=voting == "hard", stride=2, polar_cap=0.1)
    cpu = entropy(inc, az, "warp", "cpu", **opts)
    config = warp_config("cuda:0", block_forward=block, block_backward=block)
    gpu = entropy(inc, az, "warp", "cuda:0", config=config, **opts)
    # Integer counts and fixed-point Q: independent of the thread layout; CUDA's log may differ from
    # the CPU's by an ulp, which moves a fixed-point c log c by one unit (2^-40 or finer).
    np.testing.assert_allclose(gpu, cpu, atol=1e-12, rtol=0)


@needs_cuda
@pytest.mark.parametrize("voting,joint", [("hard", True), ("soft", True), ("soft", False), ("hard", False)])
def test_warp_cuda_block_kernel_equals_thread_kernels(voting, joint):
    """On CUDA the block kernel's map is bit-identical to the thread kernels' (integer counts, fixed-point
    Q telescoping whatever the order of the shared atomics), on a frame where neighbours share bins
    (blocks of 4 x 4 equal angles: lanes of a warp update one bin at once) and on noise."""
    noise = _angles((2, 60, 75), 9)
    inc = np.repeat(np.repeat(noise[0][:, ::4, ::4], 4, axis=1), 4, axis=2)[:, :60, :75]  # blocks of one bin
    az = np.repeat(np.repeat(noise[1][:, ::4, ::4], 4, axis=1), 4, axis=2)[:, :60, :75]
    for i, a in (noise, (inc, az)):
        opts = dict(window=11, bins=(16, 16), voting=voting, joint=joint, polar_cap=0.1)
        block = entropy(i, a, "warp", "cuda:0", config=warp_config("cuda:0", block_forward=True), **opts)
        thread = entropy(i, a, "warp", "cuda:0", config=warp_config("cuda:0", block_forward=False), **opts)
        np.testing.assert_array_equal(block, thread)


@needs_cuda
def test_warp_cuda_block_dim_must_be_whole_warps():
    inc, az = _angles((1, 20, 24), 9)
    with pytest.raises(ValueError, match="multiple of 32"):
        entropy(inc, az, "warp", "cuda:0", config=warp_config("cuda:0", block_forward=True, block_dim=48),
                window=5, bins=8, voting="soft")


@needs_cuda
def test_warp_cuda_jax_gradient(x64):
    if not any(d.platform == "gpu" for d in jax.devices()):
        pytest.skip("JAX has no GPU here")
    inc, az = _angles((20, 24), 10)
    opts = dict(window=7, bins=8, voting="soft", polar_cap=0.1)
    gpu = jax.devices("gpu")[0]
    ji, ja = jax.device_put(jnp.asarray(inc), gpu), jax.device_put(jnp.asarray(az), gpu)
    gw = jax.grad(lambda i: jnp.sum(wj.angle_entropy(i, ja, backend="warp", **opts)))(ji)
    gj = jax.grad(lambda i: jnp.sum(wj.angle_entropy(i, ja, backend="jax", **opts)))(ji)
    np.testing.assert_allclose(np.asarray(gw), np.nan_to_num(np.asarray(gj)), atol=1e-9)


# ---------------------------------------------------------- Warp engine: layouts, loops, block kernels


def _warp_value_and_grads(inc, az, opts, cot, config):
    """The Warp map (NumPy input) and, soft, the gradients of sum(map * cot) (JAX input), under config."""
    out = [entropy(inc, az, "warp", "cpu", config=config, **opts)]
    if opts["voting"] == "soft":
        def loss(i, a):
            return jnp.sum(entropy(i, a, "warp", config=config, **opts) * cot)
        out += [np.asarray(g) for g in jax.grad(loss, argnums=(0, 1))(jnp.asarray(inc), jnp.asarray(az))]
    return out


@needs_warp
@pytest.mark.parametrize("flags", ANGLE_FLAGS, ids=case_id)
@settings(max_examples=5, deadline=None)
@given(data=st.data(), plan=st.sampled_from([None, (3, 4, 3), (2, 7, 5)]))
def test_native_loops_equal_warp_language_loops(flags, data, plan):
    """The walk's native inner loops (config.native_loops, kernels/native/*_rect.h) and the
    Warp-language loops (CUDA's) give bit-identical maps, hard and soft, and (soft) bit-identical
    gradients, with the CPU's plan or a CUDA-like one (tiles, threads sharing tasks)."""
    inc, az, opts = data.draw(warp_case(flags), label="case")
    cot = np.random.default_rng(inc.size).normal(size=wj.angle_entropy(inc, az, **opts).shape)
    native, warp_language = (_warp_value_and_grads(inc, az, opts, cot, warp_config(native_loops=n, plan=plan))
                             for n in (True, False))
    for a, b in zip(warp_language, native, strict=True):
        np.testing.assert_array_equal(a, b)


@needs_warp
@pytest.mark.parametrize("flags", ANGLE_FLAGS, ids=case_id)
@settings(max_examples=7, deadline=None)
@given(data=st.data(), block_dim=st.sampled_from([256, 32, 7, 1]))
def test_block_forward_equals_thread_kernels(flags, data, block_dim):
    """The block-shared forward kernel (kernels/native/block_forward.cuh, CUDA's forward), run on the
    CPU with its block's threads one after another, gives maps bit-identical to the thread kernels',
    hard and soft, joint and marginal, any stride, with any number of threads a block (the
    round-robin deal of the votes, runs shorter and longer than a block)."""
    inc, az, opts = data.draw(warp_case(flags), label="case")
    ref = entropy(inc, az, "warp", "cpu", **opts)
    out = entropy(inc, az, "warp", "cpu", config=warp_config(block_forward=True, block_dim=block_dim), **opts)
    np.testing.assert_array_equal(out, ref)


@needs_warp
@pytest.mark.parametrize("flags", [f for f in ANGLE_FLAGS if f["voting"] == "soft"], ids=case_id)
@settings(max_examples=7, deadline=None)
@given(data=st.data(), block_dim=st.sampled_from([256, 32, 7, 1]), chunk=st.sampled_from([1400, 40, 5]))
def test_block_backward_equals_thread_kernels(flags, data, block_dim, chunk):
    """The block-shared backward kernel (block_backward.cuh: micro-steps of read and write phases, bins
    cut into chunks), run on the CPU with its block's threads one after another, gives the thread
    kernels' gradients to float64 rounding, any number of threads a block (few threads: many
    micro-steps a step) and chunk of bins (one or many)."""
    inc, az, opts = data.draw(warp_case(flags, max_side=28), label="case")
    opts = dict(opts, voting="soft")
    inc, az = inc.astype(np.float64), az.astype(np.float64)
    cot = np.random.default_rng(inc.size).normal(size=wj.angle_entropy(inc, az, **opts).shape)
    assert jax.config.jax_enable_x64  # conftest: float64 stays float64
    ref = _warp_value_and_grads(inc, az, opts, cot, None)[1:]
    config = warp_config(block_backward=True, block_dim=block_dim, block_backward_chunk=chunk)
    out = _warp_value_and_grads(inc, az, opts, cot, config)[1:]
    scale = max(1.0, max(float(np.max(np.abs(g))) for g in ref))
    for a, b in zip(out, ref, strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * scale)


@needs_warp
def test_block_plan():
    """Which passes take the block kernels: CUDA's default config, for passes whose forward counts fit
    BLOCK_BINS of shared memory (hard counts take half the room; the backward cuts its bins into
    chunks), of images at most BLOCK_MAX_COLS wide and 65535 high; the CPU's config never."""
    from wrinkle_jax.kernels import entropy as kentropy

    cpu, cuda = warp_config("cpu"), kentropy.WarpEntropyConfig(native_loops=False, soft_cache=False,
                                                               block_forward=True, block_backward=True)
    n = kentropy.BLOCK_BINS
    use, soft, hard, back = kentropy.use_block, kentropy.SOFT, kentropy.HARD, kentropy.BACKWARD
    assert use(cuda, soft, 64 * 64 + 1, 640, 480)
    assert use(cuda, soft, n) and not use(cuda, soft, n + 1)
    assert use(cuda, hard, 2 * n) and not use(cuda, hard, 2 * n + 1)
    assert use(cuda, back, 128 * 128 + 1, 1280, 960)
    assert not use(cuda, soft, 17, kentropy.BLOCK_MAX_COLS + 1, 10)
    assert not use(cuda, back, 17, 10, 65536)
    assert not use(cpu, soft, 17) and not use(cpu, back, 17)
    only_forward = dataclasses.replace(cpu, block_forward=True)
    assert use(only_forward, soft, 17) and not use(only_forward, back, 17)
    assert not cpu.block_forward and not cpu.block_backward and cpu.native_loops and cpu.soft_cache
    assert hash(cpu) == hash(warp_config("cpu")) and cpu != only_forward  # a static jit argument


@needs_warp
@pytest.mark.parametrize("plan", [(3, 4, 3), (2, 7, 1000), (1, 1, 2), (5, 3, 1)])
def test_cuda_layout_on_cpu(plan, x64):
    """The CUDA launch layout (tiles, threads sharing tasks and scratch), run on the CPU: forward and
    backward must not depend on it. Hard and soft maps are exact (integer counts, fixed-point Q), so
    they are bit-identical whatever the layout."""
    inc, az = _angles((2, 23, 29), 11)
    opts = dict(window=5, bins=(6, 7), polar_cap=0.2, stride=2)
    cot = np.random.default_rng(12).normal(size=(2, 12, 15))
    results = {}
    for forced in (None, plan):
        config = warp_config(plan=forced)
        res = [entropy(inc, az, "warp", "cpu", config=config, voting=v, joint=j, **opts)
               for v in ("hard", "soft") for j in (True, False)]
        loss = lambda i, a: jnp.sum(entropy(i, a, "warp", config=config, voting="soft", **opts) * cot)  # noqa: E731
        res.append(jax.grad(loss, argnums=(0, 1))(jnp.asarray(inc), jnp.asarray(az)))
        results[forced] = res
    for a, b in zip(results[None][:4], results[plan][:4]):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(results[None][4], results[plan][4]):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-12)
        assert float(jnp.max(jnp.abs(a))) > 0.1


@needs_warp
@pytest.mark.parametrize("plan", [(3, 4, 3), (1, 15, 2), (5, 15, 1), (7, 4, 3)])
def test_layouts_from_odd_tile_rows_over_empty_columns(plan):
    """Tiles starting at an odd output row (plan rows 3 or 1), over rows whose windows hold empty
    columns (bands of the frame with no vote, which the walk jumps over): the snake order's direction
    comes from the row within the tile, so any tile start gives the default layout's maps, hard and
    soft, and the reference's (tools/mutate.py found no other test reaching this case)."""
    inc, az = _angles((1, 21, 15), 5)
    valid = np.ones(inc.shape, bool)
    valid[..., 3:7] = False  # a band of empty columns, wider than the window
    valid[..., 9:21, 11] = False  # and one column empty only in the lower rows
    opts = dict(window=3, bins=(5, 6), polar_cap=0.0, stride=1)
    for voting in ("hard", "soft"):
        ref = wj.angle_entropy(inc[0], az[0], valid=valid[0], voting=voting, **opts)
        default = entropy(inc, az, "warp", "cpu", valid=valid, voting=voting, **opts)
        forced = entropy(inc, az, "warp", "cpu", valid=valid, voting=voting, config=warp_config(plan=plan), **opts)
        np.testing.assert_array_equal(forced, default)
        assert_close(ENTROPY, np.float64, "warp", forced[0], ref)
        assert float(np.max(ref)) > 0.5


@needs_warp
def test_fast_log_matches_libm():
    """The CPU kernels' table-driven log (kernels/native/fast_log.h) against NumPy's log over the
    counts it meets (1e-9 up to window^2 of the largest windows), at powers of two, table edges and
    next to 1: within 4e-15 absolute and 1e-13 relative."""
    from wrinkle_jax.kernels import entropy_engine

    @wp.kernel
    def logs(x: wp.array(dtype=wp.float64), out: wp.array(dtype=wp.float64)):
        i = wp.tid()
        out[i] = entropy_engine.fast_log(x[i])

    rng = np.random.default_rng(3)
    n_tab = 2**entropy_engine.native_constants("fast_log.h")["kLogBits"]  # the table's entries and their edges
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


@needs_warp
def test_cpu_bands_balance_estimated_cost():
    """_bands cuts the tasks into contiguous ranges covering all of them, of about equal cost where the
    costs are uneven, and into equal counts without costs."""
    from wrinkle_jax.kernels import entropy as kentropy

    cpu = wp.get_device("cpu")
    bands3 = functools.partial(kentropy._bands, cpu_threads=3)
    costs = np.array([0, 0, 0, 0, 50, 50, 10, 10, 10, 10, 10, 10, 0, 0, 0, 0], np.int64)
    bands = bands3(cpu, len(costs), 1, costs)
    assert bands[0][0] == 0 and bands[-1][1] == len(costs)
    assert all(a[1] == b[0] for a, b in zip(bands[:-1], bands[1:]))
    # goals 53.3 and 106.7 of 160: the nearer edges hold 50 and 110
    assert [int(costs[a:b].sum()) for a, b in bands] == [50, 60, 50]
    assert bands3(cpu, 9, 1) == [(0, 3), (3, 6), (6, 9)]
    assert bands3(cpu, 2, 1, np.array([5, 0])) == [(0, 1), (1, 2)]
    assert bands3(cpu, len(costs), 1, lambda: costs) == bands  # costs computed on demand
    assert bands3(cpu, 9, 1, lambda: None) == [(0, 3), (3, 6), (6, 9)]

    def never():
        raise AssertionError("costs computed for a pass that is not split")

    assert bands3(cpu, 1, 1, never) == [(0, 1)]
    assert bands3(cpu, 9, 4, never) == [(0, 9)]  # a multi-threaded launch is one band
    assert kentropy._band_costs(None, 1, 7, 1, 4, 5, 8, 10) is None  # tiles narrower than a row
    assert kentropy._bands(cpu, len(costs), 1, costs, cpu_threads=1) == [(0, len(costs))]
    assert kentropy._bands(cpu, len(costs), 1, never, cpu_threads=1) == [(0, len(costs))]


@needs_warp
def test_cpu_plan_bounds_the_window_rebuild():
    """CPU tiles are whole rows, about cpu_tiles_per_band a thread, but none so short that rebuilding a
    tile's first window (w^2) costs more than cpu_tile_rebuild_share of sliding it (2 w W a row),
    unless the frame is so small that fewer than 4 tiles a thread would be left."""
    from wrinkle_jax.kernels import entropy as kentropy

    cpu, config = wp.get_device("cpu"), warp_config("cpu", cpu_threads=2)
    for (h, w, window), want in {(480, 640, 33): 4, (120, 160, 65): 11, (240, 320, 65): 6, (40, 23, 7): 5}.items():
        tr, tc, tasks, threads = kentropy._plan(config, cpu, 1, h, w, 4096, 4, window, w)
        assert (tr, tc, threads) == (want, w, 1), (h, w, window, tr)
        assert tasks == -(-h // tr) and tasks >= 8
        if tasks > 8 * 2:  # not held back by the 4 tiles a thread
            assert window / (2 * tr * w) <= config.cpu_tile_rebuild_share
    config = warp_config("cpu", cpu_threads=1)
    assert kentropy._plan(config, cpu, 1, 480, 640, 4096, 4, 33, 640)[:3] == (480, 640, 1)


@needs_warp
def test_cuda_plan_threads_fit_the_scratch_cap_and_the_device_share():
    """CUDA plans: as many threads as tasks while their histograms fit under scratch_bytes and
    scratch_share of the device's memory (the backward pass, 32 bytes a bin, is the one it limits)."""
    from types import SimpleNamespace

    from wrinkle_jax.kernels import entropy as kentropy

    c = kentropy.WarpEntropyConfig(native_loops=False, soft_cache=False, block_forward=True, block_backward=True)
    plan = functools.partial(kentropy._plan, c)
    big = SimpleNamespace(is_cpu=False, total_memory=80 * 2**30)  # 80 GiB: the 6 GiB cap holds
    tr, tc, tasks, threads = plan(big, 32, 480, 640, 4096, 32, 33, 640)
    assert (tr, tc) == c.cuda_tiles[0] == (8, 32) and tasks == 32 * 60 * 20
    assert threads == min(tasks, c.scratch_bytes // (4096 * 32)) == 38400
    small = SimpleNamespace(is_cpu=False, total_memory=16 * 2**30)  # 1/8 of 16 GiB: 2 GiB of scratch
    assert plan(small, 32, 480, 640, 4096, 32, 33, 640)[3] == 2 * 2**30 // (4096 * 32) == 16384
    unknown = SimpleNamespace(is_cpu=False, total_memory=0)  # no size reported: the cap alone
    assert plan(unknown, 32, 480, 640, 4096, 32, 33, 640)[3] == 38400
    one = plan(big, 1, 960, 1280, 4096, 32, 65, 1280)  # one frame: bounded by its tasks
    assert one[3] == one[2] == 120 * 40
    # the backward pass's own tiles: (4, 32) at batch 32 (76800 tasks, as many threads as the cap holds)
    back = plan(big, 32, 480, 640, 4096, 32, 33, 640, backward=True)
    assert back == (4, 32, 32 * 120 * 20, c.scratch_bytes // (4096 * 32)) == (4, 32, 76800, 49152)
    assert plan(big, 1, 100, 120, 4096, 32, 33, 120, backward=True)[:2] == (2, 8)
    halved = dataclasses.replace(c, scratch_bytes=3 * 2**30)
    assert kentropy._plan(halved, big, 32, 480, 640, 4096, 32, 33, 640)[3] == 3 * 2**30 // (4096 * 32) == 24576


@needs_warp
@pytest.mark.parametrize("n_threads", [2, 3])
def test_cpu_bands_follow_the_votes(n_threads, x64, monkeypatch):
    """Votes only in a few rows (a cloth in one part of the frame): the bands are cut by estimated
    cost, not into equal row counts, and the maps (hard and soft, stride 1 and 2, a batch whose frames
    differ) and the gradient equal one band's."""
    from wrinkle_jax.kernels import entropy as kentropy

    inc, az = _angles((2, 40, 23), 21)
    valid = np.zeros(inc.shape, bool)
    valid[0, 3:12, 4:20] = True
    valid[1, 30:38, :] = True
    cot = np.random.default_rng(22).normal(size=inc.shape)
    seen = []
    real_bands = kentropy._bands

    def spy(device, tasks, threads, costs=None, cpu_threads=None):
        bands = real_bands(device, tasks, threads, costs, cpu_threads)
        seen.append(bands)
        return bands

    monkeypatch.setattr(kentropy, "_bands", spy)
    results = []
    for p in (1, n_threads):
        cfg = warp_config("cpu", cpu_threads=p)
        res = [warp_entropy(inc, az, valid=valid, voting=v, window=w, stride=s, bins=(8, 9), config=cfg)
               for v in ("hard", "soft") for w, s in ((7, 1), (5, 2))]
        res.append(jax.grad(lambda i, a: jnp.sum(warp_entropy(i, a, valid=jnp.asarray(valid), voting="soft",
                                                              window=7, bins=(8, 9), config=cfg) * cot),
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


@needs_warp
@pytest.mark.parametrize("n_threads", [2, 3])
def test_cpu_row_bands_run_from_threads(n_threads, x64):
    """cpu_threads > 1: the frame is cut into row bands launched concurrently from Python threads;
    the maps are bit-identical to one band, the gradient equal up to the order of its float sums."""
    inc, az = _angles((2, 31, 26), 13)
    opts = dict(window=7, bins=(8, 9), polar_cap=0.1)
    cot = np.random.default_rng(14).normal(size=inc.shape)
    results = []
    for p in (1, n_threads):
        cfg = warp_config("cpu", cpu_threads=p)
        res = [warp_entropy(inc[0], az[0], voting=v, joint=j, config=cfg, **opts)
               for v in ("hard", "soft") for j in (True, False)]
        res.append(warp_entropy(inc, az, voting="soft", config=cfg, **opts))
        res.append(jax.grad(lambda i, a: jnp.sum(warp_entropy(i, a, voting="soft", config=cfg, **opts) * cot),
                            argnums=(0, 1))(jnp.asarray(inc), jnp.asarray(az)))
        results.append(res)
    for a, b in zip(results[0][:5], results[1][:5]):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(results[0][5], results[1][5]):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-12)
        assert float(jnp.max(jnp.abs(a))) > 0.1
