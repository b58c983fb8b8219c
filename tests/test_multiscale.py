"""Multiscale entropy: shared windows, the normal pyramid, and how scales combine, on every backend
(NumPy reference, JAX, Warp on its CPU and CUDA devices; Warp and CUDA skip when absent)."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from jax.test_util import check_grads

import wrinkle_jax as wj
from conftest import case_id, cases, depth_maps
from helpers_warp import (BACKENDS, DEVICE_BASE, DEVICES, GRAD_DEPTH, GRAD_OPTS, MULTISCALE_FLAGS, as_backend_input,
                          close_from_depth, layered, multiscale_case, needs_warp, wavy, window_votes)
from tolerances import ENTROPY, GRAD_FD, assert_close
from wrinkle_jax._src.reference import multiscale as ref_ms

SHAPE = (18, 22)
INTR = (525.0, 525.0, 10.5, 8.5)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("flags", cases(full=False, **MULTISCALE_FLAGS), ids=case_id)
@settings(max_examples=2)
@given(depth=depth_maps(SHAPE))
def test_backend_matches_reference(backend, flags, depth):
    d, opts = multiscale_case(INTR, depth, **flags)
    windows = flags["windows"]
    dtype, voting, stride = flags["dtype"], flags["voting"], flags["stride"]
    ref = wj.multiscale_wrinkledness(d, **opts)
    (x,) = as_backend_input(backend, d)
    out = wj.multiscale_wrinkledness(x, backend=backend, **opts)
    assert (out.windows, out.levels, out.bounds) == (ref.windows, ref.levels, ref.bounds)
    assert out.maps.dtype == dtype and out.maps.shape == (len(windows), -(-SHAPE[0] // stride), -(-SHAPE[1] // stride))
    votes = None
    if not flags["pyramid"]:  # every window on the full-resolution grid: S is the window's voting pixels
        mask = opts["mask"]
        valid = np.isfinite(wj.estimate_normals(d, intrinsics=INTR)[..., 0]) & (True if mask is None else mask)
        votes = np.stack([window_votes(valid, w, stride) for w in windows])
    close_from_depth(out.maps, ref.maps, dtype, voting, flags["joint"], votes, backend=backend)
    if backend == "jax" or dtype == np.float64 or voting == "soft":
        for method in ("geometric", "mean", "max"):
            assert_close(ENTROPY, dtype, backend, wj.combine_scales(out, method=method, backend=backend),
                         wj.combine_scales(ref, method=method))
    assert np.all(ref.maps >= 0) and np.all(ref.maps <= np.asarray(ref.bounds)[:, None, None] + 1e-9)
    assert ref.maps.max() > 0.5  # not a flat frame: the wave spreads the votes


def test_windows_on_level_zero_are_exactly_wrinkledness():
    # One pass over the bins serves every window; each map equals the single-window computation.
    d = wavy(1, SHAPE)
    ms = wj.multiscale_wrinkledness(d, intrinsics=INTR, windows=(3, 7, 11), bins=8, voting="soft", stride=2)
    for w, m in zip(ms.windows, ms.maps):
        np.testing.assert_allclose(m, wj.wrinkledness(d, intrinsics=INTR, window=w, bins=8, voting="soft", stride=2),
                                   atol=1e-12)


def test_pyramid_plan_and_downsampled_normals():
    assert ref_ms.pyramid_plan((15, 33, 65), True, 15) == [(0, 15), (1, 17), (2, 17)]
    assert ref_ms.pyramid_plan((15, 33, 65), False, 15) == [(0, 15), (0, 33), (0, 65)]
    assert ref_ms.pyramid_plan((9, 27), True, 7) == [(0, 9), (1, 13)]
    n = np.zeros((5, 7, 3))
    n[..., 2] = -1
    ok = np.ones((5, 7), bool)
    ok[0, 0] = False
    n2, ok2 = ref_ms.downsample_normals(n, ok)
    assert n2.shape == (3, 4, 3) and ok2.all()  # odd sides pad with invalid pixels
    np.testing.assert_allclose(n2[..., 2], -1)
    # opposite normals cancel: no normal
    m = np.zeros((2, 2, 3))
    m[0, :, 0], m[1, :, 0] = 1, -1
    _, ok3 = ref_ms.downsample_normals(m, np.ones((2, 2), bool))
    assert not ok3.any()


def two_wrinkles():
    """A large wrinkle (20 mm, sigma 9 px) and a small sharp one (8 mm, sigma 2 px) on flat cloth."""
    yy, xx = np.mgrid[:80, :144].astype(float)

    def g(cy, cx, s):
        return np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / (2 * s * s))

    return 0.7 - (0.01 + 0.02 * g(40, 40, 9.0) + 0.008 * g(40, 110, 2.0)), (525.0, 525.0, 71.5, 39.5)


@pytest.mark.parametrize("pyramid", [False, True])
def test_coarse_scales_rank_the_large_wrinkle_higher(pyramid):
    d, intr = two_wrinkles()
    ms = wj.multiscale_wrinkledness(d, intrinsics=intr, windows=(9, 33, 65), pyramid=pyramid, min_window=9)
    big, small = ms.maps[:, :, :75].max(axis=(1, 2)), ms.maps[:, :, 75:].max(axis=(1, 2))
    # 9 x 9 windows: both wrinkles fill them (both near log 81 = 4.39 nats); coarse windows: the large one
    assert small[0] > 0.95 * big[0] and big[0] <= math.log(81) + 1e-9
    assert big[1] > 2 * small[1] and big[2] > 1.5 * small[2]
    for method in ("geometric", "mean"):
        c = wj.combine_scales(ms, method=method)
        assert c[:, :75].max() > 2 * c[:, 75:].max()


def test_combination_behaves_as_documented():
    rng = np.random.default_rng(0)
    maps = rng.uniform(0, 3, (3, 6, 7))
    maps[1, 2, 3] = 0
    bounds = (3.0, 4.0, 5.0)
    norm = maps / np.array(bounds)[:, None, None]
    geo = wj.combine_scales(maps, method="geometric", bounds=bounds)
    mean = wj.combine_scales(maps, method="mean", bounds=bounds)
    mx = wj.combine_scales(maps, method="max", bounds=bounds)
    np.testing.assert_allclose(mean, norm.mean(axis=0))
    np.testing.assert_allclose(mx, norm.max(axis=0))
    np.testing.assert_allclose(geo, np.prod(norm, axis=0) ** (1 / 3))
    assert geo[2, 3] == 0 and np.all(geo <= mean + 1e-12) and np.all(mean <= mx + 1e-12)  # AM-GM
    same = np.stack([norm[0]] * 3)
    for method in ("geometric", "mean", "max"):
        np.testing.assert_allclose(wj.combine_scales(same, method=method), norm[0], atol=1e-12)
    one_hot = wj.combine_scales(maps, method="geometric", weights=(0, 1, 0), bounds=bounds)
    np.testing.assert_allclose(one_hot, norm[1], atol=1e-12)
    # weights are normalised; the geometric argmax ignores the bounds
    np.testing.assert_allclose(wj.combine_scales(maps, method="mean", weights=(2, 2, 2), bounds=bounds), mean)
    g1 = wj.combine_scales(maps, method="geometric")
    assert np.argmax(g1) == np.argmax(geo)


@pytest.mark.parametrize("backend", BACKENDS)
def test_gradients_finite_and_checked(backend):
    d = jnp.asarray(GRAD_DEPTH)

    def f(x):
        ms = wj.multiscale_wrinkledness(x, windows=(3, 7), pyramid=True, min_window=3, backend=backend, **GRAD_OPTS)
        return wj.combine_scales(ms, method="geometric", backend=backend).sum()

    g = jax.grad(f)(d)
    assert bool(jnp.all(jnp.isfinite(g))) and float(jnp.max(jnp.abs(g))) > 1.0
    check_grads(f, (d,), order=1, modes=["rev"], **GRAD_FD)


def test_batch_is_vmapped_and_errors_are_clear():
    d = np.stack([wavy(0, SHAPE), wavy(1, SHAPE)])
    opts = dict(intrinsics=INTR, windows=(3, 7), pyramid=True, min_window=3, bins=6)
    ref = wj.multiscale_wrinkledness(d, **opts)
    out = wj.multiscale_wrinkledness(jnp.asarray(d), backend="jax", **opts)
    assert ref.maps.shape == (2, 2) + SHAPE
    np.testing.assert_allclose(np.asarray(out.maps), ref.maps, atol=1e-9)
    np.testing.assert_allclose(ref.maps[1], wj.multiscale_wrinkledness(d[1], **opts).maps)
    with pytest.raises(ValueError, match="odd"):
        wj.multiscale_wrinkledness(d[0], windows=(4,))
    with pytest.raises(TypeError, match="windows"):
        wj.multiscale_wrinkledness(d[0], windows=15)
    with pytest.raises(ValueError, match="method"):
        wj.combine_scales(ref, method="median")
    with pytest.raises(ValueError, match="weights"):
        wj.combine_scales(ref.maps[0], weights=(1, 2, 3))


# ------------------------------------------------------------------------------------------- Warp


@needs_warp
def test_combine_scales_warp_on_an_array_and_weights():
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


@needs_warp
def test_warp_jax_input_batch_under_jit():
    d = np.stack([wavy(0, SHAPE), wavy(1, SHAPE)])
    opts = dict(intrinsics=INTR, windows=(3, 7), pyramid=True, min_window=3, bins=6, voting="soft")
    ref = wj.multiscale_wrinkledness(d, **opts)
    out = jax.jit(lambda x: wj.multiscale_wrinkledness(x, backend="warp", **opts).maps)(jnp.asarray(d))
    assert out.shape == (2, 2) + SHAPE
    assert_close(ENTROPY, np.float64, "warp", out, ref.maps)


@pytest.mark.parametrize("device", DEVICES)
def test_on_device(device):
    from wrinkle_jax.kernels import multiscale as kms

    d = layered(8, (40, 48))
    scales = dict(windows=(5, 9), pyramid=True, min_window=5)
    o = dict(DEVICE_BASE, voting="soft", stride=1)
    out = kms.multiscale_wrinkledness(d, device=device, plan=tuple(ref_ms.pyramid_plan(**scales)), **o)
    assert_close(ENTROPY, np.float64, "warp", out, wj.multiscale_wrinkledness(d, **scales, **o).maps)
