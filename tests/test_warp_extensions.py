"""The beyond-the-paper functions on the Warp backend: reference equivalence, JAX jit / vmap, gradients.

Warp runs on its "cpu" device here; the CUDA tests skip without a GPU. Frames are small (<= 20 x 24)
so that hypothesis examples stay cheap on the CI's 2 cores.
"""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

wp = pytest.importorskip("warp")
jax = pytest.importorskip("jax")
import jax.numpy as jnp  # noqa: E402

import wrinkle_jax as wj  # noqa: E402
from helpers_warp import (MULTISCALE_CASES, flap_scene, layered, multiscale_case, wavy,  # noqa: E402, F401 (x64)
                          window_votes, x64)
from tolerances import CURVATURE, DESCRIPTORS, ENTROPY, GRAD_FD, GRASP, assert_close  # noqa: E402
from wrinkle_jax.kernels import concavity as kconc  # noqa: E402
from wrinkle_jax.kernels import continuity as kcont  # noqa: E402
from wrinkle_jax.kernels import multiscale as kms  # noqa: E402

HAS_CUDA = any(d.is_cuda for d in wp.get_devices())
needs_cuda = pytest.mark.skipif(not HAS_CUDA, reason="needs a CUDA device")
SHAPE = (16, 18)
INTR = (525.0, 525.0, 8.5, 7.5)


def close_from_depth(actual, expected, dtype, voting, joint=True, votes=None, table=ENTROPY):
    """float32 arccos / atan2 in Warp may differ from NumPy's by an ulp and move a hard vote across a bin
    edge (as tests/test_warp_pipeline.py notes): then a few windows differ, each by at most what moving
    two votes (a marginal pixel: its phi and theta votes) can change. A window of S votes changes by
    at most 2 (log S + 1) / S nats a moved vote (two counts change by one, |d(c log c)| <= log S + 1);
    `votes` gives S per window where known (else S = 2, the largest such change)."""
    if np.dtype(dtype) == np.float32 and voting == "hard":
        diff = np.abs(np.asarray(actual, np.float64) - expected)
        assert np.mean(diff > 1e-4) < 0.05
        s = np.full(diff.shape, 2.0) if votes is None else np.maximum(votes, 1).astype(np.float64)
        bound = (2 if joint else 4) * 2 * (np.log(s) + 1) / s
        assert np.all(diff <= bound + table[("float32", "warp")][0])
    else:
        assert_close(table, dtype, "warp", actual, expected)


# --------------------------------------------------------------------------------------- continuity


@settings(max_examples=12)
@given(seed=st.integers(0, 10_000), mode=st.sampled_from(["connected", "depth"]),
       voting=st.sampled_from(["hard", "soft"]), joint=st.booleans(), stride=st.sampled_from([1, 2]),
       window=st.sampled_from([5, 7]), dtype=st.sampled_from([np.float64, np.float32]), masked=st.booleans())
def test_continuity_matches_reference(seed, mode, voting, joint, stride, window, dtype, masked):
    d = layered(seed, SHAPE).astype(dtype)
    mask = (np.random.default_rng(seed).random(SHAPE) < 0.9) if masked else None
    opts = dict(intrinsics=INTR, mask=mask, window=window, bins=(6, 8), voting=voting, joint=joint, stride=stride,
                continuity=mode, continuity_tolerance=0.004, normal_window=3)
    ref = wj.continuous_wrinkledness(d, **opts)
    out = wj.continuous_wrinkledness(d, backend="warp", **opts)
    assert isinstance(out, np.ndarray) and out.dtype == dtype and out.shape == ref.shape
    close_from_depth(out, ref, dtype, voting, joint)  # a layer's votes: S unknown here


def test_continuity_goes_around_a_wall_but_not_across():
    # A 3 cm wall of depth with a gap in the top row: members of a window beyond the wall come through the
    # gap only (the fixed point of the reference's steps = the breadth-first search's set), and the whole
    # windows the kernel takes from the plain map (no hole, no cut step) sit far from the wall.
    yy, xx = np.mgrid[:20, :24].astype(float)
    d = 0.7 + 0.003 * np.sin(xx / 1.3) * np.cos(yy / 1.7)
    d[2:, 12:14] -= 0.03
    for voting in ("hard", "soft"):
        opts = dict(intrinsics=INTR, window=9, bins=8, voting=voting, normal_window=3)
        ref = wj.continuous_wrinkledness(d, **opts)
        out = wj.continuous_wrinkledness(d, backend="warp", **opts)
        assert_close(ENTROPY, np.float64, "warp", out, ref)
        plain = wj.wrinkledness(d, **opts)
        assert np.abs(ref - plain).max() > 0.1  # the wall changes the windows beside it
        np.testing.assert_allclose(out[:, :4], plain[:, :4], atol=1e-9)


def test_continuity_hard_votes_are_exact_and_jax_input_is_the_same_kernels():
    d = layered(3, SHAPE)
    opts = dict(intrinsics=INTR, window=7, bins=(6, 8), normal_window=3, stride=2)
    a = wj.continuous_wrinkledness(d, backend="warp", **opts)
    b = wj.continuous_wrinkledness(jnp.asarray(d), backend="warp", **opts)
    if jax.default_backend() == "cpu":
        np.testing.assert_array_equal(np.asarray(b), a)
    assert_close(ENTROPY, np.float64, "warp", a, wj.continuous_wrinkledness(d, **opts))


def test_two_layers_the_flap_stops_winning():
    d, flap, bumps = flap_scene(48)
    opts = dict(intrinsics=(525.0, 525.0, 23.5, 23.5), window=17, normal_window=3, backend="warp")
    plain = wj.wrinkledness(d, **opts)
    cont = wj.continuous_wrinkledness(d, **opts)
    p = np.unravel_index(np.argmax(plain), plain.shape)
    c = np.unravel_index(np.argmax(cont), cont.shape)
    assert flap[p] and not flap[c] and cont[flap].max() == 0
    assert min(max(abs(c[0] - b[0]), abs(c[1] - b[1])) for b in bumps) <= 4
    assert wj.continuous_wrinkledness(d, continuity="depth", continuity_tolerance=0.01, **opts)[flap].max() == 0


def test_continuity_batch_jit_vmap():
    d = np.stack([layered(0, SHAPE), layered(1, SHAPE)])
    opts = dict(intrinsics=INTR, window=5, bins=6, voting="soft", normal_window=3, backend="warp")
    ref = np.stack([wj.continuous_wrinkledness(x, **{**opts, "backend": "numpy"}) for x in d])
    assert_close(ENTROPY, np.float64, "warp", wj.continuous_wrinkledness(d, **opts), ref)
    f = jax.jit(jax.vmap(lambda x: wj.continuous_wrinkledness(x, **opts)))
    assert_close(ENTROPY, np.float64, "warp", f(jnp.asarray(d)), ref)


# --------------------------------------------------------------------------------------- multiscale


@settings(max_examples=10)
@given(**MULTISCALE_CASES)
def test_multiscale_matches_reference(seed, windows, pyramid, voting, joint, stride, dtype, masked):
    d, opts = multiscale_case(SHAPE, INTR, seed, windows, pyramid, voting, joint, stride, dtype, masked)
    ref = wj.multiscale_wrinkledness(d, **opts)
    out = wj.multiscale_wrinkledness(d, backend="warp", **opts)
    assert (out.windows, out.levels, out.bounds) == (ref.windows, ref.levels, ref.bounds)
    assert out.maps.dtype == dtype and out.maps.shape == ref.maps.shape
    votes = None
    if not pyramid:  # every window on the full-resolution grid: S is the window's voting pixels
        mask = opts["mask"]
        valid = np.isfinite(wj.estimate_normals(d, intrinsics=INTR)[..., 0]) & (True if mask is None else mask)
        votes = np.stack([window_votes(valid, w, stride) for w in windows])
    close_from_depth(out.maps, ref.maps, dtype, voting, joint, votes)
    if dtype == np.float64 or voting == "soft":
        for method in ("geometric", "mean", "max"):
            assert_close(ENTROPY, dtype, "warp", wj.combine_scales(out, method=method, backend="warp"),
                         wj.combine_scales(ref, method=method))


def test_combine_scales_on_an_array_and_weights():
    rng = np.random.default_rng(0)
    maps = rng.uniform(0, 3, (2, 3, 6, 7))
    maps[0, 1, 2, 3] = 0
    for method in ("geometric", "mean", "max"):
        for w in (None, (0, 1, 2)):
            ref = wj.combine_scales(maps, method=method, weights=w, bounds=(3.0, 4.0, 5.0))
            out = wj.combine_scales(maps, method=method, weights=w, bounds=(3.0, 4.0, 5.0), backend="warp")
            assert out.shape == (2, 6, 7)
            np.testing.assert_allclose(out, ref, atol=1e-12)
    assert wj.combine_scales(maps, method="geometric", backend="warp")[0, 2, 3] == 0


def test_multiscale_jax_input_batch_under_jit():
    d = np.stack([wavy(0, SHAPE), wavy(1, SHAPE)])
    opts = dict(intrinsics=INTR, windows=(3, 7), pyramid=True, min_window=3, bins=6, voting="soft")
    ref = wj.multiscale_wrinkledness(d, **opts)
    out = jax.jit(lambda x: wj.multiscale_wrinkledness(x, backend="warp", **opts).maps)(jnp.asarray(d))
    assert out.shape == (2, 2) + SHAPE
    assert_close(ENTROPY, np.float64, "warp", out, ref.maps)


# -------------------------------------------------------------------------------------- descriptors


@settings(max_examples=12)
@given(seed=st.integers(0, 10_000), cells=st.integers(1, 4), voting=st.sampled_from(["hard", "soft"]),
       normalize=st.sampled_from(["none", "l1", "l2", "hellinger"]), stride=st.sampled_from([1, 3]),
       cap=st.sampled_from([0.0, 0.2]), dtype=st.sampled_from([np.float64, np.float32]), window=st.sampled_from([5, 7]))
def test_descriptors_match_reference(seed, cells, voting, normalize, stride, cap, dtype, window):
    rng = np.random.default_rng(seed)
    shape = (12, 14)
    inc = rng.uniform(0, 1.6, shape).astype(dtype)
    az = rng.uniform(-np.pi, np.pi, shape).astype(dtype)
    inc[rng.random(shape) < 0.1] = np.nan
    valid = rng.random(shape) > 0.1
    opts = dict(window=window, cells=cells, bins=(3, 4), voting=voting, valid=valid, normalize=normalize,
                stride=stride, polar_cap=cap)
    ref = wj.angle_descriptors(inc, az, **opts)
    out = wj.angle_descriptors(inc, az, backend="warp", **opts)
    assert out.shape == ref.shape and out.dtype == dtype
    assert_close(DESCRIPTORS, dtype, "warp", out, ref)
    if normalize != "hellinger":
        for mode in ("cells", "mean", "concat"):
            e = wj.descriptor_entropy(out, cells=cells, mode=mode, backend="warp")
            assert e.dtype == dtype
            assert_close(ENTROPY, dtype, "warp", e, wj.descriptor_entropy(ref, cells=cells, mode=mode))


def test_depth_descriptors_and_jax_input():
    d = wavy(2, shape=(12, 14))
    opts = dict(intrinsics=(525.0, 525.0, 6.5, 5.5), window=5, cells=2, bins=3, voting="soft", normal_window=3)
    ref = wj.depth_descriptors(d, **opts)
    assert_close(DESCRIPTORS, np.float64, "warp", wj.depth_descriptors(d, backend="warp", **opts), ref)
    assert_close(DESCRIPTORS, np.float64, "warp", wj.depth_descriptors(jnp.asarray(d), backend="warp", **opts), ref)


# ---------------------------------------------------------------------------------------- concavity


@settings(max_examples=10)
@given(seed=st.integers(0, 10_000), sigma=st.sampled_from([1.0, 2.0, 3.3]), masked=st.booleans(),
       dtype=st.sampled_from([np.float64, np.float32]))
def test_concavity_matches_reference(seed, sigma, masked, dtype):
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:20, :24]
    d = 0.7 + 0.01 * np.sin(xx / rng.uniform(2, 5)) * np.cos(yy / rng.uniform(2, 5))
    d = d + 3e-4 * rng.standard_normal((20, 24))
    d[rng.random(d.shape) < 0.05] = 0
    d = d.astype(dtype)
    mask = rng.random(d.shape) < 0.9 if masked else None
    intr = (525.0, 525.0, 11.5, 9.5)
    ref = wj.concavity(d, intrinsics=intr, mask=mask, sigma=sigma)
    out = wj.concavity(d, intrinsics=intr, mask=mask, sigma=sigma, backend="warp")
    assert out.dtype == dtype
    np.testing.assert_array_equal(np.isnan(out), np.isnan(ref))
    assert_close(CURVATURE, dtype, "warp", out, ref)
    w = wj.concavity_weight(ref, backend="warp")
    np.testing.assert_allclose(w, wj.concavity_weight(ref), atol=1e-15 if dtype == np.float64 else 1e-6)


def test_reweighted_matches_reference():
    d = wavy(7, shape=(14, 16))
    opts = dict(intrinsics=(525.0, 525.0, 7.5, 6.5), window=5, bins=6, voting="soft", normal_window=3, stride=2)
    ref = wj.reweighted_wrinkledness(d, **opts)
    assert_close(ENTROPY, np.float64, "warp", wj.reweighted_wrinkledness(d, backend="warp", **opts), ref)


def test_graspability_warp_with_continuity():
    d = layered(5, (18, 22))
    mask = np.ones(d.shape, bool)
    plane = (np.array([0.0, 0.0, -1.0]), 0.71)
    opts = dict(intrinsics=(525.0, 525.0, 10.5, 8.5), mask=mask, plane=plane, reference_depth=0.7, reach=0.004,
                window=5, bins=6, normal_window=3, voting="soft")
    for cont in (None, "connected"):
        ref = wj.graspability(d, continuity=cont, **opts)
        out = wj.graspability(d, continuity=cont, backend="warp", **opts)
        for a, b in zip(out, ref):
            assert_close(GRASP, np.float64, "warp", a, b)


# ---------------------------------------------------------------------------------------- gradients
# One frame shape and one set of normal options for every case, so the JAX-stage VJPs (normals,
# angles) compile once. The continuity and descriptor-field backward passes are Warp kernels; the
# finite differences check them (and the rest of each chain) in float64.
GRAD_SHAPE = (10, 12)
GRAD_INTR = (525.0, 525.0, 5.5, 4.5)
GRAD_CASES = {
    "continuity-connected": lambda x: wj.continuous_wrinkledness(x, window=5, continuity="connected", **GRAD_OPTS),
    "continuity-depth": lambda x: wj.continuous_wrinkledness(x, window=5, continuity="depth",
                                                             continuity_tolerance=0.004, **GRAD_OPTS),
    "multiscale-pyramid-geometric": lambda x: wj.combine_scales(
        wj.multiscale_wrinkledness(x, windows=(3, 7), pyramid=True, min_window=3, **GRAD_OPTS), method="geometric",
        backend="warp"),
    "descriptors-hellinger-entropy": lambda x: wj.descriptor_entropy(
        wj.depth_descriptors(x, window=5, cells=2, normalize="hellinger", **GRAD_OPTS) ** 2, cells=2, mode="concat",
        backend="warp"),
    "reweighted": lambda x: wj.reweighted_wrinkledness(x, window=5, concavity_sigma=1.5, **GRAD_OPTS),
}
GRAD_OPTS = dict(intrinsics=GRAD_INTR, bins=5, voting="soft", normal_window=3, backend="warp")


@pytest.mark.parametrize("case", sorted(GRAD_CASES))
def test_gradients_finite_and_checked(case, x64):
    from jax.test_util import check_grads

    d = jnp.asarray(np.where(layered(4, GRAD_SHAPE) > 0, layered(4, GRAD_SHAPE), 0.7))
    f = GRAD_CASES[case]
    g = jax.grad(lambda x: jnp.sum(f(x)))(d)
    assert bool(jnp.all(jnp.isfinite(g))) and float(jnp.max(jnp.abs(g))) > 1.0
    check_grads(f, (d,), order=1, modes=["rev"], **GRAD_FD)


def test_hard_votes_have_zero_gradient(x64):
    d = jnp.asarray(np.where(layered(4, GRAD_SHAPE) > 0, layered(4, GRAD_SHAPE), 0.7))
    g = jax.grad(lambda x: jnp.sum(wj.continuous_wrinkledness(x, window=5, **{**GRAD_OPTS, "voting": "hard"})))(d)
    assert np.all(np.asarray(g) == 0)


# ------------------------------------------------------------------------------------------- devices
# The kernels on every Warp device against the NumPy reference, through wrinkle_jax.kernels (the
# public functions take no device). CUDA is skipped without a GPU.
DEVICES = ["cpu", pytest.param("cuda:0", marks=needs_cuda)]
DEVICE_BASE = dict(intrinsics=(525.0, 525.0, 23.5, 19.5), normal_method="gradient", normal_window=3,
                   depth_change_factor=0.02, bins=(8, 8), joint=True, base=math.e,
                   inclination_range=(0.0, math.pi / 2), polar_cap=0.1)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("voting", ["hard", "soft"])
@pytest.mark.parametrize("mode", ["connected", "depth"])
def test_continuity_on_device(device, voting, mode):
    d = layered(8, (40, 48))
    o = dict(DEVICE_BASE, window=9, voting=voting, stride=1, continuity=mode, continuity_factor=0.02,
             continuity_tolerance=0.004)
    out = kcont.continuous_wrinkledness(d, device=device, **o)
    assert_close(ENTROPY, np.float64, "warp", out, wj.continuous_wrinkledness(d, **o))
    if voting == "hard" and device != "cpu":  # fixed-point Q: independent of the thread layout
        np.testing.assert_array_equal(out, kcont.continuous_wrinkledness(d, device="cpu", **o))


@pytest.mark.parametrize("device", DEVICES)
def test_multiscale_on_device(device):
    from wrinkle_jax._src.reference.multiscale import pyramid_plan

    d = layered(8, (40, 48))
    scales = dict(windows=(5, 9), pyramid=True, min_window=5)
    o = dict(DEVICE_BASE, voting="soft", stride=1)
    out = kms.multiscale_wrinkledness(d, device=device, plan=tuple(pyramid_plan(**scales)), **o)
    assert_close(ENTROPY, np.float64, "warp", out, wj.multiscale_wrinkledness(d, **scales, **o).maps)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("voting", ["hard", "soft"])
def test_descriptors_on_device(device, voting):
    from wrinkle_jax.kernels import descriptors as kdesc

    rng = np.random.default_rng(9)
    inc = rng.uniform(0, 1.6, (24, 28))
    az = rng.uniform(-np.pi, np.pi, (24, 28))
    inc[rng.random(inc.shape) < 0.1] = np.nan
    o = dict(window=7, cells=2, bins=(4, 6), voting=voting, normalize="l2", stride=2,
             inclination_range=(0.0, math.pi / 2), polar_cap=0.1)
    out = kdesc.angle_descriptors(inc, az, device=device, **o)
    assert_close(DESCRIPTORS, np.float64, "warp", out, wj.angle_descriptors(inc, az, **o))
    e = kdesc.descriptor_entropy(out, cells=2, mode="mean", base=math.e, device=device)
    assert_close(ENTROPY, np.float64, "warp", e, wj.descriptor_entropy(out, cells=2, mode="mean"))


@pytest.mark.parametrize("device", DEVICES)
def test_concavity_on_device(device):
    d = layered(8, (40, 48))
    o = dict(intrinsics=DEVICE_BASE["intrinsics"], sigma=2.0)
    out = kconc.concavity(d, device=device, **o)
    np.testing.assert_array_equal(np.isnan(out), np.isnan(wj.concavity(d, **o)))
    assert_close(CURVATURE, np.float64, "warp", out, wj.concavity(d, **o))
