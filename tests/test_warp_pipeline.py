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


def _hard_bins(inc, az, opts):
    from wrinkle_jax._src.reference import angles as ra

    n_phi, n_theta = (opts["bins"], opts["bins"]) if np.isscalar(opts["bins"]) else opts["bins"]
    cap = np.deg2rad(5.0) if opts["polar_cap"] is None else opts["polar_cap"]  # None: the default cap
    i = ra.phi_votes(inc, n_phi, (0.0, np.pi / 2), "hard")[0][0]
    j = ra.theta_votes(az, n_theta, "hard")[0][0]
    return np.where(inc < cap, -1, i * n_theta + j)


def _moved_votes(depth, opts):
    """(valid, moved, unstable) on the voting pixels: moved where Warp's own normals and angles put
    the pixel's vote elsewhere than NumPy's do; unstable where rounding may do that, judged in float64.

    Three places are ill-conditioned, and two backends that round differently may part there:
    grazing surfaces (n . ray ~ 0: the sign that turns the normal towards the camera), the pole
    without a cap (sin(inclination) ~ 0: the azimuth), and hard votes next to a bin or cap edge.
    "Next to" is what moving the unit normal by `margin` can do: margin radians of inclination,
    margin / sin(inclination) of azimuth. margin is about 1000 ulps in float32; in float64 it is
    1e-7, since the covariance normals agree only to about 1e-9 there (Warp's 3 x 3 eigen solver
    stops at its own tolerance, NumPy's eigh goes to an ulp).
    """
    from wrinkle_jax._src.reference import camera as rc

    kw = dict(method=opts["normal_method"], window=opts["normal_window"])
    nr = wj.estimate_normals(depth, **kw)
    nw = np.asarray(wj.estimate_normals(depth, backend="warp", **kw))
    valid = np.isfinite(nr[..., 0]) & (True if opts["mask"] is None else opts["mask"])
    assert np.array_equal(np.isfinite(nw[..., 0]), np.isfinite(nr[..., 0]))
    ir, ar = wj.normal_angles(np.where(np.isfinite(nr), nr, 0))
    iw, aw = (np.asarray(x) for x in wj.normal_angles(np.where(np.isfinite(nw), nw, 0), backend="warp"))
    if opts["voting"] == "hard":
        moved = _hard_bins(ir, ar, opts) != _hard_bins(iw, aw, opts)
    else:  # soft votes are continuous in the angles: only a jump moves one
        moved = (np.abs(ir - iw) > 1e-3) | (np.abs(np.angle(np.exp(1j * (ar - aw)))) > 1e-3)

    margin = 1e-4 if depth.dtype == np.uint16 else 1e-7
    d = depth.astype(np.float64) / 1000 if depth.dtype == np.uint16 else depth
    n = wj.estimate_normals(d, **kw)
    n = np.where(np.isfinite(n), n, 0.0)
    p = rc.depth_to_points(np.where(d > 0, d, 0.0), d > 0, wj.Intrinsics.kinect_v1(d.shape))
    ray = p / np.maximum(np.linalg.norm(p, axis=-1, keepdims=True), 1e-300)
    inc, az = wj.normal_angles(n)
    unstable = np.abs(np.sum(n * ray, -1)) < margin
    if opts["polar_cap"] == 0.0:
        unstable |= np.sin(inc) < margin
    if opts["voting"] == "hard":
        m = margin / np.maximum(np.sin(inc), margin)
        for dinc, daz in ((margin, 0), (-margin, 0), (0, m), (0, -m)):
            unstable |= _hard_bins(inc + dinc, az + daz, opts) != _hard_bins(inc, az, opts)
    return valid, moved & valid, unstable & valid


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
    # Rounding may move a vote where the problem is ill-conditioned (see _moved_votes), and only
    # there; windows without a moved vote agree to the float type's tolerance, and a window with k
    # moved votes by at most what moving k votes can change. (A share-of-windows limit cannot be
    # justified: on a 9 x 10 frame one moved vote reaches 10 % of them.)
    valid, moved, unstable = _moved_votes(depth, opts)
    assert not np.any(moved & ~unstable), "a well-conditioned vote moved"
    k = window_votes(moved, opts["window"], opts["stride"])
    assert_close(ENTROPY, dt, "warp", np.where(k > 0, ref, out), ref)
    per_vote = 2 if opts["joint"] else 4  # marginal: a pixel's phi and theta votes may both move
    bound = vote_move_bound(window_votes(valid, opts["window"], opts["stride"]), per_vote * k)
    assert np.all(np.abs(out - ref) <= bound + ENTROPY[(np.dtype(dt).name, "warp")][0])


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


@pytest.mark.parametrize("nan_in", ["azimuth", "inclination"])
@pytest.mark.parametrize("voting", ["hard", "soft"])
def test_entropy_kernels_skip_a_nan_angle_even_where_the_mask_says_vote(nan_in, voting):
    """The vote kernel's own finiteness check: entropy_map given ok = 1 at a pixel with a NaN angle
    treats it as a hole (the public entry also masks it, so only a direct call can see the kernel's)."""
    from wrinkle_jax._src.reference import entropy as ref_entropy
    from wrinkle_jax.kernels import entropy as ke

    rng = np.random.default_rng(3)
    inc = rng.uniform(0.0, 1.4, (1, 7, 8))
    az = rng.uniform(-np.pi, np.pi, (1, 7, 8))
    (az if nan_in == "azimuth" else inc)[0, 3, 4] = np.nan
    opts = dict(window=3, bins=(3, 4), voting=voting, joint=True, base=float(np.e), stride=1,
                inclination_range=(0.0, np.pi / 2), polar_cap=0.0)

    def arr(a, dt):
        return wp.array(np.ascontiguousarray(a, dt), device="cpu")

    got = ke.entropy_map(arr(inc, np.float64), arr(az, np.float64), arr(np.ones(inc.shape), np.uint8),
                         **opts).numpy()[0]
    want = ref_entropy.angle_entropy(inc[0], az[0], None, **opts)
    assert np.all(np.isfinite(got))
    assert_close(ENTROPY, np.float64, "warp", got, want)
