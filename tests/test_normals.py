"""The normals stage (estimate_normals, normal_angles) on every backend and Warp device: analytic
planes and spheres, holes and edges, the reference against JAX and Warp (CPU and CUDA, CUDA skipped
without a GPU), jit / vmap, and gradients against finite differences of the NumPy reference."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import wrinkle_jax as wj
from conftest import bool_maps, float_maps, tiled
from helpers_warp import DEVICES, layered, needs_cuda, needs_warp  # Warp devices: NumPy inputs run on the one named
from tolerances import ANGLES, NORMALS, assert_close

# Every backend, Warp once per device.
BACKENDS = ["numpy", "jax", pytest.param("warp:cpu", marks=needs_warp), pytest.param("warp:cuda:0", marks=needs_cuda)]

INTR = wj.Intrinsics(525.0, 525.0, 63.5, 47.5)
H, W = 96, 128


def normals_on(backend, depth, *, intrinsics=None, method="gradient", window=9, depth_change_factor=0.02,
               config=None):
    """estimate_normals on a backend ("numpy", "jax", "warp:<device>"); the Warp device and `config`
    go to wrinkle_jax.kernels directly (the public function takes neither)."""
    if not backend.startswith("warp:"):
        return wj.estimate_normals(depth, intrinsics=intrinsics, method=method, window=window,
                                   depth_change_factor=depth_change_factor, backend=backend)
    from wrinkle_jax import kernels
    from wrinkle_jax.kernels import _runtime

    intr = tuple(intrinsics) if intrinsics is not None else tuple(wj.Intrinsics.kinect_v1(depth.shape[-2:]))
    return kernels.estimate_normals(depth, intrinsics=intr, method=method, window=window,
                                    depth_change_factor=depth_change_factor, device=backend[5:],
                                    config=config or _runtime.DEFAULT)


def angles_on(backend, normals):
    if not backend.startswith("warp:"):
        return wj.normal_angles(normals, backend=backend)
    from wrinkle_jax import kernels

    return kernels.normal_angles(normals, device=backend[5:])


def rays(h=H, w=W, intr=INTR):
    fx, fy, cx, cy = intr
    c, r = np.meshgrid(np.arange(w), np.arange(h))
    return np.stack([(c - cx) / fx, (r - cy) / fy, np.ones_like(c, float)], -1)


def plane_depth(normal, dist):
    """Depth of the plane n . p = -dist (n unit, facing the camera)."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    return -dist / (rays() @ n), n


def sphere_depth(centre=(0.0, 0.0, 0.8), radius=0.08):
    d = rays()
    d_unit = d / np.linalg.norm(d, axis=-1, keepdims=True)
    c = np.asarray(centre)
    b = d_unit @ c
    disc = b**2 - (c @ c - radius**2)
    t = np.where(disc > 0, b - np.sqrt(np.maximum(disc, 0)), np.nan)
    p = d_unit * t[..., None]
    depth = np.where(disc > 0, p[..., 2], 0.7)  # background plane behind: a depth edge at the rim
    true_n = (p - c) / radius
    return depth, true_n


def angle_between(a, b):
    cos = np.clip(np.sum(a * b, -1), -1, 1)
    return np.degrees(np.arccos(cos))


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("method,window", [("gradient", 1), ("gradient", 5), ("covariance", 3), ("covariance", 7)])
@pytest.mark.parametrize("normal", [(0, 0, -1), (0.3, -0.2, -1), (-0.5, 0.4, -0.8)])
def test_plane_normals_exact(method, window, normal, backend):
    depth, n_true = plane_depth(normal, 0.7)
    n = np.asarray(normals_on(backend, depth, intrinsics=INTR, method=method, window=window))
    inner = n[3:-3, 3:-3]
    assert np.all(np.isfinite(inner))
    assert angle_between(inner, n_true).max() < 0.01
    # oriented towards the camera
    assert np.all(inner[..., 2] < 0)


@pytest.mark.parametrize("method,window", [("gradient", 1), ("gradient", 3), ("gradient", 5), ("covariance", 5)])
def test_sphere_normals_within_a_fraction_of_a_degree_away_from_rim(method, window):
    depth, n_true = sphere_depth()
    n = wj.estimate_normals(depth, intrinsics=INTR, method=method, window=window)
    inc_true = np.degrees(np.arccos(np.clip(-n_true[..., 2], -1, 1)))
    away = np.isfinite(inc_true) & (inc_true < 45)
    err = angle_between(n, n_true)[away]
    assert np.all(np.isfinite(err))
    assert np.percentile(err, 99) < 0.5
    assert err.max() < 1.0


def test_holes_and_depth_edges_give_nan():
    depth, _ = plane_depth((0, 0, -1), 0.7)
    depth = depth.copy()
    depth[40:44, 50:54] = 0.0
    depth[10, 10] = np.nan
    depth[20, 20] = np.inf
    depth[30, 30] = -1.0
    n = wj.estimate_normals(depth, intrinsics=INTR, window=1)
    for r, c in [(41, 51), (10, 10), (20, 20), (30, 30)]:
        assert np.all(np.isnan(n[r, c]))
    # a step of 10 cm: pixels on both sides of the edge have no gradient normal
    step = np.full((H, W), 0.7)
    step[:, W // 2 :] = 0.8
    n = wj.estimate_normals(step, intrinsics=INTR, window=1)
    assert np.all(np.isnan(n[:, W // 2 - 1 : W // 2 + 1]))
    assert np.all(np.isfinite(n[5:-5, 5 : W // 2 - 2]))
    # raising the threshold bridges the step
    n = wj.estimate_normals(step, intrinsics=INTR, window=1, depth_change_factor=0.5)
    assert np.all(np.isfinite(n[5:-5, W // 2 - 1]))


def test_uint16_millimetres_equal_metres():
    depth, _ = plane_depth((0.2, 0.1, -1), 0.7)
    mm = np.round(depth * 1000).astype(np.uint16)
    a = wj.estimate_normals(mm, intrinsics=INTR, window=5)
    b = wj.estimate_normals(mm.astype(np.float32) / 1000, intrinsics=INTR, window=5)
    np.testing.assert_allclose(a, b, atol=1e-6)


def test_dtype_kept():
    depth, _ = plane_depth((0, 0, -1), 0.7)
    assert wj.estimate_normals(depth.astype(np.float32), intrinsics=INTR).dtype == np.float32
    assert wj.estimate_normals(depth, intrinsics=INTR).dtype == np.float64
    assert wj.estimate_normals(jnp.asarray(depth, jnp.float32), intrinsics=INTR, backend="jax").dtype == jnp.float32


def _holes(shape, share):
    """Strategy: a hole map of about `share` of the pixels (0: none), drawn pixel by pixel."""
    if share == 0:
        return st.just(np.zeros(shape, bool))
    return hnp.arrays(np.bool_, shape, elements=st.sampled_from([False] * (round(1 / share) - 1) + [True]),
                      fill=st.nothing())


@st.composite
def depth_case(draw, method):
    # A few shapes only: each new shape and window is a new XLA compilation of the unrolled stencil.
    h, w = draw(st.sampled_from([(7, 9), (12, 16)]))
    steps = draw(float_maps((h, w), -3.0, 3.0, fill=False))  # a random walk down the columns
    d = 0.7 + 0.01 * steps.cumsum(0) * draw(st.sampled_from([0.0, 0.1, 1.0]))
    d[draw(st.sampled_from([0.0, 0.1, 0.3]).flatmap(lambda s: _holes((h, w), s)))] = 0
    d[0, 0] = 0.7  # at least one valid pixel
    lo = 1 if method == "gradient" else 3
    window = draw(st.sampled_from([k for k in range(lo, min(h, w, 7) + 1, 2)]))
    return d, method, window


@pytest.mark.parametrize("method", ["gradient", "covariance"])
@settings(max_examples=6)
@given(data=st.data())
def test_jax_normals_match_reference(method, data):
    d, method, window = data.draw(depth_case(method), label="case")
    ref = wj.estimate_normals(d, method=method, window=window)
    out = wj.estimate_normals(jnp.asarray(d), method=method, window=window, backend="jax")
    assert np.array_equal(np.isnan(ref), np.isnan(np.asarray(out)))
    ok = np.isfinite(ref[..., 0])
    # Where the covariance is degenerate the eigenvector is ambiguous; compare up to sign there.
    ref_ok, out_ok = ref[ok], np.asarray(out)[ok]
    assert_close(NORMALS, np.float64, "jax", np.abs(np.sum(ref_ok * out_ok, -1)), np.ones(len(ref_ok)))


# Hypothesis' failing draw of test_jax_normals_match_reference[covariance] (window 3): a flat 0.7 m
# frame with one raised column, cut off from its neighbours by a 2.3 cm step, whose depth steps by
# 1e-14 m (the random walk's rounding) between rows 9 and 10.
RIDGE = np.full((12, 16), 0.7)
RIDGE[:, 13] = [0.7231249999999999] * 10 + [0.72312500000001] * 2


@pytest.mark.parametrize("backend", BACKENDS)
def test_covariance_normals_need_pixels_off_one_image_line(backend):
    """A window whose same-surface pixels lie on one image line has no covariance normal: the ridge's
    three points per window are collinear in 3-D, so the smallest eigenvalue is (near) double and the
    eigenvector was picked by the points' last ulp, which JAX and NumPy round differently (the ridge's
    rows 9 and 10 differed by 6e-6 in n . n'). A two-pixel-wide ridge and the flat frame keep theirs."""
    n = np.asarray(normals_on(backend, RIDGE, method="covariance", window=3))
    assert np.all(np.isnan(n[:, 13]))
    flat = np.ones(RIDGE.shape, bool)
    flat[:, 13] = False
    assert np.all(np.isfinite(n[flat]))
    assert_close(NORMALS, np.float64, "jax", n[flat], wj.estimate_normals(RIDGE, method="covariance", window=3)[flat])
    wide = RIDGE.copy()
    wide[:, 12] = wide[:, 13]
    n = np.asarray(normals_on(backend, wide, method="covariance", window=3))
    np.testing.assert_allclose(n[1:-1, 12:14], np.broadcast_to([0.0, 0.0, -1.0], (10, 2, 3)), atol=1e-6)
    diagonal = np.full((12, 16), 0.7)
    on = np.arange(12), np.arange(12)
    diagonal[on] = 0.75
    n = np.asarray(normals_on(backend, diagonal, method="covariance", window=5))
    assert np.all(np.isnan(n[on]))
    assert np.all(np.isfinite(n[:, 13:]))


@pytest.mark.parametrize("backend", BACKENDS)
def test_normal_angles_conventions(backend):
    n = np.array([[0, 0, -1.0], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0], [np.nan] * 3,
                  [np.sqrt(0.5), 0, -np.sqrt(0.5)]])
    inc, az = (np.asarray(x) for x in angles_on(backend, n))
    np.testing.assert_allclose(inc[:5], [0, math.pi / 2, math.pi / 2, math.pi / 2, math.pi / 2], atol=1e-12)
    np.testing.assert_allclose(az[[1, 2, 4]], [0, math.pi / 2, -math.pi / 2], atol=1e-12)
    assert az[3] == pytest.approx(-math.pi)  # atan2 gives +pi; the range is [-pi, pi)
    assert np.isnan(inc[5]) and np.isnan(az[5])
    assert inc[6] == pytest.approx(math.pi / 4)
    # The pole with any signed zeros (flat integer depth gives -0.0): azimuth 0, never -pi.
    poles = np.array([[-0.0, -0.0, -1.0], [0.0, -0.0, -1.0], [-0.0, 0.0, -1.0]])
    for dt in (np.float64, np.float32):
        inc, az = (np.asarray(x) for x in angles_on(backend, poles.astype(dt)))
        np.testing.assert_array_equal(az, 0.0)
        np.testing.assert_array_equal(inc, 0.0)


# Components of drawn vectors: none subnormal (also in float32), as XLA on the CPU flushes subnormals
# to zero and NumPy does not, so atan2(1e-39, 0) is 0 in one and pi/2 in the other.
COMPONENTS = st.floats(-1, 1).map(lambda x: 0.0 if abs(x) < 1e-30 else x)


@st.composite
def unit_normals(draw, shape):
    """Strategy: unit vectors [*shape, 3] (drawn components, normalised), NaN at drawn pixels. A vector
    within 1e-3 of a pole is moved onto it: there the reference's arccos(-n_z) is accurate only to
    about sqrt(eps) / |n_xy| (1e-11 at |n_xy| = 1e-5), not to the 1e-12 of the angle tolerance; the
    exact poles are test_normal_angles_conventions' cases."""
    v = draw(hnp.arrays(np.float64, shape + (3,), elements=COMPONENTS, fill=st.nothing()))
    v[..., 2] -= 1e-3  # no zero vector
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    pole = np.hypot(v[..., 0], v[..., 1]) < 1e-3
    v[pole] = np.array([0.0, 0.0, 1.0]) * np.sign(v[pole][:, 2:])
    v[draw(bool_maps(shape, sparse=True))] = np.nan
    return v


@given(unit_normals((7, 9)))
def test_normal_angles_jax_matches_reference(n):
    ri, ra = wj.normal_angles(n)
    ji, ja = wj.normal_angles(jnp.asarray(n), backend="jax")
    assert_close(ANGLES, np.float64, "jax", ji, ri)
    # azimuth: compare on the circle
    d = np.angle(np.exp(1j * (np.asarray(ja) - ra)))
    assert np.nanmax(np.abs(d)) < 1e-12


# ------------------------------------------------------------------------------------------- Warp


@st.composite
def edge_depth_case(draw, max_side=40, method=None, dtype=None):
    h = draw(st.integers(9, max_side))
    w = draw(st.integers(9, max_side))
    rr, cc = np.mgrid[0:h, 0:w]

    def u(lo, hi):
        return draw(st.floats(lo, hi))

    # A tilted, wavy surface with a step (a depth edge) and sensor noise.
    z = 0.7 + u(-2e-3, 2e-3) * cc + u(-2e-3, 2e-3) * rr
    z = z + u(0, 0.03) * np.sin(cc / u(1.5, 6) + u(0, 6))
    z = z + u(0, 0.03) * np.cos(rr / u(1.5, 6))
    z = z + np.where(cc > draw(st.integers(0, w - 1)), draw(st.sampled_from([0.0, 0.05, 0.2])), 0.0)
    z = z + draw(st.sampled_from([0.0, 1e-3])) * draw(float_maps((h, w), -3.0, 3.0))  # sparse noise
    share = draw(st.sampled_from([0.0, 0.05, 0.3]))
    if share:
        holes = draw(tiled((h, w), st.sampled_from([False] * (round(1 / share) - 1) + [True]), dtype=np.bool_))
        z = np.where(holes, draw(tiled((h, w), st.sampled_from([0.0, np.nan, np.inf, -1.0]), max_period=7)), z)
    z[draw(st.integers(0, h - 1)), draw(st.integers(0, w - 1))] = 0.5  # an isolated near point
    dtype = dtype or draw(st.sampled_from(["float32", "float64", "uint16"]))
    if dtype == "uint16":
        depth = np.where(np.isfinite(z) & (z > 0), np.round(z * 1000), 0).astype(np.uint16)
    else:
        depth = z.astype(dtype)
    method = method or draw(st.sampled_from(["gradient", "covariance"]))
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


@needs_warp
def test_warp_config_is_checked_and_hashable():
    from wrinkle_jax.kernels import Config

    assert Config() == Config() and hash(Config(cpu_threads=2)) == hash(Config(cpu_threads=2))
    for bad in (dict(native_loops="gpu"), dict(cpu_threads=0), dict(cpu_threads=1.5)):
        with pytest.raises(ValueError):
            Config(**bad)


@pytest.mark.parametrize("device", DEVICES)
@settings(max_examples=40, deadline=None)
@given(edge_depth_case(max_side=150), st.sampled_from([1, 2]))
def test_warp_native_window_sum_equals_warp_language_loop(device, case, threads):
    """The gradient method's native planes and block window sum (Config.native_loops "all") and its
    Warp-language kernels ("none") give bit-identical normals (NaN where the same), on one or two row
    bands, images narrower and wider than a block of columns."""
    from wrinkle_jax.kernels import _runtime

    depth, opts = case
    opts = dict(opts, method="gradient")
    out = {loops: normals_on("warp:" + device, depth, config=_runtime.Config(cpu_threads=threads, native_loops=loops),
                             **opts)
           for loops in ("none", "all")}
    np.testing.assert_array_equal(out["none"], out["all"])



@needs_warp
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("window", [3, 9])
def test_warp_native_gradient_normals_on_a_batch(dtype, window):
    """The native gradient path on a batch of two frames 50 x 130 (three column blocks, the last
    partial) equals the Warp-language kernels bit for bit, and is not all NaN."""
    from wrinkle_jax.kernels import _runtime

    depth = np.stack([layered(3, (50, 130)), layered(4, (50, 130))]).astype(dtype)
    out = {loops: normals_on("warp:cpu", depth, window=window, config=_runtime.Config(native_loops=loops))
           for loops in ("none", "all")}
    assert np.isfinite(out["all"]).mean() > 0.5
    np.testing.assert_array_equal(out["none"], out["all"])

def _grazing(depth, ref):
    """Pixels seen edge-on (|n . p| < 1e-9 |p|): there the orientation rule n . p < 0 turns on the
    last rounding of n . p, so two correct implementations may return opposite normals."""
    from wrinkle_jax._src.reference import camera

    z, valid = camera.depth_to_metres(depth)
    pts = camera.depth_to_points(z.astype(np.float64), valid, wj.Intrinsics.kinect_v1(depth.shape))
    dot = np.abs(np.sum(np.nan_to_num(ref.astype(np.float64)) * pts, axis=-1))
    return dot < 1e-9 * np.linalg.norm(pts, axis=-1)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("method", ["gradient", "covariance"])
@pytest.mark.parametrize("dtype", ["float32", "float64", "uint16"])
@settings(max_examples=8)
@given(data=st.data())
def test_warp_normals_match_reference(device, method, dtype, data):
    depth, opts = data.draw(edge_depth_case(method=method, dtype=dtype), label="case")
    ref = wj.estimate_normals(depth, **opts)
    out = normals_on("warp:" + device, depth, **opts)
    assert isinstance(out, np.ndarray) and out.dtype == ref.dtype and out.shape == ref.shape
    np.testing.assert_array_equal(np.isnan(out), np.isnan(ref))
    bad = _grazing(depth, ref) & np.isfinite(ref[..., 0])
    if opts["method"] == "covariance":
        bad |= _degenerate(depth, opts)
    out, ref = out[~bad], ref[~bad]
    assert_close(NORMALS, ref.dtype, "warp", out, ref)


def _wavy_batch():
    rng = np.random.default_rng(0)
    rr, cc = np.mgrid[0:20, 0:23]
    return 0.7 + 0.02 * np.sin(cc / 3.0) + 0.01 * np.cos(rr / 4.0) + 1e-3 * rng.normal(size=(2, 20, 23))


@needs_warp
def test_warp_normals_jax_jit_vmap():
    d = _wavy_batch()
    d[0, 3, 4] = 0
    for method, window in (("gradient", 3), ("covariance", 5)):
        opts = dict(method=method, window=window)
        ref = wj.estimate_normals(d, **opts)
        out = jax.jit(lambda x: wj.estimate_normals(x, backend="warp", **opts))(jnp.asarray(d))
        assert isinstance(out, jax.Array)
        assert_close(NORMALS, np.float64, "warp", out, ref)
        out = jax.vmap(lambda x: wj.estimate_normals(x, backend="warp", **opts))(jnp.asarray(d))
        assert_close(NORMALS, np.float64, "warp", out, ref)


@needs_warp
@pytest.mark.parametrize("method,window", [("gradient", 3), ("covariance", 5)])
def test_warp_normals_gradient_matches_reference_finite_differences(method, window):
    """The Warp normals' backward pass (the JAX stage's VJP) against central differences of the NumPy
    reference in float64, along random directions: an oracle that shares no code with either."""
    d = _wavy_batch()[0]  # no holes: a depth stepping across 0 would switch a pixel's validity
    opts = dict(method=method, window=window)

    def loss_ref(x):
        return np.nansum(wj.estimate_normals(x, **opts)[..., :2] ** 2)

    g = np.asarray(jax.grad(lambda x: jnp.nansum(wj.estimate_normals(x, backend="warp", **opts)[..., :2] ** 2))(
        jnp.asarray(d)))
    assert np.all(np.isfinite(g)) and np.abs(g).max() > 1.0
    rng = np.random.default_rng(1)
    eps = 1e-7
    for _ in range(3):
        v = rng.normal(size=d.shape)
        fd = (loss_ref(d + eps * v) - loss_ref(d - eps * v)) / (2 * eps)
        np.testing.assert_allclose(np.sum(g * v), fd, rtol=1e-5, atol=1e-6 * np.abs(g).sum())


@st.composite
def normals_case(draw):
    n = draw(st.integers(1, 100))
    v = draw(hnp.arrays(np.float64, (n, 3), elements=COMPONENTS, fill=st.nothing()))
    v[:, 2] = -np.abs(v[:, 2]) - 1e-3
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    special = np.array([[0, 0, -1], [0, 0, 1], [-1, 0, 0], [-1, -0.0, 0], [1e-9, 0, -1], [0, 1, 0]], float)
    v = np.concatenate([v, special / np.linalg.norm(special, axis=1, keepdims=True)])
    v[draw(bool_maps((len(v),), sparse=True))] = np.nan
    v[draw(bool_maps((len(v),), sparse=True)), 0] = np.nan  # NaN in one component only
    dtype = draw(st.sampled_from([np.float32, np.float64]))
    shape = draw(st.sampled_from([(-1, 3), (1, -1, 3)]))
    return v.astype(dtype).reshape(shape)


@pytest.mark.parametrize("device", DEVICES)
@settings(max_examples=30)
@given(normals_case())
def test_warp_angles_match_reference(device, normals):
    ri, ra = wj.normal_angles(normals)
    wi, wa = angles_on("warp:" + device, normals)
    assert wi.dtype == ri.dtype and wi.shape == ri.shape
    np.testing.assert_array_equal(np.isnan(wi), np.isnan(ri))
    np.testing.assert_array_equal(np.isnan(wa), np.isnan(ra))
    assert np.all((wa[np.isfinite(wa)] >= -math.pi) & (wa[np.isfinite(wa)] < math.pi))
    assert_close(ANGLES, ri.dtype, "warp", wi, ri)
    # Azimuth is circular: one ulp at the +-pi seam may wrap to the other side.
    d = np.angle(np.exp(1j * (wa.astype(np.float64) - ra.astype(np.float64))))
    assert_close(ANGLES, ri.dtype, "warp", np.nan_to_num(d), np.zeros_like(d))
    ji, ja = wj.normal_angles(jnp.asarray(normals), backend="warp")
    if jax.default_backend() == "cpu" and device == "cpu":  # else CUDA's libm: ulps, and the seam, may differ
        np.testing.assert_array_equal(np.asarray(ji), wi)
        np.testing.assert_array_equal(np.asarray(ja), wa)
    else:
        assert_close(ANGLES, ri.dtype, "warp", ji, wi)


@needs_warp
def test_warp_angles_jit_vmap_grad():
    rng = np.random.default_rng(1)
    v = rng.normal(size=(4, 5, 6, 3))
    v[..., 2] = -np.abs(v[..., 2])
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    ri, ra = wj.normal_angles(v)
    f = jax.jit(jax.vmap(lambda x: wj.normal_angles(x, backend="warp")))
    wi, wa = f(jnp.asarray(v))
    assert_close(ANGLES, np.float64, "warp", wi, ri)
    assert_close(ANGLES, np.float64, "warp", wa, ra)

    def loss(x):
        inc, az = wj.normal_angles(x, backend="warp")
        return jnp.sum(jnp.sin(az) * inc)

    # Against central differences of the NumPy reference (independent of the JAX stage the Warp
    # backward is made of), along directions tangent to the unit sphere: the angles are defined for
    # unit normals, and off the sphere arccos(-n_z) and the JAX stage's atan2(|n_xy|, -n_z) differ.
    g = np.asarray(jax.grad(loss)(jnp.asarray(v)))
    eps = 1e-7
    for _ in range(3):
        u = rng.normal(size=v.shape)
        u -= np.sum(u * v, axis=-1, keepdims=True) * v
        lp = wj.normal_angles(v + eps * u)
        lm = wj.normal_angles(v - eps * u)
        fd = (np.sum(np.sin(lp[1]) * lp[0]) - np.sum(np.sin(lm[1]) * lm[0])) / (2 * eps)
        np.testing.assert_allclose(np.sum(g * u), fd, rtol=1e-6, atol=1e-8 * np.abs(g).sum())
