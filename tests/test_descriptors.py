"""Spatially subdivided descriptors (FINDDD-like): cells, counts, normalisations, derived entropies, on
every backend (NumPy reference, JAX, Warp on its CPU and CUDA devices; Warp and CUDA skip when absent)."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from jax.test_util import check_grads

import wrinkle_jax as wj
from conftest import bool_maps, case_id, cases, float_maps
from helpers_warp import BACKENDS, DEVICES, GRAD_DEPTH, GRAD_OPTS, as_backend_input, needs_warp, wavy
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


@st.composite
def drawn_angles(draw, shape=SHAPE):
    """(inc in [0, 1.6] with a few NaN, az in [-pi, pi), valid with a few pixels out), every angle drawn."""
    inc = draw(float_maps(shape, 0.0, 1.6, fill=False))
    inc[draw(bool_maps(shape, sparse=True))] = np.nan
    az = draw(float_maps(shape, -math.pi, math.pi, fill=False))
    return inc, np.where(az >= math.pi, -math.pi, az), ~draw(bool_maps(shape, sparse=True))


# Every pair of flag values (each JAX combination is a compilation).
FLAGS = cases(full=False, voting=("hard", "soft"), normalize=("none", "l1", "l2", "hellinger"), stride=(1, 3),
              cap=(0.0, 0.2), dtype=(np.float64, np.float32), window=(5, 7))


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("flags", FLAGS, ids=case_id)
@settings(max_examples=1)  # cells (drawn) is a compilation of its own
@given(angles=drawn_angles(), cells=st.integers(1, 4))
def test_backend_matches_reference(backend, flags, angles, cells):
    dtype, stride, cap, normalize, window = (flags[k] for k in ("dtype", "stride", "cap", "normalize", "window"))
    inc, az, valid = angles
    inc, az = inc.astype(dtype), az.astype(dtype)
    opts = dict(window=window, cells=cells, bins=(3, 4), voting=flags["voting"], valid=valid, normalize=normalize,
                stride=stride, polar_cap=cap)
    ref = wj.angle_descriptors(inc, az, **opts)
    out = wj.angle_descriptors(*as_backend_input(backend, inc, az), backend=backend, **opts)
    n_codes = 12 + (cap > 0)
    assert ref.shape == out.shape == (-(-SHAPE[0] // stride), -(-SHAPE[1] // stride), cells * cells * n_codes)
    assert out.dtype == dtype
    assert_close(DESCRIPTORS, dtype, backend, out, ref)
    if normalize != "hellinger":
        for mode in ("cells", "mean", "concat"):
            e = wj.descriptor_entropy(out, cells=cells, mode=mode, backend=backend)
            assert e.dtype == dtype
            assert_close(ENTROPY, dtype, backend, e, wj.descriptor_entropy(ref, cells=cells, mode=mode))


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


@needs_warp
def test_warp_hellinger_entropy_gradient():
    # Warp's descriptor-field backward pass (a Warp kernel) against finite differences; the JAX
    # backend's chain is the one above.
    d, backend = jnp.asarray(GRAD_DEPTH), "warp"

    def f(x):
        desc = wj.depth_descriptors(x, window=5, cells=2, normalize="hellinger", backend=backend, **GRAD_OPTS)
        return wj.descriptor_entropy(desc**2, cells=2, mode="concat", backend=backend).sum()

    g = jax.grad(f)(d)
    assert bool(jnp.all(jnp.isfinite(g))) and float(jnp.max(jnp.abs(g))) > 1.0
    check_grads(f, (d,), order=1, modes=["rev"], **GRAD_FD)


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


# ------------------------------------------------------------------------------------------- Warp


@needs_warp
def test_warp_depth_descriptors_and_jax_input():
    d = wavy(2, shape=(12, 14))
    opts = dict(intrinsics=(525.0, 525.0, 6.5, 5.5), window=5, cells=2, bins=3, voting="soft", normal_window=3)
    ref = wj.depth_descriptors(d, **opts)
    assert_close(DESCRIPTORS, np.float64, "warp", wj.depth_descriptors(d, backend="warp", **opts), ref)
    assert_close(DESCRIPTORS, np.float64, "warp", wj.depth_descriptors(jnp.asarray(d), backend="warp", **opts), ref)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("voting", ["hard", "soft"])
def test_on_device(device, voting):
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
