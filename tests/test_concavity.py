"""Concavity: the mean curvature of the smoothed depth surface, its weight, and the re-weighted map, on
every backend (NumPy reference, JAX, Warp on its CPU and CUDA devices; Warp and CUDA skip when absent)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from jax.test_util import check_grads

import wrinkle_jax as wj
from conftest import case_id, cases, depth_maps
from helpers_warp import (BACKENDS, DEVICE_BASE, DEVICES, GRAD_DEPTH, GRAD_OPTS, as_backend_input, layered, masks,
                          needs_warp)
from tolerances import CURVATURE, ENTROPY, GRAD_FD, assert_close

INTR = (525.0, 525.0, 23.5, 15.5)


def sphere(radius, sign, shape=(32, 48), z0=0.7):
    """A spherical cap facing the camera: sign +1 a dome (convex), -1 a bowl (concave)."""
    h, w = shape
    cx, cy = (w - 1) / 2, (h - 1) / 2
    x = (np.arange(w) - cx) / INTR[0] * z0
    y = (np.arange(h) - cy) / INTR[1] * z0
    r2 = x[None, :] ** 2 + y[:, None] ** 2
    return z0 + sign * (radius - np.sqrt(radius**2 - r2)), (cy, cx)


@pytest.mark.parametrize("sign", [1, -1])
def test_sphere_curvature_is_one_over_radius_with_the_sign_of_concavity(sign):
    d, (cy, cx) = sphere(0.05, sign)
    c = wj.concavity(d, intrinsics=(525.0, 525.0, cx, cy), sigma=1.0)
    # a dome (convex, seen from the camera) is negative, a bowl positive; |H| = 1 / R
    assert c[int(cy), int(cx)] == pytest.approx(-sign * 20.0, rel=2e-3)


def test_plane_is_flat_also_next_to_holes():
    # A tilted plane in 3-D (n . p = d): its depth is not linear in the pixel, and a hole beside a slope
    # would bend a plain weighted mean; the local linear fit keeps it flat.
    h, w = 32, 48
    rx = (np.arange(w) - INTR[2]) / INTR[0]
    ry = (np.arange(h) - INTR[3]) / INTR[1]
    d = 0.7 / (1 + 0.5 * rx[None, :] + 0.3 * ry[:, None])
    d[10:14, 10:14] = 0
    c = wj.concavity(d, intrinsics=INTR, sigma=2.0)
    assert np.nanmax(np.abs(c)) < 0.5  # 1/m: a radius of 2 m, against 20 1/m for the weight (a weighted mean: 60)
    assert np.isnan(c[0, 0]) and np.isfinite(c[12, 9]) and np.isfinite(c[16, 24])


def test_weight_is_half_at_zero_monotone_and_nan_neutral():
    h = np.array([-100.0, -20.0, 0.0, 20.0, 100.0, np.nan])
    w = wj.concavity_weight(h, scale=20.0)
    assert w[2] == 0.5 and w[5] == 0.5
    assert np.all(np.diff(w[:5]) < 0) and 0 < w[4] < 0.01 < 0.99 < w[0] < 1
    np.testing.assert_allclose(w[1], 1 / (1 + np.exp(-1)))


def smooth_scene(seed, shape=(20, 24)):
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    d = 0.7 + 0.004 * np.sin(xx / rng.uniform(1.5, 3)) * np.cos(yy / rng.uniform(1.5, 3))
    d = d + 0.0003 * rng.standard_normal(shape)
    holes = rng.random(shape) < 0.05
    d[holes] = 0
    return d


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("flags", cases(masked=(False, True), dtype=(np.float64, np.float32)), ids=case_id)
@settings(max_examples=2)
@given(depth=depth_maps((20, 24), periods=(1.5, 5.0)), mask=masks((20, 24)), sigma=st.sampled_from([1.0, 2.5, 3.3]))
def test_backend_matches_reference(backend, flags, depth, mask, sigma):
    dtype = flags["dtype"]
    d = depth.astype(dtype)
    mask = mask if flags["masked"] else None
    intr = (525.0, 525.0, 11.5, 9.5)
    ref = wj.concavity(d, intrinsics=intr, mask=mask, sigma=sigma)
    (x,) = as_backend_input(backend, d)
    out = wj.concavity(x, intrinsics=intr, mask=mask, sigma=sigma, backend=backend)
    assert out.dtype == dtype
    np.testing.assert_array_equal(np.isnan(ref), np.isnan(np.asarray(out)))
    assert_close(CURVATURE, dtype, backend, out, ref)
    assert np.nanmax(np.abs(ref)) > 1.0  # curved, not a flat frame (1/m)
    w = wj.concavity_weight(ref if backend == "warp" else out, backend=backend)
    atol = (1e-15 if dtype == np.float64 else 1e-6) if backend == "warp" else CURVATURE[(np.dtype(dtype).name, "jax")][0]
    np.testing.assert_allclose(np.asarray(w), wj.concavity_weight(ref), atol=atol)


def bump_and_bowl(bowl_depth=0.007):
    """A convex bump (6 mm) and a slightly deeper concave bowl (7 mm) of the same width on flat cloth."""
    yy, xx = np.mgrid[:48, :96].astype(float)

    def g(cy, cx):
        return np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / (2 * 4.0**2))

    return 0.7 - (0.012 + 0.006 * g(24, 28) - bowl_depth * g(24, 68)), (24, 28), (24, 68)


def test_reweighting_moves_the_peak_from_the_bowl_to_the_bump():
    # Paper section 2, test 5: the concavity scores highest. Mirrored normals give the bowl and the bump
    # the same histograms up to an azimuth shift, so the deeper bowl wins the plain measure.
    d, bump, bowl = bump_and_bowl()
    intr = (525.0, 525.0, 47.5, 23.5)
    plain = wj.wrinkledness(d, intrinsics=intr, window=17)
    rew = wj.reweighted_wrinkledness(d, intrinsics=intr, window=17)
    assert np.unravel_index(np.argmax(plain), plain.shape) == bowl
    assert np.unravel_index(np.argmax(rew), rew.shape) == bump
    c = wj.concavity(d, intrinsics=intr, sigma=17 / 4)
    assert c[bump] < -20 and c[bowl] > 20


@pytest.mark.parametrize("backend", BACKENDS)
def test_reweighted_backend_equals_reference(backend):
    d, _, _ = bump_and_bowl()
    d = d[8:40, 12:84]
    intr = (525.0, 525.0, 35.5, 15.5)
    opts = dict(intrinsics=intr, window=9, bins=16, voting="soft", stride=2)
    ref = wj.reweighted_wrinkledness(d, **opts)
    assert_close(ENTROPY, np.float64, backend, wj.reweighted_wrinkledness(d, backend=backend, **opts), ref)
    assert ref.max() > 0.5


@needs_warp
def test_reweighted_warp_on_a_wavy_frame():
    from helpers_warp import wavy

    d = wavy(7, shape=(14, 16))
    opts = dict(intrinsics=(525.0, 525.0, 7.5, 6.5), window=5, bins=6, voting="soft", normal_window=3, stride=2)
    ref = wj.reweighted_wrinkledness(d, **opts)
    assert_close(ENTROPY, np.float64, "warp", wj.reweighted_wrinkledness(d, backend="warp", **opts), ref)


def test_concave_scene_reweighting_picks_the_convex_wrinkle():
    sc = wj.sample_scene("concave", seed=0, shape=(240, 320))
    plain = wj.select_grasp(sc.depth, rgb=sc.rgb, intrinsics=sc.intrinsics, window=17, strategy="wrinkledness")
    rew = wj.select_grasp(sc.depth, rgb=sc.rgb, intrinsics=sc.intrinsics, window=17, strategy="reweighted")

    def near(p, f):
        return max(abs(p[0] - f[0]), abs(p[1] - f[1])) <= 12

    assert near(plain.pixel, sc.features["concavity"])
    assert near(rew.pixel, sc.features["wrinkle"])
    assert rew.score == pytest.approx(rew.maps["reweighted"][rew.pixel])


def test_gradients_finite_and_checked():
    d = jnp.asarray(smooth_scene(3, shape=(14, 16)))
    d = jnp.where(d > 0, d, 0.7)
    intr = (525.0, 525.0, 7.5, 6.5)

    def f(x):
        return jnp.nansum(wj.concavity(x, intrinsics=intr, sigma=1.5, backend="jax") ** 2) * 1e-4

    def g(x):
        return wj.reweighted_wrinkledness(x, intrinsics=intr, window=5, bins=6, voting="soft", backend="jax").sum()

    for fn in (f, g):
        assert bool(jnp.all(jnp.isfinite(jax.grad(fn)(d))))
        check_grads(fn, (d,), order=1, modes=["rev"], **GRAD_FD)


def test_batch_and_errors():
    d = np.stack([smooth_scene(0), smooth_scene(1)])
    ref = wj.concavity(d, intrinsics=INTR, sigma=1.0)
    np.testing.assert_allclose(ref[1], wj.concavity(d[1], intrinsics=INTR, sigma=1.0), equal_nan=True)
    out = wj.concavity(jnp.asarray(d), intrinsics=INTR, sigma=1.0, backend="jax")
    np.testing.assert_allclose(np.asarray(out), ref, atol=1e-7, equal_nan=True)
    with pytest.raises(ValueError, match="sigma"):
        wj.concavity(d, sigma=0)
    with pytest.raises(TypeError, match="curvature"):
        wj.concavity_weight(np.zeros(3, int))


# ------------------------------------------------------- every backend on depth with holes (issue 33)

@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("hole_value, unit", [("zero", "m"), ("nan", "m"), ("zero", "mm")])  # mm: holes are 0
@settings(max_examples=2, deadline=None)
@given(depth=depth_maps((20, 28), periods=(1.5, 3.0), holes=("none", "sparse", "dense")),
       sigma=st.sampled_from([1.0, 2.5]))
def test_every_backend_matches_the_reference_on_depth_with_holes(backend, hole_value, unit, depth, sigma):
    """Holes scattered, dense and in a blob (as at a depth edge), 0 or NaN, in metres or uint16 millimetres."""
    if unit == "mm":
        d, dt = np.round(depth * 1000).astype(np.uint16), np.float32
    else:
        d, dt = np.where((depth == 0) & (hole_value == "nan"), np.nan, depth), np.float64
    ref = wj.concavity(d, intrinsics=INTR, sigma=sigma)
    assert ref.dtype == dt
    (x,) = as_backend_input(backend, d)
    out = np.asarray(wj.concavity(x, intrinsics=INTR, sigma=sigma, backend=backend))
    assert out.dtype == dt
    np.testing.assert_array_equal(np.isnan(out), np.isnan(ref))
    assert_close(CURVATURE, dt, backend, out, ref)


def _count_reference_smoothing(monkeypatch):
    """Wrap (not replace) the NumPy reference's smooth_depth to count its calls."""
    from wrinkle_jax._src.reference import concavity as rconc

    calls = []
    real = rconc.smooth_depth

    def counted(*a, **k):
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(rconc, "smooth_depth", counted)
    return calls


@pytest.mark.parametrize("strategy", ["graspability", "reweighted", "convexity"])
def test_select_grasp_runs_the_concavity_in_the_requested_backend(strategy, monkeypatch):
    scene = wj.sample_scene("default", shape=(60, 80))
    kw = dict(intrinsics=scene.intrinsics, mask=scene.mask, strategy=strategy, window=9)
    calls = _count_reference_smoothing(monkeypatch)
    ref = wj.select_grasp(scene.depth, **kw)
    assert calls, "the NumPy reference is expected to smooth under backend='numpy'"
    for backend in ("jax", "warp"):
        calls.clear()
        out = wj.select_grasp(scene.depth, backend=backend, **kw)
        assert not calls, f"backend={backend!r} ran the NumPy concavity"
        dt = np.dtype(np.asarray(scene.depth).dtype)
        dt = dt if dt.kind == "f" else np.dtype(np.float32)
        curv = out.maps.get("curvature")
        assert (curv is None) == (strategy == "reweighted")  # reweighted keeps only its product map
        if curv is not None:
            finite = np.isfinite(curv) & np.isfinite(ref.maps["curvature"])
            assert_close(CURVATURE, dt, backend, curv[finite], ref.maps["curvature"][finite])
        assert out.pixel == ref.pixel, backend


# ------------------------------------------------------------------------------------------- Warp


@needs_warp
def test_warp_reweighted_gradient():
    # Warp's reweighted chain (its concavity and entropy backward kernels) against finite differences;
    # the JAX backend's is test_gradients_finite_and_checked.
    d = jnp.asarray(GRAD_DEPTH)

    def f(x):
        return wj.reweighted_wrinkledness(x, window=5, concavity_sigma=1.5, backend="warp", **GRAD_OPTS).sum()

    g = jax.grad(f)(d)
    assert bool(jnp.all(jnp.isfinite(g))) and float(jnp.max(jnp.abs(g))) > 1.0
    check_grads(f, (d,), order=1, modes=["rev"], **GRAD_FD)


@pytest.mark.parametrize("device", DEVICES)
def test_on_device(device):
    from wrinkle_jax.kernels import concavity as kconc

    d = layered(8, (40, 48))
    o = dict(intrinsics=DEVICE_BASE["intrinsics"], sigma=2.0)
    out = kconc.concavity(d, device=device, **o)
    np.testing.assert_array_equal(np.isnan(out), np.isnan(wj.concavity(d, **o)))
    assert_close(CURVATURE, np.float64, "warp", out, wj.concavity(d, **o))


@needs_warp
@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**16), h=st.integers(20, 90), w=st.sampled_from([17, 63, 64, 65, 128, 150]),
       sigma=st.sampled_from([0.7, 2.0, 6.6]), dtype=st.sampled_from([np.float32, np.float64]),
       threads=st.sampled_from([1, 2]))
def test_warp_native_correlations_equal_warp_language_loops(seed, h, w, sigma, dtype, threads):
    """curvature_map's native passes (Config.native_loops "all": blocks of columns, correlation taps
    outside the image skipped) and its Warp-language kernels ("none") give bit-identical curvatures
    (NaN where the same), on images narrower and wider than a block, two frames, one or two row bands."""
    from wrinkle_jax.kernels import _runtime
    from wrinkle_jax.kernels import concavity as kconc

    d = np.stack([layered(seed, (h, w)), layered(seed + 1, (h, w))]).astype(dtype)
    valid = d > 0
    z, ok = _runtime.to_warp(d, dtype, "cpu"), _runtime.to_warp(valid, np.uint8, "cpu")
    out = {loops: kconc.curvature_map(z, ok, (525.0, 525.0, w / 2, h / 2), sigma,
                                      config=_runtime.Config(cpu_threads=threads, native_loops=loops)).numpy()
           for loops in ("none", "all")}
    assert np.isfinite(out["all"]).any()
    np.testing.assert_array_equal(out["none"], out["all"])
