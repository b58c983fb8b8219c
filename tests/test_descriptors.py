"""Spatially subdivided descriptors (FINDDD-like): cells, counts, normalisations, derived entropies."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from jax.test_util import check_grads

import wrinkle_jax as wj
from tolerances import DESCRIPTORS, ENTROPY, GRAD_FD, assert_close
from wrinkle_jax._src.reference.descriptors import cell_edges

SHAPE = (12, 14)


def angles(seed, shape=SHAPE):
    rng = np.random.default_rng(seed)
    inc = rng.uniform(0, 1.6, shape)
    az = rng.uniform(-np.pi, np.pi, shape)
    inc[rng.random(shape) < 0.1] = np.nan
    return inc, az


def test_cells_tile_the_window():
    assert cell_edges(33, 4) == [(0, 8), (8, 16), (16, 24), (24, 33)]
    assert cell_edges(9, 2) == [(0, 4), (4, 9)]
    for w in (3, 7, 33):
        for g in range(1, 5):
            if g <= w:
                e = cell_edges(w, g)
                assert e[0][0] == 0 and e[-1][1] == w and all(a[1] == b[0] for a, b in zip(e, e[1:]))


@settings(max_examples=12)
@given(seed=st.integers(0, 10_000), cells=st.integers(1, 4), voting=st.sampled_from(["hard", "soft"]),
       normalize=st.sampled_from(["none", "l1", "l2", "hellinger"]), stride=st.sampled_from([1, 3]),
       cap=st.sampled_from([0.0, 0.2]), dtype=st.sampled_from([np.float64, np.float32]))
def test_reference_and_jax_agree(seed, cells, voting, normalize, stride, cap, dtype):
    inc, az = (a.astype(dtype) for a in angles(seed))
    valid = np.random.default_rng(seed + 1).random(SHAPE) > 0.1
    opts = dict(window=7, cells=cells, bins=(3, 4), voting=voting, valid=valid, normalize=normalize,
                stride=stride, polar_cap=cap)
    ref = wj.angle_descriptors(inc, az, **opts)
    out = wj.angle_descriptors(jnp.asarray(inc), jnp.asarray(az), backend="jax", **opts)
    n_codes = 12 + (cap > 0)
    assert ref.shape == out.shape == (-(-SHAPE[0] // stride), -(-SHAPE[1] // stride), cells * cells * n_codes)
    assert out.dtype == dtype
    assert_close(DESCRIPTORS, dtype, "jax", out, ref)
    if normalize == "none":
        for mode in ("cells", "mean", "concat"):
            assert_close(ENTROPY, dtype, "jax", wj.descriptor_entropy(out, cells=cells, mode=mode, backend="jax"),
                         wj.descriptor_entropy(ref, cells=cells, mode=mode))


@pytest.mark.parametrize("voting", ["hard", "soft"])
def test_counts_are_the_votes_of_each_cell_and_one_cell_is_angle_entropy(voting):
    inc, az = angles(3)
    valid = np.isfinite(inc)
    d = wj.angle_descriptors(inc, az, window=7, cells=2, bins=4, voting=voting, normalize="none")
    # mass: every voting pixel of the window casts weight 1 into exactly one cell
    from wrinkle_jax._src.reference.entropy import box_sum

    np.testing.assert_allclose(d.sum(axis=-1), box_sum(valid.astype(float), 7, 1), atol=1e-9)
    per_cell = d.reshape(SHAPE + (4, 16)).sum(axis=-1)
    np.testing.assert_allclose(per_cell[6, 6, 0], valid[3:6, 3:6].sum(), atol=1e-9)  # rows/cols [0, 3) of the window
    d1 = wj.angle_descriptors(inc, az, window=7, cells=1, bins=4, voting=voting, normalize="none")
    h = wj.angle_entropy(inc, az, window=7, bins=4, voting=voting, valid=valid)
    for mode in ("cells", "mean", "concat"):
        e = wj.descriptor_entropy(d1, cells=1, mode=mode)
        np.testing.assert_allclose(e[..., 0] if mode == "cells" else e, h, atol=1e-9)
    # concat = H(cell) + H(bin | cell)
    s = d.reshape(SHAPE + (4, 16)).sum(axis=-1)
    p = s / np.maximum(s.sum(axis=-1, keepdims=True), 1e-300)
    h_cell = -np.sum(np.where(p > 0, p * np.log(np.where(p > 0, p, 1)), 0), axis=-1)
    np.testing.assert_allclose(wj.descriptor_entropy(d, cells=2, mode="concat"),
                               h_cell + wj.descriptor_entropy(d, cells=2, mode="mean"), atol=1e-9)


def test_normalisations():
    inc, az = angles(4)
    raw = wj.angle_descriptors(inc, az, window=5, cells=2, bins=3, normalize="none")
    l1 = wj.angle_descriptors(inc, az, window=5, cells=2, bins=3, normalize="l1")
    l2 = wj.angle_descriptors(inc, az, window=5, cells=2, bins=3, normalize="l2")
    he = wj.angle_descriptors(inc, az, window=5, cells=2, bins=3, normalize="hellinger")
    full = raw.sum(axis=-1) > 0
    np.testing.assert_allclose(l1.sum(axis=-1)[full], 1)
    np.testing.assert_allclose(np.linalg.norm(l2, axis=-1)[full], 1)
    np.testing.assert_allclose(he**2, l1, atol=1e-12)
    # entropies need only counts up to a per-descriptor factor
    for d in (l1, l2):
        np.testing.assert_allclose(wj.descriptor_entropy(d, cells=2, mode="mean"),
                                   wj.descriptor_entropy(raw, cells=2, mode="mean"), atol=1e-9)


def layouts():
    """Two 9 x 9 patches with the same angle histogram (2/3 orientation X, 1/3 Y) and different layout:
    A in three bands of 3 columns (X | Y | X), B interleaved column by column (X Y X X Y X ...)."""
    x, y = (0.5, 0.3), (0.5, 2.0)
    band = np.array([0, 0, 0, 1, 1, 1, 0, 0, 0])
    fine = np.array([0, 1, 0] * 3)
    out = []
    for cols in (band, fine):
        pick = np.broadcast_to(cols[None, :], (9, 9))
        out.append((np.where(pick, y[0], x[0]), np.where(pick, y[1], x[1])))
    return out


def test_cells_tell_apart_what_one_histogram_cannot():
    (ia, aa), (ib, ab) = layouts()
    opts = dict(window=9, bins=8, voting="hard", normalize="l2")
    one = [wj.angle_descriptors(i, a, cells=1, **opts)[4, 4] for i, a in ((ia, aa), (ib, ab))]
    three = [wj.angle_descriptors(i, a, cells=3, **opts)[4, 4] for i, a in ((ia, aa), (ib, ab))]
    np.testing.assert_allclose(one[0], one[1])  # same histogram: the 1 x 1 descriptor is blind
    assert np.linalg.norm(three[0] - three[1]) > 0.5  # the 3 x 3 cells see the layout
    raw = [wj.angle_descriptors(i, a, cells=3, window=9, bins=8, voting="hard", normalize="none")[4, 4]
           for i, a in ((ia, aa), (ib, ab))]
    h_a, h_b = (float(wj.descriptor_entropy(r, cells=3, mode="mean")) for r in raw)
    assert h_a == pytest.approx(0, abs=1e-12)  # every band cell is pure
    assert h_b == pytest.approx(-(2 / 3) * np.log(2 / 3) - (1 / 3) * np.log(1 / 3))  # every fine cell 2:1
    h1 = wj.angle_entropy(ia, aa, window=9, bins=8)[4, 4]
    assert h1 == pytest.approx(h_b) and h1 == pytest.approx(wj.angle_entropy(ib, ab, window=9, bins=8)[4, 4])


def test_depth_descriptors_gradients_and_equivalence():
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[:12, :14]
    d = 0.7 + 0.004 * np.sin(xx / 1.7) * np.cos(yy / 2.1) + 0.0003 * rng.standard_normal((12, 14))
    intr = (525.0, 525.0, 6.5, 5.5)
    opts = dict(intrinsics=intr, window=5, cells=2, bins=3, voting="soft", normalize="l2")
    assert_close(DESCRIPTORS, np.float64, "jax", wj.depth_descriptors(jnp.asarray(d), backend="jax", **opts),
                 wj.depth_descriptors(d, **opts))
    weights = jnp.asarray(rng.standard_normal(4 * 10))

    def f(x):
        return jnp.sum(wj.depth_descriptors(x, backend="jax", **opts) * weights)

    def g(x):
        desc = wj.depth_descriptors(x, backend="jax", **{**opts, "normalize": "none"})
        return wj.descriptor_entropy(desc, cells=2, mode="concat", backend="jax").sum()

    x = jnp.asarray(d)
    for fn in (f, g):
        assert bool(jnp.all(jnp.isfinite(jax.grad(fn)(x))))
        check_grads(fn, (x,), order=1, modes=["rev"], **GRAD_FD)


def test_batch_and_errors():
    inc, az = angles(0)
    b_inc, b_az = np.stack([inc, inc[::-1]]), np.stack([az, az[::-1]])
    ref = wj.angle_descriptors(b_inc, b_az, window=5, cells=2, bins=3)
    np.testing.assert_allclose(ref[1], wj.angle_descriptors(inc[::-1], az[::-1], window=5, cells=2, bins=3))
    out = wj.angle_descriptors(jnp.asarray(b_inc), jnp.asarray(b_az), window=5, cells=2, bins=3, backend="jax")
    np.testing.assert_allclose(np.asarray(out), ref, atol=1e-9)
    with pytest.raises(ValueError, match="cells"):
        wj.angle_descriptors(inc, az, window=5, cells=5)
    with pytest.raises(ValueError, match="normalize"):
        wj.angle_descriptors(inc, az, window=5, normalize="l3")
    with pytest.raises(ValueError, match="mode"):
        wj.descriptor_entropy(ref, cells=2, mode="sum")
    with pytest.raises(ValueError, match="divisible"):
        wj.descriptor_entropy(ref[..., :-1], cells=2)
