"""The entropy stage's specification (reference.entropy.angle_entropy) against oracles of its own.

Two kinds of oracle, neither of which goes through backend code:
  * a brute-force one: every window's histogram built pixel by pixel from the definitions of the votes
    (scalar Python, no shared helper), its entropy -sum p log p; also the public `angle_entropy` of the
    numpy and JAX backends is checked against it, NaN azimuths with finite inclinations included, so a
    masking bug in the API or in a backend cannot hide behind a shared vote assembly;
  * analytic invariants (scikit-image test_rank style): known histograms, exact log 4, 0 for one bin,
    base change, the stride grid, the polar cap.
"""
import importlib.util
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import wrinkle_jax as wj
from conftest import ENTROPY_FLAGS_HALF, angle_maps, flags_id
from tolerances import ENTROPY, assert_close
from wrinkle_jax._src.reference import entropy as ref_entropy

HALF_PI = math.pi / 2
BACKENDS = ["numpy", "jax", pytest.param("warp", marks=pytest.mark.skipif(
    importlib.util.find_spec("warp") is None, reason="needs warp-lang"))]
# The specification treats a window count at or below this as round-off (an empty bin).
COUNT_EPS = 1e-9


def spec(inc, az, valid=None, *, window=3, bins=(3, 4), voting="hard", joint=True, base=math.e, stride=1,
         inclination_range=(0.0, HALF_PI), polar_cap=0.0):
    """reference.entropy.angle_entropy with the public defaults."""
    return ref_entropy.angle_entropy(inc, az, valid, window=window, bins=bins, voting=voting, joint=joint,
                                     base=base, stride=stride, inclination_range=inclination_range,
                                     polar_cap=polar_cap)


# ------------------------------------------------------------------------------ brute-force oracle


def _axis_phi(x, n, lo, hi, voting):
    u = (x - lo) * (n / (hi - lo))
    if voting == "hard":
        return [(min(max(math.floor(u), 0), n - 1), 1.0)]
    u = min(max(u - 0.5, 0.0), n - 1.0)
    i0 = math.floor(u)
    return [(i0, 1.0 - (u - i0)), (min(i0 + 1, n - 1), u - i0)]


def _axis_theta(a, n, voting):
    v = (a + math.pi) * (n / (2 * math.pi))
    if voting == "hard":
        return [(math.floor(v) % n, 1.0)]
    v = (v - 0.5) % n
    j0 = math.floor(v)
    return [(j0 % n, 1.0 - (v - j0)), ((j0 + 1) % n, v - j0)]


def _cap_share(x, cap, n_phi, lo, hi, voting):
    if cap <= 0:
        return 0.0
    if voting == "hard":
        return 1.0 if x < cap else 0.0
    width = (hi - lo) / n_phi
    return min(max((cap + width - x) / width, 0.0), 1.0)


def pixel_histograms(x, a, *, bins, voting, joint, inclination_range, polar_cap):
    """One voting pixel's histograms: a list of {bin: weight} dicts (one joint, or phi and theta)."""
    (n_phi, n_theta), (lo, hi) = bins, inclination_range
    cw = _cap_share(x, polar_cap, n_phi, lo, hi, voting)
    phi, theta = _axis_phi(x, n_phi, lo, hi, voting), _axis_theta(a, n_theta, voting)
    if joint:
        out = {}
        for i, wi in phi:
            for j, wj_ in theta:
                out[(i, j)] = out.get((i, j), 0.0) + wi * wj_ * (1 - cw)
        hists = [out]
    else:
        h_phi, h_theta = {}, {}
        for i, wi in phi:
            h_phi[i] = h_phi.get(i, 0.0) + wi
        for j, wj_ in theta:
            h_theta[j] = h_theta.get(j, 0.0) + wj_ * (1 - cw)
        hists = [h_phi, h_theta]
    if polar_cap > 0:
        hists[-1]["cap"] = cw
    return hists


def brute_entropy(inc, az, valid=None, *, window=3, bins=(3, 4), voting="hard", joint=True, base=None,
                  stride=1, inclination_range=(0.0, HALF_PI), polar_cap=0.0):
    """Every window's histograms summed pixel by pixel; [N, H, W] inputs loop over the images."""
    inc, az = np.asarray(inc, np.float64), np.asarray(az, np.float64)
    valid = np.ones(inc.shape, bool) if valid is None else np.broadcast_to(np.asarray(valid, bool), inc.shape)
    if inc.ndim == 3:
        kw = dict(window=window, bins=bins, voting=voting, joint=joint, base=base, stride=stride,
                  inclination_range=inclination_range, polar_cap=polar_cap)
        return np.stack([brute_entropy(i, a, v, **kw) for i, a, v in zip(inc, az, valid)])
    h, w = inc.shape
    votes = {}
    for r in range(h):
        for c in range(w):
            if valid[r, c] and math.isfinite(inc[r, c]) and math.isfinite(az[r, c]):
                votes[r, c] = pixel_histograms(float(inc[r, c]), float(az[r, c]), bins=bins, voting=voting,
                                               joint=joint, inclination_range=inclination_range,
                                               polar_cap=polar_cap)
    rad, log_base = window // 2, math.log(math.e if base is None else base)
    out = np.zeros((len(range(0, h, stride)), len(range(0, w, stride))))
    for oi, r in enumerate(range(0, h, stride)):
        for oj, c in enumerate(range(0, w, stride)):
            members = [votes[p, q] for p in range(r - rad, r + rad + 1) for q in range(c - rad, c + rad + 1)
                       if (p, q) in votes]
            total = float(len(members))
            for k in range(len(members[0]) if members else 0):
                counts = {}
                for hists in members:
                    for b, wt in hists[k].items():
                        counts[b] = counts.get(b, 0.0) + wt
                p = np.array([v for v in counts.values() if v > COUNT_EPS]) / total
                out[oi, oj] += -float(np.sum(p * np.log(p))) / log_base
    return out


def test_brute_force_oracle_on_a_hand_made_window():
    # 3 x 3 window, hard votes: bins (2, 2); five pixels in (0, 0), three in (1, 1), one NaN azimuth.
    inc = np.full((3, 3), 0.3)
    az = np.full((3, 3), -2.0)
    inc[0, :] = 1.2
    az[0, :] = 2.0
    az[1, 0] = np.nan
    got = brute_entropy(inc, az, window=3, bins=(2, 2))[1, 1]
    p = np.array([5, 3]) / 8
    assert got == pytest.approx(-(p * np.log(p)).sum(), abs=1e-15)


# ------------------------------------------------------------------ the specification vs the oracle


@pytest.mark.parametrize("window, bins, inc_range", [(3, (3, 4), (0.0, HALF_PI)), (5, (2, 5), (0.1, 1.3))])
@settings(max_examples=min(6, settings.default.max_examples))
@given(data=st.data())
def test_reference_matches_brute_force(data, entropy_flags, window, bins, inc_range):
    h, w = data.draw(st.integers(window, 8)), data.draw(st.integers(window, 8))
    inc, az, valid = data.draw(angle_maps((h, w)))
    base = data.draw(st.sampled_from([math.e, 2.0]))
    opts = dict(window=window, bins=bins, base=base, inclination_range=inc_range, **entropy_flags)
    assert_close(ENTROPY, np.float64, "jax", spec(inc, az, valid, **opts), brute_entropy(inc, az, valid, **opts))


@pytest.mark.parametrize("backend", BACKENDS)
@settings(max_examples=min(4, settings.default.max_examples))
@given(data=st.data())
def test_public_backends_match_brute_force(data, entropy_flags, backend):
    if backend == "jax" and entropy_flags not in ENTROPY_FLAGS_HALF:
        pytest.skip("JAX compiles once per flag combination: ENTROPY_FLAGS_HALF covers every pair")
    inc, az, valid = data.draw(angle_maps((2, 7, 8)))
    opts = dict(window=3, bins=(3, 4), **entropy_flags)
    got = wj.angle_entropy(inc, az, valid=valid, backend=backend, **opts)
    assert_close(ENTROPY, np.float64, backend if backend != "numpy" else "jax", got,
                 brute_entropy(inc, az, valid, **opts))


@pytest.mark.parametrize("flags", ENTROPY_FLAGS_HALF, ids=flags_id)
@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("nan_in", ["azimuth", "inclination"])
def test_nan_azimuth_with_finite_inclination_casts_no_vote(backend, flags, nan_in):
    # The one pixel with a NaN azimuth (or a NaN inclination and a finite azimuth) must count as a
    # hole: same map as with the pixel masked out.
    rng = np.random.default_rng(7)
    inc = rng.uniform(0.0, 1.4, (2, 7, 8))
    az = rng.uniform(-math.pi, math.pi, (2, 7, 8))
    nan_map = az if nan_in == "azimuth" else inc
    nan_map[0, 3, 4] = np.nan
    nan_map[1, 0, 0] = np.nan
    holes = np.isnan(nan_map)
    opts = dict(window=3, bins=(3, 4), **flags)
    got = np.asarray(wj.angle_entropy(inc, az, backend=backend, **opts))
    masked = np.asarray(wj.angle_entropy(np.where(holes, 0.0, inc), np.where(holes, 0.0, az), valid=~holes,
                                         backend=backend, **opts))
    table_backend = backend if backend != "numpy" else "jax"
    assert np.all(np.isfinite(got))
    assert_close(ENTROPY, np.float64, table_backend, got, masked)
    assert_close(ENTROPY, np.float64, table_backend, got, brute_entropy(inc, az, **opts))
    for k in range(2):
        ref = spec(inc[k], az[k], None, window=3, bins=(3, 4), **flags)
        assert_close(ENTROPY, np.float64, table_backend, got[k], ref)


# ---------------------------------------------------------------------------- analytic invariants


def centres(i, j, bins, lo=0.0, hi=HALF_PI):
    """(inclination, azimuth) at the centres of phi bins i and theta bins j (arrays of bin indices)."""
    n_phi, n_theta = bins
    return lo + (i + 0.5) * (hi - lo) / n_phi, -math.pi + (j + 0.5) * 2 * math.pi / n_theta


@pytest.mark.parametrize("voting", ["hard", "soft"])
def test_tiled_pattern_of_four_bins_has_entropy_log4(voting):
    # A 3 x 3 tiling of residue classes: every interior 3 x 3 window holds each class once. The centre
    # class is masked out and the other eight go two by two to four bins, so every interior window's
    # histogram is (2, 2, 2, 2): exactly log 4 (soft votes at bin centres are hard votes).
    h, w = 12, 15
    rr, cc = np.mgrid[0:h, 0:w]
    cls = 3 * (rr % 3) + (cc % 3)
    valid = cls != 4
    code = np.array([0, 1, 2, 3, 0, 3, 2, 1, 0])[cls]
    inc, az = centres(code // 2, code % 2, (2, 2))
    out = spec(inc, az, valid, window=3, bins=(2, 2), voting=voting)
    np.testing.assert_allclose(out[1:-1, 1:-1], math.log(4), atol=1e-12)
    bits = spec(inc, az, valid, window=3, bins=(2, 2), voting=voting, base=2.0)
    np.testing.assert_allclose(bits[1:-1, 1:-1], 2.0, atol=1e-12)


def test_soft_vote_at_a_bin_corner_splits_four_ways():
    # A constant image exactly between two inclination and two azimuth bin centres: every pixel votes
    # 1/4 into four bins, so every window has entropy log 4 (joint) or log 2 + log 2 (marginal).
    inc = np.full((7, 9), 2 * HALF_PI / 4)  # bins of pi/8: the edge between bins 1 and 2
    az = np.full((7, 9), -math.pi + 3 * 2 * math.pi / 6)  # bins of pi/3: the edge between bins 2 and 3
    for joint in (True, False):
        out = spec(inc, az, None, window=3, bins=(4, 6), voting="soft", joint=joint)
        np.testing.assert_allclose(out, math.log(4), atol=1e-12)
        assert np.all(spec(inc, az, None, window=3, bins=(4, 6), voting="hard", joint=joint) == 0)
        # A single voting pixel splits the same way: log 4 in every window that holds it.
        alone = np.zeros((7, 9), bool)
        alone[3, 4] = True
        out = spec(inc, az, alone, window=3, bins=(4, 6), voting="soft", joint=joint)
        np.testing.assert_allclose(out[2:5, 3:6], math.log(4), atol=1e-12)
        assert np.count_nonzero(out) == 9


@pytest.mark.parametrize("voting", ["hard", "soft"])
@pytest.mark.parametrize("joint", [True, False])
def test_one_bin_gives_zero(voting, joint):
    rng = np.random.default_rng(3)
    inc, az = centres(np.full((8, 8), 2), np.full((8, 8), 1), (4, 4))
    valid = rng.random((8, 8)) < 0.5
    assert np.all(spec(inc, az, valid, window=5, bins=(4, 4), voting=voting, joint=joint) == 0)
    # One voting pixel per window: 0 (hard votes at any angles, soft ones at bin centres).
    iso = np.zeros((9, 9), bool)
    iso[::4, ::4] = True
    if voting == "hard":
        x, y = rng.uniform(0, 1.5, (9, 9)), rng.uniform(-3, 3, (9, 9))
    else:
        x, y = centres(rng.integers(0, 4, (9, 9)), rng.integers(0, 4, (9, 9)), (4, 4))
    assert np.all(spec(x, y, iso, window=3, bins=(4, 4), voting=voting, joint=joint) == 0)
    # No voting pixel: 0, not NaN.
    assert np.all(spec(inc, az, np.zeros((8, 8), bool), window=3, voting=voting, joint=joint) == 0)


def test_hard_votes_match_numpy_histogram2d():
    # A window covering the whole image (its centre pixel): the histogram of every pixel's angles.
    rng = np.random.default_rng(11)
    n_phi, n_theta, side = 5, 7, 9
    # Angles at random points strictly inside bins: np.histogram2d's edges and the specification's
    # scaled coordinates then agree on every vote.
    i = rng.integers(0, n_phi, (side, side)) + rng.uniform(0.05, 0.95, (side, side))
    j = rng.integers(0, n_theta, (side, side)) + rng.uniform(0.05, 0.95, (side, side))
    inc, az = i * HALF_PI / n_phi, -math.pi + j * 2 * math.pi / n_theta
    counts, _, _ = np.histogram2d(inc.ravel(), az.ravel(), bins=(n_phi, n_theta),
                                  range=[[0, HALF_PI], [-math.pi, math.pi]])

    def entropy(c):
        p = c[c > 0] / c.sum()
        return -(p * np.log(p)).sum()

    c = side // 2
    joint = spec(inc, az, None, window=side, bins=(n_phi, n_theta))[c, c]
    assert joint == pytest.approx(entropy(counts.ravel()), abs=1e-12)
    marginal = spec(inc, az, None, window=side, bins=(n_phi, n_theta), joint=False)[c, c]
    assert marginal == pytest.approx(entropy(counts.sum(1)) + entropy(counts.sum(0)), abs=1e-12)
    # Inclinations past the range clamp into the edge bins (here spread over several bins' worth).
    past = np.where(i >= n_phi - 1, rng.uniform(HALF_PI, math.pi, i.shape), inc)
    clamped = spec(past, az, None, window=side, bins=(n_phi, n_theta))[c, c]
    assert clamped == pytest.approx(joint, abs=1e-12)
    # And below a range that starts above 0, into the first bin.
    lo = 0.3
    shifted = lo + i * (HALF_PI - lo) / n_phi
    below = np.where(i < 1, rng.uniform(0, lo, i.shape), shifted)
    got = spec(below, az, None, window=side, bins=(n_phi, n_theta), inclination_range=(lo, HALF_PI))[c, c]
    assert got == pytest.approx(joint, abs=1e-12)


def test_marginal_with_one_azimuth_bin_is_the_joint():
    rng = np.random.default_rng(5)
    inc, az = rng.uniform(0, 1.6, (9, 10)), rng.uniform(-math.pi, math.pi, (9, 10))
    for voting in ("hard", "soft"):
        a = spec(inc, az, None, window=5, bins=(6, 1), voting=voting)
        b = spec(inc, az, None, window=5, bins=(6, 1), voting=voting, joint=False)
        np.testing.assert_allclose(a, b, atol=1e-12)


@pytest.mark.parametrize("base", [2.0, 10.0, 0.5])
def test_base_changes_the_unit_only(base):
    rng = np.random.default_rng(int(base * 10))
    inc, az = rng.uniform(0, 1.6, (9, 10)), rng.uniform(-math.pi, math.pi, (9, 10))
    for voting in ("hard", "soft"):
        nats = spec(inc, az, None, window=3, voting=voting)
        assert nats.max() > 0.5
        np.testing.assert_allclose(spec(inc, az, None, window=3, voting=voting, base=base),
                                   nats / math.log(base), rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("stride", [2, 3, 4])
def test_stride_keeps_every_stride_th_pixel(stride):
    rng = np.random.default_rng(stride)
    inc, az = rng.uniform(0, 1.6, (11, 10)), rng.uniform(-math.pi, math.pi, (11, 10))
    valid = rng.random((11, 10)) < 0.8
    for voting in ("hard", "soft"):
        full = spec(inc, az, valid, window=5, voting=voting)
        out = spec(inc, az, valid, window=5, voting=voting, stride=stride)
        assert out.shape == (-(-11 // stride), -(-10 // stride))
        np.testing.assert_allclose(out, full[::stride, ::stride], atol=1e-12)


def test_polar_cap_merges_the_pole_bins():
    rng = np.random.default_rng(9)
    cap = 0.2
    inc = rng.uniform(0, cap, (9, 9))  # all within the cap, any azimuth
    az = rng.uniform(-math.pi, math.pi, (9, 9))
    for voting in ("hard", "soft"):
        for joint in (True, False):
            assert spec(inc, az, None, window=9, bins=(4, 8), voting=voting, joint=joint).max() > 0.5
            with_cap = spec(inc, az, None, window=9, bins=(4, 8), voting=voting, joint=joint, polar_cap=cap)
            # Joint: one bin. Marginal: the azimuth histogram is one bin, the inclination's stays.
            phi_only = 0.0 if joint else spec(inc, az, None, window=9, bins=(4, 1), voting=voting)
            np.testing.assert_allclose(with_cap, phi_only, atol=1e-12)
    # Hard: the cap is one more bin of the joint histogram, holding the pole pixels of every azimuth.
    out = inc.copy()
    out[:, 4:] = rng.uniform(0.5, 1.5, (9, 5))
    got = spec(out, az, None, window=9, bins=(4, 8), polar_cap=cap)[4, 4]
    pole = out < cap
    counts, _, _ = np.histogram2d(out[~pole], az[~pole], bins=(4, 8), range=[[0, HALF_PI], [-math.pi, math.pi]])
    c = np.r_[counts.ravel(), pole.sum()]
    p = c[c > 0] / c.sum()
    assert got == pytest.approx(-(p * np.log(p)).sum(), abs=1e-12)


def test_soft_polar_cap_ramps_over_one_inclination_bin():
    # Half a bin past the cap a pixel votes half into the cap and half into the grid.
    n_phi, cap = 4, 0.2
    width = HALF_PI / n_phi
    inc = np.full((3, 3), cap + width / 2)
    az = np.full((3, 3), -math.pi + math.pi / 8)  # the centre of azimuth bin 0 of 8
    # The grid's half splits between inclination bins 0 and 1 by the distance to their centres; the
    # azimuth sits on a bin centre, so it does not split.
    u = inc[0, 0] / width - 0.5
    grid = np.array([1 - u, u]) * 0.5
    p = np.r_[grid, 0.5]
    got = spec(inc, az, None, window=3, bins=(n_phi, 8), voting="soft", polar_cap=cap)[1, 1]
    assert got == pytest.approx(-(p * np.log(p)).sum(), abs=1e-12)


@pytest.mark.parametrize("voting", ["hard", "soft"])
def test_vote_helpers_keep_the_angles_dtype(voting):
    from wrinkle_jax._src.reference import angles as ref_angles

    inc = np.array([[0.05, 0.5], [1.0, np.pi]], np.float32)
    az = np.array([[-3.0, 0.0], [1.0, 3.1]], np.float32)
    valid = np.array([[True, True], [False, True]])
    rng = (0.0, HALF_PI)
    zero = ref_angles.cap_weight(inc, 0.0, 4, rng, voting)
    assert zero.dtype == np.float32 and zero.shape == inc.shape and np.all(zero == 0)
    assert ref_angles.cap_weight(inc, 0.2, 4, rng, voting).dtype == np.float32
    assert ref_angles.phi_votes(inc, 4, rng, voting)[1].dtype == np.float32
    assert ref_angles.theta_votes(az, 6, voting)[1].dtype == np.float32
    codes, weights, n_codes = ref_angles.joint_votes(inc, az, valid, (4, 6), rng, voting, 0.2)
    assert weights.dtype == np.float32 and n_codes == 25
    np.testing.assert_allclose(weights.sum(0), valid, atol=1e-6)
    (_, pw), (_, tw) = [v for v, _ in ref_angles.marginal_votes(inc, az, valid, (4, 6), rng, voting, 0.2)]
    assert pw.dtype == tw.dtype == np.float32
    np.testing.assert_allclose(pw.sum(0), valid, atol=1e-6)
    np.testing.assert_allclose(tw.sum(0), valid, atol=1e-6)
    assert spec(inc, az, valid, window=1, bins=(4, 6), voting=voting).dtype == np.float64


def test_vote_codes_weights_and_bin_counts_by_hand():
    from wrinkle_jax._src.reference import angles as ref_angles

    # Bins (4, 6) over (0, pi/2) x [-pi, pi): widths pi/8 and pi/3.
    inc = np.array([[0.1, 0.7, 1.5]])  # phi bins 0, 1, 3
    az = np.array([[-3.0, 0.5, 3.0]])  # theta bins 0, 3, 5
    ok = np.ones((1, 3), bool)
    rng = (0.0, HALF_PI)
    codes, weights, n = ref_angles.joint_votes(inc, az, ok, (4, 6), rng, "hard", 0.0)
    np.testing.assert_array_equal(codes, [[[0, 9, 23]]])
    np.testing.assert_array_equal(weights, [[[1, 1, 1]]])
    assert n == 24 and codes.dtype.kind == "i"
    codes, weights, n = ref_angles.joint_votes(inc, az, ok, (4, 6), rng, "hard", 0.2)
    np.testing.assert_array_equal(codes, [[[0, 9, 23]], [[24, 24, 24]]])
    np.testing.assert_array_equal(weights, [[[0, 1, 1]], [[1, 0, 0]]])
    assert n == 25
    ((pc, pw), n_p), ((tc, tw), n_t) = ref_angles.marginal_votes(inc, az, ok, (4, 6), rng, "hard", 0.0)
    np.testing.assert_array_equal(pc, [[[0, 1, 3]]])
    np.testing.assert_array_equal(tc, [[[0, 3, 5]]])
    assert (n_p, n_t) == (4, 6)
    ((pc, pw), n_p), ((tc, tw), n_t) = ref_angles.marginal_votes(inc, az, ok, (4, 6), rng, "hard", 0.2)
    np.testing.assert_array_equal(pw, [[[1, 1, 1]]])
    np.testing.assert_array_equal(tc, [[[0, 3, 5]], [[6, 6, 6]]])
    np.testing.assert_array_equal(tw, [[[0, 1, 1]], [[1, 0, 0]]])
    assert (n_p, n_t) == (4, 7)
    # Soft: at a bin centre the whole vote stays in that bin; past the range's top, in the last bin.
    inc_c, az_c = centres(np.array([[0, 2, 3]]), np.array([[3, 0, 5]]), (4, 6))
    inc_c[0, 2] = 2.0
    for cap in (0.0, 0.05):
        codes, weights, n = ref_angles.joint_votes(inc_c, az_c, ok, (4, 6), rng, "soft", cap)
        assert codes.dtype.kind == "i" and codes.min() >= 0 and codes.max() < n
        hit = weights > 1e-9  # a centre can land 1 ulp off: a 1e-16 share next door
        if cap == 0:
            np.testing.assert_array_equal(np.sort(codes[hit]), [3, 12, 23])
            np.testing.assert_allclose(weights[hit], 1.0, atol=1e-12)
        for (c, wt), n_c in ref_angles.marginal_votes(inc_c, az_c, ok, (4, 6), rng, "soft", cap):
            assert c.dtype.kind == "i" and c.min() >= 0 and c.max() < n_c
            np.testing.assert_allclose(wt.sum(0), 1.0, atol=1e-12)
    ((pc, pw), _), ((tc, tw), _) = ref_angles.marginal_votes(inc_c, az_c, ok, (4, 6), rng, "soft", 0.0)
    np.testing.assert_array_equal(np.sort(pc[pw > 1e-9]), [0, 2, 3])
    np.testing.assert_array_equal(np.sort(tc[tw > 1e-9]), [0, 3, 5])


def test_polar_cap_edges_and_shifted_inclination_range():
    from wrinkle_jax._src.reference import angles as ref_angles

    # Hard: the cap is open at its edge (inc < cap).
    x = np.array([0.2 - 1e-12, 0.2, 0.2 + 1e-12])
    np.testing.assert_array_equal(ref_angles.cap_weight(x, 0.2, 4, (0.0, HALF_PI), "hard"), [1, 0, 0])
    # Soft: the ramp is one inclination bin of the range wide: (1.3 - 0.1) / 4 = 0.3.
    x = np.array([0.2, 0.35, 0.5, 0.6])
    np.testing.assert_allclose(ref_angles.cap_weight(x, 0.2, 4, (0.1, 1.3), "soft"), [1, 0.5, 0, 0],
                               atol=1e-12)


def test_any_nonzero_mask_value_is_valid():
    # A label image as mask (0 = off, any other value = on) means the same as its boolean.
    rng = np.random.default_rng(4)
    inc, az = rng.uniform(0, 1.5, (8, 9)), rng.uniform(-3, 3, (8, 9))
    labels = rng.integers(0, 4, (8, 9))
    np.testing.assert_array_equal(spec(inc, az, labels, window=3), spec(inc, az, labels > 0, window=3))


@pytest.mark.parametrize("joint", [True, False])
def test_float32_angles_vote_in_float32(joint):
    # The float32 backends are held to the reference run on float32 angles: its votes (bin edges,
    # soft weights) are computed in float32, not on angles widened to float64.
    from wrinkle_jax._src.reference import angles as ref_angles

    rng = np.random.default_rng(6)
    inc = rng.uniform(0, 1.5, (8, 9)).astype(np.float32)
    az = rng.uniform(-3, 3, (8, 9)).astype(np.float32)
    ok = np.ones((8, 9), bool)
    if joint:
        codes, weights, n = ref_angles.joint_votes(inc, az, ok, (5, 7), (0.0, HALF_PI), "soft", 0.3)
        sets = [((codes, weights), n)]
    else:
        sets = list(ref_angles.marginal_votes(inc, az, ok, (5, 7), (0.0, HALF_PI), "soft", 0.3))
    want = ref_entropy.windowed_entropy(sets, ok, 3, 1, math.e)
    got = spec(inc, az, None, window=3, bins=(5, 7), voting="soft", joint=joint, polar_cap=0.3)
    np.testing.assert_array_equal(got, want)
    wide = spec(inc.astype(np.float64), az.astype(np.float64), None, window=3, bins=(5, 7), voting="soft",
                joint=joint, polar_cap=0.3)
    assert np.abs(got - wide).max() > 1e-9  # the test can tell float32 votes from float64 ones


@pytest.mark.parametrize("window, stride", [(3, 1), (5, 1), (7, 2), (3, 4), (3, 5), (5, 7)])
def test_sparse_votes_reach_exactly_their_windows(window, stride):
    # Bins with few, scattered votes (each bin's work is cut to its votes' reach): every window that
    # holds such a vote counts it, on any stride grid, also one coarser than the window. With window 3
    # and stride 4, bin 1's votes reach no output row and bin 2's exactly one; bin 3 comes after. Votes
    # come in pairs (a bin with one vote in a window adds 1 log 1 = 0, which hides a missed bin).
    rng = np.random.default_rng(window * 10 + stride)
    h, w = 13, 14
    code = np.zeros((h, w), int)
    for k, pixels in {1: [(6, 6), (6, 7)], 2: [(4, 4), (4, 5)], 3: [(0, 0), (0, 1), (12, 13), (12, 12)]}.items():
        for r, c in pixels:
            code[r, c] = k
    inc, az = centres(code // 2, code % 2, (2, 2))
    valid = (rng.random((h, w)) < 0.9) | (code > 0)
    # Transposed too: then bin 1's votes reach output rows but no output column.
    for maps in ((inc, az, valid), (inc.T, az.T, valid.T)):
        for voting in ("hard", "soft"):
            opts = dict(window=window, bins=(2, 2), voting=voting, stride=stride)
            assert_close(ENTROPY, np.float64, "jax", spec(*maps, **opts), brute_entropy(*maps, **opts))


@pytest.mark.parametrize("shape", [(40, 5), (5, 40)])
def test_jax_tiles_of_a_narrow_frame_are_placed_row_and_column_wise(shape):
    # A tile side of 8 on a frame narrower than a tile gives tiles of 8 x 5 (or 5 x 8): the JAX walk's
    # tile origins then step 8 pixels along one axis and 5 along the other, which a square frame
    # never shows.
    from wrinkle_jax._src.jax_impl.entropy_config import JaxEntropyConfig

    inc, az, valid = angle_maps_at(shape, seed=11)
    opts = dict(window=3, bins=(3, 4), voting="hard", joint=True)
    got = wj.angle_entropy(inc, az, valid=valid, backend="jax", config=JaxEntropyConfig(tile_side=8), **opts)
    assert_close(ENTROPY, np.float64, "jax", got, brute_entropy(inc, az, valid, **opts))


def angle_maps_at(shape, seed):
    rng = np.random.default_rng(seed)
    inc = rng.uniform(0.0, 1.4, shape)
    az = rng.uniform(-math.pi, math.pi, shape)
    return inc, az, rng.random(shape) < 0.9
